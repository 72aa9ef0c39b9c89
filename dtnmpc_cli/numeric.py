"""The one place that turns sympy expressions into fast numeric callables.

Expressions are compiled once, with common-subexpression elimination, by
``sympy.lambdify``: to scalar ``math`` code for the single-run simulator and
to ``numpy`` code for the batch simulator. The argument order is fixed by the
caller and documented where each function is built. sympy never runs inside a
simulation loop.

Python's compiler recurses once per operator of a flat sum or product, so
``a0 + a1 + ... + a4095`` printed on one line fails with a RecursionError.
Before printing, every sum or product of more than :data:`MAX_ARGS_PER_LINE`
terms is therefore split into partial sums assigned on lines of their own, so
the generated code never nests deeper than that.
"""

from __future__ import annotations

from typing import Callable, Sequence

import sympy as sp

__all__ = ["compile_exprs", "MAX_ARGS_PER_LINE"]

#: The most terms (factors) of one sum (product) printed on one line of generated code.
MAX_ARGS_PER_LINE = 64
#: Common-subexpression elimination is skipped for expressions of more nodes than this: its
#: cost grows faster than linearly (about 15 s for 50 000 nodes) and only speeds up evaluation.
MAX_CSE_NODES = 8000


def _larger_than(exprs, cap: int) -> bool:
    """Whether the expressions have more than ``cap`` tree nodes together (stops counting there)."""
    count = 0
    for e in exprs:
        for _ in sp.preorder_traversal(e):
            count += 1
            if count > cap:
                return True
    return False


def _split_wide(expr: sp.Expr, lines: list, memo: dict) -> sp.Expr:
    """``expr`` with every wide sum or product replaced by a symbol defined in ``lines``."""
    stack = [(expr, False)]
    while stack:
        node, ready = stack.pop()
        if node in memo:
            continue
        if not node.args or node.is_Number:
            memo[node] = node
            continue
        if not ready:
            stack.append((node, True))
            stack.extend((a, False) for a in node.args if a not in memo)
            continue
        args = [memo[a] for a in node.args]
        if isinstance(node, (sp.Add, sp.Mul)) and len(args) > MAX_ARGS_PER_LINE:
            while len(args) > MAX_ARGS_PER_LINE:
                partial = []
                for i in range(0, len(args), MAX_ARGS_PER_LINE):
                    sym = sp.Dummy("part")
                    lines.append((sym, node.func(*args[i:i + MAX_ARGS_PER_LINE], evaluate=False)))
                    partial.append(sym)
                args = partial
            memo[node] = node.func(*args, evaluate=False)
        elif args == list(node.args):
            memo[node] = node
        else:
            memo[node] = node.func(*args, evaluate=False)
    return memo[expr]


def _staged_cse(definitions: list, do_cse: bool):
    """A ``cse`` callable for lambdify: definitions first, then sympy's CSE, wide nodes split.

    Every name bound in the generated code (the definitions' names, CSE temporaries, partial
    sums) is finally renamed to a plain ``_tK`` in order of appearance, so the printed source
    is the same text in every process (a Dummy prints with its creation counter).
    """
    def run(outputs):
        stages: list = []
        if definitions:
            names = [s for s, _ in definitions]
            bodies = [e for _, e in definitions]
            if do_cse:
                repl, bodies = sp.cse(bodies, symbols=sp.numbered_symbols("_d"), list=True)
                stages.extend(repl)
            stages.extend(zip(names, bodies))
        if do_cse:
            repl, reduced = sp.cse(outputs, list=False)
            stages.extend(repl)
        else:
            reduced = outputs
        lines: list = []
        memo: dict = {}
        for sym, e in stages:
            lines.append((sym, _split_wide(e, lines, memo)))
        if isinstance(reduced, (list, tuple)):
            reduced = type(reduced)(_split_wide(e, lines, memo) for e in reduced)
        else:
            reduced = _split_wide(reduced, lines, memo)
        bound = {sym: sp.Symbol(f"_t{k}") for k, (sym, _) in enumerate(lines) if isinstance(sym, sp.Dummy)}
        if bound:
            lines = [(bound.get(sym, sym), e.xreplace(bound)) for sym, e in lines]
            reduced = (type(reduced)(e.xreplace(bound) for e in reduced)
                       if isinstance(reduced, (list, tuple)) else reduced.xreplace(bound))
        return lines, reduced
    return run


def compile_exprs(args: Sequence[sp.Symbol], exprs: Sequence[sp.Expr],
                  module: str = "math", cse: bool = True, *,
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
    cse : bool
        Eliminate common subexpressions (the default; skipped beyond
        :data:`MAX_CSE_NODES` nodes); wide sums and products are split into lines of at
        most :data:`MAX_ARGS_PER_LINE` terms either way.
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
    # Positional argument names instead of the caller's symbols or lambdify's Dummies: a
    # Dummy sorts by its creation counter, which depends on what the process did before,
    # and that order decides the order of terms in the generated sums and products, hence
    # the last digits of the results (a worker process computed different numbers than the
    # parent). Plain names that no plant file can use also never shadow the namespace
    # (e, pi, sign, ...). One xreplace pass per expression, whatever its size.
    positional = [sp.Symbol(f"_arg{i}") for i in range(len(args))]
    rename = dict(zip(args, positional))
    exprs = [sp.sympify(e).xreplace(rename) for e in exprs]
    definitions = [(s, sp.sympify(e).xreplace(rename)) for s, e in definitions]
    do_cse = cse and not _larger_than(exprs + [e for _, e in definitions], MAX_CSE_NODES)
    if not definitions and do_cse and not _has_wide_node(exprs):
        # the common case, small and narrow: sympy's own CSE and printing
        return sp.lambdify(positional, exprs, modules=module, cse=True, dummify=False)
    return sp.lambdify(positional, exprs, modules=module, cse=_staged_cse(definitions, do_cse),
                       dummify=False)


def _has_wide_node(exprs) -> bool:
    return any(isinstance(node, (sp.Add, sp.Mul)) and len(node.args) > MAX_ARGS_PER_LINE
               for e in exprs for node in sp.preorder_traversal(e))
