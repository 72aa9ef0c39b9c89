"""The numeric zero test and the generic ranks it decides (paper sec. 2, made numerically sound).

sympy decides zero-ness of trigonometric expressions unreliably, so every "is this identically
zero" and every rank is decided numerically at pseudo-random states (nominal parameters): each
expression is evaluated together with a bound of its rounding error (:func:`evaluate_with_scale`),
an entry is zero when it is below that bound, and a rank is read off a matrix equilibrated so
that it does not depend on units. :func:`symbolic_rank` is sympy's elimination driven by the same
zero test, the cross-check of a numeric rank.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from ..budget import BudgetExceeded, run_bounded
from ..numeric import numpy_function
from ..symbolic import SymbolicPlant

__all__ = ["Sampler", "evaluate_with_scale", "finite_scale", "values_at", "matrix_at", "is_identically_zero",
           "numeric_rank", "symbolic_rank", "rank_at", "ranks_at", "equilibrate",
           "ZERO_TOLERANCE", "MIN_GOOD_POINTS", "RANK_TOLERANCE", "SAMPLE_POINTS"]

#: Relative tolerance of the numeric zero test, against the rounding-error scale of each expression.
ZERO_TOLERANCE = 1e-10
#: At least this many sample states must evaluate to decide "identically zero" or a rank below full.
MIN_GOOD_POINTS = 3
#: Singular values below this fraction of the largest (of the equilibrated matrix) count as zero.
RANK_TOLERANCE = 1e-9
#: Number of pseudo-random sample states of each set of :class:`Sampler` (plus one near x0).
SAMPLE_POINTS = 8


def _d_abs(v, a):
    return np.ones_like(a)


#: |f'(a)| of the allowed functions, from the function's value v and argument a.
_DERIVATIVE_MAGNITUDE = {
    sp.sin: lambda v, a: np.abs(np.cos(a)),
    sp.cos: lambda v, a: np.abs(np.sin(a)),
    sp.tan: lambda v, a: 1.0 + v * v,
    sp.asin: lambda v, a: 1.0 / np.sqrt(np.abs(1.0 - a * a)),
    sp.acos: lambda v, a: 1.0 / np.sqrt(np.abs(1.0 - a * a)),
    sp.atan: lambda v, a: 1.0 / (1.0 + a * a),
    sp.sinh: lambda v, a: np.cosh(a),
    sp.cosh: lambda v, a: np.abs(np.sinh(a)),
    sp.tanh: lambda v, a: 1.0 - v * v,
    sp.exp: lambda v, a: np.abs(v),
    sp.log: lambda v, a: 1.0 / np.abs(a),
    sp.Abs: _d_abs,
    sp.sign: lambda v, a: np.zeros_like(a),
    sp.re: _d_abs,
    sp.im: _d_abs,
}
_VALUE = {
    sp.sin: np.sin, sp.cos: np.cos, sp.tan: np.tan, sp.asin: np.arcsin, sp.acos: np.arccos,
    sp.atan: np.arctan, sp.sinh: np.sinh, sp.cosh: np.cosh, sp.tanh: np.tanh, sp.exp: np.exp,
    sp.log: np.log, sp.Abs: np.abs, sp.sign: np.sign,
    sp.re: lambda a: a, sp.im: np.zeros_like,
}


def evaluate_with_scale(exprs, env: dict, npoints: int) -> tuple[np.ndarray, np.ndarray]:
    """Values of expressions and a bound of their rounding error, at several states at once.

    The scale of a node bounds, up to a factor of the unit round-off times the number of
    operations, the error of computing it in floating point: numbers and symbols scale
    with their magnitude, a sum with the sum of its terms' scales, a product with the
    product of its factors' scales, and a function f(a) with |f(a)| + |f'(a)| scale(a).
    An expression that is zero up to round-off has ``|value| <= 1e-10 scale``; a small
    coefficient such as 1e-11 has value and scale alike small, so it is not zero.

    Parameters
    ----------
    exprs : sequence of sympy.Expr, length k
    env : dict of sympy.Symbol to numpy.ndarray of shape (npoints,)
        The value of every free symbol at each state.
    npoints : int

    Returns
    -------
    values, scales : numpy.ndarray, shape (npoints, k)
        NaN or inf where an expression is undefined or overflows. The tree is walked
        without recursion, each distinct subexpression once.
    """
    memo: dict = {}
    ones = np.ones(npoints)
    with np.errstate(all="ignore"):
        for root in exprs:
            stack = [(sp.sympify(root), False)]
            while stack:
                node, ready = stack.pop()
                if node in memo:
                    continue
                if not ready and node.args and not node.is_Number:
                    stack.append((node, True))
                    stack.extend((a, False) for a in node.args if a not in memo)
                    continue
                memo[node] = _evaluate_node(node, memo, env, ones)
    out_v = np.empty((npoints, len(exprs)))
    out_s = np.empty((npoints, len(exprs)))
    for j, root in enumerate(exprs):
        out_v[:, j], out_s[:, j] = memo[sp.sympify(root)]
    return out_v, out_s


def _evaluate_node(node, memo, env, ones):
    if node.is_Number or node.is_NumberSymbol:
        try:
            v = float(node)
        except (TypeError, OverflowError):
            v = np.nan
        return v * ones, abs(v) * ones
    if node.is_Symbol:
        v = env.get(node)
        if v is None:
            return np.nan * ones, np.nan * ones
        return v, np.abs(v)
    parts = [memo[a] for a in node.args]
    if isinstance(node, sp.Add):
        return sum(p[0] for p in parts), sum(p[1] for p in parts)
    if isinstance(node, sp.Mul):
        v, sc = parts[0]
        for pv, ps in parts[1:]:
            v, sc = v * pv, sc * ps
        return v, sc
    if isinstance(node, sp.Pow):
        (bv, bs), (ev, es) = parts
        v = np.power(bv, ev)  # NaN for a negative base and a fractional exponent
        if node.exp.is_Rational:
            es = 0.0  # an exact exponent adds no error of its own
        sc = np.abs(v) + np.abs(ev * np.power(np.abs(bv), ev - 1)) * bs \
            + np.abs(v * np.log(np.abs(bv))) * es
        return v, sc
    if isinstance(node, sp.atan2):
        (yv, ys), (xv, xs) = parts
        v = np.arctan2(yv, xv)
        return v, np.abs(v) + (np.abs(xv) * ys + np.abs(yv) * xs) / (xv * xv + yv * yv)
    func = type(node)
    if func in _VALUE and len(parts) == 1:
        (av, asc), = parts
        v = _VALUE[func](av)
        return v, np.abs(v) + _DERIVATIVE_MAGNITUDE[func](v, av) * asc
    # anything else (never produced from a plant file): its value, and its arguments' scales
    try:
        fn = numpy_function(node.func, len(node.args))
        v = np.asarray(fn(*[p[0] for p in parts]), dtype=float) * ones
    except Exception:  # noqa: BLE001 - an unknown function is simply not evaluated
        v = np.nan * ones
    return v, np.abs(v) + sum(p[1] for p in parts)


def finite_scale(values: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Scales with NaN replaced by |value| where the value itself is finite.

    :func:`evaluate_with_scale` gives a NaN scale for ``x**2`` at x = 0 exactly (0 log 0);
    at x0, where states are often exactly 0, such an entry is still a valid number.

    Parameters
    ----------
    values, scales : numpy.ndarray, one shape

    Returns
    -------
    numpy.ndarray, the shape of ``scales``
    """
    return np.where(np.isnan(scales) & np.isfinite(values), np.abs(values), scales)


def values_at(exprs: list, plant: SymbolicPlant, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values and rounding-error scales of expressions at one state (nominal parameters).

    Parameters
    ----------
    exprs : list of sympy.Expr, length k
    plant : SymbolicPlant
    x : numpy.ndarray, shape (n,)

    Returns
    -------
    values, scales : numpy.ndarray, shape (k,)
        The scales pass through :func:`finite_scale`.
    """
    env = {s: np.array([float(v)]) for s, v in zip(plant.states, x)}
    env.update({s: np.array([float(v)]) for s, v in zip(plant.parameters, plant.parameter_values)})
    v, scale = evaluate_with_scale(exprs, env, 1)
    return v[0], finite_scale(v[0], scale[0])


def matrix_at(mat: sp.Matrix, plant: SymbolicPlant, x: np.ndarray) -> np.ndarray | None:
    """A symbolic matrix at one state, entries zero up to their rounding-error scale set to 0.

    Parameters
    ----------
    mat : sympy.Matrix, shape (r, c)
    plant : SymbolicPlant
    x : numpy.ndarray, shape (n,)

    Returns
    -------
    numpy.ndarray, shape (r, c), or None
        None when an entry cannot be evaluated there (not finite).
    """
    v, scale = values_at(list(mat), plant, x)
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(scale))):
        return None
    v = np.where(np.abs(v) <= ZERO_TOLERANCE * scale, 0.0, v)
    return v.reshape(mat.shape)


class Sampler:
    """Evaluates expressions at fixed pseudo-random states, nominal parameters.

    The first set of states is spread over [-1.7, 1.7]^n (plus one near x0); when an
    expression cannot be evaluated at enough of them (overflow, outside its domain, as
    ``sqrt(x - 5)``), a second set close to x0 is added.

    Parameters
    ----------
    plant : SymbolicPlant
    x0 : numpy.ndarray, shape (n,), optional
        The operating point (the file's ``simulation.x0``); default: the origin.

    Attributes
    ----------
    x0 : numpy.ndarray, shape (n,)
    points : list of numpy.ndarray, each shape (n,)
        :data:`SAMPLE_POINTS` states spread over the box, then one near x0 (the last).
    near_points : list of numpy.ndarray, each shape (n,)
        :data:`SAMPLE_POINTS` states within 10 % of x0 (at least 0.1 per state).
    """

    def __init__(self, plant: SymbolicPlant, x0: np.ndarray | None = None):
        self.plant = plant
        x0 = np.zeros(plant.n) if x0 is None else np.asarray(x0, dtype=float)
        self.x0 = x0
        rng = np.random.default_rng(20260613)
        n = plant.n
        pts = [rng.uniform(0.15, 1.7, n) for _ in range(SAMPLE_POINTS // 2)]
        pts += [rng.uniform(-1.7, 1.7, n) for _ in range(SAMPLE_POINTS - len(pts))]
        pts.append(x0 + rng.uniform(0.05, 0.3, n))
        self.points = pts
        near = np.random.default_rng(20260614)
        scale = 0.1 * np.maximum(1.0, np.abs(x0))
        self.near_points = [x0 + scale * near.uniform(-1.0, 1.0, n) for _ in range(SAMPLE_POINTS)]
        self.args = list(plant.states) + list(plant.parameters)
        self.pvals = [float(v) for v in plant.parameter_values]

    def evaluate(self, exprs, points) -> tuple[np.ndarray, np.ndarray]:
        """Values and rounding-error scales of ``exprs`` at the given states, each shape (len(points), k)."""
        env = {s: np.array([pt[i] for pt in points], dtype=float) for i, s in enumerate(self.plant.states)}
        env.update({s: np.full(len(points), v) for s, v in zip(self.plant.parameters, self.pvals)})
        return evaluate_with_scale(exprs, env, len(points))

    def values_and_scales(self, exprs: list[sp.Expr], need: int = MIN_GOOD_POINTS):
        """Values and rounding-error scales, each shape (points, len(exprs)), NaN where undefined.

        Rows where any expression fails are NaN. The near-x0 states are added when fewer
        than ``need`` rows evaluate.
        """
        vals, scales = self.evaluate(exprs, self.points)
        good = np.isfinite(vals).all(axis=1) & np.isfinite(scales).all(axis=1)
        if good.sum() < need:
            v2, s2 = self.evaluate(exprs, self.near_points)
            vals, scales = np.vstack([vals, v2]), np.vstack([scales, s2])
            good = np.isfinite(vals).all(axis=1) & np.isfinite(scales).all(axis=1)
        vals[~good] = np.nan
        scales[~good] = np.nan
        return vals, scales

    def values(self, exprs: list[sp.Expr]) -> np.ndarray:
        """Values, shape (points, len(exprs)); rows where evaluation fails are NaN."""
        return self.values_and_scales(exprs)[0]


def is_identically_zero(expr: sp.Expr, sampler: Sampler) -> bool | None:
    """Whether ``expr`` vanishes for all states (numerically, at the sample states).

    Zero at a state means ``|value| <= ZERO_TOLERANCE * scale``, where the scale bounds
    the rounding error of evaluating the expression there (:func:`evaluate_with_scale`),
    so a small coefficient (``1e-11*u``) is not zero, while ``sin^2 + cos^2 - 1`` is.
    A term that vanishes only on a set (``cos(x1)``, ``x1*x4``) is not zero.

    Parameters
    ----------
    expr : sympy.Expr
    sampler : Sampler

    Returns
    -------
    bool or None
        None (not determined) when the expression cannot be evaluated (overflow, outside
        its domain) at enough sample states and no state shows it nonzero.
    """
    expr = sp.sympify(expr)
    if expr == 0:
        return True
    if expr.is_Number:
        return False
    vals, scales = sampler.values_and_scales([expr])
    good = np.isfinite(vals[:, 0])
    v, sc = vals[good, 0], scales[good, 0]
    if np.any(np.abs(v) > ZERO_TOLERANCE * sc):
        return False
    if good.sum() < MIN_GOOD_POINTS:
        return None
    return True


def numeric_rank(mat: sp.Matrix, sampler: Sampler) -> int | None:
    """Generic rank of a symbolic matrix: the largest rank at the sample states.

    The rank does not depend on the units of the states, the input or time: at each
    state, entries that are zero up to their rounding-error scale (the test of
    :func:`is_identically_zero`) are set to zero, the rows and columns are equilibrated
    (:func:`equilibrate`, a diagonal scaling that leaves the rank unchanged), and only
    then are the singular values compared. Without this, the columns of
    [g, ad_f g, ...] of a plant with a fast mode (an inductance L = 1e-4 gives a
    factor 1/L per bracket) differ by 1e8 and a raw singular-value cutoff calls a
    controllable plant uncontrollable.

    Parameters
    ----------
    mat : sympy.Matrix, shape (r, c)
    sampler : Sampler

    Returns
    -------
    int or None
        None (not determined) when too few states evaluate to trust a rank below full;
        a full rank at any one state is always a valid answer.
    """
    vals, scales = sampler.values_and_scales(list(mat))
    best = 0
    good = 0
    for row, srow in zip(vals, scales):
        if not (np.all(np.isfinite(row)) and np.all(np.isfinite(srow))):
            continue
        good += 1
        best = max(best, rank_at(row.reshape(mat.shape), srow.reshape(mat.shape)))
    if best < min(mat.shape) and good < MIN_GOOD_POINTS:
        return None
    return best


def rank_at(values: np.ndarray, scales: np.ndarray) -> int:
    """Rank of one sampled matrix, independent of a diagonal scaling of its rows and columns.

    Parameters
    ----------
    values, scales : numpy.ndarray, shape (r, c)
        The entries and the bound of their rounding error (:func:`evaluate_with_scale`);
        zero scales for entries already decided (as :func:`matrix_at` returns them).

    Returns
    -------
    int
    """
    return int(ranks_at(np.asarray(values)[None], np.asarray(scales)[None])[0])


def ranks_at(values: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """:func:`rank_at` of a stack of sampled matrices, each decided on its own.

    Parameters
    ----------
    values, scales : numpy.ndarray, shape (N, r, c)

    Returns
    -------
    numpy.ndarray of int, shape (N,)
    """
    a = np.where(np.abs(values) <= ZERO_TOLERANCE * scales, 0.0, values)
    ranks = np.zeros(a.shape[0], dtype=int)
    nonzero = np.any(a, axis=(1, 2))
    if nonzero.any():
        s = np.linalg.svd(equilibrate(a[nonzero]), compute_uv=False)  # (k, min(r, c)), descending
        ranks[nonzero] = np.sum(s > s[:, :1] * RANK_TOLERANCE, axis=1)
    return ranks


def equilibrate(a: np.ndarray, sweeps: int = 30) -> np.ndarray:
    """``D_r a D_c`` with every nonzero row and column of largest magnitude 1 (Ruiz scaling).

    Each sweep divides every row and every column by the square root of its largest
    magnitude; the factors converge to 1 within a few sweeps. A diagonal scaling does not
    change the rank, and the result does not depend (up to rounding) on how the rows and
    columns were scaled before, so a rank decided on it does not depend on units. The
    factors are powers of two, so the scaling itself adds no rounding error.

    Parameters
    ----------
    a : numpy.ndarray, shape (r, c), or (N, r, c) for N matrices scaled each on its own
    sweeps : int

    Returns
    -------
    numpy.ndarray, shape of ``a``
    """
    a = np.array(a, dtype=float)
    for _ in range(sweeps):
        r = np.max(np.abs(a), axis=-1)
        c = np.max(np.abs(a), axis=-2)
        r_f = _power_of_two_root(r)
        c_f = _power_of_two_root(c)
        if np.all(r_f == 1.0) and np.all(c_f == 1.0):
            break
        a = a / r_f[..., :, None] / c_f[..., None, :]
    return a


def _power_of_two_root(norms: np.ndarray) -> np.ndarray:
    """The power of two nearest sqrt(norm) for each positive norm, 1 for a zero norm."""
    out = np.ones_like(norms)
    pos = norms > 0
    out[pos] = np.exp2(np.round(0.5 * np.log2(norms[pos])))
    return out


class _Undecided(Exception):
    """The numeric zero test could not decide an entry during symbolic elimination."""


def symbolic_rank(mat: sp.Matrix, sampler: Sampler) -> int | None:
    """sympy's rank of ``mat`` (nominal parameters), every pivot decided by :func:`is_identically_zero`.

    Parameters
    ----------
    mat : sympy.Matrix, shape (r, c)
    sampler : Sampler

    Returns
    -------
    int or None
        None when the elimination exceeds its CPU budget, meets an entry the zero test
        cannot decide, or fails (the numeric rank then stands alone).
    """
    plant = sampler.plant
    sub = mat.subs(plant.nominal_substitutions())
    # exact binary values of the float coefficients: the elimination then cancels constants
    # exactly, where float arithmetic leaves a round-off constant that no test can tell from 0
    sub = sub.xreplace({c: sp.Rational(c) for c in sub.atoms(sp.Float)})

    def iszero(e):
        if e is None:
            return True
        verdict = is_identically_zero(e, sampler)
        if verdict is None:
            raise _Undecided  # never let sympy fall back to simplify()
        return verdict

    try:
        return int(run_bounded(lambda: sub.rank(iszerofunc=iszero, simplify=False)))
    except BudgetExceeded:
        return None
    except Exception:  # sympy's elimination can fail on exotic expressions; the numeric rank stands
        return None
