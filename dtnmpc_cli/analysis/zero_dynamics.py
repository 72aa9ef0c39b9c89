"""Zero dynamics of a square plant: the zeros of its linearisation at the reference equilibrium.

When the relative degrees sum to less than n, n - sum rho_i internal states remain that the
input-output linearising laws (FLC, DT-NMPC) do not act on. Their stability near the reference is
that of the finite zeros of the linearisation (A, B, C) at the equilibrium f(x*) + g(x*) u* = 0,
h(x*) = w (the Rosenbrock pencil [[A - s I, B], [C, 0]]). A plant of one input is the case m = 1:
its zero dynamics have dimension n - rho, and its zeros are those of the transfer function.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from ..equilibrium import find_equilibrium
from ..numeric import compile_exprs
from ..settings import PlantSettings
from ..symbolic import SymbolicPlant
from .lie import tidy_derivative
from .zero_test import matrix_at, rank_at

__all__ = ["ZeroDynamics", "zero_dynamics", "transmission_zeros", "linearisation",
           "INFINITE_ZERO_RATIO", "ZERO_BAND"]

#: Eigenvalues of the Rosenbrock pencil with |beta| below this fraction of |alpha| are infinite.
INFINITE_ZERO_RATIO = 1e-9
#: A zero whose real part is within this fraction of the pencil's scale of 0 is not decided.
ZERO_BAND = 1e-9


@dataclass(frozen=True)
class ZeroDynamics:
    """The zero dynamics as far as they are determined.

    Attributes
    ----------
    dimension : int or None
        n - sum rho_i (0: no zero dynamics); None when the relative degree is not defined.
    zeros : tuple of complex or None
        The finite zeros of the linearisation at the reference equilibrium, by real part.
    minimum_phase : bool or None
        Every zero in the open left half-plane (True when there are no zero dynamics); None
        when not determined (see ``note``).
    equilibrium : tuple (x_star of shape (n,), u_star of shape (m,)) or None
        Where the zeros were computed.
    note : str
        The verdict in words, or why there is none.
    """

    dimension: int | None = None
    zeros: tuple | None = None
    minimum_phase: bool | None = None
    equilibrium: tuple | None = None
    note: str = ""


def transmission_zeros(a_mat: np.ndarray, b_mat: np.ndarray, c_mat: np.ndarray) -> np.ndarray:
    """The finite zeros of a square linear system (A, B, C, D = 0).

    The finite generalised eigenvalues s of the Rosenbrock pencil
    [[A - s I, B], [C, 0]] (scipy's QZ algorithm); the infinite ones (beta = 0) are dropped.

    Parameters
    ----------
    a_mat : numpy.ndarray, shape (n, n)
    b_mat : numpy.ndarray, shape (n, m)
    c_mat : numpy.ndarray, shape (m, n)

    Returns
    -------
    numpy.ndarray of complex, shape (k,)
        Sorted by real part.
    """
    from scipy import linalg  # function-local: scipy.linalg costs start-up time the CLI does not need
    n, m = b_mat.shape
    big = np.block([[a_mat, b_mat], [c_mat, np.zeros((m, m))]])
    eye = np.zeros_like(big)
    eye[:n, :n] = np.eye(n)
    w = linalg.eigvals(big, eye, homogeneous_eigvals=True)
    alpha, beta = w[0], w[1]
    finite = np.abs(beta) > INFINITE_ZERO_RATIO * np.maximum(np.abs(alpha), 1e-300)
    zeros = alpha[finite] / beta[finite]
    return zeros[np.argsort(zeros.real, kind="stable")]


def linearisation(plant: SymbolicPlant, x_star: np.ndarray, u_star: np.ndarray):
    """A = d(f + g u*)/dx, B = g, C = dh/dx at x* (nominal parameters).

    Parameters
    ----------
    plant : SymbolicPlant
    x_star : numpy.ndarray, shape (n,)
    u_star : numpy.ndarray, shape (m,)

    Returns
    -------
    a_mat, b_mat, c_mat : numpy.ndarray, shapes (n, n), (n, m), (m, n)
    """
    x = sp.Matrix(plant.states)
    u = sp.Matrix([sp.Dummy(f"u{j}", real=True) for j in range(plant.m)])
    field_ = plant.f + plant.g * u
    # tidied as every derivative: d sign/dx = DiracDelta is zero where defined (no printer knows it)
    jac_a = field_.jacobian(x).applyfunc(lambda e: tidy_derivative(e, expand=False))
    jac_c = sp.Matrix(list(plant.outputs)).jacobian(x).applyfunc(lambda e: tidy_derivative(e, expand=False))
    exprs = list(jac_a) + list(plant.g) + list(jac_c)
    fn = compile_exprs(list(plant.states) + list(u) + list(plant.parameters), exprs, "math", cse=False)
    vals = np.array(fn(*x_star, *u_star, *plant.parameter_values), dtype=float)
    n, m = plant.n, plant.m
    a_mat = vals[:n * n].reshape(n, n)
    b_mat = vals[n * n:n * n + n * m].reshape(n, m)
    c_mat = vals[n * n + n * m:].reshape(m, n)
    return a_mat, b_mat, c_mat


def zero_dynamics(plant: SymbolicPlant, settings: PlantSettings, rhos: tuple | None, decoupling: sp.Matrix | None,
                  decoupling_rank: int | None, decoupling_at_x0: np.ndarray | None) -> ZeroDynamics:
    """The zero dynamics of a plant of m >= 1 inputs, from its (vector) relative degree.

    Parameters
    ----------
    plant : SymbolicPlant
    settings : PlantSettings
        The references (at t = 0) and x0 the equilibrium is sought at and near.
    rhos : tuple of int, length m, or None
        The relative degrees (None: not defined, and neither are the zero dynamics).
    decoupling : sympy.Matrix, shape (m, m), or None
        A(x).
    decoupling_rank : int or None
        The generic rank of A(x).
    decoupling_at_x0 : numpy.ndarray, shape (m, m), or None
        A(x0), as :func:`~dtnmpc_cli.analysis.zero_test.matrix_at` gives it.

    Returns
    -------
    ZeroDynamics
        Computed only where the relative degree is defined at x0 (A(x) of full generic rank
        and A(x0) nonsingular); else the dimension n - sum rho_i with the reason in ``note``.
    """
    m = plant.m
    if rhos is None:
        return ZeroDynamics()
    if decoupling_rank is not None and decoupling_rank < m:
        return ZeroDynamics(note="not defined: the decoupling matrix A(x) is singular at every state, so there "
                                 "is no vector relative degree")
    if decoupling_rank == m and decoupling_at_x0 is not None \
            and rank_at(decoupling_at_x0, np.zeros_like(decoupling_at_x0)) == m:
        assert decoupling is not None
        return _zeros_at_reference(plant, settings, rhos, decoupling)
    dim = plant.n - sum(rhos) if sum(rhos) <= plant.n else None
    singular = "the decoupling term vanishes" if m == 1 else "the decoupling matrix is singular"
    return ZeroDynamics(dimension=dim, note=(f"not determined: {singular} at x0, so the zero dynamics are not "
                                             "defined there") if dim else "")


def _zeros_at_reference(plant: SymbolicPlant, settings: PlantSettings, rhos: tuple,
                        decoupling: sp.Matrix) -> ZeroDynamics:
    """Dimension, zeros, minimum phase, equilibrium and note of the zero dynamics."""
    total = "rho" if plant.m == 1 else "sum rho_i"
    dim = plant.n - sum(rhos)
    if dim == 0:
        return ZeroDynamics(dim, (), True, None, f"{total} = n: no zero dynamics")
    try:
        w = settings.nominal_references(plant, t=0.0)
    except (TypeError, ValueError):
        return ZeroDynamics(dim, note="not determined: the reference at t = 0 is not a finite number")
    where = "" if settings.reference_is_constant else " (of the reference at t = 0: it varies in time)"
    if not all(np.isfinite(w)):
        return ZeroDynamics(dim, note="not determined: the reference at t = 0 is not a finite number")
    eq = find_equilibrium(plant, w, x0=settings.x0)
    if eq is None:
        return ZeroDynamics(dim, note="not determined: no equilibrium f(x*) + g(x*) u* = 0 with h(x*) = w "
                                      "was found")
    x_star, u_star = eq
    u_star = np.atleast_1d(np.asarray(u_star, dtype=float))
    at_eq = (x_star, u_star)
    a_star = matrix_at(decoupling, plant, x_star)
    if a_star is None or rank_at(a_star, np.zeros_like(a_star)) < plant.m:
        singular = "the decoupling term vanishes" if plant.m == 1 else "the decoupling matrix is singular"
        return ZeroDynamics(dim, None, None, at_eq, f"not determined: {singular} (or is not finite) at the "
                                                    "reference equilibrium")
    try:
        a_mat, b_mat, c_mat = linearisation(plant, x_star, u_star)
    except (ValueError, ZeroDivisionError, OverflowError, TypeError):
        return ZeroDynamics(dim, None, None, at_eq, "not determined: the model cannot be linearised there")
    if not (np.all(np.isfinite(a_mat)) and np.all(np.isfinite(b_mat)) and np.all(np.isfinite(c_mat))):
        return ZeroDynamics(dim, None, None, at_eq, "not determined: the linearisation is not finite there")
    zeros = transmission_zeros(a_mat, b_mat, c_mat)
    xs = ", ".join(f"{v:.6g}" for v in x_star)
    at = f"the linearisation at the reference equilibrium x* = [{xs}]{where}"
    if len(zeros) != dim:
        return ZeroDynamics(dim, tuple(complex(z) for z in zeros), None, at_eq, (
            f"not determined: {at} has {len(zeros)} finite zeros, not n - {total} = {dim} (the zero "
            "dynamics are not decided by linearisation)"))
    scale = max(1.0, float(np.max(np.abs(np.block([[a_mat, b_mat], [c_mat, np.zeros((plant.m, plant.m))]])))),
                float(np.max(np.abs(zeros))) if len(zeros) else 0.0)
    undecided = [z for z in zeros if abs(z.real) <= ZERO_BAND * scale]
    zs = ", ".join(_fmt_zero(z) for z in zeros)
    if undecided:
        return ZeroDynamics(dim, tuple(complex(z) for z in zeros), None, at_eq, (
            f"not decided by linearisation: a zero of {at} lies on the imaginary axis (zeros {zs})"))
    stable = bool(np.all(zeros.real < 0))
    verdict = "stable (minimum phase)" if stable else "unstable (non-minimum phase)"
    return ZeroDynamics(dim, tuple(complex(z) for z in zeros), stable, at_eq,
                        f"{verdict}: the zeros of {at} are {zs}")


def _fmt_zero(z: complex) -> str:
    if abs(z.imag) <= 1e-12 * max(1.0, abs(z)):
        return f"{z.real:.6g}"
    return f"{z.real:.6g}{'+' if z.imag >= 0 else '-'}{abs(z.imag):.6g}j"
