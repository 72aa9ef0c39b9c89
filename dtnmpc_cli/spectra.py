"""How far the eigenvalues of a Jacobian known only to a tolerance can be trusted.

A closed-loop Jacobian formed by finite differences carries an error dJ. An eigenvalue
lambda_i then moves by about kappa_i ||dJ||, with kappa_i = ||y_i|| ||x_i|| / |y_i^H x_i|
its condition number (x_i, y_i its right and left eigenvectors; first-order perturbation
theory, Wilkinson). A well-separated, well-conditioned spectrum (kappa near 1) is as
accurate as J; the companion-like Jacobian of a long chain of integrators under pole
placement is not: its kappa reaches 1e6 and more, and eigenvalues printed to six digits
may be wrong in the first. :func:`eigenvalue_bounds` gives each eigenvalue's error bound,
so a verdict or a printed spectrum that cannot be vouched for is said to be so.
"""

from __future__ import annotations

import numpy as np

from .formatting import format_modulus

__all__ = ["eigenvalue_bounds", "TRUSTED_RELATIVE_ERROR", "classify_continuous", "classify_sampled", "vouched",
           "REL_TOL", "ABS_TOL_SAMPLED", "UNDECIDED"]

#: An eigenvalue whose error bound exceeds this fraction of max(1, |lambda|) is not printed as accurate.
TRUSTED_RELATIVE_ERROR = 1e-3
#: Eigenvalues this close to the stability boundary, relative to the scale of the
#: spectrum, are "not decided by linearisation" (the Richardson-extrapolated central
#: differences are accurate to ~1e-11 of the Jacobian's scale; anything nearer the
#: boundary is decided by the nonlinear terms, or by noise).
REL_TOL = 1e-9
#: Floor of the sampled band: the map's Jacobian is ~I + O(dt), its entries O(1).
ABS_TOL_SAMPLED = 1e-9
#: The words of a verdict linearisation cannot give.
UNDECIDED = "not decided by linearisation"


def eigenvalue_bounds(J: np.ndarray, error: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The eigenvalues of J, their condition numbers and their first-order error bounds.

    Parameters
    ----------
    J : numpy.ndarray, shape (n, n)
    error : float
        An estimate of ||dJ||_2, the error of J.

    Returns
    -------
    eig : numpy.ndarray of complex, shape (n,)
    kappa : numpy.ndarray, shape (n,)
        inf for a defective eigenvalue (y_i^H x_i = 0).
    bound : numpy.ndarray, shape (n,)
        kappa_i * error.
    """
    from scipy.linalg import eig as scipy_eig  # start-up time: only a linearisation needs it
    w, vl, vr = scipy_eig(np.asarray(J, dtype=float), left=True, right=True)
    with np.errstate(all="ignore"):
        dots = np.abs(np.sum(np.conj(vl) * vr, axis=0))
        norms = np.linalg.norm(vl, axis=0) * np.linalg.norm(vr, axis=0)
        kappa = np.where(dots > 0, norms / np.where(dots > 0, dots, 1.0), np.inf)
    return w, kappa, kappa * float(error)


def classify_continuous(eig: np.ndarray) -> tuple[bool | None, str]:
    """Stable / unstable / not decided for continuous-time eigenvalues.

    Parameters
    ----------
    eig : numpy.ndarray of complex, shape (n,)

    Returns
    -------
    (stable, note)
        ``stable`` is None when a real part lies within REL_TOL max |eig| of 0.
    """
    scale = float(np.max(np.abs(eig))) if eig.size else 0.0
    tol = REL_TOL * scale
    if np.any(eig.real > tol):
        return False, ("an eigenvalue has a non-negative real part: the closed loop is not "
                       "locally asymptotically stable at the reference")
    if np.any(np.abs(eig.real) <= tol):
        return None, (f"{UNDECIDED}: an eigenvalue has a real part within {tol:.2g} of 0 "
                      f"({REL_TOL:g} of the largest |eigenvalue|), so the nonlinear terms decide")
    return True, ""


def classify_sampled(eig: np.ndarray, error: float = 0.0) -> tuple[bool | None, str]:
    """Stable / unstable / not decided for the eigenvalues of a one-step map.

    Parameters
    ----------
    eig : numpy.ndarray of complex, shape (N,)
    error : float
        Estimated error of the map's Jacobian (2-norm), added to the band.

    Returns
    -------
    (stable, note)
        ``stable`` is None when a modulus lies within
        REL_TOL max |eig - 1| + ABS_TOL_SAMPLED + error of 1.
    """
    mod = np.abs(eig)
    scale = float(np.max(np.abs(eig - 1.0))) if eig.size else 0.0
    tol = REL_TOL * scale + ABS_TOL_SAMPLED + error
    if np.any(mod > 1.0 + tol):
        return False, (f"an eigenvalue of the one-step map has modulus {format_modulus(float(np.max(mod)))} >= 1: "
                       "the sampled loop is not locally asymptotically stable at the reference")
    if np.any(mod >= 1.0 - tol):
        if error > REL_TOL * scale + ABS_TOL_SAMPLED:  # the map's own accuracy, not the nonlinear terms
            return None, (f"{UNDECIDED}: the one-step map's eigenvalues are known only to about +-{error:.2g} "
                          "(an ill-conditioned Jacobian), too coarse to tell a modulus from 1")
        return None, (f"{UNDECIDED}: an eigenvalue of the one-step map has modulus within "
                      f"{tol:.2g} of 1, so the nonlinear terms decide")
    return True, ""


def vouched(eig: np.ndarray, stable, note: str, worst: float) -> tuple:
    """The verdict and note of eigenvalues known only to ``worst`` (their largest error bound,
    :func:`~dtnmpc_cli.spectra.eigenvalue_bounds`): not decided when that could move a real part
    across 0; said when the printed values are coarser than :data:`TRUSTED_RELATIVE_ERROR`."""
    if not eig.size or worst <= TRUSTED_RELATIVE_ERROR * max(1.0, float(np.min(np.abs(eig)))):
        return stable, note
    coarse = (f"the eigenvalues are known only to about +-{worst:.2g} (the closed-loop Jacobian is "
              "ill-conditioned, e.g. a long chain of integrators)")
    if stable is True and worst >= float(np.min(np.abs(eig.real))):
        return None, f"{UNDECIDED}: {coarse}, too coarse for the sign of a real part"
    return stable, "; ".join(s for s in (note, coarse) if s)
