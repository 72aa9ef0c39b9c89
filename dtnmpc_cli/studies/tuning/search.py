"""The tuning search's entry points: one controller (:func:`tune`), or a plant file's (:func:`tune_plant`).

Among the tunings whose closed loop meets every given spec (:class:`~.specs.Specs`)
and whose sampled-data loop is stable at the reference
(:func:`~dtnmpc_cli.stability.local_stability`, "not decided" does not count), the
search (:class:`~.study.TuningStudy`) returns the one of least IAE, else the
nearest to feasible. The robust mode also runs each candidate on plants drawn as
``montecarlo`` draws them; the specs then hold at the 95th percentile. The answer is
then checked on the plant (:mod:`.verification`): re-run with an accurate integrator,
and in robust mode on fresh draws; "feasible" requires both.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from ...analysis import Analysis, analyse
from ...choices import INTEGRATORS
from ...controllers.weighting import WEIGHTINGS
from ...errors import AnalysisRefused, SpecError, parameter
from ...metrics import METRIC_NAMES
from ...settings import PlantSettings
from ...setup import loaded_plant, resolve_controllers
from ...symbolic import SymbolicPlant
from ..draws import VarySpec, check_samples, check_seed, draw_samples, parameter_matrix, parse_vary_option
from .laws import law_search
from .results import TuneOutcome, TuneResult, metric_dict
from .spaces import Candidate
from .specs import Specs, spec_misses, spec_warnings, worst_case_metrics, worst_channel
from .study import MAX_PARETO, TuningStudy, check_pool_memory, plan_lanes
from .verification import DEFAULT_VALIDATE, MAX_VERIFIED, VERIFY_INTEGRATOR, first_passing, pareto_record, verify_many
from .verification import validate as validate_candidate

__all__ = ["tune", "tune_plant", "prepare_study", "DEFAULT_BUDGET", "DEFAULT_SEED", "DEFAULT_MAX_MINUTES"]

#: Candidate tunings evaluated per controller when ``--budget`` is not given.
DEFAULT_BUDGET = 2000
#: The seed of the search design when ``--seed`` is not given.
DEFAULT_SEED = 0
#: A search estimated longer than this (minutes) is refused before it runs (``--max-minutes``).
DEFAULT_MAX_MINUTES = 60.0


def prepare_study(plant: SymbolicPlant, settings: PlantSettings, controller: str, specs: Specs, *,
                  weighting: str | None = None, analysis: Analysis | None = None,
                  scenario_parameters: np.ndarray | None = None,
                  memory_budget_gib: float | None = None) -> tuple[TuningStudy, Candidate]:
    """The search of one controller, built (its law compiled) but not run, and the file's own candidate.

    Raises
    ------
    AnalysisRefused
        When the plant cannot be controlled.
    SpecError
        A weighting the law does not have, or lanes beyond the memory budget.
    """
    analysis = analysis or analyse(plant, settings)
    if analysis.failure is not None:
        raise AnalysisRefused(plant.file, plant.name, analysis.failure)  # names the file, as simulate does
    search = law_search(controller)
    weightings = search.weightings(plant, settings, weighting)
    study = TuningStudy(plant, analysis, controller, specs, weightings, scenario_parameters, memory_budget_gib)
    return study, search.current(plant, analysis, study.dt)


def tune(plant: SymbolicPlant, settings: PlantSettings, controller: str, specs: Specs, *, weighting: str | None = None,
         budget: int = DEFAULT_BUDGET, seed: int = DEFAULT_SEED, analysis: Analysis | None = None,
         scenario_parameters: np.ndarray | None = None, memory_budget_gib: float | None = None,
         verify_integrator: str = VERIFY_INTEGRATOR, validate_varies: Sequence[VarySpec] = (),
         validate: int = 0, prepared: tuple[TuningStudy, Candidate] | None = None) -> TuneResult:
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
    verify_integrator : {"rk45", "radau", "backward-euler"}
        The accurate integrator the chosen tuning and the Pareto points are re-run with
        (:func:`~.verification.verify`).
    validate_varies : sequence of VarySpec
        Robust mode: the varied parameters, drawn afresh for the validation.
    validate : int
        Robust mode: fresh plants of the validation (:func:`~.verification.validate`); 0: none.
    prepared : (TuningStudy, Candidate), optional
        What :func:`prepare_study` built (:func:`tune_plant` builds every controller's first,
        to bound the whole run before any of it).

    Returns
    -------
    TuneResult
    """
    if budget < 1:
        raise SpecError(f"{parameter('budget')} must be at least 1, got {budget}")
    seed = check_seed(seed)
    study, current = prepared or prepare_study(plant, settings, controller, specs, weighting=weighting,
                                               analysis=analysis, scenario_parameters=scenario_parameters,
                                               memory_budget_gib=memory_budget_gib)
    analysis, dt, search = study.analysis, study.dt, law_search(controller)
    study.run(budget, seed, extra=[current])
    feasible_arr, _, _ = study.scores()
    best, feasible = study.best_eligible()
    verification, checks = None, []
    # the accurate re-runs, one batch: the first feasible candidates (least IAE first; the answer is the
    # first that passes) or the nearest one, and every Pareto point
    order = list(itertools.islice(study.feasible_order(), MAX_VERIFIED)) if feasible else \
        ([best] if best is not None else [])
    front = study.pareto(best)
    records = verify_many(study, order + front, verify_integrator)
    pareto = [{"tuning": study.pool.candidates[i].tuning, "metrics": study.metrics_of(i),
               "verification": pareto_record(v)} for i, v in zip(front, records[len(order):])]
    if feasible:  # the least-IAE feasible candidate that also meets every spec with an accurate integrator
        chosen, verification, checked = first_passing(order, records[:len(order)])
        if chosen is None:
            feasible = False  # best stays the least-IAE one; its verification says what it misses
            checks.append(f"none of the {checked} least-IAE candidates meeting every spec with "
                          f"{settings.simulation.integrator} meets them with {verify_integrator} (the "
                          "verification), so none is feasible")
        elif chosen != best:
            checks.append(f"the {checked - 1} candidate(s) of less IAE meeting every spec with "
                          f"{settings.simulation.integrator} miss one with {verify_integrator}; this is the "
                          "least-IAE one that meets them with both")
            best = chosen
        assert verification is not None  # the feasible order holds best at least
        verification = dict(verification, checked=checked)
    elif best is not None:
        verification = dict(records[0], checked=1)
    evaluated = len(study.pool.candidates)
    current_entry = {"tuning": current.tuning, "metrics": study.metrics_of(0),
                     "feasible": bool(feasible_arr[0]) and study.stable(0)[0] is True,
                     "sampled_stable": study.stable(0)[0]}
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
    if not feasible and not misses and verification is not None and not verification["meets_specs"]:
        misses = [dict(m, integrator=verify_integrator) for m in verification["misses"]]
    validation = None
    if robust is not None and validate_varies and validate > 0:
        validation = validate_candidate(study, best, validate_varies, validate, seed)
        if feasible and not validation["meets_specs"]:
            feasible = False
            misses = [dict(m, validation=True) for m in validation["misses"]]
            shown = "; ".join(f"p95 {m['spec']} {'not defined' if m['value'] is None else format(m['value'], '.4g')}"
                              f" against {m['limit']:g}" for m in validation["misses"])
            checks.append(f"it meets the specs at the 95th percentile of the {robust['samples']} plants it was "
                          f"tuned on, but not on {validate} fresh ones ({shown}; "
                          f"{100 * validation['share_meeting_specs']:.1f} % of them meet every spec): the search "
                          f"fits its {robust['samples']} draws; tune on more drawn plants for an answer that holds on new "
                          "ones")
    note = "; ".join(s for s in (search.note(plant, analysis, study.pool.candidates[best].tuning, dt), *checks) if s)
    return TuneResult(controller, feasible, study.pool.candidates[best].tuning, metrics, misses, evaluated,
                      pareto, current_entry, {"sampled_stable": stable, "spectral_radius": radius, "note": snote},
                      robust, note, verification, validation)


def tune_plant(source, controller: str = "both", specs: Specs | None = None, *, weighting: str | None = None,
               budget: int = DEFAULT_BUDGET, seed: int = DEFAULT_SEED, robust: Sequence[str] = (),
               samples: int | None = None, memory_budget_gib: float | None = None,
               verify_integrator: str = VERIFY_INTEGRATOR, validate: int | None = None,
               max_minutes: float = DEFAULT_MAX_MINUTES) -> TuneOutcome:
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
        See :func:`plan_lanes`: the study is refused (SpecError) beyond it, and so is a
        ``budget`` whose candidates alone exceed it (:func:`~.study.check_pool_memory`).
    verify_integrator : {"rk45", "radau", "backward-euler"}
        The accurate integrator every answer is re-run with (:mod:`.verification`).
    validate : int, optional
        Robust mode: fresh plants the answer is validated on (default
        :data:`~.verification.DEFAULT_VALIDATE`).
    max_minutes : float
        The run is refused (SpecError, before any search) when its estimate, timed on a
        probe (:meth:`~.study.TuningStudy.estimate_seconds`), exceeds it.

    Returns
    -------
    TuneOutcome
    """
    plant, settings = loaded_plant(source)
    specs = specs or Specs()
    if budget < 1:
        raise SpecError(f"{parameter('budget')} must be at least 1, got {budget}")
    if weighting is not None and weighting not in (*WEIGHTINGS, "any"):
        raise SpecError(f"unknown weighting {weighting!r}; choose paper, integral, derivative or any")
    seed = check_seed(seed)
    if verify_integrator not in INTEGRATORS:
        raise SpecError(f"{parameter('verify_integrator')} {verify_integrator!r} is not one of "
                        f"{', '.join(INTEGRATORS)}")
    if not (isinstance(max_minutes, (int, float)) and math.isfinite(max_minutes) and max_minutes > 0):
        raise SpecError(f"{parameter('max_minutes')} must be a positive number of minutes, got {max_minutes}")
    names = resolve_controllers(settings, controller)
    check_pool_memory(budget, len(names), memory_budget_gib)
    P, robust_doc, varies = None, None, []
    if validate is not None and not robust:
        raise SpecError(f"{parameter('validate')} applies to {parameter('robust')} only")
    n = 0
    if robust:
        validate = check_samples(DEFAULT_VALIDATE if validate is None else validate, "validate")
        n = check_samples(20 if samples is None else samples)
        plan_lanes(plant, settings, n + 1, memory_budget_gib)  # refuse before drawing
        varies = [parse_vary_option(opt, plant) for opt in robust]
    elif samples is not None:
        raise SpecError(f"{parameter('samples')} applies to {parameter('robust')} only")
    else:
        plan_lanes(plant, settings, 1, memory_budget_gib)
    analysis = analyse(plant, settings)
    if analysis.failure is not None:
        raise AnalysisRefused(plant.file, plant.name, analysis.failure)  # names the file, as simulate does
    prepared = [prepare_study(plant, settings, name, specs, weighting=weighting, analysis=analysis,
                              memory_budget_gib=memory_budget_gib) for name in names]
    verify_runs = MAX_PARETO + MAX_VERIFIED  # at most: the Pareto points and the candidates verified in turn
    # timed on a probe before any search and before the plants are drawn (the seam of an estimator's
    # cost, once the settings carry one: it is in the lanes the probe runs)
    costs = [study.estimate_seconds(current, budget, validate or 0, verify_runs, verify_integrator,
                                    scenarios=n + 1) for study, current in prepared]
    per, fixed = sum(c[0] for c in costs), sum(c[1] for c in costs)
    seconds = per * (budget + 1) + fixed
    if seconds > 60.0 * max_minutes:
        fits = int((60.0 * max_minutes - fixed) / per) - 1 if per > 0 else 0
        hint = (f"the largest {parameter('budget')} that fits is {fits}" if fits >= 1 else
                f"use fewer {parameter('samples')} or {parameter('validate')} plants or fewer steps per run"
                if robust else "use fewer steps per run (simulation.t_final / simulation.dt)")
        raise SpecError(f"this search needs an estimated {seconds / 60:.3g} min ({len(names)} controller(s), "
                        f"{budget} candidates{f' x {n + 1} plants' if robust else ''}, and the verification of the "
                        f"answer with {verify_integrator}), above {parameter('max_minutes')} {max_minutes:g}; "
                        f"{hint}, or raise {parameter('max_minutes')}")
    if robust:
        P = parameter_matrix(plant, settings, draw_samples(plant, varies, n, seed), n, varies)
        robust_doc = {"samples": n, "vary": [v.describe() for v in varies], "percentile": 95, "validate": validate}
        for study, _ in prepared:
            study.set_scenarios(P)
    results = tuple(tune(plant, settings, name, specs, weighting=weighting, budget=budget, seed=seed,
                         analysis=analysis, scenario_parameters=P, memory_budget_gib=memory_budget_gib,
                         verify_integrator=verify_integrator, validate_varies=varies, validate=validate or 0,
                         prepared=p) for name, p in zip(names, prepared))
    return TuneOutcome(plant, settings, specs, results, budget, seed, robust_doc,
                       tuple(spec_warnings(plant, settings, specs)))
