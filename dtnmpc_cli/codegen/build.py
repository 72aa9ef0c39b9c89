"""Build and load exported code: compiler discovery, compilation, ctypes and module loading.

For the proof that the exported code computes the simulator's numbers, :func:`compile_c`
builds the C file into a shared library, :func:`load_c_laws` wraps it with ctypes (and
:func:`load_python_laws` imports the Python module) as callables of one convention for
every number of inputs m::

    law(t, x, x_prev, u_d) -> (code, u)

with ``x``, ``x_prev`` sequences of n floats, ``u_d`` a sequence of m and ``u`` a list of
m floats (NaN where the law left it unchanged, code not 0). :class:`ExternalLaw` puts such
a callable in the place of the compiled law, so that :func:`dtnmpc_cli.simulate.simulate`
runs it unchanged.
"""

from __future__ import annotations

import ctypes
import importlib.util
import math
import os
import shutil
import subprocess
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..controllers import CONTROLLERS
from ..controllers.law import CompiledLaw

__all__ = ["STRICT_CFLAGS", "RC_OK", "RC_SINGULAR", "RC_NOT_FINITE", "find_c_compiler", "compile_c",
           "load_c_laws", "load_python_laws", "ExternalLaw"]

#: The flags the exported C must compile cleanly with.
STRICT_CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2")
#: The exported laws' return codes: u written; decoupling term singular; law not finite.
RC_OK, RC_SINGULAR, RC_NOT_FINITE = 0, 1, 2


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
                precision: str = "double", m: int = 1) -> dict[str, Any]:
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
        Law name -> ``fn(t, x, x_prev, u_d) -> (code, u)`` for the laws the library
        defines (a law of the interface ``P_name(t, x, u)`` ignores ``x_prev`` and
        ``u_d``), ``u_d`` a sequence of m floats and ``u`` a list of m floats, NaN
        where the law left it unchanged; and ``"_library"``, the ctypes library.
    """
    lib = ctypes.CDLL(str(Path(library).resolve()))
    real_t = ctypes.c_float if precision == "single" else ctypes.c_double
    vec_n, vec_m = real_t * n, real_t * m
    out: dict[str, Any] = {}
    for name in _exported_names(lambda symbol: hasattr(lib, symbol), prefix):
        fn = getattr(lib, f"{prefix}_{name}")
        fn.restype = ctypes.c_int
        history = CONTROLLERS[name].export.history  # P_name(t, x, x_prev, u_d, u) or P_name(t, x, u)
        fn.argtypes = [real_t, vec_n, vec_n, vec_m, vec_m] if history else [real_t, vec_n, vec_m]
        out[name] = _c_call(fn, history, vec_n, vec_m, m)
    out["_library"] = lib
    return out


def _exported_names(defines: Callable[[str], bool], prefix: str) -> list[str]:
    """The registered controllers whose law ``P_name`` the built code defines."""
    return [name for name in CONTROLLERS if defines(f"{prefix}_{name}")]


def _c_call(fn, history: bool, vec_n, vec_m, m: int) -> Callable:
    def call(t, x, x_prev=None, u_d=None):
        u = vec_m(*([math.nan] * m))
        if history:
            code = fn(t, vec_n(*x), vec_n(*x_prev), vec_m(*map(float, u_d)), u)
        else:
            code = fn(t, vec_n(*x), u)
        return code, [float(q) for q in u]
    return call


def load_python_laws(module_file: str | os.PathLike, prefix: str) -> dict[str, Any]:
    """Import an exported Python module; the callables of :func:`load_c_laws`, and ``"_module"``."""
    spec = importlib.util.spec_from_file_location(f"{prefix}_controller_{id(module_file)}",
                                                  str(module_file))
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import {module_file}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out: dict[str, Any] = {"_module": module}
    m = int(getattr(module, f"{prefix}_NU", 1))
    for name in _exported_names(lambda symbol: hasattr(module, symbol), prefix):
        out[name] = _python_call(getattr(module, f"{prefix}_{name}"), CONTROLLERS[name].export.history, m)
    return out


def _python_call(fn, history: bool, m: int) -> Callable:
    def call(t, x, x_prev=None, u_d=None):
        code, u = fn(t, x, x_prev, u_d) if history else fn(t, x)
        return code, [math.nan] * m if u is None else [float(q) for q in u]
    return call


class ExternalLaw:
    """A compiled law with an exported implementation in its place, for the simulator.

    :func:`dtnmpc_cli.simulate.simulate` calls ``law.function("math")(t, *x,
    *xp, *u_d) -> [u_1..u_m, v_1..v_m, decoupling]``. This adapter answers with the
    external law's inputs; as the decoupling term it reports the law's value at x0
    when the external code returned 0 (so the simulator's singular test passes)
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
        The decoupling term at x0 (:attr:`~dtnmpc_cli.codegen.form.LawForm.dec_x0`).
    """

    def __init__(self, law: CompiledLaw, call: Callable, dec_x0: float):
        self._law = law
        n, m = law.layout.n, law.layout.m

        def fn(t, *args):  # [u_1..u_m, v_1..v_m, decoupling]
            x, xp, ud = args[:n], args[n:2 * n], args[2 * n:2 * n + m]
            code, u = call(t, x, xp, ud)
            if code == RC_SINGULAR:
                return [math.nan] * (2 * m) + [0.0]
            if code != RC_OK:
                raise ValueError("the exported law is not finite here")
            return list(u) + [math.nan] * m + [dec_x0]
        self._fn = fn

    def function(self, module: str = "math") -> Callable:
        """The adapter in the compiled law's calling convention (``module`` is not used)."""
        return self._fn

    def __getattr__(self, name):
        return getattr(self._law, name)
