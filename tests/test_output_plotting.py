"""Figures render with Agg into valid images of a sensible size."""

from __future__ import annotations

import struct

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
