"""Compiled plant functions and the small numeric pieces the simulators and stability share.

:func:`plant_kernels` compiles the plant's right-hand side F = f + g u, its Jacobian
and its output h once per plant (cached on the plant), for ``math`` (single run)
or ``numpy`` (batch, lanes of shape (N,)); for n <= 3 it also builds, on first
use, one Newton iteration of the backward-Euler equation (6) in closed form.
:func:`solve_small` solves the Newton system for any n, on floats or lanes;
:func:`newton_predictor` and :func:`general_newton_update` are the iteration's
predictor and general step, and :func:`decoupling_vanished` is the singular test
(the decoupling term below :data:`SINGULAR_TOL` of its value at x0, or changed
sign), used by the simulators, the sampled-data stability and exported code.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from .analysis import tidy_derivative
from .numeric import compile_exprs
from .symbolic import SymbolicPlant

__all__ = ["PlantKernels", "plant_kernels", "solve_small", "newton_predictor", "general_newton_update",
           "decoupling_vanished", "plant_output", "solve_small_dense", "solve_small_lanes", "SINGULAR_TOL", "NEWTON_TOL", "NEWTON_MAXITER",
           "NEWTON_CLOSED_FORM_MAX_OPS"]

#: Newton's method for the backward-Euler step stops when the update is below this
#: fraction of the state's size (at least 1).
NEWTON_TOL = 1e-10
#: Newton iterations at most per backward-Euler step.
NEWTON_MAXITER = 30
#: |decoupling| below this fraction of its value at x0 counts as vanished.
SINGULAR_TOL = 1e-8


def decoupling_vanished(dec, dec0):
    """Whether the decoupling term vanished: |dec| <= SINGULAR_TOL |dec0|, or its sign changed.

    A sign change since x0 means it vanished on the way between two samples.

    Parameters
    ----------
    dec, dec0 : float, or numpy.ndarray of shape (N,)
        The decoupling term now and at x0 (1.0 where it was 0 at x0).

    Returns
    -------
    bool, or numpy.ndarray of bool of shape (N,)
    """
    return (abs(dec) <= SINGULAR_TOL * abs(dec0)) | ((dec > 0) != (dec0 > 0))


def newton_predictor(x, xprev) -> list:
    """The first Newton iterate of a backward-Euler step: linear extrapolation 2 x_k - x_(k-1).

    ``x``, ``xprev``: n floats, or n lanes of shape (N,).
    """
    return [2.0 * a - b for a, b in zip(x, xprev)]


def general_newton_update(kern: PlantKernels, z, x, u, d, p, dt, n) -> list:
    """One Newton iteration of z - x - dt (F(z, u) + d) = 0 for any n: residual, Jacobian, solve.

    Every argument is a list of n (m) floats, or of lanes of shape (N,); ``u`` and ``dt``
    a float or lane. Returns the next iterate, n entries. Raises ZeroDivisionError or
    numpy.linalg.LinAlgError when I - dt dF/dz is singular (floats).
    """
    out = kern.rhs_jac(*z, u, *p)  # u: a float, a lane, or (m > 1) one sequence of m
    r = [z[i] - x[i] - dt * (out[i] + d[i]) for i in range(n)]
    J = [[(1.0 if i == j else 0.0) - dt * out[n + i * n + j] for j in range(n)] for i in range(n)]
    step = kern.solve(J, r)
    return [z[i] - step[i] for i in range(n)]


@dataclass(eq=False)
class PlantKernels:
    """Compiled plant functions; argument order (x_1..x_n, u, p_1..p_m).

    For a plant of m > 1 inputs, ``u`` is one argument too: a sequence (numpy array)
    of the m inputs, unpacked into the compiled function's positional arguments; one input
    is a float (or lane). :meth:`input_argument` turns m inputs into that argument.

    Attributes
    ----------
    rhs : callable
        -> [F_1 .. F_n], F = f + g u.
    rhs_jac : callable
        -> [F_1 .. F_n, dF_1/dx_1, dF_1/dx_2, ..., dF_n/dx_n] (row-major Jacobian).
    output : callable
        (x_1..x_n, p_1..p_m) -> [h] ([h_1 .. h_m] for m outputs).
    newton_update : callable or None
        For n <= 3, one Newton iteration of the backward-Euler equation in
        closed form: (z_1..z_n, x_1..x_n, u, d_1..d_n, p_1..p_m, dt) ->
        [z_new_1 .. z_new_n], where d is the state disturbance.
    """

    n: int
    rhs: Callable
    rhs_jac: Callable
    output: Callable
    #: the number of inputs
    m: int = 1
    #: the Newton iteration's linear solve for n > 3 (``solve_small``; plain-Python elimination for
    #: the float kernels of a plant of several inputs)
    solve: Callable = field(default_factory=lambda: solve_small, repr=False)
    #: builds ``newton_update`` on first use (``check`` linearises without ever needing it)
    _build_newton_update: Callable[[], Callable | None] | None = field(default=None, repr=False)
    _newton_update: Callable | None = field(default=None, repr=False)

    def input_argument(self, u):
        """The m inputs ``u`` (a sequence of m floats or lanes, e.g. an array of shape (m, N)) as
        the compiled functions take them: ``u[0]`` for one input, ``u`` itself for several."""
        return u[0] if self.m == 1 else u

    @property
    def newton_update(self) -> Callable | None:
        if self._build_newton_update is not None:
            self._newton_update, self._build_newton_update = self._build_newton_update(), None
        return self._newton_update


def plant_output(plant: SymbolicPlant, module: str = "numpy") -> Callable:
    """The compiled output, ``(x_1..x_n, p_1..p_m) -> [h_1 .. h_m]``, without the rest of the kernels.

    A single run measures its whole trajectory at once with numpy; compiling the numpy
    right-hand side and Jacobian of :func:`plant_kernels` for that (they serve the batch)
    would cost more than the evaluation, so only h is compiled, or the batch kernels'
    output is reused when they exist.
    """
    if ("kernels", module) in plant._cache:
        return plant._cache["kernels", module].output
    key = ("output", module)
    if key not in plant._cache:
        plant._cache[key] = compile_exprs(list(plant.states) + list(plant.parameters), list(plant.outputs), module)
    return plant._cache[key]


def plant_kernels(plant: SymbolicPlant, module: str = "math") -> PlantKernels:
    """Compile the plant's right-hand side, its Jacobian and its output."""
    key = ("kernels", module)
    if key in plant._cache:
        return plant._cache[key]
    # Internal symbols are Dummies: no name a plant file can declare equals them.
    m = plant.m
    us = [sp.Dummy("u", real=True)] if m == 1 else [sp.Dummy(f"u{j}", real=True) for j in range(m)]
    F = plant.f + plant.g * sp.Matrix(us)
    x = sp.Matrix(plant.states)
    jac = [tidy_derivative(e) for e in F.jacobian(x)] if m == 1 else [
        _cheaper_derivative(e) for e in F.jacobian(x)]
    args = list(plant.states) + us + list(plant.parameters)
    output = plant._cache.get(("output", module)) or compile_exprs(
        list(plant.states) + list(plant.parameters), list(plant.outputs), module)
    if m == 1:
        k = PlantKernels(
            n=plant.n,
            rhs=compile_exprs(args, list(F), module),
            rhs_jac=compile_exprs(args, list(F) + jac, module),
            output=output,
            _build_newton_update=(lambda: _newton_update(plant, F, jac, us, module)) if plant.n <= 3 else None,
        )
    else:
        n = plant.n
        k = PlantKernels(
            n=n,
            m=m,
            rhs=_packed(compile_exprs(args, list(F), module), n),
            rhs_jac=_packed(compile_exprs(args, list(F) + jac, module), n),
            output=output,
            _build_newton_update=(lambda: _packed_update(_newton_update(plant, F, jac, us, module), n))
            if plant.n <= 3 else None,
            solve=solve_small_dense if module == "math" else solve_small_lanes,
        )
    plant._cache[key] = k
    return k


def _cheaper_derivative(expr: sp.Expr) -> sp.Expr:
    """A Jacobian entry as a kernel of several inputs computes it: expanded only where that is cheaper.

    Multiplying out a quotient's derivative can triple its operations (the two-link
    arm's Jacobian: 1165 operations expanded, 468 not, 1.5x faster on lanes). Single-input
    kernels keep the expanded form, so that their numbers stay as they were.
    """
    raw = tidy_derivative(expr, expand=False)
    tidy = tidy_derivative(raw)
    return tidy if sp.count_ops(tidy) <= sp.count_ops(raw) else raw


def _packed(fn: Callable, n: int) -> Callable:
    """``fn(x_1..x_n, u_1..u_m, p...)`` called as ``(x_1..x_n, u, p...)`` with u one sequence of m."""
    def call(*a):
        return fn(*a[:n], *a[n], *a[n + 1:])
    call.__wrapped__ = fn  # type: ignore[attr-defined]  # inspect (a study's fingerprint) reads the compiled code
    return call


def _packed_update(fn: Callable | None, n: int) -> Callable | None:
    """The Newton update ``(z, xk, u_1..u_m, d, p, dt)`` called with u one sequence of m."""
    if fn is None:
        return None

    def call(*a):
        return fn(*a[:2 * n], *a[2 * n], *a[2 * n + 1:])
    call.__wrapped__ = fn  # type: ignore[attr-defined]  # inspect (a study's fingerprint) reads the compiled code
    return call


#: The closed-form Newton update is compiled only when f + g u and its Jacobian have at
#: most this many operations in all; beyond, the general iteration (residual, Jacobian,
#: linear solve) does the same arithmetic in separate calls.
NEWTON_CLOSED_FORM_MAX_OPS = 20000


def _newton_update(plant: SymbolicPlant, F: sp.Matrix, jac: list, u: list, module: str):
    """One Newton iteration of x_new - x - dt (F(x_new, u) + d) = 0, in one compiled call.

    With the residual r(z) and A = I - dt dF/dz, the update is z - A^(-1) r, by Cramer's
    rule (n <= 3). The function is built in stages (r and A first, then Cramer's rule
    in their entries as placeholder symbols), so sympy never forms det(A) or adj(A) of
    the plant's expressions: that can take without end when sympy's automatic
    simplification meets parameters in fractions. Returns None (use the general
    iteration) when the plant's expressions exceed NEWTON_CLOSED_FORM_MAX_OPS.
    """
    n = plant.n
    if sum(sp.count_ops(e) for e in [*F, *jac]) > NEWTON_CLOSED_FORM_MAX_OPS:
        return None
    xk = [sp.Dummy(f"xk{i}", real=True) for i in range(n)]
    d = [sp.Dummy(f"d{i}", real=True) for i in range(n)]
    dt = sp.Dummy("dt", positive=True)
    z = list(plant.states)
    r = [sp.Dummy(f"r{i}") for i in range(n)]
    a = [[sp.Dummy(f"a{i}{j}") for j in range(n)] for i in range(n)]
    definitions = [(r[i], z[i] - xk[i] - dt * (F[i] + d[i])) for i in range(n)]
    definitions += [(a[i][j], (1 if i == j else 0) - dt * jac[i * n + j])
                    for i in range(n) for j in range(n)]
    step = solve_small(a, r)
    update = [z[i] - step[i] for i in range(n)]
    args = [*z, *xk, *u, *d, *plant.parameters, dt]
    return compile_exprs(args, update, module, definitions=definitions)


def solve_small_dense(a: list, b: list) -> list:
    """x with a x = b for a small square matrix (list of rows of floats): Gaussian elimination
    with partial pivoting, in plain Python (for n of a few, cheaper than a numpy call).

    Raises
    ------
    ZeroDivisionError
        When the matrix is exactly singular (as ``solve_small`` does on floats).
    """
    m = len(b)
    a = [list(r) + [b[i]] for i, r in enumerate(a)]
    for c in range(m):
        p = c
        best = abs(a[c][c])
        for i in range(c + 1, m):
            v = abs(a[i][c])
            if v > best:
                best, p = v, i
        if best == 0.0:
            raise ZeroDivisionError("the matrix is singular")
        if p != c:
            a[c], a[p] = a[p], a[c]
        piv = a[c]
        inv = 1.0 / piv[c]
        for i in range(c + 1, m):
            row = a[i]
            f = row[c] * inv
            if f:
                for k in range(c + 1, m + 1):
                    row[k] -= f * piv[k]
    x = [0.0] * m
    for i in range(m - 1, -1, -1):
        row = a[i]
        s = row[m]
        for k in range(i + 1, m):
            s -= row[k] * x[k]
        x[i] = s / row[i]
    return x


def solve_small_lanes(J, r):
    """:func:`solve_small_dense` on lanes: the same elimination with partial pivoting, pivot
    chosen lane by lane, elementwise on arrays of shape (N,) (no batched matrix call).

    Each lane does the float arithmetic of :func:`solve_small_dense` (the single run's solve
    for a plant of several inputs), so the batch's Newton steps equal the single run's; a lane
    whose matrix is singular gets inf / NaN (the batch reports its Newton step failed), the
    other lanes are not affected.

    Parameters
    ----------
    J : list of lists, shape (n, n), of floats or arrays of shape (N,)
    r : list of n arrays of shape (N,)

    Returns
    -------
    list of n arrays of shape (N,)
    """
    n = len(r)
    # constant entries stay numbers (a Jacobian's zeros and ones): no work for them on lanes,
    # and a zero factor skips its row update as the float form's ``if f:`` does
    a = [[v if np.ndim(v) == 0 else np.asarray(v, dtype=float) for v in row] + [np.asarray(r[i], dtype=float)]
         for i, row in enumerate(J)]
    with np.errstate(all="ignore"):
        for c in range(n):
            best = np.abs(a[c][c])
            piv = c  # an array of row indices once some lane picks another row
            for i in range(c + 1, n):
                v = np.abs(a[i][c])
                if np.ndim(v) == 0 and v == 0.0:
                    continue  # never larger
                better = v > best  # the first largest, as the float form's strict comparison
                best = np.where(better, v, best)
                piv = np.where(better, i, piv)
            for i in range(c + 1, n):
                swap = piv == i
                if np.any(swap):
                    for k in range(c, n + 1):
                        top, low = a[c][k], a[i][k]
                        a[c][k], a[i][k] = np.where(swap, low, top), np.where(swap, top, low)
            row_c = a[c]
            inv = 1.0 / row_c[c]
            for i in range(c + 1, n):
                row = a[i]
                f = row[c] * inv
                if np.ndim(f) == 0 and f == 0.0:
                    continue
                for k in range(c + 1, n + 1):
                    row[k] = row[k] - f * row_c[k]
        x = [None] * n
        for i in range(n - 1, -1, -1):
            row = a[i]
            acc = row[n]
            for k in range(i + 1, n):
                acc = acc - row[k] * x[k]
            x[i] = acc / row[i]
    return x


def solve_small(J, r):
    """Solve J dx = r for small n (floats or numpy arrays elementwise).

    Parameters
    ----------
    J : list of lists, shape (n, n)
    r : list, length n

    Returns
    -------
    list, length n
    """
    n = len(r)
    if n == 1:
        return [r[0] / J[0][0]]
    if n == 2:
        det = J[0][0] * J[1][1] - J[0][1] * J[1][0]
        return [(r[0] * J[1][1] - J[0][1] * r[1]) / det, (J[0][0] * r[1] - J[1][0] * r[0]) / det]
    if n == 3:
        a, b, c = J
        c0 = b[1] * c[2] - b[2] * c[1]
        c1 = b[2] * c[0] - b[0] * c[2]
        c2 = b[0] * c[1] - b[1] * c[0]
        det = a[0] * c0 + a[1] * c1 + a[2] * c2
        x0 = (r[0] * c0 + a[1] * (b[2] * r[2] - r[1] * c[2]) + a[2] * (r[1] * c[1] - b[1] * r[2])) / det
        x1 = (a[0] * (r[1] * c[2] - b[2] * r[2]) + r[0] * c1 + a[2] * (b[0] * r[2] - r[1] * c[0])) / det
        x2 = (a[0] * (b[1] * r[2] - r[1] * c[1]) + a[1] * (r[1] * c[0] - b[0] * r[2]) + r[0] * c2) / det
        return [x0, x1, x2]
    if isinstance(r[0], np.ndarray):
        # constant entries of a compiled Jacobian come back as numbers: broadcast them to lanes
        A = np.stack([np.stack(np.broadcast_arrays(*row, r[0]), axis=-1)[..., :-1] for row in J], axis=-2)
        b = np.stack(r, axis=-1)
        return list(np.moveaxis(np.linalg.solve(A, b[..., None])[..., 0], -1, 0))
    sol = np.linalg.solve(np.array(J, dtype=float), np.array(r, dtype=float))
    return [float(v) for v in sol]
