"""The per-process cache of the parsed plant, its analysis and its designed laws, for every study.

A study's unit of work is a plain function of plain data (it pickles to worker
processes and Dask workers): the plant file's text, or its validated spec as a
mapping, travels, not a parsed plant. Each process parses, analyses and
designs once and keeps the result here, one plant at a time (a new plant
clears the cache). The parent process primes it with what it already has.

Every law comes with the fingerprint of the numeric code the batch simulator
runs for it (:func:`fingerprint`); compilation is deterministic
(:mod:`dtnmpc_cli.numeric`), so a worker whose fingerprint differs from the
parent's compiled something else and refuses to run (:func:`check_fingerprint`).
"""

from __future__ import annotations

import hashlib
import inspect
import json
from typing import Any

import numpy as np

from ..analysis import analyse
from ..controllers import design
from ..kernels import plant_kernels
from ..loader import read_plant_text, spec_from_mapping, spec_from_text
from ..setup import plant_from_spec
from ..stability import local_stability
from ..symbolic import SymbolicPlant

__all__ = ["plant_and_source", "source_key", "prime", "cached_plant", "compiled_law", "unstable_at_reference", "fingerprint",
           "check_fingerprint", "clear"]

#: {"key": source_key, "plant": SymbolicPlant, "analysis": Analysis, "laws": {(controller, dt): (law, fingerprint)}}
_ENTRY: dict[str, Any] = {}


def plant_and_source(source) -> tuple:
    """``((plant, settings), plant_source)`` of a study's plant: a file read once (its text is what
    the workers parse, the text validated), or a ``(plant, settings)`` pair and its validated spec
    as a mapping (keys replaced by :func:`~dtnmpc_cli.setup.with_overrides` travel with it)."""
    if isinstance(source, tuple) and len(source) == 2 and isinstance(source[0], SymbolicPlant):
        plant, settings = source
        return (plant, settings), settings.spec.model_dump(by_alias=True, exclude_none=True, mode="json")
    text = read_plant_text(source)
    return plant_from_spec(spec_from_text(text, str(source)), str(source)), text


def source_key(plant_source, file: str) -> tuple[str, str]:
    """(sha256 of the plant's source, file): the key of one plant in this process.

    Parameters
    ----------
    plant_source : str or dict
        The plant file's TOML text, or its validated spec as a mapping.
    file : str
    """
    text = plant_source if isinstance(plant_source, str) else json.dumps(plant_source, sort_keys=True, default=str)
    return (hashlib.sha256(text.encode()).hexdigest(), file)


def clear() -> None:
    """Forget the cached plant and its laws."""
    _ENTRY.clear()


def prime(plant_source, file: str, plant, analysis) -> None:
    """Let this process reuse an already parsed and analysed plant (the parent of a study);
    the analysis holds the plant's settings."""
    _ENTRY.clear()
    _ENTRY.update(key=source_key(plant_source, file), plant=plant, analysis=analysis, laws={})


def cached_plant(plant_source, file: str) -> tuple:
    """``(plant, analysis)`` of the plant source (``analysis.settings``: its settings), parsed and analysed on first use in this process."""
    key = source_key(plant_source, file)
    if _ENTRY.get("key") != key:
        spec = (spec_from_text(plant_source, file) if isinstance(plant_source, str)
                else spec_from_mapping(plant_source, file))
        plant, settings = plant_from_spec(spec, file)
        prime(plant_source, file, plant, analyse(plant, settings))  # one plant per process at a time
    return _ENTRY["plant"], _ENTRY["analysis"]


def compiled_law(plant_source, file: str, controller: str, dt: float | None = None) -> tuple:
    """``(plant, law, fingerprint)`` of one controller, designed on first use in this process.

    Parameters
    ----------
    plant_source : str or dict
    file : str
    controller : {"dtnmpc", "flc"}
    dt : float, optional
        Override of ``simulation.dt`` (it enters the DT-NMPC design).
    """
    plant, analysis = cached_plant(plant_source, file)
    laws = _ENTRY["laws"]
    if (controller, dt) not in laws:
        law = design(analysis, controller, dt=dt)
        laws[(controller, dt)] = (law, fingerprint(plant, law))
    law, mark = laws[(controller, dt)]
    return plant, law, mark


def unstable_at_reference(plant_source, file: str, controller: str, dt: float | None = None) -> bool:
    """Whether the nominal loop of ``controller`` is decided unstable at the reference (as sampled),
    computed once per process: the batch then counts any growth of a state at the end of a
    lane as "not at rest" (:class:`~dtnmpc_cli.steps.RestWatch`)."""
    plant, law, _ = compiled_law(plant_source, file, controller, dt)
    known = _ENTRY.setdefault("unstable", {})  # emptied with the entry when the plant changes
    if (controller, dt) not in known:
        known[(controller, dt)] = local_stability(plant, law, dt=dt).unstable_at_reference
    return known[(controller, dt)]


def fingerprint(plant, law) -> str:
    """A hash of the numeric code the batch simulator runs for this plant and law."""
    kern = plant_kernels(plant, "numpy")
    parts = [law.function("numpy"), kern.rhs, kern.rhs_jac, kern.output, kern.newton_update]
    h = hashlib.sha256()
    for fn in parts:
        if fn is None:
            h.update(b"-")
            continue
        try:
            h.update(inspect.getsource(fn).encode())
        except (OSError, TypeError):
            h.update(repr(fn.__code__.co_code).encode() + repr(fn.__code__.co_consts).encode())
    u_d = float(law.u_d) if np.ndim(law.u_d) == 0 else tuple(float(v) for v in np.ravel(law.u_d))  # m > 1: m values
    # the assembly of a law of several inputs: its weights are data, not code
    h.update(repr((u_d, bool(law.quasi_static), law.assembly)).encode())
    return h.hexdigest()


def check_fingerprint(mine: str, expected: str | None) -> None:
    """Refuse to run when this process compiled different code than the parent (``expected``).

    Raises
    ------
    RuntimeError
    """
    if expected is not None and mine != expected:
        raise RuntimeError("this worker compiled different code for the plant than the main process; "
                           "results would not be reproducible (are the dtnmpc and sympy versions the same?)")
