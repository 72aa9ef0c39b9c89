"""Export a designed law as code for the target: C99 or plain Python (``math`` only).

The paper's DT-NMPC law (20), like the FLC law (5), is a closed form, cheap
enough for a microcontroller. This module turns a :class:`~dtnmpc_cli.controllers.law.CompiledLaw`
into source code that computes the same numbers as the simulator.

One seam: :func:`dtnmpc_cli.numeric.cse_form` runs ``sympy.cse`` once on the
law's expressions ``[u, v, decoupling]``; the simulator's compiled law
(:func:`dtnmpc_cli.numeric.compile_exprs`) evaluates that same form, and its
common subexpressions are printed by one printer per target
(:mod:`dtnmpc_cli.codegen_printers`). Around them, the generated
function adds what the simulator does around the compiled law:

1. the decoupling term L_g L_f^(rho-1) h is computed first; the law is
   *singular* when ``|dec| <= SINGULAR_TOL |dec(x0)|`` or its sign differs from
   the sign at the file's x0 (the simulator's test, with x0 the file's initial
   state): return 1, ``u`` untouched;
2. the input is computed (the discrete Lie derivatives' guards are the law's
   piecewise branches); a non-finite input (outside the model's domain, e.g.
   the square root of a negative level) returns 2, ``u`` untouched;
3. the input is saturated to ``simulation.u_min`` / ``u_max`` as the simulator
   does, written, and 0 returned.

The C interface (``P`` the plant's name as a C identifier)::

    #define P_NX  <number of states>
    #define P_NU  <number of inputs>
    extern const double P_U_D[P_NU];
    int P_dtnmpc(double t, const double x[P_NX], const double x_prev[P_NX],
                 const double u_d[P_NU], double u[P_NU]);
    int P_flc(double t, const double x[P_NX], double u[P_NU]);

The Python module has ``P_dtnmpc(t, x, x_prev, u_d) -> (code, u)`` and
``P_flc(t, x) -> (code, u)``, with ``u`` a tuple of ``P_NU`` floats, or None
when ``code`` is not 0.

For the proof that the code computes the same numbers, :func:`compile_c`
builds the C file into a shared library, :func:`load_c_laws` wraps it with
ctypes and :class:`ExternalLaw` puts such a callable in the place of the
compiled law, so that :func:`dtnmpc_cli.simulate.simulate` runs it unchanged.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import re
import shutil
import subprocess
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import sympy as sp

from . import __version__, choices
from .codegen_printers import CLawPrinter, PythonLawPrinter
from .controllers.law import CompiledLaw
from .errors import AnalysisError, SpecError, parameter
from .kernels import SINGULAR_TOL
from .numeric import cse_form

__all__ = [
    "LANGUAGES", "PRECISIONS", "STRICT_CFLAGS", "RC_OK", "RC_SINGULAR", "RC_NOT_FINITE",
    "c_identifier", "LawForm", "law_form", "ExportedCode", "export_laws", "export_plant",
    "write_export", "find_c_compiler", "compile_c", "load_c_laws", "load_python_laws",
    "ExternalLaw",
    "NotExportable", "singular_tol", "single_precision_guards",
]

#: The target languages of ``dtnmpc export --lang``.
LANGUAGES = choices.LANGUAGES
#: The floating-point types of ``dtnmpc export --precision`` (single: C only).
PRECISIONS = choices.PRECISIONS
#: The flags the exported C must compile cleanly with.
STRICT_CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2")
#: The exported laws' return codes: u written; decoupling term singular; law not finite.
RC_OK, RC_SINGULAR, RC_NOT_FINITE = 0, 1, 2


class NotExportable(Exception):
    """A law that cannot be written in the target language (reported as bad input)."""


def c_identifier(name: str) -> str:
    """The plant's name as a C (and Python) identifier prefix.

    Every character outside [A-Za-z0-9_] becomes ``_``; ``_`` is prepended
    when the name starts with a digit.
    """
    out = re.sub(r"[^A-Za-z0-9_]", "_", name)
    if not out or out[0].isdigit():
        out = "_" + out
    return out


# --------------------------------------------------------------------------- law form

@dataclass(frozen=True, eq=False)
class LawForm:
    """A law in common-subexpression form, with the code's own symbol names.

    Attributes
    ----------
    name : {"dtnmpc", "flc"}
    n : int
        Number of states.
    temporaries : list of (sympy.Symbol, sympy.Expr)
        The common subexpressions, in evaluation order (``c_0``, ``c_1``, ...).
    u, decoupling : sympy.Expr
        The input and the decoupling term in ``t``, ``x_i``, ``xp_i``, ``ud_0``
        and the temporaries.
    t, x, xp, ud : sympy.Symbol, list, list, sympy.Symbol
        The code's names of the law's arguments (time, state, previous state,
        steady-state input).
    dec_x0 : float
        The decoupling term at the file's x0 (1.0 if it is zero there, as the
        simulator takes it); for m > 1 inputs det A(x0).
    m : int
        Number of inputs.
    pieces : tuple of sympy.Expr
        For m > 1: the law's compiled pieces (A(x) row-major, m * m entries, then
        the per-output terms: s_1..s_m for DT-NMPC, v_1..v_m and b_1..b_m for FLC)
        in the code's symbols; ``u`` and ``decoupling`` are then NaN (the law is
        assembled numerically from the pieces, as the simulator does).
    uds : tuple of sympy.Symbol
        For m > 1: the steady-state inputs ``ud_0 .. ud_(m-1)``.
    weights : tuple
        For an m-input DT-NMPC law: (d, lam_r), d_i = T_hat_i[rho_i, rho_i] and the
        diagonal of lambda R (:func:`~dtnmpc_cli.controllers.assembly.dtnmpc_assembly`).
    """

    name: str
    n: int
    temporaries: list
    u: sp.Expr
    decoupling: sp.Expr
    t: sp.Symbol
    x: list
    xp: list
    ud: sp.Symbol
    dec_x0: float
    m: int = 1
    pieces: tuple = ()
    uds: tuple = ()
    weights: tuple = ()

    @property
    def outputs(self) -> list:
        """The expressions the code prints: [u, decoupling], or the pieces for m > 1."""
        return list(self.pieces) if self.m > 1 else [self.u, self.decoupling]

    def needed(self, exprs: Sequence[sp.Expr], known: set = frozenset()) -> list:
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
        return any(symbol in e.free_symbols for e in self.outputs
                   + [e for _, e in self.needed(self.outputs)])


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
    n = law.layout.n
    if law.layout.tuning:
        raise NotExportable(f"the {law.name} law has {len(args)} arguments; only laws of "
                            "(t, x, x_prev, u_d) can be exported (no tuning arguments)")
    if law.layout.m > 1 or law.assembly is not None:
        return _mimo_law_form(law, x0, precision)
    t, x, xp, uds, temporaries, outputs = _checked_form(
        law, x0, precision, 1, lambda k: {0: "input", 2: "decoupling term"}.get(k))
    ud = uds[0]
    u, dec = outputs[0], outputs[2]
    dec_x0 = _decoupling_at(law, x0)
    return LawForm(law.name, n, temporaries, u, dec, t, x, xp, ud, dec_x0)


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


def _mimo_law_form(law: CompiledLaw, x0: Sequence[float], precision: str) -> LawForm:
    """:func:`law_form` for a law of m > 1 inputs: its pieces' CSE form (the simulator's)."""
    n, m = law.layout.n, law.layout.m
    if law.assembly is None or len(law.expressions) != m * m + (m if law.name == "dtnmpc" else 2 * m):
        raise NotExportable(f"the {law.name} law of {m} inputs is not assembled from A(x) and "
                            "per-output terms; it cannot be exported")
    weights = ()
    if law.name == "dtnmpc":
        weights = getattr(law.assembly[0], "weights", None)
        if weights is None:
            raise NotExportable("the DT-NMPC law of several inputs does not carry its weights")
    t, x, xp, uds, temporaries, pieces = _checked_form(
        law, x0, precision, m, lambda k: (f"decoupling matrix entry A[{k // m + 1}][{k % m + 1}]" if k < m * m
                                          else f"term {k - m * m + 1} after A(x)"))
    dec_x0 = _decoupling_at(law, x0)
    return LawForm(law.name, n, temporaries, sp.nan, sp.nan, t, x, xp, uds[0], dec_x0,
                   m=m, pieces=pieces, uds=tuple(uds), weights=tuple(tuple(w) for w in weights))


def _decoupling_at(law: CompiledLaw, x0: Sequence[float]) -> float:
    """The decoupling term at x0 (det A(x0) for m > 1), evaluated as the simulator's first sample does."""
    x0 = [float(v) for v in x0]
    m = law.layout.m
    if m > 1:
        try:
            dec = float(law.function("math")(0.0, *x0, *x0, *([0.0] * m))[2 * m])
        except Exception:  # noqa: BLE001 (the simulator cannot evaluate it either)
            dec = math.nan
        if not math.isfinite(dec):
            raise NotExportable(f"the {law.name} law's decoupling matrix is not finite at x0 ({dec})")
        return dec if dec != 0.0 else 1.0
    try:
        dec = float(law.function("math")(0.0, *x0, *x0, 0.0)[2])
    except Exception:  # noqa: BLE001 (a law the simulator cannot evaluate: take sympy's value)
        try:
            dec = complex(sp.sympify(law.expressions[2]).xreplace(
                dict(zip(law.args[1:1 + len(x0)], x0))).evalf())
            dec = dec.real if dec.imag == 0 else math.nan
        except (TypeError, ValueError):
            dec = math.nan
    if not math.isfinite(dec):
        raise NotExportable(f"the {law.name} law's decoupling term is not finite at x0 ({dec})")
    return dec if dec != 0.0 else 1.0


# --------------------------------------------------------------------------- generation

@dataclass(frozen=True, eq=False)
class ExportedCode:
    """Generated source files, not yet written.

    Attributes
    ----------
    prefix : str
        The C identifier of the plant (``P``).
    lang : {"c", "python"}
    precision : {"double", "single"}
    files : dict of str to str
        File name -> text.
    controllers : tuple of str
    warnings : tuple of str
    """

    prefix: str
    lang: str
    precision: str
    files: dict
    controllers: tuple
    warnings: tuple = field(default=())


def _comment_text(text: str) -> str:
    """Text safe inside a one-line comment of C or Python: no control characters,
    no comment terminator, no trigraph."""
    text = "".join(ch if ch.isprintable() else " " for ch in str(text))
    text = text.replace("*/", "* /").replace("/*", "/ *").replace("??", "? ?")
    return text.replace("\\", "/")


def _plant_source(plant) -> str:
    path = Path(plant.file)
    try:
        digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
        return f"{plant.file} (sha256 {digest}...)"
    except OSError:
        return str(plant.file)


def _describe_head(plant, precision: str) -> list[str]:
    """The first documentation lines of every export: the plant, the source, dt, precision, the states."""
    unit = plant.unit
    lines = [
        f"Plant: {plant.name}" + (f" - {plant.description}" if plant.description else ""),
        f"Generated by dtnmpc {__version__} from {_plant_source(plant)}.",
        "Do not edit: regenerate with `dtnmpc export` after changing the plant file.",
        "",
        f"Designed for the sampling time dt = {float(plant.spec.simulation.dt):g} s: call the law once per sample.",
        f"Arithmetic: {precision} precision.",
        "",
        "State x (x_prev in the same order):",
    ]
    for i, s in enumerate(plant.state_names):
        lines.append(f"  x[{i}] = {s}" + (f" [{unit(s)}]" if unit(s) else ""))
    return lines


def _describe(plant, laws: dict, precision: str) -> list[str]:
    """The documentation lines shared by the C header and the Python module."""
    if plant.is_mimo:
        return _describe_mimo(plant, laws, precision)
    unit = plant.unit
    lines = _describe_head(plant, precision)
    lines.append("Input u:")
    lines.append(f"  u[0] = {plant.input_name}" + (f" [{unit(plant.input_name)}]"
                                                    if unit(plant.input_name) else ""))
    out_unit = plant.unit(plant.output_name)
    h_text = sp.sstr(plant.h)
    lines.append(f"Output y = {plant.output_name}" + (f" = {h_text}" if h_text != plant.output_name else "")
                 + (f" [{out_unit}]" if out_unit else ""))
    ref = plant.reference.subs(plant.nominal_substitutions())
    ref_text = f"{float(ref):.17g}" if ref.is_number else sp.sstr(ref, full_prec=False)
    lines.append(f"Reference w(t) = {ref_text} (it and its derivatives are compiled in).")
    if plant.u_min is None and plant.u_max is None:
        lines.append("Input limits: none.")
    else:
        lo = "-inf" if plant.u_min is None else f"{plant.u_min:.17g}"
        hi = "+inf" if plant.u_max is None else f"{plant.u_max:.17g}"
        lines.append(f"Input limits, applied inside: [{lo}, {hi}].")
    for name, (law, form) in laws.items():
        if name == "dtnmpc":
            tun = plant.spec.controllers.dtnmpc
            lines.append(f"DT-NMPC (law 20): Ty = {float(tun.Ty):g}, lambda = {float(tun.lambda_):g}, "
                         f"kh = {int(tun.kh)}, Rbar = {float(tun.Rbar):g}, lie = {tun.lie}, "
                         f"relative degree {law.relative_degree}.")
        else:
            gains = ", ".join(f"{g:.6g}" for g in law.design.gains)
            lines.append(f"FLC (law 5): gains k_0..k_{law.relative_degree - 1} = [{gains}], "
                         f"relative degree {law.relative_degree}.")
    first = next(iter(laws.values()))[1]
    tol = singular_tol(precision)
    lines += [
        "",
        "Return code: 0 u written; 1 the decoupling term L_g L_f^(rho-1) h is singular at x",
        f"(|dec| <= {tol:.3g} |dec(x0)| = {tol * abs(first.dec_x0):.6g}, or its sign "
        "differs from the sign at the file's x0), u left unchanged;",
        "2 the law is not finite at x (outside the model's domain), u left unchanged.",
    ]
    return [_comment_text(line) for line in lines]


def _numbers(value) -> str:
    """A tuning value of one number or one per channel, as the file writes it."""
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(f"{float(v):g}" for v in value) + "]"
    return f"{float(value):g}"


def _describe_mimo(plant, laws: dict, precision: str) -> list[str]:
    """:func:`_describe` for a square plant of m > 1 inputs and outputs."""
    unit = plant.unit
    m = plant.m
    lines = _describe_head(plant, precision)
    lines.append(f"Inputs u ({m}; u_d in the same order), with the limits applied inside:")
    for j, name in enumerate(plant.input_names):
        lo, hi = plant.u_lower[j], plant.u_upper[j]
        limits = ("no limits" if lo is None and hi is None else
                  f"limits [{'-inf' if lo is None else f'{lo:.17g}'}, {'+inf' if hi is None else f'{hi:.17g}'}]")
        lines.append(f"  u[{j}] = {name}" + (f" [{unit(name)}]" if unit(name) else "") + f", {limits}")
    lines.append("Outputs y and references w(t) (compiled in, with their derivatives):")
    subs = plant.nominal_substitutions()
    for i, (name, h, ref) in enumerate(zip(plant.output_names, plant.outputs, plant.references)):
        out_unit = unit(name)
        h_text = sp.sstr(h)
        ref = ref.subs(subs)
        ref_text = f"{float(ref):.17g}" if ref.is_number else sp.sstr(ref, full_prec=False)
        lines.append(f"  y[{i}] = {name}" + (f" = {h_text}" if h_text != name else "")
                     + (f" [{out_unit}]" if out_unit else "") + f", w = {ref_text}")
    for name, (law, form) in laws.items():
        if name == "dtnmpc":
            tun = plant.spec.controllers.dtnmpc
            lines.append(f"DT-NMPC (law 20, T_hat block diagonal): Ty = {_numbers(tun.Ty)}, "
                         f"lambda = {float(tun.lambda_):g}, kh = {int(tun.kh)}, Rbar = {_numbers(tun.Rbar)}, "
                         f"lie = {tun.lie}, relative degrees [{', '.join(str(len(r) - 1) for r in law.design.T_y)}].")
        else:
            gains = "; ".join(", ".join(f"{g:.6g}" for g in row) for row in law.design.gains)
            lines.append(f"FLC (law 5, u = A(x)^-1 (v - b(x))): gains per output [{gains}], "
                         f"relative degrees [{', '.join(str(len(r)) for r in law.design.gains)}].")
    first = next(iter(laws.values()))[1]
    tol = singular_tol(precision)
    lines += [
        "",
        "Return code: 0 u written; 1 the decoupling matrix A(x) is singular at x:",
        f"|det A(x)| <= {tol:.3g} |det A(x0)| = {tol * abs(first.dec_x0):.6g}, or det A(x) has the",
        "other sign than at the file's x0 (it vanished on the way); u left unchanged.",
        "This is the simulator's test with x0 the file's initial state compiled in (a stateless",
        "function cannot know where the run started): a loop started where det A has the",
        "other sign than at the file's x0 is refused here although the simulator, started",
        "there, would run it. 2 the law is not finite at x (outside the model's domain, or",
        "a non-finite A(x)), u left unchanged.",
    ]
    return [_comment_text(line) for line in lines]


def _u_d_value(plant, laws: dict):
    """The steady-state input at the file's constant reference (0 when none); m floats for m > 1."""
    if plant.is_mimo:
        return _u_d_values(plant, laws)
    if "dtnmpc" in laws:
        law = laws["dtnmpc"][0]
        return 0.0 if law.quasi_static else float(law.u_d)
    if not plant.reference_is_constant:
        return 0.0
    from .equilibrium import find_equilibrium
    w = float(plant.reference.subs(plant.nominal_substitutions()))
    eq = find_equilibrium(plant, w)
    return 0.0 if eq is None else float(eq[1])


def _u_d_values(plant, laws: dict) -> list:
    """:func:`_u_d_value` for m > 1 inputs."""
    import numpy as np
    m = plant.m
    if "dtnmpc" in laws:
        law = laws["dtnmpc"][0]
        return [0.0] * m if law.quasi_static else [float(v) for v in np.ravel(law.u_d)]
    if not plant.reference_is_constant:
        return [0.0] * m
    from .equilibrium import find_equilibrium
    subs = plant.nominal_substitutions()
    eq = find_equilibrium(plant, np.array([float(r.subs(subs)) for r in plant.references]))
    return [0.0] * m if eq is None else [float(v) for v in np.ravel(eq[1])]


def _check_printed(printer, law_name: str, lang: str) -> None:
    if printer.unsupported:
        names = ", ".join(sorted(str(f) for f in printer.unsupported))
        hint = (" (the derivative of sign(); a Lie derivative through sign() is not defined)"
                if "DiracDelta" in names else "")
        raise NotExportable(f"the {law_name} law uses {names}{hint}, which has no equivalent in "
                            f"{lang}; it cannot be exported")


def _c_function(prefix: str, form: LawForm, plant, printer) -> str:
    """The C definition of one law."""
    real_t = "float" if printer.single else "double"
    fabs = "fabsf" if printer.single else "fabs"
    lit = printer._literal
    if form.name == "dtnmpc":
        sig = (f"int {prefix}_dtnmpc({real_t} t, const {real_t} x[{prefix}_NX], "
               f"const {real_t} x_prev[{prefix}_NX], const {real_t} u_d[{prefix}_NU], "
               f"{real_t} u[{prefix}_NU])")
        params = [("t", form.t), ("x_prev", None), ("u_d", form.ud)]
    else:
        sig = f"int {prefix}_flc({real_t} t, const {real_t} x[{prefix}_NX], {real_t} u[{prefix}_NU])"
        params = [("t", form.t)]
    body: list[str] = []
    used_prev = any(form.uses(s) for s in form.xp)
    for pname, sym in params:
        if (pname == "x_prev" and not used_prev) or (sym is not None and not form.uses(sym)):
            body.append(f"(void){pname};")
    for i, s in enumerate(form.x):
        if form.uses(s):
            body.append(f"const {real_t} {s} = x[{i}]; /* {_comment_text(plant.state_names[i])} */")
    if form.name == "dtnmpc":
        for i, s in enumerate(form.xp):
            if form.uses(s):
                body.append(f"const {real_t} {s} = x_prev[{i}];")
        if form.uses(form.ud):
            body.append(f"const {real_t} {form.ud} = u_d[0];")

    def assign(temps):
        for s, e in temps:
            ctype = "int" if isinstance(e, sp.logic.boolalg.Boolean) else real_t
            body.append(f"const {ctype} {s} = {printer.doprint(e)};")

    first = form.needed([form.decoupling])
    assign(first)
    body.append(f"const {real_t} dec = {printer.doprint(form.decoupling)};")
    threshold = singular_tol("single" if printer.single else "double") * abs(form.dec_x0)
    sign_test = "!(dec > 0)" if form.dec_x0 > 0 else "(dec > 0)"
    body.append("/* singular: vanished here, or changed sign since x0 (it vanished on the way) */")
    body.append(f"if ({fabs}(dec) <= {lit(threshold)} || {sign_test}) return 1;")
    assign(form.needed([form.u], known={s for s, _ in first}))
    body.append(f"{real_t} v = {printer.doprint(form.u)};")
    body.append("if (!isfinite(v)) return 2;")
    if plant.u_min is not None:
        body.append(f"if (v < {lit(plant.u_min)}) v = {lit(plant.u_min)};")
    if plant.u_max is not None:
        body.append(f"{'else ' if plant.u_min is not None else ''}if (v > {lit(plant.u_max)}) "
                    f"v = {lit(plant.u_max)};")
    body.append("u[0] = v;")
    body.append("return 0;")
    _check_printed(printer, form.name, "C99")
    return sig + "\n{\n" + "\n".join("    " + line for line in body) + "\n}\n"


def _c_function_mimo(prefix: str, form: LawForm, plant, printer) -> str:
    """The C definition of one law of m > 1 inputs: its pieces (the simulator's CSE form), then
    the numeric assembly of :mod:`dtnmpc_cli.controllers.assembly`, operation for operation.

    For m = 2 the assembly is written out (Cramer's rule, as the simulator's); for m > 2 it
    calls the file's static ``P_det`` and ``P_solve`` (Gaussian elimination with partial
    pivoting, on stack arrays), the simulator's ``det_small`` and ``solve_small_dense``.
    """
    real_t = "float" if printer.single else "double"
    fabs = "fabsf" if printer.single else "fabs"
    lit = printer._literal
    m = form.m
    zero = lit(0.0)
    if form.name == "dtnmpc":
        sig = (f"int {prefix}_dtnmpc({real_t} t, const {real_t} x[{prefix}_NX], "
               f"const {real_t} x_prev[{prefix}_NX], const {real_t} u_d[{prefix}_NU], "
               f"{real_t} u[{prefix}_NU])")
    else:
        sig = f"int {prefix}_flc({real_t} t, const {real_t} x[{prefix}_NX], {real_t} u[{prefix}_NU])"
    body: list[str] = []
    if not form.uses(form.t):
        body.append("(void)t;")
    if form.name == "dtnmpc" and not any(form.uses(s) for s in form.xp):
        body.append("(void)x_prev;")
    for i, s in enumerate(form.x):
        if form.uses(s):
            body.append(f"const {real_t} {s} = x[{i}]; /* {_comment_text(plant.state_names[i])} */")
    if form.name == "dtnmpc":
        for i, s in enumerate(form.xp):
            if form.uses(s):
                body.append(f"const {real_t} {s} = x_prev[{i}];")
        for j, s in enumerate(form.uds):  # the assembly always reads u_d
            body.append(f"const {real_t} {s} = u_d[{j}];")

    known: set = set()

    def assign(exprs):
        for s, e in form.needed(exprs, known=known):
            ctype = "int" if isinstance(e, sp.logic.boolalg.Boolean) else real_t
            body.append(f"const {ctype} {s} = {printer.doprint(e)};")
            known.add(s)

    A = [[f"A_{i}_{j}" for j in range(m)] for i in range(m)]
    a_pieces = list(form.pieces[:m * m])
    rest = list(form.pieces[m * m:])
    assign(a_pieces)
    for k, e in enumerate(a_pieces):
        body.append(f"const {real_t} {A[k // m][k % m]} = {printer.doprint(e)};")
    body.append("/* A(x) not finite: outside the model's domain */")
    body.append("if (!(" + " && ".join(f"isfinite({a})" for row in A for a in row) + ")) return 2;")
    if m == 2:
        body.append(f"const {real_t} det = A_0_0 * A_1_1 - A_0_1 * A_1_0;")
    else:
        body.append(f"{real_t} M[{prefix}_NU][{prefix}_NU];")
        body.append(f"{real_t} det;")
        for i in range(m):
            for j in range(m):
                body.append(f"M[{i}][{j}] = {A[i][j]};")
        body.append(f"det = {prefix}_det(M);")
    threshold = singular_tol("single" if printer.single else "double") * abs(form.dec_x0)
    sign_test = "!(det > 0)" if form.dec_x0 > 0 else "(det > 0)"
    body.append("/* singular: det A vanished here, or changed sign since x0 (it vanished on the way) */")
    body.append(f"if ({fabs}(det) <= {lit(threshold)} || {sign_test}) return 1;")
    assign(rest)
    names = ([f"s_{i}" for i in range(m)] if form.name == "dtnmpc"
             else [f"v_{i}" for i in range(m)] + [f"b_{i}" for i in range(m)])
    for name, e in zip(names, rest):
        body.append(f"const {real_t} {name} = {printer.doprint(e)};")
    out = [f"w_{j}" for j in range(m)]
    if form.name == "dtnmpc":
        d, lam_r = form.weights
        dl = [lit(float(v)) for v in d]
        ll = [lit(float(v)) for v in lam_r]
        ud = [str(s) for s in form.uds]
        if m == 2:  # the simulator's unrolled form (assembly.dtnmpc_assembly, m == 2)
            body += [
                f"const {real_t} e_0 = s_0 + {dl[0]} * (A_0_0 * {ud[0]} + A_0_1 * {ud[1]});",
                f"const {real_t} e_1 = s_1 + {dl[1]} * (A_1_0 * {ud[0]} + A_1_1 * {ud[1]});",
                f"const {real_t} r_0 = A_0_0 * e_0 + A_1_0 * e_1;",
                f"const {real_t} r_1 = A_0_1 * e_0 + A_1_1 * e_1;",
                f"const {real_t} n_00 = A_0_0 * {dl[0]} * A_0_0 + A_1_0 * {dl[1]} * A_1_0 + {ll[0]};",
                f"const {real_t} n_01 = A_0_0 * {dl[0]} * A_0_1 + A_1_0 * {dl[1]} * A_1_1;",
                f"const {real_t} n_11 = A_0_1 * {dl[0]} * A_0_1 + A_1_1 * {dl[1]} * A_1_1 + {ll[1]};",
                f"const {real_t} det_n = n_00 * n_11 - n_01 * n_01;",
                "if (det_n == 0) return 2;",
                f"{real_t} w_0 = {ud[0]} - (n_11 * r_0 - n_01 * r_1) / det_n;",
                f"{real_t} w_1 = {ud[1]} - (n_00 * r_1 - n_01 * r_0) / det_n;",
            ]
        else:  # the simulator's general form: N delta = rhs, u = u_d - delta
            body.append(f"{real_t} N[{prefix}_NU][{prefix}_NU], rhs[{prefix}_NU], delta[{prefix}_NU];")
            for i in range(m):
                au = " + ".join(f"{A[i][j]} * {ud[j]}" for j in range(m))
                body.append(f"const {real_t} e_{i} = s_{i} + {dl[i]} * ({zero} + {au});")
            for j in range(m):
                body.append(f"rhs[{j}] = {zero} + " + " + ".join(f"{A[i][j]} * e_{i}" for i in range(m)) + ";")
            for j in range(m):
                for k in range(m):
                    terms = " + ".join(f"{A[i][j]} * {dl[i]} * {A[i][k]}" for i in range(m))
                    body.append(f"N[{j}][{k}] = ({zero} + {terms}) + {ll[j] if j == k else zero};")
            body.append(f"if ({prefix}_solve(N, rhs, delta) != 0) return 2;")
            for j in range(m):
                body.append(f"{real_t} w_{j} = {ud[j]} - delta[{j}];")
    else:
        if m == 2:  # Cramer's rule, the simulator's unrolled form (assembly.flc_assembly, m == 2)
            body += [
                f"const {real_t} r_0 = v_0 - b_0;",
                f"const {real_t} r_1 = v_1 - b_1;",
                f"{real_t} w_0 = (A_1_1 * r_0 - A_0_1 * r_1) / det;",
                f"{real_t} w_1 = (A_0_0 * r_1 - A_1_0 * r_0) / det;",
            ]
        else:
            body.append(f"{real_t} rhs[{prefix}_NU], sol[{prefix}_NU];")
            for i in range(m):
                body.append(f"rhs[{i}] = v_{i} - b_{i};")
            body.append(f"if ({prefix}_solve(M, rhs, sol) != 0) return 2;")
            for j in range(m):
                body.append(f"{real_t} w_{j} = sol[{j}];")
    body.append("if (!(" + " && ".join(f"isfinite({w})" for w in out) + ")) return 2;")
    body.append("/* each input to its own limits */")
    for j, w in enumerate(out):
        lo, hi = plant.u_lower[j], plant.u_upper[j]
        if lo is not None:
            body.append(f"if ({w} < {lit(lo)}) {w} = {lit(lo)};")
        if hi is not None:
            body.append(f"{'else ' if lo is not None else ''}if ({w} > {lit(hi)}) {w} = {lit(hi)};")
    for j, w in enumerate(out):
        body.append(f"u[{j}] = {w};")
    body.append("return 0;")
    _check_printed(printer, form.name, "C99")
    return sig + "\n{\n" + "\n".join("    " + line for line in body) + "\n}\n"


def _c_small_linear_algebra(prefix: str, real_t: str, fabs: str) -> str:
    """Static m x m determinant and solve for m > 2 inputs: the simulator's ``det_small`` and
    ``solve_small_dense`` (Gaussian elimination with partial pivoting), on stack arrays."""
    n = f"{prefix}_NU"
    return f"""/* det of a (copied): elimination with partial pivoting (the simulator's det_small) */
static {real_t} {prefix}_det({real_t} a_in[{n}][{n}])
{{
    {real_t} a[{n}][{n}];
    {real_t} det = 1;
    int r, c, k;
    for (r = 0; r < {n}; ++r)
        for (c = 0; c < {n}; ++c)
            a[r][c] = a_in[r][c];
    for (c = 0; c < {n}; ++c) {{
        int p = c;
        for (r = c + 1; r < {n}; ++r)
            if ({fabs}(a[r][c]) > {fabs}(a[p][c])) p = r;
        if (a[p][c] == 0) return 0;
        if (p != c) {{
            for (k = 0; k < {n}; ++k) {{
                const {real_t} tmp = a[c][k];
                a[c][k] = a[p][k];
                a[p][k] = tmp;
            }}
            det = -det;
        }}
        det *= a[c][c];
        for (r = c + 1; r < {n}; ++r) {{
            const {real_t} f = a[r][c] / a[c][c];
            for (k = c; k < {n}; ++k)
                a[r][k] -= f * a[c][k];
        }}
    }}
    return det;
}}

/* x with a x = b (a, b copied): elimination with partial pivoting (the simulator's
   solve_small_dense); returns 1, x untouched, when a pivot is exactly zero */
static int {prefix}_solve({real_t} a_in[{n}][{n}], const {real_t} b[{n}], {real_t} x[{n}])
{{
    {real_t} a[{n}][{n} + 1];
    {real_t} sol[{n}];
    int i, c, k;
    for (i = 0; i < {n}; ++i) {{
        for (c = 0; c < {n}; ++c)
            a[i][c] = a_in[i][c];
        a[i][{n}] = b[i];
    }}
    for (c = 0; c < {n}; ++c) {{
        int p = c;
        {real_t} best = {fabs}(a[c][c]);
        for (i = c + 1; i < {n}; ++i) {{
            const {real_t} v = {fabs}(a[i][c]);
            if (v > best) {{
                best = v;
                p = i;
            }}
        }}
        if (best == 0) return 1;
        if (p != c) {{
            for (k = 0; k <= {n}; ++k) {{
                const {real_t} tmp = a[c][k];
                a[c][k] = a[p][k];
                a[p][k] = tmp;
            }}
        }}
        {{
            const {real_t} inv = 1 / a[c][c];
            for (i = c + 1; i < {n}; ++i) {{
                const {real_t} f = a[i][c] * inv;
                if (f != 0)
                    for (k = c + 1; k <= {n}; ++k)
                        a[i][k] -= f * a[c][k];
            }}
        }}
    }}
    for (i = {n} - 1; i >= 0; i -= 1) {{
        {real_t} s = a[i][{n}];
        for (k = i + 1; k < {n}; ++k)
            s -= a[i][k] * sol[k];
        sol[i] = s / a[i][i];
    }}
    for (i = 0; i < {n}; ++i)
        x[i] = sol[i];
    return 0;
}}
"""


def _c_files(prefix: str, plant, laws: dict, precision: str, u_d: float) -> dict:
    single = precision == "single"
    real_t = "float" if single else "double"
    printer = CLawPrinter(single=single)
    doc = _describe(plant, laws, precision)
    guard = f"DTNMPC_{prefix.upper()}_CONTROLLER_H"
    h = ["/*", *(f" * {line}".rstrip() for line in doc), " */",
         f"#ifndef {guard}", f"#define {guard}", "",
         "#ifdef __cplusplus", 'extern "C" {', "#endif", "",
         f"#define {prefix}_NX  {plant.n}   /* number of states */",
         f"#define {prefix}_NU  {plant.m}   /* number of inputs */",
         f"#define {prefix}_DT  {printer._literal(float(plant.spec.simulation.dt))}   "
         "/* sampling time the law was designed for, s */", "",
         "/* steady-state input at the file's constant reference (zeros if none): pass it as",
         "   u_d, or your own u_d(t) for a reference that varies in time */",
         f"extern const {real_t} {prefix}_U_D[{prefix}_NU];", ""]
    if "dtnmpc" in laws:
        h += ["/* DT-NMPC, law (20). t: time, s (the reference w(t) is compiled in); x: the state",
              "   now; x_prev: the state at the previous sample (pass x at the first sample);",
              "   u_d: the steady-state input; u: written on return 0. */",
              f"int {prefix}_dtnmpc({real_t} t, const {real_t} x[{prefix}_NX], "
              f"const {real_t} x_prev[{prefix}_NX],",
              f"{' ' * (len(prefix) + 12)}const {real_t} u_d[{prefix}_NU], {real_t} u[{prefix}_NU]);", ""]
    if "flc" in laws:
        h += ["/* FLC, law (5). t: time, s; x: the state now; u: written on return 0. */",
              f"int {prefix}_flc({real_t} t, const {real_t} x[{prefix}_NX], {real_t} u[{prefix}_NU]);", ""]
    h += ["#ifdef __cplusplus", "}", "#endif", "", f"#endif /* {guard} */", ""]
    c = ["/*", f" * {prefix}_controller.c: the laws of {_comment_text(plant.name)}, generated by "
         f"dtnmpc {__version__}.", " * See {prefix}_controller.h for the interface. Pure C99, "
         "<math.h> only, no allocation, no mutable state.".replace("{prefix}", prefix), " */",
         "#include <math.h>", f'#include "{prefix}_controller.h"', "",
         f"const {real_t} {prefix}_U_D[{prefix}_NU] = "
         f"{{{', '.join(printer._literal(v) for v in (u_d if plant.is_mimo else [u_d]))}}};", ""]
    if plant.m > 2:
        c.append(_c_small_linear_algebra(prefix, real_t, "fabsf" if single else "fabs"))
    for name in ("dtnmpc", "flc"):
        if name in laws:
            make = _c_function_mimo if plant.is_mimo else _c_function
            c.append(make(prefix, laws[name][1], plant, printer))
    return {f"{prefix}_controller.h": "\n".join(h), f"{prefix}_controller.c": "\n".join(c)}


def _python_function(prefix: str, form: LawForm, plant) -> str:
    printer = PythonLawPrinter()
    if form.name == "dtnmpc":
        head = [f"def {prefix}_dtnmpc(t, x, x_prev, u_d):",
                '    """DT-NMPC, law (20): (code, u) at time t, state x, previous state x_prev',
                "    (pass x at the first sample) and steady-state input u_d (a sequence of",
                f'    {prefix}_NU floats). u is a tuple of {prefix}_NU floats, or None when code != 0."""']
    else:
        head = [f"def {prefix}_flc(t, x):",
                '    """FLC, law (5): (code, u) at time t and state x. u is a tuple of',
                f'    {prefix}_NU floats, or None when code != 0."""']
    body = []
    for i, s in enumerate(form.x):
        if form.uses(s):
            body.append(f"{s} = float(x[{i}])  # {_comment_text(plant.state_names[i])}")
    if form.name == "dtnmpc":
        for i, s in enumerate(form.xp):
            if form.uses(s):
                body.append(f"{s} = float(x_prev[{i}])")
        if form.uses(form.ud):
            body.append(f"{form.ud} = float(u_d[0])")
    if form.uses(form.t):
        body.append("t = float(t)")
    first = form.needed([form.decoupling])
    if first or not form.decoupling.is_number:
        body.append("try:")
        for s, e in first:
            body.append(f"    {s} = {printer.doprint(e)}")
        body.append(f"    dec = {printer.doprint(form.decoupling)}")
        body.append("except (ValueError, ZeroDivisionError, OverflowError):")
        body.append("    return 2, None")
    else:
        body.append(f"dec = {printer.doprint(form.decoupling)}")
    sign_test = "not (dec > 0)" if form.dec_x0 > 0 else "(dec > 0)"
    body.append("# singular: vanished here, or changed sign since x0 (it vanished on the way)")
    body.append(f"if abs(dec) <= {SINGULAR_TOL * abs(form.dec_x0)!r} or {sign_test}:")
    body.append("    return 1, None")
    body.append("try:")
    for s, e in form.needed([form.u], known={s for s, _ in first}):
        body.append(f"    {s} = {printer.doprint(e)}")
    body.append(f"    v = {printer.doprint(form.u)}")
    body.append("except (ValueError, ZeroDivisionError, OverflowError):")
    body.append("    return 2, None")
    body.append("if not math.isfinite(v):")
    body.append("    return 2, None")
    if plant.u_min is not None:
        body.append(f"if v < {float(plant.u_min)!r}:")
        body.append(f"    v = {float(plant.u_min)!r}")
    if plant.u_max is not None:
        body.append(f"{'elif' if plant.u_min is not None else 'if'} v > {float(plant.u_max)!r}:")
        body.append(f"    v = {float(plant.u_max)!r}")
    body.append("return 0, (v,)")
    _check_printed(printer, form.name, "Python's math module")
    return "\n".join(head + ["    " + line for line in body]) + "\n"


def _python_function_mimo(prefix: str, form: LawForm, plant) -> str:
    """The Python definition of one law of m > 1 inputs: :func:`_c_function_mimo`'s steps, in
    the same order and with the same operations (the simulator's pieces and assembly), on
    Python floats; a math-domain error (``sqrt`` of a negative, a division by zero) is code 2,
    as the simulator's domain error."""
    printer = PythonLawPrinter()
    m = form.m
    if form.name == "dtnmpc":
        head = [f"def {prefix}_dtnmpc(t, x, x_prev, u_d):",
                '    """DT-NMPC, law (20): (code, u) at time t, state x, previous state x_prev',
                f"    (pass x at the first sample) and steady-state inputs u_d ({prefix}_NU floats).",
                f'    u is a tuple of {prefix}_NU floats, or None when code != 0."""']
    else:
        head = [f"def {prefix}_flc(t, x):",
                '    """FLC, law (5): (code, u) at time t and state x. u is a tuple of',
                f'    {prefix}_NU floats, or None when code != 0."""']
    body: list[str] = []
    for i, s in enumerate(form.x):
        if form.uses(s):
            body.append(f"{s} = float(x[{i}])  # {_comment_text(plant.state_names[i])}")
    if form.name == "dtnmpc":
        for i, s in enumerate(form.xp):
            if form.uses(s):
                body.append(f"{s} = float(x_prev[{i}])")
        for j, s in enumerate(form.uds):  # the assembly always reads u_d
            body.append(f"{s} = float(u_d[{j}])")
    if form.uses(form.t):
        body.append("t = float(t)")
    known: set = set()

    def assign(exprs, out):
        for s, e in form.needed(exprs, known=known):
            out.append(f"    {s} = {printer.doprint(e)}")
            known.add(s)

    A = [[f"A_{i}_{j}" for j in range(m)] for i in range(m)]
    a_pieces = list(form.pieces[:m * m])
    rest = list(form.pieces[m * m:])
    block: list[str] = []
    assign(a_pieces, block)
    for k, e in enumerate(a_pieces):
        block.append(f"    {A[k // m][k % m]} = {printer.doprint(e)}")
    body += ["try:", *block, "except (ValueError, ZeroDivisionError, OverflowError):", "    return 2, None"]
    body.append("# A(x) not finite: outside the model's domain")
    body.append("if not (" + " and ".join(f"math.isfinite({a})" for row in A for a in row) + "):")
    body.append("    return 2, None")
    if m == 2:
        body.append("det = A_0_0 * A_1_1 - A_0_1 * A_1_0")
    else:
        body.append("M = [" + ", ".join("[" + ", ".join(row) + "]" for row in A) + "]")
        body.append("det = _det(M)")
    threshold = singular_tol("double") * abs(form.dec_x0)
    sign_test = "not (det > 0)" if form.dec_x0 > 0 else "(det > 0)"
    body.append("# singular: det A vanished here, or changed sign since x0 (it vanished on the way)")
    body.append(f"if abs(det) <= {threshold!r} or {sign_test}:")
    body.append("    return 1, None")
    block = []
    assign(rest, block)
    names = ([f"s_{i}" for i in range(m)] if form.name == "dtnmpc"
             else [f"v_{i}" for i in range(m)] + [f"b_{i}" for i in range(m)])
    for name, e in zip(names, rest):
        block.append(f"    {name} = {printer.doprint(e)}")
    out = [f"w_{j}" for j in range(m)]
    if form.name == "dtnmpc":
        d, lam_r = form.weights
        dl = [repr(float(v)) for v in d]
        ll = [repr(float(v)) for v in lam_r]
        ud = [str(q) for q in form.uds]
        if m == 2:  # the simulator's unrolled form (assembly.dtnmpc_assembly, m == 2)
            block += [f"    {line}" for line in (
                f"e_0 = s_0 + {dl[0]} * (A_0_0 * {ud[0]} + A_0_1 * {ud[1]})",
                f"e_1 = s_1 + {dl[1]} * (A_1_0 * {ud[0]} + A_1_1 * {ud[1]})",
                "r_0 = A_0_0 * e_0 + A_1_0 * e_1",
                "r_1 = A_0_1 * e_0 + A_1_1 * e_1",
                f"n_00 = A_0_0 * {dl[0]} * A_0_0 + A_1_0 * {dl[1]} * A_1_0 + {ll[0]}",
                f"n_01 = A_0_0 * {dl[0]} * A_0_1 + A_1_0 * {dl[1]} * A_1_1",
                f"n_11 = A_0_1 * {dl[0]} * A_0_1 + A_1_1 * {dl[1]} * A_1_1 + {ll[1]}",
                "det_n = n_00 * n_11 - n_01 * n_01",
                "if det_n == 0:",
                "    return 2, None",
                f"w_0 = {ud[0]} - (n_11 * r_0 - n_01 * r_1) / det_n",
                f"w_1 = {ud[1]} - (n_00 * r_1 - n_01 * r_0) / det_n")]
        else:  # the simulator's general form: N delta = rhs, u = u_d - delta
            for i in range(m):
                au = " + ".join(f"{A[i][j]} * {ud[j]}" for j in range(m))
                block.append(f"    e_{i} = s_{i} + {dl[i]} * (0.0 + {au})")
            rhs = ", ".join("0.0 + " + " + ".join(f"{A[i][j]} * e_{i}" for i in range(m)) for j in range(m))
            block.append(f"    rhs = [{rhs}]")
            rows = []
            for j in range(m):
                cells = []
                for k in range(m):
                    terms = " + ".join(f"{A[i][j]} * {dl[i]} * {A[i][k]}" for i in range(m))
                    cells.append(f"(0.0 + {terms}) + {ll[j] if j == k else '0.0'}")
                rows.append("[" + ", ".join(cells) + "]")
            block.append("    N = [" + ", ".join(rows) + "]")
            block.append("    delta = _solve(N, rhs)")
            block += [f"    w_{j} = {ud[j]} - delta[{j}]" for j in range(m)]
    else:
        if m == 2:  # Cramer's rule, the simulator's unrolled form (assembly.flc_assembly, m == 2)
            block += ["    r_0 = v_0 - b_0", "    r_1 = v_1 - b_1",
                      "    w_0 = (A_1_1 * r_0 - A_0_1 * r_1) / det",
                      "    w_1 = (A_0_0 * r_1 - A_1_0 * r_0) / det"]
        else:
            block.append("    rhs = [" + ", ".join(f"v_{i} - b_{i}" for i in range(m)) + "]")
            block.append("    sol = _solve(M, rhs)")
            block += [f"    w_{j} = sol[{j}]" for j in range(m)]
    body += ["try:", *block, "except (ValueError, ZeroDivisionError, OverflowError):", "    return 2, None"]
    body.append("if not (" + " and ".join(f"math.isfinite({w})" for w in out) + "):")
    body.append("    return 2, None")
    body.append("# each input to its own limits")
    for j, w in enumerate(out):
        lo, hi = plant.u_lower[j], plant.u_upper[j]
        if lo is not None:
            body += [f"if {w} < {float(lo)!r}:", f"    {w} = {float(lo)!r}"]
        if hi is not None:
            body += [f"{'elif' if lo is not None else 'if'} {w} > {float(hi)!r}:", f"    {w} = {float(hi)!r}"]
    body.append("return 0, (" + ", ".join(out) + ")")
    _check_printed(printer, form.name, "Python's math module")
    return "\n".join(head + ["    " + line for line in body]) + "\n"


def _python_small_linear_algebra() -> str:
    """The m > 2 helpers of an exported Python module: the simulator's own ``det_small`` and
    ``solve_small_dense`` (their source, renamed ``_det`` and ``_solve``), so the module
    eliminates exactly as the simulator does. A singular matrix raises ZeroDivisionError,
    which the law's ``try`` turns into code 2."""
    import inspect

    from .controllers.assembly import det_small
    from .kernels import solve_small_dense
    return "\n\n\n".join(inspect.getsource(fn).replace(f"def {fn.__name__}(", f"def {name}(", 1).rstrip()
                          for fn, name in ((det_small, "_det"), (solve_small_dense, "_solve")))


def _python_files(prefix: str, plant, laws: dict, u_d) -> dict:
    doc = _describe(plant, laws, "double")
    units = [plant.unit(s) for s in plant.state_names]
    inputs = tuple(plant.input_names) if plant.is_mimo else (plant.input_name,)
    u_ds = [float(v) for v in (u_d if plant.is_mimo else [u_d])]
    text = ["# " + line if line else "#" for line in doc]
    text += ["#", "# Needs only the standard library's math module (MicroPython works too).", "",
             "import math", "",
             f"{prefix}_NX = {plant.n}  # number of states",
             f"{prefix}_NU = {plant.m}  # number of inputs",
             f"{prefix}_DT = {float(plant.spec.simulation.dt)!r}  # sampling time the law was designed for, s",
             f"{prefix}_STATES = {tuple(plant.state_names)!r}",
             f"{prefix}_STATE_UNITS = {tuple(units)!r}",
             f"{prefix}_INPUTS = {inputs!r}",
             "# steady-state input at the file's constant reference (zeros if none)",
             f"{prefix}_U_D = ({', '.join(repr(v) for v in u_ds)},)", "", ""]
    if plant.m > 2:
        text += [_python_small_linear_algebra(), "", ""]
    make = _python_function_mimo if plant.is_mimo else _python_function
    for name in ("dtnmpc", "flc"):
        if name in laws:
            text.append(make(prefix, laws[name][1], plant))
            text.append("")
    return {f"{prefix}_controller.py": "\n".join(text).rstrip() + "\n"}


def export_laws(plant, laws: Sequence[CompiledLaw], lang: str = "c",
                precision: str = "double") -> ExportedCode:
    """Generate the source files of designed laws.

    Parameters
    ----------
    plant : SymbolicPlant
    laws : sequence of CompiledLaw
        Designed for ``plant`` (at most one per controller name).
    lang : {"c", "python"}
    precision : {"double", "single"}
        ``single`` writes float C code (C only).

    Returns
    -------
    ExportedCode

    Raises
    ------
    SpecError
        An unknown language or precision, or a law that cannot be exported
        (not single-input, a function with no equivalent in the target, a
        constant beyond the target's range); the message says why.
    """
    if lang not in LANGUAGES:
        raise SpecError(f"{parameter('lang')} {lang!r} is not one of {', '.join(LANGUAGES)}")
    if precision not in PRECISIONS:
        raise SpecError(f"{parameter('precision')} {precision!r} is not one of {', '.join(PRECISIONS)}")
    if lang == "python" and precision != "double":
        raise SpecError(f"{parameter('precision')} single is for {parameter('lang')} c (Python floats are double)")
    if not laws:
        raise AnalysisError("no law to export")
    prefix = c_identifier(plant.name)
    try:
        forms = {law.name: (law, law_form(law, plant.x0, precision)) for law in laws}
        u_d = _u_d_value(plant, forms)
        if lang == "c":
            files = _c_files(prefix, plant, forms, precision, u_d)
        else:
            files = _python_files(prefix, plant, forms, u_d)
    except NotImplementedError as exc:  # sympy's strict printers: a function with no equivalent
        func = str(exc).split(":")[-1].strip().splitlines()[0]
        hint = (" (the derivative of sign() in a discrete Lie derivative; use lie = \"exact\" or a "
                "smooth friction model such as tanh(x/eps))" if "DiracDelta" in func else "")
        raise SpecError(f"cannot export as {lang}: the law uses {func}{hint}, which has no "
                        "equivalent in the target", file=plant.file) from None
    except NotExportable as exc:
        raise SpecError(f"cannot export as {lang}: {exc}", file=plant.file) from None
    except ValueError as exc:  # a printer met something it cannot write (a constant beyond float)
        raise SpecError(f"cannot export as {lang} ({precision}): {exc}", file=plant.file) from None
    warnings = [w for law in laws for w in law.warnings]
    if any(law.quasi_static for law in laws):
        warnings.append("the reference varies in time: the DT-NMPC law's u_d is quasi-static in the "
                        f"simulator; {prefix}_U_D is zero and the caller supplies u_d(t)")
    return ExportedCode(prefix, lang, precision, files, tuple(forms), tuple(dict.fromkeys(warnings)))


def export_plant(source, lang: str = "c", controller: str = "both",
                 precision: str = "double") -> ExportedCode:
    """Load a plant file, design its laws and generate their code.

    Parameters
    ----------
    source : path or SymbolicPlant
    lang : {"c", "python"}
    controller : {"both", "dtnmpc", "flc"}
    precision : {"double", "single"}

    Returns
    -------
    ExportedCode

    Raises
    ------
    SpecError
        Bad input.
    AnalysisError
        When the relative degree is not defined (no law exists) or a law
        cannot be exported.
    """
    from .analysis import analyse
    from .pipeline import design, load_plant, resolve_controllers
    from .symbolic import SymbolicPlant
    if lang not in LANGUAGES:
        raise SpecError(f"{parameter('lang')} {lang!r} is not one of {', '.join(LANGUAGES)}")
    plant = source if isinstance(source, SymbolicPlant) else load_plant(source)
    names = resolve_controllers(plant, controller)
    analysis = analyse(plant)
    if analysis.failure is not None:
        raise AnalysisError(f"{plant.file}: no law to export: {analysis.failure}")
    laws = [design(analysis, name) for name in names]
    return export_laws(plant, laws, lang, precision)


def write_export(code: ExportedCode, out: str | os.PathLike) -> list[Path]:
    """Write the generated files into ``out`` (created if needed), each atomically.

    Returns
    -------
    list of pathlib.Path
        The paths written, in order.
    """
    from .output.files import atomic_write_text, check_out_dir, ensure_dir
    check_out_dir(out)
    folder = ensure_dir(out)
    return [atomic_write_text(folder / name, text) for name, text in code.files.items()]


# --------------------------------------------------------------------------- verification

def find_c_compiler() -> str | None:
    """The system C compiler: ``$CC``, else ``cc``, ``gcc`` or ``clang`` on the PATH."""
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def compile_c(c_file: str | os.PathLike, output: str | os.PathLike, *, cc: str | None = None,
              extra_flags: Sequence[str] = (), shared: bool = True) -> Path:
    """Compile an exported C file with :data:`STRICT_CFLAGS` (warnings are errors).

    Parameters
    ----------
    c_file : path
        ``P_controller.c`` (its header beside it), or a driver including it.
    output : path
        The shared library (or executable with ``shared=False``) to build.
    cc : str, optional
        Compiler (default :func:`find_c_compiler`).
    extra_flags : sequence of str

    Returns
    -------
    pathlib.Path

    Raises
    ------
    RuntimeError
        When there is no compiler or the compilation fails (with its messages).
    """
    cc = cc or find_c_compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set CC)")
    cmd = [cc, *STRICT_CFLAGS, *extra_flags]
    if shared:
        cmd += ["-shared", "-fPIC"]
    cmd += ["-o", str(output), str(c_file), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stdout}{proc.stderr}")
    return Path(output)


def load_c_laws(library: str | os.PathLike, prefix: str, n: int,
                precision: str = "double", m: int = 1) -> dict[str, Callable]:
    """Wrap the laws of a compiled shared library as Python callables.

    Parameters
    ----------
    library : path
    prefix : str
    n : int
        Number of states.
    precision : {"double", "single"}
    m : int
        Number of inputs.

    Returns
    -------
    dict
        ``{"dtnmpc": fn(t, x, x_prev, u_d) -> (code, u), "flc": fn(t, x) -> (code, u)}``
        for the laws the library defines; for one input ``u_d`` and ``u`` are floats,
        for m > 1 ``u_d`` is a sequence of m and ``u`` a list of m floats. ``u`` is
        NaN where the law left it unchanged.
    """
    lib = ctypes.CDLL(str(Path(library).resolve()))
    real_t = ctypes.c_float if precision == "single" else ctypes.c_double
    vec_n, vec_1 = real_t * n, real_t * 1
    out: dict[str, Callable] = {}
    if m > 1:
        return _load_c_laws_mimo(lib, prefix, real_t, vec_n, real_t * m, m)
    if hasattr(lib, f"{prefix}_dtnmpc"):
        f_dt = getattr(lib, f"{prefix}_dtnmpc")
        f_dt.restype = ctypes.c_int
        f_dt.argtypes = [real_t, vec_n, vec_n, vec_1, vec_1]

        def dtnmpc(t, x, x_prev, u_d):
            u = vec_1(math.nan)
            code = f_dt(t, vec_n(*x), vec_n(*x_prev), vec_1(float(u_d)), u)
            return code, float(u[0])
        out["dtnmpc"] = dtnmpc
    if hasattr(lib, f"{prefix}_flc"):
        f_flc = getattr(lib, f"{prefix}_flc")
        f_flc.restype = ctypes.c_int
        f_flc.argtypes = [real_t, vec_n, vec_1]

        def flc(t, x, x_prev=None, u_d=0.0):
            u = vec_1(math.nan)
            code = f_flc(t, vec_n(*x), u)
            return code, float(u[0])
        out["flc"] = flc
    out["_library"] = lib
    return out


def _load_c_laws_mimo(lib, prefix: str, real_t, vec_n, vec_m, m: int) -> dict[str, Callable]:
    """:func:`load_c_laws` for m > 1 inputs."""
    out: dict[str, Callable] = {}
    if hasattr(lib, f"{prefix}_dtnmpc"):
        f_dt = getattr(lib, f"{prefix}_dtnmpc")
        f_dt.restype = ctypes.c_int
        f_dt.argtypes = [real_t, vec_n, vec_n, vec_m, vec_m]

        def dtnmpc(t, x, x_prev, u_d):
            u = vec_m(*([math.nan] * m))
            code = f_dt(t, vec_n(*x), vec_n(*x_prev), vec_m(*map(float, u_d)), u)
            return code, [float(q) for q in u]
        out["dtnmpc"] = dtnmpc
    if hasattr(lib, f"{prefix}_flc"):
        f_flc = getattr(lib, f"{prefix}_flc")
        f_flc.restype = ctypes.c_int
        f_flc.argtypes = [real_t, vec_n, vec_m]

        def flc(t, x, x_prev=None, u_d=None):
            u = vec_m(*([math.nan] * m))
            code = f_flc(t, vec_n(*x), u)
            return code, [float(q) for q in u]
        out["flc"] = flc
    out["_library"] = lib
    return out


def load_python_laws(module_file: str | os.PathLike, prefix: str) -> dict[str, Callable]:
    """Import an exported Python module; same callables as :func:`load_c_laws`."""
    import importlib.util
    spec = importlib.util.spec_from_file_location(f"{prefix}_controller_{id(module_file)}",
                                                  str(module_file))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out: dict[str, Callable] = {"_module": module}
    m = int(getattr(module, f"{prefix}_NU", 1))
    if m > 1:
        nan = [math.nan] * m
        if hasattr(module, f"{prefix}_dtnmpc"):
            f_dt_m = getattr(module, f"{prefix}_dtnmpc")

            def dtnmpc_m(t, x, x_prev, u_d):
                code, u = f_dt_m(t, x, x_prev, u_d)
                return code, list(nan) if u is None else list(u)
            out["dtnmpc"] = dtnmpc_m
        if hasattr(module, f"{prefix}_flc"):
            f_flc_m = getattr(module, f"{prefix}_flc")

            def flc_m(t, x, x_prev=None, u_d=None):
                code, u = f_flc_m(t, x)
                return code, list(nan) if u is None else list(u)
            out["flc"] = flc_m
        return out
    if hasattr(module, f"{prefix}_dtnmpc"):
        f_dt = getattr(module, f"{prefix}_dtnmpc")

        def dtnmpc(t, x, x_prev, u_d):
            code, u = f_dt(t, x, x_prev, (u_d,))
            return code, math.nan if u is None else u[0]
        out["dtnmpc"] = dtnmpc
    if hasattr(module, f"{prefix}_flc"):
        f_flc = getattr(module, f"{prefix}_flc")

        def flc(t, x, x_prev=None, u_d=0.0):
            code, u = f_flc(t, x)
            return code, math.nan if u is None else u[0]
        out["flc"] = flc
    return out


class ExternalLaw:
    """A compiled law with an exported implementation in its place, for the simulator.

    :func:`dtnmpc_cli.simulate.simulate` calls ``law.function("math")(t, *x,
    *xp, u_d) -> [u, v, decoupling]``. This adapter answers with the external
    law's input; as the decoupling term it reports the law's value at x0 when
    the external code returned 0 (so the simulator's singular test passes)
    and 0 when it returned 1 (singular), and raises ValueError when it
    returned 2 (not finite: the simulator's domain error). Everything else
    (u_d profile, name, warnings) comes from the wrapped law.

    Parameters
    ----------
    law : CompiledLaw
    call : callable
        ``call(t, x, x_prev, u_d) -> (code, u)`` (from :func:`load_c_laws` or
        :func:`load_python_laws`).
    dec_x0 : float
        The decoupling term at x0 (:attr:`LawForm.dec_x0`).
    """

    def __init__(self, law: CompiledLaw, call: Callable, dec_x0: float):
        self._law = law
        n, m = law.layout.n, law.layout.m
        if m > 1:
            def fn(t, *args):  # [u_1..u_m, v_1..v_m, det A]
                x, xp, ud = args[:n], args[n:2 * n], args[2 * n:2 * n + m]
                code, u = call(t, x, xp, ud)
                if code == RC_SINGULAR:
                    return [math.nan] * (2 * m) + [0.0]
                if code != RC_OK:
                    raise ValueError("the exported law is not finite here")
                return list(u) + [math.nan] * m + [dec_x0]
            self._fn = fn
            return

        def fn(t, *args):
            x, xp, ud = args[:n], args[n:2 * n], args[2 * n]
            code, u = call(t, x, xp, ud)
            if code == RC_SINGULAR:
                return [math.nan, math.nan, 0.0]
            if code != RC_OK:
                raise ValueError("the exported law is not finite here")
            return [u, math.nan, dec_x0]
        self._fn = fn

    def function(self, module: str = "math") -> Callable:
        return self._fn

    def __getattr__(self, name):
        return getattr(self._law, name)
