"""Controllability and involutivity from the iterated Lie brackets (paper sec. 2; Isidori Thms 4.2.3, 5.2.3).

A plant of m inputs is input-state linearisable near x0 when [g_1 .. g_m, ..., ad_f^(n-1) g_m] has
rank n and the distributions G_i = span{ad_f^k g_j : k <= i, all j} (i <= n - 2) are involutive
and of constant rank. For one input (m = 1) the conditions reduce to rank n and the involutivity
of G_(n-2) = span{g, ..., ad_f^(n-2) g}: with rank n every G_i then has constant rank i + 1 and
is involutive (it is the annihilator of dh, ..., dL_f^(n-2-i) h for the h that G_(n-2)'s
involutivity provides), so only that one distribution is tested.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from ..budget import STEP_CPU_SECONDS, BudgetExceeded, run_bounded
from ..symbolic import SymbolicPlant
from .lie import MAX_BRACKET_OPS, MAX_SYMBOLIC_OPS, brackets, lie_bracket
from .singular_set import symbolic_determinant
from .zero_test import MIN_GOOD_POINTS, Sampler, finite_scale, numeric_rank, rank_at, symbolic_rank

__all__ = ["Controllability", "controllability", "controllability_ranks", "controllability_label",
           "distribution_checks", "span_is_involutive", "constant_rank_near_x0", "MAX_INVOLUTIVITY_BRACKETS"]

#: The most pairwise brackets the involutivity tests of G_0 .. G_(n-2) compute together.
MAX_INVOLUTIVITY_BRACKETS = 300


@dataclass(frozen=True)
class Controllability:
    """What the brackets decide: controllability, involutivity, input-state linearisability.

    Attributes
    ----------
    brackets : tuple of sympy.Matrix, each shape (n, 1)
        g_1 .. g_m, ad_f g_1 .. ad_f g_m, ..., by order (as far as they could be formed).
    rank, rank_symbolic : int or None
        The generic rank of the bracket matrix (None when not determined) and sympy's.
    determinant : sympy.Expr or None
        det[g, ..., ad_f^(n-1) g] when the matrix is square (m = 1) and small enough.
    controllable, involutive, input_state_linearizable : bool or None
    distribution_ranks, distribution_constant_rank, distribution_involutive : tuple
        Per G_i (m >= 2 only; empty for one input): see
        :attr:`~dtnmpc_cli.analysis.Analysis.distribution_ranks`.
    """

    brackets: tuple
    rank: int | None
    rank_symbolic: int | None
    determinant: sp.Expr | None
    controllable: bool | None
    involutive: bool | None
    input_state_linearizable: bool | None
    distribution_ranks: tuple = ()
    distribution_constant_rank: tuple = ()
    distribution_involutive: tuple = ()


def controllability_label(n: int, m: int) -> str:
    """How notes name the bracket matrix: ``[g, ..., ad_f^3 g]`` or ``[g_1 .. g_2, ..., ad_f^3 g_2]``."""
    return f"[g, ..., ad_f^{n - 1} g]" if m == 1 else f"[g_1 .. g_{m}, ..., ad_f^{n - 1} g_{m}]"


def controllability(plant: SymbolicPlant, sampler: Sampler, full_at_x0: bool, notes: list,
                    warnings: list) -> Controllability:
    """Brackets, controllability rank, involutivity and input-state linearisability of a plant.

    Parameters
    ----------
    plant : SymbolicPlant
    sampler : Sampler
    full_at_x0 : bool
        The relative degrees sum to n and A(x0) is nonsingular: the brackets then span R^n near
        x0 (Isidori, Prop. 5.1.2), which decides what the numeric tests leave open.
    notes, warnings : list of str
        Appended to.

    Returns
    -------
    Controllability
    """
    n, m = plant.n, plant.m
    ad_cols = [brackets(plant.f, plant.g[:, j], plant.states, n, max_ops=MAX_BRACKET_OPS) for j in range(m)]
    complete = all(len(c) == n for c in ad_cols)
    ad = [[ad_cols[j][k] for j in range(m)] for k in range(min(len(c) for c in ad_cols))]
    flat = [v for level in ad for v in level]
    unsure: list[str] = []  # why controllability or involutivity is not determined
    c_rank = c_rank_sym = det = None
    controllable = involutive = None
    ranks: tuple = ()
    constant: tuple = ()
    invol: tuple = ()
    if complete:
        cmat = sp.Matrix.hstack(*flat)
        c_rank, c_rank_sym, size = controllability_ranks(cmat, sampler, controllability_label(n, m), notes,
                                                         warnings, unsure)
        if c_rank is None and not unsure:
            unsure.append("the controllability matrix cannot be evaluated " + (
                "(it overflows or leaves its domain) " if m == 1 else "") +
                "at enough sample states to trust a rank below n")
        if full_at_x0 and c_rank != n:
            # sum rho_i = n with A(x0) nonsingular: the differentials of the h_i and their Lie
            # derivatives are independent at x0 (Isidori, Prop. 5.1.2), so the brackets span R^n
            # there (for one input [dL_f^i h . ad_f^j g] is triangular with the decoupling term on
            # its anti-diagonal): a lower numeric rank would be round-off
            if c_rank is not None:
                proof = ("the relative degree n with a nonzero decoupling term at x0 proves rank n there"
                         if m == 1 else
                         "the vector relative degree with sum rho_i = n and A(x0) nonsingular proves rank n")
                what = controllability_label(n, m) if m == 1 else "the controllability matrix"
                notes.append(f"the numeric rank of {what} ({c_rank}) is below n, but {proof}")
            c_rank = n
            unsure = [u for u in unsure if "controllability matrix" not in u]
        controllable = None if c_rank is None else c_rank == n
        if cmat.shape[0] == cmat.shape[1] and n <= 4 and size <= MAX_SYMBOLIC_OPS:
            try:
                det = run_bounded(symbolic_determinant, cmat)
            except BudgetExceeded:
                det = None
                notes.append("the controllability determinant was not computed: sympy needed more than "
                             f"the budget of {STEP_CPU_SECONDS:g} s of CPU time for it")
            except Exception:  # best effort: the determinant is shown when sympy manages it
                det = None
        if m == 1:
            involutive = span_is_involutive(flat[: n - 1], plant, sampler, notes) if n >= 3 else True
            if involutive is None:
                unsure.append(f"the involutivity test could not be completed (a bracket beyond "
                              f"{4 * MAX_BRACKET_OPS} operations, or a rank that cannot be evaluated at "
                              "enough sample states)")
        else:
            ranks, constant, invol = distribution_checks(ad, plant, sampler, notes)
            for i, c in enumerate(constant[:-1] if len(constant) else ()):
                if c is False:
                    notes.append(f"G_{i} does not have constant rank near x0 (its rank at x0 differs from "
                                 "nearby states)")
            if any(v is None for v in invol):
                unsure.append("the involutivity test could not be completed (a bracket too large, or a rank "
                              "that cannot be evaluated at enough sample states)")
                involutive = None
            else:
                involutive = all(invol)
    else:
        unsure.append(f"the iterated brackets grow beyond {MAX_BRACKET_OPS} operations by ad_f^{len(ad)}"
                      + (" g" if m == 1 else ""))
    if controllable is None or involutive is None:
        reason = "; ".join(unsure) or "not determined"
        if full_at_x0:
            # a (vector) relative degree summing to n at x0 implies both conditions near x0
            # (Isidori, Thms 4.2.3 and 5.2.3)
            controllable = True if controllable is None else controllable
            involutive = True
            degree = "relative degree n" if m == 1 else "vector relative degree with sum rho_i = n"
            notes.append(f"{reason}; controllability and involutivity near x0 follow from the {degree} there")
        else:
            notes.append(f"{reason}: controllability and involutivity were not determined")
    isl = None
    if controllable is not None and involutive is not None:
        # for one input constant rank is part of rank n (see the module docstring)
        const_ok = True if m == 1 or full_at_x0 else (all(c is True for c in constant[:-1]) if constant
                                                      else None)
        isl = controllable and involutive and const_ok if const_ok is not None else (
            False if not (controllable and involutive) else None)
    return Controllability(
        brackets=tuple(flat), rank=c_rank, rank_symbolic=c_rank_sym, determinant=det,
        controllable=controllable, involutive=involutive, input_state_linearizable=isl,
        distribution_ranks=ranks, distribution_constant_rank=constant, distribution_involutive=invol)


def controllability_ranks(cmat: sp.Matrix, sampler: Sampler, label: str, notes: list, warnings: list,
                          unsure: list) -> tuple[int | None, int | None, int]:
    """The generic rank of a controllability matrix, numeric with sympy's symbolic cross-check.

    The numeric generic rank at the sampler's states is the verdict; sympy's elimination
    confirms it where its entries are small enough. When the elimination is skipped or
    gives up, a note says so and the numeric rank stands; when the numeric rank is not
    decided, the symbolic one is used (every entry's zero test was decided there); when
    the two disagree, neither is reported (a warning, and the reason in ``unsure``).

    Parameters
    ----------
    cmat : sympy.Matrix, shape (n, k)
    sampler : Sampler
    label : str
        How the notes name the matrix, e.g. ``[g, ..., ad_f^3 g]``.
    notes, warnings, unsure : list of str
        Appended to.

    Returns
    -------
    (rank, symbolic_rank, size) : int or None, int or None, int
        ``size`` is the matrix's operation count (what decides whether sympy may work on it).
    """
    c_rank = numeric_rank(cmat, sampler)
    size = sp.count_ops(cmat)
    c_rank_sym = symbolic_rank(cmat, sampler) if size <= MAX_SYMBOLIC_OPS else None
    if c_rank_sym is None:
        why = (f"its entries have {size} operations" if size > MAX_SYMBOLIC_OPS else
               "sympy's elimination did not finish within its budget or could not decide an entry")
        notes.append(f"the symbolic rank of {label} was not computed ({why}); "
                     f"the numeric generic rank at {len(sampler.points)} states is used")
    elif c_rank is None:
        c_rank = c_rank_sym  # every entry's zero test was decided during the elimination
    elif c_rank_sym != c_rank:
        # two methods disagree: neither rank is reported as the verdict
        warnings.append(f"sympy's symbolic rank of the controllability matrix ({c_rank_sym}) differs from "
                        f"the numeric generic rank ({c_rank}); the rank is not determined")
        unsure.append(f"the symbolic ({c_rank_sym}) and numeric ({c_rank}) ranks of the controllability "
                      "matrix disagree")
        c_rank = None
    return c_rank, c_rank_sym, size


def span_is_involutive(dist: list, plant: SymbolicPlant, sampler: Sampler, notes: list) -> bool | None:
    """Whether span(dist) = span{g, ..., ad_f^k g} is involutive: every pairwise bracket stays in it.

    Parameters
    ----------
    dist : list of sympy.Matrix, each shape (n, 1)
        g, ad_f g, ..., ad_f^k g of one input.
    plant : SymbolicPlant
    sampler : Sampler
    notes : list of str
        Receives the bracket that leaves the span, if one does.

    Returns
    -------
    bool or None
        None when a bracket grows beyond 4 MAX_BRACKET_OPS or a rank is not determined.
    """
    dmat = sp.Matrix.hstack(*dist)
    d_rank = numeric_rank(dmat, sampler)
    if d_rank is None:
        return None
    for i in range(len(dist)):
        for j in range(i + 1, len(dist)):
            br = lie_bracket(dist[i], dist[j], plant.states)
            if all(e == 0 for e in br):
                continue
            if sp.count_ops(br) > 4 * MAX_BRACKET_OPS:
                return None
            rank = numeric_rank(sp.Matrix.hstack(dmat, br), sampler)
            if rank is None:
                return None
            if rank > d_rank:
                notes.append(f"span{{g, ..., ad_f^{len(dist) - 1} g}} is not involutive: the bracket "
                             f"[ad_f^{i} g, ad_f^{j} g] leaves it")
                return False
    return True


def constant_rank_near_x0(mat: sp.Matrix, sampler: Sampler) -> tuple[int | None, bool | None]:
    """Rank of ``mat`` at x0 and whether it is the same at the sampler's states near x0.

    Parameters
    ----------
    mat : sympy.Matrix, shape (r, c)
    sampler : Sampler

    Returns
    -------
    (rank_at_x0, constant) : int or None, bool or None
        None where not determined (not finite at x0, or at too few nearby states).
    """
    points = [sampler.x0] + list(sampler.near_points)
    vals, scales = sampler.evaluate(list(mat), points)
    scales = finite_scale(vals, scales)
    ranks: list[int | None] = []
    for row, srow in zip(vals, scales):
        if np.all(np.isfinite(row)) and np.all(np.isfinite(srow)):
            ranks.append(rank_at(row.reshape(mat.shape), srow.reshape(mat.shape)))
        else:
            ranks.append(None)
    at_x0 = ranks[0]
    near = [r for r in ranks[1:] if r is not None]
    if at_x0 is None or len(near) < MIN_GOOD_POINTS:
        return at_x0, None
    return at_x0, all(r == at_x0 for r in near)


def distribution_checks(ad: list, plant: SymbolicPlant, sampler: Sampler, notes: list):
    """Ranks, constant rank near x0 and involutivity of G_i = span{ad_f^k g_j : k <= i, all j}.

    Parameters
    ----------
    ad : list of list of sympy.Matrix
        ad[k][j] = ad_f^k g_j, k = 0 .. n-1.
    plant : SymbolicPlant
    sampler : Sampler
    notes : list of str
        Appended to.

    Returns
    -------
    ranks, constant, involutive : tuples of length n, n and n-1
    """
    n = plant.n
    ranks: list[int | None] = []
    constant: list[bool | None] = []
    involutive: list[bool | None] = []
    cache: dict = {}
    budget = [MAX_INVOLUTIVITY_BRACKETS]
    for i in range(n):
        fields = [(k, j, ad[k][j]) for k in range(i + 1) for j in range(plant.m)]
        dmat = sp.Matrix.hstack(*[v for _, _, v in fields])
        rank = numeric_rank(dmat, sampler)
        ranks.append(rank)
        _, const = constant_rank_near_x0(dmat, sampler)
        constant.append(const)
        if i == n - 1:
            break
        if rank is None:
            involutive.append(None)
            continue
        if rank == n:
            involutive.append(True)  # the whole tangent space is involutive
            continue
        verdict: bool | None = True
        for a in range(len(fields)):
            for b in range(a + 1, len(fields)):
                ka, ja, va = fields[a]
                kb, jb, vb = fields[b]
                key = (ka, ja, kb, jb)
                if key not in cache:
                    if budget[0] <= 0:
                        notes.append(f"the involutivity of G_{i} was not decided: more than "
                                     f"{MAX_INVOLUTIVITY_BRACKETS} brackets would be needed")
                        verdict = None
                        break
                    budget[0] -= 1
                    cache[key] = lie_bracket(va, vb, plant.states)
                br = cache[key]
                if all(e == 0 for e in br):
                    continue
                if sp.count_ops(br) > 4 * MAX_BRACKET_OPS:
                    verdict = None
                    break
                r2 = numeric_rank(sp.Matrix.hstack(dmat, br), sampler)
                if r2 is None:
                    verdict = None
                    break
                if r2 > rank:
                    notes.append(f"G_{i} = span{{ad_f^k g_j : k <= {i}}} is not involutive: the bracket "
                                 f"[{_ad_name(ka, ja)}, {_ad_name(kb, jb)}] leaves it")
                    verdict = False
                    break
            if verdict is not True:
                break
        involutive.append(verdict)
    return tuple(ranks), tuple(constant), tuple(involutive)


def _ad_name(k: int, j: int) -> str:
    g = f"g_{j + 1}"
    return g if k == 0 else (f"ad_f {g}" if k == 1 else f"ad_f^{k} {g}")
