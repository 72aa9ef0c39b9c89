"""The DT-NMPC law (20): closed form from Taylor prediction and Lie derivatives.

u = u_d - (H^T T_hat H + lambda R)^(-1) H^T T_hat (M + H u_d), with
T_hat the weighting (:mod:`dtnmpc_cli.controllers.weighting`), R = k_h R_bar,
H = [0, ..., 0, L_g L_f^(rho-1) h] and M = [h - w, L_f h - w', ..., L_f^rho h - w^(rho)].
For a scalar input the inverse is a division. One design for every number of inputs m:
m = 1 is the 1 x 1 case (:func:`design_dtnmpc`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import sympy as sp

from ..analysis import Analysis, tidy_derivative
from ..equilibrium import find_equilibrium
from ..errors import AnalysisError, SpecError
from ..settings import PlantSettings
from ..spec import DtnmpcTuning
from ..symbolic import TIME, SymbolicPlant
from . import file_tuning
from .assembly import DtnmpcAssembly
from .law import CompiledLaw, DtnmpcDesign, law_layout
from .weighting import prediction_row
from .weighting import weighting_matrix as weighting_of

__all__ = ["design_dtnmpc", "discrete_lie_derivatives", "prediction_weights", "weighting_matrix",
           "reference_derivatives", "tuning_arguments", "mimo_tuning_arguments", "require_relative_degree",
           "require_relative_degrees", "per_channel", "decoupling_matrix"]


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


def require_relative_degrees(analysis: Analysis) -> tuple[int, ...]:
    """The (vector) relative degree (rho_1 .. rho_m), or the analysis's reason why there is none
    (AnalysisError); for m > 1 also when A(x0) is singular."""
    undefined = analysis.relative_degrees is None or (analysis.plant.is_mimo
                                                      and not analysis.relative_degree_defined)
    if undefined:
        raise AnalysisError(analysis.decoupling_failure or analysis.failure
                            or "the relative degree is not defined")
    return tuple(analysis.relative_degrees or ())


def decoupling_matrix(analysis: Analysis) -> sp.Matrix:
    """A(x) of the analysis, shape (m, m) (AnalysisError when it is not defined)."""
    if analysis.decoupling_matrix is None:
        raise AnalysisError(analysis.failure or "the decoupling matrix is not defined")
    return analysis.decoupling_matrix


def require_relative_degree(analysis: Analysis) -> int:
    """The relative degree max(rho_i) (the one of a single input), or why there is none (AnalysisError)."""
    return max(require_relative_degrees(analysis))


def reference_derivatives(plant: SymbolicPlant, settings: PlantSettings, rho: int,
                          output: int | None = None) -> list[sp.Expr]:
    """[w, w', ..., w^(rho)] of the reference (of output ``output`` for several outputs),
    nominal parameters substituted, distributions tidied."""
    w = (settings.reference if output is None else settings.references[output]).subs(plant.nominal_substitutions())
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


def discrete_lie_derivatives(plant: SymbolicPlant, exact: Sequence[sp.Expr], previous) -> list[sp.Expr]:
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


def _weighting(plant: SymbolicPlant, tuning: DtnmpcTuning, tau: float, rho: int, dt: float,
               output: int) -> np.ndarray:
    """T_hat of output ``output`` for the tuning's weighting (:mod:`dtnmpc_cli.controllers.weighting`)."""
    q = tuning.derivative_weights
    if q is not None and len(q) != rho:
        whose = "the relative degree is" if plant.m == 1 else f"output {output + 1} has relative degree"
        raise SpecError(f"{len(q)} derivative weights given but {whose} {rho}; give q_1 .. q_{rho}",
                        file=plant.file, key="controllers.dtnmpc.derivative_weights")
    return weighting_of(tuning.weighting, tau, rho, int(tuning.kh), dt, q)


def tuning_arguments(tuning: DtnmpcTuning, rhos: Sequence[int] | int, dt: float, plant: SymbolicPlant
                     ) -> tuple[float, ...]:
    """The values of a parametric DT-NMPC law's tuning arguments.

    (T_hat_1[rho_1, 0..rho_1], ..., T_hat_m[rho_m, 0..rho_m], lambda R_1 .. lambda R_m), each
    block output i's weighting with its own tau_i (``Ty`` one number or one per output),
    lambda R_i = lambda k_h R_bar_i.

    Parameters
    ----------
    tuning : DtnmpcTuning
    rhos : sequence of int, length m (an int for one input)
    dt : float
    plant : SymbolicPlant
        Names its file in a message about the derivative weights.

    Returns
    -------
    tuple of float, length sum(rho_i + 1) + m
    """
    rhos = (rhos,) if isinstance(rhos, int) else tuple(rhos)
    m = len(rhos)
    taus = per_channel(tuning.Ty, m, "controllers.dtnmpc.Ty", plant)
    rbars = per_channel(tuning.Rbar, m, "controllers.dtnmpc.Rbar", plant)
    kh, lam = int(tuning.kh), float(tuning.lambda_)
    rows: list[float] = []
    for i, rho in enumerate(rhos):
        rows.extend(float(v) for v in _weighting(plant, tuning, taus[i], rho, dt, i)[rho])
    return (*rows, *(lam * kh * r for r in rbars))


#: The former name of :func:`tuning_arguments` for several inputs (the same function).
mimo_tuning_arguments = tuning_arguments


def per_channel(value, count: int, key: str, plant: SymbolicPlant) -> list[float]:
    """A tuning value given as one number or one per channel, as a list of ``count`` floats."""
    if isinstance(value, (list, tuple)):
        if len(value) != count:
            raise SpecError(f"{len(value)} values given, {count} expected (one per channel, or one number)",
                            file=plant.file, key=key)
        return [float(v) for v in value]
    return [float(value)] * count


def design_dtnmpc(analysis: Analysis, tuning: DtnmpcTuning | None = None, dt: float | None = None,
                  u_d=None, *, parametric: bool = False) -> CompiledLaw:
    """Synthesise the DT-NMPC law (20) for a square plant of m >= 1 inputs and outputs.

    u = u_d - (H^T T_hat H + lambda R)^(-1) H^T T_hat (M + H u_d), with T_hat block
    diagonal (block i: output i's weighting of order rho_i with its own tau_i, eqs. 9,
    16-17 for the ``paper`` weighting), R = k_h diag(R_bar), H with row i of A(x) at the
    last entry of block i and M_i = [h_i - w_i, ..., L_f^rho_i h_i - w_i^(rho_i)]. The
    pieces are A(x) and s_i = sum_k T_hat_i[rho_i, k] M_i,k; the assembly
    (:class:`~dtnmpc_cli.controllers.assembly.DtnmpcAssembly`) solves the m x m system.
    For one input the inverse is a division, compiled as one expression; with the paper
    weighting it is factored as the paper writes it, row rho of T_hat = k_h dt T_y[rho] T_y.

    Parameters
    ----------
    analysis : Analysis
    tuning : DtnmpcTuning, optional
        The tuning (default: the plant file's ``[controllers.dtnmpc]``).
    dt : float, optional
        Sampling time (default: the plant file's).
    u_d : float or sequence of m floats, optional
        Steady-state input; by default found from the reference equilibrium.
    parametric : bool
        Compile the rows T_hat_i[rho_i, 0..rho_i] of every output and lambda R_1 ..
        lambda R_m as tuning arguments instead of constants (named ``r_0 .. r_rho``,
        ``lambda_R`` for one input; ``ri_k``, ``lambda_Ri`` for several), so a search
        varies them without compiling again (:meth:`CompiledLaw.with_tuning_values`,
        :func:`tuning_arguments`).

    Returns
    -------
    CompiledLaw
    """
    plant, settings = analysis.plant, analysis.settings
    tuning = file_tuning(settings, "dtnmpc") if tuning is None else tuning
    dt = float(settings.simulation.dt if dt is None else dt)
    m = plant.m
    rhos = require_relative_degrees(analysis)
    taus = per_channel(tuning.Ty, m, "controllers.dtnmpc.Ty", plant)
    rbars = per_channel(tuning.Rbar, m, "controllers.dtnmpc.Rbar", plant)
    kh, lam = int(tuning.kh), float(tuning.lambda_)
    subs = plant.nominal_substitutions()
    layout = law_layout(plant, m)
    A = decoupling_matrix(analysis).subs(subs)
    pieces = [A[i, j] for i in range(m) for j in range(m)]
    lam_r = [lam * kh * r for r in rbars]
    t_hats, t_ys, d, row_symbols = [], [], [], []
    gain = weight = None
    for i, rho in enumerate(rhos):
        exact = [e.subs(subs) for e in analysis.output_lie_derivatives[i]]
        lie = discrete_lie_derivatives(plant, exact, layout.previous) if tuning.lie == "discrete" else exact
        w = reference_derivatives(plant, settings, rho, i)
        ty = prediction_weights(taus[i], rho)
        t_hat = _weighting(plant, tuning, taus[i], rho, dt, i)
        row = [float(v) for v in t_hat[rho]]
        if parametric:  # the row as symbols: a search binds it (per lane)
            r = [sp.Dummy(f"r{k}" if m == 1 else f"r{i + 1}_{k}", real=True) for k in range(rho + 1)]
            row_symbols.append(r)
            weights, d_i = r, r[rho]
        elif m == 1 and tuning.weighting == "paper":
            # row rho of T_hat is c1 a_r T_y: factored so, as the paper writes it
            c1, a_r = kh * dt, float(ty[rho])
            weights, d_i = [float(v) for v in ty], c1 * a_r ** 2
            gain, weight = c1 * a_r, a_r
        else:
            weights, d_i = row, row[rho]
        pieces.append(sum((weights[k] * (lie[k] - w[k]) for k in range(rho + 1)), sp.Integer(0)))
        t_hats.append(t_hat.tolist())
        t_ys.append(ty.tolist())
        d.append(d_i)
    names: tuple = ()
    values: tuple = ()
    if parametric:
        lam_symbols = [sp.Dummy("lamR" if m == 1 else f"lamR{i + 1}", real=True) for i in range(m)]
        layout = layout.with_tuning([*(v for r in row_symbols for v in r), *lam_symbols])
        names = (*(f"r_{k}" if m == 1 else f"r{i + 1}_{k}" for i, r in enumerate(row_symbols)
                   for k in range(len(r))),
                 *("lambda_R" if m == 1 else f"lambda_R{i + 1}" for i in range(m)))
        values = tuning_arguments(tuning, rhos, dt, plant)
        assembly = DtnmpcAssembly(tuple(d), tuple(lam_symbols))
    else:
        assembly = DtnmpcAssembly(tuple(d), tuple(lam_r), gain, weight)
    warnings: list[str] = []
    quasi_static = False
    if u_d is None:
        quasi_static = tuning.offset_free and not settings.reference_is_constant
        if quasi_static:
            u_d = np.zeros(m)
        else:
            u_d, warn = _steady_state_input(plant, settings, enabled=tuning.offset_free)
            if warn:
                warnings.append(warn)
    u_d = np.broadcast_to(np.asarray(u_d, dtype=float), (m,)).copy()
    law = CompiledLaw("dtnmpc", max(rhos), pieces, assembly, layout, float(u_d[0]) if m == 1 else u_d, None,
                      warnings, quasi_static=quasi_static, tuning_names=names, tuning_values=values,
                      u_d_is_equilibrium=bool(tuning.offset_free), plant=plant, settings=settings)
    shown = np.ravel(law.steady_state_inputs(np.array([0.0]))[0]) if quasi_static else u_d
    warnings.extend(law.steady_state_warnings(np.array([0.0])))
    one = m == 1  # one input: the design prints scalars and the H vector, not per-output lists
    law.design = DtnmpcDesign(
        T_y=t_ys[0] if one else t_ys, T_hat=t_hats[0] if one else t_hats,
        R=kh * rbars[0] if one else [kh * r for r in rbars], lambda_=lam,
        H_at_x0=([0.0] * rhos[0] + [analysis.decoupling_at_x0]) if one
        else np.asarray(analysis.decoupling_matrix_at_x0, dtype=float).tolist(),
        u_d=float(shown[0]) if one else [float(v) for v in shown], u_d_quasi_static=quasi_static,
        lie=tuning.lie, dt=dt, weighting=tuning.weighting,
        error_polynomial_lambda0=t_hats[0][rhos[0]] if one else [t[r] for t, r in zip(t_hats, rhos)],
        derivative_weights=None if tuning.derivative_weights is None
        else [float(q) for q in tuning.derivative_weights])
    return law


def _steady_state_input(plant: SymbolicPlant, settings: PlantSettings, enabled: bool = True):
    """u_d of the reference equilibrium (m floats; a float for one input) and a warning, or None."""
    if not enabled:
        return np.zeros(plant.m), None
    w = settings.nominal_references(plant)
    eq = find_equilibrium(plant, w, x0=settings.x0)
    if eq is None:
        shown = f"{w[0]:g}" if plant.m == 1 else "[" + ", ".join(f"{v:g}" for v in w) + "]"
        return np.zeros(plant.m), (f"DT-NMPC: no equilibrium with h(x) = {shown} was found, so the "
                                   "steady-state input u_d is set to 0; expect an offset")
    return np.ravel(np.asarray(eq[1], dtype=float)), None
