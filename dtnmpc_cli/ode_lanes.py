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
with solve_ivp to rounding (about 1e-16 relative per step), not always bit for bit.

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

#: scipy's step-size factor rule (rk.py).
SAFETY = 0.9
MIN_FACTOR = 0.2
MAX_FACTOR = 10
#: RK45's error estimator is of order 4: the error exponent is -1 / 5.
ERROR_ESTIMATOR_ORDER = 4
ERROR_EXPONENT = -1 / (ERROR_ESTIMATOR_ORDER + 1)
#: The Dormand-Prince tableau, as scipy's ``RK45`` writes it.
C = np.array([0, 1/5, 3/10, 4/5, 8/9, 1])
A = np.array([
    [0, 0, 0, 0, 0],
    [1/5, 0, 0, 0, 0],
    [3/40, 9/40, 0, 0, 0],
    [44/45, -56/15, 32/9, 0, 0],
    [19372/6561, -25360/2187, 64448/6561, -212/729, 0],
    [9017/3168, -355/33, 46732/5247, 49/176, -5103/18656]
])
B = np.array([35/384, 0, 500/1113, 125/192, -2187/6784, 11/84])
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


def _combine(K: list, coef: np.ndarray, s: int) -> np.ndarray:
    """sum_j coef[j] K[j] over the first s stages, left to right (scipy's ``np.dot(K[:s].T, coef[:s])``)."""
    acc = K[0] * coef[0]
    for j in range(1, s):
        acc = acc + K[j] * coef[j]
    return acc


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
        ``fun(t, y, lanes) -> f``: the derivative of the lanes ``lanes`` (int array into
        0 .. L - 1) at their times ``t`` (shape (l,)) and states ``y`` (shape (n, l)); an
        array of shape (n, l), non-finite where it cannot be evaluated.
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
        the single run counts it).
    """
    y0 = np.asarray(y0, dtype=float)
    n, L = y0.shape
    code = np.zeros(L, dtype=np.int8)
    count = np.zeros(L, dtype=np.int64)
    alive = np.ones(L, dtype=bool)
    limit = np.asarray(limit, dtype=np.int64)

    def evaluate(sel: np.ndarray, t: np.ndarray, y: np.ndarray) -> np.ndarray:
        """One evaluation of the lanes ``sel``: counted against the limit, then the domain test."""
        over = alive[sel] & (count[sel] >= limit[sel])
        if over.any():
            count[sel[over]] += 1  # the call that raises is counted too
            code[sel[over]] = TOO_MANY_EVALUATIONS
            alive[sel[over]] = False
        live = alive[sel]
        count[sel[live]] += 1
        f = np.asarray(fun(t, y, sel), dtype=float).reshape(n, len(sel))
        bad = live & ~np.isfinite(f).all(axis=0)
        if bad.any() and domain_error is not None:
            for j in np.flatnonzero(bad).tolist():
                if domain_error(float(t[j]), y[:, j].copy(), int(sel[j])):
                    code[sel[j]] = DOMAIN_ERROR
                    alive[sel[j]] = False
        return f

    every = np.arange(L)
    t = np.full(L, float(t0))
    y = y0.copy()
    with np.errstate(all="ignore"):
        f = evaluate(every, t, y)
        # select_initial_step (common.py), direction +1
        interval = abs(t_bound - t0)
        scale = atol + np.abs(y) * rtol
        d0 = rms_norm(y / scale)
        d1 = rms_norm(f / scale)
        h0 = np.where((d0 < 1e-5) | (d1 < 1e-5), 1e-6, 0.01 * d0 / d1)
        h0 = _py_min(h0, interval)
        f1 = evaluate(every, t0 + h0, y + h0 * f)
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
            run = np.flatnonzero(alive & ~finished)
            if run.size == 0:
                break
            starting = run[new_step[run]]
            if starting.size:
                ts = t[starting]
                ms = 10 * np.abs(np.nextafter(ts, np.inf) - ts)
                min_step[starting] = ms
                h_abs[starting] = np.where(h_abs[starting] < ms, ms, h_abs[starting])
                rejected[starting] = False
                new_step[starting] = False
            tiny = h_abs[run] < min_step[run]
            if tiny.any():
                code[run[tiny]] = STEP_TOO_SMALL
                alive[run[tiny]] = False
                run = run[~tiny]
                if run.size == 0:
                    continue
            tr, yr = t[run], y[:, run]
            t_new = tr + h_abs[run]
            t_new = np.where(t_new - t_bound > 0, t_bound, t_new)
            h = t_new - tr
            h_abs[run] = np.abs(h)
            K = [f[:, run]]
            for s in range(1, 6):  # rk_step
                dy = _combine(K, A[s], s) * h
                K.append(evaluate(run, tr + C[s] * h, yr + dy))
            y_new = yr + h * _combine(K, B, 6)
            f_new = evaluate(run, tr + h, y_new)
            K.append(f_new)
            scale = atol + np.maximum(np.abs(yr), np.abs(y_new)) * rtol
            err = rms_norm(_combine(K, E, 7) * h / scale)
            live = alive[run]
            good = live & (err < 1)
            if good.any():
                g, e = run[good], err[good]
                nonzero = e != 0
                factor = np.full(e.shape, float(MAX_FACTOR))
                if nonzero.any():
                    factor[nonzero] = _py_min(MAX_FACTOR, SAFETY * _power(e[nonzero], ERROR_EXPONENT))
                factor = np.where(rejected[g], _py_min(1, factor), factor)
                h_abs[g] = h_abs[g] * factor
                t[g] = t_new[good]
                y[:, g] = y_new[:, good]
                f[:, g] = f_new[:, good]
                finished[g] = t_new[good] - t_bound >= 0
                new_step[g] = True
            bad = live & ~(err < 1)
            if bad.any():
                b = run[bad]
                h_abs[b] = h_abs[b] * _py_max(MIN_FACTOR, SAFETY * _power(err[bad], ERROR_EXPONENT))
                rejected[b] = True
    return y, code, count
