"""The C99 emitter: a header and a source file computing the laws exactly as the simulator.

:func:`c_files` writes ``P_controller.h`` (the interface, documented by
:func:`~dtnmpc_cli.codegen.document.describe`) and ``P_controller.c`` (the laws,
printed from their :class:`~dtnmpc_cli.codegen.form.LawForm` by
:class:`~dtnmpc_cli.codegen.printers.CLawPrinter`), in double or single precision.
Pure C99, ``<math.h>`` only, no allocation, no mutable state.
"""

from __future__ import annotations

import sympy as sp

from .. import __version__
from ..controllers import CONTROLLERS, controller
from ..controllers.assembly import determinant_text
from .document import comment_text, describe
from .form import LawForm, singular_tol
from .printers import CLawPrinter, check_printed

__all__ = ["c_files"]


def _signature(prefix: str, name: str, history: bool, real_t: str) -> str:
    """The C signature of law ``name``: ``(t, x, x_prev, u_d, u)`` with history, else ``(t, x, u)``."""
    if history:
        return (f"int {prefix}_{name}({real_t} t, const {real_t} x[{prefix}_NX], "
                f"const {real_t} x_prev[{prefix}_NX], const {real_t} u_d[{prefix}_NU], "
                f"{real_t} u[{prefix}_NU])")
    return f"int {prefix}_{name}({real_t} t, const {real_t} x[{prefix}_NX], {real_t} u[{prefix}_NU])"


def _c_function(prefix: str, form: LawForm, plant, settings, printer) -> str:
    """The C definition of one law, for every number of inputs.

    A closed form (one input) prints the decoupling term, the singular test and the
    input from the one CSE form. Otherwise the pieces are printed (A(x) first, its
    determinant and the singular test, then the per-output terms) and the assembly's
    :meth:`~dtnmpc_cli.controllers.assembly.DtnmpcAssembly.program`, step for step the
    simulator's arithmetic (for m > 2 through the file's static ``P_det`` and ``P_solve``).
    """
    real_t = "float" if printer.single else "double"
    history = controller(form.name).export.history
    body: list[str] = _c_arguments(form, plant, history, real_t)
    if form.closed:
        body += _c_closed(form, settings, printer, real_t)
    else:
        body += _c_assembled(prefix, form, settings, printer, real_t)
    body.append("return 0;")
    check_printed(printer, form.name, "C99")
    return _signature(prefix, form.name, history, real_t) + "\n{\n" + "\n".join("    " + line for line in body) + "\n}\n"


def _c_arguments(form: LawForm, plant, history: bool, real_t: str) -> list[str]:
    """The unused arguments voided, then the state (and previous state, u_d) read into the code's names."""
    body = []
    if not form.uses(form.t):
        body.append("(void)t;")
    if history and not any(form.uses(s) for s in form.xp):
        body.append("(void)x_prev;")
    if history and not any(form.reads_steady_input(s) for s in form.uds):
        body.append("(void)u_d;")
    for array, i, s in form.read_arguments(history):
        note = f" /* {comment_text(plant.state_names[i])} */" if array == "x" else ""
        body.append(f"const {real_t} {s} = {array}[{i}];{note}")
    return body


def _c_closed(form: LawForm, settings, printer, real_t: str) -> list[str]:
    """The closed form's body: decoupling term, singular test, the input, its limits."""
    fabs = "fabsf" if printer.single else "fabs"
    lit = printer.literal
    body: list[str] = []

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
    lo, hi = settings.u_lower[0], settings.u_upper[0]
    if lo is not None:
        body.append(f"if (v < {lit(lo)}) v = {lit(lo)};")
    if hi is not None:
        body.append(f"{'else ' if lo is not None else ''}if (v > {lit(hi)}) v = {lit(hi)};")
    body.append("u[0] = v;")
    return body


def _c_assembled(prefix: str, form: LawForm, settings, printer, real_t: str) -> list[str]:
    """The assembled form's body: A(x), det A and the singular test, the per-output terms,
    the assembly's program, each input's limits."""
    fabs = "fabsf" if printer.single else "fabs"
    lit = printer.literal
    m = form.m
    body: list[str] = []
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
    declared = set()
    det = determinant_text(A)
    if det is not None:
        body.append(f"const {real_t} det = {det};")
    else:  # elimination on a copy: the simulator's det_small
        body.append(f"{real_t} M[{prefix}_NU][{prefix}_NU];")
        body.append(f"{real_t} det;")
        for i in range(m):
            for j in range(m):
                body.append(f"M[{i}][{j}] = {A[i][j]};")
        body.append(f"det = {prefix}_det(M);")
        declared.add("M")
    threshold = singular_tol("single" if printer.single else "double") * abs(form.dec_x0)
    sign_test = "!(det > 0)" if form.dec_x0 > 0 else "(det > 0)"
    body.append("/* singular: det A vanished here, or changed sign since x0 (it vanished on the way) */")
    body.append(f"if ({fabs}(det) <= {lit(threshold)} || {sign_test}) return 1;")
    assign(rest)
    names = form.assembly.piece_names()
    for name, e in zip(names, rest):
        body.append(f"const {real_t} {name} = {printer.doprint(e)};")
    steps = form.assembly.program(A, names, [str(s) for s in form.uds], "M", "det", lit)
    shapes = {"matrix": f"[{prefix}_NU][{prefix}_NU]", "vector": f"[{prefix}_NU]"}
    arrays = []  # the solves' arrays, declared first
    for step in steps:
        if step.kind == "solve":
            for name, shape in ((step.value[0], shapes["matrix"]), (step.value[1], shapes["vector"]),
                                (step.name, shapes["vector"])):
                if name not in declared:
                    arrays.append(name + shape)
                    declared.add(name)
    if arrays:
        body.append(f"{real_t} " + ", ".join(arrays) + ";")
    out = []
    for step in steps:
        if step.kind == "let":
            body.append(f"const {real_t} {step.name} = {step.value};")
        elif step.kind == "nonzero":
            body.append(f"if ({step.name} == 0) return 2;")
        elif step.kind == "vector":
            body += [f"{step.name}[{j}] = {entry};" for j, entry in enumerate(step.value)]
        elif step.kind == "matrix":
            body += [f"{step.name}[{j}][{k}] = {cell};" for j, row in enumerate(step.value)
                     for k, cell in enumerate(row)]
        elif step.kind == "solve":
            body.append(f"if ({prefix}_solve({step.value[0]}, {step.value[1]}, {step.name}) != 0) return 2;")
        else:  # an input
            body.append(f"{real_t} {step.name} = {step.value};")
            out.append(step.name)
    body.append("if (!(" + " && ".join(f"isfinite({w})" for w in out) + ")) return 2;")
    body.append("/* each input to its own limits */")
    for j, w in enumerate(out):
        lo, hi = settings.u_lower[j], settings.u_upper[j]
        if lo is not None:
            body.append(f"if ({w} < {lit(lo)}) {w} = {lit(lo)};")
        if hi is not None:
            body.append(f"{'else ' if lo is not None else ''}if ({w} > {lit(hi)}) {w} = {lit(hi)};")
    for j, w in enumerate(out):
        body.append(f"u[{j}] = {w};")
    return body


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


def c_files(prefix: str, plant, settings, laws: dict, precision: str, u_d: list,
            notes: list | None = None) -> dict:
    """The header and source file of the laws.

    Parameters
    ----------
    prefix : str
    plant : SymbolicPlant
    settings : PlantSettings
        The input limits (applied inside the law) and dt.
    laws : dict
        Law name -> (CompiledLaw, LawForm).
    precision : {"double", "single"}
    u_d : list of float, length m
        The steady-state input compiled in as ``P_U_D``.
    notes : list, optional
        Receives a warning when a constant had to be written as 0 (float has no number
        that small).

    Returns
    -------
    dict
        File name -> text.
    """
    single = precision == "single"
    real_t = "float" if single else "double"
    printer = CLawPrinter(single=single)
    doc = describe(plant, settings, laws, precision)
    guard = f"DTNMPC_{prefix.upper()}_CONTROLLER_H"
    h = ["/*", *(f" * {line}".rstrip() for line in doc), " */",
         f"#ifndef {guard}", f"#define {guard}", "",
         "#ifdef __cplusplus", 'extern "C" {', "#endif", "",
         f"#define {prefix}_NX  {plant.n}   /* number of states */",
         f"#define {prefix}_NU  {plant.m}   /* number of inputs */",
         f"#define {prefix}_DT  {printer.literal(float(settings.simulation.dt))}   "
         "/* sampling time the law was designed for, s */", "",
         "/* steady-state input at the file's constant reference (zeros if none): pass it as",
         "   u_d, or your own u_d(t) for a reference that varies in time */",
         f"extern const {real_t} {prefix}_U_D[{prefix}_NU];", ""]
    names = [name for name in CONTROLLERS if name in laws]  # the registry's order
    for name in names:
        interface = CONTROLLERS[name].export
        h += [line.replace("{P}", prefix) for line in interface.c_comment]
        head = f"int {prefix}_{name}("
        if interface.history:
            h += [f"{head}{real_t} t, const {real_t} x[{prefix}_NX], const {real_t} x_prev[{prefix}_NX],",
                  f"{' ' * len(head)}const {real_t} u_d[{prefix}_NU], {real_t} u[{prefix}_NU]);", ""]
        else:
            h += [f"{head}{real_t} t, const {real_t} x[{prefix}_NX], {real_t} u[{prefix}_NU]);", ""]
    h += ["#ifdef __cplusplus", "}", "#endif", "", f"#endif /* {guard} */", ""]
    c = ["/*", f" * {prefix}_controller.c: the laws of {comment_text(plant.name)}, generated by "
         f"dtnmpc {__version__}.", " * See {prefix}_controller.h for the interface. Pure C99, "
         "<math.h> only, no allocation, no mutable state.".replace("{prefix}", prefix), " */",
         "#include <math.h>", f'#include "{prefix}_controller.h"', "",
         f"const {real_t} {prefix}_U_D[{prefix}_NU] = "
         f"{{{', '.join(printer.literal(v) for v in u_d)}}};", ""]
    if plant.m > 2:
        c.append(_c_small_linear_algebra(prefix, real_t, "fabsf" if single else "fabs"))
    for name in names:
        c.append(_c_function(prefix, laws[name][1], plant, settings, printer))
    if printer.below_float_range and notes is not None:
        tiny = printer.below_float_range
        notes.append(f"single precision: {len(tiny)} constant(s) of the law below the float range (the "
                     f"largest {max(abs(v) for v in tiny):.3g}; float stops at 1.4e-45) are written as 0.0F: "
                     "round-off of a zero, or a model constant float cannot hold (then export in double, "
                     "or write the model in other units)")
    return {f"{prefix}_controller.h": "\n".join(h), f"{prefix}_controller.c": "\n".join(c)}


