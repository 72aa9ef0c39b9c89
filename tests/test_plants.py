"""Every shipped plant loads, checks with the right verdicts, and simulates sensibly."""

from __future__ import annotations

import pytest

from conftest import PLANTS_DIR, SHIPPED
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
}


def test_every_shipped_plant_has_a_verdict():
    assert sorted(VERDICTS) == SHIPPED


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_plant_checks(name):
    result = check_plant(PLANTS_DIR / name)
    a = result.analysis
    rho, ctrb, inv, isl, passes = VERDICTS[name]
    assert (a.relative_degree, a.controllable, a.involutive, a.input_state_linearizable) == (rho, ctrb, inv, isl)
    assert (result.failure is None) == passes
    text = (PLANTS_DIR / name).read_text()
    assert text.lstrip().startswith("#"), "each shipped plant is commented for a new reader"


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_plant_simulates(name):
    rho, *_, passes = VERDICTS[name]
    if not passes:
        with pytest.raises(AnalysisError, match="not defined at the initial state"):
            simulate_plant(PLANTS_DIR / name)
        return
    result = simulate_plant(PLANTS_DIR / name)
    assert {r.controller for r in result.runs} == {"dtnmpc", "flc"}
    for run in result.runs:
        assert run.status == "ok", (name, run.controller, run.message)
        assert run.metrics.u_max_abs is not None


# plants whose both controllers are expected to settle with the file's tuning
SETTLE = ["pendulum.toml", "cart_pendulum.toml", "two_tank.toml", "tora.toml"]


@pytest.mark.parametrize("name", SETTLE)
def test_tuned_plants_settle(name):
    for run in simulate_plant(PLANTS_DIR / name).runs:
        assert run.metrics.settling_time_s is not None, (name, run.controller)
        assert abs(run.metrics.steady_state_error) < 0.02


def test_flexible_joint_dtnmpc_with_paper_tuning_does_not_settle():
    # paper-notes sec. 3: Table 2's 2.30 s is not reproduced by the printed tuning
    res = simulate_plant(PLANTS_DIR / "flexible_joint.toml")
    runs = {r.controller: r for r in res.runs}
    assert runs["dtnmpc"].metrics.settling_time_s is None
    assert runs["dtnmpc"].stability.stable is False
    assert runs["flc"].metrics.settling_time_s == pytest.approx(0.95, abs=0.05)
    assert runs["flc"].metrics.overshoot_pct == pytest.approx(0.6, abs=0.1)
