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


def _c_function(prefix: str, form: LawForm, plant, printer) -> str:
    """The C definition of one law."""
    real_t = "float" if printer.single else "double"
    fabs = "fabsf" if printer.single else "fabs"
    lit = printer._literal
    history = controller(form.name).export.history
    sig = _signature(prefix, form.name, history, real_t)
    params = [("t", form.t), ("x_prev", None), ("u_d", form.ud)] if history else [("t", form.t)]
    body: list[str] = []
    used_prev = any(form.uses(s) for s in form.xp)
    for pname, sym in params:
        if (pname == "x_prev" and not used_prev) or (sym is not None and not form.uses(sym)):
            body.append(f"(void){pname};")
    for i, s in enumerate(form.x):
        if form.uses(s):
            body.append(f"const {real_t} {s} = x[{i}]; /* {comment_text(plant.state_names[i])} */")
    if history:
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
    check_printed(printer, form.name, "C99")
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
    history = controller(form.name).export.history
    sig = _signature(prefix, form.name, history, real_t)
    body: list[str] = []
    if not form.uses(form.t):
        body.append("(void)t;")
    if history and not any(form.uses(s) for s in form.xp):
        body.append("(void)x_prev;")
    for i, s in enumerate(form.x):
        if form.uses(s):
            body.append(f"const {real_t} {s} = x[{i}]; /* {comment_text(plant.state_names[i])} */")
    if history:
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
    names = ([f"s_{i}" for i in range(m)] if form.weights
             else [f"v_{i}" for i in range(m)] + [f"b_{i}" for i in range(m)])
    for name, e in zip(names, rest):
        body.append(f"const {real_t} {name} = {printer.doprint(e)};")
    out = [f"w_{j}" for j in range(m)]
    if form.weights:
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
    check_printed(printer, form.name, "C99")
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


def c_files(prefix: str, plant, laws: dict, precision: str, u_d: list) -> dict:
    """The header and source file of the laws.

    Parameters
    ----------
    prefix : str
    plant : SymbolicPlant
    laws : dict
        Law name -> (CompiledLaw, LawForm).
    precision : {"double", "single"}
    u_d : list of float, length m
        The steady-state input compiled in as ``P_U_D``.

    Returns
    -------
    dict
        File name -> text.
    """
    single = precision == "single"
    real_t = "float" if single else "double"
    printer = CLawPrinter(single=single)
    doc = describe(plant, laws, precision)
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
         f"{{{', '.join(printer._literal(v) for v in u_d)}}};", ""]
    if plant.m > 2:
        c.append(_c_small_linear_algebra(prefix, real_t, "fabsf" if single else "fabs"))
    for name in names:
        make = _c_function_mimo if plant.is_mimo else _c_function
        c.append(make(prefix, laws[name][1], plant, printer))
    return {f"{prefix}_controller.h": "\n".join(h), f"{prefix}_controller.c": "\n".join(c)}


