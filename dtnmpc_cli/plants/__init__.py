"""The shipped plant files (also reachable as ``plants/`` at the repository root)."""

from pathlib import Path

__all__ = ["PLANTS_DIR", "shipped_plant"]

#: Folder holding the shipped ``*.toml`` plant files.
PLANTS_DIR = Path(__file__).resolve().parent


def shipped_plant(name: str) -> Path:
    """Path of a shipped plant file, e.g. ``shipped_plant("pendulum.toml")``."""
    return PLANTS_DIR / name
