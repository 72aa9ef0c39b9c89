"""The Python emitter: one module, ``math`` only, computing the laws exactly as the simulator.

:func:`python_files` writes ``P_controller.py`` (MicroPython works too): the same
documentation as the C header (:func:`~dtnmpc_cli.codegen.document.describe`) and the
laws printed from their :class:`~dtnmpc_cli.codegen.form.LawForm` by
:class:`~dtnmpc_cli.codegen.printers.PythonLawPrinter`.
"""

from __future__ import annotations

import inspect

from ..controllers import CONTROLLERS, controller
from ..controllers.assembly import det_small, determinant_text
from ..kernels import SINGULAR_TOL, solve_small_dense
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


def _python_function(prefix: str, form: LawForm, plant, settings) -> str:
    """The Python definition of one law, for every number of inputs: :func:`~dtnmpc_cli.codegen.c`'s
    steps, in the same order and with the same operations (the simulator's), on Python floats;
    a math-domain error (``sqrt`` of a negative, a division by zero) is code 2, as the
    simulator's domain error."""
    printer = PythonLawPrinter()
    history = controller(form.name).export.history
    head = _head(prefix, form.name, form.m)
    body = []
    for array, i, s in form.read_arguments(history):
        note = f"  # {comment_text(plant.state_names[i])}" if array == "x" else ""
        body.append(f"{s} = float({array}[{i}]){note}")
    if form.uses(form.t):
        body.append("t = float(t)")
    body += (_python_closed(form, settings, printer) if form.closed
             else _python_assembled(form, settings, printer))
    check_printed(printer, form.name, "Python's math module")
    return "\n".join(head + ["    " + line for line in body]) + "\n"


_DOMAIN_ERROR = ["except (ValueError, ZeroDivisionError, OverflowError):", "    return 2, None"]


def _python_closed(form: LawForm, settings, printer) -> list[str]:
    """The closed form's body: decoupling term, singular test, the input, its limits."""
    body = []
    first = form.needed([form.decoupling])
    if first or not form.decoupling.is_number:
        body.append("try:")
        for s, e in first:
            body.append(f"    {s} = {printer.doprint(e)}")
        body.append(f"    dec = {printer.doprint(form.decoupling)}")
        body += _DOMAIN_ERROR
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
    body += _DOMAIN_ERROR
    body.append("if not math.isfinite(v):")
    body.append("    return 2, None")
    lo, hi = settings.u_lower[0], settings.u_upper[0]
    if lo is not None:
        body += [f"if v < {float(lo)!r}:", f"    v = {float(lo)!r}"]
    if hi is not None:
        body += [f"{'elif' if lo is not None else 'if'} v > {float(hi)!r}:", f"    v = {float(hi)!r}"]
    body.append("return 0, (v,)")
    return body


def _python_assembled(form: LawForm, settings, printer) -> list[str]:
    """The assembled form's body: A(x), det A and the singular test, the per-output terms, the
    assembly's program (:meth:`~dtnmpc_cli.controllers.assembly.DtnmpcAssembly.program`), the limits."""
    m = form.m
    body: list[str] = []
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
    body += ["try:", *block, *_DOMAIN_ERROR]
    body.append("# A(x) not finite: outside the model's domain")
    body.append("if not (" + " and ".join(f"math.isfinite({a})" for row in A for a in row) + "):")
    body.append("    return 2, None")
    det = determinant_text(A)
    if det is not None:
        body.append(f"det = {det}")
    else:  # elimination: the simulator's det_small
        body.append("M = [" + ", ".join("[" + ", ".join(row) + "]" for row in A) + "]")
        body.append("det = _det(M)")
    threshold = singular_tol("double") * abs(form.dec_x0)
    sign_test = "not (det > 0)" if form.dec_x0 > 0 else "(det > 0)"
    body.append("# singular: det A vanished here, or changed sign since x0 (it vanished on the way)")
    body.append(f"if abs(det) <= {threshold!r} or {sign_test}:")
    body.append("    return 1, None")
    block = []
    assign(rest, block)
    names = form.assembly.piece_names()
    for name, e in zip(names, rest):
        block.append(f"    {name} = {printer.doprint(e)}")
    out = []
    for step in form.assembly.program(A, names, [str(s) for s in form.uds], "M", "det",
                                      lambda v: repr(float(v))):
        if step.kind in ("let", "input"):
            block.append(f"    {step.name} = {step.value}")
            if step.kind == "input":
                out.append(step.name)
        elif step.kind == "nonzero":
            block += [f"    if {step.name} == 0:", "        return 2, None"]
        elif step.kind == "vector":
            block.append(f"    {step.name} = [" + ", ".join(step.value) + "]")
        elif step.kind == "matrix":
            block.append(f"    {step.name} = [" + ", ".join("[" + ", ".join(row) + "]" for row in step.value) + "]")
        else:  # a solve: a zero pivot raises ZeroDivisionError, code 2
            block.append(f"    {step.name} = _solve({step.value[0]}, {step.value[1]})")
    body += ["try:", *block, *_DOMAIN_ERROR]
    body.append("if not (" + " and ".join(f"math.isfinite({w})" for w in out) + "):")
    body.append("    return 2, None")
    body.append("# each input to its own limits")
    for j, w in enumerate(out):
        lo, hi = settings.u_lower[j], settings.u_upper[j]
        if lo is not None:
            body += [f"if {w} < {float(lo)!r}:", f"    {w} = {float(lo)!r}"]
        if hi is not None:
            body += [f"{'elif' if lo is not None else 'if'} {w} > {float(hi)!r}:", f"    {w} = {float(hi)!r}"]
    body.append("return 0, (" + ", ".join(out) + ")")
    return body


def _python_small_linear_algebra() -> str:
    """The m > 2 helpers of an exported Python module: the simulator's own ``det_small`` and
    ``solve_small_dense`` (their source, renamed ``_det`` and ``_solve``), so the module
    eliminates exactly as the simulator does. A singular matrix raises ZeroDivisionError,
    which the law's ``try`` turns into code 2."""

    return "\n\n\n".join(inspect.getsource(fn).replace(f"def {fn.__name__}(", f"def {name}(", 1).rstrip()
                          for fn, name in ((det_small, "_det"), (solve_small_dense, "_solve")))


def python_files(prefix: str, plant, settings, laws: dict, u_d: list) -> dict:
    """The Python module of the laws.

    Parameters
    ----------
    prefix : str
    plant : SymbolicPlant
    settings : PlantSettings
        The input limits (applied inside the law) and dt.
    laws : dict
        Law name -> (CompiledLaw, LawForm).
    u_d : list of float, length m
        The steady-state input compiled in as ``P_U_D``.

    Returns
    -------
    dict
        File name -> text.
    """
    doc = describe(plant, settings, laws, "double")
    units = [plant.unit(s) for s in plant.state_names]
    inputs = tuple(plant.input_names)
    u_ds = [float(v) for v in u_d]
    text = ["# " + line if line else "#" for line in doc]
    text += ["#", "# Needs only the standard library's math module (MicroPython works too).", "",
             "import math", "",
             f"{prefix}_NX = {plant.n}  # number of states",
             f"{prefix}_NU = {plant.m}  # number of inputs",
             f"{prefix}_DT = {float(settings.simulation.dt)!r}  # sampling time the law was designed for, s",
             f"{prefix}_STATES = {tuple(plant.state_names)!r}",
             f"{prefix}_STATE_UNITS = {tuple(units)!r}",
             f"{prefix}_INPUTS = {inputs!r}",
             "# steady-state input at the file's constant reference (zeros if none)",
             f"{prefix}_U_D = ({', '.join(repr(v) for v in u_ds)},)", "", ""]
    if plant.m > 2:
        text += [_python_small_linear_algebra(), "", ""]
    for name in CONTROLLERS:  # the registry's order
        if name in laws:
            text.append(_python_function(prefix, laws[name][1], plant, settings))
            text.append("")
    return {f"{prefix}_controller.py": "\n".join(text).rstrip() + "\n"}


