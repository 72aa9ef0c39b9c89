"""Monte Carlo robustness studies: uncertain plant parameters, many closed-loop runs.

The controllers keep the nominal model; each scenario's simulated plant draws
the varied parameters (derived parameters follow). The draws, their SPEC forms
and their checks are :mod:`.draws` (one random stream per parameter, so the
numbers do not depend on the chunk size, the number of workers, the backend or
the order of the ``--vary`` flags); the chunks, their mode and the memory
estimate are :mod:`.memory` (a study beyond the budget is refused before it
starts); the result is :mod:`.montecarlo_result`. This module runs the study:
chunks go through :func:`dtnmpc_cli.studies.executor.run_tasks` (this process,
local processes or Dask), each reduced to per-scenario metrics by :func:`run_chunk`.

Every process compiles the same code from the same plant file (compilation is
deterministic, :mod:`dtnmpc_cli.numeric`); each chunk checks a fingerprint of
the parent's compiled code, so a worker can never silently compute different
numbers.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from ..analysis import analyse
from ..batch import BatchMetrics, BatchTrajectory, simulate_batch
from ..controllers import has_virtual_input
from ..errors import AnalysisRefused, SpecError, parameter
from ..settings import PlantSettings
from ..setup import check_overrides, resolve_controllers, simulation_settings
from ..symbolic import SymbolicPlant
from .cache import cached_plant, check_fingerprint, compiled_law, plant_and_source, prime, unstable_at_reference
from .draws import (
    DEFAULT_SEED,
    VarySpec,
    check_draws,
    check_samples,
    check_seed,
    draw_samples,
    iter_parameter_chunks,
    parameter_matrix,
    parse_vary,
    parse_vary_option,
)
from .executor import capped_workers, check_executor_options, run_tasks
from .memory import (
    DEFAULT_CHUNK,
    DEFAULT_MEMORY_BUDGET_GIB,
    ENVELOPE_POINTS,
    ENVELOPE_RUNS,
    MAX_BLOCK,
    MemoryPlan,
    plan_memory,
)
from .montecarlo_result import ControllerStudy, MonteCarloResult

# the draws, the memory plan and the result have homes of their own; the study's names stay importable here
__all__ = ["run_montecarlo", "run_chunk", "study", "estimate_seconds", "LONG_STUDY_SCENARIO_STEPS",
           "VarySpec", "parse_vary", "parse_vary_option", "draw_samples", "parameter_matrix",
           "iter_parameter_chunks", "check_draws", "check_seed", "check_samples", "MemoryPlan", "plan_memory",
           "ControllerStudy", "MonteCarloResult"]


# ---- the unit of work, the same for every backend -------------------------------------------

def run_chunk(plant_text: str | dict, file: str, controller: str, parameters: np.ndarray,
              t_final: float | None, dt: float | None, progress=None, *, first_index: int = 0,
              envelope_runs: int = ENVELOPE_RUNS, fingerprint: str | None = None,
              keep: str = "trajectories", block: int = MAX_BLOCK) -> dict:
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
    plant, law, mine = compiled_law(plant_text, file, controller, dt)
    check_fingerprint(mine, fingerprint)
    settings = cached_plant(plant_text, file)[1].settings
    simulation = simulation_settings(settings, t_final=t_final, dt=dt)
    watch = unstable_at_reference(plant_text, file, controller, dt)  # the nominal loop's verdict
    k = max(0, min(len(parameters), envelope_runs - first_index))
    if keep == "metrics":
        steps = max(1, int(round(float(simulation.t_final) / float(simulation.dt))))
        lean = simulate_batch(plant, law, parameters, settings=settings, simulation=simulation, progress=progress,
                              keep="metrics", block_samples=block, unstable_at_reference=watch,
                              stride=max(1, math.ceil((steps + 1) / ENVELOPE_POINTS)))
        assert isinstance(lean, BatchMetrics)  # keep="metrics"
        out = {"status": lean.status, "metrics": lean.metrics, "fail_time": lean.fail_time,
               "t": lean.t, "y": lean.y[:k].copy(), "r": lean.r}
        del lean
        return out
    traj = simulate_batch(plant, law, parameters, settings=settings, simulation=simulation, progress=progress,
                          unstable_at_reference=watch)
    assert isinstance(traj, BatchTrajectory)  # keep="trajectories"
    metrics = traj.measure(has_virtual_input(controller))  # m > 1: (n, m) per channel
    stride = max(1, math.ceil(len(traj.t) / ENVELOPE_POINTS))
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

    def __init__(self, plant, settings, varies, samples, seed, chunk, controllers, plant_text, t_final, dt,
                 fingerprints, keep="trajectories", block=MAX_BLOCK, step_progress=None):
        self.args = (plant, settings, varies, samples, seed, chunk)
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
                    envelope_runs, fingerprint, keep="trajectories", block=MAX_BLOCK) -> dict:
    return run_chunk(plant_text, file, controller, parameters, t_final, dt, progress,
                     first_index=first_index, envelope_runs=envelope_runs, fingerprint=fingerprint,
                     keep=keep, block=block)


def run_montecarlo(plant: SymbolicPlant, settings: PlantSettings, plant_text: str | dict, controllers: Sequence[str],
                   samples: int,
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
    settings : PlantSettings
        Its file's settings.
    plant_text : str or dict
        The plant file's text (sent to workers).
    controllers : sequence of str
    samples : int
        N, 1 .. :data:`~dtnmpc_cli.studies.draws.MAX_SAMPLES`.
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
    sim = settings.simulation
    steps = max(1, int(round(float(sim.t_final if t_final is None else t_final)
                             / float(sim.dt if dt is None else dt))))
    processes = workers if workers is not None and workers > 1 else 1
    plan = plan_memory(samples, len(controllers), steps, len(plant.parameter_names), processes=processes,
                       chunk_size=int(chunk_size), budget_gib=float(memory_budget_gib), channels=plant.m)
    check_draws(plant, settings, varies, samples, seed, plan.chunk)
    if analysis is not None:
        prime(plant_text, plant.file, plant, analysis)
    fingerprints = {c: compiled_law(plant_text, plant.file, c, dt)[2] for c in controllers}
    if notice is not None and samples * steps * len(controllers) > LONG_STUDY_SCENARIO_STEPS:
        seconds = estimate_seconds(plant, settings, plant_text, controllers, samples, seed, varies, steps, plan,
                                   t_final, dt, processes if scheduler is None else None)
        notice(f"this study runs {samples} x {len(controllers)} runs of {steps} steps "
               f"({samples * steps * len(controllers):.3g} scenario-steps, {plan.keep} mode, "
               f"chunks of {plan.chunk}): estimated {_duration(seconds)} of wall time")
    local = scheduler is None and not ((workers or 1) > 1 and -(-samples // plan.chunk) * len(controllers) > 1)
    tasks = _ChunkTasks(plant, settings, tuple(varies), samples, seed, plan.chunk, controllers, plant_text, t_final,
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
    return MonteCarloResult(plant, settings, samples, seed, tuple(varies), results, backend, warnings, plan.chunk,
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


def estimate_seconds(plant: SymbolicPlant, settings: PlantSettings, plant_text: str | dict, controllers: Sequence[str], samples: int,
                     seed: int, varies: Sequence[VarySpec], steps: int, plan: MemoryPlan,
                     t_final: float | None, dt: float | None, processes: int | None) -> float:
    """Wall time of a study, from timing :data:`_PROBE_STEPS` steps of one full chunk per controller.

    The batch simulator's cost per step is about constant for a given chunk, so the
    estimate is the probe's time per step x steps x chunks, divided among the local
    processes (for a Dask cluster, whose size is not known here, one process is assumed).
    """
    _, _, P = next(iter_parameter_chunks(plant, settings, varies, samples, seed, plan.chunk))
    sim = settings.simulation
    step_dt = float(sim.dt if dt is None else dt)
    probe = min(steps, _PROBE_STEPS)
    simulation = simulation_settings(settings, t_final=probe * step_dt, dt=step_dt)
    total = 0.0
    for c in controllers:
        _, law, _ = compiled_law(plant_text, plant.file, c, dt)
        start = time.perf_counter()
        simulate_batch(plant, law, P, settings=settings, simulation=simulation, keep=plan.keep,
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
    path : str, path-like or LoadedPlant
        The plant file, or a plant and its settings (``load_plant(...)``, keys replaced by
        :func:`~dtnmpc_cli.setup.with_overrides`): then its validated spec travels to the workers.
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
    if seed is not None:
        check_seed(seed)
    if samples is not None:
        check_samples(samples)
    check_executor_options(workers, scheduler)
    (plant, settings), plant_source = plant_and_source(path)
    check_overrides(settings, t_final, dt)
    mc = settings.montecarlo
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
    names = resolve_controllers(settings, controller)
    analysis = analyse(plant, settings)
    if analysis.failure is not None:
        raise AnalysisRefused(plant.file, plant.name, analysis.failure)  # names the file, as simulate does
    s = seed if seed is not None else (mc.seed if mc.seed is not None else DEFAULT_SEED)
    return run_montecarlo(plant, settings, plant_source, names, n, list(specs.values()), s, workers=workers,
                          scheduler=scheduler, chunk_size=chunk_size, t_final=t_final, dt=dt,
                          progress=progress, analysis=analysis, memory_budget_gib=memory_budget_gib,
                          notice=notice)
