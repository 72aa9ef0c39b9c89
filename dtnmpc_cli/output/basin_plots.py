"""Figures of region-of-attraction maps; imported only when figures are written.

Figures are built on matplotlib's object API with an Agg canvas (no pyplot,
no global backend), inside ``matplotlib.rc_context`` so that global rcParams
are never changed.
"""

from __future__ import annotations

import io
from typing import Any

import matplotlib
import numpy as np
from matplotlib import patheffects
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize, to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from ..batch import STATUS_CODES, STATUS_NAMES
from ..controllers import CONTROLLERS, controller_label
from ..studies.basin import BasinResult

__all__ = ["basin_figure", "basin_figure_bytes", "FAILURE_COLORS", "NOT_SETTLED_COLOR", "IN_BAND_LABEL"]

LINE_COLORS = {name: c.colour for name, c in CONTROLLERS.items()}
#: Failure words -> colours (outside viridis, which shows settling time).
FAILURE_COLORS = {"diverged": "#d62728", "singular": "#e377c2", "newton_failed": "#ff7f0e",
                  "integrator_failed": "#8c564b", "domain_error": "#17becf", "out_of_bounds": "#7f7f7f"}
_SPARE = ["#bcbd22", "#393b79", "#843c39", "#637939"]
#: The colour of cells that end ``ok`` but not settled.
NOT_SETTLED_COLOR = "#c9c9c9"
_SPAN_ALPHA = 0.5
SETTLING_CMAP = "viridis"

_STYLE: dict[Any, Any] = {"font.size": 10, "axes.grid": False, "axes.spines.top": False, "axes.spines.right": False,
          "legend.framealpha": 0.92, "figure.dpi": 100, "savefig.dpi": 110}


def _failure_color(word: str) -> str:
    if word in FAILURE_COLORS:
        return FAILURE_COLORS[word]
    return _SPARE[STATUS_NAMES.index(word) % len(_SPARE)] if word in STATUS_NAMES else "#000000"


def _label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


def _settling_top(result: BasinResult) -> float:
    """The top of the settling-time scale: the longest settling time of any controller's
    settled cells (t_final when none settled), at least 1e-9."""
    settled = [r.settling_time[r.settled] for r in result.results]
    vals = np.concatenate(settled) if settled else np.array([])
    vmax = float(vals.max()) if vals.size else result.t_final
    return float(max(vmax, 1e-9))


def _scale(result: BasinResult) -> Normalize:
    """One settling-time colour scale for every controller."""
    return Normalize(vmin=0.0, vmax=_settling_top(result))


def _categories(result: BasinResult) -> list[str]:
    """Legend entries for the cells that are not settled, in a fixed order."""
    out = []
    if any(r.counts()["not_settled"] for r in result.results):
        out.append("not settled")
    for code, word in enumerate(STATUS_NAMES):
        if code != STATUS_CODES["ok"] and any((r.status == code).any() for r in result.results):
            out.append(word)
    return out


def _category_handles(result: BasinResult, alpha: float = 1.0) -> list:
    handles = []
    for cat in _categories(result):
        color = NOT_SETTLED_COLOR if cat == "not settled" else _failure_color(cat)
        counts = []
        for r in result.results:
            n = r.counts()["not_settled"] if cat == "not settled" else int((r.status == STATUS_NAMES.index(cat)).sum())
            counts.append(f"{controller_label(r.controller)} {n}")
        handles.append(Patch(facecolor=color, edgecolor="0.3", lw=0.5, alpha=alpha,
                             label=f"{cat.replace('_', ' ')} ({', '.join(counts)})"))
    return handles


def _edges(values: np.ndarray) -> np.ndarray:
    mid = 0.5 * (values[1:] + values[:-1])
    return np.concatenate([[values[0] - (mid[0] - values[0])], mid, [values[-1] + (values[-1] - mid[-1])]])


def _cell_colors(r, norm: Normalize, cmap) -> np.ndarray:
    """RGBA of every cell, shape status.shape + (4,)."""
    rgba = np.zeros(r.status.shape + (4,))
    settled = r.settled
    rgba[settled] = cmap(norm(r.settling_time[settled]))
    ok = r.status == STATUS_CODES["ok"]
    rgba[ok & ~settled] = to_rgba(NOT_SETTLED_COLOR)
    for code, word in enumerate(STATUS_NAMES):
        mask = r.status == code
        if code != STATUS_CODES["ok"] and mask.any():
            rgba[mask] = to_rgba(_failure_color(word))
    return rgba


def _title(r) -> str:
    sh = r.shares()
    return (f"{controller_label(r.controller)}: settled {sh['settled']:.1%}, "
            f"not settled {sh['not_settled']:.1%}, failed {sh['failed']:.1%}")


def _two_axes(result: BasinResult) -> Figure:
    plant = result.plant
    ax0, ax1 = result.axes
    k = len(result.results)
    fig = Figure(figsize=(5.4 * k + 1.2, 5.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, k, sharex=True, sharey=True, squeeze=False)[0]
    norm = _scale(result)
    cmap = matplotlib.colormaps[SETTLING_CMAP]
    ex, ey = _edges(ax0.values), _edges(ax1.values)
    markers = []
    for ax, r in zip(axes, result.results):
        rgba = _cell_colors(r, norm, cmap)
        # status[i, j] is (x = axes[0].values[i], y = axes[1].values[j]): rows of the image are j
        ax.imshow(rgba.transpose(1, 0, 2), origin="lower", extent=(ex[0], ex[-1], ey[0], ey[-1]),
                  aspect="auto", interpolation="nearest")
        ax.set_xlim(ex[0], ex[-1])
        ax.set_ylim(ey[0], ey[-1])
        ax.set_title(_title(r), loc="left", fontsize=10)
        ax.set_xlabel(_label(ax0.state, plant.unit(ax0.state)))
        markers = [ax.plot(result.x0[ax0.index], result.x0[ax1.index], ls="none", marker="*", ms=16,
                           mfc="white", mec="black", mew=1.0, clip_on=False, zorder=5,
                           label="the file's x0")[0]]
        if result.equilibrium is not None:
            ring = [patheffects.withStroke(linewidth=4.0, foreground="white")]
            markers.append(ax.plot(result.equilibrium[ax0.index], result.equilibrium[ax1.index], ls="none",
                                   marker="o", ms=10, mfc="none", mec="black", mew=1.6, clip_on=False,
                                   zorder=5, path_effects=ring, label="reference equilibrium")[0])
    axes[0].set_ylabel(_label(ax1.state, plant.unit(ax1.state)))
    sm = ScalarMappable(norm=norm, cmap=cmap)
    cb = fig.colorbar(sm, ax=list(axes), shrink=0.9, pad=0.015)
    cb.set_label("settling time [s] (settled cells)")
    others = [f"{s} = {result.x0[i]:.4g}" for i, s in enumerate(plant.state_names)
              if i not in (ax0.index, ax1.index)]
    fig.suptitle(f"{plant.name}: where each controller settles (t_final {result.t_final:g} s"
                 + (", " + ", ".join(others) if others else "") + ")", x=0.01, ha="left", fontsize=11)
    fig.legend(handles=_category_handles(result) + markers, loc="outside lower center",
               ncol=min(4, len(_categories(result)) + len(markers)), fontsize=9, frameon=False)
    return fig


#: The legend of a cell that starts within its settling band (settling time 0).
IN_BAND_LABEL = "starts in its band (0 s)"


def _runs(mask: np.ndarray):
    """(start, stop) index pairs of the True runs of a 1-D mask."""
    idx = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(idx[::2], idx[1::2]))


def _one_axis(result: BasinResult) -> Figure:
    plant = result.plant
    (ax0,) = result.axes
    k = len(result.results)
    fig = Figure(figsize=(8.5, 2.6 * k + 1.3), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(k, 1, sharex=True, sharey=True, squeeze=False)[:, 0]
    x = ax0.values
    edges = _edges(x)
    top = _settling_top(result)
    starts_in_band = False
    for ax, r in zip(axes, result.results):
        ok = r.status == STATUS_CODES["ok"]
        for code, word in enumerate(STATUS_NAMES):
            if code == STATUS_CODES["ok"]:
                continue
            for a, b in _runs(r.status == code):
                ax.axvspan(edges[a], edges[b], color=_failure_color(word), alpha=_SPAN_ALPHA, lw=0)
        for a, b in _runs(ok & ~r.settled):
            ax.axvspan(edges[a], edges[b], color=NOT_SETTLED_COLOR, alpha=_SPAN_ALPHA, lw=0)
        # a cell that starts in its band (settling time 0, e.g. at the reference) is a marker of its own,
        # not a drop of the line to 0 s between its neighbours
        in_band = r.settled & (r.settling_time == 0)
        ts = np.where(r.settled & ~in_band, r.settling_time, np.nan)
        color = LINE_COLORS.get(r.controller, "black")
        ax.plot(x, ts, color=color, marker="." if len(x) <= 201 else None,
                ms=4, lw=1.4, label=f"{controller_label(r.controller)} settling time")
        if np.any(in_band):
            ax.plot(x[in_band], np.zeros(int(np.sum(in_band))), ls="none", marker="o", mfc="none", mec=color,
                    ms=6, label=IN_BAND_LABEL)
            starts_in_band = True
        ax.axvline(result.x0[ax0.index], color="black", ls="--", lw=1.0)
        if result.equilibrium is not None:
            ax.axvline(result.equilibrium[ax0.index], color="black", ls=":", lw=1.2)
        ax.set_ylabel(f"{controller_label(r.controller)}\nsettling time [s]")
        ax.set_title(_title(r), loc="left", fontsize=10)
        ax.set_ylim(0, top * 1.08)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel(_label(ax0.state, plant.unit(ax0.state)))
    axes[-1].set_xlim(edges[0], edges[-1])
    others = [f"{s} = {result.x0[i]:.4g}" for i, s in enumerate(plant.state_names) if i != ax0.index]
    fig.suptitle(f"{plant.name}: settling time against the initial {ax0.state} (t_final {result.t_final:g} s"
                 + (", " + ", ".join(others) if others else "") + ")", x=0.01, ha="left", fontsize=11)
    handles = _category_handles(result, _SPAN_ALPHA) + [
        Line2D([], [], color="black", ls="--", lw=1.0, label="the file's x0")]
    if starts_in_band:
        handles.append(Line2D([], [], ls="none", marker="o", mfc="none", mec="black", label=IN_BAND_LABEL))
    if result.equilibrium is not None:
        handles.append(Line2D([], [], color="black", ls=":", lw=1.2, label="reference equilibrium"))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(4, len(handles)), fontsize=9, frameon=False)
    return fig


def basin_figure(result: BasinResult) -> Figure:
    """The map: heat maps side by side (two axes) or settling time against the state (one axis).

    Two axes: one panel per controller, cells coloured by settling time on one
    shared scale, not-settled cells light grey, failed cells in the colour of
    their failure word (legend with counts); the file's x0 (star) and the
    reference equilibrium (ring) are marked. One axis: one panel per
    controller, settling time of the settled cells, failed ranges shaded in
    their word's colour, not-settled ranges grey.

    Build it inside :func:`matplotlib.rc_context` (as :func:`basin_figure_bytes` does)
    for the project's style.
    """
    return _two_axes(result) if len(result.axes) == 2 else _one_axis(result)


def basin_figure_bytes(result: BasinResult, fmt: str = "png") -> bytes:
    """Render the map to bytes (png, svg or pdf) without touching global matplotlib state."""
    with matplotlib.rc_context(_STYLE):
        fig = basin_figure(result)
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, bbox_inches="tight")
    return buf.getvalue()
