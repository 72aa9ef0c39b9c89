"""The DT-NMPC law (20): closed form from Taylor prediction and Lie derivatives.

u = u_d - (H^T T_hat H + lambda R)^(-1) H^T T_hat (M + H u_d), with
T_hat the weighting (:mod:`dtnmpc_cli.controllers.weighting`), R = k_h R_bar,
H = [0, ..., 0, L_g L_f^(rho-1) h] and M = [h - w, L_f h - w', ..., L_f^rho h - w^(rho)].
For a scalar input the inverse is a division.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import sympy as sp

from ..analysis import Analysis, tidy_derivative
from ..errors import SpecError
from ..spec import DtnmpcTuning
from ..symbolic import TIME, SymbolicPlant
from .law import CompiledLaw, DtnmpcDesign, law_layout
from .weighting import prediction_row
from .weighting import weighting_matrix as weighting_of

__all__ = ["design_dtnmpc", "discrete_lie_derivatives", "prediction_weights", "weighting_matrix",
           "reference_derivatives", "tuning_arguments", "mimo_tuning_arguments", "require_relative_degree", "require_relative_degrees", "per_channel"]


def prediction_weights(tau: float, rho: int) -> np.ndarray:
    """T_y = [1, tau, tau^2/2!, ..., tau^rho/rho!] (eq. 9); :func:`~dtnmpc_cli.controllers.weighting.prediction_row`.

    Returns
    -------
    numpy.ndarray, shape (rho + 1,)
    """
    return prediction_row(tau, rho)


def weighting_matrix(tau: float, rho: int, kh: int, dt: float) -> np.ndarray:
    """T_hat = (k_h dt) T_y T_y^T (eqs. 16-17): the ``paper`` weighting.

    Returns
    -------
    numpy.ndarray, shape (rho + 1, rho + 1)
    """
    return weighting_of("paper", tau, rho, kh, dt)


def require_relative_degree(analysis: Analysis) -> int:
    """The relative degree, or the analysis's reason why there is none (AnalysisError)."""
    from ..errors import AnalysisError
    if analysis.relative_degree is None:
        raise AnalysisError(analysis.failure or "the relative degree is not defined")
    return analysis.relative_degree


def require_relative_degrees(analysis: Analysis) -> tuple[int, ...]:
    """The vector relative degree (rho_1 .. rho_m), or the analysis's reason why it is not
    defined at x0 (AnalysisError)."""
    from ..errors import AnalysisError
    if analysis.relative_degrees is None or not analysis.relative_degree_defined:
        raise AnalysisError(analysis.decoupling_failure or analysis.failure
                            or "the vector relative degree is not defined")
    return analysis.relative_degrees


def reference_derivatives(plant: SymbolicPlant, rho: int, output: int | None = None) -> list[sp.Expr]:
    """[w, w', ..., w^(rho)] of the reference (of output ``output`` for several outputs),
    nominal parameters substituted, distributions tidied."""
    w = (plant.reference if output is None else plant.references[output]).subs(plant.nominal_substitutions())
    return [tidy_derivative(sp.diff(w, TIME, i)) if i else w for i in range(rho + 1)]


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


def _weighting(plant: SymbolicPlant, tuning: DtnmpcTuning, rho: int, dt: float) -> np.ndarray:
    """T_hat of the tuning's weighting (see :mod:`dtnmpc_cli.controllers.weighting`)."""
    q = tuning.derivative_weights
    if q is not None and len(q) != rho:
        raise SpecError(f"{len(q)} derivative weights given but the relative degree is {rho}; "
                        f"give q_1 .. q_{rho}", file=plant.file, key="controllers.dtnmpc.derivative_weights")
    return weighting_of(tuning.weighting, float(tuning.Ty), rho, int(tuning.kh), dt, q)


def tuning_arguments(tuning: DtnmpcTuning, rho: int, dt: float, plant: SymbolicPlant) -> tuple[float, ...]:
    """The values of a parametric DT-NMPC law's tuning arguments: (T_hat[rho, 0..rho], lambda R).

    Parameters
    ----------
    tuning : DtnmpcTuning
    rho : int
    dt : float
    plant : SymbolicPlant
        Names its file in a message about the derivative weights.

    Returns
    -------
    tuple of float, length rho + 2
    """
    t_hat = _weighting(plant, tuning, rho, dt)
    lam_r = float(tuning.lambda_) * int(tuning.kh) * float(tuning.Rbar)
    return (*[float(v) for v in t_hat[rho]], float(lam_r))


def mimo_tuning_arguments(tuning: DtnmpcTuning, rhos: Sequence[int], dt: float, plant: SymbolicPlant
                          ) -> tuple[float, ...]:
    """The values of a parametric MIMO DT-NMPC law's tuning arguments.

    (T_hat_1[rho_1, 0..rho_1], ..., T_hat_m[rho_m, 0..rho_m], lambda R_1 .. lambda R_m), each
    block output i's weighting with its own tau_i (``Ty`` one number or one per output),
    lambda R_i = lambda k_h R_bar_i.

    Returns
    -------
    tuple of float, length sum(rho_i + 1) + m
    """
    m = len(rhos)
    taus = per_channel(tuning.Ty, m, "controllers.dtnmpc.Ty", plant)
    rbars = per_channel(tuning.Rbar, m, "controllers.dtnmpc.Rbar", plant)
    kh, lam = int(tuning.kh), float(tuning.lambda_)
    rows = []
    for i, rho in enumerate(rhos):
        t_hat = weighting_of(tuning.weighting, taus[i], rho, kh, dt, tuning.derivative_weights)
        rows.extend(float(v) for v in t_hat[rho])
    return (*rows, *(lam * kh * r for r in rbars))


def design_dtnmpc(analysis: Analysis, tuning: DtnmpcTuning | None = None, dt: float | None = None,
                  u_d: float | None = None, *, parametric: bool = False) -> CompiledLaw:
    """Synthesise the DT-NMPC law (20).

    u = u_d - (H^T T_hat H + lambda R)^(-1) H^T T_hat (M + H u_d), with
    T_hat = k_h dt T_y T_y^T, R = k_h R_bar, H = [0, ..., 0, L_g L_f^(rho-1) h],
    M = [h - w, L_f h - w', ..., L_f^rho h - w^(rho)]. For a scalar input the
    inverse is a division, written out below.

    Parameters
    ----------
    analysis : Analysis
    tuning : DtnmpcTuning, optional
        The tuning (default: the plant file's ``[controllers.dtnmpc]``).
    dt : float, optional
        Sampling time (default: the plant file's).
    u_d : float, optional
        Steady-state input; by default found from the reference equilibrium.
    parametric : bool
        Compile row rho of T_hat (r_0 .. r_rho) and lambda R (q) as tuning arguments
        instead of constants: u = u_d - A (sum_i r_i M_i + r_rho A u_d) / (r_rho A^2 + q),
        A = L_g L_f^(rho-1) h, so a search varies them without compiling again
        (:meth:`CompiledLaw.with_tuning_values`, :func:`tuning_arguments`). For m > 1 inputs:
        the rows T_hat_i[rho_i, 0..rho_i] of every output, then lambda R_1 .. lambda R_m
        (:func:`mimo_tuning_arguments`), d_i and lambda R_i read by the numeric assembly.

    Returns
    -------
    CompiledLaw
    """
    from . import file_settings, file_tuning
    plant = analysis.plant
    tuning = file_tuning(plant, "dtnmpc") if tuning is None else tuning
    dt = float(file_settings(plant).dt if dt is None else dt)
    if plant.m > 1:
        return _design_dtnmpc_mimo(analysis, tuning, dt, u_d, parametric)
    rho = require_relative_degree(analysis)
    subs = plant.nominal_substitutions()
    layout = law_layout(plant)
    ud_sym = layout.steady_inputs[0]
    exact = [e.subs(subs) for e in analysis.lie_derivatives]
    lie = discrete_lie_derivatives(plant, exact, layout.previous) if tuning.lie == "discrete" else exact
    dec = analysis.decoupling_term.subs(subs)
    w = reference_derivatives(plant, rho)
    ty = prediction_weights(float(tuning.Ty), rho)
    kh, rbar, lam = int(tuning.kh), float(tuning.Rbar), float(tuning.lambda_)
    t_hat = _weighting(plant, tuning, rho, dt)
    names, values = (), ()
    if parametric:
        r = [sp.Dummy(f"r{i}", real=True) for i in range(rho + 1)]
        q = sp.Dummy("lamR", real=True)
        s = sum((r[i] * (lie[i] - w[i]) for i in range(rho + 1)), sp.Integer(0))
        u = ud_sym - dec * (s + r[rho] * dec * ud_sym) / (r[rho] * dec ** 2 + q)
        layout = layout.with_tuning([*r, q])
        names = (*(f"r_{i}" for i in range(rho + 1)), "lambda_R")
        values = tuning_arguments(tuning, rho, dt, plant)
    elif tuning.weighting == "paper":
        # row rho of T_hat is c1 a_r T_y: factored so, as the paper writes it
        c1, a_r, lam_r = kh * dt, float(ty[rho]), lam * kh * rbar
        s = sum((float(ty[i]) * (lie[i] - w[i]) for i in range(rho + 1)), sp.Integer(0))
        u = ud_sym - c1 * a_r * dec * (s + a_r * dec * ud_sym) / (c1 * a_r ** 2 * dec ** 2 + lam_r)
    else:
        lam_r = lam * kh * rbar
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
    law = CompiledLaw("dtnmpc", rho, [u, sp.nan, dec], layout, float(u_d), None, warnings,
                      quasi_static=quasi_static, tuning_names=names, tuning_values=values,
                      u_d_is_equilibrium=bool(tuning.offset_free), plant=plant)
    # a number, always: for a quasi-static u_d, the profile's value at t = 0 (the flag says it varies)
    shown_u_d = float(law.steady_state_inputs(np.array([0.0]))[0]) if quasi_static else float(u_d)
    warnings.extend(law.steady_state_warnings(np.array([0.0])))
    law.design = DtnmpcDesign(
        T_y=ty.tolist(), T_hat=t_hat.tolist(), R=kh * rbar, lambda_=lam,
        H_at_x0=[0.0] * rho + [analysis.decoupling_at_x0], u_d=shown_u_d, u_d_quasi_static=quasi_static,
        lie=tuning.lie, dt=dt, weighting=tuning.weighting,
        error_polynomial_lambda0=[float(c) for c in t_hat[rho]],
        derivative_weights=None if tuning.derivative_weights is None
        else [float(q) for q in tuning.derivative_weights])
    return law


def per_channel(value, count: int, key: str, plant: SymbolicPlant) -> list[float]:
    """A tuning value given as one number or one per channel, as a list of ``count`` floats."""
    if isinstance(value, (list, tuple)):
        if len(value) != count:
            raise SpecError(f"{len(value)} values given, {count} expected (one per channel, or one number)",
                            file=plant.file, key=key)
        return [float(v) for v in value]
    return [float(value)] * count


def _design_dtnmpc_mimo(analysis: Analysis, tuning: DtnmpcTuning, dt: float, u_d, parametric: bool
                        ) -> CompiledLaw:
    """Law (20) for a square plant of m inputs and outputs (T_hat block diagonal).

    Block i of T_hat is output i's weighting of order rho_i with its own tau_i; H has
    row i of A(x) at the last entry of block i; R = k_h diag(R_bar). The law is
    assembled numerically from A(x) and s_i = sum_k T_hat_i[rho_i, k] M_i,k
    (:func:`~dtnmpc_cli.controllers.assembly.dtnmpc_assembly`).
    """
    from .assembly import dtnmpc_assembly, dtnmpc_parametric_assembly
    plant = analysis.plant
    m = plant.m
    rhos = require_relative_degrees(analysis)
    taus = per_channel(tuning.Ty, m, "controllers.dtnmpc.Ty", plant)
    rbars = per_channel(tuning.Rbar, m, "controllers.dtnmpc.Rbar", plant)
    kh, lam = int(tuning.kh), float(tuning.lambda_)
    subs = plant.nominal_substitutions()
    layout = law_layout(plant, m)
    A = analysis.decoupling_matrix.subs(subs)
    pieces = [A[i, j] for i in range(m) for j in range(m)]
    t_hats, t_ys, d, row_symbols = [], [], [], []
    for i, rho in enumerate(rhos):
        exact = [e.subs(subs) for e in analysis.output_lie_derivatives[i]]
        lie = discrete_lie_derivatives(plant, exact, layout.previous) if tuning.lie == "discrete" else exact
        w = reference_derivatives(plant, rho, i)
        q = tuning.derivative_weights
        if q is not None and len(q) != rho:
            raise SpecError(f"{len(q)} derivative weights given but output {i + 1} has relative degree "
                            f"{rho}; give q_1 .. q_{rho}", file=plant.file,
                            key="controllers.dtnmpc.derivative_weights")
        t_hat = weighting_of(tuning.weighting, taus[i], rho, kh, dt, q)
        row = [float(v) for v in t_hat[rho]]
        if parametric:  # the row as symbols: a search binds it per lane
            r = [sp.Dummy(f"r{i + 1}_{k}", real=True) for k in range(rho + 1)]
            row_symbols.append(r)
            pieces.append(sum((r[k] * (lie[k] - w[k]) for k in range(rho + 1)), sp.Integer(0)))
        else:
            pieces.append(sum((row[k] * (lie[k] - w[k]) for k in range(rho + 1)), sp.Integer(0)))
        t_hats.append(t_hat.tolist())
        t_ys.append(prediction_weights(taus[i], rho).tolist())
        d.append(row[rho])
    lam_r = [lam * kh * r for r in rbars]
    names, values, assembly = (), (), None
    if parametric:
        # d_i (the row's last entry) and lambda R_i are read by the assembly at evaluation:
        # they are pieces after s, the tuning symbols themselves
        lam_symbols = [sp.Dummy(f"lamR{i + 1}", real=True) for i in range(m)]
        pieces.extend([r[-1] for r in row_symbols] + lam_symbols)
        layout = layout.with_tuning([*(v for r in row_symbols for v in r), *lam_symbols])
        names = (*(f"r{i + 1}_{k}" for i, r in enumerate(row_symbols) for k in range(len(r))),
                 *(f"lambda_R{i + 1}" for i in range(m)))
        values = mimo_tuning_arguments(tuning, rhos, dt, plant)
        assembly = dtnmpc_parametric_assembly(m)
    else:
        assembly = dtnmpc_assembly(m, d, lam_r)
    warnings = []
    quasi_static = False
    if u_d is None:
        quasi_static = tuning.offset_free and not plant.reference_is_constant
        if quasi_static:
            u_d = np.zeros(m)
        else:
            u_d, warn = _steady_state_input(plant, enabled=tuning.offset_free)
            if warn:
                warnings.append(warn)
    u_d = np.broadcast_to(np.asarray(u_d, dtype=float), (m,)).copy()
    law = CompiledLaw("dtnmpc", max(rhos), pieces, layout, u_d, None, warnings,
                      quasi_static=quasi_static, u_d_is_equilibrium=bool(tuning.offset_free),
                      tuning_names=names, tuning_values=values, assembly=assembly, plant=plant)
    shown = law.steady_state_inputs(np.array([0.0]))[0] if quasi_static else u_d
    warnings.extend(law.steady_state_warnings(np.array([0.0])))
    law.design = DtnmpcDesign(
        T_y=t_ys, T_hat=t_hats, R=[kh * r for r in rbars], lambda_=lam,
        H_at_x0=np.asarray(analysis.decoupling_matrix_at_x0, dtype=float).tolist(),
        u_d=[float(v) for v in np.ravel(shown)], u_d_quasi_static=quasi_static, lie=tuning.lie, dt=dt,
        weighting=tuning.weighting, error_polynomial_lambda0=[t[r] for t, r in zip(t_hats, rhos)],
        derivative_weights=None if tuning.derivative_weights is None
        else [float(q) for q in tuning.derivative_weights])
    return law


def _steady_state_input(plant: SymbolicPlant, enabled: bool = True) -> tuple[float, str | None]:
    if not enabled:
        return 0.0, None
    from ..equilibrium import find_equilibrium
    subs = plant.nominal_substitutions()
    if plant.m > 1:
        w = np.array([float(r.subs(subs)) for r in plant.references])
        eq = find_equilibrium(plant, w)
        if eq is None:
            shown = ", ".join(f"{v:g}" for v in w)
            return np.zeros(plant.m), (f"DT-NMPC: no equilibrium with h(x) = [{shown}] was found, so "
                                       "the steady-state input u_d is set to 0; expect an offset")
        return np.asarray(eq[1], dtype=float), None
    w = float(plant.reference.subs(subs))
    eq = find_equilibrium(plant, w)
    if eq is None:
        return 0.0, (f"DT-NMPC: no equilibrium with h(x) = {w:g} was found, so the steady-state "
                     "input u_d is set to 0; expect an offset")
    return float(eq[1]), None
