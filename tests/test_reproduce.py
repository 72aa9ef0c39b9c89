"""`reproduce` sets both tables beside the measurements, and explains what does not reproduce."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from dtnmpc_cli.cli import app
from dtnmpc_cli.studies.reproduce import PAPER_TABLES, reproduce


@pytest.fixture(scope="module")
def tables():
    return reproduce()


def test_both_tables_with_every_row(tables):
    assert [t.table for t in tables] == ["Table 2", "Table 4"]
    for t in tables:
        assert len(t.rows) == 6
        for r in t.rows:
            assert r.paper == PAPER_TABLES[t.table][2][r.controller][r.metric]
            assert r.small or r.explanation  # every difference that is not small is explained


def test_pendulum_rows(tables):
    rows = {(r.controller, r.metric): r for r in tables[1].rows}
    assert rows["dtnmpc", "u_max_abs"].small
    assert rows["dtnmpc", "settling_time_s"].measured == pytest.approx(2.51, abs=0.02)
    assert "1 % band" in rows["dtnmpc", "settling_time_s"].explanation
    assert "max|v|" in rows["flc", "u_max_abs"].explanation


def test_flexible_joint_is_honest(tables):
    rows = {(r.controller, r.metric): r for r in tables[0].rows}
    assert rows["dtnmpc", "settling_time_s"].measured is None
    assert "not reproduced" in rows["dtnmpc", "settling_time_s"].explanation
    assert "does not reproduce" in rows["flc", "overshoot_pct"].explanation
    assert rows["flc", "u_max_abs"].small


def test_reproduce_cli_json():
    r = CliRunner().invoke(app, ["reproduce", "--json"])
    assert r.exit_code == 0
    doc = json.loads(r.stdout)
    assert [t["table"] for t in doc["tables"]] == ["Table 2", "Table 4"]


def test_reproduce_cli_table_and_figures(tmp_path):
    r = CliRunner().invoke(app, ["reproduce", "--out", str(tmp_path)])
    assert r.exit_code == 0
    assert "Table 2" in r.stdout and "Table 4" in r.stdout and "not settled" in r.stdout
    assert (tmp_path / "inverted-pendulum_response.png").exists()
    assert (tmp_path / "flexible-joint_response.png").exists()
