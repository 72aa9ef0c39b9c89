"""Generate the source files of designed laws: the one entry point of the emitters.

:func:`export_laws` checks the request, forms each law (:func:`~dtnmpc_cli.codegen.form.law_form`)
and hands them to the C (:mod:`dtnmpc_cli.codegen.c`) or the Python
(:mod:`dtnmpc_cli.codegen.python`) emitter; the result is an :class:`ExportedCode`,
files not yet written. (Loading a plant file and designing its laws first is the
front door's :func:`dtnmpc_cli.pipeline.export_plant`; writing the files,
:func:`dtnmpc_cli.pipeline.write_export`.)
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field

from .. import choices
from ..controllers import controller_label
from ..controllers.law import CompiledLaw
from ..errors import AnalysisError, SpecError, parameter
from .c import c_files
from .document import steady_state_input
from .form import NotExportable, law_form
from .python import python_files

__all__ = ["LANGUAGES", "PRECISIONS", "c_identifier", "ExportedCode", "export_laws"]

#: The target languages of ``dtnmpc export --lang``.
LANGUAGES = choices.LANGUAGES
#: The floating-point types of ``dtnmpc export --precision`` (single: C only).
PRECISIONS = choices.PRECISIONS


def c_identifier(name: str) -> str:
    """The plant's name as a C (and Python) identifier prefix.

    Every character outside [A-Za-z0-9_] becomes ``_``; ``_`` is prepended
    when the name starts with a digit.
    """
    out = re.sub(r"[^A-Za-z0-9_]", "_", name)
    if not out or out[0].isdigit():
        out = "_" + out
    return out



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



def export_laws(plant, settings, laws: Sequence[CompiledLaw], lang: str = "c",
                precision: str = "double") -> ExportedCode:
    """Generate the source files of designed laws.

    Parameters
    ----------
    plant : SymbolicPlant
    settings : PlantSettings
        The file's settings: input limits, dt, references, x0 (the singular test's scale).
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
        forms = {law.name: (law, law_form(law, settings.x0, precision)) for law in laws}
        u_d = steady_state_input(plant, settings, forms)
        notes: list[str] = []
        if lang == "c":
            files = c_files(prefix, plant, settings, forms, precision, u_d, notes)
        else:
            files = python_files(prefix, plant, settings, forms, u_d)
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
    warnings = [w for law in laws for w in law.warnings] + notes
    warnings += [f"the reference varies in time: the {controller_label(law.name)} law's u_d is quasi-static "
                 f"in the simulator; {prefix}_U_D is zero and the caller supplies u_d(t)"
                 for law in laws if law.quasi_static]
    return ExportedCode(prefix, lang, precision, files, tuple(forms), tuple(dict.fromkeys(warnings)))


