"""The Python emitter: one module, ``math`` only, computing the laws exactly as the simulator.

:func:`python_files` writes ``P_controller.py`` (MicroPython works too): the same
documentation as the C header (:func:`~dtnmpc_cli.codegen.document.describe`) and the
laws printed from their :class:`~dtnmpc_cli.codegen.form.LawForm` by
:class:`~dtnmpc_cli.codegen.printers.PythonLawPrinter`.
"""

from __future__ import annotations

from ..controllers import CONTROLLERS, controller
from ..kernels import SINGULAR_TOL
from .document import comment_text, describe
from .form import LawForm, singular_tol
from .printers import PythonLawPrinter, check_printed

__all__ = ["python_files"]


def _head(prefix: str, name: str, m: int) -> list[str]:
    """The ``def`` line and docstring of law ``name`` (the registry's export interface)."""
    interface = controller(name).export
    args = "t, x, x_prev, u_d" if interface.history else "t, x"
    doc = [line.replace("{P}", prefix) for line in
           (interface.python_doc if m == 1 else interface.python_doc_several)]
    doc[0] = '"""' + doc[0]
    doc[-1] += '"""'
    return [f"def {prefix}_{name}({args}):", *("    " + line for line in doc)]


def _python_function(prefix: str, form: LawForm, plant) -> str:
    printer = PythonLawPrinter()
    history = controller(form.name).export.history
    head = _head(prefix, form.name, 1)
    body = []
    for i, s in enumerate(form.x):
        if form.uses(s):
            body.append(f"{s} = float(x[{i}])  # {comment_text(plant.state_names[i])}")
    if history:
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
    check_printed(printer, form.name, "Python's math module")
    return "\n".join(head + ["    " + line for line in body]) + "\n"


def _python_function_mimo(prefix: str, form: LawForm, plant) -> str:
    """The Python definition of one law of m > 1 inputs: :func:`_c_function_mimo`'s steps, in
    the same order and with the same operations (the simulator's pieces and assembly), on
    Python floats; a math-domain error (``sqrt`` of a negative, a division by zero) is code 2,
    as the simulator's domain error."""
    printer = PythonLawPrinter()
    m = form.m
    history = controller(form.name).export.history
    head = _head(prefix, form.name, m)
    body: list[str] = []
    for i, s in enumerate(form.x):
        if form.uses(s):
            body.append(f"{s} = float(x[{i}])  # {comment_text(plant.state_names[i])}")
    if history:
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
    names = ([f"s_{i}" for i in range(m)] if form.weights
             else [f"v_{i}" for i in range(m)] + [f"b_{i}" for i in range(m)])
    for name, e in zip(names, rest):
        block.append(f"    {name} = {printer.doprint(e)}")
    out = [f"w_{j}" for j in range(m)]
    if form.weights:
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
    check_printed(printer, form.name, "Python's math module")
    return "\n".join(head + ["    " + line for line in body]) + "\n"


def _python_small_linear_algebra() -> str:
    """The m > 2 helpers of an exported Python module: the simulator's own ``det_small`` and
    ``solve_small_dense`` (their source, renamed ``_det`` and ``_solve``), so the module
    eliminates exactly as the simulator does. A singular matrix raises ZeroDivisionError,
    which the law's ``try`` turns into code 2."""
    import inspect

    from ..controllers.assembly import det_small
    from ..kernels import solve_small_dense
    return "\n\n\n".join(inspect.getsource(fn).replace(f"def {fn.__name__}(", f"def {name}(", 1).rstrip()
                          for fn, name in ((det_small, "_det"), (solve_small_dense, "_solve")))


def python_files(prefix: str, plant, laws: dict, u_d: list) -> dict:
    """The Python module of the laws.

    Parameters
    ----------
    prefix : str
    plant : SymbolicPlant
    laws : dict
        Law name -> (CompiledLaw, LawForm).
    u_d : list of float, length m
        The steady-state input compiled in as ``P_U_D``.

    Returns
    -------
    dict
        File name -> text.
    """
    doc = describe(plant, laws, "double")
    units = [plant.unit(s) for s in plant.state_names]
    inputs = tuple(plant.input_names)
    u_ds = [float(v) for v in u_d]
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
    for name in CONTROLLERS:  # the registry's order
        if name in laws:
            text.append(make(prefix, laws[name][1], plant))
            text.append("")
    return {f"{prefix}_controller.py": "\n".join(text).rstrip() + "\n"}


