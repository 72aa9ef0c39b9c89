"""Report files: CSV rows match the trajectory, JSON shapes, Markdown, atomic writes."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from typer.testing import CliRunner

from conftest import PLANTS_DIR
from dtnmpc_cli.cli import app
from dtnmpc_cli.errors import SpecError
from dtnmpc_cli.pipeline import simulate_plant
from dtnmpc_cli.output.documents import simulate_json
from dtnmpc_cli.output.tables import metrics_markdown, trajectory_csv
from dtnmpc_cli.output.writers import parse_formats, write_report


@pytest.fixture(scope="module")
def result():
    return simulate_plant(PLANTS_DIR / "pendulum.toml", t_final=3.0)


def test_trajectory_csv_rows_match(result):
    for run in result.runs:
        tr = run.trajectory
        rows = list(csv.reader(trajectory_csv(tr).splitlines()))
        header, body = rows[0], rows[1:]
        assert header[:4] == ["t", "y", "r", "u"] and header[4:6] == ["theta", "omega"]
        assert ("v" in header) == (run.controller == "flc")
        data = np.array([[float(c) for c in row] for row in body])
        assert data.shape[0] == len(tr.t)
        assert_allclose(data[:, 0], tr.t, rtol=0, atol=0)
        assert_allclose(data[:, 1], tr.y, rtol=0, atol=0)  # repr round-trips exactly
        assert_allclose(data[:, 3], tr.u, rtol=0, atol=0)
        assert_allclose(data[:, 4:6], tr.x, rtol=0, atol=0)


def test_simulate_json_matches_contract(result):
    doc = json.loads(json.dumps(simulate_json(result)))
    assert doc["plant"] == "inverted-pendulum"
    for r in doc["results"]:
        assert r["status"] == "ok"
        for k in ("settling_time_s", "overshoot_pct", "u_max_abs", "rise_time_s", "iae", "ise",
                  "effort", "steady_state_error"):
            assert k in r["metrics"]
    # the values, recomputed here from each trajectory: the integrals by the trapezoidal rule (u held
    # between samples for the effort), the maxima and the final error directly
    for r, run in zip(doc["results"], result.runs):
        tr = run.trajectory
        m = r["metrics"]
        e = tr.y - tr.r
        assert m["iae"] == pytest.approx(np.trapezoid(np.abs(e), tr.t), rel=1e-9)
        assert m["ise"] == pytest.approx(np.trapezoid(e ** 2, tr.t), rel=1e-9)
        assert m["effort"] == pytest.approx(np.sum(tr.u[:-1] ** 2 * np.diff(tr.t)), rel=1e-9)
        assert m["u_max_abs"] == pytest.approx(np.max(np.abs(tr.u)), rel=1e-11)
        assert m["steady_state_error"] == pytest.approx(tr.r[-1] - tr.y[-1], rel=1e-9, abs=1e-12)
        assert m["rms_error"] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-9)


def test_write_report_files(result, tmp_path):
    paths = write_report(result, tmp_path / "rep", ("png", "svg", "csv", "json", "md"))
    names = sorted(p.name for p in paths)
    assert "inverted-pendulum_response.png" in names and "inverted-pendulum_states.svg" in names
    assert "inverted-pendulum_summary.md" in names
    md = (tmp_path / "rep" / "inverted-pendulum_summary.md").read_text()
    assert "![Output and input](inverted-pendulum_response.png)" in md
    assert metrics_markdown(result) in md
    table = [l for l in md.splitlines() if l.startswith("| ")]
    assert all(l.replace("\\|", "").count("|") == 4 for l in table), table  # metric + 2 controllers
    assert not [p for p in (tmp_path / "rep").iterdir() if p.name.startswith(".")]  # no temp files


def test_interrupted_write_leaves_no_file(tmp_path, monkeypatch):
    import os
    from dtnmpc_cli.output import files

    def boom(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        files.atomic_write_text(tmp_path / "x.csv", "a,b\n")
    assert list(tmp_path.iterdir()) == []


def test_parse_formats():
    assert parse_formats("png, PDF,csv") == ("png", "pdf", "csv")
    with pytest.raises(SpecError, match="choose from"):
        parse_formats("png,gif")


def test_report_cli_prints_paths(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["report", str(PLANTS_DIR / "pendulum.toml"), "--format", "png,csv",
                                 "--t-final", "2"])
    assert r.exit_code == 0, r.output
    out = tmp_path / "inverted-pendulum-report"  # default folder after the plant
    assert (out / "inverted-pendulum_response.png").exists()
    assert str(out.relative_to(tmp_path) / "inverted-pendulum_response.png") in r.stdout


def test_report_cli_bad_format():
    r = CliRunner().invoke(app, ["report", str(PLANTS_DIR / "pendulum.toml"), "--format", "gif"])
    assert r.exit_code == 2 and "gif" in r.output


def test_summary_shows_the_description_literally(tmp_path):
    from conftest import GOOD
    plant = tmp_path / "p.toml"
    plant.write_text(GOOD.replace('name = "test-plant"', 'name = "test-plant"\ndescription = '
                                  '"<script>alert(1)</script>\\n![t](http://example.invalid/t.png)\\u0000'
                                  '\\n# not a heading\\n- not a list\\n<img src=x onerror=alert(1)>"'))
    res = simulate_plant(plant, "flc", t_final=0.5)
    md = (write_report(res, tmp_path / "rep", ("md",))[0]).read_text()
    assert "\x00" not in md
    assert "<script" not in md and "<img" not in md and "&lt;script&gt;" in md
    assert "![t](" not in md and "\\!\\[t\\]" in md
    assert "\n# not a heading" not in md and "\n- not a list" not in md


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=200))
def test_md_text_never_lets_markup_through(text):
    from dtnmpc_cli.output.tables import md_text
    out = md_text(text)
    assert "<" not in out and ">" not in out
    assert not any(ord(c) < 32 and c != "\n" for c in out)
    for i, c in enumerate(out):  # every Markdown special character is escaped
        if c in "`*_[]!|~":
            assert out[i - 1] == "\\" and (i < 2 or out[i - 2] != "\\" or out[i - 3] == "\\"), (text, out)
    for line in out.split("  \n"):
        assert line[:1] not in "#+-=" or not line, (text, out)


def test_report_table_goes_to_stderr_with_its_own_title(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["report", str(PLANTS_DIR / "pendulum.toml"), "--format", "csv",
                                 "--t-final", "1", "--out", "r"])
    assert r.exit_code == 0, r.output
    assert "dtnmpc report: inverted-pendulum" in r.stderr and "dtnmpc simulate" not in r.output
    assert r.stdout.splitlines() == ["r/inverted-pendulum_dtnmpc_trajectory.csv",
                                     "r/inverted-pendulum_flc_trajectory.csv", "r/inverted-pendulum_metrics.csv"]


@pytest.mark.parametrize("reference", ['"0.5*sin(t)"', '"0.2 + 0.1*t"'])
def test_check_renders_a_quasi_static_u_d(write_plant, reference):
    text = (PLANTS_DIR / "pendulum.toml").read_text().replace("reference = 0.0", f"reference = {reference}")
    path = write_plant(text)
    for args in (["check", str(path)], ["check", str(path), "--json"]):
        res = CliRunner().invoke(app, args)
        assert res.exit_code == 0, res.output
        assert "internal error" not in res.output
    res = CliRunner().invoke(app, ["check", str(path)])
    assert "quasi-static" in res.output
    doc = json.loads(CliRunner().invoke(app, ["check", str(path), "--json"]).stdout)
    assert doc["controllers"]["dtnmpc"]["u_d_quasi_static"] is True
    assert isinstance(doc["controllers"]["dtnmpc"]["u_d"], float)


def test_non_finite_design_values_render_alike_in_check_and_json(write_plant):
    text = '''
name = "dec-inf"
[parameters]
c = 1e300
[model]
states = ["x"]
input = "u"
f = ["-x"]
g = ["c*x**2"]
h = "x"
[simulation]
dt = 0.01
t_final = 2.0
x0 = [1e10]
reference = 1e10
[controllers.dtnmpc]
Ty = 0.5
lambda = 0.01
kh = 10
Rbar = 0.1
'''
    path = write_plant(text)
    table = CliRunner().invoke(app, ["check", str(path)])
    js = CliRunner().invoke(app, ["check", str(path), "--json"])
    assert table.exit_code == js.exit_code
    assert "internal error" not in table.output + js.output
    # the decoupling term overflows at x0: not determined there (exit 1), in both forms alike
    assert table.exit_code == 1
    assert "cannot be evaluated at x0" in table.stdout
    doc = json.loads(js.stdout)
    assert doc["decoupling_at_x0"] is None
    assert doc["relative_degree"] is None or "dtnmpc" not in doc["controllers"] or \
        doc["controllers"]["dtnmpc"]["H_at_x0"][-1] is None


def test_overflowing_flc_design_exits_2_naming_the_key(write_plant):
    text = (PLANTS_DIR / "pendulum.toml").read_text()
    text = text.replace('gains = [3.0, "0.7 + b"]', "bessel_settling_time = 1e-200")
    path = write_plant(text)
    for args in (["check", str(path)], ["check", str(path), "--json"], ["simulate", str(path)]):
        res = CliRunner().invoke(app, args)
        assert res.exit_code == 2, res.output
        assert "controllers.flc.bessel_settling_time" in res.output


def _status_row(res) -> tuple[list[str], list[str]]:
    """The simulate table's status cells: (plain text, markup)."""
    from rich.text import Text
    from dtnmpc_cli.output.console import simulate_renderables
    table = simulate_renderables(res)[0]
    row = [c._cells[0] for c in table.columns]
    assert row[0] == "status"
    return [Text.from_markup(c).plain for c in row[1:]], row[1:]


@pytest.mark.parametrize("t_final, settled", [(0.5, False), (None, True)])
def test_an_ok_run_that_has_not_settled_is_shown_so(t_final, settled):
    """Table and Markdown say "ok (not settled)"; the JSON and CSV keep the contract's "ok"."""
    from dtnmpc_cli.output.tables import metrics_csv, summary_markdown
    res = simulate_plant(PLANTS_DIR / "pendulum.toml", t_final=t_final)
    assert all(r.status == "ok" for r in res.runs)
    assert all((r.metrics.settling_time_s is not None) == settled for r in res.runs)
    shown = "ok" if settled else "ok (not settled)"
    cells, markup = _status_row(res)
    assert cells == [shown] * len(res.runs)
    colour = "green" if settled else "yellow"
    assert markup == [f"[{colour}]{shown}[/]"] * len(res.runs)
    md_row = next(line for line in metrics_markdown(res).splitlines() if line.startswith("| status"))
    assert md_row == "| status | " + " | ".join([shown] * len(res.runs)) + " |"
    assert md_row in summary_markdown(res, {})
    assert [r["status"] for r in simulate_json(res)["results"]] == ["ok"] * len(res.runs)
    assert [row["status"] for row in csv.DictReader(metrics_csv(res).splitlines())] == ["ok"] * len(res.runs)


def test_a_failed_run_keeps_its_failure_word_in_the_table(tmp_path):
    # h = x1^2 + x2^2, g = [0, 1]: the decoupling term 2 x2 vanishes on the way to x* = (0.5, 0)
    from conftest import ON_SET
    path = tmp_path / "p.toml"
    path.write_text(ON_SET.format(g='["0", "1"]', h="x1**2 + x2**2", w=0.25, gains="[4.0]"))
    res = simulate_plant(path)
    words = [r.status for r in res.runs]
    assert words == ["singular", "singular"]
    cells, markup = _status_row(res)
    assert cells == words and markup == ["[red]singular[/]"] * 2
