"""The feedback-linearising law (5) with pole placement on the error dynamics.

u = (v - L_f^rho h) / (L_g L_f^(rho-1) h), v = w^(rho) - sum_i k_i (L_f^i h - w^(i)).
The gains come from the tuning: given directly, from given poles (Ackermann's
formula on a chain of integrators), or from Bessel poles of a settling time.
One design for every number of inputs m: m = 1 is the 1 x 1 case (:func:`design_flc`).
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from ..analysis import Analysis
from ..errors import AnalysisError, SpecError
from ..expressions import Name, parse_complex, parse_expression
from ..spec import FlcTuning
from ..symbolic import SymbolicPlant
from . import file_tuning
from .assembly import FlcAssembly
from .dtnmpc import decoupling_matrix as _decoupling_matrix
from .dtnmpc import per_channel, reference_derivatives, require_relative_degrees
from .law import CompiledLaw, FlcDesign, law_layout

__all__ = ["BESSEL_POLES_1S", "bessel_poles", "derived_bessel_poles_1s", "gains_from_poles",
           "flc_gains", "flc_gain_values", "flc_pole_values", "channel_gains", "design_flc"]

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
    from scipy import signal  # start-up time: 0.6 s of import that only this design needs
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


def flc_gain_values(plant: SymbolicPlant, tuning: FlcTuning) -> list[float] | None:
    """The numeric gains of a tuning that gives them (expressions in the plant's parameters), else None."""
    if tuning.gains is None:
        return None
    names = {n: Name(s, float(v)) for n, s, v in zip(plant.parameter_names, plant.parameters,
                                                       plant.parameter_values)}
    return [_number(parse_expression(src, names)[1]) for src in tuning.gains]


def _number(value: float | None) -> float:
    """A parsed plant-file number (the parser gives None only for an expression of the states)."""
    if value is None:
        raise ValueError("a gain must be a number")
    return float(value)


def flc_pole_values(tuning: FlcTuning) -> list[complex] | None:
    """The poles of a tuning that gives them, else None."""
    if tuning.poles is None:
        return None
    return [parse_complex(p) for p in tuning.poles]


def flc_gains(analysis: Analysis, tuning: FlcTuning | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """The FLC gains [k_0 .. k_(rho-1)] of one input and the poles they place (None for given
    gains): :func:`channel_gains` of output 0.

    Raises
    ------
    SpecError
        When the gains or poles are not finite numbers (an overflow, e.g. a
        ``bessel_settling_time`` of 1e-200), naming the key they came from.
    """
    plant = analysis.plant
    flc = file_tuning(analysis.settings, "flc") if tuning is None else tuning
    return channel_gains(plant, flc, 0, require_relative_degrees(analysis)[0])


def _finite_design(plant: SymbolicPlant, key: str, gains: np.ndarray, poles):
    """Refuse gains or poles that are not finite (they overflowed), naming their key."""
    values = np.concatenate([np.abs(gains), [] if poles is None else np.abs(np.asarray(poles))])
    if not np.all(np.isfinite(values)):
        shown = ", ".join(f"{g:.4g}" for g in gains)
        raise SpecError(f"the FLC gains are not finite numbers ({shown}): the design overflows "
                        "double precision; choose a value of ordinary size",
                        file=plant.file, key=f"controllers.flc.{key}")
    return gains, poles


def channel_gains(plant: SymbolicPlant, tuning: FlcTuning, i: int, rho: int):
    """Output i's gains [k_i0 .. k_i(rho-1)] and poles (None for given gains).

    The tuning gives one list for every output, or one per output; for one input the
    messages and keys name no output.
    """
    key = "controllers.flc"
    one = plant.m == 1
    at = "" if one else f"[{i}]"
    given = "given" if one else f"given for output {i + 1}"
    degree = "the relative degree" if one else "its relative degree"
    if tuning.gains is not None:
        rows: list = list(tuning.gains)
        row = rows[i] if isinstance(rows[0], (list, tuple)) else rows
        names = {n: Name(s, float(v)) for n, s, v in zip(plant.parameter_names, plant.parameters,
                                                           plant.parameter_values)}
        gains = np.array([_number(parse_expression(src, names)[1]) for src in row])
        if len(gains) != rho:
            raise SpecError(f"{len(gains)} gains {given} but {degree} is {rho}; give k_0 .. k_{rho - 1}",
                            file=plant.file, key=f"{key}.gains{at}")
        return _finite_design(plant, f"gains{at}", gains, None)
    if tuning.poles is not None:
        rows = list(tuning.poles)
        row = rows[i] if isinstance(rows[0], (list, tuple)) else rows
        poles = np.array([parse_complex(p) for p in row])
        if len(poles) != rho:
            raise SpecError(f"{len(poles)} poles {given} but {degree} is {rho}; give {rho} poles",
                            file=plant.file, key=f"{key}.poles{at}")
        try:
            with np.errstate(all="ignore"):
                gains = gains_from_poles(poles)
        except AnalysisError as exc:
            raise SpecError(str(exc), file=plant.file, key=f"{key}.poles{at}") from None
        return _finite_design(plant, f"poles{at}", gains, poles)
    ts = per_channel(tuning.bessel_settling_time, plant.m, f"{key}.bessel_settling_time", plant)[i]
    with np.errstate(all="ignore"):
        poles = bessel_poles(rho, ts)
        gains = gains_from_poles(poles) if np.all(np.isfinite(poles)) else np.full(rho, np.nan)
    return _finite_design(plant, "bessel_settling_time", gains, poles)


def design_flc(analysis: Analysis, tuning: FlcTuning | None = None, *, parametric: bool = False
               ) -> CompiledLaw:
    """Synthesise the feedback-linearising law (5) for a square plant of m >= 1 inputs and outputs.

    u = A(x)^(-1) (v - b(x)), b_i = L_f^rho_i h_i, v_i = w_i^(rho_i) - sum_k k_ik (L_f^k h_i - w_i^(k))
    (for one input u = (v - L_f^rho h) / (L_g L_f^(rho-1) h)); the pieces are A(x), v and b,
    the assembly :class:`~dtnmpc_cli.controllers.assembly.FlcAssembly`.

    Parameters
    ----------
    analysis : Analysis
    tuning : FlcTuning, optional
        The tuning (default: the plant file's ``[controllers.flc]``).
    parametric : bool
        Compile the gains k_i0 .. k_i(rho_i - 1) of every output, in order, as tuning
        arguments instead of constants (named ``k_0 ..`` for one input, ``ki_k`` for
        several; :meth:`CompiledLaw.with_tuning_values`).

    Returns
    -------
    CompiledLaw
    """
    plant, settings = analysis.plant, analysis.settings
    tuning = file_tuning(settings, "flc") if tuning is None else tuning
    m = plant.m
    rhos = require_relative_degrees(analysis)
    subs = plant.nominal_substitutions()
    layout = law_layout(plant, m)
    A = _decoupling_matrix(analysis).subs(subs)
    vs, bs, all_gains, all_poles, warnings = [], [], [], [], []
    gain_symbols: list = []
    names: list[str] = []
    values: list[float] = []
    for i, rho in enumerate(rhos):
        gains, poles = channel_gains(plant, tuning, i, rho)
        lie = [e.subs(subs) for e in analysis.output_lie_derivatives[i]]
        w = reference_derivatives(plant, settings, rho, i)
        k: list
        if parametric:  # the gains as symbols: a search binds them (per lane)
            k = [sp.Dummy(f"k{j}" if m == 1 else f"k{i + 1}_{j}", real=True) for j in range(rho)]
            gain_symbols.extend(k)
            names.extend(f"k_{j}" if m == 1 else f"k{i + 1}_{j}" for j in range(rho))
            values.extend(float(g) for g in gains)
        else:
            k = [float(g) for g in gains]
        vs.append(w[rho] - sum((k[j] * (lie[j] - w[j]) for j in range(rho)), sp.Integer(0)))
        bs.append(lie[rho])
        if poles is None:
            poles = np.roots(np.concatenate([[1.0], gains[::-1]]))
        if np.any(np.real(poles) >= 0):
            whose = "the error dynamics" if m == 1 else f"output {i + 1}'s error dynamics"
            warnings.append(f"FLC: a pole of {whose} has a non-negative real part: "
                            + ", ".join(f"{p:.4g}" for p in poles))
        all_gains.append(gains.tolist())
        all_poles.append([[float(p.real), float(p.imag)] for p in np.asarray(poles, dtype=complex)])
    pieces = [A[i, j] for i in range(m) for j in range(m)] + vs + bs
    if parametric:
        layout = layout.with_tuning(gain_symbols)
    # one input: the design prints one list of gains and poles, not one per output
    design = FlcDesign(all_gains[0], all_poles[0]) if m == 1 else FlcDesign(all_gains, all_poles)
    return CompiledLaw("flc", max(rhos), pieces, FlcAssembly(m), layout, 0.0 if m == 1 else np.zeros(m),
                       design, warnings, tuning_names=tuple(names), tuning_values=tuple(values), plant=plant,
                       settings=settings)
