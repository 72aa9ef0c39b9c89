"""Reports: JSON documents, rich renderables and CSV text. Nothing here prints.

The JSON shapes are the contract's (``check --json``, ``simulate --json``).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Iterable

from rich.markup import escape
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from .files import atomic_write_text, ensure_dir
from .metrics import METRIC_NAMES
from .pipeline import CheckResult, RunResult, SimulationResult
from .simulate import Trajectory

__all__ = ["check_json", "simulate_json", "check_renderables", "simulate_renderables",
           "trajectory_csv", "metrics_csv", "write_simulation_outputs", "dumps", "METRIC_LABELS"]

METRIC_LABELS = {
    "settling_time_s": "settling time (2 %), s",
    "overshoot_pct": "overshoot, %",
    "u_max_abs": "max |u|",
    "rise_time_s": "rise time 10-90 %, s",
    "iae": "IAE",
    "ise": "ISE",
    "effort": "effort (int u^2 dt)",
    "steady_state_error": "steady-state error",
    "v_max_abs": "max |v| (FLC)",
    "rms_error": "RMS error",
    "du_max_abs": "max |u - u_d|",
    "saturated_share": "share at input limit",
}


def _metric_label(key: str, result, unit_u: str) -> str:
    """A metric's row label: units of u; step metrics say so when the reference varies."""
    from .metrics import STEP_METRIC_NAMES
    label = METRIC_LABELS[key]
    if key in ("u_max_abs", "du_max_abs") and unit_u:
        label += f", {unit_u}"
    if key in STEP_METRIC_NAMES and not result.plant.reference_is_constant:
        label = "step " + label + " (to r(t_final))"
    return label


def _num(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _complex_list(values) -> list:
    return [[_num(z.real), _num(z.imag)] for z in values]


def dumps(doc: dict) -> str:
    """JSON text of a report document (NaN never appears: it becomes null)."""
    return json.dumps(doc, indent=2, allow_nan=False)


def _stability_json(st) -> dict:
    return {"controller": st.controller,
            "equilibrium": None if st.equilibrium is None else [_num(v) for v in st.equilibrium],
            "eigenvalues": None if st.eigenvalues is None else _complex_list(st.eigenvalues),
            "stable": st.stable, "note": st.note}


def _law_json(law) -> dict:
    return _finite_or_null(law.details)


def _finite_or_null(v):
    # design data may hold non-finite numbers (a decoupling term that overflows at x0): null
    if isinstance(v, dict):
        return {k: _finite_or_null(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite_or_null(x) for x in v]
    if isinstance(v, (bool, str)) or v is None:
        return v
    try:
        return _num(v)
    except (TypeError, ValueError):
        return str(v)


def check_json(result: CheckResult) -> dict:
    """The ``check --json`` document."""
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
        "decoupling_at_x0": _num(a.decoupling_at_x0),
        "singular_set": list(a.singular_set),
        "brackets": [[str(e) for e in b] for b in a.brackets],
        "controllability_rank": a.controllability_rank,
        "controllability_rank_symbolic": a.controllability_rank_symbolic,
        "controllability_determinant": (None if a.controllability_determinant is None
                                        else str(a.controllability_determinant)),
        "transformation": None if a.transformation is None else [str(e) for e in a.transformation],
        "alpha": None if a.alpha is None else str(a.alpha),
        "beta": None if a.beta is None else str(a.beta),
        "controllers": {name: _law_json(law) for name, law in result.laws.items()},
        "stability": [_stability_json(s) for s in result.stability],
        "status": "ok" if result.failure is None else "failed",
        "failure": result.failure,
        "notes": list(a.notes),
        "warnings": list(result.warnings),
    }


def _metrics_json(run: RunResult) -> dict:
    d = run.metrics.as_dict(include_v=run.controller == "flc")
    return {k: _num(v) for k, v in d.items()}


def simulate_json(result: SimulationResult) -> dict:
    """The ``simulate --json`` document."""
    out = []
    for run in result.runs:
        item = {"controller": run.controller, "status": run.status}
        if run.status != "ok":
            item["message"] = run.message
        item["metrics"] = _metrics_json(run)
        item["u0"] = _num(run.trajectory.u[0]) if len(run.trajectory.u) else None
        item["integrator"] = run.trajectory.integrator
        item["dt"] = run.trajectory.dt
        item["t_final"] = run.trajectory.t_final
        item["stability"] = _stability_json(run.stability)
        out.append(item)
    return {"plant": result.plant.name, "results": out, "warnings": list(result.warnings)}


def _yes(v) -> str:
    if v is None:
        return "[yellow]not determined[/]"
    return "[green]yes[/]" if v else "[red]no[/]"


def check_renderables(result: CheckResult) -> list:
    """Rich renderables of the ``check`` report: a summary table, then the derivations."""
    a = result.analysis
    p = result.plant
    t = Table(title=f"dtnmpc check: {p.name}", show_header=False, title_justify="left")
    t.add_column("item", style="bold")
    t.add_column("value")
    t.add_row("file", escape(p.file))
    t.add_row("states", ", ".join(p.state_names) + f"  (n = {p.n})")
    t.add_row("input / output", f"{p.input_name} / y = {a.plant.h}")
    t.add_row("relative degree", "not defined" if a.relative_degree is None else str(a.relative_degree))
    t.add_row("decoupling L_g L_f^(rho-1) h", "-" if a.decoupling_term is None else
              f"{a.decoupling_term}  (= {a.decoupling_at_x0:.6g} at x0)" if a.decoupling_at_x0 is not None
              else str(a.decoupling_term))
    t.add_row("vanishes where", escape("; ".join(a.singular_set)) or "nowhere found")
    rank = "" if a.controllability_rank is None else f"  (rank {a.controllability_rank} of {p.n})"
    t.add_row("controllable", _yes(a.controllable) + rank)
    t.add_row("involutive", _yes(a.involutive))
    t.add_row("input-state linearisable", _yes(a.input_state_linearizable))
    for st in result.stability:
        if st.eigenvalues is None:
            t.add_row(f"eigenvalues ({st.controller})", escape(st.note))
        else:
            ev = ", ".join(_fmt_c(z) for z in st.eigenvalues)
            t.add_row(f"eigenvalues ({st.controller})", ev + ("" if st.stable else "  [red](unstable)[/]"))
    verdict = ("[green]OK: the laws can be designed[/]" if result.failure is None
               else f"[red]FAILED: {escape(result.failure)}[/]")
    t.add_row("verdict", verdict)
    parts: list = [t]

    d = Text()
    d.append("Lie derivatives\n", style="bold")
    for k, e in enumerate(a.lie_derivatives):
        d.append(f"  L_f^{k} h = {e}\n" if k else f"  h = {e}\n")
    for k, e in enumerate(a.lg_lie_derivatives):
        d.append(f"  L_g L_f^{k} h = {e}\n")
    d.append("Iterated Lie brackets (ad_f g = [f, g] = (dg/dx) f - (df/dx) g)\n", style="bold")
    for k, b in enumerate(a.brackets):
        name = "g" if k == 0 else ("ad_f g" if k == 1 else f"ad_f^{k} g")
        d.append(f"  {name} = [{', '.join(str(e) for e in b)}]\n")
    if a.controllability_determinant is not None:
        d.append(f"  det[g, ..., ad_f^{p.n - 1} g] = {a.controllability_determinant}\n")
    if a.transformation is not None:
        d.append("Feedback linearisation (eqs. 5, 23-25)\n", style="bold")
        d.append(f"  z = T(x) = [{', '.join(str(e) for e in a.transformation)}]\n")
    if a.alpha is not None:
        d.append(f"  alpha(x) = {a.alpha}\n  beta(x) = {a.beta}\n")
    for name, law in result.laws.items():
        det = law.details
        if name == "dtnmpc":
            d.append("DT-NMPC design (eqs. 9, 16-20)\n", style="bold")
            d.append(f"  T_y = {_fmt_vec(det['T_y'])}\n")
            d.append("  T_hat = k_h dt T_y T_y^T =\n")
            for row in det["T_hat"]:
                d.append(f"    {_fmt_vec(row)}\n")
            d.append(f"  R = k_h R_bar = {det['R']:.6g}, lambda = {det['lambda']:.6g}, "
                     f"H(x0) = {_fmt_vec(det['H_at_x0'])}, u_d = {det['u_d']:.6g}"
                     f"{' (quasi-static along w(t); value at t = 0)' if det.get('u_d_quasi_static') else ''}, "
                     f"Lie derivatives: {det['lie']}\n")
        else:
            d.append("FLC design (eq. 5)\n", style="bold")
            d.append(f"  gains k_0..k_(rho-1) = {_fmt_vec(det['gains'])}\n")
            d.append("  poles = " + ", ".join(_fmt_c(complex(*z)) for z in det["poles"]) + "\n")
    parts.append(Panel(d, title="derivations", title_align="left"))
    notes = [escape(n) for n in a.notes] + [f"[yellow]warning:[/] {escape(w)}" for w in result.warnings]
    if notes:
        parts.append(Text.from_markup("\n".join(f"- {n}" for n in notes)))
    return parts


def _fmt_vec(v) -> str:
    return "[" + ", ".join(f"{float(x):.6g}" for x in v) + "]"


def _fmt_c(z: complex) -> str:
    if abs(z.imag) < 1e-12:
        return f"{z.real:.4g}"
    return f"{z.real:.4g}{'+' if z.imag >= 0 else '-'}{abs(z.imag):.4g}j"


def _fmt_metric(v, key: str) -> str:
    if v is None:
        return "not settled" if key == "settling_time_s" else "-"
    return f"{v:.4g}"


def simulate_renderables(result: SimulationResult) -> list:
    """A table with the controllers side by side, then failures and warnings."""
    p = result.plant
    t = Table(title=f"dtnmpc simulate: {p.name}", title_justify="left")
    t.add_column("metric", style="bold")
    for run in result.runs:
        t.add_column(run.controller.upper() if run.controller == "flc" else "DT-NMPC", justify="right")
    status_row = []
    for run in result.runs:
        status_row.append("[green]ok[/]" if run.status == "ok" else f"[red]{run.status}[/]")
    t.add_row("status", *status_row)
    unit_u = p.unit(p.input_name)
    for key in METRIC_NAMES:
        if key == "v_max_abs" and not any(r.controller == "flc" for r in result.runs):
            continue
        label = _metric_label(key, result, unit_u)
        cells = []
        for run in result.runs:
            val = getattr(run.metrics, key)
            cells.append("-" if key == "v_max_abs" and run.controller != "flc" else _fmt_metric(val, key))
        t.add_row(label, *cells)
    t.add_row("u(0)", *[f"{r.trajectory.u[0]:.4g}" if len(r.trajectory.u) else "-" for r in result.runs])
    t.add_row("eigenvalues at reference", *[
        ", ".join(_fmt_c(z) for z in r.stability.eigenvalues) if r.stability.eigenvalues is not None
        else "-" for r in result.runs])
    run0 = result.runs[0].trajectory if result.runs else None
    if run0 is not None:
        t.caption = (f"dt = {run0.dt:g} s, t_final = {run0.t_final:g} s, integrator {run0.integrator}; "
                     "settling band 2 % of |r - y0|"
                     + ("" if p.reference_is_constant else
                        "; the reference varies in time: step metrics describe the step to r(t_final)"))
    parts: list = [t]
    lines = [f"[red]{r.controller}: {r.status}[/]: {escape(r.message)}" for r in result.runs if r.status != "ok"]
    lines += [f"[yellow]warning:[/] {escape(w)}" for w in result.warnings]
    if lines:
        parts.append(Text.from_markup("\n".join(lines)))
    return parts


def trajectory_csv(traj: Trajectory) -> str:
    """CSV text: t, y, r, u, each state by name, and v for FLC."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    header = ["t", "y", "r", "u", *traj.state_names]
    flc = traj.controller == "flc"
    if flc:
        header.append("v")
    w.writerow(header)
    for i in range(len(traj.t)):
        row = [traj.t[i], traj.y[i], traj.r[i], traj.u[i], *traj.x[i]]
        if flc:
            row.append(traj.v[i])
        w.writerow([_csv_num(v) for v in row])
    return buf.getvalue()


def _csv_num(v) -> str:
    v = float(v)
    return repr(v) if math.isfinite(v) else ""


def metrics_csv(result: SimulationResult) -> str:
    """CSV text, one row per controller: controller, status, then each metric."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["controller", "status", *METRIC_NAMES])
    for run in result.runs:
        d = run.metrics.as_dict()
        w.writerow([run.controller, run.status, *["" if d[k] is None else repr(float(d[k]))
                                                  for k in METRIC_NAMES]])
    return buf.getvalue()


def write_simulation_outputs(result: SimulationResult, out_dir, formats: Iterable[str] = ("csv", "json")
                             ) -> list[Path]:
    """Write trajectories (CSV) and metrics (CSV, JSON) into ``out_dir``; return the paths."""
    out = ensure_dir(out_dir)
    formats = set(formats)
    paths = []
    name = result.plant.name
    if "csv" in formats:
        for run in result.runs:
            paths.append(atomic_write_text(out / f"{name}_{run.controller}_trajectory.csv",
                                           trajectory_csv(run.trajectory)))
        paths.append(atomic_write_text(out / f"{name}_metrics.csv", metrics_csv(result)))
    if "json" in formats:
        paths.append(atomic_write_text(out / f"{name}_metrics.json", dumps(simulate_json(result)) + "\n"))
    return paths


#: Formats ``dtnmpc report`` can write.
REPORT_FORMATS = ("png", "svg", "pdf", "csv", "json", "md")
FIGURE_FORMATS = ("png", "svg", "pdf")


def parse_formats(text: str) -> tuple[str, ...]:
    """Parse ``png,csv,...``; raise SpecError naming the valid choices."""
    from .errors import SpecError
    items = [f.strip().lower() for f in text.split(",") if f.strip()]
    bad = [f for f in items if f not in REPORT_FORMATS]
    if bad or not items:
        raise SpecError(f"--format {text!r}: unknown format(s) {', '.join(bad) or '(none given)'}; "
                        f"choose from {','.join(REPORT_FORMATS)}")
    return tuple(dict.fromkeys(items))


def metrics_markdown(result: SimulationResult) -> str:
    """The metrics table as Markdown, controllers side by side."""
    names = ["DT-NMPC" if r.controller == "dtnmpc" else "FLC" for r in result.runs]
    lines = ["| metric | " + " | ".join(names) + " |", "| --- |" + " ---: |" * len(names)]
    lines.append("| status | " + " | ".join(r.status for r in result.runs) + " |")
    unit_u = result.plant.unit(result.plant.input_name)
    for key in METRIC_NAMES:
        if key == "v_max_abs" and not any(r.controller == "flc" for r in result.runs):
            continue
        label = _metric_label(key, result, unit_u)
        cells = ["-" if key == "v_max_abs" and r.controller != "flc" else
                 _fmt_metric(getattr(r.metrics, key), key) for r in result.runs]
        lines.append(f"| {label.replace('|', chr(92) + '|')} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def summary_markdown(result: SimulationResult, figures: dict[str, str]) -> str:
    """A short Markdown summary embedding the figures and the metrics table."""
    p = result.plant
    tr = result.runs[0].trajectory if result.runs else None
    out = [f"# {p.name}", ""]
    if p.description:
        out += [p.description, ""]
    out += [f"Plant file: `{p.file}`. States: {', '.join(p.state_names)}; input {p.input_name}; "
            f"output y = {p.h}. Relative degree {result.analysis.relative_degree}."]
    if tr is not None:
        out += ["", f"Simulated for {tr.t_final:g} s with dt = {tr.dt:g} s, plant integrator "
                f"{tr.integrator}, input held between samples. Settling band: 2 % of |r - y0|; "
                "overshoot in % of |r - y0|."]
    out += ["", "## Metrics", "", metrics_markdown(result)]
    for key, title in (("response", "Output and input"), ("states", "States")):
        if key in figures:
            out += [f"## {title}", "", f"![{title}]({figures[key]})", ""]
    fails = [f"- **{r.controller}: {r.status}**: {r.message}" for r in result.runs if r.status != "ok"]
    warns = [f"- {w}" for w in result.warnings]
    if fails or warns:
        out += ["## Warnings and failures", "", *fails, *warns, ""]
    return "\n".join(out)


def write_report(result: SimulationResult, out_dir, formats=("png", "csv", "json", "md")) -> list[Path]:
    """Write the figures, CSV, JSON and Markdown summary of ``dtnmpc report``.

    Returns
    -------
    list of pathlib.Path
        Every file written, in order.
    """
    out = ensure_dir(out_dir)
    formats = tuple(formats)
    paths = write_simulation_outputs(result, out, [f for f in formats if f in ("csv", "json")])
    name = result.plant.name
    figures: dict[str, str] = {}
    fig_formats = [f for f in FIGURE_FORMATS if f in formats]
    if fig_formats:
        from . import plotting
        from .files import atomic_write_bytes
        for key, make in (("response", plotting.response_figure), ("states", plotting.states_figure)):
            for fmt in fig_formats:
                fname = f"{name}_{key}.{fmt}"
                paths.append(atomic_write_bytes(out / fname, plotting.figure_bytes(make(result), fmt)))
                if fmt in ("png", "svg") and key not in figures:
                    figures[key] = fname
    if "md" in formats:
        paths.append(atomic_write_text(out / f"{name}_summary.md", summary_markdown(result, figures)))
    return paths


def montecarlo_renderables(result) -> list:
    """Percentiles of every metric per controller, and the share of runs that settled or failed."""
    from .montecarlo import METRIC_NAMES as _MN
    p = result.plant
    t = Table(title=f"dtnmpc montecarlo: {p.name}, {result.samples} samples, seed {result.seed}",
              title_justify="left")
    t.add_column("metric (p5 / p50 / p95)", style="bold")
    for s in result.results:
        t.add_column("DT-NMPC" if s.controller == "dtnmpc" else "FLC", justify="right")
    shares = [s.shares() for s in result.results]
    t.add_row("settled", *[f"{sh['settled']:.1%}" for sh in shares])
    t.add_row("not settled", *[f"{sh['not_settled']:.1%}" for sh in shares])
    t.add_row("failed", *[f"{sh['failed']:.1%}" + ("" if not s.failures() else " (" + ", ".join(
        f"{k} {v}" for k, v in s.failures().items()) + ")") for sh, s in zip(shares, result.results)])
    unit_u = p.unit(p.input_name)
    for key in _MN:
        if key == "v_max_abs" and not any(s.controller == "flc" for s in result.results):
            continue
        label = METRIC_LABELS[key] + (f", {unit_u}" if key == "u_max_abs" and unit_u else "")
        cells = []
        for s in result.results:
            q = None if (key == "v_max_abs" and s.controller != "flc") else s.percentiles(key)
            cells.append("-" if q is None else f"{q['p5']:.3g} / {q['p50']:.3g} / {q['p95']:.3g}")
        t.add_row(label, *cells)
    t.caption = ("varied: " + "; ".join(v.describe() for v in result.varies) + f"; backend: {result.backend}; "
                 "percentiles over the runs where each metric is defined")
    return [t]


def write_montecarlo_outputs(result, out_dir) -> list[Path]:
    """Scenario CSV, the JSON document and the envelope/histogram figure."""
    from . import plotting
    from .files import atomic_write_bytes
    from .montecarlo import montecarlo_json, scenarios_csv
    out = ensure_dir(out_dir)
    name = result.plant.name
    paths = [atomic_write_text(out / f"{name}_montecarlo_scenarios.csv", scenarios_csv(result)),
             atomic_write_text(out / f"{name}_montecarlo.json", dumps(montecarlo_json(result)) + "\n")]
    fig = plotting.montecarlo_figure(result)
    paths.append(atomic_write_bytes(out / f"{name}_montecarlo.png", plotting.figure_bytes(fig, "png")))
    return paths
