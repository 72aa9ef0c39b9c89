"""The one place that turns sympy expressions into numbers: every ``lambdify`` is here.

Expressions are compiled once, with common-subexpression elimination, by
``sympy.lambdify``: to scalar ``math`` code for the single-run simulator and
to ``numpy`` code for the batch simulator. The argument order is fixed by the
caller and documented where each function is built. sympy never runs inside a
simulation loop.

One CSE pass serves every backend: :func:`cse_form` returns the common
subexpressions (named ``cse0``, ``cse1``, ... in evaluation order, see
:data:`CSE_PREFIX`) and the reduced outputs; :func:`compile_exprs` prints exactly
that form for the simulators and :mod:`dtnmpc_cli.codegen` prints the same form
as C99 or plain Python, so exported code does the simulator's arithmetic.
Forms and compiled functions are cached: the law's ``math`` and ``numpy``
functions and its export share one CSE run, and a reference w(t) is compiled once.

Python's compiler recurses once per operator of a flat sum or product, so
``a0 + a1 + ... + a4095`` printed on one line fails with a RecursionError.
Before printing, every sum or product of more than :data:`MAX_ARGS_PER_LINE`
terms is therefore split into partial sums assigned on lines of their own, so
the generated code never nests deeper than that.

The few expressions evaluated outside the simulators (derived parameters, the
reference w(t), the analysis' one-state factors and unknown functions) are
compiled to plain numpy code by :func:`compile_numpy`, also cached.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache

import sympy as sp

__all__ = ["compile_exprs", "compile_form", "cse_form", "CSEForm", "compile_numpy", "numpy_function",
           "derived_parameter_functions", "function_of_time", "MAX_ARGS_PER_LINE", "CSE_PREFIX"]

#: Prefix of the common subexpressions' names in a :class:`CSEForm` (``cse0``, ``cse1``, ...).
#: sympy's CSE runs with its own names (``x0``, ...) and they are renamed afterwards: a name
#: starting with a letter sorts against the positional ``_argK`` names and the ``_dK`` / ``_tK``
#: stages exactly as ``xK`` does, so the printed order of terms, hence every digit, is the same.
CSE_PREFIX = "cse"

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


@dataclass(frozen=True, eq=False)
class CSEForm:
    """Expressions ready to print: common subexpressions first, then the outputs.

    Attributes
    ----------
    args : tuple of sympy.Symbol
        The positional arguments ``_arg0``, ``_arg1``, ... standing for the caller's
        arguments in order.
    temporaries : tuple of (sympy.Symbol, sympy.Expr)
        Assignments in evaluation order: the caller's definitions, the common
        subexpressions (``cse0``, ...) and partial sums of wide nodes; each may use the
        arguments and the earlier temporaries.
    outputs : tuple of sympy.Expr
        The outputs in the arguments and temporaries.
    exprs : tuple of sympy.Expr
        The outputs as given, in the positional arguments (what ``lambdify`` is handed).
    """

    args: tuple
    temporaries: tuple
    outputs: tuple
    exprs: tuple


def cse_form(args: Sequence[sp.Symbol], exprs: Sequence[sp.Expr], cse: bool = True, *,
             definitions: Sequence[tuple[sp.Symbol, sp.Expr]] = ()) -> CSEForm:
    """The one CSE pass of a list of expressions, shared by the simulators and code generation.

    Parameters are those of :func:`compile_exprs`. The result is cached (on the
    arguments and expressions), so compiling for ``math`` and ``numpy`` and exporting
    the same expressions run sympy's CSE once.

    Returns
    -------
    CSEForm
    """
    return _cse_form(tuple(args), tuple(sp.sympify(e) for e in exprs), bool(cse),
                     tuple((s, sp.sympify(e)) for s, e in definitions))


@lru_cache(maxsize=128)
def _cse_form(args: tuple, exprs: tuple, cse: bool, definitions: tuple) -> CSEForm:
    # Positional argument names instead of the caller's symbols or lambdify's Dummies: a
    # Dummy sorts by its creation counter, which depends on what the process did before,
    # and that order decides the order of terms in the generated sums and products, hence
    # the last digits of the results (a worker process computed different numbers than the
    # parent). Plain names that no plant file can use also never shadow the namespace
    # (e, pi, sign, ...). One xreplace pass per expression, whatever its size.
    positional = [sp.Symbol(f"_arg{i}") for i in range(len(args))]
    rename = dict(zip(args, positional))
    renamed = [e.xreplace(rename) for e in exprs]
    renamed_definitions = [(s, e.xreplace(rename)) for s, e in definitions]
    do_cse = cse and not _larger_than(renamed + [e for _, e in renamed_definitions], MAX_CSE_NODES)
    if not renamed_definitions and do_cse and not _has_wide_node(renamed):
        # the common case, small and narrow: sympy's own CSE, as lambdify(..., cse=True) runs it
        lines, reduced = sp.cse(renamed, list=False)
    else:
        lines, reduced = _staged_cse(renamed_definitions, do_cse)(renamed)
    # sympy's names for the common subexpressions (x0, x1, ...) get the documented prefix
    named = {sym: sp.Symbol(f"{CSE_PREFIX}{sym.name[1:]}") for sym, _ in lines
             if sym.name[:1] == "x" and sym.name[1:].isdigit()}
    if named:
        lines = [(named.get(sym, sym), e.xreplace(named)) for sym, e in lines]
        reduced = [e.xreplace(named) for e in reduced]
    return CSEForm(tuple(positional), tuple(lines), tuple(reduced), tuple(renamed))


def compile_form(form: CSEForm, module: str = "math") -> Callable:
    """Print a :class:`CSEForm` as one Python function: ``fn(*args) -> list`` of the outputs."""
    if module not in ("math", "numpy"):
        raise ValueError(f"module must be 'math' or 'numpy', not {module!r}")
    return sp.lambdify(list(form.args), list(form.exprs), modules=module,
                       cse=lambda _: (list(form.temporaries), list(form.outputs)), dummify=False)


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
        ``fn(*args) -> list`` of ``len(exprs)`` values: the code of :func:`cse_form`.
    """
    if module not in ("math", "numpy"):
        raise ValueError(f"module must be 'math' or 'numpy', not {module!r}")
    return compile_form(cse_form(args, exprs, cse, definitions=definitions), module)


@lru_cache(maxsize=256)
def _compile_numpy(args: tuple, expr: sp.Expr, dummify: bool) -> Callable:
    return sp.lambdify(list(args), expr, modules="numpy", dummify=dummify)


def compile_numpy(args: Sequence[sp.Symbol], expr: sp.Expr, *, dummify: bool = False) -> Callable:
    """One expression as plain numpy code (no CSE), cached: ``fn(*args)`` -> value or array.

    For expressions evaluated outside the simulators, on grids or a few times.
    """
    return _compile_numpy(tuple(args), sp.sympify(expr), bool(dummify))


@lru_cache(maxsize=64)
def numpy_function(func, n_args: int) -> Callable:
    """A sympy function class (``sp.sinh``, ...) of ``n_args`` arguments as numpy code."""
    dummies = [sp.Dummy() for _ in range(n_args)]
    return sp.lambdify(dummies, func(*dummies), modules="numpy")


def derived_parameter_functions(params: Sequence[sp.Symbol], definitions: Sequence) -> list:
    """Each derived parameter's definition as numpy code of the parameters declared before it.

    Parameters
    ----------
    params : sequence of sympy.Symbol, length m
    definitions : sequence of (sympy.Expr or None), length m
        The definition of each parameter (None for a plain number).

    Returns
    -------
    list of (callable or None), length m
        ``fn(p_1, ..., p_(i-1))`` for parameter i, None for plain numbers.
    """
    return [None if d is None else compile_numpy(list(params[:i]), d, dummify=True)
            for i, d in enumerate(definitions)]


def function_of_time(expr: sp.Expr, time: sp.Symbol) -> Callable:
    """``expr`` (in ``time`` only) as numpy code ``fn(t)``, compiled once per expression."""
    return compile_numpy([time], expr)


def _has_wide_node(exprs) -> bool:
    return any(isinstance(node, (sp.Add, sp.Mul)) and len(node.args) > MAX_ARGS_PER_LINE
               for e in exprs for node in sp.preorder_traversal(e))
