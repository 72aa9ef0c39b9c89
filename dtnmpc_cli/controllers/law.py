"""The law record: a designed controller, compiled, with a documented argument layout.

A law is its *pieces* (sympy expressions in the layout's arguments: the decoupling
matrix A(x), row-major, then per-output terms) and its *assembly*
(:mod:`dtnmpc_cli.controllers.assembly`, a small record of the law's weights that
turns the pieces into the outputs), the same for every number of inputs m.

Every law, whatever its controller, is compiled to one function of fixed
argument order (see :class:`LawLayout`)

    fn(t, x_1..x_n, xp_1..xp_n, ud_1..ud_m, *tuning) -> [u_1..u_m, v_1..v_m, det]

``xp`` is the state at the previous sample (the paper's discrete Lie
derivatives use it; other laws ignore it), ``ud`` the steady-state input,
``tuning`` the values a search varies (empty for a law with its tuning folded
in as constants), ``v`` the virtual input of a law that has one (NaN
otherwise) and ``det`` the decoupling term (its determinant for several
inputs). The single run, the batch, the stability analysis and code
generation all call a law through this record.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import sympy as sp

from ..equilibrium import equilibrium_inputs, find_equilibrium
from ..numeric import compile_exprs
from ..settings import PlantSettings, references_at
from ..symbolic import TIME, SymbolicPlant

__all__ = ["LawLayout", "CompiledLaw", "DtnmpcDesign", "FlcDesign", "ExportInterface", "DTNMPC_EXPORT",
           "FLC_EXPORT", "law_layout", "bound_tuning"]


@dataclass(frozen=True)
class LawLayout:
    """The argument layout of a compiled law.

    Attributes
    ----------
    time : sympy.Symbol
    states : tuple of sympy.Symbol, length n
    previous : tuple of sympy.Symbol, length n
        The previous sample's states (Dummy symbols: no plant-file name equals them).
    steady_inputs : tuple of sympy.Symbol, length m
        The steady-state input u_d.
    tuning : tuple of sympy.Symbol
        Tuning arguments of a parametric law, in :attr:`CompiledLaw.tuning_names` order.
    """

    time: sp.Symbol
    states: tuple
    previous: tuple
    steady_inputs: tuple
    tuning: tuple = ()

    @property
    def n(self) -> int:
        """Number of states."""
        return len(self.states)

    @property
    def m(self) -> int:
        """Number of inputs."""
        return len(self.steady_inputs)

    @property
    def args(self) -> list:
        """Every argument in call order: t, x, xp, u_d, tuning."""
        return [self.time, *self.states, *self.previous, *self.steady_inputs, *self.tuning]

    def with_tuning(self, symbols: Sequence[sp.Symbol]) -> LawLayout:
        """The same layout with tuning arguments appended."""
        return LawLayout(self.time, self.states, self.previous, self.steady_inputs, tuple(symbols))


def law_layout(plant: SymbolicPlant, m: int = 1) -> LawLayout:
    """A fresh layout for a plant: its states, Dummy previous states and u_d symbols."""
    prev = tuple(sp.Dummy(f"{s.name}_prev", real=True) for s in plant.states)
    ud = tuple(sp.Dummy("u_d" if m == 1 else f"u_d{j}", real=True) for j in range(m))
    return LawLayout(TIME, tuple(plant.states), prev, ud)


@dataclass(frozen=True)
class ExportInterface:
    """How an exported law is called and documented (:mod:`dtnmpc_cli.codegen`).

    Text lines may contain ``{P}``, the plant's prefix in the generated code.

    Attributes
    ----------
    history : bool
        The exported function takes the previous state and u_d: ``P_name(t, x, x_prev,
        u_d, u)``; otherwise ``P_name(t, x, u)``.
    c_comment : tuple of str
        The C header's comment above the declaration.
    python_doc : tuple of str
        The Python function's docstring, one input.
    python_doc_several : tuple of str
        The same for several inputs.
    """

    history: bool
    c_comment: tuple
    python_doc: tuple
    python_doc_several: tuple


#: The exported DT-NMPC law (20): it reads the previous sample's state and u_d.
DTNMPC_EXPORT = ExportInterface(
    True,
    ("/* DT-NMPC, law (20). t: time, s (the reference w(t) is compiled in); x: the state",
     "   now; x_prev: the state at the previous sample (pass x at the first sample);",
     "   u_d: the steady-state input; u: written on return 0. */"),
    ("DT-NMPC, law (20): (code, u) at time t, state x, previous state x_prev",
     "(pass x at the first sample) and steady-state input u_d (a sequence of",
     "{P}_NU floats). u is a tuple of {P}_NU floats, or None when code != 0."),
    ("DT-NMPC, law (20): (code, u) at time t, state x, previous state x_prev",
     "(pass x at the first sample) and steady-state inputs u_d ({P}_NU floats).",
     "u is a tuple of {P}_NU floats, or None when code != 0."))

#: The exported FLC law (5): a function of time and state only.
FLC_EXPORT = ExportInterface(
    False,
    ("/* FLC, law (5). t: time, s; x: the state now; u: written on return 0. */",),
    ("FLC, law (5): (code, u) at time t and state x. u is a tuple of",
     "{P}_NU floats, or None when code != 0."),
    ("FLC, law (5): (code, u) at time t and state x. u is a tuple of",
     "{P}_NU floats, or None when code != 0."))


@dataclass(frozen=True)
class DtnmpcDesign:
    """The printable design of a DT-NMPC law (20).

    For a plant of m > 1 inputs, ``T_y``, ``T_hat`` and ``error_polynomial_lambda0`` hold
    one entry per output (block i of T_hat), ``R`` one per input, ``H_at_x0`` is A(x0)
    (m x m) and ``u_d`` a list of m.

    Attributes
    ----------
    T_y : list of float, length rho + 1
        Eq. (9).
    T_hat : list of list of float, shape (rho + 1, rho + 1)
        Eqs. (16-17), or the file's other weighting.
    R : float
        k_h R_bar (eq. 16).
    lambda_ : float
    H_at_x0 : list of float, length rho + 1
        [0, ..., 0, L_g L_f^(rho-1) h (x0)].
    u_d : float
        The steady-state input (for a quasi-static u_d, its value at t = 0).
    u_d_quasi_static : bool
        Whether u_d follows the reference w(t).
    lie : {"discrete", "exact"}
    dt : float
    weighting : {"paper", "integral", "derivative"}
    error_polynomial_lambda0 : list of float
        Row rho of T_hat: the error polynomial the law enforces as lambda -> 0.
    derivative_weights : list of float or None
    """

    T_y: list
    T_hat: list
    R: float | list
    lambda_: float
    H_at_x0: list
    u_d: float | list
    u_d_quasi_static: bool
    lie: str
    dt: float
    weighting: str
    error_polynomial_lambda0: list
    derivative_weights: list | None

    def as_dict(self) -> dict:
        """The design as the JSON documents print it (``lambda`` for ``lambda_``)."""
        return {("lambda" if f.name == "lambda_" else f.name): getattr(self, f.name) for f in fields(self)}

    def description(self, tuning, relative_degree: int, m: int) -> str:
        """One line naming the law and its tuning (the exported code's header).

        Parameters
        ----------
        tuning : DtnmpcTuning
            The tuning the law was designed with.
        relative_degree : int
        m : int
            Number of inputs.
        """
        if m == 1:
            return (f"DT-NMPC (law 20): Ty = {float(tuning.Ty):g}, lambda = {float(tuning.lambda_):g}, "
                    f"kh = {int(tuning.kh)}, Rbar = {float(tuning.Rbar):g}, lie = {tuning.lie}, "
                    f"relative degree {relative_degree}.")
        degrees = ", ".join(str(len(r) - 1) for r in self.T_y)
        return (f"DT-NMPC (law 20, T_hat block diagonal): Ty = {_numbers(tuning.Ty)}, "
                f"lambda = {float(tuning.lambda_):g}, kh = {int(tuning.kh)}, Rbar = {_numbers(tuning.Rbar)}, "
                f"lie = {tuning.lie}, relative degrees [{degrees}].")


@dataclass(frozen=True)
class FlcDesign:
    """The printable design of an FLC law (5).

    Attributes
    ----------
    gains : list of float, length rho
        [k_0, ..., k_(rho-1)] (one such list per output for several outputs).
    poles : list of [float, float], length rho
        The poles the gains place, as [real, imag] (one list per output for several).
    """

    gains: list
    poles: list

    def as_dict(self) -> dict:
        """The design as the JSON documents print it."""
        return {"gains": self.gains, "poles": self.poles}

    def description(self, tuning, relative_degree: int, m: int) -> str:
        """One line naming the law and its gains (the exported code's header); see
        :meth:`DtnmpcDesign.description`."""
        if m == 1:
            gains = ", ".join(f"{g:.6g}" for g in self.gains)
            return (f"FLC (law 5): gains k_0..k_{relative_degree - 1} = [{gains}], "
                    f"relative degree {relative_degree}.")
        gains = "; ".join(", ".join(f"{g:.6g}" for g in row) for row in self.gains)
        return (f"FLC (law 5, u = A(x)^-1 (v - b(x))): gains per output [{gains}], "
                f"relative degrees [{', '.join(str(len(r)) for r in self.gains)}].")


def _numbers(value) -> str:
    """A tuning value of one number or one per channel, as the file writes it."""
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(f"{float(v):g}" for v in value) + "]"
    return f"{float(value):g}"


@dataclass(eq=False)
class CompiledLaw:
    """A synthesised controller: pieces, assembly, argument layout and compiled function.

    Attributes
    ----------
    name : str
        The controller's registry name (:mod:`dtnmpc_cli.controllers`).
    relative_degree : int
        max(rho_1 .. rho_m).
    pieces : list of sympy.Expr
        In the layout's arguments (nominal parameters folded in): A(x) row-major (m*m
        entries), then the per-output terms of the assembly (s_1..s_m for DT-NMPC,
        v_1..v_m and b_1..b_m for FLC).
    assembly : DtnmpcAssembly or FlcAssembly
        Turns the pieces into the outputs [u_1..u_m, v_1..v_m, decoupling]; its fields
        are the law's weights.
    layout : LawLayout
    u_d : float or numpy.ndarray of shape (m,)
        Steady-state input of the reference equilibrium (0 when not used): a float for
        one input.
    design : DtnmpcDesign or FlcDesign
    warnings : list of str
        Found while designing (never added to during a run).
    quasi_static : bool
        For a time-varying reference: u_d follows the equilibrium input along w(t)
        (see :meth:`steady_state_inputs`).
    tuning_names : tuple of str
        Names of the tuning arguments (the layout's ``tuning``), e.g. ``("r_0", "r_1", "q")``.
    tuning_values : tuple of float
        The design's own values of the tuning arguments.
    u_d_is_equilibrium : bool
        Whether u_d was designed as the reference equilibrium's input (DT-NMPC,
        ``offset_free``), so :meth:`equilibrium_inputs` need not solve for it again.
    plant : SymbolicPlant
        The model it was designed for.
    settings : PlantSettings
        The settings it was designed with (its references; the default settings of a
        simulation of it).
    """

    name: str
    relative_degree: int
    pieces: list
    assembly: Any
    layout: LawLayout
    u_d: float | np.ndarray
    design: Any
    warnings: list = field(default_factory=list)
    quasi_static: bool = False
    tuning_names: tuple = ()
    tuning_values: tuple = ()
    u_d_is_equilibrium: bool = False
    plant: SymbolicPlant | None = field(default=None, repr=False)
    settings: PlantSettings | None = field(default=None, repr=False)
    _compiled: dict = field(default_factory=dict, repr=False)

    @property
    def args(self) -> list:
        """The compiled function's arguments in call order (:attr:`LawLayout.args`)."""
        return self.layout.args

    @property
    def expressions(self) -> list:
        """What the law's function compiles, in the layout's arguments.

        The closed form [u, v, decoupling] of the assembly when it has one (m = 1: one
        expression, one common-subexpression pass, as the paper writes the law); otherwise
        the pieces, then the weights a parametric assembly reads at evaluation.
        """
        return self._expressions()[1]

    def _expressions(self) -> tuple[bool, list]:
        key = "expressions"
        if key not in self._compiled:
            closed = self.assembly.closed_form(self.pieces, self.layout.steady_inputs)
            self._compiled[key] = ((True, closed) if closed is not None
                                   else (False, [*self.pieces, *self.assembly.weight_pieces()]))
        return self._compiled[key]

    @property
    def closed(self) -> bool:
        """Whether :attr:`expressions` is the closed form [u, v, decoupling] (else pieces, assembled)."""
        return self._expressions()[0]

    @property
    def decoupling_matrix(self) -> sp.Matrix:
        """A(x), shape (m, m), in the layout's arguments (for one input, [[L_g L_f^(rho-1) h]])."""
        m = self.layout.m
        return sp.Matrix(m, m, list(self.pieces[:m * m]))

    @property
    def decoupling_term(self) -> sp.Expr:
        """The decoupling term L_g L_f^(rho-1) h of one input; det A(x) for several."""
        if self.layout.m == 1:
            return self.pieces[0]
        return self.decoupling_matrix.det(method="berkowitz")

    def uses_previous_state(self) -> bool:
        """Whether the law reads the previous sample's state (the discrete Lie derivatives)."""
        prev = set(self.layout.previous)
        return any(getattr(sp.sympify(e), "free_symbols", set()) & prev for e in self.pieces)

    def steady_state_inputs(self, t: np.ndarray) -> np.ndarray:
        """u_d at the sample times ``t`` (shape (K,)): constant, or quasi-static along w(t).

        The quasi-static profile solves f(x*) + g(x*) u* = 0, h(x*) = w(t_k) at each
        sample (nominal model), warm-started from the previous sample; where no
        equilibrium exists it holds the last one found (:meth:`steady_state_warnings`
        says so).
        """
        t = np.asarray(t, dtype=float)
        if not self.quasi_static:
            return self._constant(t, self.u_d)
        return self._quasi_static(t)[0]

    def _constant(self, t: np.ndarray, value) -> np.ndarray:
        """``value`` at every sample: shape (K,) for one input, (K, m) for m inputs."""
        if self.layout.m == 1:
            return np.full(t.shape, value)
        return np.tile(np.broadcast_to(np.asarray(value, dtype=float), (self.layout.m,)), (t.size, 1))

    def steady_state_warnings(self, t: np.ndarray) -> list[str]:
        """What :meth:`steady_state_inputs` had to hold at the sample times ``t`` (empty if nothing)."""
        t = np.asarray(t, dtype=float)
        if not self.quasi_static:
            return []
        misses = self._quasi_static(t)[1]
        if not misses:
            return []
        return [f"DT-NMPC: no equilibrium with h(x) = w(t) at {misses} of {t.size} samples; "
                "u_d holds the last one found there"]

    def _quasi_static(self, t: np.ndarray):
        key = ("u_d", t.size, float(t[0]) if t.size else 0.0, float(t[-1]) if t.size else 0.0)
        if key not in self._compiled:
            # a quasi-static u_d is designed from the plant and its references
            assert self.plant is not None and self.settings is not None
            self._compiled[key] = equilibrium_inputs(self.plant, references_at(self.plant, self.settings, t),
                                                     x0=self.settings.x0)
        return self._compiled[key]

    def equilibrium_inputs(self, t: np.ndarray) -> np.ndarray:
        """The input of the reference equilibrium at the sample times ``t`` (shape (K,)).

        The nominal model's f(x*) + g(x*) u* = 0 with h(x*) = w(t_k), whatever this law
        uses as u_d (FLC uses none; DT-NMPC may have ``offset_free = false``): the
        reference input that metrics measure deviations from. NaN where none is found.
        """
        t = np.asarray(t, dtype=float)
        if self.plant is None or self.settings is None:
            return self._constant(t, np.nan)
        if self.quasi_static:
            return self.steady_state_inputs(t)
        key = "u_eq"
        if key not in self._compiled:
            if self.settings.reference_is_constant:
                u_eq: float | np.ndarray
                if self.u_d_is_equilibrium and not self.warnings_about_u_d():
                    u_eq = self.u_d
                else:
                    w = self.settings.nominal_references(self.plant)
                    eq = find_equilibrium(self.plant, w, x0=self.settings.x0)
                    if self.layout.m == 1:
                        u_eq = math.nan if eq is None else float(eq[1])
                    else:
                        u_eq = np.full(self.layout.m, np.nan) if eq is None else np.asarray(eq[1], dtype=float)
                self._compiled[key] = ("const", u_eq)
            else:
                self._compiled[key] = ("profile", None)
        kind, value = self._compiled[key]
        if kind == "const":
            return self._constant(t, value)
        pkey = ("u_eq", t.size, float(t[0]) if t.size else 0.0, float(t[-1]) if t.size else 0.0)
        if pkey not in self._compiled:
            u, misses = self._quasi_static(t)
            u = np.asarray(u, dtype=float).copy()
            if misses and u.size and not np.any(u):
                u[:] = np.nan
            self._compiled[pkey] = u
        return self._compiled[pkey]

    def warnings_about_u_d(self) -> bool:
        """Whether the design could not find u_d and set it to 0."""
        return any("steady-state input u_d is set to 0" in w for w in self.warnings)

    def function(self, module: str = "math") -> Callable:
        """The compiled law ``fn(t, *x, *xp, *u_d) -> [u_1..u_m, v_1..v_m, decoupling]``.

        The tuning arguments of a parametric law are bound to :attr:`tuning_values`;
        :meth:`parametric_function` leaves them to the caller.
        """
        fn = self.parametric_function(module)
        if not self.tuning_values:
            return fn
        return bound_tuning(fn, self.tuning_values)

    def parametric_function(self, module: str = "math") -> Callable:
        """The compiled law with every argument of the layout, tuning included."""
        if module not in self._compiled:
            fn = compile_exprs(self.args, self.expressions, module)
            if not self.closed:
                assemble = self.assembly.float_function if module == "math" else self.assembly.lanes
                fn = _assembled(fn, assemble, self.layout)
            self._compiled[module] = fn
        return self._compiled[module]

    def with_tuning_values(self, values: Sequence) -> CompiledLaw:
        """The same compiled law with other tuning values (floats, or arrays of shape (N,) for lanes).

        The compiled code is shared; only the bound values differ.
        """
        if len(values) != len(self.tuning_names):
            raise ValueError(f"{len(values)} tuning values given; the law takes "
                             f"{len(self.tuning_names)} ({', '.join(self.tuning_names)})")
        # the compiled code (and cached u_d profiles) are shared: the cache dict is the same object
        law = dataclasses.replace(self, tuning_values=tuple(values))
        law._compiled = self._compiled
        return law

    def evaluate(self, t: float, x, xprev=None):
        """u, v and the decoupling term at one state (previous state defaults to x).

        Returns floats for one input; for m inputs u and v are arrays of shape (m,)
        and the last value is det A(x).
        """
        xprev = x if xprev is None else xprev
        ud = np.broadcast_to(np.asarray(self.u_d, dtype=float), (self.layout.m,))
        out = self.function("math")(float(t), *map(float, x), *map(float, xprev), *map(float, ud))
        m = self.layout.m
        if m == 1:
            return float(out[0]), float(out[1]), float(out[2])
        return np.array(out[:m], dtype=float), np.array(out[m:2 * m], dtype=float), float(out[2 * m])


def _assembled(pieces_fn: Callable, assemble: Callable, layout: LawLayout) -> Callable:
    """A law's function from its compiled pieces, then the numeric assembly (floats or lanes)."""
    lo = 1 + 2 * layout.n
    hi = lo + layout.m

    def fn(*a):
        return assemble(pieces_fn(*a), a[lo:hi])
    fn.__wrapped__ = pieces_fn  # type: ignore[attr-defined]  # inspect (a study's fingerprint) reads the pieces
    return fn


def bound_tuning(fn: Callable, values: Sequence) -> Callable:
    """``fn`` with trailing tuning arguments bound: ``lambda *a: fn(*a, *values)``."""
    values = tuple(values)
    return lambda *a: fn(*a, *values)
