"""The specs a tuning must meet, and how a run's metrics are judged against them.

Upper bounds on settling time, overshoot and max |u| (:class:`Specs`; a spec
left out is not constrained). For a plant of m > 1 outputs the specs apply to
every channel: they read worst-case columns (:func:`worst_case`: the largest
settling time and overshoot over the outputs, the largest max |u| over the
inputs, IAE / ISE / effort summed over the channels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...errors import SpecError, parameter
from ...metrics import METRIC_NAMES, OUTPUT_METRIC_NAMES
from ...settings import PlantSettings
from ...symbolic import SymbolicPlant

__all__ = ["SPEC_KEYS", "Specs", "spec_misses", "spec_warnings", "worst_case", "worst_case_metrics",
           "worst_channel"]

#: The metrics a spec may bound: settling time, overshoot and max |u|.
SPEC_KEYS = ("settling_time_s", "overshoot_pct", "u_max_abs")


@dataclass(frozen=True)
class Specs:
    """Upper bounds on settling time (s), overshoot (%) and max |u|; None = not constrained."""

    settling_time_s: float | None = None
    overshoot_pct: float | None = None
    u_max_abs: float | None = None

    def __post_init__(self):
        for key in SPEC_KEYS:
            v = getattr(self, key)
            if v is not None and (not math.isfinite(v) or v < 0):
                raise SpecError(f"{parameter(key)} must be a finite number >= 0, got {v}")

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in SPEC_KEYS if getattr(self, k) is not None}

    def violations(self, metrics: dict, dt: float) -> np.ndarray:
        """Relative amount by which each spec is missed, shape (N, 3); 0 when met, inf when undefined.

        Normalised by the limit (at least dt for settling, 1 % for overshoot).
        """
        N = len(metrics["iae"])
        out = np.zeros((N, 3))
        floors = {"settling_time_s": dt, "overshoot_pct": 1.0, "u_max_abs": 1e-9}
        for j, key in enumerate(SPEC_KEYS):
            lim = getattr(self, key)
            if lim is None:
                continue
            m = np.asarray(metrics[key], dtype=float)
            with np.errstate(invalid="ignore"):
                v = np.maximum(0.0, (m - lim) / max(lim, floors[key]))
            out[:, j] = np.where(np.isfinite(m), v, np.inf)
        return out


def spec_misses(specs: Specs, metrics: dict) -> list:
    """The specs a run misses: ``{"spec", "limit", "value", "by"}`` each (value None when undefined).

    Parameters
    ----------
    specs : Specs
    metrics : dict
        One number (or None) per metric, as :func:`worst_case_metrics` gives them.
    """
    out: list[dict] = []
    for key in SPEC_KEYS:
        lim = getattr(specs, key)
        if lim is None:
            continue
        v = metrics.get(key)
        if v is None or not math.isfinite(v):
            out.append({"spec": key, "limit": lim, "value": None, "by": None})
        elif v > lim:
            out.append({"spec": key, "limit": lim, "value": v, "by": v - lim})
    return out


def spec_warnings(plant: SymbolicPlant, settings: PlantSettings, specs: Specs) -> list[str]:
    """Specs that cannot bind: a max |u| at or above what the input limits already allow."""
    if specs.u_max_abs is None:
        return []
    limits = list(zip(settings.u_lower, settings.u_upper))
    reach = [max(abs(lo), abs(hi)) for lo, hi in limits if lo is not None and hi is not None]
    if len(reach) < len(limits) or max(reach) > specs.u_max_abs:  # an input without both limits: no bound
        return []
    names = ", ".join(f"{name} [{lo:g}, {hi:g}]" for name, lo, hi in
                      zip(plant.input_names, settings.u_lower, settings.u_upper))
    return [f"the max |u| spec {specs.u_max_abs:g} constrains nothing: the input limits ({names}) "
            f"already keep every |u| <= {max(reach):g}, so every candidate meets it; give a value below "
            f"{max(reach):g}, or leave it out"]


def worst_case(per_channel: dict) -> dict:
    """Per-channel metrics (arrays of shape (N, m)) reduced to the columns the specs judge, shape (N,).

    The largest settling time, overshoot, rise time and steady-state error over the outputs
    and the largest max |u|, max |du| and saturated share over the inputs (max |v| over the
    outputs); IAE, ISE and effort summed over the channels. NaN in any channel stays NaN.
    """
    out: dict[str, np.ndarray] = {}
    for key in METRIC_NAMES:
        col = np.asarray(per_channel[key], dtype=float)
        if key == "steady_state_error":
            col = np.abs(col)
        out[key] = np.sum(col, axis=-1) if key in ("iae", "ise", "effort") else np.max(col, axis=-1)
    return out


def worst_case_metrics(metrics: dict | None) -> dict | None:
    """A reported metrics dict as one number per metric: itself for one output; for the
    per-channel form of several outputs, :func:`worst_case` of its values (None if any is None)."""
    if metrics is None or "input_metrics" not in metrics:
        return metrics
    outs = [v for k, v in metrics.items() if k != "input_metrics"]
    ins = list(metrics["input_metrics"].values())
    out: dict[str, float | None] = {}
    for key in METRIC_NAMES:
        vals = [c.get(key) for c in (outs if key in OUTPUT_METRIC_NAMES else ins) if key in c]
        if not vals:
            continue
        if any(v is None for v in vals):
            out[key] = None
        elif key == "steady_state_error":
            out[key] = max(abs(v) for v in vals)
        else:
            out[key] = sum(vals) if key in ("iae", "ise", "effort") else max(vals)
    return out


def worst_channel(metrics: dict, spec: str) -> str | None:
    """The name of the channel with the worst value of ``spec`` in a per-channel metrics dict."""
    chans = metrics["input_metrics"] if spec == "u_max_abs" else {k: v for k, v in metrics.items()
                                                                  if k != "input_metrics"}
    vals = [(math.inf if v.get(spec) is None else v[spec], name) for name, v in chans.items()]
    return max(vals)[1] if vals else None
