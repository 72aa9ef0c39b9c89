"""Figures. Returns matplotlib Figures and never shows them; imported lazily.

Only the commands that plot import this module, and it selects the Agg
backend before pyplot is loaded.
"""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from .metrics import SETTLING_BAND  # noqa: E402

__all__ = ["response_figure", "states_figure", "montecarlo_figure", "figure_bytes", "LABELS", "COLORS"]

LABELS = {"dtnmpc": "DT-NMPC", "flc": "FLC"}
COLORS = {"dtnmpc": "#1f5fa8", "flc": "#c0392b"}
STYLES = {"dtnmpc": "-", "flc": "--"}

plt.rcParams.update({
    "font.size": 10, "axes.grid": True, "grid.alpha": 0.3, "axes.spines.top": False,
    "axes.spines.right": False, "legend.framealpha": 0.9, "figure.dpi": 100,
})


def _label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


def _fmt(v, spec: str, none: str = "n/a") -> str:
    return none if v is None else format(v, spec)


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
    fig, (ax_y, ax_u) = plt.subplots(2, 1, figsize=(8.0, 6.0), sharex=True,
                                     gridspec_kw={"height_ratios": [3, 2]})
    uy = plant.unit("y")
    uu = plant.unit(plant.input_name)
    ref_drawn = False
    for run in result.runs:
        tr = run.trajectory
        m = run.metrics
        name = run.controller
        if not ref_drawn and len(tr.t):
            y0, r_final = tr.y[0], tr.r[-1]
            band = SETTLING_BAND * (abs(r_final - y0) or max(abs(r_final), 1.0))
            if plant.reference_is_constant:  # a band around r(t_final) means nothing for a moving w(t)
                ax_y.axhspan(r_final - band, r_final + band, color="#2e8b57", alpha=0.22, lw=0,
                             label=f"±{SETTLING_BAND:.0%} band")
            ax_y.plot(tr.t, tr.r, color="0.25", lw=1.2, ls=":", label="reference")
            ref_drawn = True
        ts = "not settled" if m.settling_time_s is None else f"{m.settling_time_s:.2f} s"
        label = (f"{LABELS[name]}: ts {ts}, OS {_fmt(m.overshoot_pct, '.2f')} %, "
                 f"max|u| {_fmt(m.u_max_abs, '.3g')}{(' ' + uu) if uu else ''}")
        if run.status != "ok":
            label += f" [{run.status}]"
        ax_y.plot(tr.t, tr.y, color=COLORS[name], ls=STYLES[name], lw=1.8, label=label)
        ax_u.step(tr.t, tr.u, where="post", color=COLORS[name], ls=STYLES[name], lw=1.5,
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


def states_figure(result) -> Figure:
    """Every state over time, controllers overlaid, one axis per state."""
    plant = result.plant
    n = plant.n
    cols = 1 if n <= 3 else 2
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(8.0 if cols == 1 else 10.0, 2.2 * rows + 0.6),
                             sharex=True, squeeze=False)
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


def montecarlo_figure(study) -> Figure:
    """Envelope of the output over time (5-95 % and 25-75 % bands, median) and metric histograms.

    Parameters
    ----------
    study : MonteCarloResult
    """
    plant = study.plant
    controllers = [r.controller for r in study.results]
    keys = ["settling_time_s", "overshoot_pct", "u_max_abs"]
    fig = plt.figure(figsize=(10.0, 3.2 + 2.4 * len(controllers)))
    gs = fig.add_gridspec(1 + len(controllers), 3, height_ratios=[1.4] + [1.0] * len(controllers))
    ax_env = fig.add_subplot(gs[0, :])
    uy = plant.unit("y")
    for res in study.results:
        name = res.controller
        t, y = res.t, res.y
        with np.errstate(all="ignore"):
            finite = np.isfinite(y)
            if finite.any():
                q = np.nanpercentile(np.where(finite, y, np.nan), [5, 25, 50, 75, 95], axis=0)
                ax_env.fill_between(t, q[0], q[4], color=COLORS[name], alpha=0.15, lw=0,
                                    label=f"{LABELS[name]} 5-95 %")
                ax_env.fill_between(t, q[1], q[3], color=COLORS[name], alpha=0.3, lw=0,
                                    label=f"{LABELS[name]} 25-75 %")
                ax_env.plot(t, q[2], color=COLORS[name], ls=STYLES[name], lw=1.6,
                            label=f"{LABELS[name]} median")
    if study.results:
        ax_env.plot(study.results[0].t, study.results[0].r, color="0.25", ls=":", lw=1.2, label="reference")
    ax_env.set_xlabel("t [s]")
    ax_env.set_ylabel(_label(plant.output_name, uy))
    ax_env.set_title(f"{plant.name}: output envelope over {study.samples} samples", loc="left", fontsize=11)
    ax_env.legend(loc="best", fontsize=8, ncol=2)
    units = {"settling_time_s": "s", "overshoot_pct": "%", "u_max_abs": plant.unit(plant.input_name)}
    titles = {"settling_time_s": "settling time", "overshoot_pct": "overshoot", "u_max_abs": "max |u|"}
    for row, res in enumerate(study.results, start=1):
        for col, key in enumerate(keys):
            ax = fig.add_subplot(gs[row, col])
            vals = res.metrics[key]
            vals = vals[np.isfinite(vals)]
            if vals.size:
                ax.hist(vals, bins=min(40, max(5, int(np.sqrt(vals.size)))), color=COLORS[res.controller],
                        alpha=0.8)
            else:
                ax.text(0.5, 0.5, "no defined values", ha="center", va="center", transform=ax.transAxes)
            ax.set_xlabel(_label(titles[key], units[key]))
            if col == 0:
                ax.set_ylabel(f"{LABELS[res.controller]}\nruns")
    fig.tight_layout()
    return fig


def figure_bytes(fig: Figure, fmt: str, dpi: int = 150) -> bytes:
    """Render a figure to bytes in ``fmt`` (png, svg or pdf) and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()
