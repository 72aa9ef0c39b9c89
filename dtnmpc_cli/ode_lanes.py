"""scipy's RK45 (Dormand-Prince 5(4)) over one interval, for N lanes at once.

:func:`dormand_prince_lanes` does, lane by lane, what one call
``scipy.integrate.solve_ivp(fun, (t0, t_bound), y0, method="RK45", rtol=rtol, atol=atol)``
does (scipy/integrate/_ivp/rk.py ``RungeKutta._step_impl`` and ``rk_step``,
common.py ``select_initial_step`` and ``norm``, base.py ``OdeSolver.step``):

- the first derivative f0 = fun(t0, y0), then the initial step of Hairer, Norsett and
  Wanner (Solving ODEs I, sec. II.4) with one more evaluation: d0 = ||y0 / sc||,
  d1 = ||f0 / sc||, h0 = 1e-6 if either is below 1e-5 else 0.01 d0 / d1 (at most the
  interval), d2 = ||(f(t0 + h0, y0 + h0 f0) - f0) / sc|| / h0, h1 = (0.01 / max(d1, d2))^(1/5)
  (max(1e-6, 1e-3 h0) if both are below 1e-15), h = min(100 h0, h1, interval), with
  sc = atol + |y0| rtol and ||.|| the RMS norm;
- each step: h at least 10 ulp(t) (``min_step``; below it after a rejection the lane fails,
  scipy's "Required step size is less than spacing between numbers"), the step clipped to
  end at t_bound, the six stages of the Butcher tableau with FSAL (the derivative at the
  new point is the next step's first stage), the error E K h / (atol + max(|y|, |y_new|) rtol)
  in the RMS norm; accepted if below 1, the step then multiplied by
  min(10, 0.9 err^(-1/5)) (10 for a zero error; at most 1 after a rejection in the same
  step), else multiplied by max(0.2, 0.9 err^(-1/5)) and retried;
- each lane with its own time, step size and state, lanes that reached t_bound (or
  failed) left out of the following evaluations until all have.

The comparisons and the min / max of scipy's scalar code are Python's (``min(10, nan)``
is 10, ``max(0.2, nan)`` is 0.2), the powers are Python's float powers, lane by lane (numpy's
vectorised ``power`` may differ from the C library's in the last digit). The linear combinations
of the stages are summed left to right; scipy's ``np.dot`` hands them to BLAS, which may fuse
and reorder them (for 4 or more stages and 2 or more states on this build), so a lane agrees
with solve_ivp to rounding (about 1e-16 relative per step), not always bit for bit. A lane's
arithmetic is its own, elementwise: it does not depend on the other lanes or their number.

Each evaluation of a lane is counted; a lane whose count would exceed its ``limit`` stops
there (as a right-hand side raising once it has been called ``limit`` times stops solve_ivp),
and a lane whose derivative is not finite is asked about by ``domain_error`` (whether the
single-run right-hand side raises a model domain error there).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["dormand_prince_lanes", "rms_norm", "SAFETY", "MIN_FACTOR", "MAX_FACTOR", "C", "A", "B", "E",
           "FINISHED", "TOO_MANY_EVALUATIONS", "STEP_TOO_SMALL", "DOMAIN_ERROR"]

#: scipy's step-size factor rule (rk.py): the safety factor of err^(-1/5),
SAFETY = 0.9
#: the least factor a rejected step is multiplied by,
MIN_FACTOR = 0.2
#: and the greatest an accepted one is.
MAX_FACTOR = 10
#: RK45's error estimator is of order 4: the error exponent is -1 / 5.
ERROR_ESTIMATOR_ORDER = 4
ERROR_EXPONENT = -1 / (ERROR_ESTIMATOR_ORDER + 1)
#: The Dormand-Prince tableau, as scipy's ``RK45`` writes it: the stage times,
C = np.array([0, 1/5, 3/10, 4/5, 8/9, 1])
#: the stages' coefficients (row s for stage s),
A = np.array([
    [0, 0, 0, 0, 0],
    [1/5, 0, 0, 0, 0],
    [3/40, 9/40, 0, 0, 0],
    [44/45, -56/15, 32/9, 0, 0],
    [19372/6561, -25360/2187, 64448/6561, -212/729, 0],
    [9017/3168, -355/33, 46732/5247, 49/176, -5103/18656]
])
#: the fifth-order solution's weights,
B = np.array([35/384, 0, 500/1113, 125/192, -2187/6784, 11/84])
#: and the error estimate's (of the seven stages, FSAL's last included).
E = np.array([-71/57600, 0, 71/16695, -71/1920, 17253/339200, -22/525, 1/40])

#: Codes of a lane's end: reached t_bound; too many evaluations; the step below 10 ulp(t);
#: the right-hand side raised a model domain error.
FINISHED, TOO_MANY_EVALUATIONS, STEP_TOO_SMALL, DOMAIN_ERROR = 0, 1, 2, 3


def rms_norm(x: np.ndarray) -> np.ndarray:
    """scipy's ``norm`` (``np.linalg.norm(x) / sqrt(n)``) of each lane: x of shape (n, L), (L,) out."""
    n = x.shape[0]
    sq = x[0] * x[0]
    for i in range(1, n):
        sq = sq + x[i] * x[i]
    return np.sqrt(sq) / n ** 0.5


def _combine(K: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """sum_j coef[j] K[j] over the stages of ``K`` (shape (s, n, l)), left to right: numpy adds the
    rows of an outer axis in order (scipy's ``np.dot(K[:s].T, coef[:s])`` of each lane)."""
    return np.add.reduce(K * coef, axis=0)


#: The tableau's rows as (s, 1, 1) columns for :func:`_combine`.
_A_ROWS = [A[s, :s].reshape(s, 1, 1) for s in range(6)]
_B_ROW = B.reshape(6, 1, 1)
_E_ROW = E.reshape(7, 1, 1)


def _power(x: np.ndarray, exponent: float) -> np.ndarray:
    """x ** exponent lane by lane with Python's float power (scipy's scalar ``np.float64 ** float``)."""
    return np.array([v ** exponent for v in x.tolist()], dtype=float)


def _py_min(a, b):
    """Python's ``min(a, b)`` lane by lane: b only where b < a (NaN never replaces)."""
    return np.where(b < a, b, a)


def _py_max(a, b):
    """Python's ``max(a, b)`` lane by lane: b only where b > a."""
    return np.where(b > a, b, a)


def dormand_prince_lanes(fun: Callable, t0: float, t_bound: float, y0: np.ndarray, limit: np.ndarray,
                         domain_error: Callable | None = None, rtol: float = 1e-9, atol: float = 1e-11
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integrate L lanes from t0 to t_bound as solve_ivp's RK45 does each (see the module docstring).

    Parameters
    ----------
    fun : callable
        ``fun(t, y, lanes) -> f``: the derivative of the lanes ``lanes`` (a sorted int array
        into 0 .. L - 1, or None for all L) at their times ``t`` (shape (l,)) and states ``y``
        (shape (n, l)); an array of shape (n, l) (or n lanes), non-finite where it cannot be
        evaluated.
    t0, t_bound : float
        The interval, t0 < t_bound.
    y0 : numpy.ndarray, shape (n, L)
    limit : numpy.ndarray of int, shape (L,)
        Evaluations each lane may use.
    domain_error : callable, optional
        ``domain_error(t, y, lane) -> bool`` for a lane whose derivative is not finite
        (t a float, y of shape (n,)): whether that is a failure of the lane (otherwise it goes
        on with it, as solve_ivp does with a NaN, rejecting steps).
    rtol, atol : float
        solve_ivp's tolerances (scalars).

    Returns
    -------
    y : numpy.ndarray, shape (n, L)
        The state at t_bound (of a failed lane: its last accepted state).
    code : numpy.ndarray of int8, shape (L,)
        :data:`FINISHED`, :data:`TOO_MANY_EVALUATIONS`, :data:`STEP_TOO_SMALL` or :data:`DOMAIN_ERROR`.
    count : numpy.ndarray of int, shape (L,)
        The evaluations each lane used (the one that would exceed ``limit`` included, as
        the single run counts it); of a lane that failed otherwise, up to its attempt's end.
    """
    y0 = np.asarray(y0, dtype=float)
    n, L = y0.shape
    code = np.zeros(L, dtype=np.int8)
    count = np.zeros(L, dtype=np.int64)
    alive = np.ones(L, dtype=bool)
    limit = np.asarray(limit, dtype=np.int64)
    every = np.arange(L)

    def evaluate(sel: np.ndarray | None, t: np.ndarray, y: np.ndarray) -> np.ndarray:
        """One evaluation of the lanes ``sel`` (None: all L) while some may reach their limit:
        counted against it, then the domain test (in the single run's order)."""
        lanes_ = every if sel is None else sel
        over = alive[lanes_] & (count[lanes_] >= limit[lanes_])
        if over.any():
            count[lanes_[over]] += 1  # the call that raises is counted too
            code[lanes_[over]] = TOO_MANY_EVALUATIONS
            alive[lanes_[over]] = False
        count[lanes_[alive[lanes_]]] += 1
        f = np.asarray(fun(t, y, sel), dtype=float).reshape(n, len(lanes_))
        if not np.isfinite(f).all():
            check(lanes_, [(t, y, f)])
        return f

    def check(lanes_: np.ndarray, evaluations: list) -> None:
        """The domain test of the live lanes whose evaluations (in order) are not all finite: the
        first one the single run's right-hand side raises at fails the lane."""
        if domain_error is None:
            return
        for j in np.flatnonzero(alive[lanes_]).tolist():
            for te, ye, fe in evaluations:
                if not np.isfinite(fe[:, j]).all() and domain_error(float(te[j]), ye[:, j].copy(), int(lanes_[j])):
                    code[lanes_[j]] = DOMAIN_ERROR
                    alive[lanes_[j]] = False
                    break

    t = np.full(L, float(t0))
    y = y0.copy()
    with np.errstate(all="ignore"):
        f = evaluate(None, t, y)
        # select_initial_step (common.py), direction +1
        interval = abs(t_bound - t0)
        scale = atol + np.abs(y) * rtol
        d0 = rms_norm(y / scale)
        d1 = rms_norm(f / scale)
        h0 = np.where((d0 < 1e-5) | (d1 < 1e-5), 1e-6, 0.01 * d0 / d1)
        h0 = _py_min(h0, interval)
        f1 = evaluate(None, t0 + h0, y + h0 * f)
        d2 = rms_norm((f1 - f) / scale) / h0
        flat = (d1 <= 1e-15) & (d2 <= 1e-15)
        h1 = np.where(flat, _py_max(1e-6, h0 * 1e-3),
                      _power(0.01 / _py_max(d1, d2), 1 / (ERROR_ESTIMATOR_ORDER + 1)))
        h_abs = _py_min(_py_min(100 * h0, h1), interval)

        finished = np.zeros(L, dtype=bool)
        new_step = np.ones(L, dtype=bool)  # at the start of _step_impl
        rejected = np.zeros(L, dtype=bool)
        min_step = np.zeros(L)
        while True:
            running = alive & ~finished
            if running.all():
                sel = None  # every lane: whole arrays, no gathering
                idx = every
                tr, yr, fr, ha, starting = t, y, f, h_abs, new_step.copy()
            else:
                sel = idx = np.flatnonzero(running)
                if sel.size == 0:
                    break
                tr, yr, fr, ha, starting = t[sel], y[:, sel], f[:, sel], h_abs[sel], new_step[sel]
            # _step_impl's start (new steps): min_step = 10 ulp(t), h_abs at least that
            ms = 10 * np.abs(np.nextafter(tr, np.inf) - tr)
            ms = np.where(starting, ms, min_step[idx])
            ha = np.where(starting & (ha < ms), ms, ha)
            min_step[idx] = ms
            rejected[idx] = rejected[idx] & ~starting
            new_step[idx] = False
            tiny = ha < ms
            if tiny.any():
                h_abs[idx] = ha
                code[idx[tiny]] = STEP_TOO_SMALL
                alive[idx[tiny]] = False
                continue
            near = bool(np.any(count[idx] + 6 > limit[idx]))
            if not near:  # no lane reaches its limit in this attempt: its six evaluations at once
                count[idx] += 6
            t_new = tr + ha
            t_new = np.where(t_new - t_bound > 0, t_bound, t_new)
            h = t_new - tr
            K = np.empty((7, n, idx.size))
            K[0] = fr
            stages = []
            for s in range(1, 7):  # rk_step; the sixth evaluation is f(t + h, y_new), FSAL
                if s < 6:
                    ts, ys = tr + C[s] * h, yr + _combine(K[:s], _A_ROWS[s]) * h
                else:
                    ts, ys = tr + h, yr + h * _combine(K[:6], _B_ROW)
                if near:
                    K[s] = evaluate(sel, ts, ys)
                else:
                    K[s] = np.asarray(fun(ts, ys, sel), dtype=float).reshape(n, idx.size)
                stages.append((ts, ys, K[s]))
            if not near and not np.isfinite(K[1:]).all():
                check(idx, stages)
            y_new = stages[-1][1]
            scale = atol + np.maximum(np.abs(yr), np.abs(y_new)) * rtol
            err = rms_norm(_combine(K, _E_ROW) * h / scale)
            live = alive[idx]
            below = err < 1
            good = live & below
            bad = live & ~below
            # the factor: min(10, 0.9 err^-1/5) (10 for err = 0; at most 1 after a rejection) when
            # accepted, max(0.2, 0.9 err^-1/5) when rejected
            pw = SAFETY * _power(np.where(err == 0, 1.0, err), ERROR_EXPONENT)
            up = np.where(err == 0, float(MAX_FACTOR), _py_min(MAX_FACTOR, pw))
            up = np.where(rejected[idx], _py_min(1, up), up)
            factor = np.where(good, up, np.where(bad, _py_max(MIN_FACTOR, pw), 1.0))
            h_abs[idx] = np.abs(h) * factor
            rejected[idx] = rejected[idx] | bad
            new_step[idx] = good
            finished[idx] = finished[idx] | (good & (t_new - t_bound >= 0))
            if sel is None:
                t = np.where(good, t_new, t)
                y = np.where(good, y_new, y)
                f = np.where(good, K[6], f)
            else:
                t[sel] = np.where(good, t_new, tr)
                y[:, sel] = np.where(good, y_new, yr)
                f[:, sel] = np.where(good, K[6], fr)
    return y, code, count
