"""Monte Carlo robustness studies: uncertain plant parameters, many closed-loop runs.

The controllers keep the nominal model; each scenario's simulated plant draws
the varied parameters (derived parameters follow). Draws come from one random
stream per parameter (keyed by the seed and the parameter's declaration
index), consumed in scenario order, so the numbers do not depend on the chunk
size, the number of workers, the backend or the order of the ``--vary`` flags.

Memory is bounded: scenarios are drawn, simulated and reduced to per-scenario
metrics in chunks whose size follows from a memory budget (given the number
of steps and of parameters); only the metrics, statuses and failure times of
every scenario are kept, plus a decimated output of the first
:data:`ENVELOPE_RUNS` scenarios for the envelope figure. When the full
trajectories of a chunk of at least :data:`MIN_TRAJECTORY_CHUNK` scenarios
would not fit the chunk's budget (long runs), the batch simulator runs in its
metrics-only mode (``keep="metrics"``: the metrics are accumulated in time
blocks, no trajectory is stored), so chunks stay large and the study fast. The memory a study
needs is estimated before it starts (:func:`plan_memory`) and a study that
would exceed the budget is refused. Chunks run through
:func:`dtnmpc_cli.studies.executor.run_tasks` (this process, local processes or Dask).

Every process compiles the same code from the same plant file (compilation is
deterministic, :mod:`dtnmpc_cli.numeric`); each chunk checks a fingerprint of
the parent's compiled code, so a worker can never silently compute different
numbers.

SPEC forms: ``10%`` (uniform within +-10 % of nominal), ``0.09:0.12``
(uniform between the bounds), ``normal:0.104:0.005`` (normal, mean and
standard deviation).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..batch import STATUS_CODES, STATUS_NAMES, simulate_batch
from ..controllers import has_virtual_input
from ..errors import AnalysisRefused, SpecError, parameter
from ..metrics import METRIC_NAMES
from ..spec import MonteCarloSpec
from ..symbolic import SymbolicPlant
from .cache import check_fingerprint, compiled_law, prime, unstable_at_reference
from .executor import capped_workers, check_executor_options, run_tasks

__all__ = ["VarySpec", "parse_vary", "parse_vary_option", "draw_samples", "parameter_matrix",
           "iter_parameter_chunks", "ControllerStudy", "MonteCarloResult", "MemoryPlan", "plan_memory",
           "run_montecarlo", "run_chunk", "study", "check_draws", "check_seed", "check_samples", "format_gib", "estimate_seconds", "DEFAULT_SEED", "DEFAULT_CHUNK", "MAX_SAMPLES",
           "DEFAULT_MEMORY_BUDGET_GIB", "ENVELOPE_RUNS", "MIN_TRAJECTORY_CHUNK",
           "LONG_STUDY_SCENARIO_STEPS"]

#: The seed of a study when neither ``--seed`` nor ``montecarlo.seed`` is given.
DEFAULT_SEED = 0
#: Largest chunk of scenarios simulated at once (the memory budget may make it smaller).
DEFAULT_CHUNK = 2000
#: Memory a study may use, GiB (beyond the interpreter's own, about 0.3 GiB per process).
DEFAULT_MEMORY_BUDGET_GIB = 2.0
#: The envelope figure uses the decimated outputs of the first this-many scenarios.
ENVELOPE_RUNS = 2000
_ENVELOPE_POINTS = 400
#: Working memory of one chunk per process, bytes: the chunk size is chosen to stay below it.
_CHUNK_WORK_BYTES = 256 * 2 ** 20
#: Float arrays of shape (chunk, steps + 1) alive at the peak of one chunk: the batch
#: simulator's y, u, v and the metrics' temporaries (measured with tracemalloc, rounded up).
_TRAJECTORY_ARRAYS = 12
#: Below this many scenarios per chunk with full trajectories, chunks run metrics-only instead.
MIN_TRAJECTORY_CHUNK = 256
#: Metrics-only mode: float arrays of shape (chunk, block + 1) alive at the peak of one block
#: (the simulator's three buffers and the metrics' temporaries, rounded up).
_BLOCK_ARRAYS = 16
#: Metrics-only mode: float arrays of shape (steps + 1,) per process (times, reference, u_d, u_ss).
_TIME_ARRAYS = 6
#: Metrics-only mode: the time block, samples (smaller for very large chunks).
_MIN_BLOCK, _MAX_BLOCK = 256, 4096
#: Bytes kept per scenario and controller: status, failure time, every metric.
_KEPT_BYTES = 1 + 8 + 8 * len(METRIC_NAMES)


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


def _streams(plant: SymbolicPlant, varies: Sequence[VarySpec], seed: int) -> list:
    """One generator per varied parameter, seeded by (seed, declaration index)."""
    return [(v, np.random.default_rng([int(seed), plant.parameter_names.index(v.name)])) for v in varies]


def draw_samples(plant: SymbolicPlant, varies: Sequence[VarySpec], samples: int, seed: int
                 ) -> dict[str, np.ndarray]:
    """Draw every varied parameter for all scenarios at once.

    One stream per parameter, seeded by (seed, declaration index), so the draws
    do not depend on how the scenarios are later split (:func:`iter_parameter_chunks`
    draws the same numbers chunk by chunk).

    Returns
    -------
    dict of str to numpy.ndarray of shape (samples,)
    """
    return {v.name: v.draw(rng, samples) for v, rng in _streams(plant, varies, seed)}


def _matrix(plant: SymbolicPlant, draws: dict[str, np.ndarray], n: int) -> np.ndarray:
    cols = plant.parameter_vector(draws, base=plant.plant_parameter_values)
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


def parameter_matrix(plant: SymbolicPlant, draws: dict[str, np.ndarray], samples: int,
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
    P = _matrix(plant, draws, samples)
    _raise_bad(plant, varies, samples, *_bad_counts(plant, P))
    return P


def iter_parameter_chunks(plant: SymbolicPlant, varies: Sequence[VarySpec], samples: int, seed: int,
                          chunk: int) -> Iterator[tuple[int, int, np.ndarray]]:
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
        yield lo, hi, _matrix(plant, {v.name: v.draw(rng, hi - lo) for v, rng in streams}, hi - lo)


def check_draws(plant: SymbolicPlant, varies: Sequence[VarySpec], samples: int, seed: int,
                chunk: int) -> None:
    """Refuse non-physical draws over all ``samples`` scenarios, in bounded memory.

    Raises
    ------
    SpecError
        As :func:`parameter_matrix`, with the counts over every sample.
    """
    m = len(plant.parameter_names)
    nonfinite, nonpositive = np.zeros(m, dtype=np.int64), np.zeros(m, dtype=np.int64)
    for _, _, P in iter_parameter_chunks(plant, varies, samples, seed, chunk):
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


# ---- results ----------------------------------------------------------------------------------

def _short(arr) -> str:
    a = np.asarray(arr)
    return f"array{a.shape}"


@dataclass(eq=False, repr=False)
class ControllerStudy:
    """One controller over all scenarios.

    Attributes
    ----------
    controller : str
        ``"dtnmpc"`` or ``"flc"``.
    status : numpy.ndarray of int8, shape (N,)
        Index into :data:`~dtnmpc_cli.batch.STATUS_NAMES` (0 is ``"ok"``).
    metrics : dict of str to numpy.ndarray of shape (N,), or (N, m) for m > 1 inputs
        Every metric of every scenario (for m channels, column i of channel i: output i's
        metrics, input i's metrics); NaN where undefined. Failed runs keep what
        their partial trajectory defines (the CSV shows it); the percentiles leave
        them out.
    fail_time : numpy.ndarray, shape (N,)
        Time of each failure, s (NaN for runs that did not fail).
    t : numpy.ndarray, shape (T,)
        Decimated sample times for the envelope.
    y : numpy.ndarray, shape (K, T), or (K, T, m)
        Decimated outputs of the first K = min(N, ENVELOPE_RUNS) scenarios (NaN after a failure).
    r : numpy.ndarray, shape (T,), or (T, m)
        The reference at ``t``.
    """

    controller: str
    status: np.ndarray
    metrics: dict[str, np.ndarray]
    fail_time: np.ndarray
    t: np.ndarray
    y: np.ndarray
    r: np.ndarray

    def __repr__(self) -> str:
        return (f"ControllerStudy(controller={self.controller!r}, runs={len(self.status)}, "
                f"failed={int((self.status != 0).sum())}, envelope={_short(self.y)})")

    @property
    def ok(self) -> np.ndarray:
        """Runs that did not fail, bool array of shape (N,)."""
        return self.status == STATUS_CODES["ok"]

    @property
    def channels(self) -> int:
        """m, the number of output (and input) channels of each metric."""
        first = next(iter(self.metrics.values()), None)
        return 1 if first is None or np.ndim(first) == 1 else int(np.shape(first)[1])

    def shares(self) -> dict[str, float]:
        """Shares of runs that settled, did not settle and failed (each run counted once).

        With several outputs a run settled when every output settled.
        """
        n = len(self.status)
        ok = self.ok
        finite = np.isfinite(self.metrics["settling_time_s"])
        settled = ok & (finite if finite.ndim == 1 else finite.all(axis=1))
        return {"settled": float(settled.sum()) / n, "not_settled": float((ok & ~settled).sum()) / n,
                "failed": float((~ok).sum()) / n}

    def failures(self) -> dict[str, int]:
        """Number of failed runs per failure status."""
        return {name: int((self.status == code).sum()) for code, name in enumerate(STATUS_NAMES)
                if code and (self.status == code).any()}

    def values(self, key: str, channel: int | None = None) -> np.ndarray:
        """Metric ``key`` over the runs that did not fail and define it, shape (n,).

        ``channel``: which output/input channel, for m > 1 (required there).
        """
        vals = self.metrics[key]
        if vals.ndim == 2:
            if channel is None:
                raise ValueError(f"the study has {vals.shape[1]} channels: give the channel of {key!r}")
            vals = vals[:, channel]
        vals = vals[self.ok]
        return vals[np.isfinite(vals)]

    def percentiles(self, key: str, channel: int | None = None) -> dict | None:
        """p5 / p50 / p95 of metric ``key`` (of output/input ``channel`` for m > 1) over the runs
        that did not fail and define it.

        Returns
        -------
        dict or None
            ``{"p5", "p50", "p95", "n"}`` (``n`` the number of runs used), None when no run counts.
        """
        vals = self.values(key, channel)
        if vals.size == 0:
            return None
        p5, p50, p95 = np.percentile(vals, [5, 50, 95])
        return {"p5": float(p5), "p50": float(p50), "p95": float(p95), "n": int(vals.size)}

    def failed_share(self, t: np.ndarray) -> np.ndarray:
        """Share of all N runs that have failed by each time in ``t`` (shape (T,))."""
        times = np.sort(self.fail_time[np.isfinite(self.fail_time)])
        return np.searchsorted(times, np.asarray(t, dtype=float), side="right") / max(len(self.status), 1)


@dataclass(eq=False, repr=False)
class MonteCarloResult:
    """A whole Monte Carlo study.

    Attributes
    ----------
    plant : SymbolicPlant
        The nominal plant (the controllers' model).
    samples : int
        N, the number of scenarios.
    seed : int
    varies : tuple of VarySpec
        The varied parameters, in the order given.
    results : list of ControllerStudy
        One per controller.
    backend : str
        Where the chunks ran (``local``, ``2 local processes``, ``dask tcp://...``).
    warnings : list of str
        Warnings about the study (a lowered worker count); the parameters they name are
        marked (:func:`dtnmpc_cli.errors.parameter`): :func:`dtnmpc_cli.errors.name_parameters`
        shows them as text, the command line as its flags.
    chunk_size : int
        Scenarios per chunk actually used.
    memory_estimate : int
        Bytes the study was estimated to need before it ran.

    The scenarios' parameters are not stored (they can be large); :attr:`parameters`
    and :attr:`draws` redraw them from the seed.
    """

    plant: SymbolicPlant
    samples: int
    seed: int
    varies: tuple[VarySpec, ...]
    results: list[ControllerStudy]
    backend: str = "local"
    warnings: list[str] = field(default_factory=list)
    chunk_size: int = DEFAULT_CHUNK
    memory_estimate: int = 0

    def __repr__(self) -> str:
        return (f"MonteCarloResult(plant={self.plant.name!r}, samples={self.samples}, seed={self.seed}, "
                f"varies=[{', '.join(v.describe() for v in self.varies)}], "
                f"controllers={[r.controller for r in self.results]}, backend={self.backend!r})")

    @property
    def draws(self) -> dict[str, np.ndarray]:
        """The varied parameters of every scenario, {name: shape (N,)} (redrawn from the seed)."""
        return draw_samples(self.plant, self.varies, self.samples, self.seed)

    @property
    def parameters(self) -> np.ndarray:
        """Every parameter of every scenario's plant, shape (N, m) (redrawn from the seed)."""
        return _matrix(self.plant, self.draws, self.samples)

    def parameter_chunks(self) -> Iterator[tuple[int, int, np.ndarray]]:
        """:func:`iter_parameter_chunks` of this study (bounded memory)."""
        return iter_parameter_chunks(self.plant, self.varies, self.samples, self.seed, self.chunk_size)


# ---- memory ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class MemoryPlan:
    """How a study is split, and the memory it is estimated to need.

    Attributes
    ----------
    chunk : int
        Scenarios per chunk.
    keep : {"trajectories", "metrics"}
        Whether chunks store full trajectories or only accumulate metrics (long runs).
    block : int
        Samples per time block in the metrics-only mode (``steps + 1`` otherwise).
    kept : int
        Bytes kept for the whole study (per-scenario metrics, statuses, envelope).
    per_process : int
        Bytes of one chunk's working memory in one process.
    processes : int
        Processes that each hold a chunk.
    total : int
        The estimate, bytes.
    """

    chunk: int
    kept: int
    per_process: int
    processes: int
    total: int
    keep: str = "trajectories"
    block: int = 0


def format_gib(n: float) -> str:
    """A number of bytes as GiB with two decimals, as memory messages print it (``1.50 GiB``)."""
    return f"{n / 2 ** 30:.2f} GiB"


def plan_memory(samples: int, controllers: int, steps: int, parameters: int, *, processes: int = 1,
                chunk_size: int = DEFAULT_CHUNK, budget_gib: float = DEFAULT_MEMORY_BUDGET_GIB,
                keep: str | None = None, channels: int = 1) -> MemoryPlan:
    """Choose the chunk size and estimate the memory of a study; refuse one beyond the budget.

    Parameters
    ----------
    samples, controllers, steps, parameters : int
        N, the controllers run, closed-loop steps per run, parameters per plant.
    processes : int
        Processes simulating at the same time (each holds one chunk).
    chunk_size : int
        The largest chunk wanted.
    budget_gib : float
        The memory budget, GiB.
    keep : {"trajectories", "metrics"}, optional
        Force a mode; default: full trajectories unless a chunk of
        min(chunk_size, samples, MIN_TRAJECTORY_CHUNK) scenarios would not fit.
    channels : int
        m, the inputs (and outputs) of the plant: trajectories, metrics and envelope
        hold m channels each.

    Raises
    ------
    SpecError
        When the estimate exceeds the budget (with the estimate and what to change).
    """
    envelope_t = min(steps + 1, _ENVELOPE_POINTS + 1)
    want = int(max(1, min(chunk_size, samples)))
    mc = int(max(1, channels))
    per_trajectory = (steps + 1) * 8 * _TRAJECTORY_ARRAYS * mc + parameters * 8 * 3
    chunk = int(max(1, min(want, _CHUNK_WORK_BYTES // per_trajectory)))
    if keep is None:
        keep = "trajectories" if chunk >= min(want, MIN_TRAJECTORY_CHUNK) else "metrics"
    if keep not in ("trajectories", "metrics"):
        raise ValueError(f"keep must be 'trajectories' or 'metrics', not {keep!r}")
    if keep == "trajectories":
        per_scenario, block, fixed = per_trajectory, steps + 1, 0
    else:
        # the block shrinks (down to _MIN_BLOCK) before the chunk does
        block = _CHUNK_WORK_BYTES // (want * 8 * _BLOCK_ARRAYS * mc) - 1
        block = int(max(_MIN_BLOCK, min(_MAX_BLOCK, steps + 1, block)))
        per_scenario = (block + 1) * 8 * _BLOCK_ARRAYS * mc + envelope_t * 8 * 2 * mc + parameters * 8 * 3
        chunk = int(max(1, min(want, _CHUNK_WORK_BYTES // per_scenario)))
        fixed = (steps + 1) * 8 * _TIME_ARRAYS
    kept_bytes = 1 + 8 + 8 * len(METRIC_NAMES) * mc  # _KEPT_BYTES for one channel
    kept = (samples * controllers * kept_bytes + 3 * samples * 8
            + min(samples, ENVELOPE_RUNS) * envelope_t * 8 * controllers * 2 * mc)
    in_flight = 2 * processes * chunk * (parameters * 8 + kept_bytes)
    per_process = chunk * per_scenario + fixed
    total = kept + in_flight + processes * per_process
    budget = budget_gib * 2 ** 30
    if total > budget:
        hints = []
        if per_process > budget / 2:
            need = per_scenario if keep == "trajectories" else fixed
            hints.append(f"fewer steps per run (a shorter {parameter('t_final')} or a larger {parameter('dt')}: one run of "
                         f"{steps} steps needs {format_gib(need)})")
        if kept > budget / 4:
            hints.append(f"fewer {parameter('samples')}")
            if controllers > 1:
                hints.append(f"one {parameter('controller')}")
        if processes > 1:
            hints.append(f"fewer {parameter('workers')}")
        hints.append(f"a larger {parameter('memory_budget_gib')} if the machine has the memory")
        raise SpecError(f"this study needs an estimated {format_gib(total)} of memory ({format_gib(kept)} kept for "
                        f"{samples} samples x {controllers} controller(s), {format_gib(per_process)} per chunk of "
                        f"{chunk} scenarios x {processes} process(es)), above the memory budget of "
                        f"{budget_gib:g} GiB; use " + ", or ".join(hints))
    return MemoryPlan(chunk, kept, per_process, processes, total, keep, block)


# ---- the unit of work, the same for every backend -------------------------------------------

def run_chunk(plant_text: str, file: str, controller: str, parameters: np.ndarray,
              t_final: float | None, dt: float | None, progress=None, *, first_index: int = 0,
              envelope_runs: int = ENVELOPE_RUNS, fingerprint: str | None = None,
              keep: str = "trajectories", block: int = _MAX_BLOCK) -> dict:
    """Simulate one chunk of scenarios and reduce it to per-scenario metrics.

    A plain function of plain data, so that it pickles to worker processes and
    Dask workers: the plant file's text travels, not a path.

    Parameters
    ----------
    plant_text, file : str
        The plant file's text and name.
    controller : {"dtnmpc", "flc"}
    parameters : numpy.ndarray, shape (n, m)
        The chunk's scenarios.
    t_final, dt : float, optional
    progress : callable, optional
        Passed to the batch simulator.
    first_index : int
        Index of the chunk's first scenario in the study.
    envelope_runs : int
        Scenarios ``0 .. envelope_runs - 1`` of the study return their decimated output.
    fingerprint : str, optional
        The parent's :func:`~dtnmpc_cli.studies.cache.fingerprint`; a worker whose compiled code differs refuses to run.
    keep : {"trajectories", "metrics"}
        Simulate with full trajectories, or in the batch simulator's metrics-only mode
        (the same metrics, sums to the last digits; for long runs).
    block : int
        Samples per time block in the metrics-only mode.

    Returns
    -------
    dict
        ``status`` (n,), ``metrics`` {name: (n,)}, ``fail_time`` (n,), ``t`` (T,),
        ``y`` (k, T) for the chunk's scenarios below ``envelope_runs``, ``r`` (T,);
        for m > 1 inputs the metrics are (n, m), y (k, T, m) and r (T, m).
    """
    from ..setup import simulation_settings
    plant, law, mine = compiled_law(plant_text, file, controller, dt)
    check_fingerprint(mine, fingerprint)
    settings = simulation_settings(plant, t_final=t_final, dt=dt)
    watch = unstable_at_reference(plant_text, file, controller, dt)  # the nominal loop's verdict
    k = max(0, min(len(parameters), envelope_runs - first_index))
    if keep == "metrics":
        steps = max(1, int(round(float(settings.t_final) / float(settings.dt))))
        lean = simulate_batch(plant, law, parameters, settings=settings, progress=progress,
                              keep="metrics", block_samples=block, unstable_at_reference=watch,
                              stride=max(1, math.ceil((steps + 1) / _ENVELOPE_POINTS)))
        out = {"status": lean.status, "metrics": lean.metrics, "fail_time": lean.fail_time,
               "t": lean.t, "y": lean.y[:k].copy(), "r": lean.r}
        del lean
        return out
    traj = simulate_batch(plant, law, parameters, settings=settings, progress=progress, unstable_at_reference=watch)
    metrics = traj.measure(has_virtual_input(controller))  # m > 1: (n, m) per channel
    stride = max(1, math.ceil(len(traj.t) / _ENVELOPE_POINTS))
    y, r = (traj.y[..., 0], traj.r[:, 0]) if plant.m == 1 else (traj.y, traj.r)
    out = {"status": traj.status, "metrics": metrics, "fail_time": traj.fail_time,
           "t": traj.t[::stride].copy(), "y": y[:k, ::stride].copy(), "r": r[::stride].copy()}
    del traj
    return out


def _combine(controller: str, parts: list[dict]) -> ControllerStudy:
    """Concatenate chunk results, freeing each chunk's arrays as they are copied."""
    status = np.concatenate([p.pop("status") for p in parts])
    fail_time = np.concatenate([p.pop("fail_time") for p in parts])
    metrics = {}
    for key in list(parts[0]["metrics"]):
        metrics[key] = np.concatenate([p["metrics"].pop(key) for p in parts])
    y = np.concatenate([p.pop("y") for p in parts])
    return ControllerStudy(controller=controller, status=status, metrics=metrics, fail_time=fail_time,
                           t=parts[0]["t"], y=y, r=parts[0]["r"])


class _ChunkTasks:
    """The tasks of a study, generated lazily in scenario order (each chunk drawn once)."""

    def __init__(self, plant, varies, samples, seed, chunk, controllers, plant_text, t_final, dt,
                 fingerprints, keep="trajectories", block=_MAX_BLOCK, step_progress=None):
        self.args = (plant, varies, samples, seed, chunk)
        self.keep, self.block = keep, block
        # in this process only (a callable does not travel to workers): progress within each chunk
        self.step_progress = step_progress
        self.controllers = list(controllers)
        self.plant_text, self.file = plant_text, plant.file
        self.t_final, self.dt = t_final, dt
        self.fingerprints = fingerprints
        self.n_chunks = -(-samples // chunk)

    def __len__(self) -> int:
        return self.n_chunks * len(self.controllers)

    def __iter__(self):
        i = 0
        for lo, _, P in iter_parameter_chunks(*self.args):
            for c in self.controllers:
                prog = None
                if self.step_progress is not None:
                    prog = (lambda done, total, i=i: self.step_progress((i + done / max(total, 1)) / len(self)))
                yield (self.plant_text, self.file, c, P, self.t_final, self.dt, prog, lo, ENVELOPE_RUNS,
                       self.fingerprints[c], self.keep, self.block)
                i += 1


def _run_chunk_task(plant_text, file, controller, parameters, t_final, dt, progress, first_index,
                    envelope_runs, fingerprint, keep="trajectories", block=_MAX_BLOCK) -> dict:
    return run_chunk(plant_text, file, controller, parameters, t_final, dt, progress,
                     first_index=first_index, envelope_runs=envelope_runs, fingerprint=fingerprint,
                     keep=keep, block=block)


def check_seed(seed) -> int:
    """A study's seed, checked: a whole number >= 0 (``--seed``, ``montecarlo.seed``).

    Raises
    ------
    SpecError
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SpecError(f"{parameter('seed')} must be a whole number >= 0, got {seed!r}")
    return int(seed)


def check_samples(samples) -> int:
    """A study's number of scenarios, checked: a whole number, 1 .. :data:`MAX_SAMPLES`.

    Raises
    ------
    SpecError
    """
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)):
        raise SpecError(f"{parameter('samples')} must be a whole number, got {samples!r}")
    if samples < 1:
        raise SpecError(f"{parameter('samples')} must be at least 1, got {samples}")
    if samples > MAX_SAMPLES:
        raise SpecError(f"{parameter('samples')} {samples} is above the limit of {MAX_SAMPLES} scenarios per study; "
                        "split the study into several seeds")
    return int(samples)


def run_montecarlo(plant: SymbolicPlant, plant_text: str, controllers: Sequence[str], samples: int,
                   varies: Sequence[VarySpec], seed: int = DEFAULT_SEED, *, workers: int | None = None,
                   scheduler: str | None = None, chunk_size: int = DEFAULT_CHUNK,
                   t_final: float | None = None, dt: float | None = None,
                   progress: Callable[[float], None] | None = None, analysis=None,
                   memory_budget_gib: float = DEFAULT_MEMORY_BUDGET_GIB,
                   notice: Callable[[str], None] | None = None) -> MonteCarloResult:
    """Run a Monte Carlo study.

    Parameters
    ----------
    plant : SymbolicPlant
        The parsed plant (for validation and sampling).
    plant_text : str
        The plant file's text (sent to workers).
    controllers : sequence of str
    samples : int
        N, 1 .. :data:`MAX_SAMPLES`.
    varies : sequence of VarySpec
    seed : int
        >= 0.
    workers : int, optional
        Local worker processes (None or 1: this process); capped at the cores, with a warning.
    scheduler : str, optional
        Address of a running Dask distributed scheduler (``tcp://host:8786``); not with ``workers``.
    chunk_size : int
        The largest number of scenarios per chunk (the memory plan may lower it).
    progress : callable, optional
        ``progress(fraction_done)``.
    analysis : Analysis, optional
        The plant's analysis, if the caller has it (saves redoing it here).
    memory_budget_gib : float
        Refuse a study estimated to need more (see :func:`plan_memory`).
    notice : callable, optional
        ``notice(text)`` receives, before the work starts, an estimate of the wall time of a
        long study (one of more than :data:`LONG_STUDY_SCENARIO_STEPS` scenario-steps).

    Returns
    -------
    MonteCarloResult

    Raises
    ------
    SpecError
        Bad input, or a study beyond the memory budget.
    """
    samples = check_samples(samples)
    seed = check_seed(seed)
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise SpecError(f"the chunk size must be at least 1, got {chunk_size}")
    if not (isinstance(memory_budget_gib, (int, float)) and math.isfinite(memory_budget_gib)
            and memory_budget_gib > 0):
        raise SpecError(f"{parameter('memory_budget_gib')} must be a positive number of GiB, got {memory_budget_gib}")
    check_executor_options(workers, scheduler)
    warnings: list[str] = []
    workers, note = capped_workers(workers)
    if note:
        warnings.append(note)
    sim = plant.spec.simulation
    steps = max(1, int(round(float(sim.t_final if t_final is None else t_final)
                             / float(sim.dt if dt is None else dt))))
    processes = workers if (workers or 1) > 1 else 1
    plan = plan_memory(samples, len(controllers), steps, len(plant.parameter_names), processes=processes,
                       chunk_size=int(chunk_size), budget_gib=float(memory_budget_gib), channels=plant.m)
    check_draws(plant, varies, samples, seed, plan.chunk)
    if analysis is not None:
        prime(plant_text, plant.file, plant, analysis)
    fingerprints = {c: compiled_law(plant_text, plant.file, c, dt)[2] for c in controllers}
    if notice is not None and samples * steps * len(controllers) > LONG_STUDY_SCENARIO_STEPS:
        seconds = estimate_seconds(plant, plant_text, controllers, samples, seed, varies, steps, plan,
                                   t_final, dt, processes if scheduler is None else None)
        notice(f"this study runs {samples} x {len(controllers)} runs of {steps} steps "
               f"({samples * steps * len(controllers):.3g} scenario-steps, {plan.keep} mode, "
               f"chunks of {plan.chunk}): estimated {_duration(seconds)} of wall time")
    local = scheduler is None and not ((workers or 1) > 1 and -(-samples // plan.chunk) * len(controllers) > 1)
    tasks = _ChunkTasks(plant, tuple(varies), samples, seed, plan.chunk, controllers, plant_text, t_final,
                        dt, fingerprints, plan.keep, plan.block,
                        step_progress=progress if (local and progress is not None) else None)
    if scheduler is not None:
        backend = f"dask {scheduler}"
    elif (workers or 1) > 1 and len(tasks) > 1:
        backend = f"{workers} local processes"
    else:
        backend = "local"
    parts = run_tasks(_run_chunk_task, tasks, workers=workers, scheduler=scheduler,
                      progress=None if progress is None else (lambda done, total: progress(done / total)))
    C = len(controllers)
    results = [_combine(c, parts[i::C]) for i, c in enumerate(controllers)]
    del parts
    return MonteCarloResult(plant, samples, seed, tuple(varies), results, backend, warnings, plan.chunk,
                            plan.total)


#: Studies above this many scenario-steps (all controllers) get a time estimate before they run.
LONG_STUDY_SCENARIO_STEPS = 2e8
_PROBE_STEPS = 200


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"about {seconds:.0f} s"
    if seconds < 5400:
        return f"about {seconds / 60:.0f} min"
    return f"about {seconds / 3600:.1f} h"


def estimate_seconds(plant: SymbolicPlant, plant_text: str, controllers: Sequence[str], samples: int,
                     seed: int, varies: Sequence[VarySpec], steps: int, plan: MemoryPlan,
                     t_final: float | None, dt: float | None, processes: int | None) -> float:
    """Wall time of a study, from timing :data:`_PROBE_STEPS` steps of one full chunk per controller.

    The batch simulator's cost per step is about constant for a given chunk, so the
    estimate is the probe's time per step x steps x chunks, divided among the local
    processes (for a Dask cluster, whose size is not known here, one process is assumed).
    """
    import time

    from ..setup import simulation_settings
    _, _, P = next(iter_parameter_chunks(plant, varies, samples, seed, plan.chunk))
    sim = plant.spec.simulation
    step_dt = float(sim.dt if dt is None else dt)
    probe = min(steps, _PROBE_STEPS)
    settings = simulation_settings(plant, t_final=probe * step_dt, dt=step_dt)
    total = 0.0
    for c in controllers:
        _, law, _ = compiled_law(plant_text, plant.file, c, dt)
        start = time.perf_counter()
        simulate_batch(plant, law, P, settings=settings, keep=plan.keep,
                       block_samples=max(1, min(plan.block, probe + 1)))
        total += (time.perf_counter() - start) / probe * steps * -(-samples // plan.chunk)
    return total / max(1, processes or 1)


def study(path, samples: int | None = None, seed: int | None = None, vary: Sequence[str] = (),
          controller: str = "both", *, workers: int | None = None, scheduler: str | None = None,
          chunk_size: int = DEFAULT_CHUNK, t_final: float | None = None, dt: float | None = None,
          progress: Callable[[float], None] | None = None,
          memory_budget_gib: float = DEFAULT_MEMORY_BUDGET_GIB,
          notice: Callable[[str], None] | None = None) -> MonteCarloResult:
    """A Monte Carlo study of a plant file, as ``dtnmpc montecarlo`` runs it.

    Parameters
    ----------
    path : str or path-like
        The plant file.
    samples, seed : int, optional
        Default: the file's ``[montecarlo]`` table (seed 0 when neither gives one).
    vary : sequence of str
        ``NAME=SPEC`` items; they extend or override the file's ``montecarlo.vary``.
    controller : {"both", "dtnmpc", "flc"}
    workers, scheduler, chunk_size, t_final, dt, progress, memory_budget_gib, notice
        As for :func:`run_montecarlo`.

    Raises
    ------
    SpecError
        Bad input (exit 2 on the command line).
    AnalysisError
        When the plant cannot be controlled.
    """
    from ..analysis import analyse
    from ..loader import read_plant_text, spec_from_text
    from ..setup import check_overrides, resolve_controllers
    from ..symbolic import build_plant
    if seed is not None:
        check_seed(seed)
    if samples is not None:
        check_samples(samples)
    check_executor_options(workers, scheduler)
    text = read_plant_text(path)  # read once: the text validated is the text the workers get
    plant = build_plant(spec_from_text(text, str(path)), str(path))
    check_overrides(plant, t_final, dt)
    mc = plant.spec.montecarlo
    n = samples if samples is not None else mc.samples
    if n is None:
        raise SpecError(f"give {parameter('samples')} N (or montecarlo.samples in the plant file)")
    check_samples(n)
    specs = {name: parse_vary(name, s, plant, f"montecarlo.vary.{name}") for name, s in mc.vary.items()}
    for option in vary:
        v = parse_vary_option(option, plant)
        specs[v.name] = v
    if not specs:
        raise SpecError(f"nothing to vary: give {parameter('vary')} NAME=SPEC (e.g. m=10%) or a [montecarlo] vary table")
    names = resolve_controllers(plant, controller)
    analysis = analyse(plant)
    if analysis.failure is not None:
        raise AnalysisRefused(plant.file, plant.name, analysis.failure)  # names the file, as simulate does
    s = seed if seed is not None else (mc.seed if mc.seed is not None else DEFAULT_SEED)
    return run_montecarlo(plant, text, names, n, list(specs.values()), s, workers=workers,
                          scheduler=scheduler, chunk_size=chunk_size, t_final=t_final, dt=dt,
                          progress=progress, analysis=analysis, memory_budget_gib=memory_budget_gib,
                          notice=notice)


