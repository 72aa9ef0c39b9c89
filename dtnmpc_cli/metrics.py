"""Closed-loop metrics, pure numpy (definitions: docs/simulate.md, "Metrics"; why: docs/paper-analysis.md sec. 7).

All functions work on a batch: outputs of shape (N, K + 1) over common sample
times of shape (K + 1,); a single run is N = 1. The step is
``r_final - y0`` with ``r_final`` the reference at the last sample:

- settling time: the first sample after which |y - r_final| stays within 2 %
  of |r_final - y0| to the end; None (not settled) when the last sample is
  outside the band, or when the output has been inside it for less than the
  last 10 % of the run (:data:`SETTLING_CONFIRMATION`): one sample in the band
  at the end of an undamped oscillation is no evidence that it stays there. (python-control's step_info uses 2 % of |y_final|, which
  divides by zero when regulating to 0.)
- overshoot: the largest excursion past r_final in the step's direction, in %
  of |r_final - y0| (0 when it never passes r_final).
- rise time: from 10 % to 90 % of the step (first crossings).
- IAE, ISE: integrals of |y - r| and (y - r)^2 over time (trapezoidal).
- effort: integral of u^2 over time (u held between samples).
- u_max_abs: the largest |u| applied; v_max_abs the same for the FLC's v.
- steady_state_error: r_final - y at the last sample.
- rms_error: root mean square of y - r over the samples of the run.
- du_max_abs: the largest |u - u_ss| applied, u_ss the input of the reference
  equilibrium (nominal model, quasi-static along a time-varying reference): the
  controller's action beyond the steady-state input, for plants that need a
  large one. Not defined when no equilibrium was found.
- saturated_share: the share of applied samples at an input limit (0 without limits).

Settling time, overshoot and rise time are step metrics (of r_final - y0); for a
reference that varies in time they describe the step to r(t_final) only.

When there is no step (|r_final - y0| <= 1e-12 max(1, |r_final|): the output
starts at the reference, as in disturbance rejection or regulation at rest),
every step-relative number would divide by zero, so the definitions become
scale-free: the settling band is 2 % of the run's largest excursion
max |y - r_final| (an output that never leaves r_final, up to that same
1e-12 level, is settled at 0), and overshoot and rise time are not defined
(None / NaN) rather than numbers in the output's own unit.

Every metric is computed by :class:`MetricsAccumulator` from blocks of
samples in time order; :func:`batch_metrics` feeds it one block, the batch
simulator's metrics-only mode feeds it a few thousand samples at a time.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import asdict, dataclass

import numpy as np

from .controllers import has_virtual_input

__all__ = ["Metrics", "METRIC_NAMES", "STEP_METRIC_NAMES", "compute_metrics", "batch_metrics",
           "MetricsAccumulator", "SETTLING_BAND", "SETTLING_CONFIRMATION", "no_step", "ChannelMetrics", "channel_metrics",
           "OUTPUT_METRIC_NAMES", "INPUT_METRIC_NAMES", "batch_channel_metrics", "split_channels"]

#: Settling band, as a fraction of the step.
SETTLING_BAND = 0.02
#: A run counts as settled only when its output has stayed in the band for at least this
#: share of the run's duration at its end (the evidence that it stays there).
SETTLING_CONFIRMATION = 0.1

#: Metric keys in the order tables show them.
METRIC_NAMES = ("settling_time_s", "overshoot_pct", "u_max_abs", "rise_time_s", "iae", "ise",
                "effort", "steady_state_error", "v_max_abs", "rms_error", "du_max_abs",
                "saturated_share")

#: The metrics that describe a step response (of r_final - y0).
STEP_METRIC_NAMES = ("settling_time_s", "overshoot_pct", "rise_time_s")


@dataclass(frozen=True)
class Metrics:
    """Metrics of one run; None where a metric is not defined."""

    settling_time_s: float | None
    overshoot_pct: float | None
    u_max_abs: float | None
    rise_time_s: float | None
    iae: float | None
    ise: float | None
    effort: float | None
    steady_state_error: float | None
    v_max_abs: float | None = None
    rms_error: float | None = None
    du_max_abs: float | None = None
    saturated_share: float | None = None

    def as_dict(self, include_v: bool = True) -> dict:
        d = asdict(self)
        if not include_v:
            d.pop("v_max_abs")
        return d


def batch_metrics(t: np.ndarray, y: np.ndarray, r: np.ndarray, u: np.ndarray,
                  v: np.ndarray | None = None, complete: np.ndarray | None = None,
                  band: float = SETTLING_BAND, u_ss: np.ndarray | None = None,
                  u_limits: tuple = (None, None), at_rest: np.ndarray | None = None) -> dict:
    """Metrics of N runs over common sample times (NaN inputs never warn).

    The whole-array form of :class:`MetricsAccumulator`: the same code, fed one
    block that holds every sample, so the two forms cannot disagree.

    Parameters
    ----------
    t : numpy.ndarray, shape (K + 1,)
    y : numpy.ndarray, shape (N, K + 1)
        Outputs; NaN after a failure.
    r : numpy.ndarray, shape (K + 1,)
        The reference.
    u : numpy.ndarray, shape (N, K + 1)
        Inputs; the last column is not applied.
    v : numpy.ndarray, shape (N, K + 1), optional
    complete : numpy.ndarray of bool, shape (N,), optional
        Runs that reached the end; settling and steady-state error are
        undefined (NaN) for the others. Default: rows without NaN in y.
    band : float
        Settling band as a fraction of the step (default 2 %).
    u_ss : numpy.ndarray, shape (K + 1,), optional
        Input of the reference equilibrium at each sample (for ``du_max_abs``).
    u_limits : (float or None, float or None)
        Input limits (for ``saturated_share``).
    at_rest : numpy.ndarray of bool, shape (N,), optional
        Runs whose state came to rest (default: all); the others are not settled, whatever
        their output did (:class:`~dtnmpc_cli.steps.RestWatch`).

    Returns
    -------
    dict of str to numpy.ndarray of shape (N,)
        NaN where a metric is not defined.
    """
    y = np.atleast_2d(np.asarray(y, dtype=float))
    N, K1 = y.shape
    acc = MetricsAccumulator(N, K1, float(np.asarray(r, dtype=float)[-1]), band=band, u_limits=u_limits)
    acc.add(t, y, r, u, v, u_ss)
    return acc.result(complete, at_rest)


def _quiet(fn):
    """Run ``fn`` with NaN warnings off: all-NaN rows (failed runs) are expected."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return fn(*args, **kwargs)
    return wrapper


class MetricsAccumulator:
    """Every metric of N runs, accumulated over time blocks in bounded memory.

    Feed the samples in order with :meth:`add` (blocks of any length, the last
    one may be short), then read :meth:`result`. The running state per run is a
    few numbers: sums (IAE, ISE, effort, squared error, saturated and finite
    sample counts), maxima (overshoot, largest excursion, max |u|, |u - u_ss|,
    |v|), first-crossing times (rise), the sample after the last one outside
    the settling band, and the last sample (steady-state error) and, for the
    trapezoidal integrals, the previous block's last sample. Maxima, times and
    counts equal the whole-array values exactly; the sums add per-block sums,
    so they may differ from one whole-array sum in the last digits (relative
    1e-12 for a few thousand blocks).

    Parameters
    ----------
    n_runs : int
        N.
    n_samples : int
        K + 1, the samples every run will have (the last input is not applied).
    r_final : float
        The reference at the last sample.
    band : float
        Settling band (fraction).
    u_limits : (float or None, float or None)
    """

    def __init__(self, n_runs: int, n_samples: int, r_final: float, *, band: float = SETTLING_BAND,
                 u_limits: tuple = (None, None)):
        N = int(n_runs)
        self.N, self.K1, self.r_final, self.band = N, int(n_samples), float(r_final), float(band)
        self.u_limits = u_limits
        self.seen = 0
        self.t0 = self.t_last = math.nan
        nan = np.full(N, np.nan)
        self.y0 = nan.copy()
        self.step = nan.copy()
        self.zero_step = np.zeros(N, dtype=bool)
        self.excursion = nan.copy()      # largest direction * (y - r_final)
        self.largest = nan.copy()        # largest |y - r_final| so far (zero-step band)
        self.any_out = np.zeros(N, dtype=bool)
        self.after_out_t = nan.copy()    # time of the sample after the last one outside the band
        self.out_pending = np.zeros(N, dtype=bool)  # that sample is the next block's first
        self.last_outside = np.ones(N, dtype=bool)
        self.r10, self.r90 = nan.copy(), nan.copy()
        self.iae, self.ise, self.effort, self.sq = (np.zeros(N) for _ in range(4))
        self.u_max, self.v_max, self.du_max = nan.copy(), nan.copy(), nan.copy()
        self.has_v = self.has_du = False
        self.at_limit = np.zeros(N, dtype=np.int64)
        self.finite_count = np.zeros(N, dtype=np.int64)
        self.all_finite = np.ones(N, dtype=bool)
        self.y_last = nan.copy()
        # (t, |e|, e^2, u) of the previous block's last sample
        self._prev: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None

    @_quiet
    def add(self, t: np.ndarray, y: np.ndarray, r: np.ndarray, u: np.ndarray,
            v: np.ndarray | None = None, u_ss: np.ndarray | None = None) -> None:
        """Take the next block of samples.

        Parameters
        ----------
        t : numpy.ndarray, shape (B,)
        y, u : numpy.ndarray, shape (N, B)
        r : numpy.ndarray, shape (B,)
        v : numpy.ndarray, shape (N, B), optional
            The FLC's virtual input (``v_max_abs``); give it for every block or none.
        u_ss : numpy.ndarray, shape (B,), optional
            The reference equilibrium's input (``du_max_abs``); every block or none.
        """
        t = np.asarray(t, dtype=float)
        r = np.asarray(r, dtype=float)
        y = np.atleast_2d(np.asarray(y, dtype=float))
        u = np.atleast_2d(np.asarray(u, dtype=float))
        B = y.shape[1]
        if B == 0:
            return
        if self.seen + B > self.K1:
            raise ValueError(f"{self.seen + B} samples given, {self.K1} announced")
        r_final, band = self.r_final, self.band
        if self.seen == 0:
            self.t0 = float(t[0])
            self.y0 = y[:, 0].copy()
            self.step = r_final - self.y0
            size = np.abs(self.step)
            self.zero_step = size <= _zero_level(r_final)
        zero_step, step = self.zero_step, self.step
        size = np.abs(step)

        # settling: samples outside the band (NaN counts as outside)
        dev = np.abs(y - r_final)
        if zero_step.any():
            # no step: the band is 2 % of the largest excursion so far; after the run's largest
            # excursion that is 2 % of the largest of the run, which is all the last-outside needs
            run = np.fmax.accumulate(np.concatenate([self.largest[:, None], dev], axis=1), axis=1)[:, 1:]
            self.largest = run[:, -1].copy()
            tol = np.where(zero_step[:, None], band * np.maximum(run, _zero_level(r_final)),
                           (band * size)[:, None])
        else:
            tol = (band * size)[:, None]
        outside = ~(dev <= tol)
        pend = self.out_pending
        self.after_out_t = np.where(pend, t[0], self.after_out_t)
        rev = outside[:, ::-1]
        out_here = rev.any(axis=1)
        last_out = B - 1 - np.argmax(rev, axis=1)
        nxt = np.minimum(last_out + 1, B - 1)
        self.after_out_t = np.where(out_here & (last_out + 1 < B), t[nxt], self.after_out_t)
        self.out_pending = np.where(out_here, last_out + 1 >= B, False)
        self.any_out |= out_here
        self.last_outside = outside[:, -1].copy()

        # overshoot past r_final in the step's direction (not defined without a step)
        direction = np.where(zero_step, 1.0, np.sign(step))
        self.excursion = np.fmax(self.excursion, np.nanmax(direction[:, None] * (y - r_final), axis=1))

        # rise time 10 % -> 90 % (first crossings)
        frac = np.where(zero_step[:, None], np.nan,
                        (y - self.y0[:, None]) / np.where(zero_step, 1.0, step)[:, None])
        self.r10 = np.where(np.isnan(self.r10), _first_crossing(t, frac, 0.1), self.r10)
        self.r90 = np.where(np.isnan(self.r90), _first_crossing(t, frac, 0.9), self.r90)

        # integrals over the intervals between samples (the previous block's last sample opens this one)
        err = y - r[None, :]
        ae, se = np.abs(err), err ** 2
        tt, uu = t, u
        if self._prev is not None:
            pt, pae, pse, pu = self._prev
            tt = np.concatenate([[pt], t])
            ae = np.concatenate([pae[:, None], ae], axis=1)
            se = np.concatenate([pse[:, None], se], axis=1)
            uu = np.concatenate([pu[:, None], u], axis=1)
        dtv = np.diff(tt)
        self.iae = self.iae + np.sum(0.5 * (ae[:, 1:] + ae[:, :-1]) * dtv, axis=1)
        self.ise = self.ise + np.sum(0.5 * (se[:, 1:] + se[:, :-1]) * dtv, axis=1)
        self.effort = self.effort + np.sum(uu[:, :-1] ** 2 * dtv, axis=1)
        self.sq = self.sq + np.sum(err ** 2, axis=1)
        self._prev = (float(t[-1]), ae[:, -1].copy(), se[:, -1].copy(), u[:, -1].copy())

        # the applied inputs: every sample but the run's last
        n_app = max(0, min(B, self.K1 - 1 - self.seen))
        applied = u[:, :n_app]
        if n_app:
            self.u_max = np.fmax(self.u_max, np.nanmax(np.abs(applied), axis=1))
            if v is not None:
                self.has_v = True
                vv = np.atleast_2d(np.asarray(v, dtype=float))[:, :n_app]
                self.v_max = np.fmax(self.v_max, np.nanmax(np.abs(vv), axis=1))
            if u_ss is not None:
                self.has_du = True
                dev_u = np.abs(applied - np.asarray(u_ss, dtype=float)[None, :n_app])
                self.du_max = np.fmax(self.du_max, np.nanmax(dev_u, axis=1))
            finite = np.isfinite(applied)
            lo, hi = self.u_limits
            at_limit = np.zeros(applied.shape, dtype=bool)
            if lo is not None:
                at_limit |= applied <= lo
            if hi is not None:
                at_limit |= applied >= hi
            self.finite_count += finite.sum(axis=1)
            self.at_limit += (at_limit & finite).sum(axis=1)
        self.all_finite &= np.all(np.isfinite(y), axis=1)
        self.y_last = y[:, -1].copy()
        self.t_last = float(t[-1])
        self.seen += B

    @_quiet
    def result(self, complete: np.ndarray | None = None, at_rest: np.ndarray | None = None) -> dict:
        """The metrics of the samples given so far (samples never given count as NaN).

        Parameters
        ----------
        complete : numpy.ndarray of bool, shape (N,), optional
            Runs that reached the end (default: runs with every output finite).
        at_rest : numpy.ndarray of bool, shape (N,), optional
            Runs whose state came to rest (default: all); the others are not settled.

        Returns
        -------
        dict of str to numpy.ndarray of shape (N,)
            NaN where a metric is not defined.
        """
        N = self.N
        missing = self.seen < self.K1  # a run stopped early: its remaining samples are NaN
        all_finite = self.all_finite & (not missing)
        complete = all_finite if complete is None else np.asarray(complete, dtype=bool) & np.ones(N, bool)
        last_outside = self.last_outside | missing
        entered = np.where(self.any_out, self.after_out_t, self.t0)
        span = self.t_last - self.t0
        # in the band for the last SETTLING_CONFIRMATION of the run at least (times are multiples of dt)
        confirmed = self.t_last - entered >= SETTLING_CONFIRMATION * span * (1 - 1e-9)
        settled = complete & ~last_outside & confirmed
        if at_rest is not None:
            settled &= np.asarray(at_rest, dtype=bool)
        settling = np.where(settled, entered - self.t0, np.nan)
        size = np.abs(self.step)
        overshoot = np.where(self.zero_step, np.nan,
                             np.maximum(self.excursion, 0.0) / np.where(self.zero_step, 1.0, size) * 100.0)
        nan_tail = np.nan if missing else 0.0
        sums = {"iae": self.iae + nan_tail, "ise": self.ise + nan_tail, "effort": self.effort + nan_tail}
        rms = np.sqrt((self.sq + nan_tail) / self.K1)
        y_last = np.full(N, np.nan) if missing else self.y_last
        out = {
            "settling_time_s": settling, "overshoot_pct": overshoot, "u_max_abs": self.u_max.copy(),
            "rise_time_s": self.r90 - self.r10, **sums,
            "steady_state_error": np.where(complete, self.r_final - y_last, np.nan),
            "v_max_abs": self.v_max.copy() if self.has_v else np.full(N, np.nan),
            "rms_error": rms,
            "du_max_abs": self.du_max.copy() if self.has_du else np.full(N, np.nan),
            "saturated_share": np.where(self.finite_count > 0,
                                        self.at_limit / np.maximum(self.finite_count, 1), np.nan),
        }
        for key in ("iae", "ise", "effort", "rms_error"):
            out[key] = np.where(complete, out[key], np.nan)
        return out


def no_step(y0: float, r_final: float) -> bool:
    """Whether a run from ``y0`` to ``r_final`` has no step (the no-step definitions apply)."""
    return bool(abs(float(r_final) - float(y0)) <= _zero_level(r_final))


def _zero_level(r_final: float) -> float:
    """Steps and excursions at or below this are zero (relative to the reference, at least 1e-12)."""
    return 1e-12 * max(1.0, abs(r_final))


def _first_crossing(t: np.ndarray, frac: np.ndarray, level: float) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        above = frac >= level
    hit = above.any(axis=1)
    idx = np.argmax(above, axis=1)
    return np.where(hit, t[idx], np.nan)


def _none(v: float) -> float | None:
    return None if not np.isfinite(v) else float(v)


def _channel_values(ch, band: float) -> dict:
    """Every metric of one :class:`~dtnmpc_cli.simulate.Channel` (None where not defined).

    Output i's metrics are those of y_i against r_i (and v_i for a law with a virtual
    input); the input metrics those of u_i against u_ss,i and its own limits: one
    :func:`batch_metrics` run of N = 1 for any number of channels.
    """
    if len(ch.t) < 2:
        return {k: None for k in METRIC_NAMES}
    t, y, r, u, v, u_ss = ch.t, ch.y, ch.r, ch.u, ch.v, ch.u_ss
    if not ch.ok:
        # a failed run's last input was applied (held over the interval in which it failed): one more
        # sample of NaN makes it count, as in the batch, whose arrays run on as NaN after a failure
        def more(a):
            return None if a is None else np.append(np.asarray(a, dtype=float), np.nan)
        t = np.append(t, 2.0 * t[-1] - t[-2])
        r = np.append(r, r[-1])  # the step is to the reference where the run stopped, as before
        y, u, v, u_ss = more(y), more(u), more(v), more(u_ss)
    m = batch_metrics(t, y[None, :], r, u[None, :], v[None, :] if has_virtual_input(ch.controller) else None,
                      complete=np.array([ch.ok]), band=band, u_ss=u_ss, u_limits=ch.u_limits,
                      at_rest=np.array([ch.at_rest]))
    return {k: _none(m[k][0]) for k in METRIC_NAMES}


def compute_metrics(traj, band: float = SETTLING_BAND) -> Metrics:
    """Metrics of one :class:`~dtnmpc_cli.simulate.Trajectory` of one input and output.

    A failed run keeps the metrics its partial trajectory defines (u_max_abs,
    overshoot so far); settling time, integrals and steady-state error are None.

    Parameters
    ----------
    traj : Trajectory
        With y, r, u, v of shape (K + 1, 1).
    band : float

    Returns
    -------
    Metrics
        Channel 0's output and input metrics together.

    Raises
    ------
    ValueError
        For a trajectory of several channels (use :func:`channel_metrics`).
    """
    if traj.m != 1:
        raise ValueError(f"compute_metrics measures one channel; this trajectory has {traj.m}: "
                         "use channel_metrics")
    return Metrics(**_channel_values(traj.channel(0), band))


#: The metrics of one output channel of a plant of several outputs (the error y_i - r_i).
OUTPUT_METRIC_NAMES = ("settling_time_s", "overshoot_pct", "rise_time_s", "iae", "ise",
                       "steady_state_error", "v_max_abs", "rms_error")
#: The metrics of one input channel of a plant of several inputs.
INPUT_METRIC_NAMES = ("u_max_abs", "effort", "du_max_abs", "saturated_share")


@dataclass(frozen=True)
class ChannelMetrics:
    """Metrics of one run per channel (any number m of inputs and outputs).

    Attributes
    ----------
    outputs : dict of str to Metrics
        By output name; the input metrics of each entry are None (see ``inputs``).
    inputs : dict of str to dict
        By input name: u_max_abs, effort, du_max_abs, saturated_share (None where undefined).
    """

    outputs: dict
    inputs: dict


def channel_metrics(traj, output_names=None, input_names=None, band: float = SETTLING_BAND) -> ChannelMetrics:
    """Per-channel metrics of a :class:`~dtnmpc_cli.simulate.Trajectory` (any number m of channels).

    Output i's metrics are those of y_i against r_i (and v_i for a law with a virtual
    input); input i's those of u_i against u_ss,i and its own limits. Each channel is
    measured as :func:`compute_metrics` measures a single-input run (the same code).

    Parameters
    ----------
    traj : Trajectory
        With y, r, u, v of shape (K + 1, m).
    output_names, input_names : sequence of str, length m, optional
        Default: the trajectory's.
    band : float

    Returns
    -------
    ChannelMetrics
    """
    output_names = traj.output_names if output_names is None else output_names
    input_names = traj.input_names if input_names is None else input_names
    outputs, inputs = {}, {}
    for i in range(traj.m):
        values = _channel_values(traj.channel(i), band)
        outputs[output_names[i]] = Metrics(**{k: (values[k] if k in OUTPUT_METRIC_NAMES else None)
                                              for k in METRIC_NAMES})
        inputs[input_names[i]] = {k: values[k] for k in INPUT_METRIC_NAMES}
    return ChannelMetrics(outputs, inputs)


def batch_channel_metrics(t: np.ndarray, y: np.ndarray, r: np.ndarray, u: np.ndarray,
                          v: np.ndarray | None = None, complete: np.ndarray | None = None,
                          at_rest: np.ndarray | None = None,
                          band: float = SETTLING_BAND, u_ss: np.ndarray | None = None,
                          u_limits: tuple = ((), ())) -> dict:
    """Per-channel metrics of N runs of a plant of m > 1 inputs and outputs.

    Channel i is measured as :func:`channel_metrics` measures it in a single run:
    y_i against r_i (v_i for a law with a virtual input), u_i against u_ss,i and
    its own limits, by the same :func:`batch_metrics`.

    Parameters
    ----------
    t : numpy.ndarray, shape (K + 1,)
    y, u : numpy.ndarray, shape (N, K + 1, m)
    r : numpy.ndarray, shape (K + 1, m)
    v : numpy.ndarray, shape (N, K + 1, m), optional
    complete : numpy.ndarray of bool, shape (N,), optional
    u_ss : numpy.ndarray, shape (K + 1, m), optional
    u_limits : (sequence of float or None, sequence of float or None), each of length m

    Returns
    -------
    dict of str to numpy.ndarray of shape (N, m)
        Every metric of :data:`METRIC_NAMES`, column i of channel i (:func:`split_channels`
        keys them by output and input name).
    """
    m = y.shape[-1]
    lo, hi = u_limits
    cols = []
    for i in range(m):
        cols.append(batch_metrics(t, y[..., i], r[:, i], u[..., i], None if v is None else v[..., i],
                                  complete=complete, band=band, at_rest=at_rest,
                                  u_ss=None if u_ss is None else np.asarray(u_ss)[:, i],
                                  u_limits=(lo[i] if len(lo) else None, hi[i] if len(hi) else None)))
    return {k: np.stack([c[k] for c in cols], axis=-1) for k in METRIC_NAMES}


def split_channels(metrics: dict, output_names, input_names) -> tuple[dict, dict]:
    """Per-channel metrics of shape (N, m) keyed by channel, as :class:`ChannelMetrics` keys one run.

    Returns
    -------
    outputs : dict of str to dict of str to numpy.ndarray of shape (N,)
        By output name, the :data:`OUTPUT_METRIC_NAMES`.
    inputs : dict of str to dict of str to numpy.ndarray of shape (N,)
        By input name, the :data:`INPUT_METRIC_NAMES`.
    """
    outputs = {name: {k: metrics[k][:, i] for k in OUTPUT_METRIC_NAMES} for i, name in enumerate(output_names)}
    inputs = {name: {k: metrics[k][:, j] for k in INPUT_METRIC_NAMES} for j, name in enumerate(input_names)}
    return outputs, inputs
