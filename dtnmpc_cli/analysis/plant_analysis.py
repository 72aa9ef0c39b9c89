"""The analysis of a square plant of m >= 1 inputs: the :class:`Analysis` record and :func:`analyse`.

One path for every m (paper sec. 2): the vector relative degree and decoupling matrix A(x), the
singular set, the iterated brackets with controllability and involutivity, and the zero dynamics.
A plant of one input is the 1 x 1 case; the record's one-input names (``relative_degree``,
``decoupling_term``, ``alpha``, ...) are read off the general fields.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from ..budget import STEP_CPU_SECONDS, BudgetExceeded, run_bounded
from ..settings import PlantSettings
from ..symbolic import SymbolicPlant
from .controllability import controllability
from .decoupling import decoupling_matrix, relative_degree
from .lie import MAX_SYMBOLIC_OPS
from .singular_set import CONTROLLABILITY_SOURCE, DECOUPLING_SOURCE, singular_conditions, symbolic_determinant
from .zero_dynamics import zero_dynamics
from .zero_test import Sampler, matrix_at, numeric_rank, rank_at

__all__ = ["Analysis", "analyse", "MAX_RELATIVE_DEGREE_STABLE"]

#: Above this relative degree DT-NMPC with small lambda is unstable (docs/paper-analysis.md sec. 3).
MAX_RELATIVE_DEGREE_STABLE = 4


@dataclass(frozen=True, eq=False)
class Analysis:
    """What the analysis found, for a plant of m >= 1 inputs. Expressions keep the parameter symbols.

    Attributes
    ----------
    plant : SymbolicPlant
    settings : PlantSettings
        The file's settings the analysis was made at: x0 (the operating point it samples
        around and evaluates A(x0) at) and the references (the zero dynamics' equilibrium);
        the designs read their references from it.
    relative_degrees : tuple of int, length m, or None
        The row degrees (rho_1 .. rho_m): rho_i is the first k + 1 with some L_gj L_f^k h_i not
        identically zero; None when some rho_i is not defined or not determined. They are
        the vector relative degree only where A(x) is nonsingular (see
        :attr:`vector_relative_degree`). ``(rho,)`` for one input.
    output_lie_derivatives : tuple of tuple of sympy.Expr, length m
        Entry i is h_i, L_f h_i, ..., L_f^rho_i h_i (up to L_f^n h_i when rho_i is not defined).
    input_lie_derivatives : tuple of tuple of tuple of sympy.Expr, length m
        Entry [i][k] is (L_g1 L_f^k h_i, ..., L_gm L_f^k h_i), k = 0 .. rho_i - 1 (every k
        computed when rho_i is not defined).
    decoupling_matrix : sympy.Matrix, shape (m, m), or None
        A(x), entry (i, j) = L_gj L_f^(rho_i - 1) h_i; for one input the 1 x 1 matrix of the
        decoupling term.
    decoupling_matrix_at_x0 : numpy.ndarray, shape (m, m), or None
        A(x0), entries zero up to round-off set to 0; None when it cannot be evaluated there.
    decoupling_determinant : sympy.Expr or None
        det A(x) (the decoupling term itself for one input); None when too large to form within
        the symbolic budget.
    decoupling_rank : int or None
        The generic (numeric) rank of A(x); below m means singular at every state.
    singular_set : tuple of str
        Conditions on the states where det A(x) (or the controllability determinant) vanishes.
    brackets : tuple of sympy.Matrix, each shape (n, 1)
        g_1 .. g_m, ad_f g_1 .. ad_f g_m, ..., ad_f^(n-1) g_m (by order; for one input
        g, ad_f g, ..., ad_f^(n-1) g), as far as they could be formed.
    controllability_rank, controllability_rank_symbolic : int or None
        None when the brackets grew too large to form.
    controllability_determinant : sympy.Expr or None
        det[g, ..., ad_f^(n-1) g]: the bracket matrix is square for one input only.
    controllable, involutive, input_state_linearizable : bool or None
        None when not determined (brackets too large, relative degree below n).
    distribution_ranks : tuple of (int or None), length n (m >= 2 only; empty for one input)
        Generic ranks of G_i = span{ad_f^k g_j : k <= i, all j}, i = 0 .. n-1.
    distribution_constant_rank : tuple of (bool or None), length n (m >= 2 only)
        Whether G_i has the same rank at x0 and at states within 10 % of it.
    distribution_involutive : tuple of (bool or None), length n-1 (m >= 2 only)
        Whether G_0 .. G_(n-2) are involutive.
    zero_dynamics_dimension : int or None
        n - sum rho_i (0: no zero dynamics).
    zeros : tuple of complex or None
        The finite zeros of the linearisation at the reference equilibrium: the finite
        generalised eigenvalues of the Rosenbrock pencil [[A - s I, B], [C, 0]].
    minimum_phase : bool or None
        Whether every zero has a negative real part (True when there are no zero dynamics);
        None when not determined (see ``zero_dynamics_note``).
    zero_dynamics_equilibrium : tuple (x_star of shape (n,), u_star of shape (m,)) or None
        Where the zeros were computed.
    zero_dynamics_note : str
    warnings, notes : tuple of str
    relative_degree_undetermined : str
        Why the relative degree is not determined (empty when it is, or is known not to exist).

    The properties ``relative_degree``, ``lie_derivatives``, ``lg_lie_derivatives``,
    ``decoupling_term``, ``decoupling_at_x0``, ``transformation``, ``alpha`` and ``beta`` name
    one output: they describe a plant of one input and are None (or empty) for m >= 2.
    """

    plant: SymbolicPlant
    settings: PlantSettings
    relative_degrees: tuple | None
    output_lie_derivatives: tuple
    input_lie_derivatives: tuple
    decoupling_matrix: sp.Matrix | None
    decoupling_matrix_at_x0: np.ndarray | None
    decoupling_determinant: sp.Expr | None
    decoupling_rank: int | None
    singular_set: tuple[str, ...]
    brackets: tuple
    controllability_rank: int | None
    controllability_rank_symbolic: int | None
    controllability_determinant: sp.Expr | None
    controllable: bool | None
    involutive: bool | None
    input_state_linearizable: bool | None
    distribution_ranks: tuple = ()
    distribution_constant_rank: tuple = ()
    distribution_involutive: tuple = ()
    zero_dynamics_dimension: int | None = None
    zeros: tuple | None = None
    minimum_phase: bool | None = None
    zero_dynamics_equilibrium: tuple | None = None
    zero_dynamics_note: str = ""
    warnings: tuple[str, ...] = field(default=())
    notes: tuple[str, ...] = field(default=())
    relative_degree_undetermined: str = ""

    @property
    def m(self) -> int:
        """Number of inputs (= outputs)."""
        return self.plant.m

    # -- the names of one output (m = 1), read off the general fields ---------------------------

    @property
    def relative_degree(self) -> int | None:
        """rho of a plant of one input (None when not defined, and for m >= 2)."""
        if self.m != 1 or self.relative_degrees is None:
            return None
        return int(self.relative_degrees[0])

    @property
    def lie_derivatives(self) -> tuple:
        """h, L_f h, ..., L_f^rho h of a plant of one input (empty for m >= 2)."""
        return tuple(self.output_lie_derivatives[0]) if self.m == 1 else ()

    @property
    def lg_lie_derivatives(self) -> tuple:
        """L_g h, ..., L_g L_f^(rho-1) h of a plant of one input (empty for m >= 2)."""
        return tuple(row[0] for row in self.input_lie_derivatives[0]) if self.m == 1 else ()

    @property
    def decoupling_term(self) -> sp.Expr | None:
        """L_g L_f^(rho-1) h, the 1 x 1 decoupling matrix of a plant of one input (None for m >= 2)."""
        if self.m != 1 or self.decoupling_matrix is None:
            return None
        return self.decoupling_matrix[0, 0]

    @property
    def decoupling_at_x0(self) -> float | None:
        """The decoupling term at x0, one input (None when it cannot be evaluated, and for m >= 2)."""
        if self.m != 1 or self.decoupling_matrix_at_x0 is None:
            return None
        return float(self.decoupling_matrix_at_x0[0, 0])

    @property
    def transformation(self) -> tuple | None:
        """z = T(x) = [h, L_f h, ..., L_f^(n-1) h] when rho = n, one input (eqs. 23-25)."""
        if self.relative_degree != self.plant.n:
            return None
        return tuple(self.lie_derivatives[:self.plant.n])

    @property
    def alpha(self) -> sp.Expr | None:
        """alpha(x) = -L_f^rho h / L_g L_f^(rho-1) h of u = alpha(x) + beta(x) v, eq. (5), one input."""
        rho, term = self.relative_degree, self.decoupling_term
        if rho is None or term is None:
            return None
        return sp.Mul(-1, self.lie_derivatives[rho]) / term

    @property
    def beta(self) -> sp.Expr | None:
        """beta(x) = 1 / L_g L_f^(rho-1) h of eq. (5), one input."""
        term = self.decoupling_term
        if self.relative_degree is None or term is None:
            return None
        return 1 / term

    # -- verdicts -----------------------------------------------------------------------------

    @property
    def vector_relative_degree(self) -> tuple | None:
        """(rho_1 .. rho_m) when they are the vector relative degree at generic states, i.e. A(x)
        is not singular at every state; None otherwise (``(rho,)`` or None for one input)."""
        if self.relative_degrees is None or (self.decoupling_rank is not None and self.decoupling_rank < self.m):
            return None
        return self.relative_degrees

    @property
    def relative_degree_defined(self) -> bool:
        """The relative degree exists and A(x0) is nonsingular (one input: the decoupling term is
        nonzero at x0)."""
        return self.relative_degrees is not None and self.decoupling_failure is None

    @property
    def decoupling_failure(self) -> str | None:
        """Why the decoupling matrix A(x) makes the relative degree undefined at x0, or None."""
        if self.relative_degrees is None:
            return None
        m = self.m
        if self.decoupling_rank is not None and self.decoupling_rank < m:
            return (f"the relative degree is not defined: the decoupling matrix A(x) is singular at every "
                    f"state (generic rank {self.decoupling_rank} < m = {m}), so no static feedback "
                    "decouples the outputs")
        term = f"L_g L_f^{self.relative_degrees[0] - 1} h" if m == 1 else ""
        if self.decoupling_matrix_at_x0 is None:
            what = f"the decoupling term {term}" if m == 1 else "the decoupling matrix A(x)"
            return (f"the relative degree is not determined at the initial state: {what} cannot be "
                    "evaluated at x0 (it overflows or is undefined there)")
        values = np.asarray(self.decoupling_matrix_at_x0, dtype=float)
        if rank_at(values, np.zeros_like(values)) < m:  # entries below round-off are already 0
            if m == 1:
                return (f"the relative degree is not defined at the initial state: the decoupling term "
                        f"{term} = {self.decoupling_term} vanishes at x0")
            det = "" if self.decoupling_determinant is None else f" (det A = {self.decoupling_determinant})"
            return ("the relative degree is not defined at the initial state: the decoupling matrix A(x0) "
                    f"is singular{det}")
        return None

    @property
    def failure(self) -> str | None:
        """Why the plant cannot be controlled as asked (exit status 1), or None."""
        p = self.plant
        if self.controllable is False:
            matrix = (f"[g, ad_f g, ..., ad_f^{p.n - 1} g]" if p.m == 1 else
                      f"[g_1 .. g_{p.m}, ad_f g_1, ..., ad_f^{p.n - 1} g_{p.m}]")
            return f"the plant is not controllable: rank {matrix} = {self.controllability_rank} < n = {p.n}"
        if self.relative_degrees is None:
            if self.relative_degree_undetermined:
                return f"the relative degree is not determined: {self.relative_degree_undetermined}"
            if p.m == 1:
                return ("the relative degree is not defined: L_g L_f^k h vanishes identically for "
                        f"k = 0..{p.n - 1}, so the input never reaches the output")
            missing = [p.output_names[i] for i, lf in enumerate(self.output_lie_derivatives) if len(lf) > p.n]
            return (f"the relative degree is not defined: for output {', '.join(missing) or '?'} "
                    f"L_gj L_f^k h vanishes identically for every input j and k = 0..{p.n - 1}, so no input "
                    "reaches it")
        return self.decoupling_failure


def analyse(plant: SymbolicPlant, settings: PlantSettings) -> Analysis:
    """Analyse a square plant of m >= 1 inputs: relative degree, brackets, controllability,
    involutivity, zero dynamics.

    Parameters
    ----------
    plant : SymbolicPlant
    settings : PlantSettings
        The plant file's settings (``plant, settings = load_plant(...)``).

    Returns
    -------
    Analysis
    """
    sampler = Sampler(plant, settings.x0)
    n, m = plant.n, plant.m
    warnings: list[str] = []
    notes: list[str] = []
    undetermined: list[str] = []
    rhos, lies, input_lies = relative_degree(plant, sampler, undetermined)

    decoupling = dec_x0 = dec_det = dec_rank = None
    if rhos is not None:
        decoupling = decoupling_matrix(rhos, input_lies)
        dec_rank = numeric_rank(decoupling, sampler)
        dec_x0 = matrix_at(decoupling, plant, settings.x0)
        dec_det = _decoupling_determinant(decoupling, notes)
        for i, rho in enumerate(rhos):
            if rho > MAX_RELATIVE_DEGREE_STABLE:
                which = "" if m == 1 else f"output {plant.output_names[i]}: "
                warnings.append(f"{which}relative degree {rho} >= 5: with small lambda the DT-NMPC law drives "
                                "the truncated exponential sum_i Ty^i/i! e^(i) to zero, which is not Hurwitz for "
                                "degree >= 5, so the loop is unstable; expect divergence")
    defined_at_x0 = (rhos is not None and dec_x0 is not None
                     and rank_at(dec_x0, np.zeros_like(dec_x0)) == m)
    ctrl = controllability(plant, sampler, defined_at_x0 and sum(rhos or ()) == n, notes, warnings)

    sources: list[tuple[str, sp.Expr]] = []
    if dec_det is not None and dec_rank == m:
        sources.append((DECOUPLING_SOURCE, dec_det))
    if ctrl.determinant is not None and ctrl.rank == n:
        sources.append((CONTROLLABILITY_SOURCE, ctrl.determinant))
    singular = singular_conditions(sources, plant)

    zd = zero_dynamics(plant, settings, rhos, decoupling, dec_rank, dec_x0)
    isl = ctrl.input_state_linearizable
    if m == 1 and rhos is not None and rhos[0] < n:
        notes.append(f"the relative degree {rhos[0]} is below the order {n}: internal (zero) dynamics of "
                     f"order {n - rhos[0]} remain, which the controllers do not act on; "
                     "check that they are stable")
        if isl:
            notes.append("the plant is input-state linearisable, but not with this output: "
                         "z = [h, L_f h, ...] is not a full change of coordinates")
    elif m > 1 and rhos is not None and dec_rank == m and defined_at_x0:
        if zd.dimension:
            notes.append(f"the relative degrees sum to {sum(rhos)} < n = {n}: zero dynamics of dimension "
                         f"{zd.dimension} remain, which input-output linearising laws do not act on; they are "
                         f"{zd.note}")
            if zd.minimum_phase is False:
                warnings.append(f"the zero dynamics are unstable (non-minimum phase): "
                                f"{zd.note.split(': ', 1)[-1]}; a law that linearises the outputs (FLC, DT-NMPC) "
                                "makes them unstable")
            if isl:
                notes.append("the plant is input-state linearisable, but not with these outputs")
    if isl is False and ctrl.controllable:
        notes.append("the plant is controllable but not input-state linearisable")
    return Analysis(
        plant=plant, settings=settings, relative_degrees=rhos, output_lie_derivatives=tuple(tuple(lf) for lf in lies),
        input_lie_derivatives=tuple(tuple(tuple(row) for row in rows) for rows in input_lies),
        decoupling_matrix=decoupling, decoupling_matrix_at_x0=dec_x0, decoupling_determinant=dec_det,
        decoupling_rank=dec_rank, singular_set=tuple(singular), brackets=ctrl.brackets,
        controllability_rank=ctrl.rank, controllability_rank_symbolic=ctrl.rank_symbolic,
        controllability_determinant=ctrl.determinant, controllable=ctrl.controllable,
        involutive=ctrl.involutive, input_state_linearizable=isl,
        distribution_ranks=ctrl.distribution_ranks, distribution_constant_rank=ctrl.distribution_constant_rank,
        distribution_involutive=ctrl.distribution_involutive, zero_dynamics_dimension=zd.dimension,
        zeros=zd.zeros, minimum_phase=zd.minimum_phase, zero_dynamics_equilibrium=zd.equilibrium,
        zero_dynamics_note=zd.note, warnings=tuple(warnings), notes=tuple(notes),
        relative_degree_undetermined=undetermined[0] if undetermined else "")


def _decoupling_determinant(decoupling: sp.Matrix, notes: list) -> sp.Expr | None:
    """det A(x): the entry itself for one input (as derived, not refactored), else sympy's
    factored determinant within the symbolic budget (None, with a note, beyond it)."""
    if decoupling.shape == (1, 1):
        return decoupling[0, 0]
    if sp.count_ops(decoupling) > MAX_SYMBOLIC_OPS:
        notes.append(f"det A(x) was not computed: the decoupling matrix has more than {MAX_SYMBOLIC_OPS} "
                     "operations (the rank of A(x0) decides the relative degree at x0)")
        return None
    try:
        return run_bounded(symbolic_determinant, decoupling)
    except BudgetExceeded:
        notes.append("det A(x) was not computed: sympy needed more than the budget of "
                     f"{STEP_CPU_SECONDS:g} s of CPU time for it")
    except Exception:  # best effort, as the controllability determinant
        pass
    return None
