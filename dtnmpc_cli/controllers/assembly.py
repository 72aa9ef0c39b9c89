"""The assembly of a law from its compiled pieces: one description, every target.

A law is compiled as *pieces*, sympy expressions in the layout's arguments: the
decoupling matrix A(x) (m x m, row-major) and per-output terms (s_i for DT-NMPC,
v_i and b_i for FLC). Its *assembly* (:class:`DtnmpcAssembly`, :class:`FlcAssembly`,
small frozen records whose fields are the law's weights) turns the pieces into the
law layout's outputs [u_1..u_m, v_1..v_m, decoupling] in each form a target needs,
all from one description, :meth:`~DtnmpcAssembly.program` (the law's arithmetic as
:class:`Step` s of text common to C and Python; for m = 2 written out, Cramer's rule
for law (5), a few dozen operations for law (20); for m > 2 Gaussian elimination with
partial pivoting, :func:`det_small` and :func:`~dtnmpc_cli.kernels.solve_small_dense`):

- :meth:`~DtnmpcAssembly.closed_form`: sympy, for m = 1: the whole law as one
  expression (the division law (20) and law (5) reduce to), which the simulator
  compiles and code export prints as one common-subexpression form;
- :attr:`~DtnmpcAssembly.float_function` / :meth:`~DtnmpcAssembly.scalar`: the program
  generated as a Python function on floats, once (the single run);
- :meth:`~DtnmpcAssembly.lanes`: arrays of shape (N,), the batch: for m = 2 the
  program generated elementwise, for m > 2 batched ``numpy.linalg.solve``;
- the C and Python emitters of :mod:`dtnmpc_cli.codegen` print the program in their
  syntax, so the exported code computes the simulator's numbers.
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


def _general_law_lanes(A: np.ndarray, s: np.ndarray, ud: np.ndarray, D: np.ndarray, L: np.ndarray) -> list:
    """Law (20) of m > 2 inputs on N lanes: A (N, m, m), s, ud, D (N, m), lambda R as L (N, m, m).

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


def _generated(assembly, lanes: bool) -> Callable:
    """The assembly's :meth:`program` as a Python function ``f(pieces, u_d) -> outputs``.

    On floats (``lanes`` False): the program's operations in its order; where it cannot
    go on (a zero divisor, a ``nonzero`` step, a singular solve) the inputs are NaN and the
    law's singular test stops the run. On lanes (m = 2): the same operations elementwise,
    a lane whose divisor is exactly 0 (det A, a ``nonzero`` step) gets NaN inputs.
    """
    m = assembly.m
    a = [[f"A_{i}_{j}" for j in range(m)] for i in range(m)]
    names = assembly.piece_names()
    unpacked = [*(x for row in a for x in row), *names]
    weights = None
    if assembly.parametric:
        weights = ([f"d_{i}" for i in range(m)], [f"l_{i}" for i in range(m)])
        unpacked += [*weights[0], *weights[1]]
    ud = [f"ud_{j}" for j in range(m)]
    det = determinant_text(a)
    divisor = "det_nz" if lanes else "det"
    steps = assembly.program(a, names, ud, "M", divisor, lambda v: repr(float(v)), weights)
    virtual = assembly.virtual_inputs(names) or ["nan"] * m
    inputs = [step.name for step in steps if step.kind == "input"]
    lines = ["def assemble(pieces, u_d):"]
    if lanes:
        lines.append(f"    {', '.join(unpacked)}, = [asarray(q, dtype=float) for q in pieces[:{len(unpacked)}]]")
    else:
        lines.append(f"    {', '.join(unpacked)}, = pieces[:{len(unpacked)}]")
    lines.append(f"    {', '.join(ud)}, = u_d")
    if lanes:  # m = 2 only: everything elementwise, no matrix call
        body = [f"det = {det}"]
        if any(divisor in str(step.value) for step in steps):  # a lane with det A = 0 gets NaN inputs
            body.append(f"{divisor} = where(det == 0.0, nan, det)")
        for step in steps:
            if step.kind in ("let", "input"):
                body.append(f"{step.name} = {step.value}")
            elif step.kind == "nonzero":
                body.append(f"{step.name} = where({step.name} == 0.0, nan, {step.name})")
            else:
                raise ValueError(f"no lanes form of a {step.kind} step")
        shape = f"broadcast({', '.join(unpacked)}).shape"
        body.append(f"shape = {shape}")
        outs = inputs + [f"broadcast_to({v}, shape)" for v in virtual] + ["broadcast_to(det, shape)"]
        body.append(f"return [{', '.join(outs)}]")
        lines.append("    with errstate(all='ignore'):")
        lines += [f"        {line}" for line in body]
    else:
        if det is None or m == 1:  # the emitter's copy of A, for det_small and the solves
            lines.append("    M = [" + ", ".join("[" + ", ".join(row) + "]" for row in a) + "]")
        lines.append(f"    det = {det if det is not None else '_det(M)'}")
        fail = "[" + ", ".join(["nan"] * m + virtual + ["det"]) + "]"
        lines.append("    try:")
        for step in steps:
            if step.kind in ("let", "input"):
                lines.append(f"        {step.name} = {step.value}")
            elif step.kind == "nonzero":
                lines += [f"        if {step.name} == 0.0:", f"            return {fail}"]
            elif step.kind == "vector":
                lines.append(f"        {step.name} = [" + ", ".join(step.value) + "]")
            elif step.kind == "matrix":
                lines.append(f"        {step.name} = [" + ", ".join("[" + ", ".join(r) + "]" for r in step.value) + "]")
            else:  # a singular matrix raises ZeroDivisionError
                lines.append(f"        {step.name} = _solve({step.value[0]}, {step.value[1]})")
        lines += ["    except ZeroDivisionError:  # exactly singular: the run's singular test stops there",
                  f"        return {fail}"]
        lines.append(f"    return [{', '.join(inputs + virtual + ['det'])}]")
    namespace: dict[str, Any] = {"nan": math.nan, "_det": det_small, "_solve": solve_small_dense, "asarray": np.asarray,
                 "where": np.where, "broadcast": np.broadcast, "broadcast_to": np.broadcast_to,
                 "errstate": np.errstate}
    exec(compile("\n".join(lines) + "\n", f"<{type(assembly).__name__} m={m}>", "exec"), namespace)
    return namespace["assemble"]


class _Generated:
    """Mixin: the generated functions are a cache, rebuilt after unpickling (not pickled)."""

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in ("float_function", "_lanes2")}


@dataclass(frozen=True)
class DtnmpcAssembly(_Generated):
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

    def virtual_inputs(self, pieces: Sequence[str]) -> list[str] | None:
        """The outputs v_1..v_m among the named pieces: None (law (20) has no virtual input)."""
        return None

    @cached_property
    def float_function(self) -> Callable:
        """:meth:`program` as a Python function on floats (generated once; the single run's
        per-sample assembly): ``f(pieces, u_d) -> [u_1..u_m, v_1..v_m (NaN), det A]``."""
        return _generated(self, lanes=False)

    def scalar(self, pieces: Sequence[float], u_d: Sequence[float]) -> list[float]:
        """The outputs [u_1..u_m, v_1..v_m (NaN), det A] on floats (a singular N gives NaN inputs).

        ``pieces``: A(x) row-major (m*m), s (m), then for a parametric law d (m) and the
        diagonal of lambda R (m).
        """
        return self.float_function(pieces, u_d)

    @cached_property
    def _lanes2(self) -> Callable:
        return _generated(self, lanes=True)

    def lanes(self, pieces: Sequence, u_d: Sequence) -> list:
        """:meth:`scalar` on N lanes: pieces and u_d scalars or arrays of shape (N,).

        m = 2: the program's arithmetic elementwise; m > 2: batched ``numpy.linalg.solve``.
        """
        m = self.m
        k = m * m + m
        if m == 2:
            return self._lanes2(pieces, u_d)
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
                matrix: str, det: str, literal: Callable[[float], str],
                weights: tuple | None = None) -> list[Step]:
        """Law (20)'s assembly, operation for operation, as printable steps: the one
        description the float assembly (:attr:`float_function`, generated from it), the
        lanes (m = 2) and the C and Python emitters are made from.

        Parameters
        ----------
        a : m x m names of A(x)'s entries
        pieces : names of s_1..s_m
        ud : names of u_d
        matrix, det : str
            Names of the emitter's copy of A (for m > 2) and of det A (not used here).
        literal : callable
            Prints a float constant in the target.
        weights : (names of d, names of lambda R), optional
            For a parametric law: the weights are read from these names, not printed.
        """
        m = self.m
        if weights is not None:
            dl, ll = list(weights[0]), list(weights[1])
        elif self.parametric:
            raise ValueError("a parametric law has no printed assembly (its weights are arguments)")
        else:
            dl = [literal(float(v)) for v in self.d]
            ll = [literal(float(v)) for v in self.lam_r]
        s = list(pieces)
        if m == 2:  # written out: a few dozen float operations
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
        # the general form: N delta = rhs, u = u_d - delta (sums from 0, elimination with pivoting)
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
class FlcAssembly(_Generated):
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

    def virtual_inputs(self, pieces: Sequence[str]) -> list[str]:
        """The outputs v_1..v_m among the named pieces: the first m after A(x)."""
        return list(pieces[:self.m])

    @cached_property
    def float_function(self) -> Callable:
        """:meth:`program` as a Python function on floats (generated once; see
        :attr:`DtnmpcAssembly.float_function`)."""
        return _generated(self, lanes=False)

    def scalar(self, pieces: Sequence[float], u_d: Sequence[float]) -> list[float]:
        """The outputs [u_1..u_m, v_1..v_m, det A] on floats (a singular A gives NaN inputs)."""
        return self.float_function(pieces, u_d)

    @cached_property
    def _lanes2(self) -> Callable:
        return _generated(self, lanes=True)

    def lanes(self, pieces: Sequence, u_d: Sequence) -> list:
        """:meth:`scalar` on N lanes: pieces scalars or arrays of shape (N,) (m = 2 elementwise
        from :meth:`program`, m > 2 batched ``numpy.linalg.solve``)."""
        m = self.m
        if m == 2:
            return self._lanes2(pieces, u_d)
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
                matrix: str, det: str, literal: Callable[[float], str],
                weights: tuple | None = None) -> list[Step]:
        """Law (5)'s assembly as printable steps (see :meth:`DtnmpcAssembly.program`).

        In exported code det A is nonzero here (the singular test precedes); the float
        assembly turns a division by zero into NaN inputs, the lanes divide by ``det``
        with its zeros as NaN.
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
