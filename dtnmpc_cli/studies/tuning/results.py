"""The records of a tuning search: one controller's result, a whole run's outcome, and the
metrics in the form ``simulate --json`` reports them."""

from __future__ import annotations

from dataclasses import dataclass

from ...controllers import has_virtual_input
from ...formatting import finite_or_none
from ...metrics import INPUT_METRIC_NAMES, OUTPUT_METRIC_NAMES
from ...settings import PlantSettings
from ...symbolic import SymbolicPlant
from .specs import Specs

__all__ = ["TuneResult", "TuneOutcome", "metric_dict", "channel_metric_dict"]


@dataclass(frozen=True)
class TuneResult:
    """The outcome for one controller.

    Attributes
    ----------
    controller : str
    feasible : bool
        A stable tuning meeting every spec was found.
    tuning : dict or None
        The chosen tuning (file keys), the least-IAE feasible one, else the nearest to feasible.
    metrics : dict or None
        Its nominal closed-loop metrics (what ``simulate`` reports).
    misses : list of dict
        For an infeasible result: spec, limit, value and by how much.
    evaluated : int
        Candidate loops simulated.
    pareto : list of dict
        ``{"tuning", "metrics"}`` sorted by settling time.
    current : dict
        The file's own tuning and its metrics.
    stability : dict
        Sampled-data verdict of the chosen tuning.
    robust : dict or None
        The 95th-percentile metrics over the drawn plants (robust mode).
    note : str
    verification : dict or None
        The chosen tuning re-run on the nominal plant with an accurate integrator:
        ``{"integrator", "dt", "metrics", "meets_specs", "misses", "checked"}`` (``metrics`` as
        :attr:`metrics`; ``checked``: how many candidates were verified before this one passed
        or the search gave up). Each :attr:`pareto` entry carries the same
        ``{"integrator", "metrics", "meets_specs"}`` as its ``"verification"``.
    validation : dict or None
        Robust mode: the chosen tuning on fresh draws of an independent seed stream:
        ``{"samples", "seed", "share_meeting_specs", "share_lower_95", "p95", "failed",
        "meets_specs", "misses"}`` (``share_lower_95``: the Clopper-Pearson 95 % lower bound;
        ``p95``: each metric's 95th percentile, as :attr:`robust`).
    """

    controller: str
    feasible: bool
    tuning: dict | None
    metrics: dict | None
    misses: list
    evaluated: int
    pareto: list
    current: dict
    stability: dict
    robust: dict | None = None
    note: str = ""
    verification: dict | None = None
    validation: dict | None = None


@dataclass(frozen=True, eq=False)
class TuneOutcome:
    """All controllers' results of one ``tune`` run."""

    plant: SymbolicPlant
    settings: PlantSettings
    specs: Specs
    results: tuple
    budget: int
    seed: int
    robust: dict | None = None
    #: What the user should know about the specs themselves (e.g. one that cannot bind).
    warnings: tuple = ()

    @property
    def all_feasible(self) -> bool:
        return all(r.feasible for r in self.results)


def channel_metric_dict(values: dict, plant: SymbolicPlant, controller: str) -> dict:
    """Per-channel values (key -> shape (m,)) keyed by output name, plus ``input_metrics`` by input name."""
    out: dict = {}
    for i, name in enumerate(plant.output_names):
        out[name] = metric_dict({k: float(values[k][i]) for k in OUTPUT_METRIC_NAMES}, controller)
    out["input_metrics"] = {name: {k: finite_or_none(float(values[k][j])) for k in INPUT_METRIC_NAMES}
                            for j, name in enumerate(plant.input_names)}
    return out


def metric_dict(values: dict, controller: str) -> dict:
    """One run's metrics as ``simulate --json`` reports them: None where not finite, and ``v_max_abs``
    only for a law with a virtual input v (the registry's :func:`~dtnmpc_cli.controllers.has_virtual_input`)."""
    d = {k: finite_or_none(v) for k, v in values.items()}
    if not has_virtual_input(controller):
        d.pop("v_max_abs", None)
    return d
