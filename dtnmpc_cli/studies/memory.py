"""The memory plan of a study of batched runs: chunk size, mode and the estimate, against a budget.

Scenarios are drawn, simulated and reduced to per-scenario metrics in chunks
whose size follows from a memory budget (given the number of steps and of
parameters); only the metrics, statuses and failure times of every scenario are
kept, plus a decimated output of the first :data:`ENVELOPE_RUNS` scenarios for the
envelope figure. When the full trajectories of a chunk of at least
:data:`MIN_TRAJECTORY_CHUNK` scenarios would not fit the chunk's budget (long
runs), the batch simulator runs in its metrics-only mode (``keep="metrics"``).
:func:`plan_memory` makes the plan of a Monte Carlo study and refuses one beyond
the budget; ``basin`` and ``tune`` size their chunks with :func:`study_plan` (the
same plan computed without a budget) and refuse, in words of their own, a study
whose estimate is above it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import SpecError, parameter
from ..metrics import METRIC_NAMES
from ..spec import SimulationSpec

__all__ = ["MemoryPlan", "plan_memory", "format_gib", "StudyPlan", "study_plan", "DEFAULT_CHUNK",
           "DEFAULT_MEMORY_BUDGET_GIB", "ENVELOPE_RUNS", "ENVELOPE_POINTS", "MIN_TRAJECTORY_CHUNK", "MAX_BLOCK"]

#: Largest chunk of scenarios simulated at once (the memory budget may make it smaller).
DEFAULT_CHUNK = 2000
#: Memory a study may use, GiB (beyond the interpreter's own, about 0.3 GiB per process).
DEFAULT_MEMORY_BUDGET_GIB = 2.0
#: The envelope figure uses the decimated outputs of the first this-many scenarios.
ENVELOPE_RUNS = 2000
#: Samples of the decimated envelope output (at most this many + 1 per scenario).
ENVELOPE_POINTS = 400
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
_MIN_BLOCK, MAX_BLOCK = 256, 4096
#: Bytes kept per scenario and controller: status, failure time, every metric.
_KEPT_BYTES = 1 + 8 + 8 * len(METRIC_NAMES)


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
    envelope_t = min(steps + 1, ENVELOPE_POINTS + 1)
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
        block = int(max(_MIN_BLOCK, min(MAX_BLOCK, steps + 1, block)))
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


@dataclass(frozen=True)
class StudyPlan:
    """A memory plan and what it was measured against.

    Attributes
    ----------
    plan : MemoryPlan
        :func:`plan_memory` with no budget applied.
    steps : int
        Closed-loop steps per run.
    budget_gib : float
        The memory budget, GiB.
    """

    plan: MemoryPlan
    steps: int
    budget_gib: float

    @property
    def over_budget(self) -> bool:
        """Whether the estimate exceeds the budget."""
        return self.plan.total > self.budget_gib * 2 ** 30


def study_plan(sim: SimulationSpec, runs: int, controllers: int, parameters: int, *,
               t_final: float | None = None, processes: int = 1, chunk_size: int | None = None,
               keep: str | None = None, memory_budget_gib: float | None = None) -> StudyPlan:
    """The memory plan of ``runs`` x ``controllers`` runs of the plant's ``simulation`` steps.

    Parameters
    ----------
    sim : SimulationSpec
        Its ``t_final`` (or ``t_final``) and ``dt`` fix the steps per run.
    runs, controllers, parameters : int
        Runs (cells, lanes), controllers, and the per-run numbers counted as parameters.
    t_final : float, optional
    processes : int
        Processes that each hold a chunk.
    chunk_size : int, optional
        The largest chunk (default :data:`DEFAULT_CHUNK`).
    keep : {"trajectories", "metrics"}, optional
    memory_budget_gib : float, optional
        Default :data:`DEFAULT_MEMORY_BUDGET_GIB`.

    Returns
    -------
    StudyPlan
    """
    budget = DEFAULT_MEMORY_BUDGET_GIB if memory_budget_gib is None else float(memory_budget_gib)
    tf = float(sim.t_final if t_final is None else t_final)
    steps = max(1, int(round(tf / float(sim.dt))))
    plan = plan_memory(runs, controllers, steps, parameters, processes=processes,
                       chunk_size=DEFAULT_CHUNK if chunk_size is None else chunk_size,
                       budget_gib=math.inf, keep=keep)
    return StudyPlan(plan, steps, budget)
