"""Tuning to specs: search the controller tuning that meets settling, overshoot and |u| specs.

Among the tunings whose closed loop meets every given spec (settling time,
overshoot, max |u|; a spec left out is not constrained) and whose sampled-data
loop is stable at the reference (:func:`~dtnmpc_cli.stability.local_stability`,
"not decided" does not count), the search returns the one of least IAE.

Speed comes from the batch simulator: every candidate is one lane of
:func:`~dtnmpc_cli.batch.simulate_batch`. The law is compiled once with the
tuning as extra symbolic arguments (DT-NMPC: row rho of T_hat and lambda R;
FLC: the gains k_0 .. k_(rho-1)); :meth:`~dtnmpc_cli.controllers.law.CompiledLaw.with_tuning_values` binds
per-lane arrays of them, so N candidates are one numpy pass per sample. The metrics are
:func:`~dtnmpc_cli.metrics.batch_metrics`, i.e. what ``simulate`` reports for
a file with that tuning.

Only effective knobs are searched (unit cube -> tuning, values rounded to 4
significant digits so that the written file reproduces the candidate):

- DT-NMPC, ``paper``: k_h cancels from law (20) (T_hat and R both carry it),
  so tau (= Ty, log scale) and lambda R_bar are searched; kh and Rbar stay the
  file's, lambda varies. lambda is searched as the ratio of lambda R to
  T_hat[rho, rho] A(x0)^2 (A the decoupling term), log10 in [-5, 3], which
  makes the range independent of the plant's units;
- ``integral``: the horizon h = kh dt (integer kh, log scale) and the same ratio;
- ``derivative``: tau, the ratio and alpha in q_1 = alpha tau^2 (q_2.. = 0);
- FLC: the settling time of Bessel poles (log scale).

A square plant of m > 1 inputs and outputs is searched the same way, every
candidate a lane of the MIMO batch (the parametric laws take the rows
T_hat_i[rho_i, .] and lambda R_i, or the gains k_ik, of every output):

- DT-NMPC (``paper`` weighting only): one tau_i (= ``Ty``, a list, log scale)
  per output and one lambda, searched as the ratio of lambda to the geometric
  mean over outputs of T_hat_i[rho_i, rho_i] |A_i(x0)|^2 / (k_h R_bar_i)
  (A_i(x0) row i of the decoupling matrix), log10 in the same range;
- FLC: one Bessel settling time per output (``bessel_settling_time``, a list).

The specs apply to every channel: the search reads worst-case columns (the
largest settling time and overshoot over the outputs, the largest max |u|
over the inputs, rise time the largest, IAE / ISE / effort summed over the
channels; :func:`worst_case`) where it reads a single run's metrics, and
reports the per-channel metrics as ``simulate`` does.

A space-filling screen (scrambled Sobol, seeded) spends half the budget; the
rest refines in boxes shrinking around the best eligible point (or the nearest
to feasible). Deterministic for a given seed.
"""

from __future__ import annotations

import math
import warnings as _warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..analysis import Analysis, analyse
from ..batch import STATUS_CODES, simulate_batch
from ..controllers import design_dtnmpc, design_flc, has_virtual_input
from ..controllers.flc import bessel_poles, gains_from_poles
from ..controllers.weighting import WEIGHTINGS, weighting_matrix
from ..errors import AnalysisRefused, SpecError, parameter
from ..formatting import finite_or_none
from ..metrics import INPUT_METRIC_NAMES, METRIC_NAMES, OUTPUT_METRIC_NAMES
from ..symbolic import SymbolicPlant
from .draws import check_samples, check_seed

__all__ = ["Specs", "Candidate", "TuneResult", "TuningStudy", "tune", "tune_plant",
           "TuneOutcome", "tuned_file_text", "tuned_plant", "spec_warnings",
           "current_candidate", "dtnmpc_candidate", "flc_candidate", "mimo_dtnmpc_candidate", "mimo_flc_candidate",
           "worst_case", "worst_case_metrics", "plan_lanes", "SPEC_KEYS", "DEFAULT_BUDGET",
           "DEFAULT_SEED", "SCREEN_FRACTION", "REFINE_ROUNDS"]

#: The metrics a spec may bound: settling time, overshoot and max |u|.
SPEC_KEYS = ("settling_time_s", "overshoot_pct", "u_max_abs")
#: Candidate tunings evaluated per controller when ``--budget`` is not given.
DEFAULT_BUDGET = 2000
#: The seed of the search design when ``--seed`` is not given.
DEFAULT_SEED = 0
#: Share of the budget spent on the space-filling screen.
SCREEN_FRACTION = 0.5
#: Rounds of the shrinking-box refinement (the box halves each round).
REFINE_ROUNDS = 4
#: Largest number of lanes per batch call (the memory plan may make it smaller).
MAX_LANES = 4000
#: log10 range of lambda R / (T_hat[rho, rho] A(x0)^2).
RATIO_RANGE = (-5.0, 3.0)
#: Range of alpha in q_1 = alpha tau^2 (derivative weighting).
ALPHA_RANGE = (0.0, 4.0)
#: Largest Pareto set reported.
MAX_PARETO = 40


def _sig(x: float, digits: int = 4) -> float:
    """x rounded to ``digits`` significant digits (the value written to the file)."""
    return float(f"{x:.{digits}g}")


@dataclass(frozen=True)
class Specs:
    """Upper bounds on settling time (s), overshoot (%) and max |u|; None = not constrained."""

    settling_time_s: float | None = None
    overshoot_pct: float | None = None
    u_max_abs: float | None = None

    def __post_init__(self):
        for key in SPEC_KEYS:
            v = getattr(self, key)
            if v is not None and (not math.isfinite(v) or v < 0):
                raise SpecError(f"{parameter(key)} must be a finite number >= 0, got {v}")

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in SPEC_KEYS if getattr(self, k) is not None}

    def violations(self, metrics: dict, dt: float) -> np.ndarray:
        """Relative amount by which each spec is missed, shape (N, 3); 0 when met, inf when undefined.

        Normalised by the limit (at least dt for settling, 1 % for overshoot).
        """
        N = len(metrics["iae"])
        out = np.zeros((N, 3))
        floors = {"settling_time_s": dt, "overshoot_pct": 1.0, "u_max_abs": 1e-9}
        for j, key in enumerate(SPEC_KEYS):
            lim = getattr(self, key)
            if lim is None:
                continue
            m = np.asarray(metrics[key], dtype=float)
            with np.errstate(invalid="ignore"):
                v = np.maximum(0.0, (m - lim) / max(lim, floors[key]))
            out[:, j] = np.where(np.isfinite(m), v, np.inf)
        return out


@dataclass(frozen=True)
class Candidate:
    """One tuning: what the file would say, and the lane values of the parametric law."""

    controller: str
    tuning: dict
    values: tuple

    @property
    def key(self) -> tuple:
        return tuple(sorted((k, _frozen(v)) for k, v in self.tuning.items()))


def _frozen(v):
    """A tuning value as a hashable one (lists, also nested, as tuples)."""
    return tuple(_frozen(e) for e in v) if isinstance(v, (list, tuple)) else v


# ---------------------------------------------------------------- search spaces

class _Space:
    """Unit cube -> candidates for one controller / weighting."""

    dim: int = 1

    def candidate(self, x: np.ndarray) -> Candidate:  # pragma: no cover - interface
        raise NotImplementedError


class _DtnmpcSpace(_Space):
    def __init__(self, plant: SymbolicPlant, analysis: Analysis, weighting: str, dt: float):
        tun = plant.spec.controllers.dtnmpc
        self.weighting = weighting
        self.rho = analysis.relative_degree
        self.dt = dt
        self.kh, self.rbar, self.lie = int(tun.kh), float(tun.Rbar), tun.lie
        self.ty_file = float(tun.Ty)
        dec0 = analysis.decoupling_at_x0
        self.dec2 = float(dec0) ** 2 if dec0 not in (None, 0) and math.isfinite(dec0) else 1.0
        t_final = float(plant.spec.simulation.t_final)
        # the search box stays inside the ranges the plant file validates, so a written file checks
        ty_max, kh_max = _spec_limit("Ty"), int(_spec_limit("kh"))
        self.tau_range = (min(3 * dt, ty_max / 2), min(ty_max, max(4 * dt, t_final / 3)))
        self.kh_range = (min(3, kh_max), min(kh_max, max(4, int(t_final / (3 * dt)))))
        self.dim = 3 if weighting == "derivative" else 2

    def candidate(self, x) -> Candidate:
        rho, dt = self.rho, self.dt
        q_list = None
        if self.weighting == "integral":
            kh = int(round(_log_map(x[0], *self.kh_range)))
            tau = self.ty_file
        else:
            kh = self.kh
            tau = _sig(_log_map(x[0], *self.tau_range))
            if self.weighting == "derivative":
                alpha = ALPHA_RANGE[0] + x[2] * (ALPHA_RANGE[1] - ALPHA_RANGE[0])
                q_list = [_sig(alpha * tau ** 2)] + [0.0] * (rho - 1)
        t_hat = weighting_matrix(self.weighting, tau, rho, kh, dt, q_list)
        ratio = 10.0 ** (RATIO_RANGE[0] + x[1] * (RATIO_RANGE[1] - RATIO_RANGE[0]))
        lam = min(_sig(ratio * t_hat[rho, rho] * self.dec2 / (kh * self.rbar)), _spec_limit("lambda_"))
        return dtnmpc_candidate(tau, lam, kh, self.rbar, self.weighting, q_list, rho, dt)


class _MimoDtnmpcSpace(_Space):
    """tau_1 .. tau_m (log) and the lambda ratio, ``paper`` weighting, for m > 1 outputs."""

    def __init__(self, plant: SymbolicPlant, analysis: Analysis, weighting: str, dt: float):
        from ..controllers.dtnmpc import per_channel
        if weighting != "paper":
            raise SpecError(f"tuning a plant of {plant.m} inputs searches the 'paper' weighting only, not "
                            f"{weighting!r}; set weighting = \"paper\" in [controllers.dtnmpc] or pass "
                            f"{parameter('weighting')} paper")
        tun = plant.spec.controllers.dtnmpc
        self.m, self.dt, self.weighting = plant.m, dt, weighting
        self.rhos = tuple(analysis.relative_degrees)
        self.kh = int(tun.kh)
        self.rbar_file = tun.Rbar
        self.rbars = per_channel(tun.Rbar, plant.m, "controllers.dtnmpc.Rbar", plant)
        A0 = np.asarray(analysis.decoupling_matrix_at_x0, dtype=float)
        rows = np.linalg.norm(A0, axis=1) ** 2 if A0.shape == (plant.m, plant.m) else np.ones(plant.m)
        self.row2 = np.where(np.isfinite(rows) & (rows > 0), rows, 1.0)
        t_final = float(plant.spec.simulation.t_final)
        ty_max = _spec_limit("Ty")
        self.tau_range = (min(3 * dt, ty_max / 2), min(ty_max, max(4 * dt, t_final / 3)))
        self.dim = plant.m + 1

    def candidate(self, x) -> Candidate:
        taus = [_sig(_log_map(x[i], *self.tau_range)) for i in range(self.m)]
        d = [weighting_matrix("paper", tau, rho, self.kh, self.dt)[rho, rho] for tau, rho in zip(taus, self.rhos)]
        scale = math.exp(float(np.mean([math.log(di * a2 / (self.kh * rb))
                                        for di, a2, rb in zip(d, self.row2, self.rbars)])))
        ratio = 10.0 ** (RATIO_RANGE[0] + x[self.m] * (RATIO_RANGE[1] - RATIO_RANGE[0]))
        lam = min(_sig(ratio * scale), _spec_limit("lambda_"))
        return mimo_dtnmpc_candidate(taus, lam, self.kh, self.rbar_file, self.rbars, self.rhos, self.dt)


def mimo_dtnmpc_candidate(taus, lam: float, kh: int, rbar_file, rbars, rhos, dt: float,
                          weighting: str = "paper", q_list=None) -> Candidate:
    """A DT-NMPC candidate of m > 1 outputs: the file's keys (``Ty`` a list) and the lane values
    (the rows T_hat_i[rho_i, .] of every output, then lambda R_i = lambda k_h R_bar_i)."""
    rows = []
    for tau, rho in zip(taus, rhos):
        rows.extend(float(v) for v in weighting_matrix(weighting, tau, rho, kh, dt, q_list)[rho])
    rbar_value = list(rbar_file) if isinstance(rbar_file, (list, tuple)) else rbar_file
    tuning = {"Ty": list(taus), "lambda": lam, "kh": kh, "Rbar": rbar_value, "weighting": weighting}
    if q_list is not None:
        tuning["derivative_weights"] = list(q_list)
    return Candidate("dtnmpc", tuning, (*rows, *(float(lam * kh * r) for r in rbars)))


class _MimoFlcSpace(_Space):
    """One Bessel settling time per output (log), for m > 1 outputs."""

    def __init__(self, plant: SymbolicPlant, analysis: Analysis, dt: float):
        self.rhos = tuple(analysis.relative_degrees)
        self.dim = plant.m
        t_final = float(plant.spec.simulation.t_final)
        self.range = (10 * dt, max(11 * dt, t_final / 2))

    def candidate(self, x) -> Candidate:
        return mimo_flc_candidate([_sig(_log_map(x[i], *self.range)) for i in range(self.dim)], self.rhos)


def mimo_flc_candidate(settling, rhos) -> Candidate:
    """An FLC candidate of m > 1 outputs: Bessel poles of output i's settling time, gains k_i0 .. in order."""
    gains = [float(g) for ts, rho in zip(settling, rhos) for g in gains_from_poles(bessel_poles(rho, ts))]
    return Candidate("flc", {"bessel_settling_time": list(settling)}, tuple(gains))


def worst_case(per_channel: dict) -> dict:
    """Per-channel metrics (arrays of shape (N, m)) reduced to the columns the specs judge, shape (N,).

    The largest settling time, overshoot, rise time and steady-state error over the outputs
    and the largest max |u|, max |du| and saturated share over the inputs (max |v| over the
    outputs); IAE, ISE and effort summed over the channels. NaN in any channel stays NaN.
    """
    out = {}
    for key in METRIC_NAMES:
        col = np.asarray(per_channel[key], dtype=float)
        if key == "steady_state_error":
            col = np.abs(col)
        out[key] = np.sum(col, axis=-1) if key in ("iae", "ise", "effort") else np.max(col, axis=-1)
    return out


def worst_case_metrics(metrics: dict | None) -> dict | None:
    """A reported metrics dict as one number per metric: itself for one output; for the
    per-channel form of several outputs, :func:`worst_case` of its values (None if any is None)."""
    if metrics is None or "input_metrics" not in metrics:
        return metrics
    outs = [v for k, v in metrics.items() if k != "input_metrics"]
    ins = list(metrics["input_metrics"].values())
    out = {}
    for key in METRIC_NAMES:
        vals = [c.get(key) for c in (outs if key in OUTPUT_METRIC_NAMES else ins) if key in c]
        if not vals:
            continue
        if any(v is None for v in vals):
            out[key] = None
        elif key == "steady_state_error":
            out[key] = max(abs(v) for v in vals)
        else:
            out[key] = sum(vals) if key in ("iae", "ise", "effort") else max(vals)
    return out


def _spec_limit(field_name: str) -> float:
    """The upper bound (``le``) the plant file's ``[controllers.dtnmpc]`` validation puts on a key."""
    from ..spec import DtnmpcTuning
    for meta in DtnmpcTuning.model_fields[field_name].metadata:
        if getattr(meta, "le", None) is not None:
            return float(meta.le)
    return math.inf  # pragma: no cover - the spec states every bound searched here


def dtnmpc_candidate(tau: float, lam: float, kh: int, rbar: float, weighting: str, q_list, rho: int,
                     dt: float) -> Candidate:
    """A DT-NMPC candidate: the file's keys and the lane values (row rho of T_hat, lambda R)."""
    t_hat = weighting_matrix(weighting, tau, rho, kh, dt, q_list)
    lam_r = lam * kh * rbar  # as design_dtnmpc computes it
    tuning = {"Ty": tau, "lambda": lam, "kh": kh, "Rbar": rbar, "weighting": weighting}
    if q_list is not None:
        tuning["derivative_weights"] = list(q_list)
    return Candidate("dtnmpc", tuning, (*[float(v) for v in t_hat[rho]], float(lam_r)))


class _FlcSpace(_Space):
    dim = 1

    def __init__(self, plant: SymbolicPlant, analysis: Analysis, dt: float):
        self.rho = analysis.relative_degree
        t_final = float(plant.spec.simulation.t_final)
        self.range = (10 * dt, max(11 * dt, t_final / 2))

    def candidate(self, x) -> Candidate:
        ts = _sig(_log_map(x[0], *self.range))
        return flc_candidate(ts, self.rho)


def flc_candidate(settling: float, rho: int) -> Candidate:
    """An FLC candidate with Bessel poles of the given settling time."""
    gains = gains_from_poles(bessel_poles(rho, settling))
    return Candidate("flc", {"bessel_settling_time": settling}, tuple(float(g) for g in gains))


def _log_map(x: float, lo: float, hi: float) -> float:
    return float(math.exp(math.log(lo) + float(x) * (math.log(hi) - math.log(lo))))


# ---------------------------------------------------------------- evaluation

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


def plan_lanes(plant: SymbolicPlant, scenarios: int, memory_budget_gib: float | None = None) -> int:
    """Lanes simulated at once, from the Monte Carlo memory plan; refuse a study beyond the budget.

    Parameters
    ----------
    plant : SymbolicPlant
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
    from .memory import format_gib as gib
    from .memory import study_plan
    # the lanes of one evaluation group (at least one candidate's) are kept at once
    study = study_plan(plant, max(int(scenarios), MAX_LANES), 1, len(plant.parameters), chunk_size=MAX_LANES,
                       memory_budget_gib=memory_budget_gib)
    plan, steps, budget = study.plan, study.steps, study.budget_gib
    if study.over_budget:
        hints = [f"fewer {parameter('samples')}"] if scenarios > 1 else []
        hints.append(f"fewer steps per run (simulation.t_final / simulation.dt = {steps} steps)")
        raise SpecError(f"tuning needs an estimated {gib(plan.total)} of memory ({scenarios} run(s) per "
                        f"candidate of {steps} steps, {gib(plan.per_process)} per chunk of {plan.chunk} runs), "
                        f"above the memory budget of {budget:g} GiB; use " + " or ".join(hints))
    return plan.chunk


class TuningStudy:
    """The search for one controller (one or several DT-NMPC weightings).

    Parameters
    ----------
    plant : SymbolicPlant
    analysis : Analysis
    controller : {"dtnmpc", "flc"}
    specs : Specs
    weightings : sequence of str
        DT-NMPC weightings searched (ignored for FLC).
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
        self.dt = float(plant.spec.simulation.dt)
        self.mimo = plant.m > 1
        if self.mimo:
            self.spaces = ([_MimoDtnmpcSpace(plant, analysis, w, self.dt) for w in weightings]
                           if controller == "dtnmpc" else [_MimoFlcSpace(plant, analysis, self.dt)])
            self.base = (design_dtnmpc(analysis, dt=self.dt, parametric=True) if controller == "dtnmpc"
                         else design_flc(analysis, parametric=True))
        elif controller == "dtnmpc":
            self.base = design_dtnmpc(analysis, dt=self.dt, parametric=True)
            self.spaces = [_DtnmpcSpace(plant, analysis, w, self.dt) for w in weightings]
        else:
            self.base = design_flc(analysis, parametric=True)
            self.spaces = [_FlcSpace(plant, analysis, self.dt)]
        nominal = np.asarray(plant.plant_parameter_values, dtype=float)[None, :]
        self.scenarios = nominal if scenario_parameters is None else np.vstack([nominal, scenario_parameters])
        self.lanes_per_chunk = plan_lanes(plant, len(self.scenarios), memory_budget_gib)
        self.pool = _Pool()
        self._stability: dict = {}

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

    def _run_lanes(self, values: np.ndarray, P: np.ndarray) -> tuple[dict, np.ndarray]:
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
        backward_euler = self.plant.spec.simulation.integrator == "backward-euler"
        # the batch simulator runs rk45 / radau lane by lane through the single-run simulator,
        # which takes one value per tuning symbol: there, one lane per call
        step = self.lanes_per_chunk if backward_euler else 1
        for lo in range(0, L, step):
            hi = min(L, lo + step)
            if backward_euler:
                law = self.base.with_tuning_values([values[lo:hi, j].copy() for j in range(values.shape[1])])
            else:
                law = self.base.with_tuning_values([float(v) for v in values[lo]])
            traj = simulate_batch(self.plant, law, P[lo:hi], settings=self.plant.spec.simulation)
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
            from ..stability import local_stability
            law = self.base.with_tuning_values(c.values)
            try:
                st = local_stability(self.plant, law, dt=self.dt)
                s = st.sampled
                self._stability[c.key] = (None if s is None else s.stable,
                                          None if s is None else s.spectral_radius,
                                          "" if s is None else s.note)
            except (ValueError, ArithmeticError) as exc:
                self._stability[c.key] = (None, None, f"not computed: {exc}")
        return self._stability[c.key]

    def best_eligible(self) -> tuple[int | None, bool]:
        """(index, feasible): the least-IAE feasible stable candidate, else the nearest stable one."""
        feasible, total, objective = self.scores()
        order = np.lexsort((objective, ~feasible))  # feasible first, then by IAE
        order = [i for i in order if feasible[i]]
        # every candidate in turn until one is stable (a check costs about a millisecond)
        for i in order:
            if self.stable(int(i))[0] is True:
                return int(i), True
        near = [i for i in np.lexsort((objective, total)) if np.isfinite(total[i])]
        for i in near:
            if self.stable(int(i))[0] is True:
                return int(i), False
        return None, False

    # -- the search
    def run(self, budget: int, seed: int, extra: Sequence[Candidate] = ()) -> None:
        """Screen and refine, spending ``budget`` candidate loops (plus ``extra``)."""
        from scipy.stats import qmc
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
            return _channel_metric_dict(self.pool.channels[i], self.plant, self.controller)
        return _metric_dict({k: self.pool.metrics[k][i] for k in METRIC_NAMES}, self.controller)


def _robust_summary(m: dict, i: int, S: int, ok_samples: np.ndarray) -> dict:
    """95th percentiles over the drawn plants (lanes 1..S-1 of candidate i)."""
    out = {"all_ok": bool(np.all(ok_samples)), "failed": int(np.sum(~ok_samples)), "samples": S - 1}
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


def _channel_metric_dict(values: dict, plant: SymbolicPlant, controller: str) -> dict:
    """Per-channel values (key -> shape (m,)) keyed by output name, plus ``input_metrics`` by input name."""
    out = {}
    for i, name in enumerate(plant.output_names):
        out[name] = _metric_dict({k: float(values[k][i]) for k in OUTPUT_METRIC_NAMES}, controller)
    out["input_metrics"] = {name: {k: finite_or_none(float(values[k][j])) for k in INPUT_METRIC_NAMES}
                            for j, name in enumerate(plant.input_names)}
    return out


def _metric_dict(values: dict, controller: str) -> dict:
    d = {k: finite_or_none(v) for k, v in values.items()}
    if controller != "flc":
        d.pop("v_max_abs", None)
    return d


# ---------------------------------------------------------------- results

@dataclass(frozen=True)
class TuneResult:
    """The outcome for one controller.

    Attributes
    ----------
    controller : str
    feasible : bool
        A stable tuning meeting every spec was found.
    tuning : dict or None
        The chosen tuning (file keys), the least-IAE feasible one, else the nearest to feasible.
    metrics : dict or None
        Its nominal closed-loop metrics (what ``simulate`` reports).
    misses : list of dict
        For an infeasible result: spec, limit, value and by how much.
    evaluated : int
        Candidate loops simulated.
    pareto : list of dict
        ``{"tuning", "metrics"}`` sorted by settling time.
    current : dict
        The file's own tuning and its metrics.
    stability : dict
        Sampled-data verdict of the chosen tuning.
    robust : dict or None
        The 95th-percentile metrics over the drawn plants (robust mode).
    note : str
    """

    controller: str
    feasible: bool
    tuning: dict | None
    metrics: dict | None
    misses: list
    evaluated: int
    pareto: list
    current: dict
    stability: dict
    robust: dict | None = None
    note: str = ""


@dataclass(frozen=True, eq=False)
class TuneOutcome:
    """All controllers' results of one ``tune`` run."""

    plant: SymbolicPlant
    specs: Specs
    results: tuple
    budget: int
    seed: int
    robust: dict | None = None
    #: What the user should know about the specs themselves (e.g. one that cannot bind).
    warnings: tuple = ()

    @property
    def all_feasible(self) -> bool:
        return all(r.feasible for r in self.results)


def _misses(specs: Specs, metrics: dict) -> list:
    out = []
    for key in SPEC_KEYS:
        lim = getattr(specs, key)
        if lim is None:
            continue
        v = metrics.get(key)
        if v is None or not math.isfinite(v):
            out.append({"spec": key, "limit": lim, "value": None, "by": None})
        elif v > lim:
            out.append({"spec": key, "limit": lim, "value": v, "by": v - lim})
    return out


def current_candidate(plant: SymbolicPlant, analysis: Analysis, controller: str, dt: float) -> Candidate:
    """The file's own tuning as a candidate."""
    if plant.m > 1:
        return _mimo_current_candidate(plant, analysis, controller, dt)
    rho = analysis.relative_degree
    if controller == "dtnmpc":
        t = plant.spec.controllers.dtnmpc
        q = None if t.derivative_weights is None else [float(v) for v in t.derivative_weights]
        return dtnmpc_candidate(float(t.Ty), float(t.lambda_), int(t.kh), float(t.Rbar), t.weighting, q, rho, dt)
    from ..controllers.flc import flc_gains
    gains, _ = flc_gains(analysis)
    flc = plant.spec.controllers.flc
    tuning = {k: getattr(flc, k) for k in ("gains", "poles", "bessel_settling_time") if getattr(flc, k) is not None}
    return Candidate("flc", tuning, tuple(float(g) for g in gains))


def _mimo_current_candidate(plant: SymbolicPlant, analysis: Analysis, controller: str, dt: float) -> Candidate:
    """The file's own tuning of a plant of m > 1 inputs as a candidate (values of the parametric law)."""
    rhos = tuple(analysis.relative_degrees)
    if controller == "dtnmpc":
        from ..controllers.dtnmpc import mimo_tuning_arguments
        t = plant.spec.controllers.dtnmpc
        tuning = {"Ty": t.Ty if not isinstance(t.Ty, (list, tuple)) else list(t.Ty), "lambda": float(t.lambda_),
                  "kh": int(t.kh), "Rbar": t.Rbar if not isinstance(t.Rbar, (list, tuple)) else list(t.Rbar),
                  "weighting": t.weighting}
        if t.derivative_weights is not None:
            tuning["derivative_weights"] = [float(q) for q in t.derivative_weights]
        return Candidate("dtnmpc", tuning, mimo_tuning_arguments(t, rhos, dt, plant))
    from ..controllers.flc import channel_gains
    flc = plant.spec.controllers.flc
    gains = [float(g) for i, rho in enumerate(rhos) for g in channel_gains(plant, flc, i, rho)[0]]
    tuning = {k: getattr(flc, k) for k in ("gains", "poles", "bessel_settling_time") if getattr(flc, k) is not None}
    return Candidate("flc", tuning, tuple(gains))


def tune(plant: SymbolicPlant, controller: str, specs: Specs, *, weighting: str | None = None,
         budget: int = DEFAULT_BUDGET, seed: int = DEFAULT_SEED, analysis: Analysis | None = None,
         scenario_parameters: np.ndarray | None = None, memory_budget_gib: float | None = None) -> TuneResult:
    """Search one controller's tuning.

    Parameters
    ----------
    plant : SymbolicPlant
    controller : {"dtnmpc", "flc"}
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
    analysis = analysis or analyse(plant)
    if analysis.failure is not None:
        raise AnalysisRefused(plant.file, plant.name, analysis.failure)  # names the file, as simulate does
    dt = float(plant.spec.simulation.dt)
    if controller == "dtnmpc":
        w = weighting or plant.spec.controllers.dtnmpc.weighting
        if w not in (*WEIGHTINGS, "any"):
            raise SpecError(f"unknown weighting {w!r}; choose paper, integral, derivative or any")
        weightings = WEIGHTINGS if w == "any" else (w,)
        if plant.m > 1 and w != "paper":
            from_file = weighting is None  # the file's own weighting: name the file and the key
            raise SpecError(f"tuning a plant of {plant.m} inputs searches the 'paper' weighting only, not "
                            f"{w!r}; set weighting = \"paper\" in [controllers.dtnmpc] or pass "
                            f"{parameter('weighting')} paper", file=plant.file if from_file else None,
                            key="controllers.dtnmpc.weighting" if from_file else None)
    else:
        weightings = ()
    study = TuningStudy(plant, analysis, controller, specs, weightings, scenario_parameters, memory_budget_gib)
    current = current_candidate(plant, analysis, controller, dt)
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
    spec_metrics = worst_case_metrics(metrics)
    if study.pool.robust[best] is not None:
        r = study.pool.robust[best]
        robust = {"p95": _metric_dict({k: r[k] for k in METRIC_NAMES}, controller),
                  "failed": r["failed"], "samples": r["samples"]}
        spec_metrics = robust["p95"]
    misses = [] if feasible else _misses(specs, spec_metrics)
    if plant.m > 1 and robust is None:  # name the channel that misses
        for miss in misses:
            miss["channel"] = _worst_channel(metrics, miss["spec"])
    if not feasible and not misses and robust is not None and robust["failed"]:
        misses = [{"spec": "every drawn plant's run succeeds", "limit": 0, "value": robust["failed"],
                   "by": robust["failed"]}]
    note = ""
    if controller == "dtnmpc" and plant.m > 1:
        from ..controllers.weighting import describe_error_polynomial
        t = study.pool.candidates[best].tuning
        note = "error dynamics at lambda = 0: " + "; ".join(
            f"{name}: " + describe_error_polynomial(weighting_matrix(t["weighting"], tau, rho, t["kh"], dt,
                                                                     t.get("derivative_weights")))
            for name, tau, rho in zip(plant.output_names, t["Ty"], analysis.relative_degrees))
    elif controller == "dtnmpc":
        from ..controllers.weighting import describe_error_polynomial
        cand = study.pool.candidates[best]
        t = cand.tuning
        t_hat = weighting_matrix(t["weighting"], t["Ty"], analysis.relative_degree, t["kh"], dt,
                                 t.get("derivative_weights"))
        note = "error dynamics at lambda = 0: " + describe_error_polynomial(t_hat)
    return TuneResult(controller, feasible, study.pool.candidates[best].tuning, metrics, misses, evaluated,
                      pareto, current_entry, {"sampled_stable": stable, "spectral_radius": radius, "note": snote},
                      robust, note)


def _worst_channel(metrics: dict, spec: str) -> str | None:
    """The name of the channel with the worst value of ``spec`` in a per-channel metrics dict."""
    chans = metrics["input_metrics"] if spec == "u_max_abs" else {k: v for k, v in metrics.items()
                                                                  if k != "input_metrics"}
    vals = [(math.inf if v.get(spec) is None else v[spec], name) for name, v in chans.items()]
    return max(vals)[1] if vals else None


def tune_plant(source, controller: str = "both", specs: Specs | None = None, *, weighting: str | None = None,
               budget: int = DEFAULT_BUDGET, seed: int = DEFAULT_SEED, robust: Sequence[str] = (),
               samples: int | None = None, memory_budget_gib: float | None = None) -> TuneOutcome:
    """Tune the requested controllers of a plant file (the library form of ``dtnmpc tune``).

    Parameters
    ----------
    source : path or SymbolicPlant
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
    from ..setup import load_plant, resolve_controllers
    plant = source if isinstance(source, SymbolicPlant) else load_plant(source)
    specs = specs or Specs()
    if budget < 1:
        raise SpecError(f"{parameter('budget')} must be at least 1, got {budget}")
    if weighting is not None and weighting not in (*WEIGHTINGS, "any"):
        raise SpecError(f"unknown weighting {weighting!r}; choose paper, integral, derivative or any")
    seed = check_seed(seed)
    names = resolve_controllers(plant, controller)
    P, robust_doc = None, None
    if robust:
        from .draws import draw_samples, parameter_matrix, parse_vary_option
        n = check_samples(20 if samples is None else samples)
        plan_lanes(plant, n + 1, memory_budget_gib)  # refuse before drawing
        varies = [parse_vary_option(opt, plant) for opt in robust]
        draws = draw_samples(plant, varies, n, seed)
        P = parameter_matrix(plant, draws, n, varies)
        robust_doc = {"samples": n, "vary": [v.describe() for v in varies], "percentile": 95}
    elif samples is not None:
        raise SpecError(f"{parameter('samples')} applies to {parameter('robust')} only")
    else:
        plan_lanes(plant, 1, memory_budget_gib)
    analysis = analyse(plant)
    if analysis.failure is not None:
        raise AnalysisRefused(plant.file, plant.name, analysis.failure)  # names the file, as simulate does
    results = tuple(tune(plant, name, specs, weighting=weighting, budget=budget, seed=seed, analysis=analysis,
                         scenario_parameters=P, memory_budget_gib=memory_budget_gib) for name in names)
    return TuneOutcome(plant, specs, results, budget, seed, robust_doc, tuple(spec_warnings(plant, specs)))


def spec_warnings(plant: SymbolicPlant, specs: Specs) -> list[str]:
    """Specs that cannot bind: a max |u| at or above what the input limits already allow."""
    if specs.u_max_abs is None:
        return []
    reach = [None if lo is None or hi is None else max(abs(lo), abs(hi))
             for lo, hi in zip(plant.u_lower, plant.u_upper)]
    if any(r is None for r in reach) or max(reach) > specs.u_max_abs:
        return []
    names = ", ".join(f"{name} [{lo:g}, {hi:g}]" for name, lo, hi in
                      zip(plant.input_names, plant.u_lower, plant.u_upper))
    return [f"the max |u| spec {specs.u_max_abs:g} constrains nothing: the input limits ({names}) "
            f"already keep every |u| <= {max(reach):g}, so every candidate meets it; give a value below "
            f"{max(reach):g}, or leave it out"]


# ---------------------------------------------------------------- the tuned file

def tuned_file_text(text: str, results: Sequence[TuneResult]) -> str:
    """The plant file's text with the tuned controller tables; everything else unchanged.

    Parameters
    ----------
    text : str
        The original file.
    results : sequence of TuneResult
        Those with a tuning are written.

    Returns
    -------
    str
    """
    import tomlkit
    doc = tomlkit.parse(text)
    for r in results:
        if r.tuning is None:
            continue
        table = doc["controllers"][r.controller]
        if r.controller == "dtnmpc":
            t = r.tuning
            for key in ("Ty", "lambda", "kh", "Rbar"):
                table[key] = t[key]
            if t["weighting"] != "paper" or "weighting" in table:
                table["weighting"] = t["weighting"]
            if "derivative_weights" in t:
                table["derivative_weights"] = [float(q) for q in t["derivative_weights"]]
            elif "derivative_weights" in table:
                del table["derivative_weights"]
        else:
            for key in ("gains", "poles"):
                if key in table:
                    del table[key]
            table["bessel_settling_time"] = r.tuning["bessel_settling_time"]
    return tomlkit.dumps(doc)


def tuned_plant(source_text: str, file: str, outcome: TuneOutcome) -> SymbolicPlant:
    """The plant of the tuned file (validated as ``simulate`` would read it)."""
    from ..loader import spec_from_text
    from ..symbolic import build_plant
    text = tuned_file_text(source_text, outcome.results)
    return build_plant(spec_from_text(text, file), file)


# ---------------------------------------------------------------- rendering

