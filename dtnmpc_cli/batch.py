"""The batch closed-loop simulator: N scenarios advanced together as numpy arrays.

Each scenario may have its own plant parameters, initial state and
disturbance amplitudes; all share the law (the controller's nominal model),
the sampling time and the integrator. The arithmetic is the single-run
simulator's, lane by lane: the same compiled expressions (numpy instead of
math), the same Newton iteration with the same predictor and stopping rule
(a lane stops iterating when it has converged, as the single run does), and
the same failure statuses, one per scenario. A failed lane is frozen; its
outputs after the failure are NaN.

The integrate step is the one thing the integrator chooses: ``backward-euler``'s Newton
iteration on all lanes, or ``rk45``'s Dormand-Prince 5(4) on the lanes
(:mod:`dtnmpc_cli.ode_lanes`), each lane with its own step size and time inside a sample
interval, what the single run's ``solve_ivp`` does for it: the same evaluations (and the
same bound on them), the same accepted steps; the stages are summed left to right where
scipy's BLAS may fuse and reorder, and numpy's ``exp`` may differ from ``math.exp`` in the
last digit, so an rk45 lane agrees with its single run to rounding (tested to 1e-9
relative), not always bit for bit. For ``radau`` the scenarios are run one by one through
the single-run simulator, stored or reduced to their metrics as each ends.

Inside, every m runs the same code: the inputs on lanes are m lanes of shape (N,) and the
buffers of y, u, v (N, samples, m), the channels on the last axis; only the records
handed out drop that axis for one input where they document it.

A plant of m > 1 inputs and outputs runs the same steps with the channels on a
last axis: the law's m x m solve is done for all lanes at once (the law's lanes
assembly, :mod:`dtnmpc_cli.controllers.assembly`), each input is saturated to its
own limits, a disturbance acts on the input it names, and the singular test watches
det A(x), in the single run's order of checks. Shapes: a :class:`BatchTrajectory`
has y, u, v of shape (N, K + 1, m) for every m (as a single run's Trajectory has
(K + 1, m)); metrics (:meth:`BatchTrajectory.measure`, :class:`BatchMetrics`) are of
shape (N,) for one input and (N, m) for m > 1 (channel i's metrics in column i, as
:func:`~dtnmpc_cli.metrics.channel_metrics` measures a single run;
:func:`~dtnmpc_cli.metrics.split_channels` keys them by name), and the decimated
output a :class:`BatchMetrics` keeps is (N, T) or (N, T, m).

With ``keep="metrics"`` no trajectory is stored: the samples are reduced to
the per-scenario metrics in time blocks of a few thousand samples
(:class:`~dtnmpc_cli.metrics.MetricsAccumulator`, the same code as
:func:`~dtnmpc_cli.metrics.batch_metrics`), plus an output decimated for an
envelope figure, so memory is O(N x block) instead of O(N x steps).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .controllers import has_virtual_input
from .controllers.law import CompiledLaw
from .kernels import (
    NEWTON_MAXITER,
    NEWTON_TOL,
    decoupling_vanished,
    general_newton_update,
    newton_predictor,
    plant_kernels,
)
from .metrics import METRIC_NAMES, SETTLING_BAND, MetricsAccumulator, batch_channel_metrics
from .ode_lanes import DOMAIN_ERROR, FINISHED, STEP_TOO_SMALL, TOO_MANY_EVALUATIONS, dormand_prince_lanes
from .settings import PlantSettings, references_at, run_settings
from .simulate import ODE_MAX_EVALUATIONS_PER_SAMPLE, ode_right_hand_side, simulate
from .spec import SimulationSpec
from .steps import (
    FAILURE_STATUSES,
    MODEL_EVALUATION_ERRORS,
    STATUS_OK,
    Hold,
    LawStep,
    RestWatch,
    StateFeedback,
    is_model_domain_error,
    lanes,
    measure,
    run_length,
    state_bounds,
)
from .symbolic import SymbolicPlant

__all__ = ["BatchTrajectory", "BatchMetrics", "simulate_batch", "envelope_stride", "STATUS_CODES",
           "STATUS_NAMES", "DEFAULT_BLOCK_SAMPLES", "ENVELOPE_POINTS"]

#: Samples per time block in the metrics-only mode.
DEFAULT_BLOCK_SAMPLES = 4096
#: About this many decimated samples are kept per run in the metrics-only mode.
ENVELOPE_POINTS = 400

#: The statuses a lane may end with, indexed by its status code.
STATUS_NAMES = (STATUS_OK, *FAILURE_STATUSES)
#: Status word -> integer code (the inverse of :data:`STATUS_NAMES`).
STATUS_CODES = {name: i for i, name in enumerate(STATUS_NAMES)}


@dataclass(eq=False)
class BatchTrajectory:
    """N closed-loop runs over common sample times.

    Attributes
    ----------
    controller : str
    t : numpy.ndarray, shape (K + 1,)
    y, u, v : numpy.ndarray, shape (N, K + 1, m), for every m (m = 1 included)
        Output, input (last sample not applied), FLC virtual input; NaN after a failure.
    r : numpy.ndarray, shape (K + 1, m)
    x_final : numpy.ndarray, shape (N, n)
        The last good state of each scenario.
    status : numpy.ndarray of int, shape (N,)
        Index into STATUS_NAMES.
    fail_time : numpy.ndarray, shape (N,)
        Time of the failure (NaN for "ok").
    u_ss : numpy.ndarray, shape (K + 1, m), or None
        The reference equilibrium's input (nominal model), NaN where none was found.
    u_limits : (float or None, float or None), or (tuple, tuple) of length m
    """

    controller: str
    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    v: np.ndarray
    r: np.ndarray
    x_final: np.ndarray
    status: np.ndarray
    fail_time: np.ndarray
    dt: float
    t_final: float
    u_ss: np.ndarray | None = None
    u_limits: tuple = (None, None)
    #: (N,) whether each run's state came to rest at the end (False: not settled); None: all
    at_rest: np.ndarray | None = None

    def __post_init__(self):
        # one channel axis for every m: a single-input run's (N, K + 1) arrays get a last axis of 1 (views)
        if np.ndim(self.y) == 2:
            self.y, self.u, self.v = self.y[..., None], self.u[..., None], self.v[..., None]
        if np.ndim(self.r) == 1:
            self.r = self.r[:, None]
        if self.u_ss is not None and np.ndim(self.u_ss) == 1:
            self.u_ss = self.u_ss[:, None]

    def measure(self, with_virtual_input: bool, band: float | None = None) -> dict:
        """The metrics of every run, as ``simulate`` computes them for one run.

        Parameters
        ----------
        with_virtual_input : bool
            Measure v (the FLC's virtual input).
        band : float, optional
            Settling band (default :data:`~dtnmpc_cli.metrics.SETTLING_BAND`).

        Returns
        -------
        dict of str to numpy.ndarray
            Shape (N,) per metric for one input and output
            (:func:`~dtnmpc_cli.metrics.batch_metrics`), (N, m) for m > 1
            (:func:`~dtnmpc_cli.metrics.batch_channel_metrics`).
        """
        band = SETTLING_BAND if band is None else band
        complete = self.status == STATUS_CODES["ok"]
        lo, hi = self.u_limits
        if self.y.shape[-1] == 1:  # one input's limits are two numbers (Hold.limits)
            lo, hi = (lo,), (hi,)
        metrics = batch_channel_metrics(self.t, self.y, self.r, self.u, self.v if with_virtual_input else None,
                                        complete=complete, band=band, u_ss=self.u_ss, u_limits=(lo, hi),
                                        at_rest=self.at_rest)
        if self.y.shape[-1] == 1:  # one channel: (N,) per metric, as documented
            return {key: value[..., 0] for key, value in metrics.items()}
        return metrics

    @property
    def n_scenarios(self) -> int:
        return self.y.shape[0]

    def status_names(self) -> list[str]:
        return [STATUS_NAMES[s] for s in self.status]


@dataclass(eq=False)
class BatchMetrics:
    """N closed-loop runs reduced to their metrics (``simulate_batch(..., keep="metrics")``).

    Attributes
    ----------
    controller : str
    metrics : dict of str to numpy.ndarray of shape (N,), or (N, m) for m > 1 inputs
        :func:`~dtnmpc_cli.metrics.batch_metrics` (per channel
        :func:`~dtnmpc_cli.metrics.batch_channel_metrics`) of the full trajectories (sums
        to the last digits), with ``complete`` = status "ok".
    status : numpy.ndarray of int, shape (N,)
    fail_time : numpy.ndarray, shape (N,)
    x_final : numpy.ndarray, shape (N, n)
    t : numpy.ndarray, shape (T,)
        The sample times ``t[::stride]`` of the full run.
    y : numpy.ndarray, shape (N, T), or (N, T, m)
        The outputs at those times (NaN after a failure).
    r : numpy.ndarray, shape (T,), or (T, m)
    stride : int
    dt, t_final : float
    """

    controller: str
    metrics: dict
    status: np.ndarray
    fail_time: np.ndarray
    x_final: np.ndarray
    t: np.ndarray
    y: np.ndarray
    r: np.ndarray
    stride: int
    dt: float
    t_final: float

    @property
    def n_scenarios(self) -> int:
        return self.status.shape[0]

    def status_names(self) -> list[str]:
        return [STATUS_NAMES[s] for s in self.status]


def envelope_stride(n_samples: int, points: int = ENVELOPE_POINTS) -> int:
    """The decimation stride that keeps about ``points`` of ``n_samples`` samples."""
    return max(1, math.ceil(n_samples / points))


def simulate_batch(plant: SymbolicPlant, law: CompiledLaw, parameter_values: np.ndarray | None = None,
                   x0: np.ndarray | None = None, disturbance_amplitudes: np.ndarray | None = None, *,
                   settings: PlantSettings | None = None, simulation: SimulationSpec | None = None,
                   n_scenarios: int | None = None,
                   progress: Callable[[int, int], None] | None = None, keep: str = "trajectories",
                   block_samples: int = DEFAULT_BLOCK_SAMPLES,
                   stride: int | None = None,
                   unstable_at_reference: bool = False) -> BatchTrajectory | BatchMetrics:
    """Simulate N scenarios of one closed loop at once.

    Parameters
    ----------
    plant : SymbolicPlant
    law : CompiledLaw
    parameter_values : numpy.ndarray, shape (N, p), optional
        Parameters of each scenario's simulated plant (default: the file's plant parameters).
    x0 : numpy.ndarray, shape (N, n) or (n,), optional
    disturbance_amplitudes : numpy.ndarray, shape (N, D), optional
        Amplitude of each of the settings' D disturbances, per scenario.
    settings : PlantSettings, optional
        The plant file's settings (x0, references, input limits, the simulated plant's
        parameters); default: the ones the law was designed with, ``law.settings``.
    simulation : SimulationSpec, optional
        The simulation settings (dt, t_final, integrator, disturbances, state limits,
        divergence limit), validated as the file's ``[simulation]`` table is
        (:func:`dtnmpc_cli.setup.simulation_settings`), as for
        :func:`~dtnmpc_cli.simulate.simulate`; default: ``settings.simulation``.
    n_scenarios : int, optional
        N, when none of the arrays above fixes it.
    progress : callable, optional
        ``progress(done_steps, total_steps)``, called about 50 times.
    keep : {"trajectories", "metrics"}
        Store the full trajectories, or only the per-scenario metrics
        and a decimated output (bounded memory for long runs).
    block_samples : int
        Samples per time block with ``keep="metrics"``.
    stride : int, optional
        Decimation of the output kept with ``keep="metrics"`` (default: about
        :data:`ENVELOPE_POINTS` samples).
    unstable_at_reference : bool
        As for :func:`~dtnmpc_cli.simulate.simulate`: a lane whose state has not come to rest
        at the end (:class:`~dtnmpc_cli.steps.RestWatch`) is not settled, by the same rule.

    Returns
    -------
    BatchTrajectory or BatchMetrics
        (``keep="metrics"``). For m > 1 inputs and outputs, y, u, v have a last axis of
        the m channels and each metric is of shape (N, m).
    """
    if keep not in ("trajectories", "metrics"):
        raise ValueError(f"keep must be 'trajectories' or 'metrics', not {keep!r}")
    if int(block_samples) < 1:
        raise ValueError("block_samples must be at least 1")
    settings, sim = run_settings(law, settings, simulation)
    dt, t_final, steps = run_length(sim, None, None)
    integrator = sim.integrator
    n, m = plant.n, len(plant.parameters)
    mi = plant.m
    N = n_scenarios
    for arr in (parameter_values, disturbance_amplitudes):
        if arr is not None:
            N = np.asarray(arr).shape[0]
    if x0 is not None and np.ndim(x0) == 2:
        N = np.asarray(x0).shape[0]
    if N is None:
        N = 1
    P = (np.tile(settings.plant_parameter_values, (N, 1)) if parameter_values is None
         else np.asarray(parameter_values, dtype=float).reshape(N, m))
    X0 = np.tile(settings.x0 if x0 is None else np.asarray(x0, dtype=float), (N, 1)) if (
        x0 is None or np.ndim(x0) == 1) else np.asarray(x0, dtype=float)
    dists = sim.disturbances
    A = (np.tile([float(d.amplitude) for d in dists], (N, 1)) if disturbance_amplitudes is None
         else np.asarray(disturbance_amplitudes, dtype=float).reshape(N, len(dists)))
    metrics_only = keep == "metrics"
    stride = int(stride) if stride is not None else envelope_stride(steps + 1)
    if integrator not in _LANE_INTEGRATORS:  # radau
        return _one_by_one(plant, law, settings, sim, P, X0, A, progress, metrics_only, stride,
                           unstable_at_reference)

    kern = plant_kernels(plant, "numpy")
    limit = float(sim.divergence_limit)
    p_cols = [P[:, j].copy() for j in range(m)]
    X = [X0[:, i].copy() for i in range(n)]
    Xp = [c.copy() for c in X]
    status = np.zeros(N, dtype=np.int8)
    fail_time = np.full(N, np.nan)
    active = np.ones(N, dtype=bool)
    t_arr = np.arange(steps + 1) * dt
    hold = Hold(plant, settings, [A[:, j] for j in range(len(dists))], sim)
    integrate = _LANE_INTEGRATORS[integrator](plant, settings, sim, kern, hold, P, A, p_cols, dt)
    estimator = StateFeedback()
    # metrics-only: buffers of one block plus a column for the output written one sample ahead
    width = min(int(block_samples), steps + 1) + 1 if metrics_only else steps + 1
    ys = np.full((N, width, mi), np.nan)  # the channels on the last axis, for every m
    us = np.full((N, width, mi), np.nan)
    vs = np.full((N, width, mi), np.nan)
    k0 = 0  # the sample held in column 0
    r_arr = np.reshape(references_at(plant, settings, t_arr), (steps + 1, mi))
    law_step = LawStep(law, "numpy", t_arr)
    if metrics_only:
        u_ss_arr = np.reshape(law_step.equilibrium_inputs(), (steps + 1, mi))
        accs = [MetricsAccumulator(N, steps + 1, float(r_arr[-1, i]), u_limits=(settings.u_lower[i], settings.u_upper[i]))
                for i in range(mi)]
        envelope: list[np.ndarray] = []
        with_v = law_step.has_virtual_input

        def flush(n_cols):
            """Reduce columns 0 .. n_cols - 1 (samples k0 ..) and start the next block."""
            nonlocal k0
            s = slice(k0, k0 + n_cols)
            for i, acc in enumerate(accs):
                acc.add(t_arr[s], ys[:, :n_cols, i], r_arr[s, i], us[:, :n_cols, i],
                        vs[:, :n_cols, i] if with_v else None, u_ss_arr[s, i])
            first = (-k0) % stride
            envelope.append(ys[:, first:n_cols:stride].copy())
            ahead = ys[:, n_cols].copy() if n_cols < width else None
            for buf in (ys, us, vs):
                buf.fill(np.nan)
            if ahead is not None:
                ys[:, 0] = ahead
            k0 += n_cols
    dec0 = None
    report_every = max(1, steps // 50)
    watch = RestWatch(steps)

    def fail(mask, code, t):
        nonlocal active
        newly = mask & active
        status[newly] = code
        fail_time[newly] = t
        active = active & ~newly
        return newly

    bounds = state_bounds(plant, sim)

    def outside(cols):
        mask = np.zeros(N, dtype=bool)
        for i, lo, hi in bounds:
            mask |= ~((cols[i] >= lo) & (cols[i] <= hi))
        return mask

    with np.errstate(all="ignore"):
        for k in range(steps + 1):
            t = k * dt
            sampled = active.copy()
            if k == 0 and bounds:  # an initial state outside its limits, as in a single run
                fail(outside(X), STATUS_CODES["out_of_bounds"], t)
            watch.observe(k, X)
            Xh, Xhp = (X, Xp) if estimator.identity else (estimator(None, X), estimator(None, Xp))
            u, v, dec = law_step.on_lanes(k, t, Xh, Xhp, N)  # u, v: m lanes each
            if dec0 is None:
                dec0 = np.where(dec != 0.0, dec, 1.0)
            # the same order of checks as the single-run simulator
            fail(~np.isfinite(dec), STATUS_CODES["domain_error"], t)
            fail(decoupling_vanished(dec, dec0), STATUS_CODES["singular"], t)
            fail(_not_finite(u), STATUS_CODES["domain_error"], t)
            u = hold.saturate_lanes(u)
            y = measure(kern.output, X, p_cols, N)  # (N, m)
            c = k - k0
            if active.all():  # the common case: no lane has failed (plain copies, no masks)
                ys[:, c] = y
                for j in range(mi):
                    us[:, c, j] = u[j]
                    vs[:, c, j] = v[j]
            else:
                ys[sampled, c] = y[sampled]  # a lane failing here keeps its output, as a single run does
                for j in range(mi):
                    us[active, c, j] = u[j][active]
                    vs[active, c, j] = v[j][active]
            if k == steps or not active.any():
                if metrics_only:
                    flush(c + 1)
                break
            t_next = t + dt
            Z, failures, when = integrate(t, t_next, X, Xp, u, active)  # the one step the integrator chooses
            for mask, word in failures:
                fail(mask, STATUS_CODES[word], when)
            big = np.zeros(N, dtype=bool)
            for zi in Z:
                big |= ~(np.abs(zi) <= limit)
            newly = fail(big, STATUS_CODES["diverged"], t_next)
            if bounds:
                newly = newly | fail(outside(Z), STATUS_CODES["out_of_bounds"], t_next)
            if newly.any() and k + 1 <= steps:
                ys[newly, c + 1] = measure(kern.output, Z, p_cols, N)[newly]
                if integrate.single_run_records:  # the single run's last state is the one that left
                    for i in range(n):
                        X[i] = np.where(newly, Z[i], X[i])
            if metrics_only and c + 1 == width - 1:
                flush(width - 1)
            if active.all():
                Xp, X = X, Z
            else:
                for i in range(n):
                    Xp[i] = np.where(active, X[i], Xp[i])
                    X[i] = np.where(active, Z[i], X[i])
            if progress is not None and k % report_every == 0:
                progress(k, steps)
    if progress is not None:
        progress(steps, steps)
    # a lane whose state is still moving at the end is not settled, as a single run
    moving = watch.moving(RestWatch.GROWTH_UNSTABLE if unstable_at_reference else RestWatch.GROWTH)
    at_rest = ~np.broadcast_to(moving.any(axis=0) if moving.ndim else moving, (N,))
    if integrate.single_run_records:  # a single run judges rest only when it reached its end
        at_rest = at_rest | (status != STATUS_CODES["ok"])
    if metrics_only:
        per = [acc.result(status == STATUS_CODES["ok"], at_rest) for acc in accs]
        metrics = {key: np.stack([q[key] for q in per], axis=-1) for key in per[0]}
        return _batch_metrics(law.name, metrics, status, fail_time, np.stack(X, axis=1), t_arr, stride,
                              _pad(np.concatenate(envelope, axis=1), len(t_arr[::stride])), r_arr, dt, t_final)
    return BatchTrajectory(law.name, t_arr, ys, us, vs, r_arr,
                           np.stack(X, axis=1), status, fail_time, dt, t_final,
                           law_step.equilibrium_inputs(), hold.limits, at_rest.copy())


def _batch_metrics(controller: str, metrics: dict, status: np.ndarray, fail_time: np.ndarray,
                   x_final: np.ndarray, t_arr: np.ndarray, stride: int, y_kept: np.ndarray,
                   r_arr: np.ndarray, dt: float, t_final: float) -> BatchMetrics:
    """The :class:`BatchMetrics` of channel-last arrays (metrics (N, m), y_kept (N, T, m), r_arr
    (K + 1, m)): one input's record drops the channel axis, as documented."""
    if y_kept.shape[-1] == 1:
        metrics = {key: value[..., 0] for key, value in metrics.items()}
        y_kept, r_arr = y_kept[..., 0], r_arr[:, 0]
    return BatchMetrics(controller, metrics, status, fail_time, x_final, t_arr[::stride].copy(), y_kept,
                        r_arr[::stride].copy(), stride, dt, t_final)


def _not_finite(u: list) -> np.ndarray:
    """(N,) where any of the m input lanes is not finite."""
    bad = ~np.isfinite(u[0])
    for q in u[1:]:
        bad |= ~np.isfinite(q)
    return bad


def _pad(y: np.ndarray, width: int) -> np.ndarray:
    """NaN columns after the last sample simulated (every lane failed early)."""
    if y.shape[1] >= width:
        return y
    return np.concatenate([y, np.full((y.shape[0], width - y.shape[1], *y.shape[2:]), np.nan)], axis=1)


class _LaneIntegrator:
    """The integrate step of the lanes: ``step(t, t_next, X, Xp, u, active) -> (Z, failures, when)``.

    Z: the states at t_next (n lanes; a failed lane's as it was), failures: (mask of shape
    (N,), status word) in the order they are tested, when: the time they are reported at.
    Built as ``cls(plant, settings, sim, kern, hold, P, A, p_cols, dt)``.
    """

    #: whether a failed lane keeps the single run's records (the state that left the limits as its
    #: last; rest judged only for complete runs) rather than the batch's (its last good state)
    single_run_records: bool = False

    def __call__(self, t: float, t_next: float, X: list, Xp: list, u: list,
                 active: np.ndarray) -> tuple[list, list, float]:
        raise NotImplementedError


class _BackwardEulerLanes(_LaneIntegrator):
    """The integrate step by backward Euler (eq. (6)), all lanes at once (:func:`_newton`);
    failures are reported at t_next, the step's end."""

    def __init__(self, plant, settings, sim, kern, hold, P, A, p_cols, dt):
        self.kern, self.hold, self.p_cols, self.dt = kern, hold, p_cols, dt
        self.n, self.N = plant.n, P.shape[0]
        self.zeros = [0.0] * plant.n

    def __call__(self, t, t_next, X, Xp, u, active):
        kern, N = self.kern, self.N
        du, d = self.hold.disturbed_lanes(t_next, self.zeros)
        ud = kern.input_argument([q + e for q, e in zip(u, du)])  # as the compiled plant takes them
        Z, ok = _newton(kern, X, Xp, ud, d, self.p_cols, self.dt, self.n, N)
        failures = []
        if not ok.all():
            # where Newton failed: a plant that cannot be evaluated is a domain error, as in a single run
            rhs = np.stack([lanes(q, N) for q in kern.rhs(*Z, ud, *self.p_cols)])
            bad_domain = ~ok & ~np.all(np.isfinite(rhs), axis=0)
            failures = [(bad_domain, "domain_error"), (~ok, "newton_failed")]
        return Z, failures, t_next


class _RK45Lanes(_LaneIntegrator):
    """The integrate step by scipy's RK45 on the active lanes (:func:`~dtnmpc_cli.ode_lanes.dormand_prince_lanes`).

    What the single run's ``solve_ivp(..., method="RK45", rtol=1e-9, atol=1e-11)`` does per
    sample interval (:func:`dtnmpc_cli.simulate.simulate`), lane by lane: the input held, the
    disturbances at each lane's own times, at most ODE_MAX_EVALUATIONS_PER_SAMPLE plant
    evaluations per interval and ``simulation.max_steps`` over the run (else
    ``integrator_failed``, as is a step below 10 ulp), a plant that raises a model domain error
    in the single run's evaluation (asked where a lane's numpy evaluation is not finite)
    ``domain_error``. Failures are reported at the sample time t, and a failed lane keeps the
    single run's records (the state that left the limits; rest judged only for complete runs),
    as the one-by-one path has them.
    """

    single_run_records = True

    def __init__(self, plant, settings, sim, kern, hold, P, A, p_cols, dt):
        self.plant, self.settings, self.sim = plant, settings, sim
        self.kern, self.hold, self.p_cols, self.P, self.A = kern, hold, p_cols, P, A
        self.n, self.m = plant.n, plant.m
        self.budget = int(sim.max_steps)
        self.used = np.zeros(P.shape[0], dtype=np.int64)
        self._dists: dict = {}

    def __call__(self, t, t_next, X, Xp, u, active):
        kern, n, N = self.kern, self.n, self.P.shape[0]
        idx = np.flatnonzero(active)
        L = idx.size
        y0 = np.array([X[i][idx] for i in range(n)]).reshape(n, L)
        us = [lanes(q, N)[idx] for q in u]
        ps = [c[idx] for c in self.p_cols]
        dist = self.hold.disturbance_lanes

        def fun(tl, y, sel):
            if sel is None:  # every active lane
                l, u_sel, p_sel, which = L, us, ps, idx
            else:
                l, u_sel, p_sel, which = len(sel), [q[sel] for q in us], [c[sel] for c in ps], idx[sel]
            out = np.empty((n, l))
            if dist is None:
                for i, v in enumerate(kern.rhs(*y, kern.input_argument(u_sel), *p_sel)):
                    out[i] = v  # a lane, or a number for all (a constant entry of F)
                return out
            du, dx = dist(tl, which)
            vals = kern.rhs(*y, kern.input_argument([q + e for q, e in zip(u_sel, du)]), *p_sel)
            for i, v in enumerate(vals):
                out[i] = v + dx[i]
            return out

        def domain_error(tt, y, j):
            return self._raises(int(idx[j]), tt, y, u)

        limit = np.minimum(ODE_MAX_EVALUATIONS_PER_SAMPLE, np.maximum(self.budget - self.used[idx], 0))
        Y, code, count = dormand_prince_lanes(fun, t, t_next, y0, limit, domain_error)
        self.used[idx] += count
        done = idx[code == FINISHED]
        Z = [x.copy() for x in X]
        for i in range(n):
            Z[i][done] = Y[i][code == FINISHED]
        integ = np.zeros(N, dtype=bool)
        integ[idx[(code == TOO_MANY_EVALUATIONS) | (code == STEP_TOO_SMALL)]] = True
        domain = np.zeros(N, dtype=bool)
        domain[idx[code == DOMAIN_ERROR]] = True
        return Z, [(domain, "domain_error"), (integ, "integrator_failed")], t

    def _raises(self, lane: int, t: float, y: np.ndarray, u) -> bool:
        """Whether the single run's right-hand side of ``lane`` raises a model domain error at (t, y)."""
        if lane not in self._dists:
            self._dists[lane] = Hold(self.plant, self.settings, self.A[lane], self.sim).disturbance
        held = float(u[0][lane]) if self.m == 1 else tuple(float(q[lane]) for q in u)
        rhs = ode_right_hand_side(plant_kernels(self.plant, "math"), self.P[lane].tolist(), self._dists[lane], held)
        try:
            np.asarray(rhs(t, y), dtype=float)  # as solve_ivp wraps it
        except MODEL_EVALUATION_ERRORS as exc:
            if not is_model_domain_error(exc):
                raise
            return True
        return False


#: The integrators whose lanes run together, and their integrate steps (radau: one by one).
_LANE_INTEGRATORS: dict[str, Callable[..., _LaneIntegrator]] = {"backward-euler": _BackwardEulerLanes, "rk45": _RK45Lanes}


def _newton(kern, X, Xp, u, d, p_cols, dt, n, N):
    """Backward-Euler step for all lanes; a lane stops updating once it has converged."""
    Z = newton_predictor(X, Xp)
    done = np.zeros(N, dtype=bool)
    broken = np.zeros(N, dtype=bool)
    update = kern.newton_update
    for _ in range(NEWTON_MAXITER):
        if update is not None:
            Zn = [lanes(q, N) for q in update(*Z, *X, u, *d, *p_cols, dt)]
        else:
            try:
                Zn = [lanes(q, N) for q in general_newton_update(kern, Z, X, u, d, p_cols, dt, n)]
            except np.linalg.LinAlgError:
                Zn = [np.full(N, np.nan) for _ in range(n)]
        size = np.zeros(N)
        scale = np.ones(N)
        for i in range(n):
            size = np.maximum(size, np.abs(Zn[i] - Z[i]))
            scale = np.maximum(scale, np.abs(Zn[i]))
        # a lane whose update is not finite stops where it was (the single run stops there too)
        broken = broken | ~np.isfinite(size)
        Z = [np.where(done | broken, Z[i], Zn[i]) for i in range(n)]
        done = done | ((size <= NEWTON_TOL * scale) & ~broken)
        if np.all(done | broken):
            break
    return Z, done


def _one_by_one(plant, law, settings, sim, P, X0, A, progress, metrics_only: bool, stride: int,
                unstable_at_reference: bool = False) -> BatchTrajectory | BatchMetrics:
    """rk45 / radau: one single-run simulation per scenario (adaptive steps are not shared by lanes).

    Each run's y, u, v are padded with NaN to K + 1 samples, shape (K + 1, m); with
    ``metrics_only`` each is reduced as it ends (and only its decimated output kept).
    """
    N = P.shape[0]
    dt, t_final, steps = run_length(sim, None, None)
    mi = plant.m
    t_arr = np.arange(steps + 1) * dt
    r_arr = np.reshape(references_at(plant, settings, t_arr), (steps + 1, mi))
    u_ss = np.reshape(law.equilibrium_inputs(t_arr), (steps + 1, mi))
    status = np.zeros(N, dtype=np.int8)
    fail_time = np.full(N, np.nan)
    x_final = np.empty((N, plant.n))
    at_rest = np.ones(N, dtype=bool)
    kept = len(t_arr[::stride]) if metrics_only else steps + 1
    ys = np.full((N, kept, mi), np.nan)
    us, vs = (np.empty((N, 0, mi)),) * 2 if metrics_only else (ys.copy(), ys.copy())  # metrics: none kept
    metrics = {k: np.full((N, mi), np.nan) for k in METRIC_NAMES}
    with_v = has_virtual_input(law.name)
    for i in range(N):
        tr = simulate(plant, law, settings, simulation=sim, parameter_values=P[i], x0=X0[i], disturbance_amplitudes=A[i],
                      unstable_at_reference=unstable_at_reference)
        y, u, v = (np.full((steps + 1, mi), np.nan) for _ in range(3))
        y[:len(tr.t)], u[:len(tr.t)], v[:len(tr.t)] = tr.y, tr.u, tr.v
        status[i] = STATUS_CODES[tr.status]
        if tr.status != "ok":
            fail_time[i] = tr.t[-1]
        x_final[i] = tr.x[-1]
        at_rest[i] = tr.at_rest
        if metrics_only:
            res = batch_channel_metrics(t_arr, y[None], r_arr, u[None], v[None] if with_v else None,
                                        complete=np.array([tr.ok]), u_ss=u_ss,
                                        u_limits=(settings.u_lower, settings.u_upper), at_rest=np.array([tr.at_rest]))
            for key in METRIC_NAMES:
                metrics[key][i] = res[key][0]
            ys[i] = y[::stride]
        else:
            ys[i], us[i], vs[i] = y, u, v
        if progress is not None:
            progress(i + 1, N)
    if metrics_only:
        return _batch_metrics(law.name, metrics, status, fail_time, x_final, t_arr, stride, ys, r_arr, dt,
                              t_final)
    return BatchTrajectory(law.name, t_arr, ys, us, vs, r_arr, x_final, status, fail_time, dt, t_final,
                           u_ss, Hold(plant, settings, None, sim).limits, at_rest)
