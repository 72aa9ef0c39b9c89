"""Region-of-attraction maps: from which initial states does each closed loop settle?

One or two states are gridded (``theta=-pi:pi:101``); every other state stays
at the file's x0. Every cell is one closed-loop run from that initial state,
simulated as a lane of the batch simulator (:func:`~dtnmpc_cli.batch.simulate_batch`)
with the controllers designed once from the file, and reduced to the run's
status and metrics. A cell's verdict is what ``dtnmpc simulate`` gives for
the file with that x0:

- ``settled``: status ok and the settling time (2 % band) is defined;
- ``not settled``: status ok, but the output is outside the band at the end;
- failed: the run's failure word (``diverged``, ``singular``, ...). A cell
  whose x0 lies on the singular set, where the decoupling term vanishes (the
  file's analysis would refuse that x0), is ``singular`` at t = 0.

For a square plant of m > 1 inputs and outputs a cell settled when every
output settled; its ``settling_time_s`` is the largest of the outputs'
(``simulate`` reports them per output), and the singular set is where the
decoupling matrix A(x) loses rank by the analysis's numeric rank test. The
per-channel metrics are kept too, keyed ``<output>_<metric>`` and
``<input>_<metric>`` as the Monte Carlo CSV names them.

Chunks of cells run in this process, in local worker processes or on a Dask
scheduler through :mod:`dtnmpc_cli.studies.executor`; the lanes of the batch
simulator are independent, so the map is bit-identical for any worker count
or chunk size.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..analysis import Sampler, analyse, evaluate_with_scale, finite_scale, ranks_at
from ..batch import STATUS_CODES, STATUS_NAMES, simulate_batch
from ..controllers import CONTROLLERS, controller_label, has_virtual_input
from ..equilibrium import find_equilibrium
from ..errors import AnalysisError, AnalysisRefused, ExpressionError, SpecError, parameter
from ..expressions import UnknownNameError, parse_expression
from ..metrics import INPUT_METRIC_NAMES, METRIC_NAMES, OUTPUT_METRIC_NAMES
from ..numeric import compile_exprs
from ..settings import PlantSettings
from ..setup import check_overrides, resolve_controllers, simulation_settings
from ..symbolic import SymbolicPlant
from .cache import cached_plant, check_fingerprint, compiled_law, plant_and_source, prime, unstable_at_reference
from .executor import capped_workers, check_executor_options, run_tasks, scheduler_workers
from .memory import format_gib as gib
from .memory import study_plan

__all__ = ["GridAxis", "parse_grid", "ControllerMap", "BasinResult", "basin_map", "run_cells",
           "decoupling_vanishes", "MIN_COUNT", "MAX_COUNT", "MAX_AXES", "DEFAULT_CHUNK", "MIN_CHUNK", "chunk_size_for",
           "plan_map_memory", "chunk_bounds", "CHUNKS_PER_WORKER", "VANISHING_AT_X0"]

#: The fewest values of one ``--grid`` axis.
MIN_COUNT = 2
#: The most values of one ``--grid`` axis.
MAX_COUNT = 1001
#: At most this many states are gridded.
MAX_AXES = 2
#: Most cells per task: large enough that numpy's per-step overhead is amortised.
DEFAULT_CHUNK = 2048
#: Fewest cells per task when a map is split for several workers: below about
#: this many lanes the batch simulator's per-step overhead dominates.
MIN_CHUNK = 64
#: Chunks each worker should get (so the work balances and the progress bar moves).
CHUNKS_PER_WORKER = 4
#: |decoupling at x0| below this fraction of its typical size counts as vanished
#: (the rule of :func:`dtnmpc_cli.analysis.analyse` for a file's x0).
VANISHING_AT_X0 = 1e-12

_GRID_FORM = "use STATE=LOW:HIGH:COUNT, e.g. theta=-pi:pi:101"


# ---- the grid ---------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class GridAxis:
    """One gridded state.

    Attributes
    ----------
    state : str
    index : int
        Its position in the plant's states.
    values : numpy.ndarray, shape (COUNT,)
        ``linspace(LOW, HIGH, COUNT)``.
    text : str
        The SPEC as written.
    """

    state: str
    index: int
    values: np.ndarray
    text: str

    def __repr__(self) -> str:
        return (f"GridAxis({self.state}: {len(self.values)} values in "
                f"[{self.values[0]:.6g}, {self.values[-1]:.6g}])")


_BOUND_FORM = "LOW and HIGH are numbers or constant expressions (pi allowed), e.g. -pi/2"


def _bound(text: str, what: str, where: str, file: str) -> float:
    """A grid bound: a number or a constant expression (``pi``, ``-pi/2``), never eval."""
    try:
        _, value = parse_expression(text, {})
    except UnknownNameError as exc:  # (the parser's list of known names is empty here)
        raise SpecError(f"{what} {text.strip()!r}: unknown name {exc.name!r}; {_BOUND_FORM}",
                        key=where, file=file) from None
    except ExpressionError as exc:
        raise SpecError(f"{what} {text.strip()!r}: {exc}; {_BOUND_FORM}", key=where, file=file) from None
    if value is None or not math.isfinite(value):
        raise SpecError(f"{what} {text.strip()!r} is not a finite number", key=where, file=file)
    return float(value)


def parse_grid(text: str, plant: SymbolicPlant) -> GridAxis:
    """Parse one ``STATE=LOW:HIGH:COUNT`` item.

    LOW and HIGH are numbers or constant expressions (``pi``, ``-pi/2``),
    parsed by the safe expression parser; COUNT is a whole number from
    :data:`MIN_COUNT` to :data:`MAX_COUNT`.

    Raises
    ------
    SpecError
        Naming ``--grid`` and the item.
    """
    file = plant.file
    if not isinstance(text, str):
        raise SpecError(f"expected a string STATE=LOW:HIGH:COUNT, got {type(text).__name__}", key=parameter('grid'),
                        file=file)
    where = f"{parameter('grid')} {text}"
    state, eq, rest = text.partition("=")
    state = state.strip()
    parts = rest.split(":")
    if not eq or not state or len(parts) != 3:
        raise SpecError(f"cannot read {text!r}: {_GRID_FORM}", key=parameter('grid'), file=file)
    if state not in plant.state_names:
        raise SpecError(f"unknown state {state!r}; the plant's states are {', '.join(plant.state_names)}",
                        key=where, file=file)
    low = _bound(parts[0], "LOW", where, file)
    high = _bound(parts[1], "HIGH", where, file)
    count_text = parts[2].strip()
    if not re.fullmatch(r"\d{1,9}", count_text):
        raise SpecError(f"COUNT {count_text!r} is not a whole number; {_GRID_FORM}", key=where, file=file)
    count = int(count_text)
    if not MIN_COUNT <= count <= MAX_COUNT:
        raise SpecError(f"COUNT must be from {MIN_COUNT} to {MAX_COUNT}, got {count}", key=where, file=file)
    if not low < high:
        raise SpecError(f"LOW ({low:.6g}) must be below HIGH ({high:.6g})", key=where, file=file)
    values = np.linspace(low, high, count)
    if not np.all(np.diff(values) > 0):
        raise SpecError(f"the range [{low:.6g}, {high:.6g}] is too narrow for {count} distinct values",
                        key=where, file=file)
    return GridAxis(state, plant.state_names.index(state), values, text)


def _parse_axes(grid, plant: SymbolicPlant) -> tuple[GridAxis, ...]:
    items = [grid] if isinstance(grid, (str, GridAxis)) else list(grid or ())
    if not items:
        raise SpecError(f"give one or two grids: {_GRID_FORM}", key=parameter('grid'), file=plant.file)
    if len(items) > MAX_AXES:
        raise SpecError(f"{len(items)} grids given; a map has one or two axes", key=parameter('grid'), file=plant.file)
    axes = tuple(g if isinstance(g, GridAxis) else parse_grid(g, plant) for g in items)
    if len(axes) == 2 and axes[0].state == axes[1].state:
        raise SpecError(f"the state {axes[0].state!r} is gridded twice; grid two different states",
                        key=parameter('grid'), file=plant.file)
    return axes


def _cell_states(x0: np.ndarray, axes: Sequence[GridAxis]) -> np.ndarray:
    """Initial states of all cells, shape (N, n), axes[0] slowest (C order of the grid)."""
    mesh = np.meshgrid(*[a.values for a in axes], indexing="ij")
    X0 = np.tile(np.asarray(x0, dtype=float), (mesh[0].size, 1))
    for a, m in zip(axes, mesh):
        X0[:, a.index] = m.ravel()
    return X0


# ---- the unit of work, the same for every backend ---------------------------------------------

def decoupling_vanishes(plant: SymbolicPlant, analysis, X0: np.ndarray) -> np.ndarray:
    """Which initial states lie on the singular set: the rule the analysis applies to a file's x0.

    The decoupling term L_g L_f^(rho-1) h counts as vanished at x0 when
    |value| <= 1e-12 max(1, typical), ``typical`` its largest magnitude at the
    analysis's sample states (one of which is x0 plus a fixed offset).

    Parameters
    ----------
    X0 : numpy.ndarray, shape (N, n)

    Returns
    -------
    numpy.ndarray of bool, shape (N,)
    """
    X0 = np.atleast_2d(np.asarray(X0, dtype=float))
    N = X0.shape[0]
    if plant.m > 1:
        return _decoupling_matrix_singular(plant, analysis, X0)
    dec = analysis.decoupling_term
    if dec is None:
        return np.zeros(N, dtype=bool)
    fn = compile_exprs(list(plant.states) + list(plant.parameters), [dec], "numpy")
    p = [float(v) for v in plant.parameter_values]
    try:
        x0 = analysis.settings.x0
        sampler = Sampler(plant, x0)
        offset = np.asarray(sampler.points[-1], dtype=float) - x0  # independent of x0
        typical_fixed = float(np.nanmax(np.abs(sampler.values([dec])[:-1, 0]), initial=0.0))
    except (ImportError, AttributeError, IndexError):  # the analysis changed its sampling: scale 1
        offset, typical_fixed = np.zeros(plant.n), 0.0
    with np.errstate(all="ignore"):
        value = np.broadcast_to(np.asarray(fn(*X0.T, *p)[0], dtype=float), (N,))
        shifted = np.abs(np.broadcast_to(np.asarray(fn(*(X0 + offset).T, *p)[0], dtype=float), (N,)))
    typical = np.maximum(typical_fixed, np.where(np.isfinite(shifted), shifted, 0.0))
    return np.isfinite(value) & (np.abs(value) <= VANISHING_AT_X0 * np.maximum(1.0, typical))


def _decoupling_matrix_singular(plant: SymbolicPlant, analysis, X0: np.ndarray) -> np.ndarray:
    """m > 1: the cells where A(x) has numeric rank below m, by the test the analysis applies at x0.

    A cell where A(x) cannot be evaluated (not finite) is left to the run, which reports it.
    """
    N, m = X0.shape[0], plant.m
    A = analysis.decoupling_matrix
    if A is None:
        return np.zeros(N, dtype=bool)
    entries = [A[i, j] for i in range(m) for j in range(m)]
    # each entry with its rounding-error scale, as the analysis's matrix_at takes A(x0): an entry
    # that is zero up to round-off (sin(pi) = 1.2e-16) is zero, not a row that equilibration
    # would scale up to full rank
    env = {s: X0[:, i] for i, s in enumerate(plant.states)}
    env.update({s: np.full(N, float(v)) for s, v in zip(plant.parameters, plant.parameter_values)})
    values, scales = evaluate_with_scale(entries, env, N)
    scales = finite_scale(values, scales)
    values, scales = values.reshape(N, m, m), scales.reshape(N, m, m)
    finite = np.all(np.isfinite(values), axis=(1, 2)) & np.all(np.isfinite(scales), axis=(1, 2))
    singular = np.zeros(N, dtype=bool)
    if finite.any():
        singular[finite] = ranks_at(values[finite], scales[finite]) < m
    return singular


def _cell_metrics(plant: SymbolicPlant, controller: str, traj) -> dict:
    """The metrics of each simulated cell, shape (N,) each (m > 1: worst settling time and per channel)."""
    per = traj.measure(has_virtual_input(controller))  # as simulate computes them
    if plant.m == 1:
        return per
    ts = np.asarray(per["settling_time_s"], dtype=float)
    out = {"settling_time_s": np.where(np.all(np.isfinite(ts), axis=1), np.max(ts, axis=1), np.nan)}
    for i, name in enumerate(plant.output_names):
        for k in OUTPUT_METRIC_NAMES:
            out[f"{name}_{k}"] = np.asarray(per[k], dtype=float)[:, i]
    for j, name in enumerate(plant.input_names):
        for k in INPUT_METRIC_NAMES:
            out[f"{name}_{k}"] = np.asarray(per[k], dtype=float)[:, j]
    return out


def run_cells(plant_source, file: str, controller: str, x0_cells: np.ndarray,
              t_final: float | None, fingerprint: str | None = None) -> dict:
    """Simulate one chunk of cells and reduce each to its status and metrics.

    A plain function of plain data, so that it pickles to worker processes and
    Dask workers: the plant file's text (or its validated mapping) travels, and
    the parsed plant and designed laws are cached in the worker
    (:mod:`dtnmpc_cli.studies.cache`).

    Parameters
    ----------
    plant_source : str or dict
        The plant file's TOML text, or its validated spec as a mapping.
    file : str
        Named in messages.
    controller : {"dtnmpc", "flc"}
    x0_cells : numpy.ndarray, shape (N, n)
    t_final : float, optional
    fingerprint : str, optional
        The parent's :func:`~dtnmpc_cli.studies.cache.fingerprint` of the law; a worker whose
        compiled code differs refuses to run.

    Returns
    -------
    dict
        ``status`` (N,) int8 codes of :data:`~dtnmpc_cli.batch.STATUS_NAMES`,
        ``fail_time`` (N,) (NaN when ok), ``metrics`` {name: (N,)} (NaN where undefined).
    """
    plant, law, mine = compiled_law(plant_source, file, controller)
    check_fingerprint(mine, fingerprint)
    analysis = cached_plant(plant_source, file)[1]
    X0 = np.asarray(x0_cells, dtype=float).reshape(-1, plant.n)
    N = X0.shape[0]
    status = np.full(N, STATUS_CODES["singular"], dtype=np.int8)
    fail_time = np.zeros(N)
    keys = list(METRIC_NAMES) if plant.m == 1 else ["settling_time_s"]
    metrics = {k: np.full(N, np.nan) for k in keys}
    run = ~decoupling_vanishes(plant, analysis, X0)
    if run.any():
        settings = analysis.settings
        traj = simulate_batch(plant, law, x0=X0[run], settings=settings,
                              simulation=simulation_settings(settings, t_final=t_final),
                              unstable_at_reference=unstable_at_reference(plant_source, file, controller))
        m = _cell_metrics(plant, controller, traj)
        status[run] = traj.status
        fail_time[run] = traj.fail_time
        for k, vals in m.items():
            if k not in metrics:
                metrics[k] = np.full(N, np.nan)
            metrics[k][run] = vals
    return {"status": status, "fail_time": fail_time, "metrics": metrics}


# ---- results ----------------------------------------------------------------------------------

@dataclass(eq=False)
class ControllerMap:
    """One controller over all cells.

    Attributes
    ----------
    controller : str
    status : numpy.ndarray of int, shape (COUNT_0,) or (COUNT_0, COUNT_1)
        Codes of :data:`~dtnmpc_cli.batch.STATUS_NAMES`; [i, j] is the cell
        (axes[0].values[i], axes[1].values[j]).
    fail_time : numpy.ndarray, same shape
        When the run failed, s (NaN for ok runs).
    metrics : dict of str to numpy.ndarray, same shape
        The simulate metrics, NaN where undefined.
    """

    controller: str
    status: np.ndarray
    fail_time: np.ndarray
    metrics: dict

    @property
    def settling_time(self) -> np.ndarray:
        return self.metrics["settling_time_s"]

    @property
    def settled(self) -> np.ndarray:
        """Status ok and the settling time defined (simulate's meaning)."""
        return (self.status == STATUS_CODES["ok"]) & np.isfinite(self.settling_time)

    def counts(self) -> dict[str, int]:
        ok = self.status == STATUS_CODES["ok"]
        settled = self.settled
        return {"settled": int(settled.sum()), "not_settled": int((ok & ~settled).sum()),
                "failed": int((~ok).sum())}

    def shares(self) -> dict[str, float]:
        n = self.status.size
        return {k: v / n for k, v in self.counts().items()}

    def failures(self) -> dict[str, int]:
        """Failure word -> number of cells, for the words that occur."""
        return {name: int((self.status == code).sum()) for code, name in enumerate(STATUS_NAMES)
                if code != STATUS_CODES["ok"] and (self.status == code).any()}

    def status_words(self) -> np.ndarray:
        """The status of each cell as a word, same shape as ``status``."""
        return np.array(STATUS_NAMES, dtype=object)[self.status]

    def settling_percentiles(self) -> dict | None:
        """p5 / p50 / p95 of the settling time over the settled cells, with their n."""
        vals = self.settling_time[self.settled]
        if vals.size == 0:
            return None
        p5, p50, p95 = np.percentile(vals, [5, 50, 95])
        return {"p5": float(p5), "p50": float(p50), "p95": float(p95), "n": int(vals.size)}


@dataclass(eq=False)
class BasinResult:
    """A region-of-attraction map.

    Attributes
    ----------
    plant : SymbolicPlant
    axes : tuple of GridAxis
        One or two.
    x0 : numpy.ndarray, shape (n,)
        The file's initial state (the states that are not gridded keep it).
    equilibrium : numpy.ndarray of shape (n,) or None
        The reference equilibrium x* (h(x*) = w, nominal model) when the reference is constant.
    results : tuple of ControllerMap
    t_final : float
    backend : str
    warnings : tuple of str
    """

    plant: SymbolicPlant
    axes: tuple
    x0: np.ndarray
    equilibrium: np.ndarray | None
    results: tuple
    t_final: float
    backend: str = "this process"
    warnings: tuple = field(default=())

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(a.values) for a in self.axes)

    @property
    def cells(self) -> int:
        return int(np.prod(self.shape))

    def cell_states(self) -> np.ndarray:
        """Initial state of every cell, shape (cells, n), in the grid's C order."""
        return _cell_states(self.x0, self.axes)

    def result(self, controller: str) -> ControllerMap:
        for r in self.results:
            if r.controller == controller:
                return r
        raise KeyError(controller)

    def __repr__(self) -> str:
        grid = " x ".join(f"{a.state}[{len(a.values)}]" for a in self.axes)
        shares = ", ".join(f"{r.controller} settled {r.shares()['settled']:.1%}" for r in self.results)
        return f"BasinResult({self.plant.name!r}, {grid}, t_final={self.t_final:g} s: {shares})"


def _reference_value(plant: SymbolicPlant, settings: PlantSettings):
    """The constant reference: a float, or an array of m for a plant of m > 1 outputs."""
    w = settings.nominal_references(plant)
    return w[0] if plant.m == 1 else np.array(w)


def _shown(w) -> str:
    return f"{w:g}" if np.ndim(w) == 0 else "[" + ", ".join(f"{v:g}" for v in w) + "]"


def _reference_equilibrium(plant: SymbolicPlant, settings: PlantSettings) -> np.ndarray | None:
    if not settings.reference_is_constant:
        return None
    eq = find_equilibrium(plant, _reference_value(plant, settings), x0=settings.x0)
    return None if eq is None else np.asarray(eq[0], dtype=float)


def _equilibrium_warning(plant: SymbolicPlant, settings: PlantSettings, axes, x_star: np.ndarray | None,
                         label: str) -> str | None:
    """A law's u_d designed at the equilibrium nearest x0 (the registry's ``steady_input``): say so
    when that equilibrium depends on x0."""
    if x_star is None:
        return None
    w = _reference_value(plant, settings)
    corners = _cell_states(settings.x0, [dataclasses.replace(a, values=a.values[[0, -1]]) for a in axes])
    for x in corners:
        eq = find_equilibrium(plant, w, x0=x)
        if eq is not None and not np.allclose(eq[0], x_star, rtol=1e-6, atol=1e-6):
            fmt = lambda v: "[" + ", ".join(f"{c:.4g}" for c in v) + "]"  # noqa: E731
            return (f"the equilibrium with h(x) = {_shown(w)} nearest x0 depends on x0: from x0 = {fmt(x)} "
                    f"it is {fmt(eq[0])}, not {fmt(x_star)}; every cell uses the {label} designed for "
                    "the file's x0, so `dtnmpc simulate` on a file with such an x0 may differ")
    return None


def chunk_size_for(cells: int, workers: int | None = None, scheduler: str | None = None) -> int:
    """Cells per task for a map of ``cells`` cells on the given backend.

    At least :data:`CHUNKS_PER_WORKER` chunks per worker when there are enough
    cells, never fewer than :data:`MIN_CHUNK` cells per chunk (batch
    efficiency), at most :data:`DEFAULT_CHUNK`. In this process the map is
    still cut in about :data:`CHUNKS_PER_WORKER` chunks, so the progress bar moves.

    Parameters
    ----------
    cells : int
    workers : int, optional
        Local worker processes (None or 1: this process; capped at the cores).
    scheduler : str, optional
        A Dask scheduler: it is asked for its number of workers
        (:func:`~dtnmpc_cli.studies.executor.scheduler_workers`).

    Returns
    -------
    int
    """
    if scheduler is not None:
        parallel = scheduler_workers(scheduler)
    else:
        parallel = capped_workers(workers)[0] or 1
    want = math.ceil(max(int(cells), 1) / (CHUNKS_PER_WORKER * parallel))
    return int(min(DEFAULT_CHUNK, max(MIN_CHUNK, want)))


def chunk_bounds(cells: int, chunk_size: int) -> list[tuple[int, int]]:
    """[lo, hi) of each chunk: as few chunks as ``chunk_size`` allows, sizes within one cell."""
    count = max(1, math.ceil(cells / chunk_size))
    edges = [k * cells // count for k in range(count + 1)]
    return [(lo, hi) for lo, hi in zip(edges[:-1], edges[1:]) if hi > lo]


def plan_map_memory(plant: SymbolicPlant, settings: PlantSettings, cells: int, controllers: int, t_final: float | None = None,
                    workers: int | None = None, scheduler: str | None = None,
                    memory_budget_gib: float | None = None) -> int:
    """The most cells per chunk the memory allows; refuse a map beyond the budget.

    The Monte Carlo memory plan (:func:`~dtnmpc_cli.studies.memory.plan_memory`): a
    chunk's working memory grows with cells x steps (the batch simulator's and
    the metrics' arrays of shape (cells, steps + 1)), the kept part with cells x
    controllers.

    Parameters
    ----------
    plant : SymbolicPlant
    settings : PlantSettings
        Its ``[simulation]`` table fixes the steps per run.
    cells, controllers : int
    t_final : float, optional
        Override of ``simulation.t_final``.
    workers : int, optional
        Local processes (each holds one chunk).
    scheduler : str, optional
        A Dask scheduler: the chunks are held by its workers, one at a time here.
    memory_budget_gib : float, optional
        Default :data:`~dtnmpc_cli.studies.memory.DEFAULT_MEMORY_BUDGET_GIB`.

    Returns
    -------
    int

    Raises
    ------
    SpecError
        With the estimate, when it exceeds the budget.
    """
    processes = 1 if scheduler is not None else (capped_workers(workers)[0] or 1)
    # a map keeps each cell's whole run (the batch simulator's arrays), never the metrics-only mode
    sp = study_plan(settings.simulation, cells, controllers, plant.n, t_final=t_final, processes=processes,
                    chunk_size=DEFAULT_CHUNK, keep="trajectories", memory_budget_gib=memory_budget_gib)
    plan, steps, budget = sp.plan, sp.steps, sp.budget_gib
    if sp.over_budget:
        raise SpecError(f"this map needs an estimated {gib(plan.total)} of memory ({cells} cells x {controllers} "
                        f"controller(s) of {steps} steps, {gib(plan.per_process)} per chunk of {plan.chunk} cells "
                        f"x {processes} process(es)), above the memory budget of {budget:g} GiB; use fewer steps "
                        f"per run (a shorter {parameter('t_final')}), fewer cells, one {parameter('controller')} or fewer {parameter('workers')}")
    return plan.chunk


def basin_map(source, grid, controller: str = "both", *, t_final: float | None = None,
              workers: int | None = None, scheduler: str | None = None, chunk_size: int | None = None,
              progress: Callable[[int, int], None] | None = None,
              memory_budget_gib: float | None = None) -> BasinResult:
    """Map from which initial states each controller settles, as ``dtnmpc basin`` does.

    Parameters
    ----------
    source : str, path-like or LoadedPlant
        The plant file (or an already parsed plant and its settings, ``load_plant(...)``).
    grid : str or sequence of str
        One or two ``STATE=LOW:HIGH:COUNT`` items (or :class:`GridAxis`).
    controller : {"both", "dtnmpc", "flc"}
    t_final : float, optional
        Override ``simulation.t_final``.
    workers : int, optional
        Local worker processes (None or 1: this process).
    scheduler : str, optional
        Address of a running Dask distributed scheduler.
    chunk_size : int, optional
        Cells per task (the map does not depend on it); default
        :func:`chunk_size_for` the map and the backend; at most what
        :func:`plan_map_memory` allows.
    memory_budget_gib : float, optional
        The map is refused beyond it (see :func:`plan_map_memory`).
    progress : callable, optional
        ``progress(done_cells, total_cells)``, cells over all controllers
        (counted from the finished chunks, whose sizes differ by at most one
        cell, so it is exact at the start and the end and within one cell per
        finished chunk between).

    Returns
    -------
    BasinResult

    Raises
    ------
    SpecError
        Bad input (exit 2 on the command line).
    AnalysisError
        When the plant cannot be controlled at all (not controllable, no relative degree).

    Examples
    --------
    >>> from dtnmpc_cli.studies.basin import basin_map
    >>> m = basin_map("plants/pendulum.toml", ["theta=-pi:pi:41", "omega=-8:8:41"])  # doctest: +SKIP
    >>> m.result("dtnmpc").shares()  # doctest: +SKIP
    """
    check_executor_options(workers, scheduler)
    if chunk_size is not None and (isinstance(chunk_size, bool) or not isinstance(chunk_size, int)
                                   or chunk_size < 1):
        raise SpecError(f"the chunk size must be a whole number of at least 1, got {chunk_size!r}")
    (plant, settings), plant_source = plant_and_source(source)
    axes = _parse_axes(grid, plant)
    check_overrides(settings, t_final, None)
    names = resolve_controllers(settings, controller)
    # refused before the analysis and any run; a chunk's size never changes a cell's result
    memory_chunk = plan_map_memory(plant, settings, math.prod(len(a.values) for a in axes), len(names), t_final, workers,
                                   scheduler, memory_budget_gib)
    analysis = analyse(plant, settings)
    if analysis.controllable is False or analysis.relative_degrees is None:
        raise AnalysisRefused(plant.file, plant.name, str(analysis.failure))  # names the file, as simulate does
    # (a decoupling term vanishing at the file's own x0 is no reason to refuse: the cells decide)
    prime(plant_source, plant.file, plant, analysis)
    X0 = _cell_states(settings.x0, axes)
    N = X0.shape[0]
    if chunk_size is None:
        chunk_size = chunk_size_for(N, workers, scheduler)
    chunk_size = min(chunk_size, memory_chunk)
    bounds = chunk_bounds(N, chunk_size)
    try:
        fingerprints = {c: compiled_law(plant_source, plant.file, c)[2] for c in names}
    except AnalysisError as exc:  # a law that cannot be designed (e.g. A(x0) singular): name the file
        if isinstance(exc, AnalysisRefused):
            raise
        raise AnalysisRefused(plant.file, plant.name, str(exc)) from None
    tasks = [(plant_source, plant.file, c, X0[lo:hi], t_final, fingerprints[c]) for c in names for lo, hi in bounds]
    total_cells = N * len(names)

    def cells_done(done_tasks: int, total_tasks: int) -> None:
        assert progress is not None  # passed to run_tasks only when given
        progress(min(total_cells, done_tasks * total_cells // max(total_tasks, 1)), total_cells)
    if progress is not None:
        progress(0, total_cells)
    parts = run_tasks(run_cells, tasks, workers=workers, scheduler=scheduler,
                      progress=None if progress is None else cells_done)
    shape = tuple(len(a.values) for a in axes)
    results = []
    for ci, c in enumerate(names):
        mine = parts[ci * len(bounds):(ci + 1) * len(bounds)]
        keys = list(mine[0]["metrics"])
        results.append(ControllerMap(
            controller=c,
            status=np.concatenate([p["status"] for p in mine]).reshape(shape),
            fail_time=np.concatenate([p["fail_time"] for p in mine]).reshape(shape),
            metrics={k: np.concatenate([p["metrics"][k] for p in mine]).reshape(shape) for k in keys}))
    x_star = _reference_equilibrium(plant, settings)
    warnings = [w for w in analysis.warnings]
    for c in names:
        warnings += [w for w in compiled_law(plant_source, plant.file, c)[1].warnings if w not in warnings]
    for c in names:
        if CONTROLLERS[c].steady_input:
            note = _equilibrium_warning(plant, settings, axes, x_star, controller_label(c))
            if note:
                warnings.append(note)
    used = min(capped_workers(workers)[0] or 1, len(tasks))  # the processes that got work
    backend = ("dask " + scheduler if scheduler is not None
               else f"{used} local processes" if used > 1 else "this process")
    tf = float(settings.simulation.t_final if t_final is None else t_final)
    return BasinResult(plant, axes, np.asarray(settings.x0, dtype=float).copy(), x_star, tuple(results), tf,
                       backend, tuple(warnings))


# ---- documents --------------------------------------------------------------------------------

