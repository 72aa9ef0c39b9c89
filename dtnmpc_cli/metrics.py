"""Closed-loop metrics, pure numpy (definitions: paper-notes sec. 6).

All functions work on a batch: outputs of shape (N, K + 1) over common sample
times of shape (K + 1,); a single run is N = 1. The step is
``r_final - y0`` with ``r_final`` the reference at the last sample:

- settling time: the first sample after which |y - r_final| stays within 2 %
  of |r_final - y0| to the end; None (not settled) when the last sample is
  outside the band. (python-control's step_info uses 2 % of |y_final|, which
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

When the step is zero (y0 = r_final), the band is 2 % of max(|r_final|, 1)
and overshoot is reported in the output's units x 100 (documented fallback).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["Metrics", "METRIC_NAMES", "STEP_METRIC_NAMES", "compute_metrics", "batch_metrics",
           "SETTLING_BAND"]

#: Settling band, as a fraction of the step.
SETTLING_BAND = 0.02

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


def batch_metrics(*args, **kwargs) -> dict:
    """Metrics of N runs; see :func:`_batch_metrics` (NaN inputs never warn)."""
    import warnings
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows (failed runs) are expected
        return _batch_metrics(*args, **kwargs)


def _batch_metrics(t: np.ndarray, y: np.ndarray, r: np.ndarray, u: np.ndarray,
                  v: np.ndarray | None = None, complete: np.ndarray | None = None,
                  band: float = SETTLING_BAND, u_ss: np.ndarray | None = None,
                  u_limits: tuple = (None, None)) -> dict:
    """Metrics of N runs over common sample times.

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

    Returns
    -------
    dict of str to numpy.ndarray of shape (N,)
        NaN where a metric is not defined.
    """
    y = np.atleast_2d(np.asarray(y, dtype=float))
    u = np.atleast_2d(np.asarray(u, dtype=float))
    N, K1 = y.shape
    if complete is None:
        complete = np.all(np.isfinite(y), axis=1)
    r_final = float(r[-1])
    y0 = y[:, 0]
    step = r_final - y0
    size = np.abs(step)
    zero_step = size <= 1e-12 * max(1.0, abs(r_final))
    norm = np.where(zero_step, max(abs(r_final), 1.0), size)
    tol = band * norm
    with np.errstate(invalid="ignore"):
        outside = ~(np.abs(y - r_final) <= tol[:, None])  # NaN counts as outside
    # index of the last sample outside the band
    rev = outside[:, ::-1]
    any_out = rev.any(axis=1)
    last_out = K1 - 1 - np.argmax(rev, axis=1)
    settled = complete & ~outside[:, -1]
    idx = np.where(any_out, last_out + 1, 0)
    idx = np.minimum(idx, K1 - 1)
    settling = np.where(settled, t[idx] - t[0], np.nan)

    direction = np.where(zero_step, 1.0, np.sign(step))
    with np.errstate(invalid="ignore"):
        excursion = np.nanmax(direction[:, None] * (y - r_final), axis=1) if K1 else np.zeros(N)
    overshoot = np.maximum(excursion, 0.0) / norm * 100.0
    if zero_step.any():
        # with no step, the excursion either way counts
        with np.errstate(invalid="ignore"):
            exc2 = np.nanmax(np.abs(y - r_final), axis=1)
        overshoot = np.where(zero_step, exc2 / norm * 100.0, overshoot)

    # rise time 10 % -> 90 %
    with np.errstate(invalid="ignore"):
        frac = np.where(zero_step[:, None], np.nan, (y - y0[:, None]) / np.where(zero_step, 1.0, step)[:, None])
    r10 = _first_crossing(t, frac, 0.1)
    r90 = _first_crossing(t, frac, 0.9)
    rise = r90 - r10

    dtv = np.diff(t)
    err = y - r[None, :]
    with np.errstate(invalid="ignore"):
        iae = np.sum(0.5 * (np.abs(err[:, 1:]) + np.abs(err[:, :-1])) * dtv, axis=1)
        ise = np.sum(0.5 * (err[:, 1:] ** 2 + err[:, :-1] ** 2) * dtv, axis=1)
        applied = u[:, :-1]
        effort = np.sum(applied ** 2 * dtv, axis=1)
        u_max = np.nanmax(np.abs(applied), axis=1) if applied.shape[1] else np.full(N, np.nan)
    sse = np.where(complete, r_final - y[:, -1], np.nan)
    out = {
        "settling_time_s": settling, "overshoot_pct": overshoot, "u_max_abs": u_max,
        "rise_time_s": rise, "iae": iae, "ise": ise, "effort": effort, "steady_state_error": sse,
    }
    if v is not None:
        v = np.atleast_2d(np.asarray(v, dtype=float))
        with np.errstate(invalid="ignore"):
            vm = np.nanmax(np.abs(v[:, :-1]), axis=1) if v.shape[1] > 1 else np.full(N, np.nan)
        out["v_max_abs"] = vm
    else:
        out["v_max_abs"] = np.full(N, np.nan)
    with np.errstate(invalid="ignore"):
        out["rms_error"] = np.sqrt(np.mean(err ** 2, axis=1))
        if u_ss is not None and applied.shape[1]:
            dev = np.abs(applied - np.asarray(u_ss, dtype=float)[None, :K1 - 1])
            out["du_max_abs"] = np.nanmax(dev, axis=1)
        else:
            out["du_max_abs"] = np.full(N, np.nan)
        finite = np.isfinite(applied)
        lo, hi = u_limits
        at_limit = np.zeros(applied.shape, dtype=bool)
        if lo is not None:
            at_limit |= applied <= lo
        if hi is not None:
            at_limit |= applied >= hi
        count = finite.sum(axis=1)
        out["saturated_share"] = np.where(count > 0, (at_limit & finite).sum(axis=1) / np.maximum(count, 1),
                                          np.nan)
    for key in ("iae", "ise", "effort", "rms_error"):
        out[key] = np.where(complete, out[key], np.nan)
    return out


def _first_crossing(t: np.ndarray, frac: np.ndarray, level: float) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        above = frac >= level
    hit = above.any(axis=1)
    idx = np.argmax(above, axis=1)
    return np.where(hit, t[idx], np.nan)


def _none(v: float) -> float | None:
    return None if not np.isfinite(v) else float(v)


def compute_metrics(traj, band: float = SETTLING_BAND) -> Metrics:
    """Metrics of one :class:`~dtnmpc_cli.simulate.Trajectory`.

    A failed run keeps the metrics its partial trajectory defines (u_max_abs,
    overshoot so far); settling time, integrals and steady-state error are None.
    """
    complete = np.array([traj.ok])
    has_v = traj.controller == "flc"
    if len(traj.t) < 2:
        return Metrics(None, None, None, None, None, None, None, None, None)
    m = batch_metrics(traj.t, traj.y[None, :], traj.r, traj.u[None, :],
                      traj.v[None, :] if has_v else None, complete=complete, band=band,
                      u_ss=getattr(traj, "u_ss", None), u_limits=getattr(traj, "u_limits", (None, None)))
    return Metrics(**{k: _none(m[k][0]) for k in METRIC_NAMES})
