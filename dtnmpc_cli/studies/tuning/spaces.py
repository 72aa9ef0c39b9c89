"""The search spaces of the tuning search: unit cube -> candidate tunings, one space per law.

A candidate (:class:`Candidate`) is what the plant file would say (its keys) and
the values of the parametric law's tuning arguments (one lane of the batch
simulator). Each law has one space for a plant of m >= 1 outputs; one output is
the 1-channel case, whose file keys are numbers where several outputs take lists.
Only effective knobs are searched, values rounded to 4 significant digits so that
the written file reproduces the candidate:

- DT-NMPC (:class:`DtnmpcSpace`), ``paper`` weighting: tau_i (= ``Ty``, log scale)
  per output and lambda; kh and Rbar stay the file's (k_h cancels from law (20) for
  one input: T_hat and R both carry it). lambda is searched as the ratio of lambda
  to the geometric mean over the outputs of T_hat_i[rho_i, rho_i] |A_i(x0)|^2 /
  (k_h R_bar_i) (A_i(x0) row i of the decoupling matrix), log10 in
  :data:`RATIO_RANGE`, which makes the range independent of the plant's units.
  One output also searches ``integral`` (the horizon h = kh dt, integer kh, log
  scale, and the ratio) and ``derivative`` (tau, the ratio and alpha in
  q_1 = alpha tau^2, q_2.. = 0); several outputs search ``paper`` only.
- FLC (:class:`FlcSpace`): the settling time of Bessel poles per output (log scale).

The search box stays inside the ranges the plant file validates, so a written
file checks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ...controllers import file_tuning
from ...controllers.dtnmpc import per_channel
from ...controllers.flc import bessel_poles, gains_from_poles
from ...controllers.weighting import weighting_matrix
from ...errors import SpecError, parameter
from ...spec import DtnmpcTuning
from ...symbolic import SymbolicPlant

__all__ = ["Candidate", "SearchSpace", "DtnmpcSpace", "FlcSpace", "dtnmpc_candidate", "flc_candidate",
           "paper_only", "file_value", "RATIO_RANGE", "ALPHA_RANGE"]

#: log10 range of lambda R / (T_hat[rho, rho] A(x0)^2) (for m outputs, the geometric mean's ratio).
RATIO_RANGE = (-5.0, 3.0)
#: Range of alpha in q_1 = alpha tau^2 (derivative weighting).
ALPHA_RANGE = (0.0, 4.0)


def _sig(x: float, digits: int = 4) -> float:
    """x rounded to ``digits`` significant digits (the value written to the file)."""
    return float(f"{x:.{digits}g}")


def _log_map(x: float, lo: float, hi: float) -> float:
    return float(math.exp(math.log(lo) + float(x) * (math.log(hi) - math.log(lo))))


def _spec_limit(field_name: str) -> float:
    """The upper bound (``le``) the plant file's ``[controllers.dtnmpc]`` validation puts on a key."""
    for meta in DtnmpcTuning.model_fields[field_name].metadata:
        if getattr(meta, "le", None) is not None:
            return float(meta.le)
    return math.inf  # pragma: no cover - the spec states every bound searched here


def _frozen(v):
    """A tuning value as a hashable one (lists, also nested, as tuples)."""
    return tuple(_frozen(e) for e in v) if isinstance(v, (list, tuple)) else v


def _channels(value) -> list:
    """A per-channel value (one number, or a list of one per channel) as a list."""
    return list(value) if isinstance(value, (list, tuple)) else [value]


def file_value(values: Sequence, m: int):
    """Per-output values as the plant file spells them: one number for m = 1, else a list of m."""
    return values[0] if m == 1 else list(values)


def paper_only(plant: SymbolicPlant, weighting: str, *, from_file: bool = False) -> None:
    """Refuse a weighting other than ``paper`` for a plant of m > 1 inputs (what the search supports).

    Raises
    ------
    SpecError
        Naming the file and ``controllers.dtnmpc.weighting`` when the weighting is the file's own.
    """
    if plant.m > 1 and weighting != "paper":
        raise SpecError(f"tuning a plant of {plant.m} inputs searches the 'paper' weighting only, not "
                        f"{weighting!r}; set weighting = \"paper\" in [controllers.dtnmpc] or pass "
                        f"{parameter('weighting')} paper", file=plant.file if from_file else None,
                        key="controllers.dtnmpc.weighting" if from_file else None)


@dataclass(frozen=True)
class Candidate:
    """One tuning: what the file would say, and the lane values of the parametric law.

    Attributes
    ----------
    controller : str
        The registered controller's name.
    tuning : dict
        The keys of its ``[controllers.NAME]`` table.
    values : tuple of float
        The parametric law's tuning arguments
        (:meth:`~dtnmpc_cli.controllers.law.CompiledLaw.with_tuning_values`).
    """

    controller: str
    tuning: dict
    values: tuple

    @property
    def key(self) -> tuple:
        """The tuning as a hashable key (to cache per-candidate verdicts)."""
        return tuple(sorted((k, _frozen(v)) for k, v in self.tuning.items()))


class SearchSpace:
    """Unit cube of ``dim`` dimensions -> candidates of one law (and one DT-NMPC weighting)."""

    #: The dimension of the unit cube.
    dim: int = 1

    def candidate(self, x: np.ndarray) -> Candidate:  # pragma: no cover - interface
        """The candidate at point ``x`` of the unit cube, shape (dim,)."""
        raise NotImplementedError


def dtnmpc_candidate(tau, lam: float, kh: int, rbar, weighting: str, q_list, rho, dt: float) -> Candidate:
    """A DT-NMPC candidate: the file's keys and the lane values.

    Parameters
    ----------
    tau : float or sequence of float
        ``Ty``: one number for one output, else one per output.
    lam : float
    kh : int
    rbar : float or sequence of float
        ``Rbar`` as the file gives it (one number for every input, or one per input).
    weighting : str
    q_list : list of float or None
        ``derivative_weights`` (one output).
    rho : int or sequence of int
        The relative degree(s), one per output.
    dt : float

    Returns
    -------
    Candidate
        Values: the rows T_hat_i[rho_i, 0..rho_i] of every output, then
        lambda R_i = lambda k_h R_bar_i of every input (law (20), as ``design_dtnmpc``
        computes them).
    """
    rhos = _channels(rho)
    taus = _channels(tau)
    rbars = [float(r) for r in rbar] if isinstance(rbar, (list, tuple)) else [float(rbar)] * len(rhos)
    rows: list[float] = []
    for tau_i, rho_i in zip(taus, rhos):
        rows.extend(float(v) for v in weighting_matrix(weighting, tau_i, rho_i, kh, dt, q_list)[rho_i])
    tuning = {"Ty": list(tau) if isinstance(tau, (list, tuple)) else tau, "lambda": lam, "kh": kh,
              "Rbar": list(rbar) if isinstance(rbar, (list, tuple)) else rbar, "weighting": weighting}
    if q_list is not None:
        tuning["derivative_weights"] = list(q_list)
    return Candidate("dtnmpc", tuning, (*rows, *(float(lam * kh * r) for r in rbars)))


def flc_candidate(settling, rho) -> Candidate:
    """An FLC candidate with Bessel poles of the given settling time(s).

    Parameters
    ----------
    settling : float or sequence of float
        ``bessel_settling_time``: one number for one output, else one per output.
    rho : int or sequence of int
        The relative degree(s).

    Returns
    -------
    Candidate
        Values: output i's gains k_i0 .. k_i(rho_i - 1), in output order.
    """
    gains = [float(g) for ts, rho_i in zip(_channels(settling), _channels(rho))
             for g in gains_from_poles(bessel_poles(rho_i, ts))]
    value = list(settling) if isinstance(settling, (list, tuple)) else settling
    return Candidate("flc", {"bessel_settling_time": value}, tuple(gains))


class DtnmpcSpace(SearchSpace):
    """DT-NMPC: tau_1 .. tau_m (or kh) in x[0 .. m-1], the lambda ratio in x[m], alpha in x[m + 1].

    Parameters
    ----------
    plant : SymbolicPlant
    analysis : Analysis
    weighting : {"paper", "integral", "derivative"}
        ``paper`` only for m > 1 outputs.
    dt : float

    Raises
    ------
    SpecError
        For a weighting other than ``paper`` on a plant of several inputs.
    """

    def __init__(self, plant: SymbolicPlant, analysis, weighting: str, dt: float):
        paper_only(plant, weighting)
        tun = file_tuning(analysis.settings, "dtnmpc")
        self.m, self.dt, self.weighting = plant.m, dt, weighting
        self.rhos = tuple(analysis.relative_degrees)
        self.kh = int(tun.kh)
        self.rbar_file = list(tun.Rbar) if isinstance(tun.Rbar, (list, tuple)) else tun.Rbar
        self.rbars = per_channel(tun.Rbar, plant.m, "controllers.dtnmpc.Rbar", plant)
        self.ty_file = per_channel(tun.Ty, plant.m, "controllers.dtnmpc.Ty", plant)
        # |A_i(x0)|^2 per output (1 where it vanishes or is not finite: the ratio then has the plant's units)
        A0 = np.asarray(analysis.decoupling_matrix_at_x0, dtype=float)
        rows = np.linalg.norm(A0, axis=1) ** 2 if A0.shape == (plant.m, plant.m) else np.ones(plant.m)
        self.row2 = np.where(np.isfinite(rows) & (rows > 0), rows, 1.0)
        t_final = float(analysis.settings.simulation.t_final)
        ty_max, kh_max = _spec_limit("Ty"), int(_spec_limit("kh"))
        self.tau_range = (min(3 * dt, ty_max / 2), min(ty_max, max(4 * dt, t_final / 3)))
        self.kh_range = (min(3, kh_max), min(kh_max, max(4, int(t_final / (3 * dt)))))
        self.dim = plant.m + (2 if weighting == "derivative" else 1)

    def candidate(self, x) -> Candidate:
        """The candidate at unit point ``x``, shape (dim,)."""
        m, dt = self.m, self.dt
        q_list = None
        if self.weighting == "integral":  # one output (paper_only)
            kh = int(round(_log_map(x[0], *self.kh_range)))
            taus = list(self.ty_file)
        else:
            kh = self.kh
            taus = [_sig(_log_map(x[i], *self.tau_range)) for i in range(m)]
            if self.weighting == "derivative":  # one output (paper_only)
                alpha = ALPHA_RANGE[0] + x[m + 1] * (ALPHA_RANGE[1] - ALPHA_RANGE[0])
                q_list = [_sig(alpha * taus[0] ** 2)] + [0.0] * (self.rhos[0] - 1)
        d = [weighting_matrix(self.weighting, tau, rho, kh, dt, q_list)[rho, rho]
             for tau, rho in zip(taus, self.rhos)]
        scales = [di * a2 / (kh * rb) for di, a2, rb in zip(d, self.row2, self.rbars)]
        scale = scales[0] if m == 1 else math.exp(float(np.mean([math.log(s) for s in scales])))
        ratio = 10.0 ** (RATIO_RANGE[0] + x[m] * (RATIO_RANGE[1] - RATIO_RANGE[0]))
        lam = min(_sig(ratio * scale), _spec_limit("lambda_"))
        return dtnmpc_candidate(file_value(taus, m), lam, kh, self.rbar_file, self.weighting, q_list,
                                file_value(self.rhos, m), dt)


class FlcSpace(SearchSpace):
    """FLC: one Bessel settling time per output (log scale), x[0 .. m-1].

    Parameters
    ----------
    plant : SymbolicPlant
    analysis : Analysis
    dt : float
    """

    def __init__(self, plant: SymbolicPlant, analysis, dt: float):
        self.m = plant.m
        self.rhos = tuple(analysis.relative_degrees)
        self.dim = plant.m
        t_final = float(analysis.settings.simulation.t_final)
        self.range = (10 * dt, max(11 * dt, t_final / 2))

    def candidate(self, x) -> Candidate:
        """The candidate at unit point ``x``, shape (dim,)."""
        settling = [_sig(_log_map(x[i], *self.range)) for i in range(self.m)]
        return flc_candidate(file_value(settling, self.m), file_value(self.rhos, self.m))
