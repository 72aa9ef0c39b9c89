"""Tables as text: the metrics rows shared by the terminal and Markdown, CSV and Markdown text.

Numbers in the metrics tables and the metrics CSV go through
:func:`~dtnmpc_cli.formatting.clean_metrics` (no representation noise);
trajectory, scenario and cell CSVs keep every sample exactly (``repr``, they
round-trip). User text in Markdown is made literal (:func:`md_text`).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np

from ..controllers import controller_label, has_virtual_input
from ..formatting import clean_metrics, format_number
from ..metrics import INPUT_METRIC_NAMES, METRIC_NAMES, OUTPUT_METRIC_NAMES, STEP_METRIC_NAMES, no_step
from .documents import channel_metrics_json, input_metrics_json

if TYPE_CHECKING:  # annotations only
    from ..simulate import Trajectory

__all__ = ["METRIC_LABELS", "metric_label", "metric_rows", "metric_cells", "metric_cell", "display_status", "trajectory_csv",
           "metrics_csv", "metrics_markdown", "md_text", "summary_markdown", "scenario_rows", "scenarios_csv",
           "csv_columns", "cells_csv"]

#: Row labels of the metrics, by metric name.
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


def metric_label(key: str, unit_u: str = "", reference_varies: bool = False,
                 with_unit: tuple[str, ...] = ("u_max_abs", "du_max_abs"), unit_y: str = "") -> str:
    """A metric's row label (:data:`METRIC_LABELS`), with the unit of u on the metrics in ``with_unit``
    and, given the output's unit ``unit_y``, the error metrics' units (IAE in y s, ISE in y^2 s, the
    steady-state and RMS errors in y); step metrics say so when the reference varies in time."""
    label = METRIC_LABELS[key]
    if key in with_unit and unit_u:
        label += f", {unit_u}"
    error_units = {"iae": f"{unit_y} s", "ise": f"{unit_y}^2 s", "steady_state_error": unit_y, "rms_error": unit_y}
    if unit_y and key in error_units:
        label += f", {error_units[key]}"
    if reference_varies and key in STEP_METRIC_NAMES:
        label = "step " + label + " (to r(t_final))"
    return label


def metric_rows(result) -> list[tuple[str, list[str]]]:
    """The metrics table of a simulation, as plain text: ``(label, cells)`` per metric.

    The one table builder behind the terminal's and the Markdown summary's metrics
    (each escapes the label for its medium): one cell per run, side by side; a
    metric a controller does not define (max |v| of DT-NMPC) is ``-``; the max |v|
    row only when an FLC run is among them.
    """
    p = result.plant
    unit_u = p.unit(p.input_name)
    rows = []
    for key in METRIC_NAMES:
        if key == "v_max_abs" and not any(has_virtual_input(r.controller) for r in result.runs):
            continue
        rows.append((metric_label(key, unit_u, not result.settings.reference_is_constant, unit_y=p.unit("y")),
                     metric_cells(result, key)))
    return rows


def metric_cell(v, key: str) -> str:
    """One metric's value as a table cell: 4 significant digits, "not settled" for a settling time
    that is not defined, "-" for another value that is not."""
    return format_number(v, ".4g", "not settled" if key == "settling_time_s" else "-")


def metric_cells(result, key: str) -> list[str]:
    """One metric's cells, one per run, formatted for a table ("-" where it does not apply)."""
    cells = []
    for run in result.runs:
        if key == "v_max_abs" and not has_virtual_input(run.controller):
            cells.append("-")
            continue
        v = getattr(run.metrics, key)
        cells.append(metric_cell(v if v is None else clean_metrics({key: v}, run.trajectory.channel(0))[key], key))
    return cells


def display_status(run) -> str:
    """A run's status for people: "ok (not settled)" when it ran to the end without settling.

    The JSON and CSV keep the contract's word (``ok`` or a failure word); a reader of a
    table takes "ok" for "the loop worked", which a run that never entered its 2 % band
    did not show.
    """
    if run.status == "ok" and not run.settled:
        return "ok (not settled)"
    return run.status


def trajectory_csv(traj: Trajectory, output_names=None, input_names=None) -> str:
    """CSV text: t, y, r, u, each state by name, and v for FLC.

    For several outputs and inputs (``traj.y`` of shape (K + 1, m), m > 1): t, then
    y_NAME and r_NAME per output, u_NAME per input, the states, and v_NAME per output
    for FLC (names: the arguments, default the trajectory's). A state named as one of
    the other columns (a velocity ``v``, a state ``r``) gets ``state_`` prefixed, as often
    as needed to be distinct, in both controllers' files alike (``v`` counts as taken
    for DT-NMPC too), so that a reader by column name never reads the wrong one.
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    flc = has_virtual_input(traj.controller)
    if traj.m > 1:
        outs = list(traj.output_names if output_names is None else output_names)
        ins = list(traj.input_names if input_names is None else input_names)
        y_cols, r_cols, v_cols = ([f"{s}_{o}" for o in outs] for s in "yrv")
        u_cols = [f"u_{i}" for i in ins]
    else:
        y_cols, r_cols, u_cols, v_cols = ["y"], ["r"], ["u"], ["v"]
    w.writerow(["t", *y_cols, *r_cols, *u_cols, *_distinct(traj.state_names, {"t", *y_cols, *r_cols, *u_cols, *v_cols}),
                *(v_cols if flc else [])])
    for k in range(len(traj.t)):
        row = [traj.t[k], *traj.y[k], *traj.r[k], *traj.u[k], *traj.x[k], *(traj.v[k] if flc else [])]
        w.writerow([_csv_num(v) for v in row])
    return buf.getvalue()


def _csv_num(v) -> str:
    v = float(v)
    return repr(v) if math.isfinite(v) else ""


def metrics_csv(result) -> str:
    """CSV text, one row per controller: controller, status, then each metric."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    if result.plant.is_mimo:  # one row per controller and channel (an output, or an input)
        keys = [*OUTPUT_METRIC_NAMES, *INPUT_METRIC_NAMES]
        w.writerow(["controller", "status", "channel", *keys])
        for run in result.runs:
            for name, d in [*channel_metrics_json(run).items(), *input_metrics_json(run).items()]:
                w.writerow([run.controller, run.status, name, *["" if d.get(k) is None else repr(d[k]) for k in keys]])
        return buf.getvalue()
    w.writerow(["controller", "status", *METRIC_NAMES])
    for run in result.runs:
        d = clean_metrics(run.metrics.as_dict(), run.trajectory.channel(0))
        w.writerow([run.controller, run.status, *["" if d[k] is None else repr(d[k])
                                                  for k in METRIC_NAMES]])
    return buf.getvalue()


def metrics_markdown(result) -> str:
    """The metrics table as Markdown, controllers side by side."""
    if result.plant.is_mimo:
        return _channels_markdown(result)
    names = [controller_label(r.controller) for r in result.runs]
    lines = ["| metric | " + " | ".join(names) + " |", "| --- |" + " ---: |" * len(names)]
    lines.append("| status | " + " | ".join(md_text(display_status(r)) for r in result.runs) + " |")
    for label, cells in metric_rows(result):
        lines.append(f"| {md_text(label)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


#: Characters with a meaning anywhere in Markdown, backslash-escaped in user text.
_MD_SPECIAL = set("\\`*_[]!|~")
#: ... and at the start of a line (headings, lists, quotes, setext underlines).
_MD_LINE_START = set("#+-=>")


def _channels_markdown(result) -> str:
    """The metrics of several outputs and inputs as Markdown: a row per channel and metric."""
    names = [controller_label(r.controller) for r in result.runs]
    lines = ["| channel | metric | " + " | ".join(names) + " |", "| --- | --- |" + " ---: |" * len(names)]
    lines.append("| | status | " + " | ".join(md_text(display_status(r)) for r in result.runs) + " |")
    docs = [channel_metrics_json(r) for r in result.runs]
    for name in result.plant.output_names:
        for key in OUTPUT_METRIC_NAMES:
            if any(key in d[name] for d in docs):
                lines.append(f"| {md_text(name)} | {md_text(METRIC_LABELS[key])} | "
                             + " | ".join(metric_cell(d[name].get(key), key) for d in docs) + " |")
    inputs = [input_metrics_json(r) for r in result.runs]
    for name in result.plant.input_names:
        for key in INPUT_METRIC_NAMES:
            lines.append(f"| {md_text(name)} | {md_text(METRIC_LABELS[key])} | "
                         + " | ".join(metric_cell(d[name][key], key) for d in inputs) + " |")
    return "\n".join(lines) + "\n"


def md_text(text: str) -> str:
    """User text made literal in Markdown (and HTML): no tags, links, images or emphasis.

    Control characters (NUL and the like) are dropped, ``& < >`` become HTML
    entities, Markdown punctuation is backslash-escaped, and each line break
    becomes a hard break, so the text stays one paragraph and cannot start a
    heading or a list.
    """
    # start-up time: only the Markdown summary needs these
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


def summary_markdown(result, figures: dict[str, str]) -> str:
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
                   if p.is_mimo or len(tr.y) == 0 or not no_step(tr.y[0, 0], tr.r[-1, 0]) else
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
    from urllib.parse import quote  # start-up time: only the Markdown summary needs it
    return quote(target)


def scenario_rows(result) -> Iterator[list]:
    """The rows of :func:`scenarios_csv`, header first, generated lazily (bounded memory)."""
    from ..batch import STATUS_NAMES  # start-up time: check and simulate never load the batch simulator
    plant = result.plant
    names = list(plant.parameter_names)
    columns: list[tuple[str, str, int | None]]
    if plant.m == 1:
        columns = [(k, k, None) for k in METRIC_NAMES]
    else:  # several channels: OUTPUT_METRIC for each output, INPUT_METRIC for each input
        columns = [(f"{o}_{k}", k, i) for i, o in enumerate(plant.output_names) for k in OUTPUT_METRIC_NAMES]
        columns += [(f"{u}_{k}", k, j) for j, u in enumerate(plant.input_names) for k in INPUT_METRIC_NAMES]
    yield ["sample", "controller", "status", *names, *[c[0] for c in columns]]
    for st in result.results:
        cols = [st.metrics[k] if i is None else st.metrics[k][:, i] for _, k, i in columns]
        for lo, hi, P in result.parameter_chunks():  # redrawn: the parameters are not stored
            for i in range(lo, hi):
                yield [i, st.controller, STATUS_NAMES[st.status[i]], *[repr(float(v)) for v in P[i - lo]],
                       *["" if not np.isfinite(c[i]) else repr(float(c[i])) for c in cols]]


def scenarios_csv(result) -> str:
    """Every scenario's parameters and metrics, one row per scenario and controller."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(scenario_rows(result))
    return buf.getvalue()


def _metric_keys(result) -> list[str]:
    if not result.results:
        return []
    have = result.results[0].metrics
    return [k for k in METRIC_NAMES if k in have] + [k for k in have if k not in METRIC_NAMES]


def csv_columns(result) -> list[str]:
    """The header of :func:`cells_csv`: every name distinct, whatever the states are called.

    ``index_0`` (``index_1``) is the cell's position along the first (second)
    grid, then one column per gridded state named as the state, then
    ``controller``, ``status``, ``fail_time_s`` and the metrics. A state whose
    name is one of these fixed columns gets ``state_`` prefixed (as often as
    needed to be distinct).
    """
    fixed = [f"index_{k}" for k in range(len(result.axes))]
    tail = ["controller", "status", "fail_time_s", *_metric_keys(result)]
    return [*fixed, *_distinct([a.state for a in result.axes], {*fixed, *tail}), *tail]


def _distinct(names, taken: set) -> list[str]:
    """``names`` with ``state_`` prefixed to each one in ``taken`` (or met before), until it is not."""
    taken = set(taken)
    out = []
    for name in names:
        while name in taken:
            name = "state_" + name
        taken.add(name)
        out.append(name)
    return out


def cells_csv(result) -> str:
    """Every cell: its grid indices and gridded values, then status, failure time and metrics,
    one row per controller (header: :func:`csv_columns`)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    keys = _metric_keys(result)
    w.writerow(csv_columns(result))
    X0 = result.cell_states()
    idx = list(np.ndindex(*result.shape))
    for r in result.results:
        words = r.status_words()
        for flat, cell in enumerate(idx):
            vals = [repr(float(X0[flat, a.index])) for a in result.axes]
            ft = r.fail_time[cell]
            w.writerow([*cell, *vals, r.controller, words[cell], "" if not np.isfinite(ft) else repr(float(ft)),
                        *["" if not np.isfinite(r.metrics[k][cell]) else repr(float(r.metrics[k][cell]))
                          for k in keys]])
    return buf.getvalue()
