"""Numeric assembly of multi-input laws from their compiled pieces.

For m > 1 inputs a law is not compiled as one closed-form expression (the
symbolic inverse of A(x) grows quickly); its pieces are compiled instead,
the decoupling matrix A(x) (m x m, row-major) and per-output terms, and the
small linear solve is done numerically at each sample. The same assembly
serves floats (the single run: a few scalar operations, no numpy call) and
lanes (the batch: arrays of shape (N,), batched ``numpy.linalg.solve``).

Both assemblies return the law layout's outputs: [u_1..u_m, v_1..v_m, det A].
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from ..kernels import solve_small_dense

__all__ = ["det_small", "dtnmpc_assembly", "dtnmpc_parametric_assembly", "flc_assembly"]


def det_small(a: list) -> float:
    """Determinant of a small square matrix given as a list of rows (floats), by elimination."""
    m = len(a)
    if m == 1:
        return a[0][0]
    if m == 2:
        return a[0][0] * a[1][1] - a[0][1] * a[1][0]
    a = [list(r) for r in a]
    det = 1.0
    for c in range(m):
        p = max(range(c, m), key=lambda r: abs(a[r][c]))
        if a[p][c] == 0.0:
            return 0.0
        if p != c:
            a[c], a[p] = a[p], a[c]
            det = -det
        det *= a[c][c]
        for r in range(c + 1, m):
            f = a[r][c] / a[c][c]
            for k in range(c, m):
                a[r][k] -= f * a[c][k]
    return det


def _lanes(values, m: int):
    """Pieces (scalars or arrays of shape (N,)) -> float arrays of shape (N, m, m) / (N, m)."""
    arrs = [np.asarray(v, dtype=float) for v in values]
    n = max((a.size for a in arrs if a.ndim), default=1)
    return [np.broadcast_to(a, (n,)) for a in arrs], n


def _law2(pieces, u_d, d0, d1, l0, l1):
    """(u_0 numerator, u_1 numerator, det N, det A) of the unrolled m = 2 law (20): floats or lanes."""
    a, b, c, e, s0, s1 = pieces[:6]  # A = [[a, b], [c, e]]
    u0, u1 = u_d
    e0 = s0 + d0 * (a * u0 + b * u1)
    e1 = s1 + d1 * (c * u0 + e * u1)
    r0 = a * e0 + c * e1
    r1 = b * e0 + e * e1
    n00 = a * d0 * a + c * d1 * c + l0
    n01 = a * d0 * b + c * d1 * e
    n11 = b * d0 * b + e * d1 * e + l1
    return n11 * r0 - n01 * r1, n00 * r1 - n01 * r0, n00 * n11 - n01 * n01, a * e - b * c


def _general_law(pieces, u_d, d, lam_r, m: int) -> list:
    """Law (20) of m inputs on floats: u = u_d - (A^T D A + lambda R)^(-1) A^T (s + D A u_d).

    ``pieces`` starts with A row-major (m*m) and s (m); returns [u_1..u_m, v_1..v_m (NaN), det A].
    """
    A = [list(pieces[i * m:(i + 1) * m]) for i in range(m)]
    s = pieces[m * m:m * m + m]
    Au = [sum(A[i][j] * u_d[j] for j in range(m)) for i in range(m)]
    e = [s[i] + d[i] * Au[i] for i in range(m)]
    rhs = [sum(A[i][j] * e[i] for i in range(m)) for j in range(m)]
    N = [[sum(A[i][j] * d[i] * A[i][k] for i in range(m)) + (lam_r[j] if j == k else 0.0)
          for k in range(m)] for j in range(m)]
    try:
        delta = solve_small_dense(N, rhs)
    except ZeroDivisionError:  # exactly singular: the run's singular test stops there
        delta = [math.nan] * m
    return [u_d[j] - delta[j] for j in range(m)] + [math.nan] * m + [det_small(A)]


def _general_law_lanes(A: np.ndarray, s: np.ndarray, ud: np.ndarray, D: np.ndarray, L: np.ndarray) -> list:
    """:func:`_general_law` on N lanes: A (N, m, m), s, ud, D (N, m), lambda R as L (N, m, m).

    A lane whose N matrix is singular or not finite gets NaN inputs; the others are not affected.
    """
    n, m = s.shape
    e = s + D * np.einsum("nij,nj->ni", A, ud)
    rhs = np.einsum("nij,ni->nj", A, e)
    N = np.einsum("nij,ni,nik->njk", A, D, A) + L
    with np.errstate(all="ignore"):
        det_n = np.linalg.det(N)
        ok = np.isfinite(det_n) & (det_n != 0)
        delta = np.full((n, m), np.nan)
        if ok.any():
            delta[ok] = np.linalg.solve(N[ok], rhs[ok][..., None])[..., 0]
        u = ud - delta
        det_a = np.linalg.det(A)
    return [u[:, j] for j in range(m)] + [np.full(n, np.nan)] * m + [det_a]


def dtnmpc_assembly(m: int, d: Sequence[float], lam_r: Sequence[float]) -> tuple[Callable, Callable]:
    """Law (20) for m outputs from its pieces, for floats and for lanes.

    With T_hat block diagonal, H^T T_hat H = A^T D A and H^T T_hat M = A^T s, where
    D = diag(T_hat_i[rho_i, rho_i]) and s_i = sum_k T_hat_i[rho_i, k] M_i,k, so

        u = u_d - (A^T D A + lambda R)^(-1) A^T (s + D A u_d).

    Parameters
    ----------
    m : int
    d : sequence of float, length m
        T_hat_i[rho_i, rho_i].
    lam_r : sequence of float, length m
        The diagonal of lambda R = lambda k_h diag(R_bar).

    Returns
    -------
    (scalar, lanes) : two callables
        ``f(pieces, u_d) -> [u_1..u_m, v_1..v_m, det]`` with pieces = [A row-major (m*m),
        s (m)] as floats, or as arrays of shape (N,) (then u_d has m arrays too). Both carry
        ``weights = (d, lam_r)``, the constants they assemble with.
    """
    d = [float(v) for v in d]
    lam_r = [float(v) for v in lam_r]

    def scalar(pieces, u_d):
        return _general_law(pieces, u_d, d, lam_r, m)

    D = np.array(d)
    L = np.diag(lam_r)

    if m == 2:  # written out: the common case, a few dozen float operations per sample
        d0, d1 = d
        l0, l1 = lam_r

        def law2(pieces, u_d):
            """(u_0 numerator, u_1 numerator, det N, det A) of the unrolled law: floats or lanes."""
            return _law2(pieces, u_d, d0, d1, l0, l1)

        def scalar(pieces, u_d):  # noqa: F811 - the same law as the general form, unrolled
            p0, p1, det_n, det_a = law2(pieces, u_d)
            if det_n == 0.0:
                return [math.nan, math.nan, math.nan, math.nan, det_a]
            return [u_d[0] - p0 / det_n, u_d[1] - p1 / det_n, math.nan, math.nan, det_a]

        def lanes2(pieces, u_d):
            """On lanes: the float form's arithmetic elementwise (no matrix call)."""
            with np.errstate(all="ignore"):
                p0, p1, det_n, det_a = law2([np.asarray(q, dtype=float) for q in pieces[:6]], u_d)
                det_n = np.where(det_n == 0.0, np.nan, det_n)
                nan = np.broadcast_to(np.nan, np.shape(det_a))  # read-only, no copy
                return [u_d[0] - p0 / det_n, u_d[1] - p1 / det_n, nan, nan, det_a]

        scalar.weights = lanes2.weights = (tuple(d), tuple(lam_r))  # read by code export (codegen)
        return scalar, lanes2

    def lanes(pieces, u_d):
        arrs, n = _lanes(list(pieces) + list(u_d), m)
        A = np.stack(arrs[:m * m], axis=-1).reshape(n, m, m)
        s = np.stack(arrs[m * m:m * m + m], axis=-1)
        ud = np.stack(arrs[m * m + m:], axis=-1)
        return _general_law_lanes(A, s, ud, np.broadcast_to(D, (n, m)), np.broadcast_to(L, (n, m, m)))

    scalar.weights = lanes.weights = (tuple(d), tuple(lam_r))  # read by code export (codegen)
    return scalar, lanes


def dtnmpc_parametric_assembly(m: int) -> tuple[Callable, Callable]:
    """Law (20) for m outputs with its weights read at evaluation (the tuning search).

    The same law as :func:`dtnmpc_assembly`, but d_i = T_hat_i[rho_i, rho_i] and the
    diagonal of lambda R are not constants: they come after the pieces, so they may be
    floats or per-lane arrays of shape (N,) bound through
    :meth:`~dtnmpc_cli.controllers.law.CompiledLaw.with_tuning_values`.

    Returns
    -------
    (scalar, lanes) : two callables
        ``f(pieces, u_d) -> [u_1..u_m, v_1..v_m, det]`` with pieces = [A row-major (m*m),
        s (m), d (m), lambda R diagonal (m)].
    """
    k = m * m + m

    if m == 2:
        def scalar(pieces, u_d):
            d0, d1, l0, l1 = pieces[k:k + 4]
            p0, p1, det_n, det_a = _law2(pieces, u_d, d0, d1, l0, l1)
            if det_n == 0.0:
                return [math.nan, math.nan, math.nan, math.nan, det_a]
            return [u_d[0] - p0 / det_n, u_d[1] - p1 / det_n, math.nan, math.nan, det_a]

        def lanes(pieces, u_d):
            with np.errstate(all="ignore"):
                q = [np.asarray(v, dtype=float) for v in pieces[:k + 4]]
                p0, p1, det_n, det_a = _law2(q, u_d, *q[k:k + 4])
                det_n = np.where(det_n == 0.0, np.nan, det_n)
                nan2 = np.broadcast_to(np.nan, np.shape(det_a))  # read-only, no copy
                return [u_d[0] - p0 / det_n, u_d[1] - p1 / det_n, nan2, nan2, det_a]
        return scalar, lanes

    def scalar(pieces, u_d):  # noqa: F811 - the general form
        return _general_law(pieces, u_d, list(pieces[k:k + m]), list(pieces[k + m:k + 2 * m]), m)

    def lanes(pieces, u_d):  # noqa: F811 - the general form
        arrs, n = _lanes(list(pieces) + list(u_d), m)
        A = np.stack(arrs[:m * m], axis=-1).reshape(n, m, m)
        s = np.stack(arrs[m * m:k], axis=-1)
        D = np.stack(arrs[k:k + m], axis=-1)
        L = np.stack(arrs[k + m:k + 2 * m], axis=-1)
        ud = np.stack(arrs[k + 2 * m:], axis=-1)
        return _general_law_lanes(A, s, ud, D, L[:, :, None] * np.eye(m))

    return scalar, lanes


def flc_assembly(m: int) -> tuple[Callable, Callable]:
    """Law (5) for m outputs from its pieces: u = A(x)^(-1) (v - b(x)), for floats and for lanes.

    Returns
    -------
    (scalar, lanes) : two callables
        ``f(pieces, u_d) -> [u_1..u_m, v_1..v_m, det]`` with pieces = [A row-major (m*m),
        v (m), b (m)]; u_d is not used.
    """

    def scalar(pieces, u_d):
        A = [list(pieces[i * m:(i + 1) * m]) for i in range(m)]
        v = list(pieces[m * m:m * m + m])
        b = pieces[m * m + m:m * m + 2 * m]
        try:
            u = solve_small_dense(A, [v[i] - b[i] for i in range(m)])
        except ZeroDivisionError:  # exactly singular: the run's singular test stops there
            u = [math.nan] * m
        return u + v + [det_small(A)]

    if m == 2:  # written out: Cramer's rule
        def scalar(pieces, u_d):  # noqa: F811 - the same law as the general form, unrolled
            a, b, c, e, v0, v1, b0, b1 = pieces[:8]
            det = a * e - b * c
            if det == 0.0:
                return [math.nan, math.nan, v0, v1, det]
            r0, r1 = v0 - b0, v1 - b1
            return [(e * r0 - b * r1) / det, (a * r1 - c * r0) / det, v0, v1, det]

    if m == 2:  # on lanes: the same Cramer's rule, elementwise
        def lanes(pieces, u_d):
            a, b, c, e, v0, v1, b0, b1 = (np.asarray(q, dtype=float) for q in pieces[:8])
            with np.errstate(all="ignore"):
                det = a * e - b * c
                den = np.where(det == 0.0, np.nan, det)
                r0, r1 = v0 - b0, v1 - b1
                shape = np.broadcast(a, b, c, e, v0, v1, b0, b1).shape
                return [(e * r0 - b * r1) / den, (a * r1 - c * r0) / den, np.broadcast_to(v0, shape),
                        np.broadcast_to(v1, shape), np.broadcast_to(det, shape)]
        return scalar, lanes

    def lanes(pieces, u_d):
        arrs, n = _lanes(list(pieces), m)
        A = np.stack(arrs[:m * m], axis=-1).reshape(n, m, m)
        v = np.stack(arrs[m * m:m * m + m], axis=-1)
        b = np.stack(arrs[m * m + m:], axis=-1)
        with np.errstate(all="ignore"):
            det_a = np.linalg.det(A)
            ok = np.isfinite(det_a) & (det_a != 0)
            u = np.full((n, m), np.nan)
            if ok.any():
                u[ok] = np.linalg.solve(A[ok], (v - b)[ok][..., None])[..., 0]
        return [u[:, j] for j in range(m)] + [v[:, j] for j in range(m)] + [det_a]

    return scalar, lanes
