"""Parameter draws of a study: the ``--vary`` SPEC forms, their random streams and the checks.

SPEC forms: ``10%`` (uniform within +-10 % of nominal), ``0.09:0.12``
(uniform between the bounds), ``normal:0.104:0.005`` (normal, mean and
standard deviation).

Draws come from one random stream per parameter (keyed by the seed and the
parameter's declaration index), consumed in scenario order, so the numbers do
not depend on the chunk size, the number of workers, the backend or the order
of the ``--vary`` flags. A draw that makes a parameter non-finite, or one that is
positive in the model zero or negative, is refused before any run.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np

from ..errors import SpecError, parameter
from ..settings import PlantSettings
from ..spec import MonteCarloSpec
from ..symbolic import SymbolicPlant

__all__ = ["VarySpec", "parse_vary", "parse_vary_option", "draw_samples", "parameter_matrix", "VALIDATION_STREAM",
           "iter_parameter_chunks", "check_draws", "check_seed", "check_samples", "DEFAULT_SEED", "MAX_SAMPLES"]

#: The seed of a study when neither ``--seed`` nor ``montecarlo.seed`` is given.
DEFAULT_SEED = 0
#: The draw stream of ``tune --validate``: fresh plants, independent of the search's (stream 0).
VALIDATION_STREAM = 1


def _max_samples() -> int:
    """The one cap on the number of scenarios, for the file and the command line alike."""
    for meta in MonteCarloSpec.model_fields["samples"].metadata:
        if getattr(meta, "le", None) is not None:
            return int(meta.le)
    return 10_000_000  # pragma: no cover - the spec always states it


#: The most scenarios a study may have (``--samples`` and ``montecarlo.samples``).
MAX_SAMPLES = _max_samples()

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


@dataclass(frozen=True)
class VarySpec:
    """How one parameter is drawn.

    Attributes
    ----------
    name : str
    kind : {"uniform", "normal"}
    a, b : float
        Bounds (uniform) or mean and standard deviation (normal).
    text : str
        The SPEC as written.
    where : str
        Where it was written, for messages: ``--vary m=10%`` or ``montecarlo.vary.m``.
    file : str or None
        The plant file, when the SPEC comes from its ``[montecarlo]`` table.
    """

    name: str
    kind: str
    a: float
    b: float
    text: str
    where: str = ""
    file: str | None = None

    def describe(self) -> str:
        if self.kind == "uniform":
            return f"{self.name} ~ U({self.a:.6g}, {self.b:.6g})"
        return f"{self.name} ~ N({self.a:.6g}, {self.b:.6g}^2)"

    def draw(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """The next ``size`` draws from ``rng``, shape (size,)."""
        return rng.uniform(self.a, self.b, size) if self.kind == "uniform" else rng.normal(self.a, self.b, size)


def parse_vary(name: str, spec: str, plant: SymbolicPlant, where: str) -> VarySpec:
    """Parse one SPEC for parameter ``name``.

    Parameters
    ----------
    name, spec : str
    plant : SymbolicPlant
    where : str
        Named in error messages (``--vary m=10%`` or ``montecarlo.vary.m``); a key path
        that starts with ``montecarlo.`` also names the plant file.

    Raises
    ------
    SpecError
    """
    file = plant.file if where.startswith("montecarlo.") else None
    names = plant.parameter_names
    if name not in names:
        raise SpecError(f"unknown parameter {name!r}; the plant's parameters are "
                        f"{', '.join(names) or '(none)'}", key=where, file=plant.file)
    nominal = float(plant.parameter_values[names.index(name)])
    text = spec.strip().replace(" ", "")
    forms = "use 10% (uniform +-10 % of nominal), 0.09:0.12 (uniform bounds) or normal:MEAN:SD"
    m = re.fullmatch(rf"({_NUM})%", text)
    if m:
        pct = float(m.group(1))
        if not (0 < pct < 1e6) or not math.isfinite(pct):
            raise SpecError(f"the spread {spec!r} must be a positive percentage", key=where, file=plant.file)
        half = abs(nominal) * pct / 100.0
        if half == 0:
            raise SpecError(f"{name} is 0, so a percentage spread is empty; use bounds such as -0.1:0.1",
                            key=where, file=plant.file)
        return VarySpec(name, "uniform", nominal - half, nominal + half, spec, where, file)
    m = re.fullmatch(rf"({_NUM}):({_NUM})", text)
    if m:
        a, b = float(m.group(1)), float(m.group(2))
        if not (math.isfinite(a) and math.isfinite(b)) or a >= b:
            raise SpecError(f"the bounds {spec!r} need LOW:HIGH with LOW < HIGH", key=where, file=plant.file)
        return VarySpec(name, "uniform", a, b, spec, where, file)
    m = re.fullmatch(rf"normal:({_NUM}):({_NUM})", text, flags=re.IGNORECASE)
    if m:
        mu, sd = float(m.group(1)), float(m.group(2))
        if not (math.isfinite(mu) and math.isfinite(sd)) or sd <= 0:
            raise SpecError(f"{spec!r}: the standard deviation must be positive", key=where, file=plant.file)
        return VarySpec(name, "normal", mu, sd, spec, where, file)
    raise SpecError(f"cannot read the spread {spec!r}; {forms}", key=where, file=plant.file)


def parse_vary_option(option: str, plant: SymbolicPlant) -> VarySpec:
    """Parse ``NAME=SPEC`` from the command line."""
    if "=" not in option:
        raise SpecError(f"{parameter('vary')} {option!r} needs the form NAME=SPEC, e.g. m=10%")
    name, spec = option.split("=", 1)
    return parse_vary(name.strip(), spec, plant, f"{parameter('vary')} {option}")


def _streams(plant: SymbolicPlant, varies: Sequence[VarySpec], seed: int, stream: int = 0) -> list:
    """One generator per varied parameter, seeded by (seed, declaration index[, stream])."""
    return [(v, np.random.default_rng([int(seed), plant.parameter_names.index(v.name)]
                                      + ([int(stream)] if stream else []))) for v in varies]


def draw_samples(plant: SymbolicPlant, varies: Sequence[VarySpec], samples: int, seed: int,
                 stream: int = 0) -> dict[str, np.ndarray]:
    """Draw every varied parameter for all scenarios at once.

    One stream per parameter, seeded by (seed, declaration index), so the draws
    do not depend on how the scenarios are later split (:func:`iter_parameter_chunks`
    draws the same numbers chunk by chunk).

    Parameters
    ----------
    stream : int
        0 (the studies' draws), or another stream independent of it for the same seed
        (seeded by (seed, declaration index, stream)): ``tune --validate`` draws fresh
        plants from :data:`VALIDATION_STREAM`.

    Returns
    -------
    dict of str to numpy.ndarray of shape (samples,)
    """
    return {v.name: v.draw(rng, samples) for v, rng in _streams(plant, varies, seed, stream)}


def _unchecked_matrix(plant: SymbolicPlant, settings: PlantSettings, draws: dict[str, np.ndarray],
                      n: int) -> np.ndarray:
    # parameter_vector broadcasts arrays of draws as it does numbers
    cols = settings.simulated_parameters(plant, cast("Mapping[str, float]", draws))
    with np.errstate(all="ignore"):
        return np.column_stack([np.broadcast_to(np.asarray(c, dtype=float), (n,)) for c in cols])


def _bad_counts(plant: SymbolicPlant, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per parameter: how many rows are non-finite, and how many are <= 0 where nominal > 0."""
    nonfinite = (~np.isfinite(P)).sum(axis=0)
    positive = np.asarray(plant.parameter_values, dtype=float) > 0
    with np.errstate(invalid="ignore"):
        nonpositive = np.where(positive, (P <= 0).sum(axis=0), 0)
    return nonfinite, nonpositive


def _raise_bad(plant: SymbolicPlant, varies: Sequence[VarySpec], samples: int,
               nonfinite: np.ndarray, nonpositive: np.ndarray) -> None:
    for j, name in enumerate(plant.parameter_names):
        key, file = _where(plant, name, varies)
        if nonfinite[j]:
            raise SpecError(f"{int(nonfinite[j])} of {samples} samples make parameter {name!r} non-finite; "
                            "narrow the spread", key=key, file=file)
        if nonpositive[j]:
            raise SpecError(f"{int(nonpositive[j])} of {samples} samples make {name!r} <= 0 (nominal "
                            f"{plant.parameter_values[j]:.6g} > 0), which is not physical; narrow the spread"
                            + _derived_note(plant, name, varies), key=key, file=file)


def parameter_matrix(plant: SymbolicPlant, settings: PlantSettings, draws: dict[str, np.ndarray], samples: int,
                     varies: Sequence[VarySpec] = ()) -> np.ndarray:
    """All parameters of every scenario's plant, shape (samples, m); refuse non-physical draws.

    A draw is refused when a parameter that is positive in the model becomes
    zero or negative (a negative mass), or when any parameter becomes non-finite.

    Raises
    ------
    SpecError
        Naming the parameter, where its spread was given, the plant file and how
        many samples are affected.
    """
    P = _unchecked_matrix(plant, settings, draws, samples)
    _raise_bad(plant, varies, samples, *_bad_counts(plant, P))
    return P


def iter_parameter_chunks(plant: SymbolicPlant, settings: PlantSettings, varies: Sequence[VarySpec],
                          samples: int, seed: int, chunk: int) -> Iterator[tuple[int, int, np.ndarray]]:
    """Draw the scenarios' parameters chunk by chunk (the same numbers as :func:`draw_samples`).

    Yields
    ------
    lo, hi : int
        The chunk's scenarios are ``lo .. hi - 1``.
    P : numpy.ndarray, shape (hi - lo, m)
        Every parameter of those scenarios' plants (not checked; see :func:`check_draws`).
    """
    streams = _streams(plant, varies, seed)
    for lo in range(0, samples, chunk):
        hi = min(lo + chunk, samples)
        yield lo, hi, _unchecked_matrix(plant, settings, {v.name: v.draw(rng, hi - lo) for v, rng in streams}, hi - lo)


def check_draws(plant: SymbolicPlant, settings: PlantSettings, varies: Sequence[VarySpec], samples: int,
                seed: int, chunk: int) -> None:
    """Refuse non-physical draws over all ``samples`` scenarios, in bounded memory.

    Raises
    ------
    SpecError
        As :func:`parameter_matrix`, with the counts over every sample.
    """
    m = len(plant.parameter_names)
    nonfinite, nonpositive = np.zeros(m, dtype=np.int64), np.zeros(m, dtype=np.int64)
    for _, _, P in iter_parameter_chunks(plant, settings, varies, samples, seed, chunk):
        a, b = _bad_counts(plant, P)
        nonfinite += a
        nonpositive += b
    _raise_bad(plant, varies, samples, nonfinite, nonpositive)


def _where(plant: SymbolicPlant, name: str, varies: Sequence[VarySpec]) -> tuple[str, str | None]:
    """The key path and file to name for a bad draw of parameter ``name``."""
    for v in varies:
        if v.name == name:
            return (v.where or f"{parameter('vary')} {name}={v.text}"), v.file
    return f"parameters.{name}", plant.file


def _derived_note(plant: SymbolicPlant, name: str, varies: Sequence[VarySpec]) -> str:
    if any(v.name == name for v in varies):
        return ""
    varied = ", ".join(f"{v.name} ({v.where or parameter('vary')})" for v in varies)
    return f" ({name} is derived; it follows the varied {varied})" if varied else ""


def check_seed(seed) -> int:
    """A study's seed, checked: a whole number >= 0 (``--seed``, ``montecarlo.seed``).

    Raises
    ------
    SpecError
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SpecError(f"{parameter('seed')} must be a whole number >= 0, got {seed!r}")
    return int(seed)


def check_samples(samples, name: str = "samples") -> int:
    """A study's number of scenarios, checked: a whole number, 1 .. :data:`MAX_SAMPLES`.

    ``name`` is the parameter the messages name (``samples``, or ``validate`` for tune's
    fresh plants).

    Raises
    ------
    SpecError
    """
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)):
        raise SpecError(f"{parameter(name)} must be a whole number, got {samples!r}")
    if samples < 1:
        raise SpecError(f"{parameter(name)} must be at least 1, got {samples}")
    if samples > MAX_SAMPLES:
        raise SpecError(f"{parameter(name)} {samples} is above the limit of {MAX_SAMPLES} scenarios per study; "
                        "split the study into several seeds")
    return int(samples)
