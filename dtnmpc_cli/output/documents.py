"""Every ``--json`` document of dtnmpc, and :func:`dumps`, the one JSON writer. Nothing here prints.

The shapes are the contract's: ``check``, ``simulate``, ``montecarlo``,
``basin``, ``tune`` and ``reproduce`` (``--json``, and the JSON files written
into ``--out``). A builder returns plain dicts and lists; :func:`dumps` turns
one into text, cleaning every float on the way (:mod:`.format`), so no document
carries representation noise and none carries NaN or inf (they are null).
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ..controllers import has_virtual_input
from ..metrics import INPUT_METRIC_NAMES, METRIC_NAMES, OUTPUT_METRIC_NAMES

if TYPE_CHECKING:  # annotations only
    from ..pipeline import CheckResult

from ..formatting import clean_complex_list, clean_metrics, clean_number, clean_vector, dumps, finite_or_none

__all__ = ["dumps", "check_json", "simulate_json", "montecarlo_json", "basin_json", "tune_json",
           "tune_result_json", "reproduce_json", "u0_value", "mimo_check_json", "mimo_verdict", "siso_verdict", "check_verdict",
           "channel_metrics_json", "input_metrics_json", "bracket_label"]


def _clean_tree(value, key: str = ""):
    """Law details for JSON: nested lists of numbers cleaned as vectors, u_d snapped at 1e-12."""
    if isinstance(value, dict):
        return {k: _clean_tree(v, str(k)) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        if value and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            return clean_vector(value)
        return [_clean_tree(v, key) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, (int, float)) or hasattr(value, "__float__"):
        if isinstance(value, int):
            return value
        return clean_number(value, 1.0 if key == "u_d" else None)
    return value


def _stability_json(st) -> dict:
    return {"controller": st.controller,
            "equilibrium": None if st.equilibrium is None else clean_vector(st.equilibrium),
            "eigenvalues": None if st.eigenvalues is None else clean_complex_list(st.eigenvalues),
            "stable": st.stable, "note": st.note, "sampled": _sampled_json(st.sampled)}


def _sampled_json(s) -> dict | None:
    """The sampled loop's one-step map: eigenvalues as [re, im] pairs, stable true/false/null."""
    if s is None:
        return None
    return {"eigenvalues": None if s.eigenvalues is None else clean_complex_list(s.eigenvalues),
            "stable": s.stable, "spectral_radius": clean_number(s.spectral_radius), "dt": s.dt,
            "integrator": s.integrator, "augmented": s.augmented, "note": s.note}


def _law_json(law) -> dict:
    d = law.design.as_dict()
    return _clean_tree(json.loads(json.dumps(d, default=float)))


def check_json(result) -> dict:
    """The ``check --json`` document."""
    if result.plant.is_mimo:
        return mimo_check_json(result)
    a = result.analysis
    p = result.plant
    return {
        "plant": p.name,
        "file": p.file,
        "states": list(p.state_names),
        "input": p.input_name,
        "output": p.output_name,
        "relative_degree": a.relative_degree,
        "controllable": a.controllable,
        "involutive": a.involutive,
        "input_state_linearizable": a.input_state_linearizable,
        "lie_derivatives": [str(e) for e in a.lie_derivatives],
        "decoupling": None if a.decoupling_term is None else str(a.decoupling_term),
        "decoupling_at_x0": clean_number(a.decoupling_at_x0),
        "singular_set": list(a.singular_set),
        "brackets": [[str(e) for e in b] for b in a.brackets],
        "controllability_rank": a.controllability_rank,
        "controllability_rank_symbolic": a.controllability_rank_symbolic,
        "controllability_determinant": (None if a.controllability_determinant is None
                                        else str(a.controllability_determinant)),
        "transformation": None if a.transformation is None else [str(e) for e in a.transformation],
        "alpha": None if a.alpha is None else str(a.alpha),
        "beta": None if a.beta is None else str(a.beta),
        # rho < n only: a plant with rho = n has no zero dynamics, and its document stays as it was
        **({"zero_dynamics": _zero_dynamics_json(a)} if a.zero_dynamics_dimension else {}),
        "controllers": {name: _law_json(law) for name, law in result.laws.items()},
        "stability": [_stability_json(s) for s in result.stability],
        "status": "ok" if result.failure is None else "failed",
        "failure": result.failure,
        **_verdict_json(*siso_verdict(result)),
        "notes": list(a.notes) + list(result.notes),
        "warnings": list(result.warnings),
    }


def check_verdict(result) -> tuple[str, str]:
    """(level, text) of a check, for any number of inputs: :func:`mimo_verdict` or :func:`siso_verdict`."""
    return mimo_verdict(result) if result.plant.is_mimo else siso_verdict(result)


def siso_verdict(result) -> tuple[str, str]:
    """(level, text) of a check of one input, the table's verdict: ``failed`` with the reason,
    else :func:`~dtnmpc_cli.stability.stability_verdict`'s level (``ok``, ``unstable``,
    ``undecided``, ``not_computed``, ``singular``, ``saturated``)."""
    from ..stability import stability_verdict  # start-up time: dumps (plants --json) needs no numeric stack
    if result.failure is not None:
        return "failed", result.failure
    return stability_verdict(result.stability)


def _verdict_json(level: str, text: str) -> dict:
    """``verdict`` (the table's sentence) and ``verdict_level`` (one word a script can test: ``ok``
    only when the laws can be designed and every loop is stable at the reference as sampled)."""
    return {"verdict": text, "verdict_level": level}


def _metrics_json(run) -> dict:
    if run.trajectory.m > 1:  # several outputs: keyed by output name (the contract's MIMO form)
        return channel_metrics_json(run)
    d = run.metrics.as_dict(include_v=has_virtual_input(run.controller))
    return clean_metrics(d, run.trajectory.channel(0))


def channel_metrics_json(run) -> dict:
    """Each output's metrics of a run of several outputs, keyed by output name (output metrics only)."""
    traj = run.trajectory
    out = {}
    for i, (name, m) in enumerate(run.metrics.outputs.items()):
        d = {k: v for k, v in m.as_dict(include_v=has_virtual_input(run.controller)).items() if k in OUTPUT_METRIC_NAMES}
        out[name] = clean_metrics(d, traj.channel(i))
    return out


def input_metrics_json(run) -> dict:
    """Each input's metrics of a run of several inputs, keyed by input name."""
    return {name: {k: clean_number(v, vals.get("u_max_abs") if k == "du_max_abs" else None)
                   for k, v in vals.items()} for name, vals in run.metrics.inputs.items()}


def u0_value(run):
    """The run's first input u(0), round-off relative to max |u| set to 0; None for an empty run.

    For several inputs, a list with one entry per input.
    """
    u = run.trajectory.u
    if not len(u):
        return None
    if run.trajectory.m > 1:
        return [clean_number(v, run.metrics.inputs[k]["u_max_abs"]) for v, k in zip(u[0], run.metrics.inputs)]
    return clean_number(u[0, 0], run.metrics.u_max_abs)


def simulate_json(result) -> dict:
    """The ``simulate --json`` document."""
    out = []
    for run in result.runs:
        item = {"controller": run.controller, "status": run.status}
        if run.status != "ok":
            item["message"] = run.message
        item["metrics"] = _metrics_json(run)
        if run.trajectory.m > 1:
            item["input_metrics"] = input_metrics_json(run)
        item["u0"] = u0_value(run)
        item["integrator"] = run.trajectory.integrator
        item["dt"] = run.trajectory.dt
        item["t_final"] = run.trajectory.t_final
        item["stability"] = _stability_json(run.stability)
        out.append(item)
    return {"plant": result.plant.name, "results": out, "warnings": list(result.warnings)}


def montecarlo_json(result) -> dict:
    """The ``montecarlo --json`` document (the contract's shape, plus a few keys).

    Percentiles are over the runs that did not fail and define the metric; each
    carries its ``n``.
    """
    res = []
    plant = result.plant
    for st in result.results:
        item = {"controller": st.controller, "shares": st.shares(), "failures": st.failures()}
        with_v = has_virtual_input(st.controller)
        if plant.m == 1:
            item["metrics"] = {k: st.percentiles(k) for k in METRIC_NAMES if not (k == "v_max_abs" and not with_v)}
        else:  # several outputs: keyed by output and by input name, as simulate --json keys one run
            item["metrics"] = {name: {k: st.percentiles(k, i) for k in OUTPUT_METRIC_NAMES
                                      if not (k == "v_max_abs" and not with_v)}
                               for i, name in enumerate(plant.output_names)}
            item["input_metrics"] = {name: {k: st.percentiles(k, j) for k in INPUT_METRIC_NAMES}
                                     for j, name in enumerate(plant.input_names)}
        res.append(item)
    return {"plant": result.plant.name, "samples": result.samples, "seed": result.seed,
            "vary": {v.name: v.text for v in result.varies}, "backend": result.backend, "results": res}


def basin_json(result) -> dict:
    """The ``basin --json`` document (the contract's shape, plus a few keys)."""
    res = []
    for r in result.results:
        ts = np.where(r.settled, r.settling_time, np.nan)
        res.append({
            "controller": r.controller,
            "shares": r.shares(),
            "counts": r.counts(),
            "failures": r.failures(),
            "settling_time_percentiles": r.settling_percentiles(),
            "status": r.status_words().tolist(),
            "settling_time_s": np.vectorize(finite_or_none, otypes=[object])(ts).tolist(),
        })
    p = result.plant
    return {"plant": p.name,
            "axes": [{"state": a.state, "unit": p.unit(a.state), "values": [float(v) for v in a.values]}
                     for a in result.axes],
            "x0": [float(v) for v in result.x0],
            "equilibrium": None if result.equilibrium is None else [float(v) for v in result.equilibrium],
            "t_final": result.t_final, "cells": result.cells, "backend": result.backend,
            "results": res, "warnings": list(result.warnings)}


class _StepScale(NamedTuple):
    """What :func:`~dtnmpc_cli.formatting.clean_metrics` reads of a channel (a tune document has no
    trajectory): y(0) and r(t_final), each a 1-tuple, and the dt grid (None: no grid)."""

    y: tuple
    r: tuple
    dt: float | None


def _tune_scales(outcome) -> dict:
    """Each output's :class:`_StepScale` of a tune run (output name -> scale): y0 = h_i(x0) on the simulated
    plant, r_i(t_final) with the nominal parameters and the run's dt, as ``simulate`` reads them off its
    trajectory."""
    plant, settings = outcome.plant, outcome.settings
    dt, t_final = float(settings.simulation.dt), float(settings.simulation.t_final)
    subs = dict(zip(plant.states, (float(v) for v in settings.x0)))
    subs.update(zip(plant.parameters, (float(v) for v in settings.plant_parameter_values)))
    try:
        refs = settings.nominal_references(plant, t_final)
    except (TypeError, ValueError):
        refs = [float("nan")] * plant.m
    out = {}
    for name, h, r in zip(plant.output_names, plant.outputs, refs):
        try:
            y0 = float(h.subs(subs))
        except (TypeError, ValueError):
            y0 = float("nan")
        out[name] = _StepScale((y0,), (r,), dt)
    return out


def _largest_step(scales: dict) -> _StepScale | None:
    """The scale of the output with the largest step (the worst-case columns' error scale)."""
    def step(s):
        v = abs(s.r[0] - s.y[0])
        return v if v == v else -1.0  # NaN last
    return max(scales.values(), key=step, default=None)


def _clean_tune_metrics(metrics, scales: dict | None, dt: float | None = None, grid: bool = True):
    """One tune metrics dict cleaned as ``simulate --json`` cleans a run's: times on the dt grid, the
    steady-state error round-off relative to the step, the overshoot relative to 100 %, max |u - u_d| relative
    to max |u|. Per-channel form (several outputs) by channel; a worst-case dict at the largest step.

    Parameters
    ----------
    metrics : dict or None
    scales : dict or None
        :func:`_tune_scales` (None: no step known, the other rules still apply).
    dt : float, optional
        The grid of these metrics when it is not the run's (an accurate re-run's).
    grid : bool
        False for percentiles over drawn plants, which lie off the grid.
    """
    if not isinstance(metrics, dict):
        return metrics
    scales = scales or {}

    def scale(s):
        s = s or _StepScale((), (), None)
        return s._replace(dt=(dt if dt is not None else s.dt) if grid else None)

    if "input_metrics" in metrics:  # several outputs: keyed by output name, and input_metrics by input name
        out = {}
        for name, vals in metrics.items():
            if name == "input_metrics":
                out[name] = {u: {k: clean_number(v, d.get("u_max_abs") if k == "du_max_abs" else None)
                                 for k, v in d.items()} for u, d in vals.items()}
            else:
                out[name] = clean_metrics(vals, scale(scales.get(name)))
        return out
    return clean_metrics(metrics, scale(_largest_step(scales)))


def _with(d, key: str, value):
    """A copy of dict ``d`` with ``key`` replaced (``d`` itself when it is not a dict or has no ``key``)."""
    if not isinstance(d, dict) or key not in d:
        return d
    return {**d, key: value}


def tune_result_json(r, outcome=None) -> dict:
    """One controller's part of the ``tune --json`` document (a :class:`~dtnmpc_cli.studies.tuning.TuneResult`).

    Every metrics dict in it (the chosen and current tuning's, the Pareto points', the percentiles, the
    verification's and the validation's) is cleaned as ``simulate --json`` cleans a run's; ``outcome`` (the
    :class:`~dtnmpc_cli.studies.tuning.TuneOutcome`) gives the step and the dt grid they are cleaned against.
    """
    scales = None if outcome is None else _tune_scales(outcome)
    ver = r.verification
    ver_dt = ver.get("dt") if isinstance(ver, dict) else None

    def clean(m, **kw):
        return _clean_tune_metrics(m, scales, **kw)

    def point(e):
        e = _with(e, "metrics", clean(e.get("metrics")))
        v = e.get("verification")
        return _with(e, "verification", _with(v, "metrics", clean(v.get("metrics") if isinstance(v, dict) else None,
                                                                  dt=ver_dt)))

    d = {"controller": r.controller, "feasible": r.feasible, "tuning": r.tuning,
         "metrics": clean(r.metrics), "evaluated": r.evaluated, "pareto": [point(e) for e in r.pareto],
         "misses": r.misses, "current": _with(r.current, "metrics", clean(r.current.get("metrics"))),
         "stability": r.stability}
    if r.robust is not None:
        d["robust"] = _with(r.robust, "p95", clean(r.robust.get("p95"), grid=False))
    if r.note:
        d["note"] = r.note
    if ver is not None:
        d["verification"] = _with(ver, "metrics", clean(ver.get("metrics"), dt=ver_dt))
    if r.validation is not None:
        d["validation"] = _with(r.validation, "p95", clean(r.validation.get("p95"), grid=False))
    return d


def tune_json(outcome) -> dict:
    """The ``tune --json`` document (a :class:`~dtnmpc_cli.studies.tuning.TuneOutcome`)."""
    d = {"plant": outcome.plant.name, "specs": outcome.specs.as_dict(),
         "results": [tune_result_json(r, outcome) for r in outcome.results], "budget": outcome.budget,
         "seed": outcome.seed, "warnings": list(outcome.warnings)}
    if outcome.robust is not None:
        d["robust"] = outcome.robust
    return d


def reproduce_json(tables) -> dict:
    """The ``reproduce --json`` document."""
    return {"tables": [{
        "table": t.table, "title": t.title, "plant_file": t.plant_file, "notes": list(t.notes),
        "rows": [{"controller": r.controller, "metric": r.metric, "paper": r.paper,
                  "measured": finite_or_none(r.measured), "difference": finite_or_none(r.difference), "small": r.small,
                  "explanation": r.explanation} for r in t.rows]} for t in tables]}


# ---- check of a square plant of m >= 2 inputs

def mimo_verdict(result: CheckResult) -> tuple[str, str]:
    """(level, text) of a MIMO check: ``failed`` with the reason; ``unstable`` for unstable zero
    dynamics (both laws decouple the outputs, so they make the internal dynamics diverge);
    ``undecided`` / ``not_computed`` (:func:`~dtnmpc_cli.stability.stability_verdict`); ``ok``."""
    from ..stability import stability_verdict  # start-up time: dumps (plants --json) needs no numeric stack
    if result.failure is not None:
        return "failed", result.failure
    a = result.analysis
    if a.minimum_phase is False:
        return "unstable", (f"the zero dynamics are {a.zero_dynamics_note}; the laws decouple and track the "
                            "outputs by inverting the plant, so its internal dynamics diverge")
    level, text = stability_verdict(result.stability)
    if a.zero_dynamics_dimension and a.minimum_phase is None:
        level = "undecided" if level == "ok" else level
        text += "; the stability of the zero dynamics is not determined"
    return level, text


def _zero_dynamics_json(a) -> dict:
    eq = a.zero_dynamics_equilibrium
    return {"dimension": a.zero_dynamics_dimension,
            "zeros": None if a.zeros is None else clean_complex_list(a.zeros),
            "minimum_phase": a.minimum_phase,
            "equilibrium": None if eq is None else {"x": clean_vector(eq[0]), "u": clean_vector(eq[1])},
            "note": a.zero_dynamics_note}


def bracket_label(k: int, j: int) -> str:
    """The name of bracket ad_f^k g_j (j from 0) as tables and documents print it."""
    g = f"g_{j + 1}"
    return g if k == 0 else (f"ad_f {g}" if k == 1 else f"ad_f^{k} {g}")


def mimo_check_json(result: CheckResult) -> dict:
    """The ``check --json`` document of a plant of several inputs (the contract's MIMO form)."""
    a = result.analysis
    p = result.plant
    level, verdict = mimo_verdict(result)
    dec = a.decoupling_matrix
    dec0 = a.decoupling_matrix_at_x0
    m = p.m
    return {
        "plant": p.name,
        "file": p.file,
        "states": list(p.state_names),
        "inputs": list(p.input_names),
        "outputs": list(p.output_names),
        "output_expressions": [str(h) for h in p.outputs],
        "relative_degree": None if a.vector_relative_degree is None else list(a.vector_relative_degree),
        "row_degrees": None if a.relative_degrees is None else list(a.relative_degrees),
        "controllable": a.controllable,
        "involutive": a.involutive,
        "input_state_linearizable": a.input_state_linearizable,
        "lie_derivatives": [[str(e) for e in lf] for lf in a.output_lie_derivatives],
        "decoupling": None if dec is None else [[str(dec[i, j]) for j in range(m)] for i in range(m)],
        "decoupling_at_x0": None if dec0 is None else [clean_vector(row) for row in dec0],
        "decoupling_determinant": None if a.decoupling_determinant is None else str(a.decoupling_determinant),
        "decoupling_rank": a.decoupling_rank,
        "singular_set": list(a.singular_set),
        "brackets": [{"field": bracket_label(i // m, i % m), "value": [str(e) for e in b]}
                     for i, b in enumerate(a.brackets)],
        "controllability_rank": a.controllability_rank,
        "controllability_rank_symbolic": a.controllability_rank_symbolic,
        "distributions": [{"G": i, "rank": r,
                           "constant_rank_near_x0": (a.distribution_constant_rank[i]
                                                     if i < len(a.distribution_constant_rank) else None),
                           "involutive": (a.distribution_involutive[i]
                                          if i < len(a.distribution_involutive) else None)}
                          for i, r in enumerate(a.distribution_ranks)],
        "zero_dynamics": _zero_dynamics_json(a),
        "controllers": {name: _law_json(law) for name, law in result.laws.items()},
        "stability": [_stability_json(s) for s in result.stability],
        "status": "ok" if result.failure is None else "failed",
        "failure": result.failure,
        **_verdict_json(level, verdict),
        "notes": list(a.notes) + list(result.notes),
        "warnings": list(result.warnings),
    }
