"""Lie derivatives and Lie brackets of a control-affine plant, and the one tidy step of every derivative.

The symbolic algebra of paper sec. 2: L_v phi = (d phi/dx) v, [v, w] = (dw/dx) v - (dv/dx) w,
ad_f^k g, and the size limits that keep sympy's work bounded on large plants.
"""

from __future__ import annotations

import sympy as sp

__all__ = ["lie_derivative", "lie_bracket", "brackets", "tidy_derivative", "expanded_size",
           "MAX_EXPANDED_SIZE", "MAX_SYMBOLIC_OPS", "MAX_BRACKET_OPS", "MAX_LIE_OPS"]

#: Symbolic rank, determinant and factorisation are attempted only on expressions this small
#: (sympy's elimination and factorisation grow too slowly beyond it; the numeric rank stands).
MAX_SYMBOLIC_OPS = 400
#: Iterated brackets stop growing past this size (they grow about tenfold per order on coupled
#: trigonometric plants); controllability and involutivity are then not determined by brackets.
MAX_BRACKET_OPS = 5000
#: Lie derivatives larger than this are refused: a controller compiled from them would be useless.
MAX_LIE_OPS = 50000
#: The largest expansion of products that :func:`tidy_derivative` performs (predicted nodes).
MAX_EXPANDED_SIZE = 4000


def lie_derivative(phi: sp.Expr, v: sp.Matrix, states) -> sp.Expr:
    """L_v phi = (d phi / d x) v.

    Parameters
    ----------
    phi : sympy.Expr
        A scalar function of the states.
    v : sympy.Matrix, shape (n, 1)
        A vector field.
    states : sequence of sympy.Symbol, length n

    Returns
    -------
    sympy.Expr
        Tidied by :func:`tidy_derivative`.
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
    """[g, ad_f g, ..., ad_f^(count-1) g], stopping early once one exceeds ``max_ops`` operations.

    Parameters
    ----------
    f, g : sympy.Matrix, shape (n, 1)
        The drift and one input's vector field.
    states : sequence of sympy.Symbol, length n
    count : int
    max_ops : int, optional

    Returns
    -------
    list of sympy.Matrix, each shape (n, 1), length at most ``count``
    """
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

    Parameters
    ----------
    expr : sympy.Expr
    cap : int

    Returns
    -------
    int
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
