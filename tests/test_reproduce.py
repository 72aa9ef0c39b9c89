"""`reproduce` sets both tables beside the measurements, and explains what does not reproduce."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from dtnmpc_cli.cli import app
from dtnmpc_cli.reproduce import PAPER_TABLES, reproduce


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


def test_reproduce_cli_json(tables):
    r = CliRunner().invoke(app, ["reproduce", "--json"])
    assert r.exit_code == 0
    doc = json.loads(r.stdout)
    assert [t["table"] for t in doc["tables"]] == ["Table 2", "Table 4"]
    # every row carries the paper's value, the measured one and their difference, as the library has them
    for t_doc, t in zip(doc["tables"], tables):
        assert t_doc["plant_file"] == t.plant_file and len(t_doc["rows"]) == len(t.rows) == 6
        for row, ref in zip(t_doc["rows"], t.rows):
            assert (row["controller"], row["metric"], row["small"]) == (ref.controller, ref.metric, ref.small)
            assert row["paper"] == PAPER_TABLES[t.table][2][ref.controller][ref.metric]
            if ref.measured is None:
                assert row["measured"] is None and row["difference"] is None
            else:
                assert row["measured"] == pytest.approx(ref.measured, rel=1e-11)
                assert row["difference"] == pytest.approx(row["measured"] - row["paper"], rel=1e-9, abs=1e-12)
            assert row["explanation"] == ref.explanation
    rows = {(t["table"], r["controller"], r["metric"]): r["measured"] for t in doc["tables"] for r in t["rows"]}
    # independent references (docs/paper-analysis.md secs. 2 and 6): the pendulum's DT-NMPC u(0) by
    # law (20) at x0 = [pi, 0], and the flexible joint's FLC u(0) = k0 pi / (f c) with f c = 2
    c = 1 / (0.104 * 0.98 ** 2)
    u0 = 0.01 * 0.18 * c * math.pi / (0.01 * 0.18 ** 2 * c ** 2 + 0.02 * 0.1)
    assert rows["Table 4", "dtnmpc", "u_max_abs"] == pytest.approx(u0, rel=1e-9)
    k0 = float(np.real(np.prod([5.0093, 3.9668 + 3.7845j, 3.9668 - 3.7845j])))
    assert rows["Table 2", "flc", "u_max_abs"] == pytest.approx(k0 * math.pi / 2, rel=1e-3)


@pytest.mark.slow
def test_reproduce_cli_table_and_figures(tmp_path):
    r = CliRunner().invoke(app, ["reproduce", "--out", str(tmp_path)])
    assert r.exit_code == 0
    assert "Table 2" in r.stdout and "Table 4" in r.stdout and "not settled" in r.stdout
    assert (tmp_path / "inverted-pendulum_response.png").exists()
    assert (tmp_path / "flexible-joint_response.png").exists()
