"""CSV and Markdown text (output.tables): trajectories, metrics, the summary."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest
from conftest import PLANTS_DIR
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from dtnmpc_cli.output.tables import metric_rows, trajectory_csv
from dtnmpc_cli.output.writers import write_report
from dtnmpc_cli.pipeline import simulate_plant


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
        assert_allclose(data[:, 1], tr.y[:, 0], rtol=0, atol=0)  # repr round-trips exactly
        assert_allclose(data[:, 3], tr.u[:, 0], rtol=0, atol=0)
        assert_allclose(data[:, 4:6], tr.x, rtol=0, atol=0)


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


@pytest.mark.slow
def test_mimo_trajectory_csv_names_each_output_reference_and_input():
    res = simulate_plant(PLANTS_DIR / "two_link_arm.toml", "flc")
    traj = res.runs[0].trajectory
    rows = list(csv.reader(io.StringIO(trajectory_csv(traj, res.plant.output_names, res.plant.input_names))))
    assert rows[0] == ["t", "y_q1", "y_q2", "r_q1", "r_q2", "u_tau1", "u_tau2", *traj.state_names, "v_q1", "v_q2"]
    assert len(rows) == len(traj.t) + 1
    k = 37
    assert float(rows[k + 1][2]) == traj.y[k, 1] and float(rows[k + 1][6]) == traj.u[k, 1]


def test_trajectory_csv_states_named_like_a_column_are_prefixed():
    # states "y", "r" and "v" (a velocity): a reader by name must get the state, not the output,
    # the reference or the FLC's virtual input; the DT-NMPC file names them the same way
    import csv
    import io

    from conftest import GOOD, plant_from_text

    from dtnmpc_cli.pipeline import simulate_plant
    text = (GOOD.replace('states = ["x1", "x2"]', 'states = ["y", "v"]').replace('"x2"', '"v"')
            .replace('"-k*x1 - x2"', '"-k*y - v"').replace('h = "x1"', 'h = "y"'))
    result = simulate_plant(plant_from_text(text), t_final=0.5)
    heads = {}
    for run in result.runs:
        text_csv = trajectory_csv(run.trajectory)
        rows = list(csv.DictReader(io.StringIO(text_csv)))
        heads[run.controller] = text_csv.splitlines()[0]
        assert [float(r["state_v"]) for r in rows] == [float(v) for v in run.trajectory.x[:, 1]]
        assert [float(r["state_y"]) for r in rows] == [float(v) for v in run.trajectory.x[:, 0]]
        if run.controller == "flc":
            assert [float(r["v"]) for r in rows[:-1]] == [float(v) for v in run.trajectory.v[:-1, 0]]
    assert heads == {"dtnmpc": "t,y,r,u,state_y,state_v", "flc": "t,y,r,u,state_y,state_v,v"}


def test_error_metrics_carry_the_outputs_unit_and_a_dimensionless_unit_is_not_shown(tmp_path):
    from conftest import GOOD

    from dtnmpc_cli.output.tables import metric_label
    assert metric_label("iae", unit_y="rad") == "IAE, rad s"
    assert metric_label("ise", unit_y="rad") == "ISE, rad^2 s"
    assert metric_label("steady_state_error", unit_y="m").endswith(", m")
    assert metric_label("iae") == "IAE"  # no unit given: none shown
    plant = tmp_path / "p.toml"
    plant.write_text(GOOD.replace('h = "x1"', 'h = "x1"\nunits = { x1 = "m", u = "1" }'))
    res = simulate_plant(plant, "flc", t_final=0.5)
    rows = dict(metric_rows(res))
    assert "IAE, m s" in rows and "max |u|" in rows  # "1": dimensionless, no ", 1"
    assert res.plant.unit("u") == "" and res.plant.unit("x1") == "m"
