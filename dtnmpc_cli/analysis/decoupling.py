"""The (vector) relative degree of a square plant and its decoupling matrix (paper sec. 2, eq. 5).

One definition for every number of inputs m: rho_i is the first k + 1 with some
L_gj L_f^k h_i not identically zero, and A(x), entry (i, j) = L_gj L_f^(rho_i - 1) h_i. A plant
of one input is the case m = 1: rho = (rho,) and A(x) the 1 x 1 matrix of the decoupling term
L_g L_f^(rho-1) h.
"""

from __future__ import annotations

import sympy as sp

from ..errors import AnalysisError
from ..symbolic import SymbolicPlant
from .lie import MAX_LIE_OPS, lie_derivative
from .zero_test import Sampler, is_identically_zero

__all__ = ["relative_degree", "decoupling_matrix"]


def relative_degree(plant: SymbolicPlant, sampler: Sampler | None = None,
                    undetermined: list | None = None):
    """The vector relative degree (rho_1 .. rho_m) and the Lie derivatives that define it.

    rho_i is the smallest r such that some L_gj L_f^(r-1) h_i is not identically zero
    (decided by :func:`~dtnmpc_cli.analysis.zero_test.is_identically_zero`).

    Parameters
    ----------
    plant : SymbolicPlant
    sampler : Sampler, optional
        The states the zero tests sample (default: around the origin; :func:`analyse
        <dtnmpc_cli.analysis.plant_analysis.analyse>` samples around the file's x0).
    undetermined : list, optional
        Receives the reason when a zero test could not decide (the result is then None:
        not determined, rather than a guess).

    Returns
    -------
    rhos : tuple of int, length m, or None
        None when some rho_i is not defined (no input reaches output i within n
        derivatives) or not determined.
    lie : list of list of sympy.Expr, length m
        lie[i] = h_i, L_f h_i, ..., L_f^rho_i h_i (up to L_f^n h_i when rho_i is not defined).
    input_lie : list of list of list of sympy.Expr, length m
        input_lie[i][k] = [L_g1 L_f^k h_i, ..., L_gm L_f^k h_i], for k = 0 .. rho_i - 1 (every k
        computed when rho_i is not defined); input_lie[i][rho_i - 1] is row i of A(x).

    Raises
    ------
    AnalysisError
        When some L_f^k h_i grows beyond :data:`~dtnmpc_cli.analysis.lie.MAX_LIE_OPS` operations.
    """
    sampler = sampler or Sampler(plant)
    one = plant.m == 1
    cols = [plant.g[:, j] for j in range(plant.m)]
    rhos: list = []
    lies: list = []
    input_lies: list = []
    for i, h_i in enumerate(plant.outputs):
        lf = [h_i]
        rows: list = []
        rho: int | str | None = None
        for k in range(plant.n):
            rows.append([lie_derivative(lf[k], col, plant.states) for col in cols])
            lf.append(lie_derivative(lf[k], plant.f, plant.states))
            if sp.count_ops(lf[-1]) > MAX_LIE_OPS:
                what, other = ("h", "another output") if one else (f"h_{i + 1}", "other outputs")
                raise AnalysisError(f"L_f^{k + 1} {what} has more than {MAX_LIE_OPS} operations: the plant "
                                    "is too large for symbolic analysis (simplify the model or choose "
                                    f"{other})")
            verdicts = [is_identically_zero(e, sampler) for e in rows[-1]]
            if any(v is False for v in verdicts):
                rho = k + 1
                break
            if any(v is None for v in verdicts):
                if undetermined is not None:
                    undetermined.append(_undecided_reason(plant, sampler, i, k))
                rho = "undetermined"
                break
        if isinstance(rho, int):
            lf = lf[:rho + 1]
        rhos.append(rho)
        lies.append(lf)
        input_lies.append(rows)
    if any(not isinstance(r, int) for r in rhos):
        return None, lies, input_lies
    return tuple(rhos), lies, input_lies


def _undecided_reason(plant: SymbolicPlant, sampler: Sampler, i: int, k: int) -> str:
    """Why the zero test could not decide L_g L_f^k h_i (the plant's own names for m = 1)."""
    if plant.m == 1:
        return (f"L_g L_f^{k} h cannot be evaluated (it overflows or leaves its domain) at enough of "
                f"the {len(sampler.points) + len(sampler.near_points)} sample states to decide whether "
                "it vanishes identically")
    return (f"L_gj L_f^{k} h_{i + 1} (output {plant.output_names[i]}) cannot be evaluated (it "
            "overflows or leaves its domain) at enough sample states to decide whether it "
            "vanishes identically")


def decoupling_matrix(rhos: tuple, input_lie: list) -> sp.Matrix:
    """A(x), entry (i, j) = L_gj L_f^(rho_i - 1) h_i, from :func:`relative_degree`'s results.

    Parameters
    ----------
    rhos : tuple of int, length m
    input_lie : list, as :func:`relative_degree` returns it

    Returns
    -------
    sympy.Matrix, shape (m, m)
    """
    return sp.Matrix([input_lie[i][rho - 1] for i, rho in enumerate(rhos)])
