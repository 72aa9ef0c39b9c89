"""Reports: JSON documents, rich renderables and CSV text. Nothing here prints.

The JSON shapes are the contract's (``check --json``, ``simulate --json``).

Text from the plant file or the command line (names, units, the description,
paths, messages) is shown literally: escaped for rich markup in renderables
and for Markdown/HTML in the summary. Numbers shown to people and written to
metrics CSV/JSON carry no binary representation noise: they are rounded to 12
significant digits, times that are multiples of dt (settling, rise) to the dt
grid, and values below 1e-12 of their natural scale are 0. Trajectory CSV keeps
every sample exactly (``repr``, it round-trips).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Iterable

from .files import atomic_write_text, ensure_dir, staged_folder
from ..metrics import METRIC_NAMES, no_step
from ..pipeline import CheckResult, RunResult, SimulationResult
from ..simulate import Trajectory

__all__ = ["check_json", "simulate_json", "check_renderables", "simulate_renderables",
           "trajectory_csv", "metrics_csv", "write_simulation_outputs", "dumps", "METRIC_LABELS",
           "clean_metrics", "display_status", "parse_formats", "metrics_markdown", "md_text", "summary_markdown",
           "write_report", "montecarlo_renderables", "write_montecarlo_outputs", "mimo_check_json", "mimo_check_renderables"]

#: Metric key -> its row label in tables and the Markdown summary.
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
    from ..metrics import STEP_METRIC_NAMES
    label = METRIC_LABELS[key]
    if key in ("u_max_abs", "du_max_abs") and unit_u:
        label += f", {unit_u}"
    if key in STEP_METRIC_NAMES and not result.plant.reference_is_constant:
        label = "step " + label + " (to r(t_final))"
    return label


def _num(v, scale: float | None = None, grid: float | None = None):
    """A finite float without representation noise (None for None, NaN and inf).

    Parameters
    ----------
    v : float or None
    scale : float, optional
        ``|v| <= 1e-12 scale`` becomes 0 (round-off of a quantity of that size).
    grid : float, optional
        Round to a multiple of ``grid`` first (times on the sample grid).
    """
    if v is None:
        return None
    v = float(v)
    if not math.isfinite(v):
        return None
    if grid:
        v = round(v / grid) * grid
    if scale is not None and abs(v) <= 1e-12 * abs(scale):
        return 0.0
    return float(f"{v:.12g}") + 0.0  # + 0.0: no "-0.0"


def _vector(values) -> list:
    """Numbers of one vector, round-off relative to its largest entry set to 0."""
    vals = [float(v) for v in values]
    scale = max((abs(v) for v in vals if math.isfinite(v)), default=0.0)
    return [_num(v, scale) for v in vals]


def _complex(z: complex) -> list:
    z = complex(z)
    return [_num(z.real, abs(z)), _num(z.imag, abs(z))]


def _complex_list(values) -> list:
    return [_complex(z) for z in values]


def _clean_tree(value, key: str = ""):
    """Law details for JSON: nested lists of numbers cleaned as vectors, u_d snapped at 1e-12."""
    if isinstance(value, dict):
        return {k: _clean_tree(v, str(k)) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        if value and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            return _vector(value)
        return [_clean_tree(v, key) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, (int, float)) or hasattr(value, "__float__"):
        if isinstance(value, int):
            return value
        return _num(value, 1.0 if key == "u_d" else None)
    return value


def dumps(doc: dict) -> str:
    """JSON text of a report document, the one writer of every ``--json`` and JSON file.

    Every float goes through :func:`_num` here, so no document of any command
    carries representation noise (2.5100000000000002 is 2.51) and NaN or inf
    never appears (it becomes null).
    """
    return json.dumps(_plain_numbers(doc), indent=2, allow_nan=False)


def _plain_numbers(value):
    if isinstance(value, dict):
        return {k: _plain_numbers(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain_numbers(v) for v in value]
    if isinstance(value, float):
        return _num(value)
    return value


def _stability_json(st) -> dict:
    return {"controller": st.controller,
            "equilibrium": None if st.equilibrium is None else _vector(st.equilibrium),
            "eigenvalues": None if st.eigenvalues is None else _complex_list(st.eigenvalues),
            "stable": st.stable, "note": st.note, "sampled": _sampled_json(st.sampled)}


def _sampled_json(s) -> dict | None:
    """The sampled loop's one-step map: eigenvalues as [re, im] pairs, stable true/false/null."""
    if s is None:
        return None
    return {"eigenvalues": None if s.eigenvalues is None else _complex_list(s.eigenvalues),
            "stable": s.stable, "spectral_radius": _num(s.spectral_radius), "dt": s.dt,
            "integrator": s.integrator, "augmented": s.augmented, "note": s.note}


def _law_json(law) -> dict:
    d = law.design.as_dict()
    return _clean_tree(json.loads(json.dumps(d, default=float)))


def check_json(result: CheckResult) -> dict:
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
        "notes": list(a.notes) + list(result.notes),
        "warnings": list(result.warnings),
    }


def _metrics_json(run: RunResult) -> dict:
    if run.trajectory.u.ndim > 1:  # several outputs: keyed by output name (the contract's MIMO form)
        return {name: _channel_json(run, i, m) for i, (name, m) in enumerate(run.metrics.outputs.items())}
    d = run.metrics.as_dict(include_v=run.controller == "flc")
    return clean_metrics(d, run.trajectory)


def _channel_json(run: RunResult, i: int, metrics) -> dict:
    """Output i's metrics of a run of several outputs (output metrics only)."""
    from ..metrics import OUTPUT_METRIC_NAMES
    traj = run.trajectory
    d = {k: v for k, v in metrics.as_dict(include_v=run.controller == "flc").items() if k in OUTPUT_METRIC_NAMES}
    return clean_metrics(d, _Channel(traj.y[:, i], traj.r[:, i], traj.dt))


def _input_metrics_json(run: RunResult) -> dict:
    """Each input's metrics of a run of several inputs, keyed by input name."""
    u = run.trajectory.u
    out = {}
    for j, (name, vals) in enumerate(run.metrics.inputs.items()):
        scale = vals.get("u_max_abs")
        out[name] = {k: _num(v, scale if k in ("du_max_abs",) else None) for k, v in vals.items()}
    return out


class _Channel:
    """The y, r and dt of one output channel, as :func:`clean_metrics` reads a trajectory."""

    def __init__(self, y, r, dt):
        self.y, self.r, self.dt = y, r, dt


#: Metrics that are times on the sample grid t_k = k dt.
GRID_METRICS = ("settling_time_s", "rise_time_s")


def clean_metrics(metrics: dict, traj: Trajectory) -> dict:
    """Metric values for people and files: times on the dt grid, errors round-off free.

    Parameters
    ----------
    metrics : dict of str to float or None
    traj : Trajectory
        For dt and the size of the step |r_final - y0|.
    """
    step = None
    if len(traj.y) and len(traj.r):
        y0, r_final = float(traj.y[0]), float(traj.r[-1])
        if math.isfinite(y0) and math.isfinite(r_final):
            step = abs(r_final - y0) or max(abs(r_final), 1.0)
    scales = {"steady_state_error": step, "overshoot_pct": 100.0}
    return {k: _num(v, scales.get(k), traj.dt if k in GRID_METRICS else None) for k, v in metrics.items()}


def _u0(run: RunResult):
    u = run.trajectory.u
    if not len(u):
        return None
    if u.ndim > 1:
        return [_num(v, run.metrics.inputs[k]["u_max_abs"]) for v, k in zip(u[0], run.metrics.inputs)]
    return _num(u[0], run.metrics.u_max_abs)


def simulate_json(result: SimulationResult) -> dict:
    """The ``simulate --json`` document."""
    out = []
    for run in result.runs:
        item = {"controller": run.controller, "status": run.status}
        if run.status != "ok":
            item["message"] = run.message
        item["metrics"] = _metrics_json(run)
        if run.trajectory.u.ndim > 1:
            item["input_metrics"] = _input_metrics_json(run)
        item["u0"] = _u0(run)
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
    """Rich renderables of the ``check`` report: a summary table, then the derivations.

    Warnings are not among them: the command line prints ``result.warnings`` on stderr.
    """
    # rich only when a table is printed: `--json` runs never import it
    from rich.markup import escape
    from rich.panel import Panel
    from rich.table import Table
    from rich.text import Text
    if result.plant.is_mimo:
        return mimo_check_renderables(result)
    a = result.analysis
    p = result.plant
    t = Table(title=escape(f"dtnmpc check: {p.name}"), show_header=False, title_justify="left")
    t.add_column("item", style="bold")
    t.add_column("value", overflow="fold")
    t.add_row("file", escape(p.file))
    t.add_row("states", escape(", ".join(p.state_names) + f"  (n = {p.n})"))
    t.add_row("input / output", escape(f"{p.input_name} / y = {a.plant.h}"))
    t.add_row("relative degree", "not defined" if a.relative_degree is None else str(a.relative_degree))
    t.add_row("decoupling L_g L_f^(rho-1) h", escape("-" if a.decoupling_term is None else
              f"{a.decoupling_term}  (= {_num(a.decoupling_at_x0):.6g} at x0)"
              if _num(a.decoupling_at_x0) is not None else str(a.decoupling_term)))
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
            t.add_row(f"eigenvalues ({escape(st.controller)})",
                      escape(ev) + ("" if st.stable else "  [red](unstable)[/]"
                                    if st.stable is False else "  [yellow](not decided)[/]"))
        t.add_row(f"sampled |z| ({escape(st.controller)})", _sampled_cell(st.sampled))
    verdict = (_stability_verdict_markup(result.stability) if result.failure is None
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
        det = law.design.as_dict()
        if name == "dtnmpc":
            d.append("DT-NMPC design (eqs. 9, 16-20)\n", style="bold")
            d.append(f"  T_y = {_fmt_vec(det['T_y'])}\n")
            d.append(f"  T_hat ({_WEIGHTING_FORMULA.get(det.get('weighting', 'paper'), '')}) =\n")
            for row in det["T_hat"]:
                d.append(f"    {_fmt_vec(row)}\n")
            from ..controllers.weighting import describe_error_polynomial
            d.append("  error dynamics at lambda = 0 (row rho of T_hat): "
                     f"{describe_error_polynomial(det['T_hat'])}\n")
            u_d = _num(det["u_d"], 1.0)
            d.append(f"  R = k_h R_bar = {det['R']:.6g}, lambda = {det['lambda']:.6g}, "
                     f"H(x0) = {_fmt_vec(det['H_at_x0'])}, u_d = "
                     f"{'n/a' if u_d is None else format(u_d, '.6g')}"
                     f"{' (quasi-static along w(t); value at t = 0)' if det.get('u_d_quasi_static') else ''}, "
                     f"Lie derivatives: {det['lie']}\n")
        else:
            d.append("FLC design (eq. 5)\n", style="bold")
            d.append(f"  gains k_0..k_(rho-1) = {_fmt_vec(det['gains'])}\n")
            d.append("  poles = " + ", ".join(_fmt_c(complex(*z)) for z in det["poles"]) + "\n")
    parts.append(Panel(d, title="derivations", title_align="left"))
    notes = [escape(n) for n in (*a.notes, *result.notes)]
    if notes:
        parts.append(Text.from_markup("\n".join(f"- {n}" for n in notes)))
    return parts


_WEIGHTING_FORMULA = {"paper": "paper: k_h dt T_y T_y^T",
                      "integral": "integral: Gram matrix of T(s) over [0, k_h dt]",
                      "derivative": "derivative: k_h dt (T_y T_y^T + sum_k q_k T_y^(k) T_y^(k)^T)"}


def _sampled_cell(s, where: bool = True) -> str:
    """max |z| of the one-step map and its verdict, for the check and simulate tables."""
    from rich.markup import escape
    from ..stability import format_modulus
    if s is None or s.eigenvalues is None:
        return escape(s.note) if s is not None and where else "-"
    head = f"max {format_modulus(s.spectral_radius)}" + (f" (dt = {s.dt:g} s, {s.integrator})" if where else "")
    if s.stable is True:
        return head + "  [green](stable)[/]"
    if s.stable is False:
        return head + "  [red](unstable)[/]"
    return head + "  [yellow](not decided)[/]"


def _stability_verdict_markup(stabilities) -> str:
    from rich.markup import escape
    from ..stability import stability_verdict
    level, text = stability_verdict(stabilities)
    if level == "unstable":
        return f"[red]UNSTABLE: {escape(text)}[/]"
    if level == "singular":
        return f"[red]FAILED: {escape(text)}[/]"
    if level in ("undecided", "not_computed"):
        return f"[yellow]NOT DECIDED: {escape(text)}[/]"
    return "[green]OK: the laws can be designed[/]"


def _fmt_vec(v) -> str:
    return "[" + ", ".join(f"{x:.6g}" if x is not None else "nan" for x in _vector(v)) + "]"


def _fmt_c(z: complex) -> str:
    if abs(z.imag) < 1e-12:
        return f"{z.real:.4g}"
    return f"{z.real:.4g}{'+' if z.imag >= 0 else '-'}{abs(z.imag):.4g}j"


def _fmt_metric(v, key: str) -> str:
    if v is None:
        return "not settled" if key == "settling_time_s" else "-"
    return f"{v:.4g}"


def _metric_cells(result: SimulationResult, key: str) -> list[str]:
    cells = []
    for run in result.runs:
        if key == "v_max_abs" and run.controller != "flc":
            cells.append("-")
            continue
        v = getattr(run.metrics, key)
        cells.append(_fmt_metric(v if v is None else clean_metrics({key: v}, run.trajectory)[key], key))
    return cells


def display_status(run: RunResult) -> str:
    """A run's status for people: "ok (not settled)" when it ran to the end without settling.

    The JSON and CSV keep the contract's word (``ok`` or a failure word); a reader of a
    table takes "ok" for "the loop worked", which a run that never entered its 2 % band
    did not show.
    """
    if run.status == "ok" and not run.settled:
        return "ok (not settled)"
    return run.status


def simulate_renderables(result: SimulationResult, command: str = "simulate") -> list:
    """A table with the controllers side by side, then the failures.

    Warnings are not among them: the command line prints ``result.warnings`` on stderr.

    Parameters
    ----------
    result : SimulationResult
    command : str
        Named in the title (``dtnmpc simulate: NAME``, ``dtnmpc report: NAME``).
    """
    from rich.markup import escape
    from rich.table import Table
    from rich.text import Text
    p = result.plant
    if p.is_mimo:
        return _mimo_simulate_renderables(result, command)
    t = Table(title=escape(f"dtnmpc {command}: {p.name}"), title_justify="left")
    t.add_column("metric", style="bold")
    for run in result.runs:
        t.add_column(run.controller.upper() if run.controller == "flc" else "DT-NMPC", justify="right")
    status_row = []
    for run in result.runs:
        shown = display_status(run)
        if run.status != "ok":
            status_row.append(f"[red]{escape(shown)}[/]")
        else:
            status_row.append(f"[green]{shown}[/]" if shown == "ok" else f"[yellow]{shown}[/]")
    t.add_row("status", *status_row)
    unit_u = p.unit(p.input_name)
    for key in METRIC_NAMES:
        if key == "v_max_abs" and not any(r.controller == "flc" for r in result.runs):
            continue
        label = _metric_label(key, result, unit_u)
        t.add_row(escape(label), *_metric_cells(result, key))
    t.add_row("u(0)", *["-" if _u0(r) is None else f"{_u0(r):.4g}" for r in result.runs])
    t.add_row("eigenvalues at reference", *[
        ", ".join(_fmt_c(z) for z in r.stability.eigenvalues) if r.stability.eigenvalues is not None
        else "-" for r in result.runs])
    t.add_row("sampled |z| at reference", *[_sampled_cell(r.stability.sampled, where=False)
                                            for r in result.runs])
    run0 = result.runs[0].trajectory if result.runs else None
    if run0 is not None:
        # one line per fact, no space inside a formula: a narrow table wraps between facts only
        t.caption = escape(f"dt = {run0.dt:g} s, t_final = {run0.t_final:g} s\n"
                           f"integrator {run0.integrator}\nsettling band: "
                           + ("2 % of |r-y0|" if len(run0.y) == 0 or not no_step(run0.y[0], run0.r[-1]) else
                              "2 % of max|y-r|\n(no step: y0 = r; overshoot not defined)")
                           + ("" if p.reference_is_constant else
                              "\nthe reference varies in time:\nstep metrics describe the step to r(t_final)"))
    parts: list = [t]
    lines = [f"[red]{escape(r.controller)}: {escape(r.status)}[/]: {escape(r.message)}"
             for r in result.runs if r.status != "ok"]
    if lines:
        parts.append(Text.from_markup("\n".join(lines)))
    return parts


def _mimo_simulate_renderables(result: SimulationResult, command: str) -> list:
    """The simulate table of a plant of several inputs: per output, then per input, controllers side by side."""
    from rich.markup import escape
    from rich.table import Table
    from rich.text import Text
    from ..controllers import controller
    from ..metrics import INPUT_METRIC_NAMES, OUTPUT_METRIC_NAMES
    p = result.plant
    t = Table(title=escape(f"dtnmpc {command}: {p.name}"), title_justify="left")
    t.add_column("metric", style="bold")
    for run in result.runs:
        t.add_column(controller(run.controller).label, justify="right")
    t.add_row("status", *[(f"[green]{s}[/]" if s == "ok" else f"[yellow]{s}[/]" if r.status == "ok"
                           else f"[red]{escape(s)}[/]") for r in result.runs for s in [display_status(r)]])
    docs = [_metrics_json(r) for r in result.runs]
    for name in p.output_names:
        unit = p.unit(name)
        t.add_row(f"[bold]output {escape(name)}[/]" + (f" ({escape(unit)})" if unit else ""), *[""] * len(result.runs))
        for key in OUTPUT_METRIC_NAMES:
            if key == "v_max_abs" and not any(controller(r.controller).virtual_input for r in result.runs):
                continue
            cells = [_fmt_metric(d[name].get(key), key) if key in d[name] else "-" for d in docs]
            t.add_row("  " + escape(METRIC_LABELS[key]), *cells)
    inputs = [_input_metrics_json(r) for r in result.runs]
    for j, name in enumerate(p.input_names):
        unit = p.unit(name)
        t.add_row(f"[bold]input {escape(name)}[/]" + (f" ({escape(unit)})" if unit else ""), *[""] * len(result.runs))
        for key in INPUT_METRIC_NAMES:
            t.add_row("  " + escape(METRIC_LABELS[key]), *[_fmt_metric(d[name][key], key) for d in inputs])
        t.add_row("  u(0)", *["-" if _u0(r) is None else f"{_u0(r)[j]:.4g}" for r in result.runs])
    t.add_row("local stability", *[escape(r.stability.note or "-") for r in result.runs])
    run0 = result.runs[0].trajectory if result.runs else None
    if run0 is not None:
        t.caption = escape(f"dt = {run0.dt:g} s, t_final = {run0.t_final:g} s\nintegrator {run0.integrator}\n"
                           "settling band: 2 % of each output's step")
    parts: list = [t]
    lines = [f"[red]{escape(r.controller)}: {escape(r.status)}[/]: {escape(r.message)}"
             for r in result.runs if r.status != "ok"]
    if lines:
        parts.append(Text.from_markup("\n".join(lines)))
    return parts


def trajectory_csv(traj: Trajectory, output_names=None, input_names=None) -> str:
    """CSV text: t, y, r, u, each state by name, and v for FLC.

    For several outputs and inputs (``traj.y`` of shape (K + 1, m)): t, then y_NAME and
    r_NAME per output, u_NAME per input, the states, and v_NAME per output for FLC.
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    if traj.y.ndim > 1:
        outs, ins = list(output_names), list(input_names)
        flc = traj.controller == "flc"
        w.writerow(["t", *[f"y_{o}" for o in outs], *[f"r_{o}" for o in outs], *[f"u_{i}" for i in ins],
                    *traj.state_names, *([f"v_{o}" for o in outs] if flc else [])])
        for k in range(len(traj.t)):
            row = [traj.t[k], *traj.y[k], *traj.r[k], *traj.u[k], *traj.x[k], *(traj.v[k] if flc else [])]
            w.writerow([_csv_num(v) for v in row])
        return buf.getvalue()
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
    if result.plant.is_mimo:  # one row per controller and channel (an output, or an input)
        from ..metrics import INPUT_METRIC_NAMES, OUTPUT_METRIC_NAMES
        keys = [*OUTPUT_METRIC_NAMES, *INPUT_METRIC_NAMES]
        w.writerow(["controller", "status", "channel", *keys])
        for run in result.runs:
            for name, d in [*_metrics_json(run).items(), *_input_metrics_json(run).items()]:
                w.writerow([run.controller, run.status, name, *["" if d.get(k) is None else repr(d[k]) for k in keys]])
        return buf.getvalue()
    w.writerow(["controller", "status", *METRIC_NAMES])
    for run in result.runs:
        d = clean_metrics(run.metrics.as_dict(), run.trajectory)
        w.writerow([run.controller, run.status, *["" if d[k] is None else repr(d[k])
                                                  for k in METRIC_NAMES]])
    return buf.getvalue()


def write_simulation_outputs(result: SimulationResult, out_dir, formats: Iterable[str] = ("csv", "json")
                             ) -> list[Path]:
    """Write trajectories (CSV) and metrics (CSV, JSON) into ``out_dir``; return the paths.

    The files are staged and published together (:func:`~dtnmpc_cli.files.staged_folder`).
    """
    with staged_folder(out_dir) as stage:
        names = _write_simulation_files(result, stage, formats)
    return [Path(out_dir) / n for n in names]


def _write_simulation_files(result: SimulationResult, folder: Path, formats: Iterable[str]) -> list[str]:
    formats = set(formats)
    names = []
    name = result.plant.name
    if "csv" in formats:
        for run in result.runs:
            text = trajectory_csv(run.trajectory, result.plant.output_names, result.plant.input_names)
            names.append(atomic_write_text(folder / f"{name}_{run.controller}_trajectory.csv", text).name)
        names.append(atomic_write_text(folder / f"{name}_metrics.csv", metrics_csv(result)).name)
    if "json" in formats:
        names.append(atomic_write_text(folder / f"{name}_metrics.json",
                                       dumps(simulate_json(result)) + "\n").name)
    return names


#: Formats ``dtnmpc report`` can write.
REPORT_FORMATS = ("png", "svg", "pdf", "csv", "json", "md")
FIGURE_FORMATS = ("png", "svg", "pdf")


def parse_formats(text: str) -> tuple[str, ...]:
    """Parse ``png,csv,...``; raise SpecError naming the valid choices."""
    from ..errors import SpecError
    items = [f.strip().lower() for f in text.split(",") if f.strip()]
    bad = [f for f in items if f not in REPORT_FORMATS]
    if bad or not items:
        raise SpecError(f"--format {text!r}: unknown format(s) {', '.join(bad) or '(none given)'}; "
                        f"choose from {','.join(REPORT_FORMATS)}")
    return tuple(dict.fromkeys(items))


def metrics_markdown(result: SimulationResult) -> str:
    """The metrics table as Markdown, controllers side by side."""
    names = ["DT-NMPC" if r.controller == "dtnmpc" else "FLC" for r in result.runs]
    if result.plant.is_mimo:
        return _channels_markdown(result, names)
    lines = ["| metric | " + " | ".join(names) + " |", "| --- |" + " ---: |" * len(names)]
    lines.append("| status | " + " | ".join(md_text(display_status(r)) for r in result.runs) + " |")
    unit_u = result.plant.unit(result.plant.input_name)
    for key in METRIC_NAMES:
        if key == "v_max_abs" and not any(r.controller == "flc" for r in result.runs):
            continue
        label = _metric_label(key, result, unit_u)
        lines.append(f"| {md_text(label)} | " + " | ".join(_metric_cells(result, key)) + " |")
    return "\n".join(lines) + "\n"


def _channels_markdown(result: SimulationResult, names: list) -> str:
    """The metrics of several outputs and inputs as Markdown: a row per channel and metric."""
    from ..metrics import INPUT_METRIC_NAMES, OUTPUT_METRIC_NAMES
    lines = ["| channel | metric | " + " | ".join(names) + " |", "| --- | --- |" + " ---: |" * len(names)]
    lines.append("| | status | " + " | ".join(md_text(display_status(r)) for r in result.runs) + " |")
    docs = [_metrics_json(r) for r in result.runs]
    for name in result.plant.output_names:
        for key in OUTPUT_METRIC_NAMES:
            if key in docs[0][name] or any(key in d[name] for d in docs):
                lines.append(f"| {md_text(name)} | {md_text(METRIC_LABELS[key])} | "
                             + " | ".join(_fmt_metric(d[name].get(key), key) for d in docs) + " |")
    inputs = [_input_metrics_json(r) for r in result.runs]
    for name in result.plant.input_names:
        for key in INPUT_METRIC_NAMES:
            lines.append(f"| {md_text(name)} | {md_text(METRIC_LABELS[key])} | "
                         + " | ".join(_fmt_metric(d[name][key], key) for d in inputs) + " |")
    return "\n".join(lines) + "\n"


#: Characters with a meaning anywhere in Markdown, backslash-escaped in user text.
_MD_SPECIAL = set("\\`*_[]!|~")
#: ... and at the start of a line (headings, lists, quotes, setext underlines).
_MD_LINE_START = set("#+-=>")


def md_text(text: str) -> str:
    """User text made literal in Markdown (and HTML): no tags, links, images or emphasis.

    Control characters (NUL and the like) are dropped, ``& < >`` become HTML
    entities, Markdown punctuation is backslash-escaped, and each line break
    becomes a hard break, so the text stays one paragraph and cannot start a
    heading or a list.
    """
    import html
    import re
    import unicodedata
    kept = "".join(c for c in str(text) if c in "\n\t" or unicodedata.category(c)[0] != "C")
    out = []
    for line in kept.split("\n"):
        line = line.replace("\t", " ").strip()
        line = "".join("\\" + c if c in _MD_SPECIAL else c for c in line)
        line = html.escape(line, quote=False)
        if line[:1] in _MD_LINE_START:
            line = "\\" + line
        line = re.sub(r"^(\d+)([.)])", r"\1\\\2", line)  # "1." / "1)" would start a list
        out.append(line)
    return "  \n".join(out).strip()


def summary_markdown(result: SimulationResult, figures: dict[str, str]) -> str:
    """A short Markdown summary embedding the figures and the metrics table."""
    p = result.plant
    tr = result.runs[0].trajectory if result.runs else None
    out = [f"# {md_text(p.name)}", ""]
    if md_text(p.description):
        out += [md_text(p.description), ""]
    if p.is_mimo:
        out += [f"Plant file: {md_text(p.file)}. States: {md_text(', '.join(p.state_names))}; inputs "
                f"{md_text(', '.join(p.input_names))}; outputs "
                + md_text("; ".join(f"{o} = {h}" for o, h in zip(p.output_names, p.outputs)))
                + f". Relative degrees {list(result.analysis.relative_degrees)}."]
    else:
        out += [f"Plant file: {md_text(p.file)}. States: {md_text(', '.join(p.state_names))}; input "
                f"{md_text(p.input_name)}; output y = {md_text(str(p.h))}. Relative degree "
                f"{result.analysis.relative_degree}."]
    if tr is not None:
        out += ["", f"Simulated for {tr.t_final:g} s with dt = {tr.dt:g} s, plant integrator "
                f"{tr.integrator}, input held between samples. "
                + ("Settling band: 2 % of |r - y0|; overshoot in % of |r - y0|."
                   if p.is_mimo or len(tr.y) == 0 or not no_step(tr.y[0], tr.r[-1]) else
                   "No step (y0 = r): settling band 2 % of the largest |y - r|; overshoot not defined.")]
    out += ["", "## Metrics", "", metrics_markdown(result)]
    for key, title in (("response", "Output and input"), ("states", "States")):
        if key in figures:
            out += [f"## {title}", "", f"![{title}]({_md_link(figures[key])})", ""]
    fails = [f"- **{md_text(r.controller)}: {md_text(r.status)}**: {md_text(r.message)}"
             for r in result.runs if r.status != "ok"]
    warns = [f"- {md_text(w)}" for w in result.warnings]
    if fails or warns:
        out += ["## Warnings and failures", "", *fails, *warns, ""]
    return "\n".join(out)


def _md_link(target: str) -> str:
    from urllib.parse import quote
    return quote(target)


def write_report(result: SimulationResult, out_dir, formats=("png", "csv", "json", "md")) -> list[Path]:
    """Write the figures, CSV, JSON and Markdown summary of ``dtnmpc report``.

    The files are staged and published together (:func:`~dtnmpc_cli.files.staged_folder`):
    an interrupted run leaves the folder as it was, and of two runs into one
    folder, one run's whole set stands.

    Returns
    -------
    list of pathlib.Path
        Every file written, in order.
    """
    with staged_folder(out_dir) as stage:
        names = _write_report_files(result, stage, tuple(formats))
    return [Path(out_dir) / n for n in names]


def _write_report_files(result: SimulationResult, out: Path, formats: tuple) -> list[str]:
    paths = _write_simulation_files(result, out, [f for f in formats if f in ("csv", "json")])
    name = result.plant.name
    figures: dict[str, str] = {}
    fig_formats = [f for f in FIGURE_FORMATS if f in formats]
    if fig_formats:
        from . import plotting
        from .files import atomic_write_bytes
        for key, make in (("response", plotting.response_figure), ("states", plotting.states_figure)):
            for fmt in fig_formats:
                fname = f"{name}_{key}.{fmt}"
                paths.append(atomic_write_bytes(out / fname, plotting.figure_bytes(make(result), fmt)).name)
                if fmt in ("png", "svg") and key not in figures:
                    figures[key] = fname
    if "md" in formats:
        paths.append(atomic_write_text(out / f"{name}_summary.md", summary_markdown(result, figures)).name)
    return paths


def montecarlo_renderables(result) -> list:
    """Percentiles of every metric per controller (over the runs that did not fail, with their
    number n), and the share of runs that settled, did not settle or failed."""
    from rich.markup import escape
    from rich.table import Table
    from ..studies.montecarlo import METRIC_NAMES as _MN
    p = result.plant
    t = Table(title=f"dtnmpc montecarlo: {p.name}, {result.samples} samples, seed {result.seed}",
              title_justify="left")
    t.add_column("metric (p5 / p50 / p95, n runs)", style="bold")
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
            cells.append("-" if q is None else
                         f"{q['p5']:.3g} / {q['p50']:.3g} / {q['p95']:.3g}  (n={q['n']})")
        t.add_row(escape(label), *cells)
    failed = any(s.shares()["failed"] > 0 for s in result.results)
    t.caption = escape("varied: " + "; ".join(v.describe() for v in result.varies) + f"; backend: {result.backend}; "
                       "percentiles over the runs that did not fail and define each metric"
                       + (" (failed runs are left out: see the failed row)" if failed else ""))
    return [t]


def write_montecarlo_outputs(result, out_dir) -> list[Path]:
    """Scenario CSV (streamed), the JSON document and the envelope/histogram figure."""
    from . import plotting
    from .files import atomic_write_bytes
    from ..studies.montecarlo import montecarlo_json, write_scenarios_csv
    out = ensure_dir(out_dir)
    name = result.plant.name
    paths = [write_scenarios_csv(result, out / f"{name}_montecarlo_scenarios.csv"),
             atomic_write_text(out / f"{name}_montecarlo.json", dumps(montecarlo_json(result)) + "\n")]
    fig = plotting.montecarlo_figure(result)
    paths.append(atomic_write_bytes(out / f"{name}_montecarlo.png", plotting.figure_bytes(fig, "png")))
    return paths


# ---------------------------------------------------------------------------------------------
# check of a square plant of m >= 2 inputs (kept together so that they can move as one)
# ---------------------------------------------------------------------------------------------

def _mimo_verdict(result: CheckResult) -> tuple[str, str]:
    """(level, text) of a MIMO check: ``failed`` with the reason; ``unstable`` for unstable zero
    dynamics (both laws decouple the outputs, so they make the internal dynamics diverge);
    ``undecided`` / ``not_computed`` (:func:`~dtnmpc_cli.stability.stability_verdict`); ``ok``."""
    from ..stability import stability_verdict
    if result.failure is not None:
        return "failed", result.failure
    a = result.analysis
    if a.minimum_phase is False:
        return "unstable", ("the zero dynamics are unstable (non-minimum phase): the laws decouple and "
                            "track the outputs by inverting the plant, so its internal dynamics diverge "
                            f"({a.zero_dynamics_note})")
    level, text = stability_verdict(result.stability)
    if a.zero_dynamics_dimension and a.minimum_phase is None:
        level = "undecided" if level == "ok" else level
        text += "; the stability of the zero dynamics is not determined"
    return level, text


def _zero_dynamics_json(a) -> dict:
    eq = a.zero_dynamics_equilibrium
    return {"dimension": a.zero_dynamics_dimension,
            "zeros": None if a.zeros is None else _complex_list(a.zeros),
            "minimum_phase": a.minimum_phase,
            "equilibrium": None if eq is None else {"x": _vector(eq[0]), "u": _vector(eq[1])},
            "note": a.zero_dynamics_note}


def _bracket_label(k: int, j: int) -> str:
    g = f"g_{j + 1}"
    return g if k == 0 else (f"ad_f {g}" if k == 1 else f"ad_f^{k} {g}")


def mimo_check_json(result: CheckResult) -> dict:
    """The ``check --json`` document of a plant of several inputs (the contract's MIMO form)."""
    a = result.analysis
    p = result.plant
    _, verdict = _mimo_verdict(result)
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
        "relative_degree": None if a.relative_degrees is None else list(a.relative_degrees),
        "controllable": a.controllable,
        "involutive": a.involutive,
        "input_state_linearizable": a.input_state_linearizable,
        "lie_derivatives": [[str(e) for e in lf] for lf in a.output_lie_derivatives],
        "decoupling": None if dec is None else [[str(dec[i, j]) for j in range(m)] for i in range(m)],
        "decoupling_at_x0": None if dec0 is None else [_vector(row) for row in dec0],
        "decoupling_determinant": None if a.decoupling_determinant is None else str(a.decoupling_determinant),
        "decoupling_rank": a.decoupling_rank,
        "singular_set": list(a.singular_set),
        "brackets": [{"field": _bracket_label(i // m, i % m), "value": [str(e) for e in b]}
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
        "verdict": verdict,
        "notes": list(a.notes) + list(result.notes),
        "warnings": list(result.warnings),
    }


def _matrix_lines(rows) -> list[str]:
    """Rows of a matrix as aligned text, one line per row."""
    cells = [[str(c) for c in row] for row in rows]
    if not cells:
        return []
    widths = [max(len(r[j]) for r in cells) for j in range(len(cells[0]))]
    return ["[" + ", ".join(c.ljust(w) for c, w in zip(r, widths)) + "]" for r in cells]


def mimo_check_renderables(result: CheckResult) -> list:
    """Rich renderables of the ``check`` report of a plant of several inputs."""
    from rich.markup import escape
    from rich.panel import Panel
    from rich.table import Table
    from rich.text import Text
    a = result.analysis
    p = result.plant
    m = p.m
    t = Table(title=escape(f"dtnmpc check: {p.name}"), show_header=False, title_justify="left")
    t.add_column("item", style="bold")
    t.add_column("value", overflow="fold")
    t.add_row("file", escape(p.file))
    t.add_row("states", escape(", ".join(p.state_names) + f"  (n = {p.n})"))
    t.add_row("inputs", escape(", ".join(p.input_names) + f"  (m = {m})"))
    t.add_row("outputs", escape("; ".join(f"{o} = {h}" for o, h in zip(p.output_names, p.outputs))))
    rd = ("not defined" if a.relative_degrees is None else
          "[" + ", ".join(str(r) for r in a.relative_degrees) + f"]  (sum {sum(a.relative_degrees)} of n = {p.n})")
    t.add_row("relative degrees", escape(rd))
    dec = a.decoupling_matrix
    if dec is None:
        t.add_row("decoupling matrix A(x)", "-")
    else:
        t.add_row("decoupling matrix A(x)", escape("\n".join(
            _matrix_lines([[dec[i, j] for j in range(m)] for i in range(m)]))))
        if a.decoupling_matrix_at_x0 is not None:
            t.add_row("A(x0)", escape("\n".join(_matrix_lines(
                [[f"{v:.6g}" for v in _vector(row)] for row in a.decoupling_matrix_at_x0]))))
        else:
            t.add_row("A(x0)", "cannot be evaluated at x0")
        t.add_row("det A(x)", escape("not computed" if a.decoupling_determinant is None
                                     else str(a.decoupling_determinant)))
        t.add_row("det A vanishes where", escape("; ".join(a.singular_set)) or (
            "everywhere (rank " + str(a.decoupling_rank) + f" < {m})" if a.decoupling_rank is not None
            and a.decoupling_rank < m else "nowhere found"))
    rank = "" if a.controllability_rank is None else f"  (rank {a.controllability_rank} of {p.n})"
    t.add_row("controllable", _yes(a.controllable) + rank)
    if a.distribution_ranks:
        dist = []
        for i, r in enumerate(a.distribution_ranks):
            extra = []
            if i < len(a.distribution_involutive):
                extra.append("involutive" if a.distribution_involutive[i] else
                             "not involutive" if a.distribution_involutive[i] is False else "involutivity ?")
            c = a.distribution_constant_rank[i] if i < len(a.distribution_constant_rank) else None
            if c is False:
                extra.append("rank not constant near x0")
            dist.append(f"G_{i}: rank {'?' if r is None else r}" + (f" ({', '.join(extra)})" if extra else ""))
        t.add_row("distributions G_i", escape("; ".join(dist)))
    t.add_row("involutive", _yes(a.involutive))
    t.add_row("input-state linearisable", _yes(a.input_state_linearizable))
    zd = a.zero_dynamics_dimension
    if zd is None:
        t.add_row("zero dynamics", "-")
    elif zd == 0:
        t.add_row("zero dynamics", "none (sum rho_i = n)")
    else:
        colour = "red" if a.minimum_phase is False else "green" if a.minimum_phase else "yellow"
        t.add_row("zero dynamics", f"dimension {zd}: [{colour}]{escape(a.zero_dynamics_note)}[/]")
    level, verdict = _mimo_verdict(result)
    shown = {"failed": "[red]FAILED", "unstable": "[red]UNSTABLE", "ok": "[green]OK"}.get(level, "[yellow]NOT DECIDED")
    t.add_row("verdict", f"{shown}: {escape(verdict)}[/]")
    parts: list = [t]

    d = Text()
    d.append("Lie derivatives\n", style="bold")
    for i, lf in enumerate(a.output_lie_derivatives):
        name = p.output_names[i]
        for k, e in enumerate(lf):
            d.append(f"  L_f^{k} h_{i + 1} = {e}\n" if k else f"  h_{i + 1} ({name}) = {e}\n")
    if dec is not None:
        d.append("Decoupling matrix A(x), entry (i, j) = L_gj L_f^(rho_i - 1) h_i\n", style="bold")
        for line in _matrix_lines([[dec[i, j] for j in range(m)] for i in range(m)]):
            d.append(f"  {line}\n")
    d.append("Iterated Lie brackets (ad_f g_j = [f, g_j] = (dg_j/dx) f - (df/dx) g_j)\n", style="bold")
    for i, b in enumerate(a.brackets):
        d.append(f"  {_bracket_label(i // m, i % m)} = [{', '.join(str(e) for e in b)}]\n")
    parts.append(Panel(d, title="derivations", title_align="left"))
    notes = [escape(n) for n in (*a.notes, *result.notes)]
    if notes:
        parts.append(Text.from_markup("\n".join(f"- {n}" for n in notes)))
    return parts
