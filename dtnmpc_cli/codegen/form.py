"""The law form code export prints: the simulator's CSE form of a law, checked, in the code's names.

:func:`law_form` runs :func:`dtnmpc_cli.numeric.cse_form` (the form the simulator's
compiled law evaluates) on a :class:`~dtnmpc_cli.controllers.law.CompiledLaw` and
renames its arguments and common subexpressions to the names the generated code uses
(``t``, ``x_i``, ``xp_i``, ``ud_j``, ``c_k``). Here too: the checks that refuse a law
the targets cannot compute (free symbols, constants that are not finite reals), the
single-precision guards of the discrete Lie derivatives and the singular test's
reference value, the decoupling term at the file's x0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence, Set
from dataclasses import dataclass
from typing import Any

import sympy as sp

from ..controllers.law import CompiledLaw
from ..kernels import SINGULAR_TOL
from ..numeric import cse_form

__all__ = ["NotExportable", "LawForm", "law_form", "SINGLE_GUARD_REL", "singular_tol",
           "single_precision_guards"]


class NotExportable(Exception):
    """A law that cannot be written in the target language (reported as bad input)."""


@dataclass(frozen=True, eq=False)
class LawForm:
    """A law in common-subexpression form, with the code's own symbol names.

    Attributes
    ----------
    name : str
        The law's registry name (:mod:`dtnmpc_cli.controllers`).
    n, m : int
        Numbers of states and inputs.
    temporaries : list of (sympy.Symbol, sympy.Expr)
        The common subexpressions, in evaluation order (``c_0``, ``c_1``, ...).
    outputs : tuple of sympy.Expr
        The law's compiled expressions (:attr:`~dtnmpc_cli.controllers.law.CompiledLaw.expressions`)
        in ``t``, ``x_i``, ``xp_i``, ``ud_j`` and the temporaries: the closed form
        [u, v, decoupling] when ``closed``, else the pieces (A(x) row-major, then the
        per-output terms), which the code assembles as the simulator does
        (``assembly``'s :meth:`~dtnmpc_cli.controllers.assembly.DtnmpcAssembly.program`).
    closed : bool
    t, x, xp, uds : sympy.Symbol, list, list, tuple
        The code's names of the law's arguments (time, state, previous state,
        steady-state inputs).
    dec_x0 : float
        The decoupling term (det A for several inputs) at the file's x0 (1.0 if it is
        zero there, as the simulator takes it).
    assembly : DtnmpcAssembly or FlcAssembly
        The law's assembly.
    """

    name: str
    n: int
    m: int
    temporaries: list
    outputs: tuple
    closed: bool
    t: sp.Symbol
    x: list
    xp: list
    uds: tuple
    dec_x0: float
    assembly: Any

    @property
    def ud(self) -> sp.Symbol:
        """The first steady-state input ``ud_0`` (the only one of a one-input law)."""
        return self.uds[0]

    @property
    def u(self) -> sp.Expr:
        """The input of a closed form."""
        return self.outputs[0]

    @property
    def decoupling(self) -> sp.Expr:
        """The decoupling term of a closed form."""
        return self.outputs[2]

    @property
    def pieces(self) -> tuple:
        """The pieces of an assembled form."""
        return self.outputs

    @property
    def printed(self) -> list:
        """The expressions the code prints: [u, decoupling] of a closed form, else the pieces."""
        return [self.u, self.decoupling] if self.closed else list(self.outputs)

    def needed(self, exprs: Sequence[sp.Expr], known: Set = frozenset()) -> list:
        """The temporaries ``exprs`` need (transitively) and ``known`` lacks, in order."""
        names = {s for s, _ in self.temporaries}
        want: set = set()
        stack = [s for e in exprs for s in e.free_symbols if s in names]
        defs = dict(self.temporaries)
        while stack:
            s = stack.pop()
            if s in want or s in known:
                continue
            want.add(s)
            stack += [q for q in defs[s].free_symbols if q in names]
        return [(s, e) for s, e in self.temporaries if s in want]

    def uses(self, symbol: sp.Symbol) -> bool:
        """Whether the law reads ``symbol`` (an argument)."""
        return any(symbol in e.free_symbols for e in self.printed
                   + [e for _, e in self.needed(self.printed)])

    def reads_steady_input(self, symbol: sp.Symbol) -> bool:
        """Whether the code reads u_d's entry ``symbol``: the closed form where it uses it, an
        assembly that reads u_d always."""
        return self.uses(symbol) or (not self.closed and self.assembly.reads_steady_input)

    def read_arguments(self, history: bool) -> list[tuple[str, int, sp.Symbol]]:
        """The entries of the law's array arguments the code reads, in order, each emitter's to print.

        ``("x", i, symbol)`` for each state the law uses; with ``history`` (an interface that
        takes them) then ``("x_prev", i, symbol)`` for each previous state it uses and
        ``("u_d", j, symbol)`` for each entry of u_d it reads.
        """
        read = [("x", i, s) for i, s in enumerate(self.x) if self.uses(s)]
        if history:
            read += [("x_prev", i, s) for i, s in enumerate(self.xp) if self.uses(s)]
            read += [("u_d", j, s) for j, s in enumerate(self.uds) if self.reads_steady_input(s)]
        return read


def law_form(law: CompiledLaw, x0: Sequence[float], precision: str = "double") -> LawForm:
    """The law's CSE form (:func:`~dtnmpc_cli.numeric.cse_form`, the simulator's), in the code's symbols.

    The law's arguments are taken by position from ``law.args``
    (t, x_1..x_n, xp_1..xp_n, u_d), whatever their names, so a state called
    like an internal symbol cannot collide with anything.

    Parameters
    ----------
    law : CompiledLaw
    x0 : sequence of float, length n
        The file's initial state (reference of the singular test and of the
        single-precision guards' scale).
    precision : {"double", "single"}
        ``single`` resizes the discrete Lie derivatives' guards for float
        arithmetic (:func:`single_precision_guards`); ``double`` keeps the
        law's expressions exactly as the simulator compiles them.

    Returns
    -------
    LawForm

    Raises
    ------
    NotExportable
        When the law has free symbols other than its arguments, or a constant
        that is not a finite real number.
    """
    args = list(law.args)
    n, m = law.layout.n, law.layout.m
    if law.layout.tuning:
        raise NotExportable(f"the {law.name} law has {len(args)} arguments; only laws of "
                            "(t, x, x_prev, u_d) can be exported (no tuning arguments)")
    def label(k: int) -> str | None:
        if law.closed:  # the closed form's v is not printed (NaN for a law without one)
            return {0: "input", 2: "decoupling term"}.get(k)
        return (f"decoupling matrix entry A[{k // m + 1}][{k % m + 1}]" if k < m * m
                else f"term {k - m * m + 1} after A(x)")
    t, x, xp, uds, temporaries, outputs = _checked_form(law, x0, precision, m, label)
    return LawForm(law.name, n, m, temporaries, outputs, law.closed, t, x, xp, tuple(uds),
                   _decoupling_at(law, x0), law.assembly)


#: Relative guard of a backward difference in float code: sqrt(eps_float) = 2^-11.5.
#: The float quotient (phi(x) - phi(x_prev)) / (x - x_prev) carries a relative
#: error of about eps_float |x| / |x - x_prev| (x, x_prev and phi each rounded
#: to float), and below the guard the exact partial replaces it, which differs
#: from the double law's quotient by about |x - x_prev| / |x| (relative, for a
#: phi that varies on the scale of x). sqrt(eps) balances the two: both stay
#: near 3.5e-4, so the quotient keeps about 3.5 significant digits. The
#: simulator's double guard, 1e-8, is the same rule for double (sqrt(2^-52)).
SINGLE_GUARD_REL = 2.0 ** -11.5


def singular_tol(precision: str) -> float:
    """The relative singular test of the exported code, the simulator's in both precisions.

    |dec| <= 1e-8 |dec(x0)| compares two numbers well inside float's normal
    range; a decoupling term that is a product or quotient of the model's
    terms (as on every shipped plant) keeps float's relative accuracy right
    down to the threshold, so the float law turns singular where the double
    law does. (Resizing it would make the float law refuse inputs the double
    law gives.)
    """
    return SINGULAR_TOL


def _guard_scale(value: float) -> float:
    """The absolute floor of a state's guard: its size at x0, or 1 where x0 is 0 (as the simulator)."""
    return abs(float(value)) if float(value) != 0.0 else 1.0


def single_precision_guards(exprs: Sequence[sp.Expr], states: Sequence[sp.Symbol],
                            previous: Sequence[sp.Symbol], x0: Sequence[float],
                            law_name: str = "law") -> list:
    """The law's expressions with the discrete Lie derivatives' guards sized for float.

    The simulator's guard ``|x_j - xp_j| > 1e-8 (1 + |x_j|)`` is below one float
    step for |x_j| near 1, so float code would divide a difference of one or two
    rounding steps. In float the backward difference is used only where
    ``|x_j - xp_j| > SINGLE_GUARD_REL (|x_j| + s_j)``, with ``s_j`` the state's
    size at the file's x0 (1 where it is 0), so the guard follows the state's
    own scale (a 0.02 m gap and a 2 A current alike).

    Parameters
    ----------
    exprs : sequence of sympy.Expr
        The law's [u, v, decoupling].
    states, previous : sequence of sympy.Symbol, length n
        The law's x_j and x_prev_j arguments.
    x0 : sequence of float, length n

    Returns
    -------
    list of sympy.Expr

    Raises
    ------
    NotExportable
        When a condition compares a state with its previous value in a form
        this function does not recognise (it would stay sized for double).
    """
    pairs = {frozenset((s, p)): (s, p, _guard_scale(v)) for s, p, v in zip(states, previous, x0)}
    prev = set(previous)
    out = []
    for e in exprs:
        swap = {}
        for rel in e.atoms(sp.core.relational.Relational):
            if not rel.free_symbols & prev:
                continue
            key = frozenset(rel.free_symbols)
            gap = [a for a in (rel.lhs, rel.rhs) if isinstance(a, sp.Abs)]
            if key not in pairs or not gap or sp.expand(gap[-1].args[0] ** 2 - (
                    pairs[key][0] - pairs[key][1]) ** 2) != 0:
                raise NotExportable(f"the {law_name} law compares the previous state in {rel}, "
                                    "which is not a discrete Lie derivative's guard; it cannot be "
                                    "exported in single precision")
            s, p, scale = pairs[key]
            swap[rel] = sp.StrictLessThan(
                sp.Float(SINGLE_GUARD_REL) * (sp.Abs(s) + sp.Float(scale)), sp.Abs(s - p))
        out.append(e.xreplace(swap) if swap else e)
    return out


def _checked_form(law: CompiledLaw, x0: Sequence[float], precision: str, m: int, label) -> tuple:
    """The law's expressions, checked, in the CSE form the simulator compiles (one pass, shared).

    ``label(k)`` names output k in a message (None: output k is not checked). Returns
    (t, x, x_prev, u_d symbols, temporaries, outputs) with the C-side names substituted.
    """
    args = list(law.args)
    n = law.layout.n
    t = sp.Symbol("t", real=True)
    x = [sp.Symbol(f"x_{i}", real=True) for i in range(n)]
    xp = [sp.Symbol(f"xp_{i}", real=True) for i in range(n)]
    uds = [sp.Symbol(f"ud_{j}", real=True) for j in range(m)]
    exprs = [sp.sympify(e) for e in law.expressions]
    if precision == "single":
        exprs = single_precision_guards(exprs, args[1:1 + n], args[1 + n:1 + 2 * n], x0, law.name)
    for k, e in enumerate(exprs):
        what = label(k)
        if what is None:
            continue
        extra = e.free_symbols - set(args)
        if extra:
            raise NotExportable(f"the {law.name} law's {what} depends on "
                                f"{', '.join(sorted(map(str, extra)))}, which is not an argument")
        if e.has(sp.nan, sp.zoo, sp.oo, -sp.oo, sp.I):
            raise NotExportable(f"the {law.name} law's {what} contains a constant that is not a "
                                f"finite real number ({e}), so it cannot be exported")
    form = cse_form(args, exprs)
    rename = dict(zip(form.args, [t, *x, *xp, *uds]))
    temps = {s: sp.Symbol(f"c_{i}", real=True) for i, (s, _) in enumerate(form.temporaries)}
    rename_all = {**rename, **temps}
    temporaries = [(temps[s], e.xreplace(rename_all)) for s, e in form.temporaries]
    return t, x, xp, uds, temporaries, tuple(e.xreplace(rename_all) for e in form.outputs)


def _decoupling_at(law: CompiledLaw, x0: Sequence[float]) -> float:
    """The decoupling term at x0 (det A(x0) for m > 1), evaluated as the simulator's first sample does."""
    x0 = [float(v) for v in x0]
    m = law.layout.m
    what = "decoupling term" if m == 1 else "decoupling matrix"
    try:
        dec = float(law.function("math")(0.0, *x0, *x0, *([0.0] * m))[2 * m])
    except Exception:  # noqa: BLE001 (a law the simulator cannot evaluate: take sympy's value)
        dec = math.nan
        if m == 1:
            try:
                value = complex(sp.sympify(law.decoupling_term).xreplace(
                    dict(zip(law.args[1:1 + len(x0)], x0))).evalf())
                dec = value.real if value.imag == 0 else math.nan
            except (TypeError, ValueError):
                dec = math.nan
    if not math.isfinite(dec):
        raise NotExportable(f"the {law.name} law's {what} is not finite at x0 ({dec})")
    return dec if dec != 0.0 else 1.0
