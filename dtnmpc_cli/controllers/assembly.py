"""The assembly of a law from its compiled pieces: one description, every target.

A law is compiled as *pieces*, sympy expressions in the layout's arguments: the
decoupling matrix A(x) (m x m, row-major) and per-output terms (s_i for DT-NMPC,
v_i and b_i for FLC). Its *assembly* (:class:`DtnmpcAssembly`, :class:`FlcAssembly`,
small frozen records whose fields are the law's weights) turns the pieces into the
law layout's outputs [u_1..u_m, v_1..v_m, decoupling] in each form a target needs:

- :meth:`closed_form`: sympy, for m = 1: the whole law as one expression (the
  division law (20) and law (5) reduce to), which the simulator compiles and
  code export prints as one common-subexpression form;
- :meth:`scalar`: floats, the single run (for m = 2 written out, a few dozen float
  operations; for m > 2 Gaussian elimination, :func:`det_small` and
  :func:`~dtnmpc_cli.kernels.solve_small_dense`);
- :meth:`lanes`: arrays of shape (N,), the batch (m = 2 the same arithmetic
  elementwise, m > 2 batched ``numpy.linalg.solve``);
- :meth:`program`: the same arithmetic as :meth:`scalar`, step by step as text
  (:class:`Step`), which the C and Python emitters of :mod:`dtnmpc_cli.codegen`
  print in their syntax, so the exported code computes the simulator's numbers.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any, NamedTuple

import numpy as np
import sympy as sp

from ..kernels import solve_small_dense

__all__ = ["det_small", "Step", "DtnmpcAssembly", "FlcAssembly", "determinant_text"]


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


def _law2_outputs(pieces, u_d, d0, d1, l0, l1) -> list:
    """The outputs of the unrolled m = 2 law (20) on floats; NaN inputs where N is singular."""
    p0, p1, det_n, det_a = _law2(pieces, u_d, d0, d1, l0, l1)
    if det_n == 0.0:
        return [math.nan, math.nan, math.nan, math.nan, det_a]
    return [u_d[0] - p0 / det_n, u_d[1] - p1 / det_n, math.nan, math.nan, det_a]


def _flc2(pieces, u_d) -> list:
    """Law (5) for m = 2 on floats, Cramer's rule: u = A^(-1) (v - b); NaN inputs where det A = 0."""
    a, b, c, e, v0, v1, b0, b1 = pieces[:8]
    det = a * e - b * c
    if det == 0.0:
        return [math.nan, math.nan, v0, v1, det]
    r0, r1 = v0 - b0, v1 - b1
    return [(e * r0 - b * r1) / det, (a * r1 - c * r0) / det, v0, v1, det]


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


class Step(NamedTuple):
    """One step of a printed assembly (:meth:`DtnmpcAssembly.program`).

    ``kind`` is one of

    - ``"let"``: ``name = value`` (a constant intermediate);
    - ``"nonzero"``: the law is not finite (code 2) when ``name`` is exactly 0;
    - ``"vector"``: ``name`` holds the entries ``value`` (tuple of text);
    - ``"matrix"``: ``name`` holds the rows ``value`` (tuple of tuples of text);
    - ``"solve"``: ``name`` solves ``value[0] name = value[1]`` by elimination (the
      simulator's ``solve_small_dense``); code 2 when a pivot is exactly 0;
    - ``"input"``: input ``name = value`` (then saturated and written).

    Expressions are text common to C and Python: names, ``+ - * /``, parentheses,
    ``name[k]`` and literals printed by the emitter's ``literal``.
    """

    kind: str
    name: str
    value: Any = None


def determinant_text(a: Sequence[Sequence[str]]) -> str | None:
    """det A written out for m <= 2 (``a`` the entries' names), None for m > 2 (elimination)."""
    m = len(a)
    if m == 1:
        return a[0][0]
    if m == 2:
        return f"{a[0][0]} * {a[1][1]} - {a[0][1]} * {a[1][0]}"
    return None


def _is_symbolic(values: Sequence) -> bool:
    return any(isinstance(v, sp.Basic) for v in values)


@dataclass(frozen=True)
class DtnmpcAssembly:
    """Law (20) of m outputs from its pieces [A(x) row-major (m*m), s_1..s_m].

    With T_hat block diagonal, H^T T_hat H = A^T D A and H^T T_hat M = A^T s, where
    D = diag(T_hat_i[rho_i, rho_i]) and s_i = sum_k T_hat_i[rho_i, k] M_i,k, so

        u = u_d - (A^T D A + lambda R)^(-1) A^T (s + D A u_d).

    For m = 1 this is the division u = u_d - A (s + d A u_d) / (d A^2 + lambda R).

    Attributes
    ----------
    d : tuple, length m
        T_hat_i[rho_i, rho_i]: floats, or for a parametric law the layout's tuning
        symbols (their values then come after the pieces, :meth:`weight_pieces`).
    lam_r : tuple, length m
        The diagonal of lambda R = lambda k_h diag(R_bar) (floats or symbols, as ``d``).
    gain : float or None
        The paper's factored one-input form (``paper`` weighting, m = 1): row rho of
        T_hat is ``gain`` T_y, the piece is s = T_y . M, and the law is
        u = u_d - gain A (s + weight A u_d) / (d A^2 + lambda R), with weight = T_y[rho].
    weight : float or None
        T_y[rho] of that form.
    """

    d: tuple
    lam_r: tuple
    gain: float | None = None
    weight: float | None = None

    #: The exported law reads u_d (its interface takes it, :class:`~dtnmpc_cli.controllers.law.ExportInterface`).
    reads_steady_input = True

    @property
    def m(self) -> int:
        """Number of inputs."""
        return len(self.d)

    @cached_property
    def parametric(self) -> bool:
        """Whether the weights are the layout's tuning symbols (read at evaluation)."""
        return _is_symbolic((*self.d, *self.lam_r))

    def weight_pieces(self) -> list:
        """What a parametric law compiles after its pieces for the assembly to read: d, lambda R."""
        return [*self.d, *self.lam_r] if self.parametric else []

    def piece_names(self) -> list[str]:
        """The per-output pieces' names in exported code: s_0 .. s_(m-1)."""
        return [f"s_{i}" for i in range(self.m)]

    def closed_form(self, pieces: Sequence, u_d: Sequence) -> list | None:
        """For m = 1: [u, v, A] as sympy (v NaN: the law has no virtual input); None for m > 1."""
        if self.m != 1:
            return None
        A, s = pieces[0], pieces[1]
        ud = u_d[0]
        d, lam_r = self.d[0], self.lam_r[0]
        if self.gain is None:
            u = ud - A * (s + d * A * ud) / (d * A ** 2 + lam_r)
        else:  # the paper's factorisation (row rho of T_hat = gain T_y), as eq. (20) is printed
            u = ud - self.gain * A * (s + self.weight * A * ud) / (d * A ** 2 + lam_r)
        return [u, sp.nan, A]

    def _weights(self, pieces: Sequence) -> tuple[Sequence, Sequence]:
        if not self.parametric:
            return self.d, self.lam_r
        m = len(self.d)
        k = m * m + m
        return pieces[k:k + m], pieces[k + m:k + 2 * m]

    def scalar(self, pieces: Sequence[float], u_d: Sequence[float]) -> list[float]:
        """The outputs [u_1..u_m, v_1..v_m (NaN), det A] on floats (a singular N gives NaN inputs)."""
        d, lam_r = self._weights(pieces)
        if len(d) == 2:  # written out: the common case, a few dozen float operations per sample
            return _law2_outputs(pieces, u_d, d[0], d[1], lam_r[0], lam_r[1])
        return _general_law(pieces, u_d, list(d), list(lam_r), len(d))

    def float_function(self) -> Callable:
        """:meth:`scalar` as the law's function calls it at every sample: with constant
        weights, a closure with them bound (no attribute lookups, no copies per call)."""
        if self.parametric:
            return self.scalar
        m, d, lam_r = len(self.d), list(self.d), list(self.lam_r)
        if m != 2:
            def general(pieces, u_d):
                return _general_law(pieces, u_d, d, lam_r, m)
            return general
        (d0, d1), (l0, l1) = d, lam_r

        def scalar2(pieces, u_d):
            return _law2_outputs(pieces, u_d, d0, d1, l0, l1)
        return scalar2

    def lanes(self, pieces: Sequence, u_d: Sequence) -> list:
        """:meth:`scalar` on N lanes: pieces and u_d scalars or arrays of shape (N,)."""
        m = self.m
        k = m * m + m
        if m == 2:  # the float form's arithmetic elementwise (no matrix call)
            with np.errstate(all="ignore"):
                q = [np.asarray(v, dtype=float) for v in pieces[:6]]
                if self.parametric:
                    weights = [np.asarray(v, dtype=float) for v in pieces[k:k + 4]]
                else:
                    weights = [*self.d, *self.lam_r]
                p0, p1, det_n, det_a = _law2(q, u_d, *weights)
                det_n = np.where(det_n == 0.0, np.nan, det_n)
                nan = np.broadcast_to(np.nan, np.shape(det_a))  # read-only, no copy
                return [u_d[0] - p0 / det_n, u_d[1] - p1 / det_n, nan, nan, det_a]
        arrs, n = _lanes(list(pieces) + list(u_d), m)
        A = np.stack(arrs[:m * m], axis=-1).reshape(n, m, m)
        s = np.stack(arrs[m * m:k], axis=-1)
        if self.parametric:
            D = np.stack(arrs[k:k + m], axis=-1)
            L = np.stack(arrs[k + m:k + 2 * m], axis=-1)[:, :, None] * np.eye(m)
            ud = np.stack(arrs[k + 2 * m:], axis=-1)
        else:
            D = np.broadcast_to(np.array(self.d, dtype=float), (n, m))
            L = np.broadcast_to(np.diag(np.array(self.lam_r, dtype=float)), (n, m, m))
            ud = np.stack(arrs[k:], axis=-1)
        return _general_law_lanes(A, s, ud, D, L)

    def program(self, a: Sequence[Sequence[str]], pieces: Sequence[str], ud: Sequence[str],
                matrix: str, det: str, literal: Callable[[float], str]) -> list[Step]:
        """The arithmetic of :meth:`scalar`, operation for operation, as printable steps.

        Parameters
        ----------
        a : m x m names of A(x)'s entries
        pieces : names of s_1..s_m
        ud : names of u_d
        matrix, det : str
            Names of the emitter's copy of A (for m > 2) and of det A (not used here).
        literal : callable
            Prints a float constant in the target.
        """
        if self.parametric:
            raise ValueError("a parametric law has no printed assembly (its weights are arguments)")
        m = self.m
        dl = [literal(float(v)) for v in self.d]
        ll = [literal(float(v)) for v in self.lam_r]
        s = list(pieces)
        if m == 2:  # the simulator's unrolled form (_law2)
            return [
                Step("let", "e_0", f"{s[0]} + {dl[0]} * ({a[0][0]} * {ud[0]} + {a[0][1]} * {ud[1]})"),
                Step("let", "e_1", f"{s[1]} + {dl[1]} * ({a[1][0]} * {ud[0]} + {a[1][1]} * {ud[1]})"),
                Step("let", "r_0", f"{a[0][0]} * e_0 + {a[1][0]} * e_1"),
                Step("let", "r_1", f"{a[0][1]} * e_0 + {a[1][1]} * e_1"),
                Step("let", "n_00", f"{a[0][0]} * {dl[0]} * {a[0][0]} + {a[1][0]} * {dl[1]} * {a[1][0]} + {ll[0]}"),
                Step("let", "n_01", f"{a[0][0]} * {dl[0]} * {a[0][1]} + {a[1][0]} * {dl[1]} * {a[1][1]}"),
                Step("let", "n_11", f"{a[0][1]} * {dl[0]} * {a[0][1]} + {a[1][1]} * {dl[1]} * {a[1][1]} + {ll[1]}"),
                Step("let", "det_n", "n_00 * n_11 - n_01 * n_01"),
                Step("nonzero", "det_n"),
                Step("input", "w_0", f"{ud[0]} - (n_11 * r_0 - n_01 * r_1) / det_n"),
                Step("input", "w_1", f"{ud[1]} - (n_00 * r_1 - n_01 * r_0) / det_n"),
            ]
        # the simulator's general form (_general_law): N delta = rhs, u = u_d - delta; its sums start at 0
        zero = literal(0.0)
        steps = []
        for i in range(m):
            au = " + ".join(f"{a[i][j]} * {ud[j]}" for j in range(m))
            steps.append(Step("let", f"e_{i}", f"{s[i]} + {dl[i]} * ({zero} + {au})"))
        steps.append(Step("vector", "rhs", tuple(f"{zero} + " + " + ".join(f"{a[i][j]} * e_{i}" for i in range(m))
                                                 for j in range(m))))
        steps.append(Step("matrix", "N", tuple(
            tuple(f"({zero} + " + " + ".join(f"{a[i][j]} * {dl[i]} * {a[i][k]}" for i in range(m)) + ") + "
                  + (ll[j] if j == k else zero) for k in range(m)) for j in range(m))))
        steps.append(Step("solve", "delta", ("N", "rhs")))
        steps += [Step("input", f"w_{j}", f"{ud[j]} - delta[{j}]") for j in range(m)]
        return steps


@dataclass(frozen=True)
class FlcAssembly:
    """Law (5) of m outputs from its pieces [A(x) row-major (m*m), v_1..v_m, b_1..b_m]:
    u = A(x)^(-1) (v - b(x)), b_i = L_f^rho_i h_i (for m = 1, u = (v - b) / A).

    Attributes
    ----------
    m : int
        Number of inputs (the gains are in the pieces v_i).
    """

    m: int

    #: The exported law does not read u_d.
    reads_steady_input = False

    @property
    def parametric(self) -> bool:
        """Always False: the gains of a parametric law are in its pieces."""
        return False

    def weight_pieces(self) -> list:
        """Nothing: the law has no weights of its own."""
        return []

    def piece_names(self) -> list[str]:
        """The per-output pieces' names in exported code: v_0 .. v_(m-1), then b_0 .. b_(m-1)."""
        return [f"v_{i}" for i in range(self.m)] + [f"b_{i}" for i in range(self.m)]

    def closed_form(self, pieces: Sequence, u_d: Sequence) -> list | None:
        """For m = 1: [(v - b) / A, v, A] as sympy; None for m > 1."""
        if self.m != 1:
            return None
        A, v, b = pieces[0], pieces[1], pieces[2]
        return [(v - b) / A, v, A]

    def scalar(self, pieces: Sequence[float], u_d: Sequence[float]) -> list[float]:
        """The outputs [u_1..u_m, v_1..v_m, det A] on floats (a singular A gives NaN inputs)."""
        m = self.m
        if m == 2:  # written out: Cramer's rule
            return _flc2(pieces, u_d)
        A = [list(pieces[i * m:(i + 1) * m]) for i in range(m)]
        v = list(pieces[m * m:m * m + m])
        drift = list(pieces[m * m + m:m * m + 2 * m])  # b(x)
        try:
            u = solve_small_dense(A, [v[i] - drift[i] for i in range(m)])
        except ZeroDivisionError:  # exactly singular: the run's singular test stops there
            u = [math.nan] * m
        return u + v + [det_small(A)]

    def float_function(self) -> Callable:
        """:meth:`scalar` as the law's function calls it at every sample (m = 2: Cramer's rule itself)."""
        return _flc2 if self.m == 2 else self.scalar

    def lanes(self, pieces: Sequence, u_d: Sequence) -> list:
        """:meth:`scalar` on N lanes: pieces scalars or arrays of shape (N,)."""
        m = self.m
        if m == 2:  # the same Cramer's rule, elementwise
            a, b, c, e, v0, v1, b0, b1 = (np.asarray(q, dtype=float) for q in pieces[:8])
            with np.errstate(all="ignore"):
                det = a * e - b * c
                den = np.where(det == 0.0, np.nan, det)
                r0, r1 = v0 - b0, v1 - b1
                shape = np.broadcast(a, b, c, e, v0, v1, b0, b1).shape
                return [(e * r0 - b * r1) / den, (a * r1 - c * r0) / den, np.broadcast_to(v0, shape),
                        np.broadcast_to(v1, shape), np.broadcast_to(det, shape)]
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

    def program(self, a: Sequence[Sequence[str]], pieces: Sequence[str], ud: Sequence[str],
                matrix: str, det: str, literal: Callable[[float], str]) -> list[Step]:
        """The arithmetic of :meth:`scalar` as printable steps (see :meth:`DtnmpcAssembly.program`).

        det A is known nonzero here: the exported code's singular test precedes.
        """
        m = self.m
        v, b = pieces[:m], pieces[m:]
        if m == 2:  # Cramer's rule, the simulator's unrolled form
            return [Step("let", "r_0", f"{v[0]} - {b[0]}"), Step("let", "r_1", f"{v[1]} - {b[1]}"),
                    Step("input", "w_0", f"({a[1][1]} * r_0 - {a[0][1]} * r_1) / {det}"),
                    Step("input", "w_1", f"({a[0][0]} * r_1 - {a[1][0]} * r_0) / {det}")]
        return [Step("vector", "rhs", tuple(f"{v[i]} - {b[i]}" for i in range(m))),
                Step("solve", "sol", (matrix, "rhs")),
                *(Step("input", f"w_{j}", f"sol[{j}]") for j in range(m))]
