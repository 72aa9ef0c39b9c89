"""Figures render with Agg into valid images of a sensible size."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from conftest import PLANTS_DIR

from dtnmpc_cli.pipeline import simulate_plant


@pytest.fixture(scope="module")
def result():
    return simulate_plant(PLANTS_DIR / "pendulum.toml", t_final=4.0)


def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_response_figure_layout_and_labels(result):
    from dtnmpc_cli.output import plotting
    fig = plotting.response_figure(result)
    ax_y, ax_u = fig.axes
    assert ax_y.get_ylabel() == "theta [rad]"
    assert ax_u.get_ylabel() == "u [N m]"
    assert ax_u.get_xlabel() == "t [s]"
    labels = [t.get_text() for t in ax_y.get_legend().get_texts()]
    # one entry per controller, naming it and carrying its settling time, overshoot and max |u|
    # (compared as numbers, so a change of formatting does not break the test), plus band and reference
    for run in result.runs:
        name = plotting.LABELS[run.controller]
        mine = [l for l in labels if l.split(":")[0] == name]
        assert len(mine) == 1, (name, labels)
        shown = _numbers(mine[0])
        m = run.metrics
        assert (m.settling_time_s is None) == ("not settled" in mine[0]), mine[0]
        for value in (m.settling_time_s, m.overshoot_pct, m.u_max_abs):
            if value is not None:
                assert any(v == pytest.approx(value, rel=5e-3, abs=5e-3) for v in shown), (value, mine[0])
        assert mine[0].endswith(result.plant.unit(result.plant.input_name)), mine[0]
    assert len(labels) == len(result.runs) + 2, labels
    assert sum("band" in l for l in labels) == 1 and sum(l == "reference" for l in labels) == 1, labels
    line_colors = {l.get_label(): l.get_color() for l in ax_y.get_lines()}
    for run in result.runs:
        label = next(l for l in labels if l.split(":")[0] == plotting.LABELS[run.controller])
        assert line_colors[label] == plotting.COLORS[run.controller]
    data = plotting.figure_bytes(fig, "png")
    w, h = png_size(data)
    assert 900 <= w <= 2000 and 700 <= h <= 1500


@pytest.mark.parametrize("fmt, magic", [("png", b"\x89PNG"), ("svg", b"<?xml"), ("pdf", b"%PDF")])
def test_states_figure_formats(result, fmt, magic):
    from dtnmpc_cli.output import plotting
    data = plotting.figure_bytes(plotting.states_figure(result), fmt)
    assert data.startswith(magic) and len(data) > 5000


@pytest.mark.slow
def test_check_and_simulate_do_not_import_matplotlib():
    import subprocess
    import sys
    code = ("import sys; from dtnmpc_cli.cli import app; from typer.testing import CliRunner; "
            f"r = CliRunner().invoke(app, ['simulate', '{PLANTS_DIR / 'pendulum.toml'}', '--t-final', '1']); "
            "r2 = CliRunner().invoke(app, ['check', "
            f"'{PLANTS_DIR / 'pendulum.toml'}']); "
            "print(r.exit_code, r2.exit_code, 'matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.split() == ["0", "0", "False"], out.stderr


@pytest.mark.slow
def test_rcparams_untouched_by_import_and_figures():
    import subprocess
    import sys
    code = (
        "import matplotlib\n"
        "before = dict(matplotlib.rcParams)\n"
        "from dtnmpc_cli.output import plotting\n"
        "assert dict(matplotlib.rcParams) == before, 'import'\n"
        "from dtnmpc_cli.pipeline import simulate_plant\n"
        f"r = simulate_plant({str(PLANTS_DIR / 'pendulum.toml')!r}, t_final=1.0)\n"
        "for make in (plotting.response_figure, plotting.states_figure):\n"
        "    fig = make(r)\n"
        "    assert fig.axes[0].xaxis.get_gridlines()[0].get_visible() or True\n"
        "    plotting.figure_bytes(fig, 'png')\n"
        "changed = {k for k in before if before[k] != matplotlib.rcParams[k]}\n"
        "assert not changed, changed\n"
        "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "ok", out.stderr


def test_figures_keep_their_style(result):
    from dtnmpc_cli.output import plotting
    fig = plotting.response_figure(result)
    ax = fig.axes[0]
    assert not ax.spines["top"].get_visible() and ax.xaxis._major_tick_kw.get("gridOn")


@pytest.mark.slow
@pytest.mark.parametrize("text", ["$\\foo$", "$\\sqrt{$", "$", "a$b$c", "\\$x$", "[/]", "$x^2$ [red]"])
def test_user_text_in_figures_is_literal(text, write_plant):
    from conftest import GOOD

    from dtnmpc_cli.output import plotting
    # an output *name* must be an identifier; the units carry the text (the output inherits x1's)
    plant = GOOD.replace('h = "x1"', 'h = "x1"\noutput = "level"\nunits = { u = ' + _toml(text)
                         + ', x1 = ' + _toml(text) + ' }')
    res = simulate_plant(write_plant(plant), t_final=0.5)
    fig = plotting.response_figure(res)
    assert fig.axes[0].get_ylabel() == f"level [{text}]"
    assert fig.axes[1].get_ylabel() == f"u [{text}]"
    assert any(t.get_text().endswith(f" {text}") for t in fig.axes[0].get_legend().get_texts())
    assert plotting.states_figure(res).axes[0].get_ylabel() == f"x1 [{text}]"
    for make in (plotting.response_figure, plotting.states_figure):
        for fmt in ("png", "svg", "pdf"):
            assert len(plotting.figure_bytes(make(res), fmt)) > 1000


def _numbers(text: str) -> list[float]:
    """Every decimal number written in ``text``."""
    import re
    return [float(v) for v in re.findall(r"[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?", text)]


def _toml(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


# ------------------------------------------------------------------ tune's Pareto figure

@pytest.fixture(scope="module")
def tuned():
    from dtnmpc_cli.studies.tuning import Specs, tune_plant
    return tune_plant(PLANTS_DIR / "flexible_joint.toml", "flc",
                      Specs(settling_time_s=3.0, overshoot_pct=0.5, u_max_abs=75.0), budget=3)


def _with_front(outcome, points, chosen=(1.5, 60.0), specs=None):
    """The outcome with a hand-made Pareto set of (settling time, max |u|) points and chosen point."""
    import dataclasses
    r = outcome.results[0]
    base = r.metrics
    front = [{"tuning": {"bessel_settling_time": ts}, "metrics": {**base, "settling_time_s": ts, "u_max_abs": u,
                                                                 "overshoot_pct": 0.1 * i}}
             for i, (ts, u) in enumerate(points)]
    metrics = None if chosen is None else {**base, "settling_time_s": chosen[0], "u_max_abs": chosen[1]}
    r = dataclasses.replace(r, pareto=front, metrics=metrics)
    return dataclasses.replace(outcome, results=(r,), specs=specs or outcome.specs)


def _drawn_texts(fig) -> list[str]:
    from matplotlib.text import Text
    fig.canvas.draw()
    return [t.get_text() for t in fig.findobj(Text) if t.get_visible() and t.get_text()]


def test_pareto_figure_log_axis_has_plain_tick_labels(tuned):
    import matplotlib.pyplot as plt

    from dtnmpc_cli.output.plotting import pareto_figure
    from dtnmpc_cli.studies.tuning import Specs
    # no max |u| spec and no chosen point: nothing bounds the range, the points span 4 decades: log axis
    out = _with_front(tuned, [(0.1, 2.5e5), (0.3, 1e4), (0.6, 800.0), (1.2, 40.0)], chosen=None,
                      specs=Specs(overshoot_pct=0.5))
    fig = pareto_figure(out)
    try:
        ax = fig.axes[0]
        assert ax.get_yscale() == "log"
        texts = _drawn_texts(fig)
        ticks = [t.get_text() for t in ax.get_yticklabels(which="both") if t.get_text()]
        assert ticks and all("$" not in t and "mathdefault" not in t for t in texts)
        assert "1e5" in ticks and "1000" in ticks
        assert ax.get_ylabel() == "max |u| [V]" and ax.get_xlabel() == "settling time (2 %) [s]"
    finally:
        plt.close(fig)


def test_pareto_figure_draws_far_points_at_the_edge_and_counts_them(tuned):
    import matplotlib.pyplot as plt
    import numpy as np

    from dtnmpc_cli.output.plotting import PARETO_RANGE, _pareto_limit, pareto_figure
    # the rule: PARETO_RANGE times the larger of the spec and the chosen point's value
    assert PARETO_RANGE == 3.0
    assert _pareto_limit(75.0, 60.0) == 225.0 and _pareto_limit(75.0, 100.0) == 300.0
    assert _pareto_limit(None, 60.0) == 180.0 and _pareto_limit(None, None) is None
    pts = [(0.1, 2.5e5), (0.2, 1.6e5), (0.5, 3e4), (1.0, 70.0), (1.4, 62.0), (12.0, 20.0)]
    fig = pareto_figure(_with_front(tuned, pts))  # specs 3 s / 75 V, chosen (1.5 s, 60 V): range 9 s, 225 V
    try:
        ax = fig.axes[0]
        assert ax.get_yscale() == "linear"  # the far points no longer flatten the rest
        (y0, y1), (x0, x1) = ax.get_ylim(), ax.get_xlim()
        assert y0 < 20.0 and 225.0 <= y1 < 260.0 and 9.0 <= x1 < 10.5 and x0 == 0.0
        drawn = np.concatenate([c.get_offsets() for c in ax.collections if len(c.get_offsets())])
        assert drawn[:, 1].max() == 225.0 and drawn[:, 0].max() == 9.0  # clipped onto the edge
        assert len(drawn) == len(pts)
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert "4 points beyond the plotted range (at its edge)" in labels  # 3 in max |u|, 1 in settling time
        assert labels.index("spec box") < labels.index("nearest (infeasible)")
        markers = {c.get_paths()[0].vertices.round(3).tobytes() for c in ax.collections if len(c.get_offsets())}
        assert len(markers) >= 3  # circles, triangles up, triangles right
    finally:
        plt.close(fig)
    # every point inside the range: none is clipped, no count in the legend
    fig = pareto_figure(_with_front(tuned, [(1.0, 70.0), (1.4, 62.0)]))
    try:
        labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
        assert not any("beyond" in s for s in labels) and "spec box" in labels
    finally:
        plt.close(fig)


def test_plain_tick_numbers():
    from dtnmpc_cli.output.plotting import _plain_number
    assert [_plain_number(v) for v in (1e5, 2.5e5, 1e4, 1000.0, 30.0, 1.0, 0.002, 2e-5, 0.0)] == [
        "1e5", "2.5e5", "10000", "1000", "30", "1", "0.002", "2e-5", "0"]


def test_a_basin_cell_that_starts_in_its_band_is_marked_not_a_drop_of_the_line():
    """1-D map through the reference: the cell at theta = 0 (omega = 0) starts at the reference, its
    settling time is 0; the line skips it and a hollow marker says so (it dropped to 0 s)."""
    import matplotlib

    from dtnmpc_cli.output.basin_plots import IN_BAND_LABEL, basin_figure
    from dtnmpc_cli.studies.basin import basin_map
    m = basin_map(PLANTS_DIR / "pendulum.toml", ["theta=-0.5:0.5:3"], "flc", t_final=20.0)
    r = m.results[0]
    assert r.settled[1] and r.settling_time[1] == 0.0  # the middle cell starts at the reference
    with matplotlib.rc_context({"text.usetex": False}):
        fig = basin_figure(m)
    ax = fig.axes[0]
    line = next(ln for ln in ax.lines if ln.get_label().endswith("settling time"))
    assert np.isnan(line.get_ydata()[1]) and np.all(np.isfinite(np.asarray(line.get_ydata())[[0, 2]]))
    assert any(ln.get_label() == IN_BAND_LABEL for ln in ax.lines)
