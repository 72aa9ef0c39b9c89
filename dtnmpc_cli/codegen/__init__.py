"""Export a designed law as code for the target: C99 or plain Python (``math`` only).

The paper's DT-NMPC law (20), like the FLC law (5), is a closed form, cheap
enough for a microcontroller. This package turns a :class:`~dtnmpc_cli.controllers.law.CompiledLaw`
into source code that computes the same numbers as the simulator.

One seam: :func:`dtnmpc_cli.numeric.cse_form` runs ``sympy.cse`` once on the
law's expressions; the simulator's compiled law
(:func:`dtnmpc_cli.numeric.compile_exprs`) evaluates that same form, and its
common subexpressions are printed by one printer per target
(:mod:`dtnmpc_cli.codegen.printers`). Around them, the generated
function adds what the simulator does around the compiled law:

1. the decoupling term L_g L_f^(rho-1) h (det A(x) for several inputs) is computed
   first; the law is *singular* when ``|dec| <= SINGULAR_TOL |dec(x0)|`` or its sign
   differs from the sign at the file's x0 (the simulator's test, with x0 the file's
   initial state): return 1, ``u`` untouched;
2. the input is computed (the discrete Lie derivatives' guards are the law's
   piecewise branches); a non-finite input (outside the model's domain, e.g.
   the square root of a negative level) returns 2, ``u`` untouched;
3. the input is saturated to the plant's input limits as the simulator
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
when ``code`` is not 0. (Which arguments a law takes and how its code is documented
is the registry's :class:`~dtnmpc_cli.controllers.law.ExportInterface`.)

Modules, one job each:

- :mod:`~dtnmpc_cli.codegen.form`: the law's checked CSE form in the code's names;
- :mod:`~dtnmpc_cli.codegen.printers`: the C and Python expression printers;
- :mod:`~dtnmpc_cli.codegen.document`: the documentation lines both targets open with;
- :mod:`~dtnmpc_cli.codegen.c`, :mod:`~dtnmpc_cli.codegen.python`: the emitters;
- :mod:`~dtnmpc_cli.codegen.export`: :func:`export_laws`, the entry point;
- :mod:`~dtnmpc_cli.codegen.build`: compiler discovery, compilation, loading the
  built code back as callables (:func:`load_c_laws`, :func:`load_python_laws`) and
  :class:`ExternalLaw`, for the proof that the code computes the simulator's numbers.

Loading a plant file, designing and exporting is the front door's
:func:`dtnmpc_cli.pipeline.export_plant`; writing the files, :func:`dtnmpc_cli.pipeline.write_export`.
"""

from __future__ import annotations

from . import build, export, form
from .build import ExternalLaw, compile_c, find_c_compiler, load_c_laws, load_python_laws
from .export import ExportedCode, c_identifier, export_laws
from .form import LawForm, NotExportable, law_form, single_precision_guards, singular_tol

__all__ = [
    "LANGUAGES", "PRECISIONS", "STRICT_CFLAGS", "RC_OK", "RC_SINGULAR", "RC_NOT_FINITE",
    "c_identifier", "LawForm", "law_form", "ExportedCode", "export_laws",
    "find_c_compiler", "compile_c", "load_c_laws", "load_python_laws", "ExternalLaw",
    "NotExportable", "singular_tol", "single_precision_guards", "SINGLE_GUARD_REL",
]

#: The target languages of ``dtnmpc export --lang``.
LANGUAGES = export.LANGUAGES
#: The floating-point types of ``dtnmpc export --precision`` (single: C only).
PRECISIONS = export.PRECISIONS
#: The flags the exported C must compile cleanly with.
STRICT_CFLAGS = build.STRICT_CFLAGS
#: The exported laws' return codes: u written; decoupling term singular; law not finite.
RC_OK, RC_SINGULAR, RC_NOT_FINITE = build.RC_OK, build.RC_SINGULAR, build.RC_NOT_FINITE
#: Relative guard of a backward difference in float code (:data:`dtnmpc_cli.codegen.form.SINGLE_GUARD_REL`).
SINGLE_GUARD_REL = form.SINGLE_GUARD_REL
