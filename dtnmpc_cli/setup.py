"""From a plant file to the plant a command runs: reading, overrides and settings.

The layer below the studies and the front door (:mod:`dtnmpc_cli.pipeline`): a
PLANT argument names a file or a shipped plant (:func:`resolve_plant_path`),
which is read, validated and parsed (:func:`load_plant`); some of its keys may be
replaced, validated as the file's are (:func:`with_overrides`); the controllers
to run are resolved against the registry (:func:`resolve_controllers`); and the
``[simulation]`` settings of a run, with the command line's t_final / dt, are
checked and built (:func:`check_overrides`, :func:`simulation_settings`).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping

from .controllers import controller_names
from .errors import SpecError, parameter
from .loader import load_spec, spec_from_mapping, validate_table
from .plants import resolve_plant_path, shipped_plants
from .settings import LoadedPlant, PlantSettings, build_settings
from .spec import PlantSpec, SimulationSpec
from .symbolic import SymbolicPlant, build_plant

__all__ = ["shipped_plants", "resolve_plant_path", "load_plant", "loaded_plant", "plant_from_spec", "with_overrides",
           "parse_set", "resolve_controllers", "simulation_settings", "check_overrides"]

def load_plant(path: str | os.PathLike) -> LoadedPlant:
    """Read, validate and parse a plant file (a path, or a shipped plant's name).

    Returns
    -------
    LoadedPlant
        ``(plant, settings)``: the symbolic model and, beside it, the file's settings.
    """
    path = resolve_plant_path(path)
    return plant_from_spec(load_spec(path), str(path))


def loaded_plant(source) -> LoadedPlant:
    """What a library call is given as its plant: a path or a shipped name, read; a
    ``(plant, settings)`` pair (``load_plant(...)``, :func:`with_overrides`) as it is.

    Raises
    ------
    TypeError
        For a bare :class:`~dtnmpc_cli.symbolic.SymbolicPlant`: the model without its settings.
    """
    if isinstance(source, tuple) and len(source) == 2 and isinstance(source[0], SymbolicPlant):
        return LoadedPlant(*source)
    if isinstance(source, SymbolicPlant):
        raise TypeError("give the plant with its settings: plant, settings = load_plant(...); "
                        "then pass (plant, settings)")
    return load_plant(source)


def plant_from_spec(spec: PlantSpec, file: str = "<input>") -> LoadedPlant:
    """The model and settings of a validated spec (:func:`~dtnmpc_cli.symbolic.build_plant`,
    then :func:`~dtnmpc_cli.settings.build_settings`)."""
    plant = build_plant(spec, file)
    return LoadedPlant(plant, build_settings(spec, plant, file))


def with_overrides(settings: PlantSettings, overrides: Mapping[str, object]) -> LoadedPlant:
    """The plant file with some of its keys replaced, validated as the file is.

    Parameters
    ----------
    settings : PlantSettings
        The file's settings (they hold the validated file).
    overrides : mapping of str to value
        Key paths as in the file, e.g. ``{"controllers.dtnmpc.lambda": 0.01,
        "simulation.x0[0]": 0.5, "parameters.m": 0.11}``; the value ``None``
        removes a key (to switch ``controllers.flc.gains`` for ``poles``, say).

    Returns
    -------
    LoadedPlant
        A new model and settings, built again from the changed file.

    Raises
    ------
    SpecError
        With the file and the key path, exactly as a bad value in the file would.
    """
    data = settings.spec.model_dump(by_alias=True, exclude_none=True, mode="python")
    for key, value in overrides.items():
        head, _, name = str(key).partition(".")
        if head == "parameters" and name.split("[")[0] not in data.get("parameters", {}):
            raise SpecError(f"override key {key!r}: the file has no parameter {name!r}; its parameters are "
                            f"{', '.join(data.get('parameters', {})) or '(none)'}", file=settings.file, key=str(key))
        _set_key(data, key, value, settings.file)
    return plant_from_spec(spec_from_mapping(data, settings.file), settings.file)


def parse_set(item: str) -> tuple[str, object]:
    """``KEY=VALUE`` (a ``--set`` item) as a key path and a value, the value read as TOML.

    ``controllers.dtnmpc.lambda=0.01`` gives 0.01, ``simulation.x0=[0.5, 0]`` a list,
    ``simulation.integrator=rk45`` (not TOML: a bare word) the string ``"rk45"``. The
    value is validated when applied (:func:`with_overrides`), as the file's is.

    Raises
    ------
    SpecError
        When there is no ``=`` or no key.
    """
    import tomllib  # start-up time: only a run with --set reads one
    key, sep, raw = str(item).partition("=")
    if not sep or not key.strip():
        raise SpecError(f"{parameter('set')} {item!r}: give KEY=VALUE, e.g. controllers.dtnmpc.lambda=0.01")
    try:
        value = tomllib.loads(f"value = {raw.strip()}")["value"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # a bare word is a string: rk45, paper
    return key.strip(), value


def _set_key(data: dict, key: str, value, file: str) -> None:
    """Set ``a.b[2].c`` in nested dicts/lists (creating tables that are missing)."""
    parts: list = []
    for piece in str(key).split("."):
        m = re.fullmatch(r"([^\[\]]+)((?:\[\d+\])*)", piece)
        if not m:
            raise SpecError(f"override key {key!r} is not a key path such as controllers.dtnmpc.lambda",
                            file=file)
        parts.append(m.group(1))
        parts += [int(i) for i in re.findall(r"\[(\d+)\]", m.group(2))]
    node = data
    for i, part in enumerate(parts[:-1]):
        nxt = parts[i + 1]
        if isinstance(part, int):
            if not isinstance(node, list) or part >= len(node):
                raise SpecError(f"override key {key!r}: no entry [{part}] there", file=file, key=str(key))
            node = node[part]
        else:
            if not isinstance(node, dict):
                raise SpecError(f"override key {key!r}: {part!r} is not inside a table", file=file,
                                key=str(key))
            node = node.setdefault(part, [] if isinstance(nxt, int) else {})
    last = parts[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or last >= len(node):
            raise SpecError(f"override key {key!r}: no entry [{last}] there", file=file, key=str(key))
        node[last] = value
    elif not isinstance(node, dict):
        raise SpecError(f"override key {key!r}: {last!r} is not inside a table", file=file, key=str(key))
    elif value is None:
        node.pop(last, None)
    else:
        node[last] = value


def resolve_controllers(settings: PlantSettings, choice: str = "both") -> tuple[str, ...]:
    """The controllers to run: ``both`` means every one the file configures.

    Raises
    ------
    SpecError
        When a requested controller has no table in the file.
    """
    names = controller_names()
    present = tuple(c for c in names if getattr(settings.controllers, c) is not None)
    if choice == "both":
        return present
    if choice not in names:
        raise SpecError(f"unknown controller {choice!r}; choose dtnmpc, flc or both")
    if choice not in present:
        raise SpecError(f"{parameter('controller')} {choice} was asked for but the file has no "
                        f"[controllers.{choice}] table", file=settings.file, key=f"controllers.{choice}")
    return (choice,)


def simulation_settings(settings: PlantSettings, **overrides) -> SimulationSpec:
    """The plant file's ``[simulation]`` settings with some keys replaced, validated as the file's are.

    Parameters
    ----------
    settings : PlantSettings
    **overrides
        Keys of the table as the file spells them (``t_final``, ``dt``, ``integrator``,
        ``divergence_limit``, ...); None leaves a key as the file has it.

    Returns
    -------
    SimulationSpec
        To pass to :func:`~dtnmpc_cli.simulate.simulate` beside the plant and the law.

    Raises
    ------
    SpecError
        Naming the file and ``simulation.KEY``, worded as for a bad value in the file.
    """
    given = {k: v for k, v in overrides.items() if v is not None}
    if not given:
        return settings.simulation
    data = settings.simulation.model_dump(by_alias=True, exclude_none=True, mode="python")
    data.update(given)
    return validate_table(SimulationSpec, data, settings.file, "simulation")



def check_overrides(settings: PlantSettings, t_final, dt) -> None:
    """Refuse t_final / dt overrides that are not positive, finite and consistent."""
    sim = settings.simulation
    for flag, v in ((parameter("t_final"), t_final), (parameter("dt"), dt)):
        if v is not None and (not math.isfinite(v) or v <= 0):
            raise SpecError(f"{flag} must be a positive finite number, got {v}")
    tf = sim.t_final if t_final is None else t_final
    step = sim.dt if dt is None else dt
    if tf <= step:
        raise SpecError(f"t_final ({tf}) must be larger than dt ({step}); check {parameter('t_final')} and {parameter('dt')}")
    if tf / step > sim.max_steps:
        raise SpecError(f"t_final/dt = {tf / step:.3g} steps exceeds simulation.max_steps = "
                        f"{sim.max_steps}; raise dt or max_steps")
