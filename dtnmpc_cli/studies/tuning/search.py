"""The tuning search's entry points: one controller (:func:`tune`), or a plant file's (:func:`tune_plant`).

Among the tunings whose closed loop meets every given spec (:class:`~.specs.Specs`)
and whose sampled-data loop is stable at the reference
(:func:`~dtnmpc_cli.stability.local_stability`, "not decided" does not count), the
search (:class:`~.study.TuningStudy`) returns the one of least IAE, else the
nearest to feasible. The robust mode also runs each candidate on plants drawn as
``montecarlo`` draws them; the specs then hold at the 95th percentile.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...analysis import Analysis, analyse
from ...controllers.weighting import WEIGHTINGS
from ...errors import AnalysisRefused, SpecError, parameter
from ...metrics import METRIC_NAMES
from ...settings import PlantSettings
from ...setup import load_plant, resolve_controllers
from ...symbolic import SymbolicPlant
from ..draws import check_samples, check_seed, draw_samples, parameter_matrix, parse_vary_option
from .laws import law_search
from .results import TuneOutcome, TuneResult, metric_dict
from .specs import Specs, spec_misses, spec_warnings, worst_case_metrics, worst_channel
from .study import TuningStudy, plan_lanes

__all__ = ["tune", "tune_plant", "DEFAULT_BUDGET", "DEFAULT_SEED"]

#: Candidate tunings evaluated per controller when ``--budget`` is not given.
DEFAULT_BUDGET = 2000
#: The seed of the search design when ``--seed`` is not given.
DEFAULT_SEED = 0


def tune(plant: SymbolicPlant, settings: PlantSettings, controller: str, specs: Specs, *, weighting: str | None = None,
         budget: int = DEFAULT_BUDGET, seed: int = DEFAULT_SEED, analysis: Analysis | None = None,
         scenario_parameters: np.ndarray | None = None, memory_budget_gib: float | None = None) -> TuneResult:
    """Search one controller's tuning.

    Parameters
    ----------
    plant : SymbolicPlant
    settings : PlantSettings
        The file's settings (``plant, settings = load_plant(...)``).
    controller : str
        A registered controller.
    specs : Specs
    weighting : {"paper", "integral", "derivative", "any"}, optional
        DT-NMPC weighting(s) searched (default: the file's).
    budget : int
        Candidate loops to simulate (the file's own tuning is run in addition).
    seed : int
    analysis : Analysis, optional
    scenario_parameters : numpy.ndarray, shape (S, m), optional
        Robust mode (see :class:`TuningStudy`).
    memory_budget_gib : float, optional
        See :func:`plan_lanes`.

    Returns
    -------
    TuneResult
    """
    if budget < 1:
        raise SpecError(f"{parameter('budget')} must be at least 1, got {budget}")
    seed = check_seed(seed)
    analysis = analysis or analyse(plant, settings)
    if analysis.failure is not None:
        raise AnalysisRefused(plant.file, plant.name, analysis.failure)  # names the file, as simulate does
    dt = float(settings.simulation.dt)
    search = law_search(controller)
    weightings = search.weightings(plant, settings, weighting)
    study = TuningStudy(plant, analysis, controller, specs, weightings, scenario_parameters, memory_budget_gib)
    current = search.current(plant, analysis, dt)
    study.run(budget, seed, extra=[current])
    feasible_arr, _, _ = study.scores()
    best, feasible = study.best_eligible()
    evaluated = len(study.pool.candidates)
    current_entry = {"tuning": current.tuning, "metrics": study.metrics_of(0),
                     "feasible": bool(feasible_arr[0]) and study.stable(0)[0] is True,
                     "sampled_stable": study.stable(0)[0]}
    pareto = [{"tuning": study.pool.candidates[i].tuning, "metrics": study.metrics_of(i)}
              for i in study.pareto(best)]
    if best is None:
        return TuneResult(controller, False, None, None, [], evaluated, pareto, current_entry,
                          {"sampled_stable": None},
                          note="no candidate with a stable sampled-data loop and a complete run was found")
    stable, radius, snote = study.stable(best)
    metrics = study.metrics_of(best)
    robust = None
    spec_metrics = worst_case_metrics(metrics) or {}  # a chosen candidate has metrics
    if study.pool.robust[best] is not None:
        r = study.pool.robust[best]
        robust = {"p95": metric_dict({k: r[k] for k in METRIC_NAMES}, controller),
                  "failed": r["failed"], "samples": r["samples"]}
        spec_metrics = robust["p95"]
    misses = [] if feasible else spec_misses(specs, spec_metrics)
    if plant.m > 1 and robust is None:  # name the channel that misses
        for miss in misses:
            miss["channel"] = worst_channel(metrics, miss["spec"])
    if not feasible and not misses and robust is not None and robust["failed"]:
        misses = [{"spec": "every drawn plant's run succeeds", "limit": 0, "value": robust["failed"],
                   "by": robust["failed"]}]
    note = search.note(plant, analysis, study.pool.candidates[best].tuning, dt)
    return TuneResult(controller, feasible, study.pool.candidates[best].tuning, metrics, misses, evaluated,
                      pareto, current_entry, {"sampled_stable": stable, "spectral_radius": radius, "note": snote},
                      robust, note)


def tune_plant(source, controller: str = "both", specs: Specs | None = None, *, weighting: str | None = None,
               budget: int = DEFAULT_BUDGET, seed: int = DEFAULT_SEED, robust: Sequence[str] = (),
               samples: int | None = None, memory_budget_gib: float | None = None) -> TuneOutcome:
    """Tune the requested controllers of a plant file (the library form of ``dtnmpc tune``).

    Parameters
    ----------
    source : path, shipped plant name, or LoadedPlant
    controller : {"both", "dtnmpc", "flc"}
    specs : Specs
    weighting : {"paper", "integral", "derivative", "any"}, optional
    budget, seed : int
    robust : sequence of str
        ``NAME=SPEC`` (the Monte Carlo forms); the specs then hold at the 95th
        percentile over ``samples`` drawn plants.
    samples : int, optional
        Drawn plants of the robust mode (default 20), at most
        :data:`~dtnmpc_cli.studies.draws.MAX_SAMPLES`.
    memory_budget_gib : float, optional
        See :func:`plan_lanes`: the study is refused (SpecError) beyond it.

    Returns
    -------
    TuneOutcome
    """
    if isinstance(source, tuple) and len(source) == 2 and isinstance(source[0], SymbolicPlant):
        plant, settings = source
    else:
        plant, settings = load_plant(source)
    specs = specs or Specs()
    if budget < 1:
        raise SpecError(f"{parameter('budget')} must be at least 1, got {budget}")
    if weighting is not None and weighting not in (*WEIGHTINGS, "any"):
        raise SpecError(f"unknown weighting {weighting!r}; choose paper, integral, derivative or any")
    seed = check_seed(seed)
    names = resolve_controllers(settings, controller)
    P, robust_doc = None, None
    if robust:
        n = check_samples(20 if samples is None else samples)
        plan_lanes(plant, settings, n + 1, memory_budget_gib)  # refuse before drawing
        varies = [parse_vary_option(opt, plant) for opt in robust]
        draws = draw_samples(plant, varies, n, seed)
        P = parameter_matrix(plant, settings, draws, n, varies)
        robust_doc = {"samples": n, "vary": [v.describe() for v in varies], "percentile": 95}
    elif samples is not None:
        raise SpecError(f"{parameter('samples')} applies to {parameter('robust')} only")
    else:
        plan_lanes(plant, settings, 1, memory_budget_gib)
    analysis = analyse(plant, settings)
    if analysis.failure is not None:
        raise AnalysisRefused(plant.file, plant.name, analysis.failure)  # names the file, as simulate does
    results = tuple(tune(plant, settings, name, specs, weighting=weighting, budget=budget, seed=seed, analysis=analysis,
                         scenario_parameters=P, memory_budget_gib=memory_budget_gib) for name in names)
    return TuneOutcome(plant, settings, specs, results, budget, seed, robust_doc,
                       tuple(spec_warnings(plant, settings, specs)))
