"""The DT-NMPC weighting matrices T_hat and their lambda = 0 error polynomials.

Law (20) weighs the predicted output error through a (rho + 1)-square matrix
T_hat acting on M = [h - w, L_f h - w', ..., L_f^rho h - w^(rho)]. Three
weightings are offered (key ``weighting`` of ``[controllers.dtnmpc]``):

- ``paper``: T_hat = k_h dt T_y T_y^T with T_y = [1, tau, ..., tau^rho/rho!]
  (eqs. 9, 16-17): rank one, the error predicted at the single time tau;
- ``integral``: the Gram matrix of T(s) = [1, s, ..., s^rho/rho!] over the
  horizon [0, h], h = k_h dt (Chen, Ballance and Gawthrop, Automatica 2003):
  T_hat[i, j] = h^(i+j+1) / ((i+j+1) i! j!); tau plays no part;
- ``derivative``: T_hat = k_h dt (T_y T_y^T + sum_k q_k T_y^(k) T_y^(k)^T),
  T_y^(k) the k-th derivative of T_y in tau, so the predicted output
  derivatives e^(k)(tau) are penalised too. The q_k are relative to the
  paper's term (k_h dt multiplies both), so k_h still cancels from the law.

For a scalar input, H = [0, ..., 0, A] with A = L_g L_f^(rho-1) h, and law (20)
is

    u = u_d - A (sum_i T_hat[rho, i] M_i + T_hat[rho, rho] A u_d)
              / (T_hat[rho, rho] A^2 + lambda R).

As lambda -> 0 it enforces sum_i T_hat[rho, i] e^(i) = 0 with e = y - w: the
error dynamics are the polynomial whose coefficients are row rho of T_hat.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .. import choices

__all__ = ["WEIGHTINGS", "prediction_row", "row_derivative", "gram_matrix", "weighting_matrix",
           "error_polynomial", "error_damping", "derivative_damping", "describe_error_polynomial"]

#: The DT-NMPC weightings T_hat of ``[controllers.dtnmpc] weighting``.
WEIGHTINGS = choices.WEIGHTINGS


def prediction_row(tau: float, rho: int) -> np.ndarray:
    """T_y = [1, tau, tau^2/2!, ..., tau^rho/rho!] (eq. 9).

    Returns
    -------
    numpy.ndarray, shape (rho + 1,)
    """
    return np.array([tau ** i / math.factorial(i) for i in range(rho + 1)])


def row_derivative(tau: float, rho: int, k: int) -> np.ndarray:
    """T_y^(k): the k-th derivative of T_y in tau, entries tau^(i-k)/(i-k)! for i >= k, else 0.

    Returns
    -------
    numpy.ndarray, shape (rho + 1,)
    """
    return np.array([tau ** (i - k) / math.factorial(i - k) if i >= k else 0.0 for i in range(rho + 1)])


def gram_matrix(h: float, rho: int) -> np.ndarray:
    """Integral over [0, h] of T(s) T(s)^T, T(s) = [1, s, ..., s^rho/rho!] (Chen et al., 2003).

    Returns
    -------
    numpy.ndarray, shape (rho + 1, rho + 1)
        Entries h^(i+j+1) / ((i+j+1) i! j!).
    """
    return np.array([[h ** (i + j + 1) / ((i + j + 1) * math.factorial(i) * math.factorial(j))
                      for j in range(rho + 1)] for i in range(rho + 1)])


def weighting_matrix(weighting: str, tau: float, rho: int, kh: int, dt: float,
                     derivative_weights: Sequence[float] | None = None) -> np.ndarray:
    """T_hat of the chosen weighting.

    Parameters
    ----------
    weighting : {"paper", "integral", "derivative"}
    tau : float
        Prediction time T_y (not used by "integral").
    rho : int
        Relative degree.
    kh : int
        Prediction horizon; the integral's horizon is h = kh dt.
    dt : float
        Sampling time, s.
    derivative_weights : sequence of float, length rho
        q_1 .. q_rho (for "derivative").

    Returns
    -------
    numpy.ndarray, shape (rho + 1, rho + 1)
    """
    if weighting == "paper":
        ty = prediction_row(tau, rho)
        return kh * dt * np.outer(ty, ty)
    if weighting == "integral":
        return gram_matrix(kh * dt, rho)
    if weighting == "derivative":
        q = list(derivative_weights or [])
        if len(q) != rho:
            raise ValueError(f"derivative weighting needs {rho} weights q_1..q_{rho}, got {len(q)}")
        ty = prediction_row(tau, rho)
        t = np.outer(ty, ty)
        for k, qk in enumerate(q, start=1):
            d = row_derivative(tau, rho, k)
            t = t + float(qk) * np.outer(d, d)
        return kh * dt * t
    raise ValueError(f"unknown weighting {weighting!r}; choose one of {', '.join(WEIGHTINGS)}")


def error_polynomial(t_hat: np.ndarray) -> np.ndarray:
    """Coefficients [c_0, ..., c_rho] of the lambda = 0 error dynamics sum_i c_i e^(i) = 0.

    Row rho of T_hat (law (20) with lambda = 0 sets it dotted with the error vector to zero).

    Returns
    -------
    numpy.ndarray, shape (rho + 1,)
        Ascending powers of s.
    """
    t_hat = np.asarray(t_hat, dtype=float)
    return t_hat[-1].copy()


def error_damping(coeffs: Sequence[float]) -> tuple[float, float]:
    """Damping ratio and natural frequency of c_2 s^2 + c_1 s + c_0 (rho = 2).

    Returns
    -------
    (zeta, omega_n)
        zeta = c_1 / (2 sqrt(c_0 c_2)), omega_n = sqrt(c_0 / c_2) in rad/s.
    """
    c0, c1, c2 = (float(c) for c in coeffs)
    return c1 / (2.0 * math.sqrt(c0 * c2)), math.sqrt(c0 / c2)


def derivative_damping(alpha: float) -> float:
    """Closed-form damping of the derivative weighting for rho = 2 with q_1 = alpha tau^2, q_2 = 0.

    (e(tau))^2 + q (e'(tau))^2 with e(tau) = e + tau e' + tau^2 e''/2 and
    e'(tau) = e' + tau e'' gives e'' (tau^2/4 + q) + e' (tau/2 + q/tau) + e/2 = 0,
    whose damping is (1/2 + alpha) / sqrt(1/2 + 2 alpha).
    """
    return (0.5 + alpha) / math.sqrt(0.5 + 2.0 * alpha)


def describe_error_polynomial(t_hat: np.ndarray) -> str:
    """One line: the monic lambda = 0 error polynomial and its damping (rho = 2) or roots."""
    c = error_polynomial(t_hat)
    rho = len(c) - 1
    if c[-1] == 0 or not np.all(np.isfinite(c)):
        return "not defined (T_hat[rho, rho] = 0)"
    monic = c / c[-1]
    terms = ["s" if rho == 1 else f"s^{rho}"]
    for i in range(rho - 1, -1, -1):
        p = "" if i == 0 else (" s" if i == 1 else f" s^{i}")
        terms.append(f"{monic[i]:.6g}{p}")
    text = " + ".join(terms)
    if rho == 2 and c[0] > 0 and c[2] > 0:
        zeta, wn = error_damping(c)
        return f"{text}: damping {zeta:.4g}, natural frequency {wn:.4g} rad/s"
    roots = np.roots(monic[::-1])
    return text + ": roots " + ", ".join(_fmt_root(z) for z in np.sort_complex(roots))


def _fmt_root(z: complex) -> str:
    if abs(z.imag) <= 1e-12 * max(1.0, abs(z)):
        return f"{z.real:.4g}"
    return f"{z.real:.4g}{'+' if z.imag >= 0 else '-'}{abs(z.imag):.4g}j"
