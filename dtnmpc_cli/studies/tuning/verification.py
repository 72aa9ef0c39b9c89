"""Whether a tuning holds on the plant: re-run with an accurate integrator, and on fresh draws.

The search measures every candidate on the file's integrator (backward Euler by
default, eq. 6) and, in robust mode, on N drawn plants; it then drives its answer
to the edge of the specs, where both the integration error and the particular N
draws decide which side of the edge it lands on. Two checks make the answer a
statement about the plant:

- **verification** (:func:`verify`): the candidate on the nominal plant with an
  accurate integrator (``rk45`` at the file's dt, or ``--verify-integrator``),
  the same lanes :meth:`~dtnmpc_cli.studies.tuning.study.TuningStudy.run_candidate`
  measures, i.e. what ``simulate --integrator rk45`` of the written file reports;
  a candidate that misses a spec there is not feasible (the search goes on to the
  next feasible candidate, at most :data:`MAX_VERIFIED` of them);
- **validation** (:func:`validate`, robust mode): the chosen candidate on M fresh
  plants drawn from a stream independent of the search's
  (:data:`~dtnmpc_cli.studies.draws.VALIDATION_STREAM`), with the share of plants
  meeting every spec, its Clopper-Pearson lower bound (:func:`clopper_pearson_lower`)
  and each metric's 95th percentile. A failed or unsettled run counts as worse
  than every other (:func:`percentile_counting_failures`): an aggregate never
  hides a failed run.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence

import numpy as np

from ...metrics import METRIC_NAMES
from ...setup import simulation_settings
from ..draws import VALIDATION_STREAM, VarySpec, draw_samples, parameter_matrix
from .results import channel_metric_dict, metric_dict
from .specs import SPEC_KEYS, spec_misses
from .study import TuningStudy

__all__ = ["VERIFY_INTEGRATOR", "MAX_VERIFIED", "DEFAULT_VALIDATE", "verify", "verify_many", "verify_pareto",
           "first_verified", "first_passing", "pareto_record",
           "validate", "clopper_pearson_lower", "percentile_counting_failures"]

#: The accurate integrator a chosen tuning is re-run with (``--verify-integrator``).
VERIFY_INTEGRATOR = "rk45"
#: Feasible candidates verified in turn (least IAE first) before the search gives up.
MAX_VERIFIED = 12
#: Fresh plants of the robust mode's validation (``--validate``).
DEFAULT_VALIDATE = 1000
#: The confidence of the validation's lower bound on the share of plants meeting every spec.
CONFIDENCE = 0.95

_RUN_FAILED = {"spec": "the run succeeds", "limit": 0, "value": 1, "by": 1}


def _lane_metrics(study: TuningStudy, metrics: dict, lane: int) -> dict:
    """One lane's metrics as ``simulate --json`` reports them (per channel for m > 1)."""
    if study.mimo:
        per = metrics["per_channel"]
        return channel_metric_dict({k: np.asarray(per[k], dtype=float)[lane] for k in METRIC_NAMES},
                                   study.plant, study.controller)
    return metric_dict({k: float(np.asarray(metrics[k], dtype=float)[lane]) for k in METRIC_NAMES},
                       study.controller)


def verify(study: TuningStudy, i: int, integrator: str = VERIFY_INTEGRATOR) -> dict:
    """Candidate i on the nominal plant with ``integrator`` at the file's dt.

    Returns
    -------
    dict
        ``{"integrator", "dt", "metrics", "meets_specs", "misses"}``: the metrics as
        ``simulate`` reports them; the specs judged on their worst-case columns (every
        channel for m > 1), and a failed run misses ``"the run succeeds"``.
    """
    simulation = simulation_settings(study.settings, integrator=integrator)
    metrics, complete = study.run_candidate(i, study.scenarios[:1], simulation)
    return _verdict(study, metrics, complete, 0, integrator)


def _verdict(study: TuningStudy, metrics: dict, complete: np.ndarray, lane: int, integrator: str) -> dict:
    """:func:`verify`'s record of one lane of a nominal-plant run."""
    worst = {k: _finite(np.asarray(metrics[k], dtype=float)[lane]) for k in SPEC_KEYS}
    misses = spec_misses(study.specs, worst) if complete[lane] else [dict(_RUN_FAILED)]
    return {"integrator": integrator, "dt": study.dt, "metrics": _lane_metrics(study, metrics, lane),
            "meets_specs": bool(complete[lane]) and not misses, "misses": misses}


def verify_many(study: TuningStudy, indices: Sequence[int], integrator: str = VERIFY_INTEGRATOR) -> list[dict]:
    """:func:`verify` of each candidate, run as the lanes of one batch
    (:meth:`~dtnmpc_cli.studies.tuning.study.TuningStudy.run_candidates`): a lane's metrics
    are its single run's, whatever runs beside it."""
    indices = list(indices)
    if not indices:
        return []
    simulation = simulation_settings(study.settings, integrator=integrator)
    metrics, complete = study.run_candidates(indices, study.scenarios[:1], simulation)
    return [_verdict(study, metrics, complete, lane, integrator) for lane in range(len(indices))]


def first_passing(order: Sequence[int], records: Sequence[dict]) -> tuple[int | None, dict | None, int]:
    """The first candidate of ``order`` whose verification ``records`` (the same order) meets the specs.

    Returns
    -------
    index : int or None
        None when none passes.
    verification : dict or None
        Its record (the first one's when none passes; None when ``order`` is empty).
    checked : int
        Position of the one returned, counting from 1 (``len(order)`` when none passes).
    """
    for k, (i, v) in enumerate(zip(order, records)):
        if v["meets_specs"]:
            return i, v, k + 1
    return None, (records[0] if records else None), len(order)


def first_verified(study: TuningStudy, order: Iterable[int], integrator: str = VERIFY_INTEGRATOR
                   ) -> tuple[int | None, dict | None, int]:
    """The first of the first :data:`MAX_VERIFIED` candidates of ``order`` (feasible ones, least IAE
    first) that passes :func:`verify`, all verified as one batch (:func:`verify_many`, :func:`first_passing`)."""
    order = list(itertools.islice(order, MAX_VERIFIED))
    return first_passing(order, verify_many(study, order, integrator))


def verify_pareto(study: TuningStudy, indices: Sequence[int], integrator: str = VERIFY_INTEGRATOR) -> list[dict]:
    """``{"integrator", "metrics", "meets_specs"}`` of each Pareto point, re-run as :func:`verify` does.

    The points run as the lanes of one batch (:meth:`~dtnmpc_cli.studies.tuning.study.TuningStudy.run_candidates`,
    a tuning per lane): a lane's metrics are its single run's, whatever runs beside it.
    """
    return [pareto_record(v) for v in verify_many(study, indices, integrator)]


def pareto_record(v: dict) -> dict:
    """The part of a verification a Pareto point carries: ``{"integrator", "metrics", "meets_specs"}``."""
    return {"integrator": v["integrator"], "metrics": v["metrics"], "meets_specs": v["meets_specs"]}


def validate(study: TuningStudy, i: int, varies: Sequence[VarySpec], samples: int, seed: int) -> dict:
    """Candidate i on ``samples`` fresh plants (the validation stream of ``seed``), the file's integrator.

    Returns
    -------
    dict
        ``{"samples", "seed", "share_meeting_specs", "share_lower_95", "p95", "failed",
        "meets_specs", "misses"}``: ``p95`` each metric's 95th percentile over the plants, a
        failed or unsettled run counting as worse than any (None where that makes it infinite);
        ``meets_specs`` when the p95 meets every spec.
    """
    draws = draw_samples(study.plant, varies, samples, seed, stream=VALIDATION_STREAM)
    P = parameter_matrix(study.plant, study.settings, draws, samples, varies)
    metrics, complete = study.run_candidate(i, P)
    good = np.asarray(complete, dtype=bool).copy()
    for key in SPEC_KEYS:
        limit = getattr(study.specs, key)
        if limit is not None:
            col = np.asarray(metrics[key], dtype=float)
            with np.errstate(invalid="ignore"):
                good &= np.isfinite(col) & (col <= limit)
    p95 = {}
    for key in METRIC_NAMES:
        col = np.where(complete, np.asarray(metrics[key], dtype=float), np.nan)
        p95[key] = _finite(percentile_counting_failures(col, 95.0))
    misses = spec_misses(study.specs, p95)
    k = int(np.sum(good))
    return {"samples": int(samples), "seed": int(seed), "share_meeting_specs": k / samples,
            "share_lower_95": clopper_pearson_lower(k, samples, CONFIDENCE),
            "p95": metric_dict(p95, study.controller), "failed": int(np.sum(~np.asarray(complete, dtype=bool))),
            "meets_specs": not misses, "misses": misses}


def clopper_pearson_lower(k: int, n: int, confidence: float = CONFIDENCE) -> float:
    """The one-sided Clopper-Pearson lower confidence bound on a share from k successes in n trials.

    The largest p with P(X >= k | n, p) <= 1 - confidence, i.e. the ``1 - confidence``
    quantile of Beta(k, n - k + 1); 0 when k = 0.
    """
    from scipy.stats import beta  # lazy: scipy.stats is slow to import, and only robust tuning needs it
    if k <= 0:
        return 0.0
    return float(beta.ppf(1.0 - confidence, k, n - k + 1))


def percentile_counting_failures(values: np.ndarray, q: float) -> float:
    """The q-th percentile (linear interpolation) with NaN (a failed or unsettled run) ranked above
    every number: infinite when the percentile's position reaches a NaN.

    Parameters
    ----------
    values : numpy.ndarray, shape (N,)
    q : float
        In [0, 100].
    """
    col = np.sort(np.where(np.isnan(values), np.inf, np.asarray(values, dtype=float)))
    if not col.size:
        return math.nan
    pos = q / 100.0 * (col.size - 1)
    lo, hi = int(math.floor(pos)), int(math.ceil(pos))
    if not (math.isfinite(col[lo]) and math.isfinite(col[hi])):
        return math.inf
    return float(col[lo] + (col[hi] - col[lo]) * (pos - lo))


def _finite(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None
