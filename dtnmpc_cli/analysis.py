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
    """Drop DiracDelta terms (the derivative of sign, zero almost everywhere) and expand products."""
    # d/dx sign(x) = 2 DiracDelta(x); treat the derivative of sign as zero (almost everywhere)
    if expr.has(sp.DiracDelta):
        expr = expr.replace(sp.DiracDelta, lambda *args: sp.Integer(0))
    return sp.expand_mul(expr) if expr.count_ops() < 400 else expr


class _Sampler:
    """Evaluates expressions at fixed pseudo-random states, nominal parameters."""

    def __init__(self, plant: SymbolicPlant):
        self.plant = plant
        rng = np.random.default_rng(20260613)
        n = plant.n
        pts = [rng.uniform(0.15, 1.7, n) for _ in range(_N_POINTS // 2)]
        pts += [rng.uniform(-1.7, 1.7, n) for _ in range(_N_POINTS - len(pts))]
        pts.append(plant.x0 + rng.uniform(0.05, 0.3, n))
        self.points = pts
        self.args = list(plant.states) + list(plant.parameters)
        self.pvals = [float(v) for v in plant.parameter_values]

    def values(self, exprs: list[sp.Expr]) -> np.ndarray:
        """Values, shape (len(points), len(exprs)); rows where evaluation fails are NaN."""
        fn = sp.lambdify(self.args, list(exprs), modules="math", dummify=True)
        out = np.full((len(self.points), len(exprs)), np.nan)
        for i, pt in enumerate(self.points):
            try:
                vals = fn(*pt, *self.pvals)
                out[i] = [float(v) for v in vals]
            except (ValueError, ZeroDivisionError, OverflowError, TypeError):
                pass
        out[~np.isfinite(out).all(axis=1)] = np.nan
        return out


def is_identically_zero(expr: sp.Expr, sampler: _Sampler) -> bool:
    """Whether ``expr`` vanishes for all states (numerically, at random states).

    A term that vanishes only on a set (``cos(x1)``, ``x1*x4``) is not zero.
    """
    expr = sp.sympify(expr)
    if expr == 0:
        return True
    if not expr.free_symbols:
        return False
    terms = list(sp.Add.make_args(expr))
    vals = sampler.values([expr] + terms)
    good = vals[np.isfinite(vals[:, 0])]
    if len(good) < 3:
        return sp.simplify(expr) == 0
    scale = 1.0 + np.abs(good[:, 1:]).max()
    return bool(np.all(np.abs(good[:, 0]) <= 1e-10 * scale))


def numeric_rank(mat: sp.Matrix, sampler: _Sampler) -> int:
    """Generic rank of a symbolic matrix: the largest rank at the sample states."""
    vals = sampler.values(list(mat))
    best = 0
    for row in vals:
        if not np.all(np.isfinite(row)):
            continue
        a = row.reshape(mat.shape)
        s = np.linalg.svd(a, compute_uv=False)
        if s.size == 0 or s[0] == 0:
            continue
        best = max(best, int(np.sum(s > s[0] * 1e-9)))
    return best


def _symbolic_rank(mat: sp.Matrix, sampler: _Sampler) -> int | None:
    plant = sampler.plant
    sub = mat.subs(plant.nominal_substitutions())
    try:
        return int(sub.rank(iszerofunc=lambda e: is_identically_zero(e, sampler) if e is not None else True))
    except Exception:  # sympy's elimination can fail on exotic expressions; the numeric rank stands
        return None


def relative_degree(plant: SymbolicPlant, sampler: _Sampler | None = None):
    """The relative degree rho and the Lie derivatives that define it.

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
        if not is_identically_zero(lg[-1], sampler):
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
        if self.relative_degree is None:
            return ("the relative degree is not defined: L_g L_f^k h vanishes identically for "
                    f"k = 0..{self.plant.n - 1}, so the input never reaches the output")
        if not self.relative_degree_defined:
            return (f"the relative degree is not defined at the initial state: the decoupling term "
                    f"L_g L_f^{self.relative_degree - 1} h = {self.decoupling_term} vanishes at x0")
        return None


def _involutive(dist: list, plant: SymbolicPlant, sampler: _Sampler, notes: list) -> bool | None:
    """Whether span(dist) is involutive: every pairwise bracket stays in the span (generic rank).

    None when a bracket grows beyond MAX_BRACKET_OPS.
    """
    dmat = sp.Matrix.hstack(*dist)
    d_rank = numeric_rank(dmat, sampler)
    for i in range(len(dist)):
        for j in range(i + 1, len(dist)):
            br = lie_bracket(dist[i], dist[j], plant.states)
            if all(e == 0 for e in br):
                continue
            if sp.count_ops(br) > 4 * MAX_BRACKET_OPS:
                return None
            if numeric_rank(sp.Matrix.hstack(dmat, br), sampler) > d_rank:
                notes.append(f"span{{g, ..., ad_f^{len(dist) - 1} g}} is not involutive: the bracket "
                             f"[ad_f^{i} g, ad_f^{j} g] leaves it")
                return False
    return True


def _singular_conditions(expr: sp.Expr, plant: SymbolicPlant, label: str) -> list[str]:
    """Non-constant factors of ``expr`` that can vanish, as readable conditions."""
    states = set(plant.states)
    if not expr.free_symbols & states or sp.count_ops(expr) > MAX_SYMBOLIC_OPS:
        return []
    try:
        num, _ = sp.fraction(sp.together(expr))
        _, factors = sp.factor_list(num)
    except Exception:  # factorisation is best effort only
        factors = [(expr, 1)]
    out = []
    subs = plant.nominal_substitutions()
    for fac, _mult in factors:
        free = fac.free_symbols & states
        if not free:
            continue
        if len(free) == 1 and not _can_vanish(fac, next(iter(free)), subs):
            continue
        cond = f"{fac} = 0"
        if label:
            cond = f"{cond} ({label})"
        if cond not in out:
            out.append(cond)
    return out


def _can_vanish(fac: sp.Expr, s: sp.Symbol, subs) -> bool:
    """Whether a one-state factor changes sign or touches zero on [-10, 10]."""
    try:
        fn = sp.lambdify([s], fac.subs(subs), modules="numpy")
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
    fn = sp.lambdify(list(plant.states) + list(plant.parameters), expr, modules="math", dummify=True)
    try:
        return float(fn(*x, *plant.parameter_values))
    except (ValueError, ZeroDivisionError, OverflowError, TypeError):
        return None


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

    rho, lf, lg = relative_degree(plant, sampler)
    decoupling = lg[-1] if rho is not None else None
    dec_x0 = None
    singular: list[str] = []
    if decoupling is not None:
        lf = lf[:rho + 1]
        dec_x0 = _value_at(decoupling, plant, plant.x0)
        typical = np.nanmax(np.abs(sampler.values([decoupling])), initial=0.0)
        if dec_x0 is not None and abs(dec_x0) <= 1e-12 * max(1.0, typical):
            dec_x0 = 0.0  # round-off of a term that vanishes at x0
        singular += _singular_conditions(decoupling, plant, "")

    brs = brackets(plant.f, plant.g, plant.states, n, max_ops=MAX_BRACKET_OPS)
    complete = len(brs) == n
    c_rank = c_rank_sym = det = None
    controllable = involutive = None
    if complete:
        cmat = sp.Matrix.hstack(*brs)
        c_rank = numeric_rank(cmat, sampler)
        size = sp.count_ops(cmat)
        c_rank_sym = _symbolic_rank(cmat, sampler) if size <= MAX_SYMBOLIC_OPS else None
        if c_rank_sym is None:
            notes.append(f"the symbolic rank of [g, ..., ad_f^{n - 1} g] was not computed (its entries have "
                         f"{size} operations); the numeric generic rank at {len(sampler.points)} states is used")
        elif c_rank_sym != c_rank:
            warnings.append(f"sympy's symbolic rank of the controllability matrix ({c_rank_sym}) differs from "
                            f"the numeric generic rank ({c_rank}); the numeric rank is used")
        controllable = c_rank == n
        if n <= 4 and size <= MAX_SYMBOLIC_OPS:
            try:
                det = cmat.det(method="berkowitz")
                det = sp.factor(det) if sp.count_ops(det) <= MAX_SYMBOLIC_OPS else det
            except Exception:  # best effort: the determinant is shown when sympy manages it
                det = None
            if det is not None and controllable:
                singular += _singular_conditions(det, plant, "controllability rank drops")
        involutive = _involutive(brs[: n - 1], plant, sampler, notes) if n >= 3 else True
    if not complete or involutive is None:
        if rho == n and dec_x0:
            # a relative degree n at x0 implies both conditions near x0 (Isidori, Thm 4.2.3)
            controllable = True if controllable is None else controllable
            involutive = True
            notes.append(f"the iterated brackets grow beyond {MAX_BRACKET_OPS} operations by ad_f^{len(brs)} g; "
                         "controllability and involutivity near x0 follow from the relative degree n there")
        else:
            notes.append(f"the iterated brackets grow beyond {MAX_BRACKET_OPS} operations by ad_f^{len(brs)} g: "
                         "controllability and involutivity were not determined")
    isl = None if controllable is None or involutive is None else (controllable and involutive)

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
        warnings=tuple(warnings), notes=tuple(notes))
