"""steps: measure, estimate, law, hold on floats and on lanes give the same numbers."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from conftest import GOOD, PLANTS_DIR, SHIPPED
from numpy.testing import assert_allclose, assert_array_equal
from test_simulate import NO_ROOT

from dtnmpc_cli import simulate as simulate_module
from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.controllers import design_dtnmpc, design_flc
from dtnmpc_cli.kernels import plant_kernels
from dtnmpc_cli.loader import spec_from_mapping
from dtnmpc_cli.pipeline import load_plant
from dtnmpc_cli.setup import plant_from_spec
from dtnmpc_cli.steps import (
    FAILURE_STATUSES,
    Hold,
    LawStep,
    RestWatch,
    StateFeedback,
    is_model_domain_error,
    lanes,
    measure,
    run_length,
    state_bounds,
)

DISTURBED = GOOD.replace("[simulation]", "[simulation]\nlimits = { x1 = [-2.0, 2.0] }") + '''
[[simulation.disturbances]]
target = "input"
shape = "pulse"
amplitude = 1.0
start = 0.5
stop = 1.0
[[simulation.disturbances]]
target = "x2"
shape = "sine"
amplitude = 0.2
start = 0.0
frequency_hz = 2.0
'''


def _plant(text):
    return plant_from_spec(spec_from_mapping(tomllib.loads(text)))


def test_saturation_on_floats_and_lanes_agree_including_nan_and_infinite_limits():
    p, ps = load_plant(PLANTS_DIR / "cart_pendulum.toml")  # u limits +-30
    hold = Hold(p, ps)
    u = np.array([-1e9, -30.0, -0.0, 12.5, 30.0, 31.0, np.inf, -np.inf, np.nan])
    floats = [hold.saturate([float(v)])[0] for v in u]
    assert_array_equal(hold.saturate_lanes(u[None]), [floats])  # m lanes of shape (N,), m = 1
    assert floats[:6] == [-30.0, -30.0, 0.0, 12.5, 30.0, 30.0] and math.isnan(floats[-1])
    free = Hold(*_plant(GOOD))  # no limits: nothing is clipped
    assert (list(free.u_lo), list(free.u_hi)) == ([-math.inf], [math.inf])
    assert_array_equal(free.saturate_lanes(u[None]), [[free.saturate([float(v)])[0] for v in u]])


def test_disturbances_on_floats_and_lanes_agree():
    p, ps = _plant(DISTURBED)
    amps = [np.array([1.0, 2.0, -1.0]), np.array([0.2, 0.0, 0.4])]
    lane_hold, float_holds = Hold(p, ps, amps), [Hold(p, ps, [a[i] for a in amps]) for i in range(3)]
    for t in (0.0, 0.3, 0.5, 0.75, 1.0, 1.7):
        du, dx = lane_hold.disturbed(t)
        for i, h in enumerate(float_holds):
            fdu, fdx = h.disturbed(t)
            assert np.broadcast_to(du, (3,))[i] == fdu
            assert [np.broadcast_to(v, (3,))[i] for v in dx] == fdx
    assert Hold(p, ps).disturbed(0.7)[0] == 1.0  # the file's amplitude inside the pulse window
    zeros = [0.0, 0.0]
    assert Hold(*_plant(GOOD)).disturbed(0.7, zeros) == (0.0, zeros)
    # on lanes, du adds to inputs of shape (m, N) = (1, 3)
    du, _ = lane_hold.disturbed_lanes(0.75)
    assert np.shape(du) == (1, 3) and np.array_equal(du[0], [1.0, 2.0, -1.0])
    assert np.shape(Hold(p, ps).disturbed_lanes(0.75)[0]) == (1, 1)


def test_mimo_saturation_and_named_input_disturbances_on_floats_and_lanes_agree():
    from conftest import MIMO_GOOD
    text = MIMO_GOOD + '''
[[simulation.disturbances]]
target = "u2"
shape = "step"
amplitude = 0.5
start = 0.2
[[simulation.disturbances]]
target = "u1"
shape = "sine"
amplitude = 1.0
start = 0.0
stop = 1.0
frequency_hz = 1.0
'''
    p, ps = _plant(text)  # u_min = [-10, -10], u_max = 10
    amps = [np.array([0.5, -2.0, 0.0]), np.array([1.0, 0.3, 4.0])]
    lane_hold, float_holds = Hold(p, ps, amps), [Hold(p, ps, [a[i] for a in amps]) for i in range(3)]
    for t in (0.0, 0.1, 0.25, 0.9, 1.5):
        du = np.broadcast_to(np.array(lane_hold.disturbed_lanes(t)[0]), (2, 3))  # m of (1,) or (N,)
        for i, h in enumerate(float_holds):
            fdu, _ = h.disturbed(t)
            assert fdu.shape == (2,)
            assert_array_equal(du[:, i], fdu)
    # each input to its own limits, lanes of shape (m, N) as floats one by one
    hold = Hold(*_plant(MIMO_GOOD.replace("u_max = 10.0", "u_max = [10.0, 3.0]")))
    u = np.array([[-11.0, 0.5, 12.0, np.nan], [-11.0, 2.9, 3.5, 1.0]])
    lo, hi = hold.u_lo, hold.u_hi
    floats = [[min(max(q, lo[j]), hi[j]) for q in u[j]] for j in range(2)]
    assert_array_equal(hold.saturate_lanes(u), floats)
    assert_array_equal(np.transpose([hold.saturate(list(col)) for col in u.T]), floats)
    assert_array_equal(np.array(hold.saturate_lanes(u))[:, :3], [[-10.0, 0.5, 10.0], [-10.0, 2.9, 3.0]])


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
@pytest.mark.parametrize("design", [design_dtnmpc, design_flc])
def test_law_step_on_floats_and_lanes_is_the_law(name, design):
    plant, plant_settings = load_plant(PLANTS_DIR / name)
    analysis = analyse(plant, plant_settings)
    if plant.is_mimo:
        if analysis.failure is not None:
            pytest.skip("the check refuses this plant: no law to step")
        return _mimo_lanes_are_the_law(plant, plant_settings, design(analysis))
    law = design(analysis)
    dt, _, steps = run_length(plant_settings.simulation, 5 * plant_settings.simulation.dt, None)
    assert steps == 5
    times = np.arange(steps + 1) * dt
    single, batch = LawStep(law, "math", times), LawStep(law, "numpy", times)
    assert_array_equal(single.u_d, law.steady_state_inputs(times))
    rng = np.random.default_rng(7)
    X = [plant_settings.x0[i] + rng.uniform(-0.05, 0.05, 4) for i in range(plant.n)]
    Xp = [c + 1e-3 for c in X]
    u, v, dec = (np.array(q) for q in batch.on_lanes(2, times[2], X, Xp, 4))
    assert u.shape == v.shape == (1, 4) and dec.shape == (4,)  # m lanes for m = 1 too
    for j in range(4):
        x, xp = [float(c[j]) for c in X], [float(c[j]) for c in Xp]
        fu, fv, fdec = (float(q) for q in single(2, float(times[2]), x, xp))
        assert_allclose([u[0, j], dec[j]], [fu, fdec], rtol=1e-13, atol=1e-13)
        if law.name == "flc":
            assert_allclose(v[0, j], fv, rtol=1e-13, atol=1e-13)
        assert_allclose(single.decoupling_alone(float(times[2]), x, xp), fdec, rtol=1e-13, atol=1e-300)
    assert_array_equal(single.equilibrium_inputs(), law.equilibrium_inputs(times))


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_measure_is_h_on_samples_and_lanes(name):
    plant, plant_settings = load_plant(PLANTS_DIR / name)
    kern_n, kern_m = plant_kernels(plant, "numpy"), plant_kernels(plant, "math")
    p = [float(v) for v in plant.parameter_values]
    X = [plant_settings.x0[i] + np.linspace(-0.1, 0.1, 5) for i in range(plant.n)]
    y = measure(kern_n.output, X, p, 5)
    assert y.shape == (5, plant.m)  # one column per output, for every m
    ref = [kern_m.output(*[float(c[j]) for c in X], *p) for j in range(5)]
    assert_allclose(y, ref, rtol=1e-14, atol=1e-14)


def test_lanes_broadcasts_constants():
    assert_array_equal(lanes(2.0, 3), [2.0, 2.0, 2.0])
    a = np.arange(3.0)
    assert lanes(a, 3) is a


def test_state_feedback_is_the_identity():
    est = StateFeedback()
    x = [1.0, 2.0]
    assert est.identity and est(None, x) is x


def test_state_bounds_in_state_order():
    assert state_bounds(_plant(DISTURBED).plant, _plant(DISTURBED).settings.simulation) == [(0, -2.0, 2.0)]
    assert state_bounds(_plant(GOOD).plant, _plant(GOOD).settings.simulation) == []


@pytest.mark.parametrize("integrator", ["backward-euler", "rk45"])
def test_integrate_step_reports_a_status_tuple(integrator):
    # the integrate step returns (state, None) or (None, (status, message)), never "word:message"
    p, ps = _plant(NO_ROOT.replace("X0", "2.0"))  # x' = x^2: z - x - dt z^2 = 0 has no real root when 4 dt x > 1
    step = simulate_module._integrator(plant_kernels(p, "math"), [], Hold(p, ps), integrator, 10 ** 6, 0.5)
    z, failure = step(0.0, 0.5, [0.1], [0.1], 0.0)
    assert failure is None and len(z) == 1
    z, failure = step(0.0, 0.5, [2.0], [2.0], 0.0)  # no root / blows up within the interval
    assert z is None
    status, message = failure
    assert status in FAILURE_STATUSES and ":" not in status
    assert status == ("newton_failed" if integrator == "backward-euler" else "integrator_failed")


def _mimo_lanes_are_the_law(plant, plant_settings, law):
    """For m > 1 inputs each lane of the numpy law (batched small solves) is the float law."""
    dt = float(plant_settings.simulation.dt)
    times = np.arange(6) * dt
    single, batch = LawStep(law, "math", times), LawStep(law, "numpy", times)
    rng = np.random.default_rng(8)
    X = [plant_settings.x0[i] + rng.uniform(-0.05, 0.05, 4) * (1 + abs(plant_settings.x0[i])) for i in range(plant.n)]
    Xp = [c + 1e-3 for c in X]
    u, v, dec = (np.array(q) for q in batch.on_lanes(2, times[2], X, Xp, 4))
    assert u.shape == (plant.m, 4) and dec.shape == (4,)
    for j in range(4):
        out = single(2, float(times[2]), [float(c[j]) for c in X], [float(c[j]) for c in Xp])
        m = plant.m
        assert_allclose(u[:, j], out[:m], rtol=1e-11, atol=1e-12)
        assert_allclose(dec[j], out[2 * m], rtol=1e-12)
        if law.name == "flc":
            assert_allclose(v[:, j], out[m:2 * m], rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------- a state still moving at the end

def _moving(x: np.ndarray, growth: float = RestWatch.GROWTH) -> np.ndarray:
    """RestWatch's verdict per state on a history x of shape (K + 1, n), fed sample by sample
    (the batch's way) and as a whole (the single run's way): both must agree."""
    K = x.shape[0] - 1
    whole = RestWatch(K)
    whole.observe_history(x)
    steps = RestWatch(K)
    for k in range(K + 1):
        steps.observe(k, x[k])
    a, b = whole.moving(growth), steps.moving(growth)
    assert_array_equal(a, b)
    if whole.lo is not None:
        assert_allclose(whole.ranges(), steps.ranges(), rtol=0, atol=0)
    return a


def test_rest_watch_sees_growth_monotone_or_oscillating_and_nothing_that_comes_to_rest():
    t = np.arange(0, 2001) * 0.01  # 20 s: two watched windows of 4 s
    cases = {
        "growth e^t": np.exp(t) - 1,                            # unstable zero dynamics, real eigenvalue
        "growing swing e^(0.2 t) sin 2t": np.exp(0.2 * t) * np.sin(2 * t),   # 0.2 +- 2j
        "transit to another rest point": 1 / (1 + 999 * np.exp(-0.3 * t)),   # logistic, still accelerating
        "decay": 3 * (1 - np.exp(-0.3 * t)),                    # still moving at t_final, slowing down
        "constant drift": 0.5 * t,                              # an integrator at constant speed
        "steady swing": np.sin(2 * t),                          # a limit cycle: ranges equal
        "slow decaying swing": np.exp(-0.01 * t) * np.sin(t),   # period 6.3 s against 4 s windows
        "at rest": np.full_like(t, 2.0),
        "rounding ripple": 1e-15 * np.exp(t) + 5.0,             # grows, but is nothing beside 5
    }
    got = dict(zip(cases, _moving(np.stack(list(cases.values()), axis=1))))
    assert got == {"growth e^t": True, "growing swing e^(0.2 t) sin 2t": True,
                   "transit to another rest point": True, "decay": False, "constant drift": False,
                   "steady swing": False, "slow decaying swing": False, "at rest": False,
                   "rounding ripple": False}


def test_rest_watch_counts_slow_growth_only_for_a_loop_known_unstable():
    # e^(0.05 t) sin 2t: the range grows by e^(0.05 * 4) = 1.22 per window, below the clear 1.5 but
    # above the 1.05 counted when check finds the loop unstable at the reference
    t = np.arange(0, 2001) * 0.01
    x = (np.exp(0.05 * t) * np.sin(2 * t))[:, None]
    assert not _moving(x).any() and _moving(x, RestWatch.GROWTH_UNSTABLE).all()
    assert not _moving(x[:9]).any()  # 8 intervals: too short to judge


def _raised(fn):
    try:
        fn()
    except Exception as exc:  # noqa: BLE001 - the exception is the test's subject
        return exc
    raise AssertionError("no exception")


@pytest.mark.parametrize("fn", [lambda: math.sqrt(-1.0), lambda: math.log(0.0), lambda: 1.0 / 0.0,
                                lambda: 0.0 ** -1, lambda: math.exp(1000.0),
                                lambda: math.floor(float("nan")), lambda: math.sin((-1.0) ** 0.5),
                                lambda: float((-8.0) ** (1 / 3)), lambda: (-1.0) ** 0.5 < 2.0,
                                lambda: np.linalg.solve(np.zeros((4, 4)), np.ones(4))])
def test_math_domain_errors_of_the_model_are_domain_errors(fn):
    # Python's and numpy's own exceptions where an expression cannot be evaluated at a point
    assert is_model_domain_error(_raised(fn))


@pytest.mark.parametrize("fn", [lambda: (1.0, 2.0) + 0.0, lambda: [1.0][3], lambda: dict()["u"],
                                lambda: (lambda a, b: a)(1.0), lambda: [*map(float, "xy")],
                                lambda: (lambda: [1.0, 2.0])().nope])
def test_errors_of_the_code_are_not_domain_errors(fn):
    # a bug of the simulator (a tuple plus a float, a bad index or call) must propagate
    exc = _raised(fn)
    assert not is_model_domain_error(exc), exc


def test_a_math_error_raised_in_compiled_model_code_is_the_models_whatever_its_wording():
    # Python 3.14 words math.sqrt(-1) "expected a nonnegative input, got -1.0", not "math domain
    # error": what decides is where it was raised, the model's generated code (here a builtin
    # raising a ValueError of another wording, called from code compiled as lambdify names it)
    generated: dict = {}
    exec(compile("def f(x):\n    return int(x)\n", "<lambdifygenerated-0>", "exec"), generated)
    exc = _raised(lambda: generated["f"]("expected a nonnegative input, got -1.0"))
    assert isinstance(exc, ValueError) and "domain" not in str(exc)
    assert is_model_domain_error(exc)
    # the same error raised in our own code is a bug, not the model's
    assert not is_model_domain_error(_raised(lambda: int("expected a nonnegative input")))


def test_the_compiled_model_raises_from_generated_code():
    # the premise of the rule above, on the real seam: sqrt of a negative number in a compiled law
    import sympy as sp

    from dtnmpc_cli.numeric import compile_exprs
    x = sp.Symbol("x", real=True)
    f = compile_exprs([x], [sp.sqrt(x)], module="math")
    exc = _raised(lambda: f(-1.0))
    assert isinstance(exc, ValueError) and is_model_domain_error(exc)
    tb = exc.__traceback__
    while tb.tb_next is not None:
        tb = tb.tb_next
    assert tb.tb_frame.f_code.co_filename.startswith("<")
