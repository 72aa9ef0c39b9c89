"""The one place that turns sympy expressions into fast numeric callables.

Expressions are compiled once, with common-subexpression elimination, by
``sympy.lambdify``: to scalar ``math`` code for the single-run simulator and
to ``numpy`` code for the batch simulator. The argument order is fixed by the
caller and documented where each function is built. sympy never runs inside a
simulation loop.
"""

from __future__ import annotations

from typing import Callable, Sequence

import sympy as sp

__all__ = ["compile_exprs"]


def compile_exprs(args: Sequence[sp.Symbol], exprs: Sequence[sp.Expr],
                  module: str = "math", *,
                  definitions: Sequence[tuple[sp.Symbol, sp.Expr]] = ()) -> Callable:
    """Compile expressions to one function returning a list of values.

    Parameters
    ----------
    args : sequence of sympy.Symbol
        The positional arguments, in order.
    exprs : sequence of sympy.Expr
        The outputs.
    module : {"math", "numpy"}
        ``math`` for float arguments, ``numpy`` for array arguments
        (constant outputs then come back as Python numbers; broadcast them).
    definitions : sequence of (sympy.Symbol, sympy.Expr), optional
        Intermediate values computed in order before the outputs, which may use
        them (and earlier ones) as symbols. This builds a function in stages
        without ever substituting the stages into one expression, which sympy
        would re-evaluate (and may then simplify without end). The definitions
        are themselves common-subexpression eliminated.

    Returns
    -------
    callable
        ``fn(*args) -> list`` of ``len(exprs)`` values.
    """
    if module not in ("math", "numpy"):
        raise ValueError(f"module must be 'math' or 'numpy', not {module!r}")
    exprs = [sp.sympify(e) for e in exprs]
    # Positional argument names instead of lambdify's Dummy symbols: Dummies sort by their
    # creation counter, which depends on what the process did before, and that order decides
    # the order of terms in the generated sums and products, hence the last digits of the
    # results (a worker process computed different numbers than the parent). Names that
    # cannot occur in a plant file (they start with an underscore) keep the code identical
    # in every process.
    positional = [sp.Symbol(f"_arg{i}") for i in range(len(args))]
    rename = dict(zip(args, positional))
    renamed = [e.xreplace(rename) for e in exprs]
    if not definitions:
        return sp.lambdify(positional, renamed, modules=module, cse=True, dummify=False)
    names = [s for s, _ in definitions]
    bodies = [sp.sympify(e).xreplace(rename) for _, e in definitions]

    def staged_cse(outputs):
        # the definitions' own common subexpressions, then the definitions, then the outputs'
        fresh = sp.numbered_symbols("cse", cls=sp.Dummy)  # never a user's name
        repl, reduced = sp.cse(bodies, symbols=fresh, list=True)
        stages = list(repl) + list(zip(names, reduced))
        repl2, out = sp.cse(outputs, symbols=fresh, list=False)
        return stages + list(repl2), out

    return sp.lambdify(positional, renamed, modules=module, cse=staged_cse, dummify=False)
