"""Rich renderables of every command: tables, the derivations, notes. Nothing here prints.

The command line prints what these return (warnings are not among them: it
prints them on stderr). Text from the plant file or the command line (names,
units, paths, messages) is escaped, never read as rich markup. Every table
with the controllers side by side is built by :func:`controller_table`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from rich.console import Group
from rich.markup import escape as _markup_escape
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from ..controllers import controller, controller_label, has_virtual_input
from ..controllers.law import DtnmpcDesign
from ..controllers.weighting import describe_error_polynomial
from ..formatting import (
    clean_number,
    clean_vector,
    format_complex,
    format_modulus,
    format_number,
    format_vector,
    visible,
)
from ..metrics import INPUT_METRIC_NAMES, METRIC_NAMES, OUTPUT_METRIC_NAMES, no_step
from ..symbolic import TIME
from .documents import bracket_label, channel_metrics_json, input_metrics_json, mimo_verdict, siso_verdict, u0_value
from .tables import METRIC_LABELS, display_status, metric_cell, metric_label, metric_rows

if TYPE_CHECKING:  # annotations only
    from ..pipeline import CheckResult, SimulationResult

__all__ = ["escape", "controller_table", "check_renderables", "simulate_renderables", "montecarlo_renderables",
           "basin_renderables", "tune_renderables", "reproduce_renderables", "mimo_check_renderables"]


def escape(text) -> str:
    """User text for a rich table: control characters shown as ``\\xHH``
    (:func:`~dtnmpc_cli.formatting.visible`), then markup escaped."""
    return _markup_escape(visible(str(text)))


def controller_table(title: str, first_column: str, controllers) -> Table:
    """A table with a bold row-label column, then one right-aligned column per controller.

    Parameters
    ----------
    title : str
        Already escaped where it holds user text.
    first_column : str
        The header of the row labels.
    controllers : sequence of str
        ``"dtnmpc"`` / ``"flc"``, one column each (:func:`~dtnmpc_cli.controllers.controller_label`).
    """
    t = Table(title=title, title_justify="left")
    t.add_column(first_column, style="bold")
    for name in controllers:
        t.add_column(controller_label(name), justify="right")
    return t


def _yes(v) -> str:
    if v is None:
        return "[yellow]not determined[/]"
    return "[green]yes[/]" if v else "[red]no[/]"


def _check_table(p) -> Table:
    """The ``check`` table of any plant, with its first rows: the file and the states."""
    t = Table(title=escape(f"dtnmpc check: {p.name}"), show_header=False, title_justify="left")
    t.add_column("item", style="bold")
    t.add_column("value", overflow="fold")
    t.add_row("file", escape(p.file))
    t.add_row("states", escape(", ".join(p.state_names) + f"  (n = {p.n})"))
    return t


def check_renderables(result) -> list:
    """Rich renderables of the ``check`` report: a summary table, then the derivations.

    Warnings are not among them: the command line prints ``result.warnings`` on stderr.
    """
    if result.plant.is_mimo:
        return mimo_check_renderables(result)
    a = result.analysis
    p = result.plant
    t = _check_table(p)
    t.add_row("input / output", escape(f"{p.input_name} / y = {a.plant.h}"))
    t.add_row("relative degree", "not defined" if a.relative_degree is None else str(a.relative_degree))
    t.add_row("decoupling L_g L_f^(rho-1) h", escape("-" if a.decoupling_term is None else
              f"{a.decoupling_term}  (= {clean_number(a.decoupling_at_x0):.6g} at x0)"
              if clean_number(a.decoupling_at_x0) is not None else str(a.decoupling_term)))
    t.add_row("vanishes where", escape("; ".join(a.singular_set)) or "nowhere found")
    rank = "" if a.controllability_rank is None else f"  (rank {a.controllability_rank} of {p.n})"
    t.add_row("controllable", _yes(a.controllable) + rank)
    t.add_row("involutive", _yes(a.involutive))
    t.add_row("input-state linearisable", _yes(a.input_state_linearizable))
    _stability_rows(t, result.stability)
    t.add_row("verdict", _verdict_markup(*siso_verdict(result)))
    parts: list = [t]
    if a.zero_dynamics_dimension:
        # rho < n only, on a line of its own below the table (whose width stays what it was)
        parts.append(Text.from_markup("zero dynamics: " + _zero_dynamics_markup(a, "rho = n")))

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
    for law in result.laws.values():
        det = law.design.as_dict()
        if isinstance(law.design, DtnmpcDesign):
            d.append("DT-NMPC design (eqs. 9, 16-20)\n", style="bold")
            d.append(f"  T_y = {format_vector(det['T_y'], clean=True)}\n")
            d.append(f"  T_hat ({_WEIGHTING_FORMULA.get(det.get('weighting', 'paper'), '')}) =\n")
            for row in det["T_hat"]:
                d.append(f"    {format_vector(row, clean=True)}\n")
            d.append("  error dynamics at lambda = 0 (row rho of T_hat; the weighting's target, not the "
                     f"loop's poles when lambda matters: see the eigenvalues): {describe_error_polynomial(det['T_hat'])}\n")
            u_d = clean_number(det["u_d"], 1.0)
            d.append(f"  R = k_h R_bar = {det['R']:.6g}, lambda = {det['lambda']:.6g}, "
                     f"H(x0) = {format_vector(det['H_at_x0'], clean=True)}, u_d = "
                     f"{'n/a' if u_d is None else format(u_d, '.6g')}"
                     f"{' (quasi-static along w(t); value at t = 0)' if det.get('u_d_quasi_static') else ''}, "
                     f"Lie derivatives: {det['lie']}\n")
        else:
            d.append("FLC design (eq. 5)\n", style="bold")
            d.append(f"  gains k_0..k_(rho-1) = {format_vector(det['gains'], clean=True)}\n")
            d.append("  poles = " + ", ".join(format_complex(complex(*z)) for z in det["poles"]) + "\n")
    parts.append(Panel(d, title="derivations", title_align="left"))
    notes = [escape(n) for n in (*a.notes, *result.notes)]
    if notes:
        parts.append(Text.from_markup("\n".join(f"- {n}" for n in notes)))
    return parts


_WEIGHTING_FORMULA = {"paper": "paper: k_h dt T_y T_y^T",
                      "integral": "integral: Gram matrix of T(s) over [0, k_h dt]",
                      "derivative": "derivative: k_h dt (T_y T_y^T + sum_k q_k T_y^(k) T_y^(k)^T)"}


def _stability_rows(t: Table, stabilities) -> None:
    """The check table's rows of each law's continuous eigenvalues and sampled max |z|."""
    for st in stabilities:
        if st.eigenvalues is None:
            t.add_row(f"eigenvalues ({st.controller})", escape(st.note))
        else:
            ev = ", ".join(format_complex(z) for z in st.eigenvalues)
            t.add_row(f"eigenvalues ({escape(st.controller)})",
                      escape(ev) + ("" if st.stable else "  [red](unstable)[/]"
                                    if st.stable is False else "  [yellow](not decided)[/]"))
        t.add_row(f"sampled |z| ({escape(st.controller)})", _sampled_cell(st.sampled))


def _sampled_cell(s, where: bool = True) -> str:
    """max |z| of the one-step map and its verdict, for the check and simulate tables."""
    if s is None or s.eigenvalues is None:
        return escape(s.note) if s is not None and where else "-"
    head = f"max {format_modulus(s.spectral_radius)}" + (f" (dt = {s.dt:g} s, {s.integrator})" if where else "")
    if s.stable is True:
        return head + "  [green](stable)[/]"
    if s.stable is False:
        return head + "  [red](unstable)[/]"
    return head + "  [yellow](not decided)[/]"


def _failures(result) -> list:
    """The lines of the runs that did not end ok (none when every run did), one renderable."""
    lines = [f"[red]{escape(r.controller)}: {escape(r.status)}[/]: {escape(r.message)}"
             for r in result.runs if r.status != "ok"]
    return [Text.from_markup("\n".join(lines))] if lines else []


def _eigenvalue_cell(st) -> str:
    """The continuous eigenvalues at the reference, marked "(not decided)" when they decide nothing
    (e.g. the unsaturated law's, where the input limits are active at the equilibrium)."""
    if st.eigenvalues is None:
        return "-"
    text = ", ".join(format_complex(z) for z in st.eigenvalues)
    return text if st.stable is not None else text + "  (not decided)"


def _verdict_markup(level: str, text: str) -> str:
    """The check table's verdict cell from a verdict (:func:`~.documents.siso_verdict`,
    :func:`~.documents.mimo_verdict`): FAILED, UNSTABLE, NOT DECIDED or OK, then the sentence."""
    shown = {"failed": "[red]FAILED", "singular": "[red]FAILED", "saturated": "[red]FAILED",
             "unstable": "[red]UNSTABLE", "ok": "[green]OK"}.get(level, "[yellow]NOT DECIDED")
    return f"{shown}: {escape(text)}[/]"


def simulate_renderables(result, command: str = "simulate") -> list:
    """A table with the controllers side by side, then the failures.

    Warnings are not among them: the command line prints ``result.warnings`` on stderr.

    Parameters
    ----------
    result : SimulationResult
    command : str
        Named in the title (``dtnmpc simulate: NAME``, ``dtnmpc report: NAME``).
    """
    p = result.plant
    if p.is_mimo:
        return _mimo_simulate_renderables(result, command)
    t = controller_table(escape(f"dtnmpc {command}: {p.name}"), "metric", [r.controller for r in result.runs])
    status_row = []
    for run in result.runs:
        shown = display_status(run)
        if run.status != "ok":
            status_row.append(f"[red]{escape(shown)}[/]")
        else:
            status_row.append(f"[green]{shown}[/]" if shown == "ok" else f"[yellow]{shown}[/]")
    t.add_row("status", *status_row)
    for label, cells in metric_rows(result):
        t.add_row(escape(label), *cells)
    t.add_row("u(0)", *[format_number(u0_value(r), ".4g", "-") for r in result.runs])
    t.add_row("eigenvalues at reference", *[_eigenvalue_cell(r.stability) for r in result.runs])
    t.add_row("sampled |z| at reference", *[_sampled_cell(r.stability.sampled, where=False)
                                            for r in result.runs])
    run0 = result.runs[0].trajectory if result.runs else None
    if run0 is not None:
        # one line per fact, no space inside a formula: a narrow table wraps between facts only
        t.caption = escape(f"dt = {run0.dt:g} s, t_final = {run0.t_final:g} s\n"
                           f"integrator {run0.integrator}\nsettling band: "
                           + ("2 % of |r-y0|" if len(run0.y) == 0 or not no_step(run0.y[0, 0], run0.r[-1, 0]) else
                              "2 % of max|y-r|\n(no step: y0 = r; overshoot not defined)")
                           + ("" if result.settings.reference_is_constant else
                              "\nthe reference varies in time:\nstep metrics describe the step to r(t_final)"))
    return [t, *_failures(result)]


def montecarlo_renderables(result) -> list:
    """Percentiles of every metric per controller (over the runs that did not fail, with their
    number n), and the share of runs that settled, did not settle or failed."""
    p = result.plant
    t = controller_table(f"dtnmpc montecarlo: {p.name}, {result.samples} samples, seed {result.seed}",
                         "metric (p5 / p50 / p95, n runs)", [s.controller for s in result.results])
    shares = [s.shares() for s in result.results]
    t.add_row("settled", *[f"{sh['settled']:.1%}" for sh in shares])
    t.add_row("not settled", *[f"{sh['not_settled']:.1%}" for sh in shares])
    t.add_row("failed", *[f"{sh['failed']:.1%}" + ("" if not s.failures() else " (" + ", ".join(
        f"{k} {v}" for k, v in s.failures().items()) + ")") for sh, s in zip(shares, result.results)])
    def add_rows(keys, unit_u, channel=None, prefix=""):
        for key in keys:
            if key == "v_max_abs" and not any(has_virtual_input(s.controller) for s in result.results):
                continue
            label = prefix + metric_label(key, unit_u, with_unit=("u_max_abs",))
            cells = []
            for s in result.results:
                q = (None if (key == "v_max_abs" and not has_virtual_input(s.controller))
                     else s.percentiles(key, channel))
                cells.append("-" if q is None else
                             f"{q['p5']:.3g} / {q['p50']:.3g} / {q['p95']:.3g}  (n={q['n']})")
            t.add_row(escape(label), *cells)

    if p.m == 1:
        add_rows(METRIC_NAMES, p.unit(p.input_name))
    else:  # several channels: each output's metrics, then each input's
        for i, name in enumerate(p.output_names):
            add_rows(OUTPUT_METRIC_NAMES, "", i, f"{name}: ")
        for j, name in enumerate(p.input_names):
            add_rows(INPUT_METRIC_NAMES, p.unit(name), j, f"{name}: ")
    failed = any(s.shares()["failed"] > 0 for s in result.results)
    t.caption = escape("varied: " + "; ".join(v.describe() for v in result.varies) + f"; backend: {result.backend}; "
                       "percentiles over the runs that did not fail and define each metric"
                       + (" (failed runs are left out: see the failed row)" if failed else ""))
    return [t]


def basin_renderables(result) -> list:
    """A rich table: per controller the shares, the failure words and the settling-time percentiles."""
    p = result.plant
    grid = " x ".join(f"{a.state} in [{a.values[0]:.4g}, {a.values[-1]:.4g}] ({len(a.values)})"
                      for a in result.axes)
    t = controller_table(f"dtnmpc basin: {p.name}, {grid}, {result.cells} cells", "cells",
                         [r.controller for r in result.results])
    rows = {"settled": "settled", "not_settled": "not settled", "failed": "failed"}
    for key, label in rows.items():
        t.add_row(label, *[f"{r.counts()[key]} ({r.shares()[key]:.1%})" for r in result.results])
    from ..batch import STATUS_NAMES  # start-up time: check and simulate never load the batch simulator
    words = [w for w in STATUS_NAMES if any(w in r.failures() for r in result.results)]
    for w in words:
        t.add_row(f"  {w}", *[str(r.failures().get(w, 0)) for r in result.results])
    qs = [r.settling_percentiles() for r in result.results]
    t.add_row("settling time p5 / p50 / p95, s",
              *["-" if q is None else f"{q['p5']:.3g} / {q['p50']:.3g} / {q['p95']:.3g}" for q in qs])
    t.add_row("  over n settled cells", *["0" if q is None else f"n = {q['n']}" for q in qs])
    others = [f"{s} = {result.x0[i]:.4g}" for i, s in enumerate(p.state_names)
              if i not in {a.index for a in result.axes}]
    t.caption = (f"t_final {result.t_final:g} s; " + (f"other states at x0: {', '.join(others)}; " if others else "")
                 + "settled: status ok and within the 2 % band to the end; "
                 f"percentiles over the settled cells; backend: {result.backend}")
    return [t]


_SPEC_WORDS = {"settling_time_s": ("settling time", "s"), "overshoot_pct": ("overshoot", "%"),
               "u_max_abs": ("max |u|", "")}
#: The rows of a tune table: the spec metrics, then rise time and IAE (as simulate labels them).
_TUNE_ROWS = ("settling_time_s", "overshoot_pct", "u_max_abs", "rise_time_s", "iae")


def _input_unit(plant) -> str:
    """The unit of u for a tune table: the input's, or the inputs' common one ("" when they differ)."""
    units = {plant.unit(name) for name in plant.input_names}
    return units.pop() if len(units) == 1 else ""


def _spec_text(key: str, limit: float, unit_u: str) -> str:
    """``settling time <= 3 s``: a spec with its unit (u's for max |u|, none when it is not known)."""
    word, unit = _SPEC_WORDS.get(key, (key, ""))
    unit = unit_u if key == "u_max_abs" else unit
    return f"{word} <= {limit:g}" + (f" {unit}" if unit else "")


def _fmt_tuning(t: dict | None) -> str:
    if t is None:
        return "-"
    return ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}" for k, v in t.items())


def _meets_word(v) -> str:
    return {True: "[green]meets[/]", False: "[red]misses[/]"}.get(v, "-")


def _miss_lines(misses, plant, unit_u: str, prefix: str = "misses") -> list[str]:
    """One line per missed spec: the spec with its unit, the value and by how much (plain text)."""
    lines = []
    for m in misses:
        channel = m.get("channel")
        unit = plant.unit(channel) if channel and m["spec"] == "u_max_abs" else unit_u
        spec = _spec_text(m["spec"], m["limit"], unit) if m["spec"] in _SPEC_WORDS else f"{m['spec']} <= {m['limit']:g}"
        where = f" ({channel})" if channel else ""
        if m["value"] is None:
            lines.append(f"{prefix} {spec}{where}: not defined (did not settle / failed)")
        else:
            lines.append(f"{prefix} {spec}{where}: {m['value']:.4g} (by {m['by']:.3g})")
    return lines


def _check_name(ver: dict) -> str:
    """The accurate re-run's integrator (its column's name)."""
    return str(ver.get("integrator") or "accurate")


def _check_tuning_cell(ver: dict) -> str:
    """The re-run's cell of the tuning row: the same tuning, at its dt."""
    dt = ver.get("dt")
    return "same" if dt is None else f"same, dt = {dt:g} s"


def _validation_line(v: dict, unit_u: str) -> str:
    """The validation of a robust tuning on fresh plants, in one sentence (plain text)."""
    from ..studies.tuning import SPEC_KEYS  # start-up time: only tune loads the study
    p95 = v.get("p95") or {}
    parts = []
    for k in SPEC_KEYS:
        word, unit = _SPEC_WORDS[k]
        unit = unit_u if k == "u_max_abs" else unit
        value = p95.get(k)
        parts.append(f"{word} {metric_cell(value, k)}" + (f" {unit}" if unit and value is not None else ""))
    failed = f"; {v['failed']} runs failed" if v.get("failed") else ""
    def pct(key: str) -> str:
        x = v.get(key)
        return "-" if x is None else f"{100 * x:.4g} %"

    seed = "" if v.get("seed") is None else f" (seed {v['seed']})"
    return (f"validated on {v.get('samples', '?')} fresh plants{seed}: {pct('share_meeting_specs')} "
            f"meet every spec (95 % lower bound {pct('share_lower_95')}), p95 " + ", ".join(parts)
            + failed + (": meets the specs" if v.get("meets_specs") else ": misses the specs"))


def tune_renderables(outcome) -> list:
    """Rich renderables: per controller, the best tuning beside the file's (and its accurate re-run), the misses,
    the validation on fresh plants, the Pareto set. Rows and units as ``simulate`` labels them."""
    from ..studies.tuning import SPEC_KEYS, worst_case_metrics  # start-up time: only tune loads the study
    parts: list = []
    plant = outcome.plant
    unit_u = _input_unit(plant)
    specs = outcome.specs.as_dict()
    spec_line = ", ".join(_spec_text(k, v, unit_u) for k, v in specs.items())
    parts.append(Text(f"dtnmpc tune: {outcome.plant.name}; specs: {spec_line or 'none'}; "
                      f"least IAE among the tunings meeting them with a stable sampled-data loop"))
    if outcome.robust:
        parts.append(Text(f"robust: the specs at the 95th percentile over {outcome.robust['samples']} plants "
                          f"({'; '.join(outcome.robust['vary'])}), every run must succeed"))
    mimo = outcome.plant.m > 1
    if mimo:
        parts.append(Text("every spec holds on every channel: the rows show the worst channel (the largest "
                          "settling time, overshoot, rise time and max |u|; IAE summed over the outputs)"))

    def label(key: str) -> str:
        if key == "iae" and mimo:
            return "IAE (sum)"
        return ("worst " if mimo else "") + metric_label(key, unit_u, with_unit=("u_max_abs",))

    def cell(metrics, key: str) -> str:
        return "-" if metrics is None else metric_cell(metrics.get(key), key)

    for r in outcome.results:
        head = "[green]meets every spec[/]" if r.feasible else "[red]no tuning meets every spec[/]"
        ver = r.verification
        t = Table(title=f"{r.controller}: {head} ({r.evaluated} loops)", title_justify="left")
        t.add_column("")
        t.add_column("tuned" if r.feasible else "nearest")
        t.add_column("file's current")
        if ver is not None:
            t.add_column(escape(f"{_check_name(ver)} check"))
        extra = [""] if ver is not None else []
        vm = None if ver is None else worst_case_metrics(ver.get("metrics"))
        t.add_row("tuning", escape(_fmt_tuning(r.tuning)), escape(_fmt_tuning(r.current["tuning"])),
                  *([_check_tuning_cell(ver)] if ver is not None else []))
        cm, rm = worst_case_metrics(r.current["metrics"]), worst_case_metrics(r.metrics)
        for key in _TUNE_ROWS:
            t.add_row(escape(label(key)), cell(rm, key), cell(cm, key), *([cell(vm, key)] if ver is not None else []))
        if mimo and r.metrics is not None:  # each channel's values of the tuned (or nearest) loop
            for name, vals in r.metrics.items():
                if name != "input_metrics":
                    t.add_row(f"  {escape(name)}: settling s / overshoot % / IAE",
                              " / ".join(metric_cell(vals.get(k), k) for k in ("settling_time_s", "overshoot_pct", "iae")),
                              "", *extra)
            for name, vals in r.metrics["input_metrics"].items():
                t.add_row("  " + escape(f"{name}: {metric_label('u_max_abs', plant.unit(name))}"),
                          metric_cell(vals.get("u_max_abs"), "u_max_abs"), "", *extra)
        if r.robust is not None:
            for key in SPEC_KEYS:
                t.add_row(escape("p95 " + metric_label(key, unit_u, with_unit=("u_max_abs",))),
                          metric_cell(r.robust["p95"].get(key), key), "", *extra)
        t.add_row("sampled loop", _stable_word(r.stability.get("sampled_stable")),
                  _stable_word(r.current.get("sampled_stable")), *extra)
        if ver is not None:
            t.add_row("specs", _meets_word(r.feasible), _meets_word(r.current.get("feasible")),
                      _meets_word(ver.get("meets_specs")))
        parts.append(t)
        lines = _miss_lines(r.misses, plant, unit_u)
        if ver is not None:
            lines += _miss_lines(ver.get("misses") or [], plant, unit_u, f"{_check_name(ver)} check misses")
            if ver.get("checked"):
                lines.append(f"{_check_name(ver)} check: {ver['checked']} candidate(s) re-run")
        if r.validation is not None:
            lines.append(_validation_line(r.validation, unit_u))
            lines += _miss_lines(r.validation.get("misses") or [], plant, unit_u, "validation misses")
        if r.note:
            lines.append(r.note)
        if lines:
            parts.append(Text("\n".join(f"  {s}" for s in lines)))
        if r.pareto:
            parts.append(_pareto_table(r, unit_u, worst_case_metrics))
    return parts


#: The Pareto table's column headers.
_PARETO_HEADERS = {"settling_time_s": "settling, s", "u_max_abs": "max |u|", "overshoot_pct": "overshoot, %",
                   "iae": "IAE"}


def _pareto_table(r, unit_u: str, worst_case_metrics) -> Table:
    """The Pareto points of one result, with each point's accurate re-run (meets / misses) when it has one."""
    p = Table(title=f"{r.controller}: Pareto set (settling time against max |u| at the overshoot spec)",
              title_justify="left")
    keys = ("settling_time_s", "u_max_abs", "overshoot_pct", "iae")
    checks = [e.get("verification") for e in r.pareto]
    integrators = {_check_name(v) for v in checks if v}
    p.add_column("tuning")
    for key in keys:  # short headers (simulate's labels would squeeze the tunings), with units
        p.add_column(escape(_PARETO_HEADERS[key] + (f", {unit_u}" if key == "u_max_abs" and unit_u else "")))
    if integrators:
        p.add_column(escape(integrators.pop() if len(integrators) == 1 else "check"))
    for e, v in zip(r.pareto, checks):
        m = worst_case_metrics(e["metrics"])
        assert m is not None  # a Pareto point always carries its metrics
        row = [escape(_fmt_tuning(e["tuning"])), *[metric_cell(m.get(k), k) for k in keys]]
        if len(p.columns) > len(row):
            row.append("-" if not v else _meets_word(v.get("meets_specs")))
        p.add_row(*row)
    return p


def _stable_word(v) -> str:
    return {True: "stable", False: "[red]unstable[/]", None: "[yellow]not decided[/]"}[v]


def reproduce_renderables(tables) -> list:
    """Rich tables (paper, measured, difference) with the explanations as numbered notes below."""
    from ..reproduce import METRIC_TITLES, UNITS  # start-up time: only reproduce loads the study
    out = []
    for t in tables:
        tab = Table(title=f"{t.table}: {t.title}, {t.plant_file}", title_justify="left")
        tab.add_column("controller")
        tab.add_column("metric")
        tab.add_column("paper", justify="right")
        tab.add_column("measured", justify="right")
        tab.add_column("difference", justify="right")
        tab.add_column("why")
        notes: list[str] = []
        for r in t.rows:
            unit = UNITS[r.metric] or t.unit_u
            measured = format_number(r.measured, ".4g", "not settled")
            diff = format_number(r.difference, "+.3g", "-")
            if r.small:
                why = "[green]small[/]"
            else:
                if r.explanation not in notes:
                    notes.append(r.explanation)
                why = f"[yellow]see ({notes.index(r.explanation) + 1})[/]"
            tab.add_row(controller_label(r.controller),
                        f"{METRIC_TITLES[r.metric]}{', ' + unit if unit else ''}",
                        f"{r.paper:g}", measured, diff, why)
        text = Text()
        for i, n in enumerate(notes, start=1):
            text.append(f"({i}) ", style="yellow")
            text.append(n + "\n")
        text.append("; ".join(t.notes) + "\n", style="dim")
        out.append(Group(tab, text))
    return out


def _matrix_lines(rows) -> list[str]:
    """Rows of a matrix as aligned text, one line per row."""
    cells = [[str(c) for c in row] for row in rows]
    if not cells:
        return []
    widths = [max(len(r[j]) for r in cells) for j in range(len(cells[0]))]
    return ["[" + ", ".join(c.ljust(w) for c, w in zip(r, widths)) + "]" for r in cells]


def _zero_dynamics_markup(a, no_zero_dynamics: str) -> str:
    """What ``check`` says of the zero dynamics: dimension and verdict, coloured by minimum phase."""
    zd = a.zero_dynamics_dimension
    if zd is None:
        return escape(a.zero_dynamics_note) if a.zero_dynamics_note else "-"
    if zd == 0:
        return f"none ({no_zero_dynamics})"
    colour = "red" if a.minimum_phase is False else "green" if a.minimum_phase else "yellow"
    return f"dimension {zd}: [{colour}]{escape(a.zero_dynamics_note)}[/]"


def mimo_check_renderables(result: CheckResult) -> list:
    """Rich renderables of the ``check`` report of a plant of several inputs."""
    a = result.analysis
    p = result.plant
    m = p.m
    t = _check_table(p)
    t.add_row("inputs", escape(", ".join(p.input_names) + f"  (m = {m})"))
    t.add_row("outputs", escape("; ".join(f"{o} = {h}" for o, h in zip(p.output_names, p.outputs))))
    if a.relative_degrees is None:
        rd = "not defined"
    elif a.vector_relative_degree is None:
        rd = ("not defined: A(x) is singular at every state (its rows are at degrees ["
              + ", ".join(str(r) for r in a.relative_degrees) + "])")
    else:
        rd = "[" + ", ".join(str(r) for r in a.relative_degrees) + f"]  (sum {sum(a.relative_degrees)} of n = {p.n})"
    t.add_row("relative degrees", escape(rd))
    dec = a.decoupling_matrix
    if dec is None:
        t.add_row("decoupling matrix A(x)", "-")
    else:
        t.add_row("decoupling matrix A(x)", escape("\n".join(
            _matrix_lines([[dec[i, j] for j in range(m)] for i in range(m)]))))
        if a.decoupling_matrix_at_x0 is not None:
            t.add_row("A(x0)", escape("\n".join(_matrix_lines(
                [[f"{v:.6g}" for v in clean_vector(row)] for row in a.decoupling_matrix_at_x0]))))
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
    t.add_row("zero dynamics", _zero_dynamics_markup(a, "sum rho_i = n"))
    _stability_rows(t, result.stability)
    t.add_row("verdict", _verdict_markup(*mimo_verdict(result)))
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
        d.append(f"  {bracket_label(i // m, i % m)} = [{', '.join(str(e) for e in b)}]\n")
    _mimo_design_lines(d, result)
    parts.append(Panel(d, title="derivations", title_align="left"))
    notes = [escape(n) for n in (*a.notes, *result.notes)]
    if notes:
        parts.append(Text.from_markup("\n".join(f"- {n}" for n in notes)))
    return parts


def _mimo_design_lines(d: Text, result: CheckResult) -> None:
    """Each designed law of a plant of several inputs, output by output (as ``check --json``'s ``controllers``)."""
    p = result.plant
    for law in result.laws.values():
        det = law.design.as_dict()
        if isinstance(law.design, DtnmpcDesign):
            d.append("DT-NMPC design (eqs. 9, 16-20; T_hat block diagonal, one block per output)\n", style="bold")
            for i, out in enumerate(p.output_names):
                t_hat = np.asarray(det["T_hat"][i], dtype=float)
                d.append(f"  output {out}: T_y = {format_vector(det['T_y'][i], clean=True)}, row rho of T_hat "
                         f"({_WEIGHTING_FORMULA.get(det.get('weighting', 'paper'), '')}) = "
                         f"{format_vector(t_hat[-1], clean=True)}\n")
                d.append(f"    error dynamics at lambda = 0 (the weighting's target, not the loop's poles when "
                         f"lambda matters): {describe_error_polynomial(t_hat)}\n")
            u_d = det["u_d"]
            u_d_text = "n/a" if u_d is None else format_vector(u_d, clean=True)
            d.append(f"  R = k_h R_bar = {format_vector(det['R'], clean=True)}, lambda = {det['lambda']:.6g}, "
                     f"Lie derivatives: {det['lie']}\n")
            d.append(f"  u_d = {u_d_text}"
                     f"{' (quasi-static along w(t); value at t = 0)' if det.get('u_d_quasi_static') else ''}\n")
            if det.get("H_at_x0") is not None:
                d.append("  H(x0) =\n")
                for row in det["H_at_x0"]:
                    d.append(f"    {format_vector(row, clean=True)}\n")
        else:
            d.append("FLC design (eq. 5, per output: v_i = w_i^(rho_i) - sum_k k_ik e_i^(k))\n", style="bold")
            for i, out in enumerate(p.output_names):
                d.append(f"  output {out}: gains k_0..k_(rho-1) = {format_vector(det['gains'][i], clean=True)}, "
                         "poles = " + ", ".join(format_complex(complex(*z)) for z in det["poles"][i]) + "\n")


def _mimo_simulate_renderables(result: SimulationResult, command: str) -> list:
    """The simulate table of a plant of several inputs: per output, then per input, controllers side by side."""
    p = result.plant
    t = Table(title=escape(f"dtnmpc {command}: {p.name}"), title_justify="left")
    t.add_column("metric", style="bold")
    for run in result.runs:
        t.add_column(controller(run.controller).label, justify="right")
    t.add_row("status", *[(f"[green]{s}[/]" if s == "ok" else f"[yellow]{s}[/]" if r.status == "ok"
                           else f"[red]{escape(s)}[/]") for r in result.runs for s in [display_status(r)]])
    docs = [channel_metrics_json(r) for r in result.runs]
    for i, name in enumerate(p.output_names):
        unit = p.unit(name)
        varies = result.settings.references[i].has(TIME)  # its step metrics are to r_i(t_final), and say so
        t.add_row(f"[bold]output {escape(name)}[/]" + (f" ({escape(unit)})" if unit else ""), *[""] * len(result.runs))
        for key in OUTPUT_METRIC_NAMES:
            if key == "v_max_abs" and not any(controller(r.controller).virtual_input for r in result.runs):
                continue
            cells = [metric_cell(d[name].get(key), key) if key in d[name] else "-" for d in docs]
            t.add_row("  " + escape(metric_label(key, reference_varies=varies, unit_y=unit)), *cells)
    inputs = [input_metrics_json(r) for r in result.runs]
    for j, name in enumerate(p.input_names):
        unit = p.unit(name)
        t.add_row(f"[bold]input {escape(name)}[/]" + (f" ({escape(unit)})" if unit else ""), *[""] * len(result.runs))
        for key in INPUT_METRIC_NAMES:
            t.add_row("  " + escape(METRIC_LABELS[key]), *[metric_cell(d[name][key], key) for d in inputs])
        t.add_row("  u(0)", *["-" if u0_value(r) is None else f"{u0_value(r)[j]:.4g}" for r in result.runs])
    t.add_row("eigenvalues at reference", *[_eigenvalue_cell(r.stability) for r in result.runs])
    t.add_row("sampled |z| at reference", *[_sampled_cell(r.stability.sampled, where=False)
                                            for r in result.runs])
    t.add_row("stability note", *[escape(r.stability.note or "none") for r in result.runs])
    run0 = result.runs[0].trajectory if result.runs else None
    if run0 is not None:
        t.caption = escape(f"dt = {run0.dt:g} s, t_final = {run0.t_final:g} s\nintegrator {run0.integrator}\n"
                           "settling band: 2 % of each output's step")
    return [t, *_failures(result)]
