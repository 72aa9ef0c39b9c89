"""rk45 lanes: scipy's RK45 run on all lanes of a batch at once, each lane as its single run.

The lanes sum the Runge-Kutta stages left to right where scipy's ``np.dot`` goes through BLAS
(which may fuse and reorder), and numpy's exp may differ from math.exp in the last digit: a
lane agrees with its single run to rounding, so the signals are compared to 1e-9 relative
(they agree to about 1e-11 over 1000 samples); statuses, failure times, evaluation counts
and rest verdicts exactly.
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
import pytest
from conftest import GOOD, MIMO_GOOD, PLANTS_DIR, plant_from_text
from numpy.testing import assert_allclose

from dtnmpc_cli import batch
from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.batch import simulate_batch
from dtnmpc_cli.controllers import design_dtnmpc, design_flc, has_virtual_input
from dtnmpc_cli.metrics import METRIC_NAMES
from dtnmpc_cli.ode_lanes import dormand_prince_lanes
from dtnmpc_cli.pipeline import load_plant, simulation_settings
from dtnmpc_cli.simulate import simulate

RTOL, ATOL = 1e-9, 1e-12


def one_by_one(plant, law, P, X0, A, sim, keep="trajectories"):
    """The batch as it was for rk45: one single run per lane (the radau path)."""
    saved = batch._LANE_INTEGRATORS.pop("rk45")
    try:
        return simulate_batch(plant, law, P, X0, A, simulation=sim, keep=keep)
    finally:
        batch._LANE_INTEGRATORS["rk45"] = saved


def against_single_runs(plant, law, P, X0=None, A=None, sim=None):
    """The rk45 lanes against the one-by-one path and each single run; returns the lanes' batch."""
    sim = simulation_settings(law.settings, integrator="rk45") if sim is None else sim
    assert sim.integrator == "rk45"
    b = simulate_batch(plant, law, P, X0, A, simulation=sim)
    ref = one_by_one(plant, law, P, X0, A, sim)
    assert b.status_names() == ref.status_names()
    assert_allclose(b.fail_time, ref.fail_time, rtol=0, equal_nan=True)  # the same sample
    assert np.array_equal(b.at_rest, ref.at_rest)
    assert_allclose(b.x_final, ref.x_final, rtol=RTOL, atol=ATOL, equal_nan=True)
    for name in ("y", "u", "v"):
        assert_allclose(getattr(b, name), getattr(ref, name), rtol=RTOL, atol=ATOL, equal_nan=True, err_msg=name)
    with_v = has_virtual_input(law.name)
    got, want = b.measure(with_v), ref.measure(with_v)
    for key in METRIC_NAMES:
        assert_allclose(got[key], want[key], rtol=RTOL, atol=ATOL, equal_nan=True, err_msg=key)
    lean = simulate_batch(plant, law, P, X0, A, simulation=sim, keep="metrics", block_samples=37)
    lean_ref = one_by_one(plant, law, P, X0, A, sim, keep="metrics")
    assert np.array_equal(lean.status, lean_ref.status)
    for key in METRIC_NAMES:
        assert_allclose(lean.metrics[key], lean_ref.metrics[key], rtol=RTOL, atol=ATOL, equal_nan=True, err_msg=key)
    for i in range(P.shape[0]):  # and directly against the single-run simulator
        tr = simulate(plant, law, simulation=sim, parameter_values=P[i], x0=None if X0 is None else X0[i],
                      disturbance_amplitudes=None if A is None else A[i])
        k = len(tr.t)
        assert b.status_names()[i] == tr.status
        assert_allclose(b.y[i, :k], tr.y, rtol=RTOL, atol=ATOL)
        assert_allclose(b.u[i, :k - 1], tr.u[:-1], rtol=RTOL, atol=ATOL)
        assert np.all(np.isnan(b.y[i, k:]))
    return b


def spread(plant, name, N, width=0.3, seed=4):
    i = plant.parameter_names.index(name)
    vals = plant.parameter_values[i] * (1 + width * np.random.default_rng(seed).uniform(-1, 1, N))
    return np.column_stack([np.broadcast_to(np.asarray(c, float), (N,)) for c in plant.parameter_vector({name: vals})])


# --- the integrator alone: solve_ivp's RK45, lane by lane -----------------------------------

def test_tableau_and_rule_are_scipys():
    from scipy.integrate._ivp import rk

    from dtnmpc_cli import ode_lanes
    for name in ("A", "B", "C", "E"):
        assert np.array_equal(getattr(ode_lanes, name), getattr(rk.RK45, name)), name
    assert (ode_lanes.SAFETY, ode_lanes.MIN_FACTOR, ode_lanes.MAX_FACTOR) == (rk.SAFETY, rk.MIN_FACTOR, rk.MAX_FACTOR)
    assert ode_lanes.ERROR_EXPONENT == -1 / (rk.RK45.error_estimator_order + 1)


@pytest.mark.parametrize("interval", [(0.0, 0.01), (0.37, 0.38), (1.0, 1.7)])
def test_each_lane_is_one_solve_ivp_call(interval):
    from scipy.integrate import solve_ivp
    rng = np.random.default_rng(1)
    L = 40
    k, u = rng.uniform(0.5, 300, L), rng.normal(size=L)
    y0 = rng.normal(size=(2, L))

    def fun(t, y, sel):
        sel = slice(None) if sel is None else sel
        return np.array([y[1], -k[sel] * np.sin(y[0]) - 0.3 * y[1] + u[sel] + 0.5 * np.sin(3 * t)])

    t0, t1 = interval
    y, code, count = dormand_prince_lanes(fun, t0, t1, y0, np.full(L, 20000))
    assert np.all(code == 0)
    for i in range(L):
        calls = [0]

        def one(t, z, i=i, calls=calls):
            calls[0] += 1
            return [z[1], -k[i] * math.sin(z[0]) - 0.3 * z[1] + u[i] + 0.5 * math.sin(3 * t)]

        sol = solve_ivp(one, (t0, t1), y0[:, i], method="RK45", rtol=1e-9, atol=1e-11)
        assert count[i] == calls[0] == sol.nfev  # the same evaluations: the same steps, accepted and rejected
        assert_allclose(y[:, i], sol.y[:, -1], rtol=1e-13, atol=1e-15)


def test_the_evaluation_limit_stops_a_lane_where_the_raising_call_would():
    def fun(t, y, sel):
        return -np.array([1.0, 1e6])[slice(None) if sel is None else sel] * y  # the second lane is stiff for RK45

    y, code, count = dormand_prince_lanes(fun, 0.0, 1.0, np.ones((1, 2)), np.array([20000, 500]))
    assert code.tolist() == [0, 1] and count[1] == 501
    assert_allclose(y[0, 0], math.exp(-1.0), rtol=1e-8)


# --- the batch: lanes as single runs ---------------------------------------------------------

@pytest.mark.parametrize("N", [1, 7])
@pytest.mark.parametrize("controller", ["dtnmpc", "flc"])
def test_pendulum_lanes_are_single_runs(N, controller):
    p, ps = load_plant(PLANTS_DIR / "pendulum.toml")
    a = analyse(p, ps)
    law = design_dtnmpc(a) if controller == "dtnmpc" else design_flc(a)
    X0 = ps.x0 + np.random.default_rng(2).normal(0, 0.1, (N, p.n))
    b = against_single_runs(p, law, spread(p, "m", N), X0, sim=simulation_settings(ps, t_final=2.0, integrator="rk45"))
    assert set(b.status_names()) == {"ok"}
    if N > 1:
        assert len(set(b.y[:, -1, 0])) == N  # the lanes really differ


@pytest.mark.parametrize("N", [1, 7])
@pytest.mark.parametrize("controller", ["dtnmpc", "flc"])
def test_lanes_of_several_inputs_are_single_runs(N, controller):
    p, ps = plant_from_text(MIMO_GOOD)
    a = analyse(p, ps)
    law = design_dtnmpc(a) if controller == "dtnmpc" else design_flc(a)
    b = against_single_runs(p, law, spread(p, "k", N, 0.5), sim=simulation_settings(ps, integrator="rk45"))
    assert b.y.shape[-1] == 2


STIFF = '''
name = "stiff"
[parameters]
k = 1.0
[model]
states = ["x", "z"]
input = "u"
f = ["z - x", "-k*(z - x)"]
g = ["1", "0"]
h = "x"
[simulation]
dt = 0.01
t_final = 2.0
x0 = [1.0, 0.0]
reference = 0.0
max_steps = 30000
integrator = "rk45"
[controllers.flc]
bessel_settling_time = 1.0
'''


def test_stiff_lanes_end_integrator_failed_where_their_single_runs_do():
    # k = 1e8, 1e12: more than ODE_MAX_EVALUATIONS_PER_SAMPLE in the first interval; k = 1e4 uses up
    # max_steps over the run, part way; k = 1 and 30 end
    p, ps = plant_from_text(STIFF)
    law = design_flc(analyse(p, ps))
    P = np.array([[1.0], [1e8], [1e4], [30.0], [1e12]])
    start = time.process_time()
    b = against_single_runs(p, law, P, sim=ps.simulation)
    assert time.process_time() - start < 60
    assert b.status_names() == ["ok", "integrator_failed", "integrator_failed", "ok", "integrator_failed"]
    assert b.fail_time[1] == b.fail_time[4] == 0.0 and 0.0 < b.fail_time[2] < 2.0


ROOT = '''
name = "shifted-root"
[parameters]
c = 0.1
s = 5.0
[model]
states = ["x", "z"]
input = "u"
f = ["z", "-c*ROOT"]
g = ["0", "1"]
h = "x"
[simulation]
dt = 0.01
t_final = 3.0
x0 = [1.0, 0.0]
reference = -1.0
u_min = -5.0
u_max = 5.0
integrator = "rk45"
[controllers.flc]
bessel_settling_time = 1.5
'''


def test_a_lane_whose_plant_raises_fails_domain_error_and_the_others_go_on():
    # the law's model has s = 5; a plant of s = 0.5 or 0.8 takes sqrt of a negative number on the way
    # to x = -1 (math.sqrt raises in the single run: domain_error, at that sample)
    p, ps = plant_from_text(ROOT.replace("ROOT", "sqrt(x + s)"))
    law = design_flc(analyse(p, ps))
    P = np.array([[0.1, 5.0], [0.1, 0.5], [0.1, 3.0], [0.1, 0.8], [0.3, 5.0]])
    b = against_single_runs(p, law, P, sim=ps.simulation)
    assert b.status_names() == ["ok", "domain_error", "ok", "domain_error", "ok"]
    assert 0.0 < b.fail_time[3] < b.fail_time[1] < 3.0 or 0.0 < b.fail_time[1] < b.fail_time[3] < 3.0


def test_a_plant_that_is_nan_without_raising_fails_as_its_single_run():
    # a fractional power of a negative number is NaN on solve_ivp's numpy floats (no exception):
    # the single run rejects steps down to 10 ulp (integrator_failed); the lanes do the same
    p, ps = plant_from_text(ROOT.replace("ROOT", "(x + s)**(1/3)"))
    law = design_flc(analyse(p, ps))
    P = np.array([[0.1, 5.0], [0.1, 0.5], [0.1, 3.0]])
    with warnings.catch_warnings():  # numpy's "invalid value encountered in scalar power" of the single run
        warnings.simplefilter("ignore", RuntimeWarning)
        b = against_single_runs(p, law, P, sim=ps.simulation)
    assert b.status_names()[0] == b.status_names()[2] == "ok"
    assert b.status_names()[1] != "ok"


DISTURBED = GOOD.replace("t_final = 2.0", 't_final = 2.0\nintegrator = "rk45"') + '''
[[simulation.disturbances]]
target = "x2"
shape = "sine"
amplitude = 1.0
frequency_hz = 0.5
start = 0.2
[[simulation.disturbances]]
target = "input"
shape = "step"
amplitude = 0.5
start = 0.503
stop = 1.3
'''


@pytest.mark.parametrize("controller", ["dtnmpc", "flc"])
def test_disturbances_act_on_the_lanes_as_in_their_single_runs(controller):
    p, ps = plant_from_text(DISTURBED)
    a = analyse(p, ps)
    law = design_dtnmpc(a) if controller == "dtnmpc" else design_flc(a)
    A = np.array([[0.0, 0.0], [1.0, 0.5], [-2.5, 0.2], [1.0, -3.0]])
    b = against_single_runs(p, law, np.tile(ps.plant_parameter_values, (4, 1)), A=A, sim=ps.simulation)
    assert not np.allclose(b.y[0], b.y[1]) and not np.allclose(b.y[1], b.y[3])


def test_input_disturbance_and_singular_lane_of_several_inputs():
    from test_batch import SINGULAR_MIMO
    p, ps = plant_from_text(SINGULAR_MIMO.replace("t_final = 1.5", 't_final = 1.5\nintegrator = "rk45"'))
    law = design_flc(analyse(p, ps))
    X0 = np.array([[-1.0, 0.0], [0.5, 0.0], [0.8, 0.1]])
    b = against_single_runs(p, law, np.empty((3, 0)), X0, np.array([[0.3], [-0.5], [2.5]]), sim=ps.simulation)
    assert b.status_names()[:2] == ["singular", "ok"]


def test_a_lane_does_not_depend_on_the_lanes_beside_it():
    # each lane's arithmetic is elementwise: chunks give the whole batch's numbers to the last bit
    p, ps = load_plant(PLANTS_DIR / "pendulum.toml")
    law = design_flc(analyse(p, ps))
    P = spread(p, "m", 10, 0.5)
    sim = simulation_settings(ps, t_final=2.0, integrator="rk45")
    whole = simulate_batch(p, law, P, simulation=sim)
    parts = [simulate_batch(p, law, P[i:i + 3], simulation=sim) for i in range(0, 10, 3)]
    assert np.array_equal(whole.y, np.concatenate([q.y for q in parts]), equal_nan=True)
    assert np.array_equal(whole.x_final, np.concatenate([q.x_final for q in parts]))
