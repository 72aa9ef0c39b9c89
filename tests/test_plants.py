"""Every shipped plant loads, checks with the right verdicts, and simulates sensibly."""

from __future__ import annotations

import json
import time as _time

import pytest
from conftest import PLANTS_DIR, SHIPPED
from typer.testing import CliRunner as _CliRunner

from dtnmpc_cli.cli import app as _app
from dtnmpc_cli.errors import AnalysisError
from dtnmpc_cli.pipeline import check_plant, simulate_plant

# plant file -> (relative degree, controllable, involutive, input-state linearisable, check passes)
VERDICTS = {
    "pendulum.toml": (2, True, True, True, True),
    "flexible_joint.toml": (3, True, True, True, True),
    "cart_pendulum.toml": (2, True, True, True, True),
    "two_tank.toml": (1, True, True, True, True),
    "tora.toml": (2, True, True, True, True),
    "ball_beam.toml": (3, True, False, False, False),
    # square MIMO plants: the vector relative degree
    "quadruple_tank_minphase.toml": ((1, 1), True, True, True, True),
    "quadruple_tank_nonminphase.toml": ((1, 1), True, True, True, True),
    "two_link_arm.toml": ((2, 2), True, True, True, True),
    "planar_vtol.toml": ((2, 2), True, False, False, False),
}


def test_every_shipped_plant_has_a_verdict():
    assert sorted(VERDICTS) == SHIPPED


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_plant_checks(name):
    result = check_plant(PLANTS_DIR / name)
    a = result.analysis
    rho, ctrb, inv, isl, passes = VERDICTS[name]
    degree = a.relative_degrees if result.plant.is_mimo else a.relative_degree
    assert (degree, a.controllable, a.involutive, a.input_state_linearizable) == (rho, ctrb, inv, isl)
    assert (result.failure is None) == passes
    text = (PLANTS_DIR / name).read_text()
    assert text.lstrip().startswith("#"), "each shipped plant is commented for a new reader"


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_plant_simulates(name):
    rho, *_, passes = VERDICTS[name]
    if not passes:
        with pytest.raises(AnalysisError, match="not defined at the initial state|singular at every state"):
            simulate_plant(PLANTS_DIR / name)
        return
    result = simulate_plant(PLANTS_DIR / name)
    assert {r.controller for r in result.runs} == {"dtnmpc", "flc"}
    if name == "quadruple_tank_nonminphase.toml":
        # the unstable zero dynamics: while the levels track, tank 4 drains until sqrt(h4) is undefined
        for run in result.runs:
            assert run.status == "domain_error", (run.controller, run.status)
            assert run.trajectory.x[-1, 3] < 0.05 * run.trajectory.x[0, 3]
        return
    for run in result.runs:
        assert run.status == "ok", (name, run.controller, run.message)
        if result.plant.is_mimo:
            assert all(v["u_max_abs"] is not None for v in run.metrics.inputs.values())
        else:
            assert run.metrics.u_max_abs is not None


# plants whose both controllers are expected to settle with the file's tuning
SETTLE = ["pendulum.toml", "cart_pendulum.toml", "two_tank.toml", "two_link_arm.toml",
          "quadruple_tank_minphase.toml"]


@pytest.mark.slow
@pytest.mark.parametrize("name", SETTLE)
def test_tuned_plants_settle(name):
    for run in simulate_plant(PLANTS_DIR / name).runs:
        assert run.settled, (name, run.controller)
        channels = run.metrics.outputs.values() if hasattr(run.metrics, "outputs") else [run.metrics]
        assert all(abs(m.steady_state_error) < 0.02 for m in channels)


def test_tora_output_settles_but_its_cart_keeps_swinging():
    # the TORA's zero dynamics are the cart's oscillator (+-1j under FLC, -0.0044 +- 0.998j under
    # DT-NMPC): the rotor angle settles while the cart swings on, so neither run is settled
    from dtnmpc_cli.metrics import batch_metrics
    res = simulate_plant(PLANTS_DIR / "tora.toml")
    for run in res.runs:
        ch = run.trajectory.channel(0)
        assert batch_metrics(ch.t, ch.y[None], ch.r, ch.u[None])["settling_time_s"][0] < 8.0  # the output alone
        assert run.status == "ok" and not run.trajectory.at_rest and not run.settled
        assert any(w.startswith(f"{run.controller}: not settled: the state xi is still moving") for w in res.warnings)


def test_flexible_joint_dtnmpc_with_paper_tuning_does_not_settle():
    # docs/paper-analysis.md sec. 6: Table 2's 2.30 s is not reproduced by the printed tuning
    res = simulate_plant(PLANTS_DIR / "flexible_joint.toml")
    runs = {r.controller: r for r in res.runs}
    assert runs["dtnmpc"].metrics.settling_time_s is None
    assert runs["dtnmpc"].stability.stable is False
    assert runs["flc"].metrics.settling_time_s == pytest.approx(0.95, abs=0.05)
    assert runs["flc"].metrics.overshoot_pct == pytest.approx(0.6, abs=0.1)


# --- the adversarial plant families end cleanly through the command line --------------------


_BASE = '''name = "adv"
{params}
[model]
states = ["x"]
input = "{input}"
f = ["{f}"]
g = ["{g}"]
h = "x"
[simulation]
dt = 0.01
t_final = 1.0
x0 = [{x0}]
reference = {ref}
[controllers.flc]
bessel_settling_time = 1.0
'''


def _file(tmp_path, g, f="-x", x0="1.0", ref="0.0", params="", input="u"):
    p = tmp_path / "adv.toml"
    p.write_text(_BASE.format(g=g, f=f, x0=x0, ref=ref, params=params, input=input))
    return p


@pytest.mark.parametrize("g, f, x0, params, code, fragment", [
    ("((x+2)**99)**99", "-x", "0.1", "", 2, "effective exponent"),
    ("kg", "-x", "1.0", "[parameters]\nkg = 1e-11", 0, ""),
    ("kg*(1+x**2)", "-x", "1.0", "[parameters]\nkg = 1e-40", 0, ""),
    ("exp(x + 1000)", "-x", "1.0", "", 1, "not determined"),
    ("sqrt(x-5)*(1/(x+1)+1/(x+2)+1/(x+3)+1/(x+4)+1/(x+5)+1/(x+6))", "5-x", "6.0", "", 0, ""),
    ("(x+1)*(x+2)*(x+3)*(x+4)*(x+5)*(x+6)*(x+7)*(x+8)*(x+9)*(x+10)*(x+11)*(x+12)", "-x", "1.0", "", 0, ""),
])
def test_adversarial_families_check_cleanly(tmp_path, g, f, x0, params, code, fragment):
    path = _file(tmp_path, g, f=f, x0=x0, params=params)
    start = _time.process_time()
    result = _CliRunner().invoke(_app, ["check", str(path), "--json"])
    assert _time.process_time() - start < 30
    assert result.exit_code == code, result.output
    assert "Traceback" not in result.output and "internal error" not in result.output
    assert fragment in result.output
    if code != 2:
        doc = json.loads(result.stdout)
        if code == 1:
            assert doc["relative_degree"] is None or doc["controllable"] is not False


@pytest.mark.parametrize("number", ["1.e+3", "2e5", "1E-3", "3.5e+2"])
def test_input_named_e_does_not_refuse_exponent_numbers(tmp_path, number):
    path = _file(tmp_path, "1", f=f"-x*{number}", input="e")
    result = _CliRunner().invoke(_app, ["check", str(path)])
    assert result.exit_code == 0, result.output


def test_input_named_e_in_f_is_still_refused(tmp_path):
    path = _file(tmp_path, "1", f="-x + 2*e", input="e")
    result = _CliRunner().invoke(_app, ["check", str(path)])
    assert result.exit_code == 2 and "model.f[0]" in result.output
