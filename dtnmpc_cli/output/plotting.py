"""Figures. Returns matplotlib Figures and never shows them; imported lazily.

Only the commands that plot import this module. It leaves the process's
matplotlib alone: no backend is selected and no rcParams change (our style is
applied inside ``matplotlib.rc_context`` while a figure is made and saved);
:func:`response_figure` and :func:`states_figure` build plain
``matplotlib.figure.Figure`` objects that pyplot does not manage. Every text
is drawn literally (``text.parse_math`` off), so a unit or name holding ``$``
cannot be read as mathtext.
"""

from __future__ import annotations

import contextlib
import functools
import io

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.text import Text
from matplotlib.ticker import LogFormatter

from ..controllers import CONTROLLERS, controller_label
from ..formatting import format_number
from ..metrics import SETTLING_BAND, no_step

__all__ = ["response_figure", "states_figure", "montecarlo_figure", "pareto_figure", "figure_bytes", "LABELS",
           "COLORS",
           "styled"]

#: Controller name -> the label figures and legends show.
LABELS = {name: c.label for name, c in CONTROLLERS.items()}
#: Controller name -> its line colour and style in every figure (the registry's).
COLORS = {name: c.colour for name, c in CONTROLLERS.items()}
STYLES = {name: c.line_style for name, c in CONTROLLERS.items()}

#: Our style, applied only inside :func:`styled` (never to the process's rcParams).
STYLE = {
    "font.size": 10, "axes.grid": True, "grid.alpha": 0.3, "axes.spines.top": False,
    "axes.spines.right": False, "legend.framealpha": 0.9, "figure.dpi": 100,
    "text.parse_math": False, "text.usetex": False,
}


def styled(fn):
    """Run ``fn`` inside ``matplotlib.rc_context(STYLE)``."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with matplotlib.rc_context(STYLE):
            return fn(*args, **kwargs)
    return wrapper


def _label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


@styled
def response_figure(result) -> Figure:
    """The paper's layout (Figs. 3 and 6): output and reference on top, input below.

    Parameters
    ----------
    result : SimulationResult

    Returns
    -------
    matplotlib.figure.Figure
        Two axes sharing time; the 2 % settling band is shaded; the legend
        carries each controller's settling time, overshoot and max |u|.
    """
    plant = result.plant
    if plant.is_mimo:
        return _channels_response_figure(result)
    fig = Figure(figsize=(8.0, 6.0))
    ax_y, ax_u = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    uy = plant.unit("y")
    uu = plant.unit(plant.input_name)
    ref_drawn = False
    for run in result.runs:
        tr = run.trajectory
        m = run.metrics
        name = run.controller
        ch = tr.channel(0)
        if not ref_drawn and len(tr.t):
            _reference_and_band(ax_y, result.settings, ch)
            ref_drawn = True
        ts = "not settled" if m.settling_time_s is None else f"{m.settling_time_s:.2f} s"
        label = (f"{LABELS[name]}: ts {ts}, OS {format_number(m.overshoot_pct, '.2f')} %, "
                 f"max|u| {format_number(m.u_max_abs, '.3g')}{(' ' + uu) if uu else ''}")
        if run.status != "ok":
            label += f" [{run.status}]"
        ax_y.plot(tr.t, ch.y, color=COLORS[name], ls=STYLES[name], lw=1.8, label=label)
        ax_u.step(tr.t, ch.u, where="post", color=COLORS[name], ls=STYLES[name], lw=1.5,
                  label=LABELS[name])
    ax_y.set_ylabel(_label(plant.output_name, uy))
    ax_u.set_ylabel(_label(plant.input_name, uu))
    ax_u.set_xlabel("t [s]")
    ax_y.set_title(f"{plant.name}: output and reference", loc="left", fontsize=11)
    ax_u.set_title("manipulated variable", loc="left", fontsize=10)
    ax_y.legend(loc="best", fontsize=8.5)
    ax_u.legend(loc="best", fontsize=8.5)
    if result.runs:
        ax_u.set_xlim(0, max(r.trajectory.t_final for r in result.runs))
    fig.tight_layout()
    return fig


def _reference_and_band(ax, settings, ch) -> None:
    """Channel ``ch``'s reference, and its 2 % band around r(t_final) when that means something.

    A band around r(t_final) means nothing for a moving w(t); with no step each run's band
    is 2 % of its own largest excursion, so no common band is drawn.
    """
    y0, r_final = ch.y[0], ch.r[-1]
    if settings.reference_is_constant and not no_step(y0, r_final):
        band = SETTLING_BAND * abs(r_final - y0)
        ax.axhspan(r_final - band, r_final + band, color="#2e8b57", alpha=0.22, lw=0,
                   label=f"±{SETTLING_BAND:.0%} band")
    ax.plot(ch.t, ch.r, color="0.25", lw=1.2, ls=":", label="reference")


def _channels_response_figure(result) -> Figure:
    """Several outputs and inputs: one panel per output (reference and 2 % band), one per input."""
    plant = result.plant
    m = plant.m
    fig = Figure(figsize=(8.0, 2.4 * 2 * m))
    axes = fig.subplots(2 * m, 1, sharex=True)
    for i, name in enumerate(plant.output_names):
        ax = axes[i]
        unit = plant.unit(name)
        for k, run in enumerate(result.runs):
            tr = run.trajectory
            if k == 0 and len(tr.t):
                _reference_and_band(ax, result.settings, tr.channel(i))
            om = run.metrics.outputs[name]
            ts = "not settled" if om.settling_time_s is None else f"{om.settling_time_s:.2f} s"
            label = f"{LABELS[run.controller]}: ts {ts}, OS {format_number(om.overshoot_pct, '.2f')} %"
            if run.status != "ok":
                label += f" [{run.status}]"
            ax.plot(tr.t, tr.channel(i).y, color=COLORS[run.controller], ls=STYLES[run.controller], lw=1.8,
                    label=label)
        ax.set_ylabel(_label(name, unit))
        ax.set_title(f"output {name} and its reference", loc="left", fontsize=10)
        ax.legend(loc="best", fontsize=8)
    for j, name in enumerate(plant.input_names):
        ax = axes[m + j]
        unit = plant.unit(name)
        for run in result.runs:
            tr = run.trajectory
            um = run.metrics.inputs[name]["u_max_abs"]
            ax.step(tr.t, tr.channel(j).u, where="post", color=COLORS[run.controller], ls=STYLES[run.controller],
                    lw=1.5, label=f"{LABELS[run.controller]}: max|{name}| {format_number(um, '.3g')}"
                                  + (f" {unit}" if unit else ""))
        ax.set_ylabel(_label(name, unit))
        ax.set_title(f"input {name}", loc="left", fontsize=10)
        ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(f"{plant.name}: output {plant.output_names[0]} and its reference", loc="left", fontsize=11)
    if result.runs:
        axes[-1].set_xlim(0, max(r.trajectory.t_final for r in result.runs))
    fig.tight_layout()
    return fig


@styled
def states_figure(result) -> Figure:
    """Every state over time, controllers overlaid, one axis per state."""
    plant = result.plant
    n = plant.n
    cols = 1 if n <= 3 else 2
    rows = int(np.ceil(n / cols))
    fig = Figure(figsize=(8.0 if cols == 1 else 10.0, 2.2 * rows + 0.6))
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    for i, name in enumerate(plant.state_names):
        ax = axes[i // cols][i % cols]
        for run in result.runs:
            tr = run.trajectory
            ax.plot(tr.t, tr.x[:, i], color=COLORS[run.controller], ls=STYLES[run.controller], lw=1.5,
                    label=LABELS[run.controller])
        ax.set_ylabel(_label(name, plant.unit(name)))
        if i == 0:
            ax.legend(loc="best", fontsize=8.5)
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"{plant.name}: states", x=0.02, ha="left", fontsize=11)
    fig.tight_layout()
    return fig


#: Failed runs drawn (up to their failure) in the envelope panel, per controller.
_FAILED_TRACES = 20


def _histogram(ax, vals, color) -> str:
    """Histogram of ``vals`` on a range robust to outliers; return a title that says n.

    The bins span the 1st to 99th percentile, widened by half that span, when values lie
    far outside it (an
    overshoot of 8000 % would squash every other run into one bar); how many runs
    fall outside is said in the title. Values that are all equal are said, not drawn.
    """
    n = vals.size
    if n == 0:
        ax.text(0.5, 0.5, "no run defines it", ha="center", va="center", transform=ax.transAxes)
        return "n = 0"
    lo, hi = float(vals.min()), float(vals.max())
    if hi - lo <= 1e-12 * max(1.0, abs(lo), abs(hi)):
        ax.text(0.5, 0.5, f"all {n} runs: {lo:.4g}", ha="center", va="center", transform=ax.transAxes)
        ax.set_xticks([])
        ax.set_yticks([])
        return f"n = {n}, all equal"
    q1, q99 = (float(q) for q in np.percentile(vals, [1, 99]))
    spread = q99 - q1
    note = ""
    if spread > 0 and (lo < q1 - 0.5 * spread or hi > q99 + 0.5 * spread):
        lo, hi = max(lo, q1 - 0.5 * spread), min(hi, q99 + 0.5 * spread)
        outside = int(((vals < lo) | (vals > hi)).sum())
        note = f", {outside} outside"
    elif spread == 0:  # 98 % of the runs share one value: say it, the bars cannot show it
        note = f", {int((vals == q1).sum())} at {q1:.4g}"
    bins = min(40, max(5, int(np.sqrt(n))))
    ax.hist(vals, bins=bins, range=(lo, hi), color=color, alpha=0.8)
    return f"n = {n}{note}"


def _montecarlo_channels_figure(study) -> Figure:
    """:func:`montecarlo_figure` of a plant of m > 1 outputs: one envelope per output (runs that
    did not fail, 5-95 % band and median), the failed share, and per output the settling-time
    histogram of each controller."""
    plant = study.plant
    m = plant.m
    controllers = [r.controller for r in study.results]
    fig = plt.figure(figsize=(10.0, 2.6 * m + 1.6 + 2.3 * len(controllers)))
    gs = fig.add_gridspec(m + 1 + len(controllers), m, height_ratios=[1.2] * m + [0.6] + [1.0] * len(controllers))
    axes = [fig.add_subplot(gs[i, :]) for i in range(m)]
    ax_fail = fig.add_subplot(gs[m, :], sharex=axes[0])
    for res in study.results:
        name = res.controller
        ok_rows = res.ok[:res.y.shape[0]]
        for i, ax in enumerate(axes):
            good = res.y[ok_rows, :, i]
            with np.errstate(all="ignore"):
                if good.shape[0]:
                    q = np.nanpercentile(good, [5, 50, 95], axis=0)
                    ax.fill_between(res.t, q[0], q[2], color=COLORS[name], alpha=0.2, lw=0,
                                    label=f"{LABELS[name]} 5-95 % (n = {good.shape[0]})")
                    ax.plot(res.t, q[1], color=COLORS[name], ls=STYLES[name], lw=1.6, label=f"{LABELS[name]} median")
        share = res.failed_share(res.t)
        ax_fail.step(res.t, 100.0 * share, where="post", color=COLORS[name], ls=STYLES[name], lw=1.4,
                     label=f"{LABELS[name]}: {100.0 * share[-1]:.1f} % failed by the end")
    for i, ax in enumerate(axes):
        out = plant.output_names[i]
        if study.results:
            ax.plot(study.results[0].t, study.results[0].r[:, i], color="0.25", ls=":", lw=1.2, label="reference")
        ax.set_ylabel(_label(out, plant.unit(out)))
        ax.legend(loc="best", fontsize=7.5, ncol=2)
    axes[0].set_title(f"{plant.name}: output envelopes of the runs that did not fail ({study.samples} samples)",
                      loc="left", fontsize=11)
    ax_fail.set_ylabel("failed, %")
    ax_fail.set_xlabel("t [s]")
    ax_fail.set_ylim(bottom=0)
    ax_fail.legend(loc="upper left", fontsize=7.5)
    for row, res in enumerate(study.results, start=m + 1):
        for i, out in enumerate(plant.output_names):
            ax = fig.add_subplot(gs[row, i])
            ax.set_title(_histogram(ax, res.values("settling_time_s", i), COLORS[res.controller]), fontsize=8.5)
            ax.set_xlabel(_label(f"{out} settling time", "s"))
            if i == 0:
                ax.set_ylabel(f"{LABELS[res.controller]}\nruns")
    fig.tight_layout()
    return fig


@styled
def montecarlo_figure(study) -> Figure:
    """Output envelope, share of failed runs over time, and metric histograms.

    The envelope's bands (5-95 %, 25-75 %, median) are over the runs that did not
    fail among the first ``ENVELOPE_RUNS`` scenarios (the number is in the legend);
    failed runs are drawn thin up to their failure, marked with an x. The middle
    panel shows the share of all runs failed by each time. The histograms are over
    the runs that did not fail, each titled with its n.

    Parameters
    ----------
    study : MonteCarloResult
    """
    plant = study.plant
    if plant.m > 1:
        return _montecarlo_channels_figure(study)
    controllers = [r.controller for r in study.results]
    keys = ["settling_time_s", "overshoot_pct", "u_max_abs"]
    fig = plt.figure(figsize=(10.0, 4.4 + 2.5 * len(controllers)))
    gs = fig.add_gridspec(2 + len(controllers), 3, height_ratios=[1.4, 0.6] + [1.0] * len(controllers))
    ax_env = fig.add_subplot(gs[0, :])
    ax_fail = fig.add_subplot(gs[1, :], sharex=ax_env)
    uy = plant.unit("y")
    for res in study.results:
        name = res.controller
        t, y = res.t, res.y
        ok_rows = res.ok[:y.shape[0]]
        good = y[ok_rows]
        with np.errstate(all="ignore"):
            if good.shape[0]:
                q = np.nanpercentile(good, [5, 25, 50, 75, 95], axis=0)
                ax_env.fill_between(t, q[0], q[4], color=COLORS[name], alpha=0.15, lw=0,
                                    label=f"{LABELS[name]} 5-95 % (n = {good.shape[0]})")
                ax_env.fill_between(t, q[1], q[3], color=COLORS[name], alpha=0.3, lw=0,
                                    label=f"{LABELS[name]} 25-75 %")
                ax_env.plot(t, q[2], color=COLORS[name], ls=STYLES[name], lw=1.6,
                            label=f"{LABELS[name]} median")
        failed_rows = np.flatnonzero(~ok_rows)[:_FAILED_TRACES]
        for j, i in enumerate(failed_rows):
            row = y[i]
            finite = np.flatnonzero(np.isfinite(row))
            if finite.size == 0:
                continue
            last = finite[-1]
            ax_env.plot(t[:last + 1], row[:last + 1], color=COLORS[name], lw=0.6, alpha=0.6, ls=":",
                        label=(f"{LABELS[name]} failed runs (first {len(failed_rows)}), x = failure"
                               if j == 0 else None))
            ax_env.plot([t[last]], [row[last]], marker="x", color=COLORS[name], ms=5, ls="none")
        share = res.failed_share(t)
        ax_fail.step(t, 100.0 * share, where="post", color=COLORS[name], ls=STYLES[name], lw=1.4,
                     label=f"{LABELS[name]}: {100.0 * share[-1]:.1f} % failed by the end")
    if study.results:
        ax_env.plot(study.results[0].t, study.results[0].r, color="0.25", ls=":", lw=1.2, label="reference")
    ax_env.set_ylabel(_label(plant.output_name, uy))
    k = study.results[0].y.shape[0] if study.results else 0
    ax_env.set_title(f"{plant.name}: output envelope of the runs that did not fail "
                     f"({'first ' + str(k) + ' of ' if k < study.samples else ''}{study.samples} samples)",
                     loc="left", fontsize=11)
    ax_env.legend(loc="best", fontsize=7.5, ncol=2)
    ax_fail.set_ylabel("failed, %")
    ax_fail.set_xlabel("t [s]")
    ax_fail.set_ylim(bottom=0)
    ax_fail.legend(loc="upper left", fontsize=7.5)
    units = {"settling_time_s": "s", "overshoot_pct": "%", "u_max_abs": plant.unit(plant.input_name)}
    titles = {"settling_time_s": "settling time", "overshoot_pct": "overshoot", "u_max_abs": "max |u|"}
    for row, res in enumerate(study.results, start=2):
        for col, key in enumerate(keys):
            ax = fig.add_subplot(gs[row, col])
            ax.set_title(_histogram(ax, res.values(key), COLORS[res.controller]), fontsize=8.5)
            ax.set_xlabel(_label(titles[key], units[key]))
            if col == 0:
                ax.set_ylabel(f"{LABELS[res.controller]}\nruns")
    fig.tight_layout()
    return fig


#: The Pareto figure shows the region near the specs: up to this many times the larger of the spec and the chosen
#: point's value on each axis; a point beyond is drawn at that edge (a triangle) and counted in the legend.
PARETO_RANGE = 3.0


def _pareto_limit(spec, chosen) -> float | None:
    """The plotted range's upper end on one axis of the Pareto figure (None: no spec and no chosen point,
    the axis shows every point)."""
    refs = [float(v) for v in (spec, chosen) if v is not None and np.isfinite(v) and v > 0]
    return PARETO_RANGE * max(refs) if refs else None


def _plain_number(x: float) -> str:
    """A tick value without mathtext: 30, 1000, 0.002 as such; 100000 as 1e5, 2e-05 as 2e-5."""
    if x == 0 or 1e-3 <= abs(x) < 1e5:
        return f"{x:.6g}"
    mantissa, exponent = f"{x:.3g}".split("e")
    return f"{mantissa}e{int(exponent)}"


class _PlainLogFormatter(LogFormatter):
    """The log axis' labelled ticks (LogFormatter chooses them) written plainly (:func:`_plain_number`): the
    default formatter writes mathtext, which our literal text (``text.parse_math`` off) would print as
    ``$\\mathdefault{10^{5}}$``."""

    def __call__(self, x, pos=None):
        return _plain_number(x) if super().__call__(x, pos) else ""


def _plain_log_axis(axis) -> None:
    """Plain tick labels on a log axis (major and minor), after its scale is set."""
    axis.set_major_formatter(_PlainLogFormatter())
    axis.set_minor_formatter(_PlainLogFormatter(labelOnlyBase=False))


def _common_input_unit(plant) -> str:
    """The inputs' unit (one input's, or the one all share; "" when they differ)."""
    units = {plant.unit(name) for name in plant.input_names}
    return units.pop() if len(units) == 1 else ""


def _pareto_points(ax, fig, pts: np.ndarray, x_lim: float | None, y_lim: float | None) -> int:
    """Draw the Pareto points (settling time, max |u|, overshoot), those beyond the limits at the limit as
    triangles (up: beyond in max |u|, right: beyond in settling time only), with a colour bar and a legend
    entry counting the triangles; return their number."""
    x, y, c = pts[:, 0].copy(), pts[:, 1].copy(), pts[:, 2]
    over_x = np.zeros(len(x), bool) if x_lim is None else x > x_lim
    over_y = np.zeros(len(y), bool) if y_lim is None else y > y_lim
    if x_lim is not None:
        x[over_x] = x_lim
    if y_lim is not None:
        y[over_y] = y_lim
    inside = ~(over_x | over_y)
    finite_c = c[np.isfinite(c)]
    norm = matplotlib.colors.Normalize(*(finite_c.min(), finite_c.max()) if finite_c.size else (0.0, 1.0))
    sc = ax.scatter(x[inside], y[inside], c=c[inside], cmap="viridis", norm=norm, s=28, zorder=3)
    clipped = int((~inside).sum())
    for mask, marker in ((over_y, "^"), (over_x & ~over_y, ">")):
        if mask.any():
            ax.scatter(x[mask], y[mask], c=c[mask], cmap="viridis", norm=norm, s=46, marker=marker, zorder=3,
                       clip_on=False, edgecolors="0.2", linewidths=0.6)
    if clipped:  # one legend entry for the triangles of both kinds
        ax.scatter([], [], marker="^" if over_y.any() else ">", color="0.5", edgecolors="0.2", linewidths=0.6, s=46,
                   label=f"{clipped} point{'s' if clipped != 1 else ''} beyond the plotted range (at its edge)")
    fig.colorbar(sc, ax=ax, label="overshoot [%]")
    return clipped


def _spec_box(ax, ts_lim, u_lim):
    """The spec box (settling time <= ts_lim, max |u| <= u_lim) from the axes' left and bottom edge; the limits
    widened to show it, then fixed (so the box meets the edges). Returns its line (None without a spec)."""
    if ts_lim is None and u_lim is None:
        return None
    ax.autoscale_view()
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    x0 = min(x0, 0.0)
    if ts_lim is not None:
        x1 = max(x1, ts_lim + 0.05 * (x1 - x0))
    if u_lim is not None:
        if ax.get_yscale() == "log":
            if u_lim > 0:
                y0, y1 = min(y0, u_lim / 1.15), max(y1, u_lim * 1.15)
        else:
            span = y1 - y0
            y0, y1 = min(y0, u_lim - 0.05 * span), max(y1, u_lim + 0.05 * span)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    bx = ts_lim if ts_lim is not None else x1
    by = u_lim if u_lim is not None else y1
    (line,) = ax.plot([x0, bx, bx], [by, by, y0], ls="--", color="#c0392b", lw=1.2, label="spec box",
                      scalex=False, scaley=False)
    return line


@styled
def pareto_figure(outcome) -> Figure:
    """Settling time against max |u| of the Pareto points, coloured by overshoot; spec box; chosen point.

    The axes show the region near the specs: up to :data:`PARETO_RANGE` times the larger of the spec and the
    chosen point's value; the points beyond are drawn at that edge as triangles and counted in the legend.
    Tick labels are plain (``1e5``), the axes carry the units (``max |u| [V]``; for several inputs their
    common unit, none when they differ).

    Parameters
    ----------
    outcome : TuneOutcome

    Returns
    -------
    matplotlib.figure.Figure
        One axes per controller.
    """
    res = list(outcome.results)
    fig, axes = plt.subplots(1, len(res), figsize=(6.0 * len(res), 4.5), squeeze=False)
    specs = outcome.specs
    plant = outcome.plant
    worst = "worst " if plant.m > 1 else ""
    from ..studies.tuning import worst_case_metrics  # start-up time: only tune's figures load the study
    for ax, r in zip(axes[0], res):
        front = [worst_case_metrics(e["metrics"]) for e in r.pareto]
        pts = [(m["settling_time_s"], m["u_max_abs"], m["overshoot_pct"]) for m in front if m is not None]
        chosen = worst_case_metrics(r.metrics)
        ch_x = None if chosen is None else chosen.get("settling_time_s")
        ch_y = None if chosen is None else chosen.get("u_max_abs")
        if pts:  # the points beyond the limits sit at them: the autoscaled axes end there
            a = np.array(pts, dtype=float)
            y_lim = _pareto_limit(specs.u_max_abs, ch_y)
            _pareto_points(ax, fig, a, _pareto_limit(specs.settling_time_s, ch_x), y_lim)
            shown_y = a[:, 1] if y_lim is None else np.minimum(a[:, 1], y_lim)
            if np.nanmax(shown_y) > 30 * max(np.nanmin(shown_y), 1e-300):
                ax.set_yscale("log")  # extreme points (lambda -> 0) would flatten the rest
                _plain_log_axis(ax.yaxis)
        else:
            ax.text(0.5, 0.5, "no Pareto point", ha="center", va="center", transform=ax.transAxes)
        star = None
        if ch_x is not None:
            (star,) = ax.plot([ch_x], [ch_y], marker="*", ms=16, color="#c0392b",
                              ls="none", zorder=4, label="chosen" if r.feasible else "nearest (infeasible)")
        box = _spec_box(ax, specs.settling_time_s, specs.u_max_abs)
        if box is not None and star is not None:  # the legend lists the box before the chosen point
            handles, labels = ax.get_legend_handles_labels()
            i, j = handles.index(star), handles.index(box)
            handles.insert(i, handles.pop(j))
            labels.insert(i, labels.pop(j))
            ax.legend(handles, labels, loc="best", fontsize=8.5)
        ax.set_xlabel(_label(f"{worst}settling time (2 %)", "s"))
        ax.set_ylabel(_label(f"{worst}max |u|", _common_input_unit(plant)))
        ax.set_title(f"{controller_label(r.controller)}: Pareto set")
        ax.set_xlim(left=0)
        if ax.get_legend() is None and ax.get_legend_handles_labels()[1]:
            ax.legend(loc="best", fontsize=8.5)
    fig.tight_layout()
    return fig


def figure_bytes(fig: Figure, fmt: str, dpi: int = 150) -> bytes:
    """Render a figure to bytes in ``fmt`` (png, svg or pdf) and close it."""
    buf = io.BytesIO()
    with contextlib.suppress(Exception):
        _literal_texts(fig)
    fig.savefig(buf, format=fmt, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _literal_texts(fig: Figure) -> None:
    """Turn mathtext off on every text of ``fig`` (figures made outside :func:`styled` too)."""
    for text in fig.findobj(Text):
        text.set_parse_math(False)
