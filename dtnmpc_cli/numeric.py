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


def _cse_then_split(do_cse: bool):
    """A ``cse`` callable for lambdify: sympy's CSE (optionally), then wide nodes split."""
    def run(exprs):
        if do_cse:
            replacements, reduced = sp.cse(exprs, list=False)
        else:
            replacements, reduced = [], exprs
        lines: list = []
        memo: dict = {}
        for sym, e in replacements:
            lines.append((sym, _split_wide(e, lines, memo)))
        if isinstance(reduced, (list, tuple)):
            reduced = type(reduced)(_split_wide(e, lines, memo) for e in reduced)
        else:
            reduced = _split_wide(reduced, lines, memo)
        return lines, reduced
    return run


def compile_exprs(args: Sequence[sp.Symbol], exprs: Sequence[sp.Expr],
                  module: str = "math", cse: bool = True) -> Callable:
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

    Returns
    -------
    callable
        ``fn(*args) -> list`` of ``len(exprs)`` values.
    """
    if module not in ("math", "numpy"):
        raise ValueError(f"module must be 'math' or 'numpy', not {module!r}")
    exprs = [sp.sympify(e) for e in exprs]
    # lambdify renames each argument in a pass of its own: bound arguments x nodes as well
    if _larger_than(exprs, min(MAX_CSE_NODES, max(500, 200_000 // max(1, len(args))))):
        # lambdify's renaming (dummify) rebuilds the whole expression once per argument,
        # minutes on large Lie derivatives: rename only the few unsafe names, in one pass
        args, exprs = _printable_args(list(args), exprs, module)
        return sp.lambdify(args, exprs, modules=module, cse=_cse_then_split(False), dummify=False)
    if _has_wide_node(exprs):
        return sp.lambdify(list(args), exprs, modules=module, cse=_cse_then_split(cse), dummify=True)
    # the common case, small and narrow: sympy's own CSE and printing, unchanged
    return sp.lambdify(list(args), exprs, modules=module, cse=cse, dummify=True)


def _has_wide_node(exprs) -> bool:
    return any(isinstance(node, (sp.Add, sp.Mul)) and len(node.args) > MAX_ARGS_PER_LINE
               for e in exprs for node in sp.preorder_traversal(e))


def _printable_args(args: list, exprs: list, module: str) -> tuple[list, list]:
    """Arguments whose names can be parameter names of the generated function.

    A name that is not an identifier, is a keyword, repeats, starts like the generated
    temporaries (``_``) or shadows a name of the module namespace (``e``, ``pi``,
    ``sign``, ...) is replaced, in one pass over the expressions, by a safe symbol.
    """
    import builtins
    import keyword
    import math
    reserved = set(dir(builtins)) | set(dir(math)) | {"math", "numpy", "mpmath", "builtins"}
    if module == "numpy":
        import numpy
        reserved |= set(dir(numpy))
    seen: set = set()
    rename: dict = {}
    out = []
    for i, a in enumerate(args):
        name = getattr(a, "name", None)
        plain = isinstance(a, sp.Symbol) and not isinstance(a, sp.Dummy)
        if (not plain or not name.isidentifier() or keyword.iskeyword(name) or name in reserved
                or name in seen or name.startswith("_")):
            new = sp.Symbol(f"arg{i}_", **(a.assumptions0 if isinstance(a, sp.Symbol) else {}))
            while new.name in seen or new.name in reserved:
                new = sp.Symbol(new.name + "_", **new.assumptions0)
            rename[a] = new
            a = new
        seen.add(a.name)
        out.append(a)
    if rename:
        exprs = [e.xreplace(rename) for e in exprs]
    return out, exprs
