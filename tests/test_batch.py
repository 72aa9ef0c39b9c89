"""The batch simulator matches the single-run simulator scenario by scenario."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from conftest import GOOD, PLANTS_DIR
from numpy.testing import assert_allclose

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.batch import simulate_batch
from dtnmpc_cli.controllers import design_dtnmpc, design_flc
from dtnmpc_cli.pipeline import load_plant, simulation_settings
from dtnmpc_cli.simulate import simulate


def compare(plant, plant_settings, law, P, X0=None, A=None, **kw):
    settings = simulation_settings(plant_settings, **kw)
    b = simulate_batch(plant, law, P, X0, A, simulation=settings)
    for i in range(P.shape[0]):
        tr = simulate(plant, law, simulation=settings, parameter_values=P[i], x0=None if X0 is None else X0[i],
                      disturbance_amplitudes=None if A is None else A[i])
        k = len(tr.t)
        assert b.status_names()[i] == tr.status
        assert_allclose(b.y[i, :k], tr.y, rtol=1e-12, atol=1e-13, equal_nan=True)  # both (K + 1, 1)
        assert_allclose(b.u[i, :k - 1], tr.u[:-1], rtol=1e-12, atol=1e-13, equal_nan=True)
        assert np.all(np.isnan(b.y[i, k:]))
    return b


def columns(plant, overrides, N):
    return np.column_stack([np.broadcast_to(np.asarray(c, float), (N,))
                            for c in plant.parameter_vector(overrides)])


def draws(plant, name, spread, N, seed=3):
    rng = np.random.default_rng(seed)
    i = plant.parameter_names.index(name)
    vals = plant.parameter_values[i] * (1 + spread * rng.uniform(-1, 1, N))
    return columns(plant, {name: vals}, N)


@pytest.mark.parametrize("file, name", [("pendulum.toml", "m"), ("flexible_joint.toml", "J"),
                                        ("tora.toml", "eps"), ("two_tank.toml", "k1")])
@pytest.mark.slow
@pytest.mark.parametrize("controller", ["dtnmpc", "flc"])
def test_each_scenario_matches_single_run(file, name, controller):
    p, ps = load_plant(PLANTS_DIR / file)
    a = analyse(p, ps)
    law = design_dtnmpc(a) if controller == "dtnmpc" else design_flc(a)
    P = draws(p, name, 0.2, 4)
    rng = np.random.default_rng(5)
    X0 = ps.x0 + rng.normal(0, 0.05, (4, p.n)) * (ps.x0 != 0)
    compare(p, ps, law, P, X0, t_final=3.0)


def test_failure_statuses_per_scenario():
    # cart pendulum: strong gravity makes DT-NMPC lose the pendulum past pi/2 (singular)
    p, ps = load_plant(PLANTS_DIR / "cart_pendulum.toml")
    law = design_dtnmpc(analyse(p, ps))
    P = columns(p, {"grav": np.array([9.81, 30.0, 9.81, 40.0])}, 4)
    b = compare(p, ps, law, P)
    assert b.status_names() == ["ok", "singular", "ok", "singular"]
    assert np.isnan(b.fail_time[0]) and b.fail_time[1] > 0


def test_diverged_and_domain_lanes(write_plant):
    text = '''
name = "runaway"
[parameters]
a = 1.0
s = 5.0
[model]
states = ["x"]
input = "u"
f = ["a*x + sqrt(x + s) - sqrt(s)"]
g = ["1"]
h = "x"
[simulation]
dt = 0.01
t_final = 20.0
x0 = [1.0]
u_max = 0.5
u_min = -0.5
divergence_limit = 100.0
[controllers.flc]
gains = [1.0]
'''
    p, ps = load_plant(write_plant(text))
    law = design_flc(analyse(p, ps))
    # a = 0.2: the limited input holds it; a = 3: it runs away; s = -2: sqrt(x - 2) at x0 = 1
    P = np.array([[0.2, 5.0], [3.0, 5.0], [-3.0, -2.0]])
    b = compare(p, ps, law, P)
    assert b.status_names() == ["ok", "diverged", "domain_error"]


def test_disturbance_amplitudes_per_scenario(write_plant):
    text = GOOD + '''
[[simulation.disturbances]]
target = "x2"
shape = "sine"
amplitude = 1.0
frequency_hz = 0.5
start = 0.2
'''
    p, ps = load_plant(write_plant(text))
    law = design_dtnmpc(analyse(p, ps))
    P = np.tile(ps.plant_parameter_values, (3, 1))
    A = np.array([[0.0], [1.0], [-2.5]])
    b = compare(p, ps, law, P, A=A)
    assert not np.allclose(b.y[0], b.y[1])


def test_rk45_batch_runs_single_simulator():
    p, ps = load_plant(PLANTS_DIR / "pendulum.toml")
    law = design_flc(analyse(p, ps))
    compare(p, ps, law, draws(p, "m", 0.1, 2), integrator="rk45", t_final=1.0)


def test_chunks_are_independent():
    p, ps = load_plant(PLANTS_DIR / "pendulum.toml")
    law = design_dtnmpc(analyse(p, ps))
    P = draws(p, "m", 0.3, 10)
    settings = simulation_settings(ps, t_final=2.0)
    whole = simulate_batch(p, law, P, simulation=settings)
    parts = [simulate_batch(p, law, P[i:i + 3], simulation=settings) for i in range(0, 10, 3)]
    assert np.array_equal(whole.y, np.concatenate([q.y for q in parts]), equal_nan=True)


def test_newton_failures_match_single_run(write_plant):
    from conftest import NO_ROOT
    p, ps = load_plant(write_plant(NO_ROOT.replace("X0", "1.0")))
    law = design_flc(analyse(p, ps))
    X0 = np.array([[1.0], [2.0], [0.01]])
    b = compare(p, ps, law, np.tile(ps.plant_parameter_values, (3, 1)), X0)
    assert b.status_names() == ["newton_failed", "newton_failed", "ok"]


_LIMITED = '''
name = "limited"
[parameters]
k = 2.0
[model]
states = ["x", "z"]
input = "u"
f = ["z", "-k*x - z"]
g = ["0", "1"]
h = "x"
[simulation]
dt = 0.01
t_final = 2.0
x0 = [1.0, 0.0]
reference = 0.0
limits = LIMITS
[controllers.dtnmpc]
Ty = 0.5
lambda = 0.01
kh = 10
Rbar = 0.1
[controllers.flc]
bessel_settling_time = 1.0
'''


@pytest.mark.parametrize("limits", ["{ z = [-0.3, 0.1] }", "{ x = [0.02, 2.0] }", "{ z = [0.5, 1.0] }",
                                    "{ x = [0.0, 2.0], z = [-10.0, 10.0] }"])
@pytest.mark.parametrize("controller", ["dtnmpc", "flc"])
def test_out_of_bounds_in_single_run_and_batch_alike(write_plant, limits, controller):
    p, ps = load_plant(write_plant(_LIMITED.replace("LIMITS", limits)))
    a = analyse(p, ps)
    law = design_dtnmpc(a) if controller == "dtnmpc" else design_flc(a)
    # k varies per scenario; the same sample fails in both simulators
    P = np.array([[2.0], [1.0], [4.0]])
    b = compare(p, ps, law, P)
    for i in range(3):
        tr = simulate(p, law, parameter_values=P[i])
        if tr.status == "out_of_bounds":
            assert b.fail_time[i] == pytest.approx(float(tr.message.rsplit("t = ", 1)[1].split(" s")[0]))
            bounds = ps.simulation.limits
            j = next(j for j, s in enumerate(p.state_names) if s in bounds and not (
                bounds[s][0] <= tr.x[-1, j] <= bounds[s][1]))
            inside = [(bounds[s][0] <= tr.x[:-1, jj]).all() & (tr.x[:-1, jj] <= bounds[s][1]).all()
                      for jj, s in enumerate(p.state_names) if s in bounds]
            assert all(inside) and p.state_names[j] in tr.message  # partial trajectory kept
    assert "out_of_bounds" in b.status_names()


def test_out_of_bounds_is_a_failure_the_cli_reports(write_plant):
    from typer.testing import CliRunner

    from dtnmpc_cli.cli import app
    path = write_plant(_LIMITED.replace("LIMITS", "{ z = [-0.3, 0.1] }"))
    res = CliRunner().invoke(app, ["simulate", str(path)])
    assert res.exit_code == 1 and "out_of_bounds" in res.output
    import json
    doc = json.loads(CliRunner().invoke(app, ["simulate", str(path), "--json"]).stdout)
    assert {r["status"] for r in doc["results"]} == {"out_of_bounds"}


@pytest.mark.parametrize("limits, key, words", [
    ("{ q = [0.0, 1.0] }", "simulation.limits.q", "not a state"),
    ("{ z = [1.0, 0.0] }", "simulation.limits.z", "below"),
    ("{ z = [1.0, 1.0] }", "simulation.limits.z", "below"),
    ("{ z = [0.0] }", "simulation.limits.z", "[low, high]"),
    ("{ z = [0.0, 1.0, 2.0] }", "simulation.limits.z", "[low, high]"),
    ("{ z = [0.0, inf] }", "simulation.limits.z", "finite"),
    ("{ z = [nan, 1.0] }", "simulation.limits.z", "finite")])
def test_limits_are_validated_with_the_key_path(write_plant, limits, key, words):
    from dtnmpc_cli.errors import SpecError
    with pytest.raises(SpecError) as err:
        load_plant(write_plant(_LIMITED.replace("LIMITS", limits)))
    assert key in err.value.format() and words in err.value.format()


def test_require_settled_exits_1_only_when_a_run_does_not_settle(write_plant):
    from typer.testing import CliRunner

    from dtnmpc_cli.cli import app
    path = write_plant(_LIMITED.replace("limits = LIMITS\n", ""))
    assert CliRunner().invoke(app, ["simulate", str(path), "--controller", "flc"]).exit_code == 0
    res = CliRunner().invoke(app, ["simulate", str(path), "--controller", "flc", "--require-settled"])
    assert res.exit_code == 0, res.output
    short = CliRunner().invoke(app, ["simulate", str(path), "--controller", "flc", "--t-final", "0.3"])
    assert short.exit_code == 0
    res = CliRunner().invoke(app, ["simulate", str(path), "--controller", "flc", "--t-final", "0.3",
                                   "--require-settled"])
    assert res.exit_code == 1 and "not settled" in res.output


# ---- metrics only: no trajectory kept, the same numbers --------------------------------------

def _assert_metrics_mode_matches(p, ps, law, P, block, **kw):
    from dtnmpc_cli.metrics import METRIC_NAMES
    settings = simulation_settings(ps, **kw)
    full = simulate_batch(p, law, P, simulation=settings)
    lean = simulate_batch(p, law, P, simulation=settings, keep="metrics", block_samples=block)
    ref = full.measure(law.name == "flc")
    assert np.array_equal(lean.status, full.status)
    assert_allclose(lean.fail_time, full.fail_time, rtol=0, equal_nan=True)
    assert_allclose(lean.x_final, full.x_final, rtol=0)
    for key in METRIC_NAMES:
        # maxima, times and counts exactly; sums (integrals, rms) of per-block sums to 1e-12
        rtol = 1e-12 if key in ("iae", "ise", "effort", "rms_error") else 0
        assert_allclose(lean.metrics[key], ref[key], rtol=rtol, atol=0, equal_nan=True, err_msg=key)
    s = lean.stride
    assert_allclose(lean.t, full.t[::s], rtol=0)
    assert_allclose(lean.r, full.r[::s, 0], rtol=0)  # the lean envelope of one output: no channel axis
    assert_allclose(lean.y, full.y[:, ::s, 0], rtol=0, equal_nan=True)
    return lean


@pytest.mark.parametrize("block", [1, 3, 50, 4096])
@pytest.mark.parametrize("controller", ["dtnmpc", "flc"])
def test_metrics_only_mode_equals_the_full_trajectories(block, controller):
    p, ps = load_plant(PLANTS_DIR / "cart_pendulum.toml")
    a = analyse(p, ps)
    law = design_dtnmpc(a) if controller == "dtnmpc" else design_flc(a)
    # strong gravity makes some runs fail (singular / diverged) at different times
    P = columns(p, {"grav": np.array([9.81, 30.0, 9.81, 40.0, 12.0])}, 5)
    lean = _assert_metrics_mode_matches(p, ps, law, P, block, t_final=1.5)
    assert lean.y.shape == (5, lean.t.size)


def test_metrics_only_mode_with_every_run_failing_early(write_plant):
    from conftest import NO_ROOT
    p, ps = load_plant(write_plant(NO_ROOT.replace("X0", "1.0")))
    law = design_flc(analyse(p, ps))
    lean = _assert_metrics_mode_matches(p, ps, law, np.tile(ps.plant_parameter_values, (2, 1)), 7)
    assert set(lean.status_names()) == {"newton_failed"}


@pytest.mark.slow
@pytest.mark.parametrize("file", ["pendulum.toml", "two_tank.toml", "tora.toml"])
def test_metrics_only_mode_on_shipped_plants(file):
    p, ps = load_plant(PLANTS_DIR / file)
    a = analyse(p, ps)
    for law in (design_dtnmpc(a), design_flc(a)):
        name = p.parameter_names[0]
        _assert_metrics_mode_matches(p, ps, law, draws(p, name, 0.2, 3), 128, t_final=3.0)


def test_metrics_only_mode_rk45():
    p, ps = load_plant(PLANTS_DIR / "pendulum.toml")
    _assert_metrics_mode_matches(p, ps, design_flc(analyse(p, ps)), draws(p, "m", 0.1, 2), 64, integrator="rk45",
                                 t_final=1.0)


def test_metrics_only_mode_time_varying_reference_and_no_step(write_plant):
    # a reference that moves (quasi-static u_d, u_ss per sample), and a run that starts at r(t_final)
    base = (PLANTS_DIR / "pendulum.toml").read_text().replace(
        "reference = 0.0", 'reference = "1.0 + 0.3*sin(t)"').replace('x0 = ["pi", 0.0]', "x0 = [1.0, 0.0]")
    p, ps = load_plant(write_plant(base))
    a = analyse(p, ps)
    for law in (design_dtnmpc(a), design_flc(a)):
        _assert_metrics_mode_matches(p, ps, law, draws(p, "m", 0.2, 3), 33, t_final=2.0)
    flat = (PLANTS_DIR / "pendulum.toml").read_text().replace('x0 = ["pi", 0.0]', "x0 = [0.0, 5.0]")
    p, ps = load_plant(write_plant(flat, "flat.toml"))
    a = analyse(p, ps)
    for law in (design_dtnmpc(a), design_flc(a)):
        lean = _assert_metrics_mode_matches(p, ps, law, draws(p, "m", 0.2, 3), 100, t_final=4.0)
        assert np.all(np.isnan(lean.metrics["overshoot_pct"]))  # no step: not defined


# ---- square MIMO plants: m inputs and outputs on lanes --------------------------------------

@functools.cache
def mimo_law(file: str, controller: str):
    """(plant, law) of a shipped MIMO plant, designed once per module (the design is the slow part)."""
    p, ps = load_plant(PLANTS_DIR / file)
    a = analyse(p, ps)
    return p, (design_dtnmpc(a) if controller == "dtnmpc" else design_flc(a))


def _mimo_compare(plant, law, P, X0=None, A=None, settings=None):
    """Each lane of a MIMO batch equals the single run: status, y, u, v and per-channel metrics."""
    from dtnmpc_cli.metrics import (
        INPUT_METRIC_NAMES,
        OUTPUT_METRIC_NAMES,
        batch_channel_metrics,
        channel_metrics,
        split_channels,
    )
    b = simulate_batch(plant, law, P, X0, A, simulation=settings)
    N, m = P.shape[0], plant.m
    assert b.y.shape == b.u.shape == b.v.shape == (N, len(b.t), m)
    assert b.r.shape == (len(b.t), m)
    metrics = batch_channel_metrics(b.t, b.y, b.r, b.u, b.v if law.name == "flc" else None,
                                    complete=b.status == 0, u_ss=b.u_ss, u_limits=b.u_limits)
    outs, ins = split_channels(metrics, plant.output_names, plant.input_names)
    for i in range(N):
        tr = simulate(plant, law, simulation=settings, parameter_values=P[i], x0=None if X0 is None else X0[i],
                      disturbance_amplitudes=None if A is None else A[i])
        k = len(tr.t)
        y, u, v = (np.reshape(a, (k, -1)) for a in (tr.y, tr.u, tr.v))
        assert b.status_names()[i] == tr.status
        assert_allclose(b.y[i, :k], y, rtol=1e-12, atol=1e-13, equal_nan=True)
        assert_allclose(b.u[i, :k - 1], u[:-1], rtol=1e-12, atol=1e-13, equal_nan=True)
        assert_allclose(b.v[i, :k - 1], v[:-1], rtol=1e-12, atol=1e-13, equal_nan=True)
        assert np.all(np.isnan(b.y[i, k:]))
        single = channel_metrics(tr, plant.output_names, plant.input_names)
        for name, mt in single.outputs.items():
            for key in OUTPUT_METRIC_NAMES:
                want = getattr(mt, key)
                assert_allclose(outs[name][key][i], np.nan if want is None else want, rtol=1e-12,
                                atol=1e-13, equal_nan=True, err_msg=f"{name} {key}")
        for name, vals in single.inputs.items():
            for key in INPUT_METRIC_NAMES:
                want = vals[key]
                assert_allclose(ins[name][key][i], np.nan if want is None else want, rtol=1e-12,
                                atol=1e-13, equal_nan=True, err_msg=f"{name} {key}")
    return b


@pytest.mark.parametrize("file, name, t_final", [("two_link_arm.toml", "m2", 1.0),
                                                 ("quadruple_tank_minphase.toml", "a1", 40.0)])
@pytest.mark.slow
@pytest.mark.parametrize("controller", ["dtnmpc", "flc"])
def test_mimo_lanes_match_single_run(file, name, t_final, controller):
    p, law = mimo_law(file, controller)
    P = draws(p, name, 0.3, 3)
    rng = np.random.default_rng(7)
    X0 = law.settings.x0 * (1 + rng.uniform(-0.1, 0.1, (3, p.n)))
    b = _mimo_compare(p, law, P, X0, settings=simulation_settings(law.settings, t_final=t_final))
    assert len(set(b.y[:, -1, 0])) == 3  # the lanes really differ


SINGULAR_MIMO = '''
name = "singular-mimo"
[model]
states = ["x1", "x2"]
inputs = ["u1", "u2"]
f = ["0", "-x2"]
g = [["1", "0"], ["0", "x1"]]
h = ["x1", "x2"]
[simulation]
dt = 0.01
t_final = 1.5
x0 = [-1.0, 0.0]
reference = [1.0, 0.5]
u_min = [-3.0, -2.0]
u_max = [3.0, 2.0]
[[simulation.disturbances]]
target = "u2"
shape = "step"
amplitude = 0.3
start = 0.5
[controllers.dtnmpc]
Ty = [0.3, 0.3]
lambda = 0.01
kh = 10
Rbar = 0.1
[controllers.flc]
bessel_settling_time = [1.0, 1.0]
'''


@pytest.mark.parametrize("controller", ["dtnmpc", "flc"])
def test_mimo_singular_lane_and_input_disturbance_as_single_run(write_plant, controller):
    # det A = x1: the lane starting at x1 = -1 crosses 0 on its way to r1 = 1 (singular), the
    # one at 0.5 does not; each lane's own amplitude of the disturbance on input u2
    p, ps = load_plant(write_plant(SINGULAR_MIMO))
    a = analyse(p, ps)
    law = design_dtnmpc(a) if controller == "dtnmpc" else design_flc(a)
    X0 = np.array([[-1.0, 0.0], [0.5, 0.0], [0.8, 0.1]])
    A = np.array([[0.3], [-0.5], [2.5]])
    b = _mimo_compare(p, law, np.empty((3, 0)), X0, A)
    assert b.status_names()[0] == "singular"
    assert b.status_names()[1] == "ok"
    assert np.nanmax(b.u[2, :, 1]) <= 2.0  # u2 saturated to its own limit


def test_mimo_metrics_only_mode_equals_full_trajectories():
    from dtnmpc_cli.metrics import METRIC_NAMES, batch_channel_metrics
    p, law = mimo_law("two_link_arm.toml", "flc")
    P = draws(p, "m2", 0.4, 3)
    settings = simulation_settings(law.settings, t_final=0.6)
    full = simulate_batch(p, law, P, simulation=settings)
    lean = simulate_batch(p, law, P, simulation=settings, keep="metrics", block_samples=17)
    ref = batch_channel_metrics(full.t, full.y, full.r, full.u, full.v, complete=full.status == 0,
                                u_ss=full.u_ss, u_limits=full.u_limits)
    for key in METRIC_NAMES:
        rtol = 1e-12 if key in ("iae", "ise", "effort", "rms_error") else 0
        assert lean.metrics[key].shape == (3, 2)
        assert_allclose(lean.metrics[key], ref[key], rtol=rtol, atol=0, equal_nan=True, err_msg=key)
    assert_allclose(lean.y, full.y[:, ::lean.stride], rtol=0, equal_nan=True)
    assert lean.r.shape == (lean.t.size, 2)


def test_mimo_rk45_batch_runs_single_simulator():
    p, law = mimo_law("two_link_arm.toml", "flc")
    settings = simulation_settings(law.settings, t_final=0.1, integrator="rk45")
    _mimo_compare(p, law, draws(p, "m2", 0.2, 2), settings=settings)
    lean = simulate_batch(p, law, draws(p, "m2", 0.2, 2), simulation=settings, keep="metrics")
    assert lean.metrics["iae"].shape == (2, 2)


def test_lane_solve_is_the_single_runs_elimination_lane_by_lane():
    # the MIMO Newton solve for n > 3: each lane's float arithmetic is solve_small_dense's (pivots
    # chosen per lane), and a singular lane does not spoil the others
    from dtnmpc_cli.kernels import solve_small_dense, solve_small_lanes
    rng = np.random.default_rng(11)
    n, N = 5, 40
    J = rng.normal(size=(N, n, n))
    J[3] = 0.0  # exactly singular
    J[4, :, 0] = 0.0  # singular in its first column only
    r = rng.normal(size=(N, n))
    x = solve_small_lanes([[J[:, i, j] for j in range(n)] for i in range(n)], [r[:, i] for i in range(n)])
    x = np.stack(x, axis=1)
    for k in range(N):
        if k in (3, 4):
            assert not np.all(np.isfinite(x[k]))
            with pytest.raises(ZeroDivisionError):
                solve_small_dense(J[k].tolist(), r[k].tolist())
            continue
        assert np.array_equal(x[k], solve_small_dense(J[k].tolist(), r[k].tolist()))
        assert_allclose(x[k], np.linalg.solve(J[k], r[k]), rtol=1e-9, atol=1e-12)
    # constant entries (numbers) broadcast to the lanes
    y = solve_small_lanes([[2.0, 0.0], [1.0, r[:, 1]]], [r[:, 0], r[:, 2]])
    assert_allclose(y[0], r[:, 0] / 2.0)
