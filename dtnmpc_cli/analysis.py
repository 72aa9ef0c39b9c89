"""Symbolic analysis of a control-affine plant (paper sec. 2).

Lie derivatives, relative degree, iterated Lie brackets, controllability and
involutivity, and the feedback-linearising transformation of eqs. (5), (23)-(25).

sympy decides zero-ness of trigonometric expressions unreliably, so every
"is this identically zero" and every rank is decided numerically at random
states (with the nominal parameters) and, for ranks, also computed
symbolically with that numeric zero test; disagreements are reported.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from .budget import STEP_CPU_SECONDS, BudgetExceeded, run_bounded
from .numeric import compile_exprs, compile_numpy, numpy_function
from .symbolic import SymbolicPlant

__all__ = [
    "Analysis", "analyse", "lie_derivative", "lie_bracket", "brackets",
    "relative_degree", "is_identically_zero", "numeric_rank", "tidy_derivative", "MAX_RELATIVE_DEGREE_STABLE",
    "expanded_size", "evaluate_with_scale", "equilibrate", "singular_conditions", "vector_relative_degree", "transmission_zeros", "controllability_ranks", "ranks_at"]

#: Above this relative degree DT-NMPC with small lambda is unstable (docs/paper-analysis.md sec. 3).
MAX_RELATIVE_DEGREE_STABLE = 4

_N_POINTS = 8
#: Symbolic rank, determinant and factorisation are attempted only on expressions this small
#: (sympy's elimination and factorisation grow too slowly beyond it; the numeric rank stands).
MAX_SYMBOLIC_OPS = 400
#: Iterated brackets stop growing past this size (they grow about tenfold per order on coupled
#: trigonometric plants); controllability and involutivity are then not determined by brackets.
MAX_BRACKET_OPS = 5000
#: Lie derivatives larger than this are refused: a controller compiled from them would be useless.
MAX_LIE_OPS = 50000


def lie_derivative(phi: sp.Expr, v: sp.Matrix, states) -> sp.Expr:
    """L_v phi = (d phi / d x) v.

    Parameters
    ----------
    phi : sympy.Expr
        A scalar function of the states.
    v : sympy.Matrix, shape (n, 1)
        A vector field.
    states : sequence of sympy.Symbol, length n
    """
    return tidy_derivative(sum((sp.diff(phi, s) * v[i] for i, s in enumerate(states)), sp.Integer(0)))


def lie_bracket(v: sp.Matrix, w: sp.Matrix, states) -> sp.Matrix:
    """[v, w] = (dw/dx) v - (dv/dx) w, so that ad_f g = [f, g] (Khalil's convention).

    Parameters
    ----------
    v, w : sympy.Matrix, shape (n, 1)
    states : sequence of sympy.Symbol, length n

    Returns
    -------
    sympy.Matrix, shape (n, 1)
    """
    x = sp.Matrix(states)
    return (w.jacobian(x) * v - v.jacobian(x) * w).applyfunc(tidy_derivative)


def brackets(f: sp.Matrix, g: sp.Matrix, states, count: int,
             max_ops: int | None = None) -> list[sp.Matrix]:
    """[g, ad_f g, ..., ad_f^(count-1) g], stopping early once one exceeds ``max_ops`` operations."""
    out = [g]
    for _ in range(count - 1):
        if max_ops is not None and sp.count_ops(out[-1]) > max_ops:
            break
        out.append(lie_bracket(f, out[-1], states))
    if max_ops is not None and len(out) > 1 and sp.count_ops(out[-1]) > max_ops:
        out.pop()  # too large to use
    return out


def tidy_derivative(expr: sp.Expr, expand: bool = True) -> sp.Expr:
    """The one tidy step of every derivative: drop distributions, expand small products.

    - ``d sign(x)/dx = 2 DiracDelta(x)`` and its derivatives are zero almost everywhere,
      so every DiracDelta (of any order) and every unevaluated derivative of ``sign``
      becomes 0; ``d|x|/dx = sign(x)`` is what sympy already gives for real arguments.
    - Products are multiplied out (``expand_mul``) only when the result stays small:
      its size is predicted from the expression tree first (a product of 24 binomials
      would have 2**24 terms), so this step is bounded by :data:`MAX_EXPANDED_SIZE`.

    Parameters
    ----------
    expr : sympy.Expr
    expand : bool
        False: drop the distributions only (what a compiled kernel may prefer, when the
        expanded form costs more operations).

    Returns
    -------
    sympy.Expr
    """
    expr = sp.sympify(expr)
    if expr.has(sp.DiracDelta):
        expr = expr.replace(sp.DiracDelta, lambda *args: sp.Integer(0))
    if expr.has(sp.Derivative):
        expr = expr.replace(lambda e: isinstance(e, sp.Derivative) and isinstance(e.expr, sp.sign),
                            lambda e: sp.Integer(0))
    if expand and expr.count_ops() < 400 and expanded_size(expr, MAX_EXPANDED_SIZE) <= MAX_EXPANDED_SIZE:
        return sp.expand_mul(expr)
    return expr


def expanded_size(expr: sp.Expr, cap: int) -> int:
    """Predicted number of nodes of ``sympy.expand_mul(expr)``, computed without expanding.

    A sum adds the sizes of its terms, a product multiplies the numbers of terms of
    its factors (each term of the result picks one term of every factor); powers and
    function calls are not distributed, but their insides are expanded too. Counting
    stops once ``cap`` is passed (the value returned is then above ``cap``).
    """
    memo: dict = {}
    stack = [(expr, False)]
    while stack:
        node, ready = stack.pop()
        if node in memo:
            continue
        if not ready:
            stack.append((node, True))
            stack.extend((a, False) for a in node.args if a not in memo)
            continue
        parts = [memo[a] for a in node.args]
        if isinstance(node, sp.Add):
            terms, size = sum(t for t, _ in parts), sum(z for _, z in parts)
        elif isinstance(node, sp.Mul):
            terms = 1
            for t, _ in parts:
                terms = min(terms * t, cap + 1)
            size = terms * sum(z / t for t, z in parts)
        else:
            terms, size = 1, 1 + sum(z for _, z in parts)
        memo[node] = (terms, min(size, cap + 1))
        if memo[node][1] > cap:
            return cap + 1
    return int(memo[expr][1])


#: The largest expansion of products that :func:`tidy_derivative` performs (predicted nodes).
MAX_EXPANDED_SIZE = 4000
#: Relative tolerance of the numeric zero test, against the rounding-error scale of each expression.
ZERO_TOLERANCE = 1e-10
#: At least this many sample states must evaluate to decide "identically zero" or a rank below full.
MIN_GOOD_POINTS = 3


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


class _Sampler:
    """Evaluates expressions at fixed pseudo-random states, nominal parameters.

    The first set of states is spread over [-1.7, 1.7]^n (plus one near x0); when an
    expression cannot be evaluated at enough of them (overflow, outside its domain, as
    ``sqrt(x - 5)``), a second set close to x0 is added.
    """

    def __init__(self, plant: SymbolicPlant):
        self.plant = plant
        rng = np.random.default_rng(20260613)
        n = plant.n
        pts = [rng.uniform(0.15, 1.7, n) for _ in range(_N_POINTS // 2)]
        pts += [rng.uniform(-1.7, 1.7, n) for _ in range(_N_POINTS - len(pts))]
        pts.append(plant.x0 + rng.uniform(0.05, 0.3, n))
        self.points = pts
        near = np.random.default_rng(20260614)
        scale = 0.1 * np.maximum(1.0, np.abs(plant.x0))
        self.near_points = [plant.x0 + scale * near.uniform(-1.0, 1.0, n) for _ in range(_N_POINTS)]
        self.args = list(plant.states) + list(plant.parameters)
        self.pvals = [float(v) for v in plant.parameter_values]

    def _evaluate(self, exprs, points) -> tuple[np.ndarray, np.ndarray]:
        env = {s: np.array([pt[i] for pt in points], dtype=float) for i, s in enumerate(self.plant.states)}
        env.update({s: np.full(len(points), v) for s, v in zip(self.plant.parameters, self.pvals)})
        return evaluate_with_scale(exprs, env, len(points))

    def values_and_scales(self, exprs: list[sp.Expr], need: int = MIN_GOOD_POINTS):
        """Values and rounding-error scales, each shape (points, len(exprs)), NaN where undefined.

        Rows where any expression fails are NaN. The near-x0 states are added when fewer
        than ``need`` rows evaluate.
        """
        vals, scales = self._evaluate(exprs, self.points)
        good = np.isfinite(vals).all(axis=1) & np.isfinite(scales).all(axis=1)
        if good.sum() < need:
            v2, s2 = self._evaluate(exprs, self.near_points)
            vals, scales = np.vstack([vals, v2]), np.vstack([scales, s2])
            good = np.isfinite(vals).all(axis=1) & np.isfinite(scales).all(axis=1)
        vals[~good] = np.nan
        scales[~good] = np.nan
        return vals, scales

    def values(self, exprs: list[sp.Expr]) -> np.ndarray:
        """Values, shape (points, len(exprs)); rows where evaluation fails are NaN."""
        return self.values_and_scales(exprs)[0]


def is_identically_zero(expr: sp.Expr, sampler: _Sampler) -> bool | None:
    """Whether ``expr`` vanishes for all states (numerically, at the sample states).

    Zero at a state means ``|value| <= ZERO_TOLERANCE * scale``, where the scale bounds
    the rounding error of evaluating the expression there (:func:`evaluate_with_scale`),
    so a small coefficient (``1e-11*u``) is not zero, while ``sin^2 + cos^2 - 1`` is.
    A term that vanishes only on a set (``cos(x1)``, ``x1*x4``) is not zero.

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


def numeric_rank(mat: sp.Matrix, sampler: _Sampler) -> int | None:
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
    mat : sympy.Matrix, shape (m, k)
    sampler : _Sampler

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
        best = max(best, _rank_at(row.reshape(mat.shape), srow.reshape(mat.shape)))
    if best < min(mat.shape) and good < MIN_GOOD_POINTS:
        return None
    return best


#: Singular values below this fraction of the largest (of the equilibrated matrix) count as zero.
RANK_TOLERANCE = 1e-9


def _rank_at(values: np.ndarray, scales: np.ndarray) -> int:
    """Rank of one sampled matrix, independent of a diagonal scaling of its rows and columns.

    Parameters
    ----------
    values, scales : numpy.ndarray, shape (m, k)
        The entries and the bound of their rounding error (:func:`evaluate_with_scale`).
    """
    return int(ranks_at(np.asarray(values)[None], np.asarray(scales)[None])[0])


def ranks_at(values: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """:func:`_rank_at` of a stack of sampled matrices, each decided on its own.

    Parameters
    ----------
    values, scales : numpy.ndarray, shape (N, m, k)

    Returns
    -------
    numpy.ndarray of int, shape (N,)
    """
    a = np.where(np.abs(values) <= ZERO_TOLERANCE * scales, 0.0, values)
    ranks = np.zeros(a.shape[0], dtype=int)
    nonzero = np.any(a, axis=(1, 2))
    if nonzero.any():
        s = np.linalg.svd(equilibrate(a[nonzero]), compute_uv=False)  # (k, min(m, k)), descending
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
    a : numpy.ndarray, shape (m, k), or (N, m, k) for N matrices scaled each on its own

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


def _symbolic_rank(mat: sp.Matrix, sampler: _Sampler) -> int | None:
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


def relative_degree(plant: SymbolicPlant, sampler: _Sampler | None = None,
                    undetermined: list | None = None):
    """The relative degree rho and the Lie derivatives that define it.

    Parameters
    ----------
    plant : SymbolicPlant
    sampler : _Sampler, optional
    undetermined : list, optional
        When given, receives the reason if the zero test could not decide some
        L_g L_f^k h (rho is then None: not determined, rather than a guess).

    Returns
    -------
    rho : int or None
        The smallest r with L_g L_f^(r-1) h not identically zero; None when
        L_g L_f^k h vanishes identically for all k < n.
    lf : list of sympy.Expr
        h, L_f h, ..., L_f^rho h (up to L_f^n h when rho is None).
    lg : list of sympy.Expr
        L_g h, L_g L_f h, ..., L_g L_f^(rho-1) h.
    """
    sampler = sampler or _Sampler(plant)
    lf = [plant.h]
    lg = []
    for k in range(plant.n):
        lg.append(lie_derivative(lf[k], plant.g, plant.states))
        lf.append(lie_derivative(lf[k], plant.f, plant.states))
        if sp.count_ops(lf[-1]) > MAX_LIE_OPS:
            from .errors import AnalysisError
            raise AnalysisError(f"L_f^{k + 1} h has more than {MAX_LIE_OPS} operations: the plant is too "
                                "large for symbolic analysis (simplify the model or choose another output)")
        verdict = is_identically_zero(lg[-1], sampler)
        if verdict is None:
            if undetermined is not None:
                undetermined.append(
                    f"L_g L_f^{k} h cannot be evaluated (it overflows or leaves its domain) at enough of "
                    f"the {len(sampler.points) + len(sampler.near_points)} sample states to decide whether "
                    "it vanishes identically")
            return None, lf, lg
        if not verdict:
            return k + 1, lf, lg
    return None, lf, lg


@dataclass(frozen=True, eq=False)
class Analysis:
    """What the analysis found. Expressions keep the parameter symbols.

    Attributes
    ----------
    relative_degree : int or None
    lie_derivatives : tuple of sympy.Expr
        h, L_f h, ..., L_f^rho h.
    lg_lie_derivatives : tuple of sympy.Expr
        L_g h, ..., L_g L_f^(rho-1) h.
    decoupling_term : sympy.Expr or None
        L_g L_f^(rho-1) h.
    decoupling_at_x0 : float or None
    singular_set : tuple of str
        Conditions on the states where the decoupling term (or the
        controllability determinant) vanishes.
    brackets : tuple of sympy.Matrix
        g, ad_f g, ..., ad_f^(n-1) g, each shape (n, 1).
    controllability_rank, controllability_rank_symbolic : int or None
        None when the brackets grew too large to form.
    controllability_determinant : sympy.Expr or None
    controllable, involutive, input_state_linearizable : bool or None
        None when not determined (brackets too large, relative degree below n).
    transformation : tuple of sympy.Expr or None
        z = T(x) = [h, L_f h, ..., L_f^(n-1) h] when rho = n.
    alpha, beta : sympy.Expr or None
        u = alpha(x) + beta(x) v, eq. (5), when rho is defined.
    warnings, notes : tuple of str

    The fields above that name one output (``relative_degree``, ``lie_derivatives``,
    ``lg_lie_derivatives``, ``decoupling_term``, ``decoupling_at_x0``, ``transformation``,
    ``alpha``, ``beta``) describe a plant of one input; for a plant of m >= 2 inputs they are
    None (or empty) and the per-output fields below hold the analysis:

    m : int
        Number of inputs (= outputs).
    relative_degrees : tuple of int, length m, or None
        The row degrees (rho_1 .. rho_m): rho_i is the first k + 1 with L_g L_f^k h_i not
        identically zero; None when some rho_i is not defined or not determined. They are
        the vector relative degree only where A(x) is nonsingular (see
        :attr:`vector_relative_degree`). ``(rho,)`` for one input.
    output_lie_derivatives : tuple of tuple of sympy.Expr, length m
        Entry i is h_i, L_f h_i, ..., L_f^rho_i h_i (up to L_f^n h_i when rho_i is not defined).
    decoupling_matrix : sympy.Matrix, shape (m, m), or None
        A(x), entry (i, j) = L_gj L_f^(rho_i - 1) h_i; for one input the 1 x 1 matrix of the
        decoupling term.
    decoupling_matrix_at_x0 : numpy.ndarray, shape (m, m), or None
        A(x0); None when it cannot be evaluated there.
    decoupling_determinant : sympy.Expr or None
        det A(x) (the decoupling term for one input); None when too large to form within the
        symbolic budget.
    decoupling_rank : int or None
        The generic (numeric) rank of A(x); below m means singular at every state.
    distribution_ranks : tuple of (int or None), length n (m >= 2 only; empty for one input)
        Generic ranks of G_i = span{ad_f^k g_j : k <= i, all j}, i = 0 .. n-1.
    distribution_constant_rank : tuple of (bool or None), length n (m >= 2 only)
        Whether G_i has the same rank at x0 and at states within 10 % of it.
    distribution_involutive : tuple of (bool or None), length n-1 (m >= 2 only)
        Whether G_0 .. G_(n-2) are involutive.
    zero_dynamics_dimension : int or None
        n - sum rho_i (0: no zero dynamics).
    zeros : tuple of complex or None
        The finite zeros of the linearisation at the reference equilibrium (m >= 2 only):
        the finite generalised eigenvalues of the Rosenbrock pencil [[A - s I, B], [C, 0]].
    minimum_phase : bool or None
        Whether every zero has a negative real part (True when there are no zero dynamics);
        None when not determined (see ``zero_dynamics_note``).
    zero_dynamics_equilibrium : tuple (x_star of shape (n,), u_star of shape (m,)) or None
        Where the zeros were computed.
    zero_dynamics_note : str
    """

    plant: SymbolicPlant
    relative_degree: int | None
    lie_derivatives: tuple
    lg_lie_derivatives: tuple
    decoupling_term: sp.Expr | None
    decoupling_at_x0: float | None
    singular_set: tuple[str, ...]
    brackets: tuple
    controllability_rank: int | None
    controllability_rank_symbolic: int | None
    controllability_determinant: sp.Expr | None
    controllable: bool | None
    involutive: bool | None
    input_state_linearizable: bool | None
    transformation: tuple | None
    alpha: sp.Expr | None
    beta: sp.Expr | None
    warnings: tuple[str, ...] = field(default=())
    notes: tuple[str, ...] = field(default=())
    #: Why the relative degree is not determined (empty when it is, or is known not to exist).
    relative_degree_undetermined: str = ""
    relative_degrees: tuple | None = None
    output_lie_derivatives: tuple = ()
    decoupling_matrix: sp.Matrix | None = None
    decoupling_matrix_at_x0: np.ndarray | None = None
    decoupling_determinant: sp.Expr | None = None
    decoupling_rank: int | None = None
    distribution_ranks: tuple = ()
    distribution_constant_rank: tuple = ()
    distribution_involutive: tuple = ()
    zero_dynamics_dimension: int | None = None
    zeros: tuple | None = None
    minimum_phase: bool | None = None
    zero_dynamics_equilibrium: tuple | None = None
    zero_dynamics_note: str = ""

    @property
    def m(self) -> int:
        """Number of inputs (= outputs)."""
        return self.plant.m

    @property
    def vector_relative_degree(self) -> tuple | None:
        """(rho_1 .. rho_m) when they are the vector relative degree at generic states, i.e. A(x)
        is not singular at every state; None otherwise (``(rho,)`` or None for one input)."""
        if self.relative_degrees is None or (self.decoupling_rank is not None and self.decoupling_rank < self.m):
            return None
        return self.relative_degrees

    @property
    def relative_degree_defined(self) -> bool:
        """rho exists and the decoupling term is nonzero at x0 (m >= 2: A(x0) is nonsingular)."""
        if self.plant.is_mimo:
            return self.relative_degrees is not None and self.decoupling_failure is None
        return (self.relative_degree is not None and self.decoupling_at_x0 is not None
                and abs(self.decoupling_at_x0) > 0)

    @property
    def decoupling_failure(self) -> str | None:
        """Why the decoupling matrix A(x) makes the vector relative degree undefined at x0, or None
        (m >= 2; for one input see :attr:`failure`)."""
        if self.relative_degrees is None:
            return None
        m = self.m
        if self.decoupling_rank is not None and self.decoupling_rank < m:
            return (f"the relative degree is not defined: the decoupling matrix A(x) is singular at every "
                    f"state (generic rank {self.decoupling_rank} < m = {m}), so no static feedback "
                    "decouples the outputs")
        if self.decoupling_matrix_at_x0 is None:
            return ("the relative degree is not determined at the initial state: the decoupling matrix "
                    "A(x) cannot be evaluated at x0 (it overflows or is undefined there)")
        if _matrix_rank_at_x0(self) < m:
            det = "" if self.decoupling_determinant is None else f" (det A = {self.decoupling_determinant})"
            return ("the relative degree is not defined at the initial state: the decoupling matrix A(x0) "
                    f"is singular{det}")
        return None

    @property
    def failure(self) -> str | None:
        """Why the plant cannot be controlled as asked (exit status 1), or None."""
        if self.plant.is_mimo:
            return _mimo_failure(self)
        if self.controllable is False:
            return (f"the plant is not controllable: rank [g, ad_f g, ..., ad_f^{self.plant.n - 1} g] "
                    f"= {self.controllability_rank} < n = {self.plant.n}")
        if self.relative_degree is None and self.relative_degree_undetermined:
            return f"the relative degree is not determined: {self.relative_degree_undetermined}"
        if self.relative_degree is None:
            return ("the relative degree is not defined: L_g L_f^k h vanishes identically for "
                    f"k = 0..{self.plant.n - 1}, so the input never reaches the output")
        if self.decoupling_at_x0 is None:
            return (f"the relative degree is not determined at the initial state: the decoupling term "
                    f"L_g L_f^{self.relative_degree - 1} h cannot be evaluated at x0 (it overflows or "
                    "is undefined there)")
        if not self.relative_degree_defined:
            return (f"the relative degree is not defined at the initial state: the decoupling term "
                    f"L_g L_f^{self.relative_degree - 1} h = {self.decoupling_term} vanishes at x0")
        return None


def _involutive(dist: list, plant: SymbolicPlant, sampler: _Sampler, notes: list) -> bool | None:
    """Whether span(dist) is involutive: every pairwise bracket stays in the span (generic rank).

    None when a bracket grows beyond MAX_BRACKET_OPS or a rank is not determined.
    """
    dmat = sp.Matrix.hstack(*dist)
    d_rank = numeric_rank(dmat, sampler)
    if d_rank is None:
        return None
    for i in range(len(dist)):
        for j in range(i + 1, len(dist)):
            br = lie_bracket(dist[i], dist[j], plant.states)
            if all(e == 0 for e in br):
                continue
            if sp.count_ops(br) > 4 * MAX_BRACKET_OPS:
                return None
            rank = numeric_rank(sp.Matrix.hstack(dmat, br), sampler)
            if rank is None:
                return None
            if rank > d_rank:
                notes.append(f"span{{g, ..., ad_f^{len(dist) - 1} g}} is not involutive: the bracket "
                             f"[ad_f^{i} g, ad_f^{j} g] leaves it")
                return False
    return True


def _singular_factors(expr: sp.Expr, plant: SymbolicPlant) -> list[sp.Expr]:
    """Non-constant factors of ``expr`` that can vanish (each once)."""
    states = set(plant.states)
    if not expr.free_symbols & states or sp.count_ops(expr) > MAX_SYMBOLIC_OPS:
        return []
    try:
        factors = run_bounded(_factors_of_numerator, expr)
    except BudgetExceeded:  # factorisation is best effort only: the whole expression stands
        factors = [(expr, 1)]
    except Exception:
        factors = [(expr, 1)]
    out: list[sp.Expr] = []
    subs = plant.nominal_substitutions()
    for fac, _mult in factors:
        free = fac.free_symbols & states
        if not free:
            continue
        if len(free) == 1 and not _can_vanish(fac, next(iter(free)), subs):
            continue
        if not any(_same_condition(fac, seen, states) for seen in out):
            out.append(fac)
    return out


def _same_condition(a: sp.Expr, b: sp.Expr, states) -> bool:
    """Whether ``a = 0`` and ``b = 0`` are one condition: equal up to a factor free of the states."""
    if a == b or a == -b:
        return True
    try:
        ratio = run_bounded(sp.cancel, a / b, cpu_seconds=0.2)
    except (BudgetExceeded, Exception):  # undecided: keep both (never merge two conditions wrongly)
        return False
    return not (ratio.free_symbols & states) and ratio != 0


#: The source named for a factor of the decoupling term when a second source shares it.
DECOUPLING_SOURCE = "decoupling term"
#: The source named for a factor of the controllability determinant.
CONTROLLABILITY_SOURCE = "controllability rank drops"


def singular_conditions(sources: list[tuple[str, sp.Expr]], plant: SymbolicPlant) -> list[str]:
    """Where the given expressions vanish, each distinct condition once with all its sources.

    Parameters
    ----------
    sources : list of (label, sympy.Expr)
        The decoupling term first (label :data:`DECOUPLING_SOURCE`), then any other
        expression whose zeros matter (the controllability determinant).
    plant : SymbolicPlant

    Returns
    -------
    list of str
        ``"FACTOR = 0"`` for a factor of the decoupling term alone, else
        ``"FACTOR = 0 (SOURCE; SOURCE)"`` naming every source it comes from, e.g.
        ``"i = 0 (decoupling term; controllability rank drops)"``.
    """
    states = set(plant.states)
    found: list[tuple[sp.Expr, list[str]]] = []
    for label, expr in sources:
        for fac in _singular_factors(expr, plant):
            for seen, labels in found:
                if _same_condition(fac, seen, states):
                    if label not in labels:
                        labels.append(label)
                    break
            else:
                found.append((fac, [label]))
    out = []
    for fac, labels in found:
        out.append(f"{fac} = 0" if labels == [DECOUPLING_SOURCE] else f"{fac} = 0 ({'; '.join(labels)})")
    return out


def _factors_of_numerator(expr: sp.Expr) -> list:
    num, _ = sp.fraction(sp.together(expr))
    return sp.factor_list(num)[1]


def _determinant(cmat: sp.Matrix) -> sp.Expr:
    det = cmat.det(method="berkowitz")
    return sp.factor(det) if sp.count_ops(det) <= MAX_SYMBOLIC_OPS else det


def _can_vanish(fac: sp.Expr, s: sp.Symbol, subs) -> bool:
    """Whether a one-state factor changes sign or touches zero on [-10, 10]."""
    try:
        fn = compile_numpy([s], fac.subs(subs))
        grid = np.linspace(-10.0, 10.0, 4001)
        with np.errstate(all="ignore"):
            v = np.asarray(fn(grid), dtype=float) * np.ones_like(grid)
    except Exception:
        return True
    v = v[np.isfinite(v)]
    if v.size == 0:
        return True
    scale = np.abs(v).max() or 1.0
    return bool(np.any(np.abs(v) <= 1e-9 * scale) or np.any(np.sign(v[1:]) != np.sign(v[:-1])))


def _value_at(expr: sp.Expr, plant: SymbolicPlant, x: np.ndarray) -> float | None:
    fn = compile_exprs(list(plant.states) + list(plant.parameters), [expr], "math", cse=False)
    try:
        value = float(fn(*x, *plant.parameter_values)[0])
    except (ValueError, ZeroDivisionError, OverflowError, TypeError):
        return None
    return value if np.isfinite(value) else None


def _zero_at(expr: sp.Expr, plant: SymbolicPlant, x: np.ndarray) -> bool:
    """Whether ``expr`` is zero at ``x`` up to its own rounding-error scale."""
    env = {s: np.array([float(v)]) for s, v in zip(plant.states, x)}
    env.update({s: np.array([float(v)]) for s, v in zip(plant.parameters, plant.parameter_values)})
    v, scale = evaluate_with_scale([expr], env, 1)
    return bool(np.isfinite(v[0, 0]) and abs(v[0, 0]) <= ZERO_TOLERANCE * scale[0, 0])


def controllability_ranks(cmat: sp.Matrix, sampler: _Sampler, label: str, notes: list, warnings: list,
                          unsure: list) -> tuple[int | None, int | None]:
    """The generic rank of a controllability matrix, numeric with sympy's symbolic cross-check.

    The numeric generic rank at the sampler's states is the verdict; sympy's elimination
    confirms it where its entries are small enough. When the elimination is skipped or
    gives up, a note says so and the numeric rank stands; when the numeric rank is not
    decided, the symbolic one is used (every entry's zero test was decided there); when
    the two disagree, neither is reported (a warning, and the reason in ``unsure``).

    Parameters
    ----------
    cmat : sympy.Matrix, shape (n, k)
    sampler : _Sampler
    label : str
        How the notes name the matrix, e.g. ``[g, ..., ad_f^3 g]``.
    notes, warnings, unsure : list of str
        Appended to.

    Returns
    -------
    (rank, symbolic_rank, size) : int or None, int or None, int
        ``size`` is the matrix's operation count (what decides whether sympy may work on it).
    """
    c_rank = numeric_rank(cmat, sampler)
    size = sp.count_ops(cmat)
    c_rank_sym = _symbolic_rank(cmat, sampler) if size <= MAX_SYMBOLIC_OPS else None
    if c_rank_sym is None:
        why = (f"its entries have {size} operations" if size > MAX_SYMBOLIC_OPS else
               "sympy's elimination did not finish within its budget or could not decide an entry")
        notes.append(f"the symbolic rank of {label} was not computed ({why}); "
                     f"the numeric generic rank at {len(sampler.points)} states is used")
    elif c_rank is None:
        c_rank = c_rank_sym  # every entry's zero test was decided during the elimination
    elif c_rank_sym != c_rank:
        # two methods disagree: neither rank is reported as the verdict
        warnings.append(f"sympy's symbolic rank of the controllability matrix ({c_rank_sym}) differs from "
                        f"the numeric generic rank ({c_rank}); the rank is not determined")
        unsure.append(f"the symbolic ({c_rank_sym}) and numeric ({c_rank}) ranks of the controllability "
                      "matrix disagree")
        c_rank = None
    return c_rank, c_rank_sym, size


def analyse(plant: SymbolicPlant) -> Analysis:
    """Analyse a plant: relative degree, brackets, controllability, involutivity.

    Parameters
    ----------
    plant : SymbolicPlant

    Returns
    -------
    Analysis
    """
    if plant.is_mimo:
        return _analyse_mimo(plant)
    sampler = _Sampler(plant)
    n = plant.n
    warnings: list[str] = []
    notes: list[str] = []

    undetermined: list[str] = []
    rho, lf, lg = relative_degree(plant, sampler, undetermined)
    decoupling = lg[-1] if rho is not None else None
    dec_x0 = None
    singular_sources: list[tuple[str, sp.Expr]] = []
    if decoupling is not None:
        lf = lf[:rho + 1]
        dec_x0 = _value_at(decoupling, plant, plant.x0)
        if dec_x0 is not None and _zero_at(decoupling, plant, plant.x0):
            dec_x0 = 0.0  # round-off of a term that vanishes at x0
        singular_sources.append((DECOUPLING_SOURCE, decoupling))

    brs = brackets(plant.f, plant.g, plant.states, n, max_ops=MAX_BRACKET_OPS)
    complete = len(brs) == n
    unsure: list[str] = []  # why controllability or involutivity is not determined
    if not complete:
        unsure.append(f"the iterated brackets grow beyond {MAX_BRACKET_OPS} operations by ad_f^{len(brs)} g")
    c_rank = c_rank_sym = det = None
    controllable = involutive = None
    if complete:
        cmat = sp.Matrix.hstack(*brs)
        c_rank, c_rank_sym, size = controllability_ranks(cmat, sampler, f"[g, ..., ad_f^{n - 1} g]", notes,
                                                         warnings, unsure)
        if c_rank is None and not unsure:
            unsure.append("the controllability matrix cannot be evaluated (it overflows or leaves its "
                          "domain) at enough sample states to trust a rank below n")
        if rho == n and dec_x0 and c_rank != n:
            # rho = n with L_g L_f^(n-1) h != 0 at x0 makes d h, d L_f h, ... independent and
            # [dL_f^i h . ad_f^j g] triangular with that term on its anti-diagonal, so the
            # bracket matrix has rank n at x0: a lower numeric rank would be round-off.
            if c_rank is not None:
                notes.append(f"the numeric rank of [g, ..., ad_f^{n - 1} g] ({c_rank}) is below n, but the "
                             "relative degree n with a nonzero decoupling term at x0 proves rank n there")
            c_rank = n
            unsure = [u for u in unsure if "controllability matrix" not in u]
        controllable = None if c_rank is None else c_rank == n
        if n <= 4 and size <= MAX_SYMBOLIC_OPS:
            try:
                det = run_bounded(_determinant, cmat)
            except BudgetExceeded:
                det = None
                notes.append("the controllability determinant was not computed: sympy needed more than "
                             f"the budget of {STEP_CPU_SECONDS:g} s of CPU time for it")
            except Exception:  # best effort: the determinant is shown when sympy manages it
                det = None
            if det is not None and controllable:
                singular_sources.append((CONTROLLABILITY_SOURCE, det))
        involutive = _involutive(brs[: n - 1], plant, sampler, notes) if n >= 3 else True
        if involutive is None:
            unsure.append(f"the involutivity test could not be completed (a bracket beyond {4 * MAX_BRACKET_OPS} "
                          "operations, or a rank that cannot be evaluated at enough sample states)")
    if controllable is None or involutive is None:
        reason = "; ".join(unsure) or "not determined"
        if rho == n and dec_x0:
            # a relative degree n at x0 implies both conditions near x0 (Isidori, Thm 4.2.3)
            controllable = True if controllable is None else controllable
            involutive = True
            notes.append(f"{reason}; controllability and involutivity near x0 follow from the relative "
                         "degree n there")
        else:
            notes.append(f"{reason}: controllability and involutivity were not determined")
    isl = None if controllable is None or involutive is None else (controllable and involutive)
    singular = singular_conditions(singular_sources, plant)

    transformation = alpha = beta = None
    if rho is not None:
        alpha = sp.Mul(-1, lf[rho]) / decoupling
        beta = 1 / decoupling
        if rho == n:
            transformation = tuple(lf[:n])
    if rho is not None and rho < n:
        notes.append(f"the relative degree {rho} is below the order {n}: internal (zero) dynamics of "
                     f"order {n - rho} remain, which the controllers do not act on; "
                     "check that they are stable")
        if isl:
            notes.append("the plant is input-state linearisable, but not with this output: "
                         "z = [h, L_f h, ...] is not a full change of coordinates")
    if rho is not None and rho > MAX_RELATIVE_DEGREE_STABLE:
        warnings.append(f"relative degree {rho} >= 5: with small lambda the DT-NMPC law drives the "
                        "truncated exponential sum_i Ty^i/i! e^(i) to zero, which is not Hurwitz for "
                        "degree >= 5, so the loop is unstable; expect divergence")
    if isl is False and controllable:
        notes.append("the plant is controllable but not input-state linearisable")
    return Analysis(
        plant=plant, relative_degree=rho, lie_derivatives=tuple(lf), lg_lie_derivatives=tuple(lg),
        decoupling_term=decoupling, decoupling_at_x0=dec_x0, singular_set=tuple(singular),
        brackets=tuple(brs), controllability_rank=c_rank, controllability_rank_symbolic=c_rank_sym,
        controllability_determinant=det, controllable=controllable, involutive=involutive,
        input_state_linearizable=isl, transformation=transformation, alpha=alpha, beta=beta,
        warnings=tuple(warnings), notes=tuple(notes),
        relative_degree_undetermined=undetermined[0] if undetermined else "",
        relative_degrees=None if rho is None else (rho,), output_lie_derivatives=(tuple(lf),),
        decoupling_matrix=None if decoupling is None else sp.Matrix([[decoupling]]),
        decoupling_matrix_at_x0=None if dec_x0 is None else np.array([[dec_x0]]),
        decoupling_determinant=decoupling,
        decoupling_rank=None if decoupling is None else 1,
        zero_dynamics_dimension=None if rho is None else n - rho)


# ---------------------------------------------------------------------------------------------
# Square plants of m >= 2 inputs and m outputs
# ---------------------------------------------------------------------------------------------

def _matrix_rank_at_x0(a: Analysis) -> int:
    """Rank of A(x0), whose entries below their rounding-error scale were already set to 0."""
    values = np.asarray(a.decoupling_matrix_at_x0, dtype=float)
    return _rank_at(values, np.zeros_like(values))


def _mimo_failure(a: Analysis) -> str | None:
    """:attr:`Analysis.failure` for m >= 2: not controllable, or no vector relative degree at x0."""
    p = a.plant
    if a.controllable is False:
        return (f"the plant is not controllable: rank [g_1 .. g_{p.m}, ad_f g_1, ..., ad_f^{p.n - 1} g_{p.m}] "
                f"= {a.controllability_rank} < n = {p.n}")
    if a.relative_degrees is None:
        if a.relative_degree_undetermined:
            return f"the relative degree is not determined: {a.relative_degree_undetermined}"
        missing = [p.output_names[i] for i, lf in enumerate(a.output_lie_derivatives)
                   if len(lf) > p.n]
        return (f"the relative degree is not defined: for output {', '.join(missing) or '?'} "
                f"L_gj L_f^k h vanishes identically for every input j and k = 0..{p.n - 1}, so no input "
                "reaches it")
    return a.decoupling_failure


def _values_at(exprs: list, plant: SymbolicPlant, x: np.ndarray):
    """Values and rounding-error scales of expressions at one state, each shape (len(exprs),)."""
    env = {s: np.array([float(v)]) for s, v in zip(plant.states, x)}
    env.update({s: np.array([float(v)]) for s, v in zip(plant.parameters, plant.parameter_values)})
    v, scale = evaluate_with_scale(exprs, env, 1)
    return v[0], _finite_scale(v[0], scale[0])


def _finite_scale(values: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Scales with NaN replaced by |value| where the value itself is finite.

    :func:`evaluate_with_scale` gives a NaN scale for ``x**2`` at x = 0 exactly (0 log 0);
    at x0, where states are often exactly 0, such an entry is still a valid number.
    """
    return np.where(np.isnan(scales) & np.isfinite(values), np.abs(values), scales)


def _matrix_at(mat: sp.Matrix, plant: SymbolicPlant, x: np.ndarray) -> np.ndarray | None:
    """A symbolic matrix at ``x``, entries zero up to their rounding-error scale set to 0; None
    when an entry cannot be evaluated there."""
    v, scale = _values_at(list(mat), plant, x)
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(scale))):
        return None
    v = np.where(np.abs(v) <= ZERO_TOLERANCE * scale, 0.0, v)
    return v.reshape(mat.shape)


def vector_relative_degree(plant: SymbolicPlant, sampler: _Sampler | None = None,
                           undetermined: list | None = None):
    """The vector relative degree (rho_1 .. rho_m) and the Lie derivatives that define it.

    rho_i is the smallest r such that some L_gj L_f^(r-1) h_i is not identically zero.

    Parameters
    ----------
    plant : SymbolicPlant
    sampler : _Sampler, optional
    undetermined : list, optional
        Receives the reason when a zero test could not decide (the result is then None).

    Returns
    -------
    rhos : tuple of int, length m, or None
        None when some rho_i is not defined (no input reaches output i within n
        derivatives) or not determined.
    lf : list of list of sympy.Expr, length m
        lf[i] = h_i, L_f h_i, ..., L_f^rho_i h_i (up to L_f^n h_i when rho_i is not defined).
    rows : list of (list of sympy.Expr or None), length m
        rows[i] = [L_g1 L_f^(rho_i-1) h_i, ..., L_gm L_f^(rho_i-1) h_i], row i of A(x).
    """
    sampler = sampler or _Sampler(plant)
    cols = [plant.g[:, j] for j in range(plant.m)]
    rhos: list = []
    lfs: list = []
    rows: list = []
    for i, h_i in enumerate(plant.outputs):
        lf = [h_i]
        rho = None
        row = None
        for k in range(plant.n):
            row_k = [lie_derivative(lf[k], col, plant.states) for col in cols]
            lf.append(lie_derivative(lf[k], plant.f, plant.states))
            if sp.count_ops(lf[-1]) > MAX_LIE_OPS:
                from .errors import AnalysisError
                raise AnalysisError(f"L_f^{k + 1} h_{i + 1} has more than {MAX_LIE_OPS} operations: the plant "
                                    "is too large for symbolic analysis (simplify the model or choose other "
                                    "outputs)")
            verdicts = [is_identically_zero(e, sampler) for e in row_k]
            if any(v is False for v in verdicts):
                rho, row = k + 1, row_k
                break
            if any(v is None for v in verdicts):
                if undetermined is not None:
                    undetermined.append(
                        f"L_gj L_f^{k} h_{i + 1} (output {plant.output_names[i]}) cannot be evaluated (it "
                        "overflows or leaves its domain) at enough sample states to decide whether it "
                        "vanishes identically")
                rho = "undetermined"
                break
        if rho is not None and rho != "undetermined":
            lf = lf[:rho + 1]
        rhos.append(rho)
        lfs.append(lf)
        rows.append(row)
    if any(r is None or r == "undetermined" for r in rhos):
        return None, lfs, rows
    return tuple(rhos), lfs, rows


def _constant_rank_near_x0(mat: sp.Matrix, sampler: _Sampler) -> tuple[int | None, bool | None]:
    """Rank of ``mat`` at x0 and whether it is the same at states within 10 % of x0."""
    plant = sampler.plant
    points = [plant.x0] + list(sampler.near_points)
    vals, scales = sampler._evaluate(list(mat), points)
    scales = _finite_scale(vals, scales)
    ranks = []
    for row, srow in zip(vals, scales):
        if np.all(np.isfinite(row)) and np.all(np.isfinite(srow)):
            ranks.append(_rank_at(row.reshape(mat.shape), srow.reshape(mat.shape)))
        else:
            ranks.append(None)
    at_x0 = ranks[0]
    near = [r for r in ranks[1:] if r is not None]
    if at_x0 is None or len(near) < MIN_GOOD_POINTS:
        return at_x0, None
    return at_x0, all(r == at_x0 for r in near)


def _distribution_checks(ad: list, plant: SymbolicPlant, sampler: _Sampler, notes: list):
    """Ranks, constant rank near x0 and involutivity of G_i = span{ad_f^k g_j : k <= i, all j}.

    Parameters
    ----------
    ad : list of list of sympy.Matrix
        ad[k][j] = ad_f^k g_j, k = 0 .. n-1.

    Returns
    -------
    ranks, constant, involutive : tuples of length n, n and n-1
    """
    n = plant.n
    ranks, constant, involutive = [], [], []
    cache: dict = {}
    budget = [MAX_INVOLUTIVITY_BRACKETS]
    for i in range(n):
        fields = [(k, j, ad[k][j]) for k in range(i + 1) for j in range(plant.m)]
        dmat = sp.Matrix.hstack(*[v for _, _, v in fields])
        rank = numeric_rank(dmat, sampler)
        ranks.append(rank)
        _, const = _constant_rank_near_x0(dmat, sampler)
        constant.append(const)
        if i == n - 1:
            break
        if rank is None:
            involutive.append(None)
            continue
        if rank == n:
            involutive.append(True)  # the whole tangent space is involutive
            continue
        verdict: bool | None = True
        for a in range(len(fields)):
            for b in range(a + 1, len(fields)):
                ka, ja, va = fields[a]
                kb, jb, vb = fields[b]
                key = (ka, ja, kb, jb)
                if key not in cache:
                    if budget[0] <= 0:
                        notes.append(f"the involutivity of G_{i} was not decided: more than "
                                     f"{MAX_INVOLUTIVITY_BRACKETS} brackets would be needed")
                        verdict = None
                        break
                    budget[0] -= 1
                    cache[key] = lie_bracket(va, vb, plant.states)
                br = cache[key]
                if all(e == 0 for e in br):
                    continue
                if sp.count_ops(br) > 4 * MAX_BRACKET_OPS:
                    verdict = None
                    break
                r2 = numeric_rank(sp.Matrix.hstack(dmat, br), sampler)
                if r2 is None:
                    verdict = None
                    break
                if r2 > rank:
                    notes.append(f"G_{i} = span{{ad_f^k g_j : k <= {i}}} is not involutive: the bracket "
                                 f"[{_ad_name(ka, ja)}, {_ad_name(kb, jb)}] leaves it")
                    verdict = False
                    break
            if verdict is not True:
                break
        involutive.append(verdict)
    return tuple(ranks), tuple(constant), tuple(involutive)


#: The most pairwise brackets the involutivity tests of G_0 .. G_(n-2) compute together.
MAX_INVOLUTIVITY_BRACKETS = 300


def _ad_name(k: int, j: int) -> str:
    g = f"g_{j + 1}"
    return g if k == 0 else (f"ad_f {g}" if k == 1 else f"ad_f^{k} {g}")


#: Eigenvalues of the Rosenbrock pencil with |beta| below this fraction of |alpha| are infinite.
INFINITE_ZERO_RATIO = 1e-9
#: A zero whose real part is within this fraction of the pencil's scale of 0 is not decided.
ZERO_BAND = 1e-9


def transmission_zeros(a_mat: np.ndarray, b_mat: np.ndarray, c_mat: np.ndarray) -> np.ndarray:
    """The finite zeros of a square linear system (A, B, C, D = 0).

    The finite generalised eigenvalues s of the Rosenbrock pencil
    [[A - s I, B], [C, 0]] (scipy's QZ algorithm); the infinite ones (beta = 0) are dropped.

    Parameters
    ----------
    a_mat : numpy.ndarray, shape (n, n)
    b_mat : numpy.ndarray, shape (n, m)
    c_mat : numpy.ndarray, shape (m, n)

    Returns
    -------
    numpy.ndarray of complex, shape (k,)
        Sorted by real part.
    """
    from scipy import linalg
    n, m = b_mat.shape
    big = np.block([[a_mat, b_mat], [c_mat, np.zeros((m, m))]])
    eye = np.zeros_like(big)
    eye[:n, :n] = np.eye(n)
    w = linalg.eigvals(big, eye, homogeneous_eigvals=True)
    alpha, beta = w[0], w[1]
    finite = np.abs(beta) > INFINITE_ZERO_RATIO * np.maximum(np.abs(alpha), 1e-300)
    zeros = alpha[finite] / beta[finite]
    return zeros[np.argsort(zeros.real, kind="stable")]


def _linearisation(plant: SymbolicPlant, x_star: np.ndarray, u_star: np.ndarray):
    """A = d(f + g u*)/dx, B = g, C = dh/dx at x* (nominal parameters)."""
    x = sp.Matrix(plant.states)
    u = sp.Matrix([sp.Dummy(f"u{j}", real=True) for j in range(plant.m)])
    field_ = plant.f + plant.g * u
    # tidied as every derivative: d sign/dx = DiracDelta is zero where defined (no printer knows it)
    jac_a = field_.jacobian(x).applyfunc(lambda e: tidy_derivative(e, expand=False))
    jac_c = sp.Matrix(list(plant.outputs)).jacobian(x).applyfunc(lambda e: tidy_derivative(e, expand=False))
    exprs = list(jac_a) + list(plant.g) + list(jac_c)
    fn = compile_exprs(list(plant.states) + list(u) + list(plant.parameters), exprs, "math", cse=False)
    vals = np.array(fn(*x_star, *u_star, *plant.parameter_values), dtype=float)
    n, m = plant.n, plant.m
    a_mat = vals[:n * n].reshape(n, n)
    b_mat = vals[n * n:n * n + n * m].reshape(n, m)
    c_mat = vals[n * n + n * m:].reshape(m, n)
    return a_mat, b_mat, c_mat


def _zero_dynamics(plant: SymbolicPlant, rhos: tuple, decoupling: sp.Matrix):
    """Dimension, zeros, minimum phase, equilibrium and note of the zero dynamics."""
    from .equilibrium import find_equilibrium
    from .symbolic import TIME
    dim = plant.n - sum(rhos)
    if dim == 0:
        return dim, (), True, None, "sum rho_i = n: no zero dynamics"
    subs = plant.nominal_substitutions()
    try:
        w = [float(r.subs(subs).subs(TIME, 0)) for r in plant.references]
    except (TypeError, ValueError):
        return dim, None, None, None, "not determined: the reference at t = 0 is not a finite number"
    where = "" if plant.reference_is_constant else " (of the reference at t = 0: it varies in time)"
    if not all(np.isfinite(w)):
        return dim, None, None, None, "not determined: the reference at t = 0 is not a finite number"
    eq = find_equilibrium(plant, w)
    if eq is None:
        return dim, None, None, None, ("not determined: no equilibrium f(x*) + g(x*) u* = 0 with h(x*) = w "
                                       "was found")
    x_star, u_star = eq
    u_star = np.atleast_1d(np.asarray(u_star, dtype=float))
    a_star = _matrix_at(decoupling, plant, x_star)
    if a_star is None or _rank_at(a_star, np.zeros_like(a_star)) < plant.m:
        return dim, None, None, (x_star, u_star), ("not determined: the decoupling matrix is singular (or "
                                                   "not finite) at the reference equilibrium")
    try:
        a_mat, b_mat, c_mat = _linearisation(plant, x_star, u_star)
    except (ValueError, ZeroDivisionError, OverflowError, TypeError):
        return dim, None, None, (x_star, u_star), "not determined: the model cannot be linearised there"
    if not (np.all(np.isfinite(a_mat)) and np.all(np.isfinite(b_mat)) and np.all(np.isfinite(c_mat))):
        return dim, None, None, (x_star, u_star), "not determined: the linearisation is not finite there"
    zeros = transmission_zeros(a_mat, b_mat, c_mat)
    xs = ", ".join(f"{v:.6g}" for v in x_star)
    at = f"the linearisation at the reference equilibrium x* = [{xs}]{where}"
    if len(zeros) != dim:
        return dim, tuple(complex(z) for z in zeros), None, (x_star, u_star), (
            f"not determined: {at} has {len(zeros)} finite zeros, not n - sum rho_i = {dim} (the zero "
            "dynamics are not decided by linearisation)")
    scale = max(1.0, float(np.max(np.abs(np.block([[a_mat, b_mat], [c_mat, np.zeros((plant.m, plant.m))]])))),
                float(np.max(np.abs(zeros))) if len(zeros) else 0.0)
    undecided = [z for z in zeros if abs(z.real) <= ZERO_BAND * scale]
    zs = ", ".join(_fmt_zero(z) for z in zeros)
    if undecided:
        return dim, tuple(complex(z) for z in zeros), None, (x_star, u_star), (
            f"not decided by linearisation: a zero of {at} lies on the imaginary axis (zeros {zs})")
    stable = bool(np.all(zeros.real < 0))
    verdict = "stable (minimum phase)" if stable else "unstable (non-minimum phase)"
    return dim, tuple(complex(z) for z in zeros), stable, (x_star, u_star), (
        f"{verdict}: the zeros of {at} are {zs}")


def _fmt_zero(z: complex) -> str:
    if abs(z.imag) <= 1e-12 * max(1.0, abs(z)):
        return f"{z.real:.6g}"
    return f"{z.real:.6g}{'+' if z.imag >= 0 else '-'}{abs(z.imag):.6g}j"


def _analyse_mimo(plant: SymbolicPlant) -> Analysis:
    """:func:`analyse` for a square plant of m >= 2 inputs and outputs (see :class:`Analysis`)."""
    sampler = _Sampler(plant)
    n, m = plant.n, plant.m
    warnings: list[str] = []
    notes: list[str] = []
    undetermined: list[str] = []
    rhos, lfs, rows = vector_relative_degree(plant, sampler, undetermined)

    decoupling = dec_x0 = det = dec_rank = None
    singular: list[str] = []
    if rhos is not None:
        decoupling = sp.Matrix(rows)
        dec_rank = numeric_rank(decoupling, sampler)
        dec_x0 = _matrix_at(decoupling, plant, plant.x0)
        if sp.count_ops(decoupling) <= MAX_SYMBOLIC_OPS:
            try:
                det = run_bounded(_determinant, decoupling)
            except BudgetExceeded:
                notes.append("det A(x) was not computed: sympy needed more than the budget of "
                             f"{STEP_CPU_SECONDS:g} s of CPU time for it")
            except Exception:  # best effort, as the controllability determinant
                det = None
        else:
            notes.append(f"det A(x) was not computed: the decoupling matrix has more than {MAX_SYMBOLIC_OPS} "
                         "operations (the rank of A(x0) decides the relative degree at x0)")
        if det is not None and dec_rank == m:
            singular = singular_conditions([(DECOUPLING_SOURCE, det)], plant)
        for i, rho in enumerate(rhos):
            if rho > MAX_RELATIVE_DEGREE_STABLE:
                warnings.append(f"output {plant.output_names[i]}: relative degree {rho} >= 5: with small lambda "
                                "the DT-NMPC law drives the truncated exponential sum_i Ty^i/i! e^(i) to zero, "
                                "which is not Hurwitz for degree >= 5, so the loop is unstable; expect divergence")

    # controllability and the distributions G_i
    ad_cols = [brackets(plant.f, plant.g[:, j], plant.states, n, max_ops=MAX_BRACKET_OPS) for j in range(m)]
    complete = all(len(c) == n for c in ad_cols)
    ad = [[ad_cols[j][k] for j in range(m)] for k in range(min(len(c) for c in ad_cols))]
    flat = [v for level in ad for v in level]
    unsure: list[str] = []
    c_rank = c_rank_sym = None
    controllable = involutive = None
    ranks: tuple = ()
    constant: tuple = ()
    invol: tuple = ()
    full_at_x0 = (rhos is not None and sum(rhos) == n and dec_x0 is not None
                  and _rank_at(dec_x0, np.zeros_like(dec_x0)) == m)
    if complete:
        cmat = sp.Matrix.hstack(*flat)
        c_rank, c_rank_sym, _ = controllability_ranks(cmat, sampler, f"[g_1 .. g_{m}, ..., ad_f^{n - 1} g_{m}]",
                                                      notes, warnings, unsure)
        if c_rank is None and not unsure:
            unsure.append("the controllability matrix cannot be evaluated at enough sample states to trust a "
                          "rank below n")
        if full_at_x0 and c_rank != n:
            # sum rho_i = n with A(x0) nonsingular: the differentials of the h_i and their Lie
            # derivatives are independent at x0 (Isidori, Prop. 5.1.2), so the brackets span R^n there
            if c_rank is not None:
                notes.append(f"the numeric rank of the controllability matrix ({c_rank}) is below n, but the "
                             "vector relative degree with sum rho_i = n and A(x0) nonsingular proves rank n")
            c_rank = n
            unsure = [u for u in unsure if "controllability matrix" not in u]
        controllable = None if c_rank is None else c_rank == n
        ranks, constant, invol = _distribution_checks(ad, plant, sampler, notes)
        for i, c in enumerate(constant[:-1] if len(constant) else ()):
            if c is False:
                notes.append(f"G_{i} does not have constant rank near x0 (its rank at x0 differs from nearby "
                             "states)")
        if any(v is None for v in invol):
            unsure.append("the involutivity test could not be completed (a bracket too large, or a rank that "
                          "cannot be evaluated at enough sample states)")
            involutive = None
        else:
            involutive = all(invol)
    else:
        unsure.append(f"the iterated brackets grow beyond {MAX_BRACKET_OPS} operations by ad_f^{len(ad)}")
    if controllable is None or involutive is None:
        reason = "; ".join(unsure) or "not determined"
        if full_at_x0:
            controllable = True if controllable is None else controllable
            involutive = True
            notes.append(f"{reason}; controllability and involutivity near x0 follow from the vector relative "
                         "degree with sum rho_i = n there")
        else:
            notes.append(f"{reason}: controllability and involutivity were not determined")
    isl = None
    if controllable is not None and involutive is not None:
        const_ok = all(c is True for c in constant[:-1]) if constant else None
        if full_at_x0:
            const_ok = True  # the linearising coordinates exist near x0
        isl = controllable and involutive and const_ok if const_ok is not None else (
            False if not (controllable and involutive) else None)

    # zero dynamics
    zdim = zeros = mphase = zeq = None
    znote = ""
    analysis_defined = (rhos is not None and dec_rank == m and dec_x0 is not None
                        and _rank_at(dec_x0, np.zeros_like(dec_x0)) == m)
    if analysis_defined:
        zdim, zeros, mphase, zeq, znote = _zero_dynamics(plant, rhos, decoupling)
        if zdim:
            notes.append(f"the relative degrees sum to {sum(rhos)} < n = {n}: zero dynamics of dimension {zdim} "
                         f"remain, which input-output linearising laws do not act on; they are {znote}")
            if mphase is False:
                warnings.append(f"the zero dynamics are unstable (non-minimum phase): {znote.split(': ', 1)[-1]}; "
                                "a law that linearises the outputs (FLC, DT-NMPC) makes them unstable")
        if isl and zdim:
            notes.append("the plant is input-state linearisable, but not with these outputs")
    elif rhos is not None and dec_rank is not None and dec_rank < m:
        znote = ("not defined: the decoupling matrix A(x) is singular at every state, so there is no "
                 "vector relative degree")
    elif rhos is not None:
        zdim = n - sum(rhos) if sum(rhos) <= n else None
        znote = ("not determined: the decoupling matrix is singular at x0, so the zero dynamics are "
                 "not defined there") if zdim else ""
    if isl is False and controllable:
        notes.append("the plant is controllable but not input-state linearisable")
    return Analysis(
        plant=plant, relative_degree=None, lie_derivatives=(), lg_lie_derivatives=(),
        decoupling_term=None, decoupling_at_x0=None, singular_set=tuple(singular),
        brackets=tuple(flat), controllability_rank=c_rank, controllability_rank_symbolic=c_rank_sym,
        controllability_determinant=None, controllable=controllable, involutive=involutive,
        input_state_linearizable=isl, transformation=None, alpha=None, beta=None,
        warnings=tuple(warnings), notes=tuple(notes),
        relative_degree_undetermined=undetermined[0] if undetermined else "",
        relative_degrees=rhos, output_lie_derivatives=tuple(tuple(lf) for lf in lfs),
        decoupling_matrix=decoupling, decoupling_matrix_at_x0=dec_x0, decoupling_determinant=det,
        decoupling_rank=dec_rank, distribution_ranks=ranks, distribution_constant_rank=constant,
        distribution_involutive=invol, zero_dynamics_dimension=zdim, zeros=zeros, minimum_phase=mphase,
        zero_dynamics_equilibrium=zeq, zero_dynamics_note=znote)
