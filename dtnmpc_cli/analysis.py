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
]

#: Above this relative degree DT-NMPC with small lambda is unstable (paper-notes sec. 5).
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


def tidy_derivative(expr: sp.Expr) -> sp.Expr:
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
    if expr.count_ops() < 400 and expanded_size(expr, MAX_EXPANDED_SIZE) <= MAX_EXPANDED_SIZE:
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
    a = np.where(np.abs(values) <= ZERO_TOLERANCE * scales, 0.0, values)
    if not np.any(a):
        return 0
    a = equilibrate(a)
    s = np.linalg.svd(a, compute_uv=False)
    return int(np.sum(s > s[0] * RANK_TOLERANCE))


def equilibrate(a: np.ndarray, sweeps: int = 30) -> np.ndarray:
    """``D_r a D_c`` with every nonzero row and column of largest magnitude 1 (Ruiz scaling).

    Each sweep divides every row and every column by the square root of its largest
    magnitude; the factors converge to 1 within a few sweeps. A diagonal scaling does not
    change the rank, and the result does not depend (up to rounding) on how the rows and
    columns were scaled before, so a rank decided on it does not depend on units. The
    factors are powers of two, so the scaling itself adds no rounding error.

    Parameters
    ----------
    a : numpy.ndarray, shape (m, k)

    Returns
    -------
    numpy.ndarray, shape (m, k)
    """
    a = np.array(a, dtype=float)
    for _ in range(sweeps):
        r = np.max(np.abs(a), axis=1)
        c = np.max(np.abs(a), axis=0)
        r_f = _power_of_two_root(r)
        c_f = _power_of_two_root(c)
        if np.all(r_f == 1.0) and np.all(c_f == 1.0):
            break
        a = a / r_f[:, None] / c_f[None, :]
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

    @property
    def relative_degree_defined(self) -> bool:
        """rho exists and the decoupling term is nonzero at x0."""
        return (self.relative_degree is not None and self.decoupling_at_x0 is not None
                and abs(self.decoupling_at_x0) > 0)

    @property
    def failure(self) -> str | None:
        """Why the plant cannot be controlled as asked (exit status 1), or None."""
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


def analyse(plant: SymbolicPlant) -> Analysis:
    """Analyse a plant: relative degree, brackets, controllability, involutivity.

    Parameters
    ----------
    plant : SymbolicPlant

    Returns
    -------
    Analysis
    """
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
        c_rank = numeric_rank(cmat, sampler)
        size = sp.count_ops(cmat)
        c_rank_sym = _symbolic_rank(cmat, sampler) if size <= MAX_SYMBOLIC_OPS else None
        if c_rank_sym is None:
            why = (f"its entries have {size} operations" if size > MAX_SYMBOLIC_OPS else
                   "sympy's elimination did not finish within its budget or could not decide an entry")
            notes.append(f"the symbolic rank of [g, ..., ad_f^{n - 1} g] was not computed ({why}); "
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
        relative_degree_undetermined=undetermined[0] if undetermined else "")
