"""Controller synthesis: the DT-NMPC law (20) and the FLC law (5), compiled.

Each law is built symbolically from the analysis, with the nominal parameters
folded in, and compiled once to a function of fixed argument order

    law(t, x_1, ..., x_n, xp_1, ..., xp_n, u_d) -> [u, v, decoupling]

where ``xp`` is the state at the previous sample (used by the paper's discrete
Lie derivatives; ignored otherwise), ``u_d`` the steady-state input and ``v``
the FLC's virtual input (NaN for DT-NMPC).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import sympy as sp

from .analysis import Analysis, tidy_derivative
from .errors import AnalysisError, SpecError
from .numeric import compile_exprs
from .symbolic import TIME, SymbolicPlant, flc_gain_values, flc_pole_values, reference_samples

__all__ = [
    "BESSEL_POLES_1S", "bessel_poles", "gains_from_poles", "prediction_weights",
    "weighting_matrix", "discrete_lie_derivatives", "CompiledLaw", "design_dtnmpc", "design_flc",
    "derived_bessel_poles_1s", "flc_gains",
]

#: Bessel poles normalised for a 1 s (1 % band) settling time, Franklin, Powell &
#: Emami-Naeini, "Feedback Control of Dynamic Systems", table of Bessel poles.
BESSEL_POLES_1S = {
    1: [-4.6200],
    2: [-4.0530 + 2.3400j, -4.0530 - 2.3400j],
    3: [-5.0093, -3.9668 + 3.7845j, -3.9668 - 3.7845j],
    4: [-4.0156 + 5.0723j, -4.0156 - 5.0723j, -5.5281 + 1.6553j, -5.5281 - 1.6553j],
    5: [-6.4480, -4.1104 + 6.3142j, -4.1104 - 6.3142j, -5.9268 + 3.0813j, -5.9268 - 3.0813j],
    6: [-4.2169 + 7.5300j, -4.2169 - 7.5300j, -6.3613 + 4.4018j, -6.3613 - 4.4018j,
        -7.1205 + 1.4540j, -7.1205 - 1.4540j],
}


def derived_bessel_poles_1s(order: int) -> np.ndarray:
    """Bessel poles for a 1 s settling time, derived from scipy.signal.bessel.

    The delay-normalised poles are scaled by the 1 %-band settling time of
    their own unit-step response, which is how the table values arise (they
    agree with it to 0.5 %).

    Parameters
    ----------
    order : int

    Returns
    -------
    numpy.ndarray of complex, shape (order,)
    """
    from scipy import signal  # here, not at the top: 0.6 s of import that only this design needs
    _, p, _ = signal.bessel(order, 1.0, analog=True, output="zpk", norm="delay")
    den = np.real(np.poly(p))
    t = np.linspace(0.0, 10.0 + 2.0 * order, 40001)
    _, y = signal.step((np.array([den[-1]]), den), T=t)
    outside = np.nonzero(np.abs(y - 1.0) > 0.01)[0]
    ts = t[outside[-1] + 1]
    return np.asarray(p) * ts


def bessel_poles(order: int, settling_time: float) -> np.ndarray:
    """Bessel poles for a given settling time: the 1 s set divided by ``settling_time``.

    Parameters
    ----------
    order : int
        Number of poles (the relative degree).
    settling_time : float
        Desired settling time, s.

    Returns
    -------
    numpy.ndarray of complex, shape (order,)
    """
    if order in BESSEL_POLES_1S:
        base = np.array(BESSEL_POLES_1S[order], dtype=complex)
    else:
        base = derived_bessel_poles_1s(order)
    return base / settling_time


def gains_from_poles(poles) -> np.ndarray:
    """Ackermann's formula on a chain of integrators.

    For z' = A z + B v with A the shift (chain of integrators) and
    v = -K z, Ackermann's formula gives K = the coefficients of the desired
    characteristic polynomial s^n + k_(n-1) s^(n-1) + ... + k_0.

    Parameters
    ----------
    poles : sequence of complex, length n
        Closed in complex conjugation.

    Returns
    -------
    numpy.ndarray, shape (n,)
        [k_0, k_1, ..., k_(n-1)].
    """
    poles = np.asarray(poles, dtype=complex)
    coeffs = np.poly(poles)
    if np.max(np.abs(coeffs.imag)) > 1e-9 * max(1.0, np.max(np.abs(coeffs.real))):
        raise AnalysisError("the poles are not closed under complex conjugation; "
                            "give complex poles in pairs such as '-4+4.59j', '-4-4.59j'")
    return coeffs.real[1:][::-1].copy()


def prediction_weights(tau: float, rho: int) -> np.ndarray:
    """T_y = [1, tau, tau^2/2!, ..., tau^rho/rho!] (eq. 9); :func:`dtnmpc_cli.weighting.prediction_row`.

    Returns
    -------
    numpy.ndarray, shape (rho + 1,)
    """
    from .weighting import prediction_row
    return prediction_row(tau, rho)


def weighting_matrix(tau: float, rho: int, kh: int, dt: float) -> np.ndarray:
    """T_hat = (k_h dt) T_y T_y^T (eqs. 16-17): the ``paper`` weighting of :mod:`dtnmpc_cli.weighting`.

    Returns
    -------
    numpy.ndarray, shape (rho + 1, rho + 1)
    """
    from .weighting import weighting_matrix as weighting_of
    return weighting_of("paper", tau, rho, kh, dt)


def _backward_partial(phi: sp.Expr, s: sp.Symbol, sp_prev: sp.Symbol) -> sp.Expr:
    """The paper's backward difference in space, falling back to the exact partial."""
    exact = tidy_derivative(sp.diff(phi, s))
    if not exact.has(s):
        return exact  # phi is linear in s: the difference quotient equals the partial
    delta = s - sp_prev
    moved = sp.Abs(delta) > 1e-8 * (1 + sp.Abs(s))
    # The denominator is never zero, even where common-subexpression elimination hoists
    # the division out of the branch or numpy evaluates both branches: it is delta where
    # the state moved and 1 elsewhere. (Written as a sum, because sympy turns
    # 1/Piecewise((delta, c), (1, True)) into Piecewise((1/delta, c), ...) again.)
    safe_delta = delta + sp.Piecewise((0, moved), (1 - delta, True))
    quotient = (phi - phi.subs(s, sp_prev)) / safe_delta
    return sp.Piecewise((quotient, moved), (exact, True))


def discrete_lie_derivatives(plant: SymbolicPlant, exact: tuple, previous) -> list[sp.Expr]:
    """The paper's discrete Lie derivatives (sec. 3.2, "backward scheme in space").

    L_f^k h is formed from the exact L_f^(k-1) h whose partial derivatives are
    replaced by backward differences between the current and the previous
    sample, (phi(x^k) - phi(x^k with x_j = x_j^(k-1))) / (x_j^k - x_j^(k-1)),
    with the exact partial when the state has not moved.

    Parameters
    ----------
    plant : SymbolicPlant
    exact : sequence of sympy.Expr
        h, L_f h, ..., L_f^rho h (exact), nominal parameters substituted.
    previous : sequence of sympy.Symbol, length n
        Symbols of the previous sample's states.

    Returns
    -------
    list of sympy.Expr
        h, L_f h, ..., L_f^rho h with backward differences.
    """
    f = plant.f.subs(plant.nominal_substitutions())
    out = [exact[0]]
    for k in range(1, len(exact)):
        phi = exact[k - 1]
        out.append(sum((_backward_partial(phi, s, p) * f[j]
                        for j, (s, p) in enumerate(zip(plant.states, previous))), sp.Integer(0)))
    return out


@dataclass(eq=False)
class CompiledLaw:
    """A synthesised controller.

    Attributes
    ----------
    name : {"dtnmpc", "flc"}
    relative_degree : int
    expressions : list of sympy.Expr
        [u, v, decoupling] in t, x, xp and u_d (nominal parameters folded in).
    args : list of sympy.Symbol
        (t, x_1..x_n, xp_1..xp_n, u_d).
    u_d : float
        Steady-state input of the reference equilibrium (0 when not used).
    quasi_static : bool
        For a time-varying reference: u_d follows the equilibrium input along
        w(t) (see :meth:`steady_state_inputs`).
    details : dict
        Printable design data: T_y, T_hat, R, H at x0, gains, poles. For DT-NMPC,
        ``u_d`` is always a number (for a quasi-static u_d its value at t = 0) and
        ``u_d_quasi_static`` says whether it follows w(t).
    warnings : list of str
    """

    name: str
    relative_degree: int
    expressions: list
    args: list
    u_d: float
    details: dict
    warnings: list = field(default_factory=list)
    quasi_static: bool = False
    plant: SymbolicPlant | None = field(default=None, repr=False)
    _compiled: dict = field(default_factory=dict, repr=False)

    def steady_state_inputs(self, t: np.ndarray) -> np.ndarray:
        """u_d at the sample times ``t`` (shape (K,)): constant, or quasi-static along w(t).

        The quasi-static profile solves f(x*) + g(x*) u* = 0, h(x*) = w(t_k) at each
        sample (nominal model), warm-started from the previous sample; where no
        equilibrium exists it holds the last one found and adds a warning.
        """
        t = np.asarray(t, dtype=float)
        if not self.quasi_static:
            return np.full(t.shape, self.u_d)
        key = ("u_d", t.size, float(t[0]) if t.size else 0.0, float(t[-1]) if t.size else 0.0)
        if key not in self._compiled:
            from .equilibrium import equilibrium_inputs
            u, misses = equilibrium_inputs(self.plant, reference_samples(self.plant, t))
            if misses:
                msg = (f"DT-NMPC: no equilibrium with h(x) = w(t) at {misses} of {t.size} samples; "
                       "u_d holds the last one found there")
                if msg not in self.warnings:
                    self.warnings.append(msg)
            self._compiled[key] = u
        return self._compiled[key]

    def equilibrium_inputs(self, t: np.ndarray) -> np.ndarray:
        """The input of the reference equilibrium at the sample times ``t`` (shape (K,)).

        The nominal model's f(x*) + g(x*) u* = 0 with h(x*) = w(t_k), whatever this law
        uses as u_d (FLC uses none; DT-NMPC may have ``offset_free = false``): the
        reference input that metrics measure deviations from. NaN where none is found.
        """
        t = np.asarray(t, dtype=float)
        if self.plant is None:
            return np.full(t.shape, np.nan)
        if self.quasi_static:
            return self.steady_state_inputs(t)
        key = "u_eq"
        if key not in self._compiled:
            u_eq = math.nan
            if self.plant.reference_is_constant:
                if self.name == "dtnmpc" and self.plant.spec.controllers.dtnmpc.offset_free \
                        and not self.warnings_about_u_d():
                    u_eq = self.u_d
                else:
                    from .equilibrium import find_equilibrium
                    w = float(self.plant.reference.subs(self.plant.nominal_substitutions()))
                    eq = find_equilibrium(self.plant, w)
                    u_eq = math.nan if eq is None else float(eq[1])
                self._compiled[key] = ("const", u_eq)
            else:
                self._compiled[key] = ("profile", None)
        kind, value = self._compiled[key]
        if kind == "const":
            return np.full(t.shape, value)
        pkey = ("u_eq", t.size, float(t[0]) if t.size else 0.0, float(t[-1]) if t.size else 0.0)
        if pkey not in self._compiled:
            from .equilibrium import equilibrium_inputs
            from .symbolic import reference_samples as _rs
            u, misses = equilibrium_inputs(self.plant, _rs(self.plant, t))
            u = np.asarray(u, dtype=float).copy()
            if misses and u.size and not np.any(u):
                u[:] = np.nan
            self._compiled[pkey] = u
        return self._compiled[pkey]

    def warnings_about_u_d(self) -> bool:
        return any("steady-state input u_d is set to 0" in w for w in self.warnings)

    def function(self, module: str = "math") -> Callable:
        """The compiled law, ``fn(t, *x, *xp, u_d) -> [u, v, decoupling]``."""
        if module not in self._compiled:
            self._compiled[module] = compile_exprs(self.args, self.expressions, module)
        return self._compiled[module]

    def evaluate(self, t: float, x, xprev=None) -> tuple[float, float, float]:
        """u, v and the decoupling term at one state (previous state defaults to x)."""
        xprev = x if xprev is None else xprev
        u, v, dec = self.function("math")(float(t), *map(float, x), *map(float, xprev), self.u_d)
        return float(u), float(v), float(dec)


def _reference_derivatives(plant: SymbolicPlant, rho: int) -> list[sp.Expr]:
    """[w, w', ..., w^(rho)] with nominal parameters substituted."""
    w = plant.reference.subs(plant.nominal_substitutions())
    return [tidy_derivative(sp.diff(w, TIME, i)) if i else w for i in range(rho + 1)]


def _symbols(plant: SymbolicPlant):
    # Dummies: no name a plant file can declare equals them (a state named x_prev or u_d
    # must stay the user's).
    prev = [sp.Dummy(f"{s.name}_prev", real=True) for s in plant.states]
    ud = sp.Dummy("u_d", real=True)
    return prev, ud, [TIME, *plant.states, *prev, ud]


def design_dtnmpc(analysis: Analysis, dt: float | None = None,
                  u_d: float | None = None) -> CompiledLaw:
    """Synthesise the DT-NMPC law (20).

    u = u_d - (H^T T_hat H + lambda R)^(-1) H^T T_hat (M + H u_d), with
    T_hat = k_h dt T_y T_y^T, R = k_h R_bar, H = [0, ..., 0, L_g L_f^(rho-1) h],
    M = [h - w, L_f h - w', ..., L_f^rho h - w^(rho)]. For a scalar input the
    inverse is a division, written out below.

    Parameters
    ----------
    analysis : Analysis
    dt : float, optional
        Sampling time (default: the plant file's).
    u_d : float, optional
        Steady-state input; by default found from the reference equilibrium.

    Returns
    -------
    CompiledLaw
    """
    plant = analysis.plant
    tuning = plant.spec.controllers.dtnmpc
    if tuning is None:
        raise AnalysisError("the plant file has no [controllers.dtnmpc] table")
    rho = _require_rho(analysis)
    dt = float(plant.spec.simulation.dt if dt is None else dt)
    subs = plant.nominal_substitutions()
    prev, ud_sym, args = _symbols(plant)
    exact = [e.subs(subs) for e in analysis.lie_derivatives]
    lie = discrete_lie_derivatives(plant, exact, prev) if tuning.lie == "discrete" else exact
    dec = analysis.decoupling_term.subs(subs)
    w = _reference_derivatives(plant, rho)
    ty = prediction_weights(float(tuning.Ty), rho)
    kh, rbar, lam = int(tuning.kh), float(tuning.Rbar), float(tuning.lambda_)
    c1 = kh * dt
    lam_r = lam * kh * rbar
    a_r = float(ty[rho])
    t_hat = _weighting_matrix(plant, tuning, rho, dt)
    if tuning.weighting == "paper":
        # row rho of T_hat is c1 a_r T_y: factored so, as the paper writes it
        s = sum((float(ty[i]) * (lie[i] - w[i]) for i in range(rho + 1)), sp.Integer(0))
        u = ud_sym - c1 * a_r * dec * (s + a_r * dec * ud_sym) / (c1 * a_r ** 2 * dec ** 2 + lam_r)
    else:
        row = [float(v) for v in t_hat[rho]]
        s = sum((row[i] * (lie[i] - w[i]) for i in range(rho + 1)), sp.Integer(0))
        u = ud_sym - dec * (s + row[rho] * dec * ud_sym) / (row[rho] * dec ** 2 + lam_r)
    warnings = []
    quasi_static = False
    if u_d is None:
        quasi_static = tuning.offset_free and not plant.reference_is_constant
        u_d, warn = (0.0, None) if quasi_static else _steady_state_input(plant, enabled=tuning.offset_free)
        if warn:
            warnings.append(warn)
    dec_x0 = analysis.decoupling_at_x0
    details = {
        "T_y": ty.tolist(), "T_hat": t_hat.tolist(), "R": kh * rbar, "lambda": lam,
        "H_at_x0": [0.0] * rho + [dec_x0], "u_d": float(u_d), "u_d_quasi_static": quasi_static,
        "lie": tuning.lie, "dt": dt, "weighting": tuning.weighting,
        "error_polynomial_lambda0": [float(c) for c in t_hat[rho]],
        "derivative_weights": None if tuning.derivative_weights is None else [float(q) for q in tuning.derivative_weights],
    }
    law = CompiledLaw("dtnmpc", rho, [u, sp.nan, dec], args, float(u_d), details, warnings,
                      quasi_static=quasi_static, plant=plant)
    if quasi_static:
        # a number, always: the quasi-static profile's value at t = 0 (the flag says it varies)
        details["u_d"] = float(law.steady_state_inputs(np.array([0.0]))[0])
    return law


def _weighting_matrix(plant: SymbolicPlant, tuning, rho: int, dt: float) -> np.ndarray:
    """T_hat of the file's weighting (see :mod:`dtnmpc_cli.weighting`)."""
    from .weighting import weighting_matrix as weighting_of
    q = tuning.derivative_weights
    if q is not None and len(q) != rho:
        raise SpecError(f"{len(q)} derivative weights given but the relative degree is {rho}; "
                        f"give q_1 .. q_{rho}", file=plant.file, key="controllers.dtnmpc.derivative_weights")
    return weighting_of(tuning.weighting, float(tuning.Ty), rho, int(tuning.kh), dt, q)


def flc_gains(analysis: Analysis) -> tuple[np.ndarray, np.ndarray | None]:
    """The FLC gains [k_0 .. k_(rho-1)] and the poles they place (None for given gains).

    Raises
    ------
    SpecError
        When the gains or poles are not finite numbers (an overflow, e.g. a
        ``bessel_settling_time`` of 1e-200), naming the key they came from.
    """
    plant = analysis.plant
    rho = _require_rho(analysis)
    flc = plant.spec.controllers.flc
    if flc.gains is not None:
        gains = np.array(flc_gain_values(plant))
        if len(gains) != rho:
            raise SpecError(f"{len(gains)} gains given but the relative degree is {rho}; "
                            f"give k_0 .. k_{rho - 1}", file=plant.file, key="controllers.flc.gains")
        return _finite_design(plant, "gains", gains, None)
    if flc.poles is not None:
        poles = np.array(flc_pole_values(plant))
        if len(poles) != rho:
            raise SpecError(f"{len(poles)} poles given but the relative degree is {rho}; "
                            f"give {rho} poles", file=plant.file, key="controllers.flc.poles")
        try:
            with np.errstate(all="ignore"):
                gains = gains_from_poles(poles)
        except AnalysisError as exc:
            raise SpecError(str(exc), file=plant.file, key="controllers.flc.poles") from None
        return _finite_design(plant, "poles", gains, poles)
    with np.errstate(all="ignore"):
        poles = bessel_poles(rho, float(flc.bessel_settling_time))
        gains = gains_from_poles(poles) if np.all(np.isfinite(poles)) else np.full(rho, np.nan)
    return _finite_design(plant, "bessel_settling_time", gains, poles)


def _finite_design(plant: SymbolicPlant, key: str, gains: np.ndarray, poles):
    """Refuse gains or poles that are not finite (they overflowed), naming their key."""
    values = np.concatenate([np.abs(gains), [] if poles is None else np.abs(np.asarray(poles))])
    if not np.all(np.isfinite(values)):
        shown = ", ".join(f"{g:.4g}" for g in gains)
        raise SpecError(f"the FLC gains are not finite numbers ({shown}): the design overflows "
                        "double precision; choose a value of ordinary size",
                        file=plant.file, key=f"controllers.flc.{key}")
    return gains, poles


def design_flc(analysis: Analysis) -> CompiledLaw:
    """Synthesise the feedback-linearising law (5).

    u = (v - L_f^rho h) / (L_g L_f^(rho-1) h), v = w^(rho) - sum_i k_i (L_f^i h - w^(i)).

    Returns
    -------
    CompiledLaw
    """
    plant = analysis.plant
    if plant.spec.controllers.flc is None:
        raise AnalysisError("the plant file has no [controllers.flc] table")
    rho = _require_rho(analysis)
    gains, poles = flc_gains(analysis)
    subs = plant.nominal_substitutions()
    _, _, args = _symbols(plant)
    lie = [e.subs(subs) for e in analysis.lie_derivatives]
    dec = analysis.decoupling_term.subs(subs)
    w = _reference_derivatives(plant, rho)
    v = w[rho] - sum((float(gains[i]) * (lie[i] - w[i]) for i in range(rho)), sp.Integer(0))
    u = (v - lie[rho]) / dec
    warnings = []
    if poles is None:
        poles = np.roots(np.concatenate([[1.0], gains[::-1]]))
    if np.any(np.real(poles) >= 0):
        warnings.append("FLC: a pole of the error dynamics has a non-negative real part: "
                        + ", ".join(f"{p:.4g}" for p in poles))
    details = {"gains": gains.tolist(),
               "poles": [[float(p.real), float(p.imag)] for p in np.asarray(poles, dtype=complex)]}
    return CompiledLaw("flc", rho, [u, v, dec], args, 0.0, details, warnings, plant=plant)


def _require_rho(analysis: Analysis) -> int:
    if analysis.relative_degree is None:
        raise AnalysisError(analysis.failure or "the relative degree is not defined")
    return analysis.relative_degree


def _steady_state_input(plant: SymbolicPlant, enabled: bool = True) -> tuple[float, str | None]:
    if not enabled:
        return 0.0, None
    from .equilibrium import find_equilibrium
    w = float(plant.reference.subs(plant.nominal_substitutions()))
    eq = find_equilibrium(plant, w)
    if eq is None:
        return 0.0, (f"DT-NMPC: no equilibrium with h(x) = {w:g} was found, so the steady-state "
                     "input u_d is set to 0; expect an offset")
    return float(eq[1]), None
