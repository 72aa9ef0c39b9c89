"""The shipped plant files (also reachable as ``plants/`` at the repository root)."""

import os
import re
from pathlib import Path

__all__ = ["PLANTS_DIR", "shipped_plant", "shipped_plants", "resolve_plant_path"]

#: Folder holding the shipped ``*.toml`` plant files.
PLANTS_DIR = Path(__file__).resolve().parent


def shipped_plant(name: str) -> Path:
    """Path of a shipped plant file, e.g. ``shipped_plant("pendulum.toml")``."""
    return PLANTS_DIR / name


def shipped_plants() -> dict[str, Path]:
    """The plant files shipped with the package, by name (the file name without ``.toml``).

    Returns
    -------
    dict of str to pathlib.Path
        Sorted by name.
    """
    return {p.stem: p for p in sorted(PLANTS_DIR.glob("*.toml"))}


def resolve_plant_path(plant: str | os.PathLike) -> Path:
    """The file a PLANT argument names: a path that exists wins; else a shipped plant.

    ``pendulum``, ``pendulum.toml`` and ``plants/pendulum.toml`` name the shipped
    ``pendulum.toml`` (from any folder, also after ``pip install``) unless a file
    or folder of that name exists where it was given.

    Parameters
    ----------
    plant : str or path-like

    Returns
    -------
    pathlib.Path
        The path as given when it exists or names no shipped plant (reading it
        then reports "no such file"); else the shipped file.
    """
    path = Path(plant)
    try:
        if path.exists() or path.is_symlink():
            return path
    except OSError:  # a name too long to stat, for one: let the reader say so
        return path
    text = os.fspath(plant)
    m = re.fullmatch(r"(?:plants/)?([A-Za-z0-9][A-Za-z0-9_.-]*?)(?:\.toml)?", text)
    if m:
        found = shipped_plants().get(m.group(1))
        if found is not None:
            return found
    return path
