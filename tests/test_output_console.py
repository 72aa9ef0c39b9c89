"""The rich tables of check and simulate (output.console)."""

from __future__ import annotations

import csv
import json

import pytest
from conftest import PLANTS_DIR
from typer.testing import CliRunner

from dtnmpc_cli.cli import app
from dtnmpc_cli.output.documents import simulate_json
from dtnmpc_cli.output.tables import metrics_markdown
from dtnmpc_cli.pipeline import simulate_plant


@pytest.fixture(scope="module")
def result():
    return simulate_plant(PLANTS_DIR / "pendulum.toml", t_final=3.0)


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


def test_mimo_check_shows_each_outputs_design(monkeypatch):
    # the minimum-phase quadruple tank: rho = [1, 1], Ty = 20 per output, kh = 10, dt = 1 s. The paper
    # weighting's row rho of T_hat is k_h dt tau [1, tau] = [200, 4000], so the lambda = 0 error
    # polynomial is s + 1/tau = s + 0.05; a first-order FLC channel has its gain equal to minus its pole
    monkeypatch.setenv("COLUMNS", "200")
    path = str(PLANTS_DIR / "quadruple_tank_minphase.toml")
    r = CliRunner().invoke(app, ["check", path])
    assert r.exit_code == 0, r.output
    out = " ".join(r.stdout.split())
    doc = json.loads(CliRunner().invoke(app, ["check", path, "--json"]).stdout)
    for i, name in enumerate(("h1", "h2")):
        assert f"output {name}: T_y = [1, 20], row rho of T_hat (paper: k_h dt T_y T_y^T) = [200, 4000]" in out
        (gain,) = doc["controllers"]["flc"]["gains"][i]
        ((pole_re, pole_im),) = doc["controllers"]["flc"]["poles"][i]
        assert pole_im == 0 and gain == pytest.approx(-pole_re, rel=1e-12)
        assert f"output {name}: gains k_0..k_(rho-1) = [{gain:.6g}], poles = {pole_re:.4g}" in out
    assert out.count("error dynamics at lambda = 0 (the weighting's target, not the loop's poles when lambda "
                     "matters): s + 0.05: roots -0.05") == 2, out
    u_d = doc["controllers"]["dtnmpc"]["u_d"]
    assert f"u_d = [{u_d[0]:.6g}, {u_d[1]:.6g}]" in out


def test_mimo_simulate_labels_the_step_metrics_of_an_output_whose_reference_varies(write_plant, monkeypatch):
    from conftest import MIMO_GOOD
    text = MIMO_GOOD.replace("reference = [0.0, 0.2]", 'reference = ["0.1*sin(t)", 0.2]')
    assert text != MIMO_GOOD
    monkeypatch.setenv("COLUMNS", "200")
    r = CliRunner().invoke(app, ["simulate", str(write_plant(text, "m.toml"))])
    assert r.exit_code == 0, r.output
    rows = [" ".join(line.replace("│", " ").split()) for line in r.stdout.splitlines()]
    step = [row for row in rows if row.startswith("step settling time")]
    plain = [row for row in rows if row.startswith("settling time")]
    assert len(step) == 1 and "(to r(t_final))" in step[0] and len(plain) == 1, rows


def test_check_text_of_one_input_prints_zero_dynamics_only_below_the_order():
    runner = CliRunner()
    out = runner.invoke(app, ["check", str(PLANTS_DIR / "two_tank.toml")], env={"COLUMNS": "100"}).output
    assert "zero dynamics: dimension 1: stable (minimum phase): the zeros of the linearisation" in out
    out = runner.invoke(app, ["check", str(PLANTS_DIR / "pendulum.toml")], env={"COLUMNS": "100"}).output
    assert "zero dynamics" not in out


# ------------------------------------------------------------------ tune

@pytest.fixture(scope="module")
def tuned():
    from dtnmpc_cli.studies.tuning import Specs, tune_plant
    return tune_plant(PLANTS_DIR / "flexible_joint.toml", "both",
                      Specs(settling_time_s=3.0, overshoot_pct=0.5, u_max_abs=75.0), budget=3)


def _tune_text(outcome, width: int = 200) -> str:
    from rich.console import Console

    from dtnmpc_cli.output.console import tune_renderables
    console = Console(width=width, record=True, file=open("/dev/null", "w"))  # noqa: SIM115
    for part in tune_renderables(outcome):
        console.print(part)
    return console.export_text()


def test_tune_table_uses_simulates_labels_units_and_words(tuned):
    text = _tune_text(tuned)
    assert "specs: settling time <= 3 s, overshoot <= 0.5 %, max |u| <= 75 V;" in text
    for label in ("settling time (2 %), s", "overshoot, %", "max |u|, V", "rise time 10-90 %, s", "IAE"):
        assert f"│ {label} " in text, label
    assert "settling_time_s" not in text and "u_max_abs" not in text and "n/a" not in text
    # the file's DT-NMPC tuning does not settle: said as simulate says it
    dt = next(r for r in tuned.results if r.controller == "dtnmpc")
    assert dt.current["metrics"]["settling_time_s"] is None
    assert "not settled" in text
    assert "misses overshoot <= 0.5 %: " in text
    assert "max |u| <= 75 :" not in text  # no unit-less spec with a dangling space
    assert "max |u|, V" in text.split("Pareto set")[1] and "settling, s" in text  # the Pareto table's columns too


def test_tune_table_renders_the_accurate_check_and_the_validation(tuned):
    import dataclasses
    r = next(r for r in tuned.results if r.controller == "flc")
    vm = {**r.metrics, "settling_time_s": 1.93, "overshoot_pct": 0.41, "u_max_abs": 58.2}
    ver = {"integrator": "rk45", "dt": 0.01, "metrics": vm, "meets_specs": False, "checked": 3,
           "misses": [{"spec": "u_max_abs", "limit": 75.0, "value": 80.5, "by": 5.5}]}
    val = {"samples": 200, "seed": 11, "share_meeting_specs": 0.955, "share_lower_95": 0.9163,
           "p95": {"settling_time_s": 2.51, "overshoot_pct": 0.47, "u_max_abs": 70.1}, "failed": 2,
           "meets_specs": True, "misses": []}
    pareto = [{**e, "verification": {"integrator": "rk45", "metrics": e["metrics"], "meets_specs": i % 2 == 0}}
              for i, e in enumerate(r.pareto)]
    r2 = dataclasses.replace(r, verification=ver, validation=val, pareto=pareto)
    text = _tune_text(dataclasses.replace(tuned, results=(r2,)))
    head = next(line for line in text.splitlines() if "nearest" in line or "tuned" in line)
    assert "rk45 check" in head and "same, dt = 0.01 s" in text
    row = next(line for line in text.splitlines() if line.startswith("│ settling time (2 %), s"))
    assert row.rstrip("│ ").endswith("1.93")
    assert next(line for line in text.splitlines() if line.startswith("│ max |u|, V")).rstrip("│ ").endswith("58.2")
    assert next(line for line in text.splitlines() if line.startswith("│ specs")).rstrip("│ ").endswith("misses")
    assert "rk45 check misses max |u| <= 75 V: 80.5 (by 5.5)" in text
    assert "rk45 check: 3 candidate(s) re-run" in text
    assert ("validated on 200 fresh plants (seed 11): 95.5 % meet every spec (95 % lower bound 91.63 %), p95 "
            "settling time 2.51 s, overshoot 0.47 %, max |u| 70.1 V; 2 runs failed: meets the specs") in text
    pareto_text = text.split("Pareto set")[1]
    assert "rk45" in pareto_text.splitlines()[2]  # a column header
    assert pareto_text.count("meets") == (len(pareto) + 1) // 2 and pareto_text.count("misses") == len(pareto) // 2
    # without the records the table is as before: no check column, no validation line
    bare = dataclasses.replace(r, verification=None, validation=None,
                               pareto=[{k: v for k, v in e.items() if k != "verification"} for e in r.pareto])
    plain = _tune_text(dataclasses.replace(tuned, results=(bare,)))
    assert "rk45" not in plain and "validated" not in plain and "│ specs" not in plain


def test_tune_spec_line_of_several_inputs_with_different_units_has_no_u_unit():
    from types import SimpleNamespace

    from dtnmpc_cli.output.console import _input_unit, _spec_text
    from dtnmpc_cli.pipeline import load_plant
    plant, _ = load_plant(PLANTS_DIR / "planar_vtol.toml")
    units = {plant.unit(n) for n in plant.input_names}
    assert _input_unit(plant) == (units.pop() if len(units) == 1 else "")
    assert _spec_text("u_max_abs", 75.0, "") == "max |u| <= 75"
    assert _spec_text("u_max_abs", 75.0, "V") == "max |u| <= 75 V"
    assert _spec_text("settling_time_s", 3.0, "V") == "settling time <= 3 s"
    two = SimpleNamespace(input_names=("a", "b"), unit={"a": "N", "b": "N m"}.get)
    assert _input_unit(two) == ""


def test_control_characters_of_a_plant_never_reach_the_terminal_from_a_table(tmp_path):
    """The check table's file row shows the plant's path: an ESC in it is shown as \\x1b."""
    from conftest import GOOD
    path = tmp_path / "p\x1b[2J\x07.toml"
    path.write_text(GOOD)
    res = CliRunner().invoke(app, ["check", str(path)])
    assert res.exit_code == 0, res.output
    assert "\x1b" not in res.output and "\x07" not in res.output
    assert "\\x1b[2J\\x07" in " ".join(res.output.split()).replace(" ", "") or "\\x1b" in res.output
