"""The command line: exit codes, messages, JSON shapes (typer's CliRunner)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bad_plants import CATALOGUE
from conftest import GOOD, PLANTS_DIR, ROOT
from dtnmpc_cli.cli import app

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.mark.parametrize("case_id, content, fragment", CATALOGUE, ids=[c[0] for c in CATALOGUE])
def test_bad_plant_files_exit_2_with_place(case_id, content, fragment, write_plant, tmp_path):
    path = write_plant(content)
    before = sorted(os.listdir(tmp_path))
    for command in ("check", "simulate"):
        result = invoke(command, path)
        out = result.output
        assert result.exit_code == 2, (command, out)
        assert "Traceback" not in out
        assert str(path) in out, out
        assert fragment in out, out
    assert sorted(os.listdir(tmp_path)) == before  # no side effect
    assert not Path("/tmp/dtnmpc_pwned").exists()


def test_catalogue_is_large_enough():
    assert len(CATALOGUE) >= 20


def test_toml_syntax_error_names_the_line(write_plant):
    path = write_plant(GOOD.replace("dt = 0.01", "dt = = 0.01"))
    line = GOOD.splitlines().index("dt = 0.01") + 1
    result = invoke("check", path)
    assert result.exit_code == 2
    assert f"{path}:{line}:" in result.output


def test_missing_file_exit_2(tmp_path):
    result = invoke("check", tmp_path / "nope.toml")
    assert result.exit_code == 2
    assert "no such file" in result.output


def test_directory_is_not_a_plant(tmp_path):
    result = invoke("check", tmp_path)
    assert result.exit_code == 2
    assert "not a regular file" in result.output


def test_bad_command_line_exit_2(write_plant):
    path = write_plant(GOOD)
    assert invoke("simulate", path, "--controller", "pid").exit_code == 2
    assert invoke("simulate", path, "--dt", "-1").exit_code == 2
    assert invoke("simulate", path, "--t-final", "0.001").exit_code == 2
    assert invoke("simulate", path, "--integrator", "euler").exit_code == 2
    assert invoke("frobnicate").exit_code == 2


def test_requested_controller_missing_from_file(write_plant):
    path = write_plant(GOOD.replace("[controllers.flc]\ngains = [4.0, 4.0]\n", ""))
    result = invoke("simulate", path, "--controller", "flc")
    assert result.exit_code == 2
    assert "controllers.flc" in result.output
    assert invoke("simulate", path).exit_code == 0  # both = the ones configured


def test_help_shows_examples():
    result = invoke("--help")
    assert result.exit_code == 0
    assert "Example" in result.output
    for command in ("check", "simulate", "report", "reproduce", "montecarlo"):
        r = invoke(command, "--help")
        assert r.exit_code == 0
        assert "Example: dtnmpc " + command in r.output


def test_check_json_shape():
    result = invoke("check", PLANTS_DIR / "pendulum.toml", "--json")
    assert result.exit_code == 0
    doc = json.loads(result.stdout)
    for key, kind in [("plant", str), ("states", list), ("input", str), ("relative_degree", int),
                      ("controllable", bool), ("involutive", bool), ("input_state_linearizable", bool),
                      ("lie_derivatives", list), ("decoupling", str), ("singular_set", list),
                      ("warnings", list)]:
        assert isinstance(doc[key], kind), key
    assert doc["plant"] == "inverted-pendulum"
    assert doc["states"] == ["theta", "omega"]
    assert doc["lie_derivatives"] == ["theta", "omega", "-a*sin(theta) - b*omega"]
    assert doc["decoupling"] == "c"


def test_check_exit_1_when_relative_degree_undefined():
    result = invoke("check", PLANTS_DIR / "ball_beam.toml", "--json")
    assert result.exit_code == 1
    doc = json.loads(result.stdout)
    assert doc["relative_degree"] == 3
    assert doc["status"] == "failed"
    assert "vanishes at x0" in doc["failure"]


def test_check_exit_1_when_not_controllable(write_plant):
    # x2 is not reachable: x2' = -x2 regardless of u
    text = GOOD.replace('f = ["x2", "-k*x1 - x2"]', 'f = ["-x1", "-x2"]').replace('g = ["0", "c"]', 'g = ["c", "0"]')
    result = invoke("check", write_plant(text))
    assert result.exit_code == 1
    assert "not controllable" in result.output


def test_simulate_json_shape():
    result = invoke("simulate", PLANTS_DIR / "pendulum.toml", "--json", "--t-final", "3")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["plant"] == "inverted-pendulum"
    assert [r["controller"] for r in doc["results"]] == ["dtnmpc", "flc"]
    for r in doc["results"]:
        assert r["status"] == "ok"
        assert set(r["metrics"]) >= {"settling_time_s", "overshoot_pct", "u_max_abs", "rise_time_s",
                                     "iae", "ise", "effort", "steady_state_error"}
    assert "v_max_abs" in doc["results"][1]["metrics"]


def test_simulate_table_side_by_side():
    result = invoke("simulate", PLANTS_DIR / "pendulum.toml", "--controller", "both")
    assert result.exit_code == 0
    assert "DT-NMPC" in result.output and "FLC" in result.output
    assert "settling time" in result.output


def test_simulate_out_writes_csv_and_json(tmp_path):
    out = tmp_path / "res"
    result = invoke("simulate", PLANTS_DIR / "pendulum.toml", "--out", out, "--t-final", "1")
    assert result.exit_code == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["inverted-pendulum_dtnmpc_trajectory.csv", "inverted-pendulum_flc_trajectory.csv",
                     "inverted-pendulum_metrics.csv", "inverted-pendulum_metrics.json"]
    lines = (out / "inverted-pendulum_flc_trajectory.csv").read_text().splitlines()
    assert lines[0] == "t,y,r,u,theta,omega,v"
    assert len(lines) == 1 + 101


def test_simulate_failure_exits_1_and_explains(write_plant):
    # the decoupling term cos(x1) vanishes at x1 = pi/2, which FLC drives through
    text = GOOD.replace('g = ["0", "c"]', 'g = ["0", "cos(x1)"]').replace(
        "x0 = [1.0, 0.0]", "x0 = [0.0, 0.0]").replace("reference = 0.0", "reference = 2.0")
    result = invoke("simulate", write_plant(text), "--controller", "flc")
    assert result.exit_code == 1
    assert "singular" in result.output
    assert "vanished" in result.output


def test_python_dash_m_works():
    out = subprocess.run([sys.executable, "-m", "dtnmpc_cli", "check", str(PLANTS_DIR / "pendulum.toml"),
                          "--json"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["relative_degree"] == 2


def test_unusable_out_folder_is_bad_input(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    for command in (["simulate"], ["report"], ["montecarlo", "--samples", "3", "--vary", "m=5%"]):
        r = invoke(command[0], PLANTS_DIR / "pendulum.toml", *command[1:], "--out", afile)
        assert r.exit_code == 2, r.output
        assert "a file of that name exists" in r.output
        assert "settling" not in r.stdout  # refused before any run


def test_flag_errors_name_the_flag():
    r = invoke("simulate", PLANTS_DIR / "pendulum.toml", "--t-final", "nan")
    assert r.exit_code == 2
    assert "error: --t-final must be a positive finite number" in r.output


def test_bad_plant_with_out_creates_nothing(tmp_path, write_plant):
    bad = write_plant("name = 1\n", "bad.toml")
    for command in (["simulate"], ["report"], ["montecarlo", "--samples", "3", "--vary", "m=5%"]):
        r = invoke(command[0], bad, *command[1:], "--out", tmp_path / "new" / "deeper")
        assert r.exit_code == 2, r.output
    assert not (tmp_path / "new").exists()
