"""The tuning search of one controller: screen and refine candidates, batched, and pick the best.

Every candidate is one lane of :func:`~dtnmpc_cli.batch.simulate_batch`. The law
is compiled once with the tuning as extra symbolic arguments (DT-NMPC: row rho_i
of T_hat_i and lambda R_i; FLC: the gains k_i0 .. k_i(rho_i - 1));
:meth:`~dtnmpc_cli.controllers.law.CompiledLaw.with_tuning_values` binds per-lane
arrays of them, so N candidates are one numpy pass per sample. The metrics are
:func:`~dtnmpc_cli.metrics.batch_metrics`, i.e. what ``simulate`` reports for a
file with that tuning.

A space-filling screen (scrambled Sobol, seeded) spends half the budget; the
rest refines in boxes shrinking around the best eligible point (or the nearest
to feasible). Deterministic for a given seed. Among the candidates meeting every
spec whose sampled-data loop is stable at the reference, the least IAE wins.
"""

from __future__ import annotations

import math
import warnings as _warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ...analysis import Analysis
from ...batch import STATUS_CODES, BatchTrajectory, simulate_batch
from ...controllers import design, has_virtual_input
from ...errors import SpecError, parameter
from ...metrics import METRIC_NAMES
from ...settings import PlantSettings
from ...setup import simulation_settings
from ...spec import SimulationSpec
from ...stability import local_stability
from ...symbolic import SymbolicPlant
from ..memory import DEFAULT_MEMORY_BUDGET_GIB, study_plan
from ..memory import format_gib as gib
from .laws import law_search
from .results import channel_metric_dict, metric_dict
from .spaces import Candidate
from .specs import Specs, worst_case

__all__ = ["TuningStudy", "plan_lanes", "check_pool_memory", "SCREEN_FRACTION", "REFINE_ROUNDS", "MAX_LANES",
           "MAX_PARETO", "POOL_BYTES_PER_CANDIDATE", "PROBE_LANES", "PROBE_STEPS"]

#: Share of the budget spent on the space-filling screen.
SCREEN_FRACTION = 0.5
#: Rounds of the shrinking-box refinement (the box halves each round).
REFINE_ROUNDS = 4
#: Largest number of lanes per batch call (the memory plan may make it smaller).
MAX_LANES = 4000
#: Largest Pareto set reported.
MAX_PARETO = 40
#: Bytes the search keeps per evaluated candidate: its tuning, unit point, metrics and verdicts
#: (about 2 KiB measured on the pendulum; a margin for several channels and the robust summary).
POOL_BYTES_PER_CANDIDATE = 8192
#: Lanes and steps of the probe that times a search before it runs (:meth:`TuningStudy.estimate_seconds`).
PROBE_LANES, PROBE_STEPS = 256, 100


@dataclass(eq=False)
class _Pool:
    """Every evaluated candidate with its metrics (arrays grown as the search proceeds)."""

    candidates: list = field(default_factory=list)
    units: list = field(default_factory=list)       # (space index, unit-cube point)
    metrics: dict = field(default_factory=dict)     # key -> list of float
    ok: list = field(default_factory=list)
    robust: list = field(default_factory=list)      # p95 metrics dicts (robust mode) or None
    channels: list = field(default_factory=list)    # m > 1: per-channel metrics, key -> shape (m,)

    def array(self, key: str) -> np.ndarray:
        return np.asarray(self.metrics.get(key, []), dtype=float)


def plan_lanes(plant: SymbolicPlant, settings: PlantSettings, scenarios: int,
               memory_budget_gib: float | None = None) -> int:
    """Lanes simulated at once, from the Monte Carlo memory plan; refuse a study beyond the budget.

    Parameters
    ----------
    plant : SymbolicPlant
    settings : PlantSettings
        Its ``simulation.t_final`` / ``dt`` fix the steps per run.
    scenarios : int
        Runs per candidate (1, or 1 + the drawn plants of the robust mode).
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
    # the lanes of one evaluation group (at least one candidate's) are kept at once
    study = study_plan(settings.simulation, max(int(scenarios), MAX_LANES), 1, len(plant.parameters), chunk_size=MAX_LANES,
                       memory_budget_gib=memory_budget_gib)
    plan, steps, budget = study.plan, study.steps, study.budget_gib
    if study.over_budget:
        hints = [f"fewer {parameter('samples')}"] if scenarios > 1 else []
        hints.append(f"fewer steps per run (simulation.t_final / simulation.dt = {steps} steps)")
        raise SpecError(f"tuning needs an estimated {gib(plan.total)} of memory ({scenarios} run(s) per "
                        f"candidate of {steps} steps, {gib(plan.per_process)} per chunk of {plan.chunk} runs), "
                        f"above the memory budget of {budget:g} GiB; use " + " or ".join(hints))
    return plan.chunk


def check_pool_memory(budget: int, controllers: int, memory_budget_gib: float | None = None) -> None:
    """Refuse a ``--budget`` whose evaluated candidates alone exceed the memory budget.

    Raises
    ------
    SpecError
        With the estimate and the largest budget that fits.
    """
    limit = (DEFAULT_MEMORY_BUDGET_GIB if memory_budget_gib is None else float(memory_budget_gib)) * 2 ** 30
    need = (int(budget) + 1) * int(controllers) * POOL_BYTES_PER_CANDIDATE
    if need > limit:
        fits = max(1, int(limit // (POOL_BYTES_PER_CANDIDATE * max(1, controllers))) - 1)
        raise SpecError(f"{parameter('budget')} {budget} keeps an estimated {gib(need)} of candidates "
                        f"({POOL_BYTES_PER_CANDIDATE} bytes each, {controllers} controller(s)), above the memory "
                        f"budget of {limit / 2 ** 30:g} GiB; the largest budget that fits is {fits}")


class TuningStudy:
    """The search for one controller (one or several DT-NMPC weightings).

    Parameters
    ----------
    plant : SymbolicPlant
    analysis : Analysis
    controller : str
        A registered controller.
    specs : Specs
    weightings : sequence of str
        DT-NMPC weightings searched (a law without weightings ignores them).
    scenario_parameters : numpy.ndarray, shape (S, m), optional
        Robust mode: each candidate also runs on these plants; the specs must hold
        at their 95th percentile and every one of these runs must succeed.
    memory_budget_gib : float, optional
        See :func:`plan_lanes`.

    Raises
    ------
    SpecError
        When one candidate's runs would exceed the memory budget.
    """

    def __init__(self, plant: SymbolicPlant, analysis: Analysis, controller: str, specs: Specs,
                 weightings: Sequence[str] = ("paper",), scenario_parameters: np.ndarray | None = None,
                 memory_budget_gib: float | None = None):
        self.plant, self.analysis, self.controller, self.specs = plant, analysis, controller, specs
        self.settings = analysis.settings
        self.dt = float(self.settings.simulation.dt)
        # reports of several outputs are per channel (the search itself reads worst-case columns)
        self.mimo = plant.m > 1
        self.spaces = law_search(controller).spaces(plant, analysis, weightings, self.dt)
        self.base = design(analysis, controller, dt=self.dt, parametric=True)
        self.memory_budget_gib = memory_budget_gib
        self.set_scenarios(scenario_parameters)
        self.pool = _Pool()
        self._stability: dict = {}

    def set_scenarios(self, scenario_parameters: np.ndarray | None) -> None:
        """The plants each candidate runs on: the nominal one, then ``scenario_parameters`` (robust mode).

        Raises
        ------
        SpecError
            When one candidate's runs would exceed the memory budget.
        """
        nominal = np.asarray(self.settings.plant_parameter_values, dtype=float)[None, :]
        self.scenarios = nominal if scenario_parameters is None else np.vstack([nominal, scenario_parameters])
        self.lanes_per_chunk = plan_lanes(self.plant, self.settings, len(self.scenarios), self.memory_budget_gib)

    def estimate_seconds(self, current: Candidate, budget: int, validate: int = 0, verify_runs: int = 0,
                         verify_integrator: str = "rk45", scenarios: int | None = None) -> tuple[float, float]:
        """Wall time of the whole search of this controller, timed on a probe before it runs.

        The probe runs :data:`PROBE_LANES` lanes of the file's candidate for :data:`PROBE_STEPS`
        steps (fewer lanes and steps run per lane-step slower, so the estimate errs long), and
        one run of ``verify_integrator`` of as many steps; the search then costs (budget + 1)
        candidates x S scenarios x K steps of lanes, the validation ``validate`` x K, and the
        verification ``verify_runs`` single runs of K steps. ``scenarios`` is S (default: the
        study's), so a robust search is bounded before its plants are drawn.

        Returns
        -------
        (per_candidate, fixed) : float, float
            Seconds per candidate of the search, and of what does not depend on the budget
            (the validation and the verification).
        """
        import time  # start-up time: only a search times itself
        steps = max(1, int(round(float(self.settings.simulation.t_final) / self.dt)))
        probe_steps = min(steps, PROBE_STEPS)
        S = len(self.scenarios) if scenarios is None else int(scenarios)
        lanes = max(1, min(PROBE_LANES, self.lanes_per_chunk, (budget + 1) * S))
        short = simulation_settings(self.settings, t_final=probe_steps * self.dt)
        values = np.tile(np.asarray(current.values, dtype=float), (lanes, 1))
        P = np.tile(self.scenarios, (lanes, 1))[:lanes]
        start = time.perf_counter()
        self._run_lanes(values, P, short)
        per_lane_step = (time.perf_counter() - start) / (lanes * probe_steps)
        per_verify_step = 0.0
        if verify_runs:
            start = time.perf_counter()
            accurate = simulation_settings(self.settings, t_final=probe_steps * self.dt, integrator=verify_integrator)
            self._run_lanes(values[:1], P[:1], accurate)
            per_verify_step = (time.perf_counter() - start) / probe_steps
        return (per_lane_step * S * steps,
                per_lane_step * validate * steps + per_verify_step * verify_runs * steps)

    # -- evaluation
    def evaluate(self, cands: list[Candidate], units: list | None = None) -> None:
        """Simulate candidates (x scenarios) and add them to the pool.

        The C x S lanes are run in chunks of :attr:`lanes_per_chunk` (the memory plan);
        the metrics of a lane do not depend on the chunk it ran in.
        """
        S = len(self.scenarios)
        group = max(1, self.lanes_per_chunk // S)  # candidates whose lanes are kept at once
        for start in range(0, len(cands), group):
            chunk = cands[start:start + group]
            C = len(chunk)
            vals = np.array([c.values for c in chunk], dtype=float)  # (C, k)
            m, complete = self._run_lanes(np.repeat(vals, S, axis=0), np.tile(self.scenarios, (C, 1)))
            if self.mimo:  # the nominal lanes' per-channel metrics, for the report
                per = m.pop("per_channel")
                self.pool.channels.extend({k: np.asarray(per[k]).reshape(C, S, -1)[i, 0].copy() for k in METRIC_NAMES}
                                          for i in range(C))
            for key in METRIC_NAMES:
                col = np.asarray(m[key], dtype=float).reshape(C, S)
                self.pool.metrics.setdefault(key, []).extend(col[:, 0].tolist())
            ok_all = complete.reshape(C, S)
            self.pool.ok.extend(ok_all[:, 0].tolist())
            if S > 1:
                for i in range(C):
                    self.pool.robust.append(_robust_summary(m, i, S, ok_all[i, 1:]))
            else:
                self.pool.robust.extend([None] * C)
        self.pool.candidates.extend(cands)
        self.pool.units.extend(units if units is not None else [None] * len(cands))

    def run_candidate(self, i: int, P: np.ndarray, simulation: SimulationSpec | None = None
                      ) -> tuple[dict, np.ndarray]:
        """Candidate i on the plants P (shape (L, p)), with other simulation settings if given.

        What the search measures, elsewhere: the verification with an accurate integrator
        (``simulation`` with ``integrator = "rk45"``) and the validation on fresh draws.

        Returns
        -------
        metrics : dict of numpy.ndarray, shape (L,)
            Worst-case columns for m > 1 (and ``"per_channel"``: shape (L, m) each).
        complete : numpy.ndarray of bool, shape (L,)
        """
        return self.run_candidates([i], P, simulation)

    def run_candidates(self, indices, P: np.ndarray, simulation: SimulationSpec | None = None
                       ) -> tuple[dict, np.ndarray]:
        """Candidates ``indices`` (C of them) on the plants P (shape (L, p)), as lanes of one batch.

        Lane c * L + j is candidate ``indices[c]`` on plant P[j] (each its own tuning values):
        what :meth:`run_candidate` measures for each, chunked as the search's lanes are.

        Returns
        -------
        metrics : dict of numpy.ndarray, shape (C * L,)
        complete : numpy.ndarray of bool, shape (C * L,)
        """
        P = np.asarray(P, dtype=float)
        vals = np.array([self.pool.candidates[i].values for i in indices], dtype=float).reshape(len(indices), -1)
        return self._run_lanes(np.repeat(vals, len(P), axis=0), np.tile(P, (len(indices), 1)), simulation)

    def _run_lanes(self, values: np.ndarray, P: np.ndarray,
                   simulation: SimulationSpec | None = None) -> tuple[dict, np.ndarray]:
        """Metrics of L lanes, lane i with tuning values[i] (shape (L, k)) on plant parameters P[i].

        Returns
        -------
        metrics : dict of numpy.ndarray, shape (L,)
            :func:`~dtnmpc_cli.metrics.batch_metrics` as ``simulate`` computes them
            (with the reference input and the input limits).
        complete : numpy.ndarray of bool, shape (L,)
        """
        L = values.shape[0]
        parts, oks = [], []
        simulation = self.settings.simulation if simulation is None else simulation
        together = simulation.integrator in ("backward-euler", "rk45")
        # backward Euler and rk45 run lanes together (a tuning value per lane); the batch runs radau
        # lane by lane through the single-run simulator, which takes one value per tuning symbol:
        # there, one lane per call
        step = self.lanes_per_chunk if together else 1
        for lo in range(0, L, step):
            hi = min(L, lo + step)
            if together:
                law = self.base.with_tuning_values([values[lo:hi, j].copy() for j in range(values.shape[1])])
            else:
                law = self.base.with_tuning_values([float(v) for v in values[lo]])
            traj = simulate_batch(self.plant, law, P[lo:hi], settings=self.settings, simulation=simulation)
            assert isinstance(traj, BatchTrajectory)  # keep="trajectories"
            parts.append(traj.measure(has_virtual_input(self.controller)))
            oks.append(traj.status == STATUS_CODES["ok"])
        if self.mimo:  # (L, m) per channel; the search reads the worst-case columns
            per = {k: np.concatenate([np.asarray(p[k], dtype=float) for p in parts]) for k in METRIC_NAMES}
            metrics = worst_case(per)
            metrics["per_channel"] = per
            return metrics, np.concatenate(oks)
        metrics = {k: np.concatenate([np.asarray(p[k], dtype=float).reshape(-1) for p in parts])
                   for k in METRIC_NAMES}
        return metrics, np.concatenate(oks)

    def _spec_metrics(self) -> dict:
        """The metrics the specs are judged on: nominal, or the 95th percentile (robust mode)."""
        if len(self.scenarios) == 1:
            return {k: self.pool.array(k) for k in METRIC_NAMES}
        return {k: np.array([r[k] for r in self.pool.robust], dtype=float) for k in METRIC_NAMES}

    def scores(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(feasible, violation, objective) per pooled candidate."""
        sm = self._spec_metrics()
        viol = self.specs.violations(sm, self.dt)
        ok = np.asarray(self.pool.ok, dtype=bool)
        if len(self.scenarios) > 1:
            ok = ok & np.array([r["all_ok"] for r in self.pool.robust], dtype=bool)
        total = np.where(ok, np.sum(np.minimum(viol, 1e6), axis=1) + 1e6 * np.any(np.isinf(viol), axis=1), np.inf)
        feasible = ok & np.all(viol == 0.0, axis=1)
        objective = np.where(np.isfinite(sm["iae"]), sm["iae"], np.inf)
        return feasible, total, objective

    def stable(self, i: int):
        """The sampled-data verdict of candidate i (cached): True, False or None."""
        c = self.pool.candidates[i]
        if c.key not in self._stability:
            law = self.base.with_tuning_values(c.values)
            try:
                st = local_stability(self.plant, law, self.settings, dt=self.dt)
                s = st.sampled
                self._stability[c.key] = (None if s is None else s.stable,
                                          None if s is None else s.spectral_radius,
                                          "" if s is None else s.note)
            except (ValueError, ArithmeticError) as exc:
                self._stability[c.key] = (None, None, f"not computed: {exc}")
        return self._stability[c.key]

    def feasible_order(self):
        """The feasible candidates whose sampled-data loop is stable, least IAE first (a generator:
        each stability check, about a millisecond, is made when the candidate is reached)."""
        feasible, _, objective = self.scores()
        for i in np.lexsort((objective, ~feasible)):  # feasible first, then by IAE
            if not feasible[i]:
                return
            if self.stable(int(i))[0] is True:
                yield int(i)

    def best_eligible(self) -> tuple[int | None, bool]:
        """(index, feasible): the least-IAE feasible stable candidate, else the nearest stable one."""
        for i in self.feasible_order():
            return i, True
        feasible, total, objective = self.scores()
        near = [i for i in np.lexsort((objective, total)) if np.isfinite(total[i])]
        for i in near:
            if self.stable(int(i))[0] is True:
                return int(i), False
        return None, False

    # -- the search
    def run(self, budget: int, seed: int, extra: Sequence[Candidate] = ()) -> None:
        """Screen and refine, spending ``budget`` candidate loops (plus ``extra``)."""
        from scipy.stats import qmc  # lazy: scipy.stats is slow to import, a start-up cost for every tune
        if extra:
            self.evaluate(list(extra))
        n_spaces = len(self.spaces)
        per_space = [budget // n_spaces + (1 if s < budget % n_spaces else 0) for s in range(n_spaces)]
        refine_budget = []
        for s, space in enumerate(self.spaces):
            n_screen = max(1, int(round(per_space[s] * SCREEN_FRACTION))) if per_space[s] > 1 else per_space[s]
            if n_screen == 0:
                refine_budget.append(0)
                continue
            sobol = qmc.Sobol(space.dim, scramble=True, seed=np.random.default_rng([seed, s]))
            with _warnings.catch_warnings():
                _warnings.simplefilter("ignore")  # balance warning for sizes other than 2^m
                U = sobol.random(n_screen)
            self.evaluate([space.candidate(u) for u in U], [(s, u) for u in U])
            refine_budget.append(per_space[s] - n_screen)
        # refine: shrinking boxes around the best point of each space
        for rnd in range(REFINE_ROUNDS):
            for s, space in enumerate(self.spaces):
                n = refine_budget[s] // REFINE_ROUNDS + (1 if rnd < refine_budget[s] % REFINE_ROUNDS else 0)
                if n <= 0:
                    continue
                center = self._center(s)
                if center is None:
                    center = np.full(space.dim, 0.5)
                half = 0.25 * 0.5 ** rnd
                lhs = qmc.LatinHypercube(space.dim, seed=np.random.default_rng([seed, s, rnd + 1]))
                U = np.clip(center + (2.0 * lhs.random(n) - 1.0) * half, 0.0, 1.0)
                self.evaluate([space.candidate(u) for u in U], [(s, u) for u in U])

    def _center(self, s: int) -> np.ndarray | None:
        """Unit point of the best eligible candidate found in space s (feasible by IAE, else nearest)."""
        feasible, total, objective = self.scores()
        idx = np.array([i for i, u in enumerate(self.pool.units) if u is not None and u[0] == s], dtype=int)
        if not idx.size:
            return None
        feas = idx[feasible[idx]]
        near = idx[np.isfinite(total[idx])]
        for ranked in (feas[np.argsort(objective[feas], kind="stable")],
                       near[np.lexsort((objective[near], total[near]))]):
            for i in ranked[:10]:
                if self.stable(int(i))[0] is True:
                    return np.asarray(self.pool.units[i][1])
        return None

    def pareto(self, chosen: int | None = None) -> list[int]:
        """Indices of the stable, successful candidates not dominated in (settling time, max |u|)
        among those meeting the overshoot spec (and, robust, whose runs all succeed)."""
        feasible, total, _ = self.scores()
        sm = self._spec_metrics()
        ts, um, ov = sm["settling_time_s"], sm["u_max_abs"], sm["overshoot_pct"]
        lim = self.specs.overshoot_pct
        pool_ok = np.isfinite(total) & np.isfinite(ts) & np.isfinite(um)
        if lim is not None:
            pool_ok &= ov <= lim
        alive = set(np.nonzero(pool_ok)[0].tolist())
        for _ in range(20):
            front = _nondominated([i for i in sorted(alive)], ts, um)
            if len(front) > MAX_PARETO:
                front = [front[int(j)] for j in np.linspace(0, len(front) - 1, MAX_PARETO).round()]
            bad = [i for i in front if self.stable(i)[0] is not True]
            if not bad:
                return sorted(front, key=lambda i: (ts[i], um[i]))
            alive -= set(bad)
        return []

    def metrics_of(self, i: int) -> dict:
        """Candidate i's nominal metrics as ``simulate --json`` reports them (per channel for m > 1)."""
        if self.mimo:
            return channel_metric_dict(self.pool.channels[i], self.plant, self.controller)
        return metric_dict({k: self.pool.metrics[k][i] for k in METRIC_NAMES}, self.controller)


def _robust_summary(m: dict, i: int, S: int, ok_samples: np.ndarray) -> dict:
    """95th percentiles over the drawn plants (lanes 1..S-1 of candidate i)."""
    out: dict = {"all_ok": bool(np.all(ok_samples)), "failed": int(np.sum(~ok_samples)), "samples": S - 1}
    for key in METRIC_NAMES:
        col = np.asarray(m[key], dtype=float).reshape(-1, S)[i, 1:]
        out[key] = float(np.percentile(col, 95)) if np.all(np.isfinite(col)) else math.inf
    return out


def _nondominated(idx: list[int], a: np.ndarray, b: np.ndarray) -> list[int]:
    """Indices not dominated in (a, b), both minimised (ties keep one point)."""
    pts = sorted(idx, key=lambda i: (a[i], b[i]))
    out, best_b = [], math.inf
    for i in pts:
        if b[i] < best_b:
            out.append(i)
            best_b = b[i]
    return out
