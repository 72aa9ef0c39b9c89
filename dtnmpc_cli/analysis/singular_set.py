"""Where the laws cannot be computed: the states where a determinant of the analysis vanishes.

The decoupling determinant det A(x) (for one input, the decoupling term L_g L_f^(rho-1) h) and,
when it is square, the controllability determinant det[g, ..., ad_f^(n-1) g] are factored; each
factor that can vanish is one condition ``FACTOR = 0``, listed once with every source it comes from.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from ..budget import BudgetExceeded, run_bounded
from ..numeric import compile_numpy
from ..symbolic import SymbolicPlant
from .lie import MAX_SYMBOLIC_OPS

__all__ = ["singular_conditions", "symbolic_determinant", "DECOUPLING_SOURCE", "CONTROLLABILITY_SOURCE"]

#: The source named for a factor of the decoupling term when a second source shares it.
DECOUPLING_SOURCE = "decoupling term"
#: The source named for a factor of the controllability determinant.
CONTROLLABILITY_SOURCE = "controllability rank drops"


def symbolic_determinant(mat: sp.Matrix) -> sp.Expr:
    """det(mat) by Berkowitz's division-free method, factored when small enough.

    Parameters
    ----------
    mat : sympy.Matrix, shape (k, k)

    Returns
    -------
    sympy.Expr
        Factored when it has at most :data:`~dtnmpc_cli.analysis.lie.MAX_SYMBOLIC_OPS` operations,
        with sin(a)^2 + cos(a)^2 = 1 applied where both appear and it makes the result shorter
        (a planar VTOL's det A is -eps, not -eps*(sin(th)**2 + cos(th)**2)).
    """
    det = mat.det(method="berkowitz")
    if sp.count_ops(det) > MAX_SYMBOLIC_OPS:
        return det
    det = sp.factor(det)
    return _pythagoras(det)


def _pythagoras(expr: sp.Expr) -> sp.Expr:
    """``expr`` with sin(a)^2 = 1 - cos(a)^2 for each a whose sin^2 and cos^2 both appear, refactored,
    when that is shorter; else ``expr`` as it is."""
    squares = [p for p in expr.atoms(sp.Pow) if p.exp == 2 and isinstance(p.base, (sp.sin, sp.cos))]
    both = ({p.base.args[0] for p in squares if isinstance(p.base, sp.sin)}
            & {p.base.args[0] for p in squares if isinstance(p.base, sp.cos)})
    if not both:
        return expr
    new = expr.subs({sp.sin(a) ** 2: 1 - sp.cos(a) ** 2 for a in both})
    new = sp.factor(new)
    return new if sp.count_ops(new) < sp.count_ops(expr) else expr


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


def _factors_of_numerator(expr: sp.Expr) -> list:
    num, _ = sp.fraction(sp.together(expr))
    return sp.factor_list(num)[1]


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
