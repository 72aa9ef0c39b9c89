"""The JSON documents (output.documents) against the contract and the library."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import PLANTS_DIR
from typer.testing import CliRunner

from dtnmpc_cli.cli import app
from dtnmpc_cli.output.documents import check_json, simulate_json
from dtnmpc_cli.pipeline import simulate_plant


@pytest.fixture(scope="module")
def result():
    return simulate_plant(PLANTS_DIR / "pendulum.toml", t_final=3.0)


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
        tr = run.trajectory.channel(0)  # one output and input: 1-D arrays
        m = r["metrics"]
        e = tr.y - tr.r
        assert m["iae"] == pytest.approx(np.trapezoid(np.abs(e), tr.t), rel=1e-9)
        assert m["ise"] == pytest.approx(np.trapezoid(e ** 2, tr.t), rel=1e-9)
        assert m["effort"] == pytest.approx(np.sum(tr.u[:-1] ** 2 * np.diff(tr.t)), rel=1e-9)
        assert m["u_max_abs"] == pytest.approx(np.max(np.abs(tr.u)), rel=1e-11)
        assert m["steady_state_error"] == pytest.approx(tr.r[-1] - tr.y[-1], rel=1e-9, abs=1e-12)
        assert m["rms_error"] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-9)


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


@pytest.mark.slow
def test_mimo_simulate_document_is_keyed_by_output_and_input_name():
    """The contract's MIMO form: metrics by output name, input_metrics by input name, u0 a list."""
    import numpy as np
    res = simulate_plant(PLANTS_DIR / "two_link_arm.toml", "flc")
    doc = simulate_json(res)["results"][0]
    assert set(doc["metrics"]) == {"q1", "q2"} and set(doc["input_metrics"]) == {"tau1", "tau2"}
    assert "u_max_abs" not in doc["metrics"]["q1"] and "settling_time_s" not in doc["input_metrics"]["tau1"]
    traj = res.runs[0].trajectory
    for j, name in enumerate(("tau1", "tau2")):
        # max |u| over the applied inputs, each input on its own
        assert doc["input_metrics"][name]["u_max_abs"] == pytest.approx(np.max(np.abs(traj.u[:, j])), rel=1e-11)
        assert doc["u0"][j] == pytest.approx(traj.u[0, j], rel=1e-11)
    for i, name in enumerate(("q1", "q2")):
        e = traj.y[:, i] - traj.r[:, i]
        assert doc["metrics"][name]["rms_error"] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-3)


@pytest.mark.parametrize("name, level", [("pendulum", "ok"), ("quadruple_tank_nonminphase", "unstable"),
                                         ("quadruple_tank_minphase", "ok"), ("planar_vtol", "failed"),
                                         ("tora", "undecided")])
def test_check_json_verdict_level_is_ok_only_for_a_stable_design(name, level):
    # "status" says whether the laws can be designed (the non-minimum-phase tank: ok); a script that
    # must know whether the design works reads verdict_level, ok only when every loop is stable
    from dtnmpc_cli.pipeline import check_plant
    doc = check_json(check_plant(PLANTS_DIR / f"{name}.toml"))
    assert doc["verdict_level"] == level and isinstance(doc["verdict"], str) and doc["verdict"]
    assert doc["status"] == ("failed" if level == "failed" else "ok")


def test_check_json_of_unstable_zero_dynamics_with_one_input_is_unstable(write_plant):
    from test_simulate import UNSTABLE_ZERO_DYNAMICS

    from dtnmpc_cli.pipeline import check_plant
    doc = check_json(check_plant(write_plant(UNSTABLE_ZERO_DYNAMICS, "uzd.toml")))
    assert doc["status"] == "ok" and doc["verdict_level"] == "unstable" and "unstable" in doc["verdict"]


@pytest.mark.parametrize("name, minimum_phase", [("two_tank", True), ("tora", None), ("pendulum", "absent")])
def test_check_json_of_one_input_has_zero_dynamics_only_below_the_order(name, minimum_phase):
    # rho < n: the zero dynamics as for several inputs (two tanks: the zero -a2 sqrt(g/(2 h2)) / A2 of the
    # lower tank, stable; TORA: +-j, undecided); rho = n (pendulum): no key, the document as before
    from dtnmpc_cli.pipeline import check_plant
    doc = check_json(check_plant(PLANTS_DIR / f"{name}.toml"))
    if minimum_phase == "absent":
        assert "zero_dynamics" not in doc
        return
    zd = doc["zero_dynamics"]
    assert set(zd) == {"dimension", "zeros", "minimum_phase", "equilibrium", "note"}
    assert zd["dimension"] == (1 if name == "two_tank" else 2)
    assert zd["minimum_phase"] is minimum_phase
    if name == "two_tank":  # A2 h2' = k1 sqrt(h1) - k2 sqrt(h2): d/dh2 = -k2 / (2 A2 sqrt(h2*))
        h2 = zd["equilibrium"]["x"][1]
        assert zd["zeros"] == [[pytest.approx(-0.1 / (2 * 0.5 * np.sqrt(h2)), rel=1e-9), 0.0]]
    else:  # the TORA's internal oscillator: zeros +-j, on the imaginary axis
        assert sorted(z[1] for z in zd["zeros"]) == [pytest.approx(-1.0), pytest.approx(1.0)]


# ------------------------------------------------------------------ tune --json

@pytest.fixture(scope="module")
def tuned():
    from dtnmpc_cli.studies.tuning import Specs, tune_plant
    return tune_plant(PLANTS_DIR / "flexible_joint.toml", "flc",
                      Specs(settling_time_s=3.0, overshoot_pct=0.5, u_max_abs=75.0), budget=3)


def _noisy(metrics: dict) -> dict:
    """Metrics as an accurate re-run or a percentile may carry them: representation noise, round-off, NaN."""
    return {**metrics, "settling_time_s": 1.4800000000000002, "steady_state_error": -2.95e-156,
            "overshoot_pct": 1e-13, "rise_time_s": float("nan"), "iae": 2.5100000000000002}


def test_tune_json_cleans_every_metric_as_simulate_does(tuned):
    import dataclasses
    import math

    from dtnmpc_cli.output.documents import dumps, tune_json
    r = tuned.results[0]
    m = _noisy(r.metrics)
    ver = {"integrator": "rk45", "dt": 0.01, "metrics": m, "meets_specs": False,
           "misses": [{"spec": "overshoot_pct", "limit": 0.5, "value": 0.9600000000000001, "by": 0.46}], "checked": 2}
    val = {"samples": 50, "seed": 7, "share_meeting_specs": 0.9, "share_lower_95": 0.7819999999999999,
           "p95": {"settling_time_s": 1.4812345, "overshoot_pct": 1e-13, "u_max_abs": None,
                   "steady_state_error": -2.95e-156}, "failed": 0, "meets_specs": True, "misses": []}
    r = dataclasses.replace(
        r, metrics=m, current={**r.current, "metrics": _noisy(r.current["metrics"])},
        pareto=[{**e, "metrics": _noisy(e["metrics"]),
                 "verification": {"integrator": "rk45", "metrics": _noisy(e["metrics"]), "meets_specs": True}}
                for e in r.pareto],
        robust={"p95": {"settling_time_s": 1.4812345, "steady_state_error": -2.95e-156}, "failed": 0, "samples": 5},
        verification=ver, validation=val)
    doc = json.loads(dumps(tune_json(dataclasses.replace(tuned, results=(r,)))))
    (d,) = doc["results"]
    assert d["verification"]["integrator"] == "rk45" and d["verification"]["checked"] == 2
    assert d["verification"]["misses"][0]["value"] == 0.96
    assert d["validation"]["share_lower_95"] == 0.782 and d["validation"]["samples"] == 50
    runs = [d["metrics"], d["current"]["metrics"], d["verification"]["metrics"],
            *[e["metrics"] for e in d["pareto"]], *[e["verification"]["metrics"] for e in d["pareto"]]]
    assert d["pareto"] and all(e["verification"]["meets_specs"] is True for e in d["pareto"])
    for mm in runs:  # on the dt grid, round-off 0, no NaN, noise gone
        assert mm["settling_time_s"] == 1.48 and mm["steady_state_error"] == 0.0 and mm["overshoot_pct"] == 0.0
        assert mm["rise_time_s"] is None and mm["iae"] == 2.51
        assert isinstance(mm["u_max_abs"], float) and mm["u_max_abs"] > 0
    for p95 in (d["robust"]["p95"], d["validation"]["p95"]):  # percentiles: off the grid, round-off 0
        assert p95["settling_time_s"] == 1.4812345 and p95["steady_state_error"] == 0.0
    assert d["validation"]["p95"]["overshoot_pct"] == 0.0 and d["validation"]["p95"]["u_max_abs"] is None
    # a result without the new records has none of their keys; its other numbers are unchanged
    bare = dataclasses.replace(tuned.results[0], verification=None, validation=None)
    plain = tune_json(dataclasses.replace(tuned, results=(bare,)))["results"][0]
    assert "verification" not in plain and "validation" not in plain
    assert plain["tuning"] == tuned.results[0].tuning and plain["misses"] == tuned.results[0].misses
    for k, v in tuned.results[0].metrics.items():
        assert plain["metrics"][k] == pytest.approx(v, rel=1e-11, abs=1e-12) or (v is None and plain["metrics"][k] is None)
    assert not any(isinstance(v, float) and not math.isfinite(v) for v in plain["metrics"].values())


def test_tune_json_cleans_each_channel_of_several_outputs():
    import dataclasses
    from types import SimpleNamespace

    from dtnmpc_cli.output.documents import tune_result_json
    from dtnmpc_cli.pipeline import load_plant
    from dtnmpc_cli.studies.tuning import TuneResult
    plant, settings = load_plant(PLANTS_DIR / "two_link_arm.toml")
    ch = {"settling_time_s": 1.0000000000000002, "steady_state_error": 3e-17, "overshoot_pct": 2.0}
    ins = {"u_max_abs": 10.0, "du_max_abs": 1e-14}
    m = {name: dict(ch) for name in plant.output_names} | {"input_metrics": {n: dict(ins) for n in plant.input_names}}
    r = TuneResult("flc", True, {"bessel_settling_time": [1.0, 1.0]}, m, [], 1, [], {"tuning": None, "metrics": m}, {})
    outcome = SimpleNamespace(plant=plant, settings=settings)
    d = tune_result_json(dataclasses.replace(r, verification={"integrator": "rk45", "dt": 0.01, "metrics": m,
                                                              "meets_specs": True, "misses": [], "checked": 1}),
                         outcome)
    for mm in (d["metrics"], d["current"]["metrics"], d["verification"]["metrics"]):
        for name in plant.output_names:
            assert mm[name] == {"settling_time_s": 1.0, "steady_state_error": 0.0, "overshoot_pct": 2.0}
        for name in plant.input_names:
            assert mm["input_metrics"][name] == {"u_max_abs": 10.0, "du_max_abs": 0.0}
