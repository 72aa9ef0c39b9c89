"""The closed loop against closed-form responses, accurate integrators, and built failures."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
from conftest import GOOD, LINEAR_MIMO_MODEL, NO_ROOT, PLANTS_DIR, plant_from_text
from numpy.testing import assert_allclose
from scipy.linalg import expm

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.controllers import design_dtnmpc, design_flc
from dtnmpc_cli.kernels import solve_small
from dtnmpc_cli.metrics import batch_metrics, compute_metrics
from dtnmpc_cli.pipeline import load_plant
from dtnmpc_cli.simulate import simulate

LINEAR = GOOD  # x1' = x2, x2' = -k x1 - x2 + c u, FLC gains [4, 4]


@pytest.mark.slow
def test_flc_on_linear_plant_matches_closed_form():
    # With exact cancellation the error obeys e'' + 4 e' + 4 e = 0 in continuous time. With the
    # input held between samples the loop is sampled-data, so compare the accurate integrator at a
    # small dt against the closed form x(t) = expm(A_cl t) x0.
    p, ps = plant_from_text(LINEAR.replace("dt = 0.01", "dt = 0.0005"))
    law = design_flc(analyse(p, ps))
    tr = simulate(p, law, integrator="radau", t_final=2.0)
    A = np.array([[0.0, 1.0], [-4.0, -4.0]])
    exact = expm(A * tr.t[:, None, None]) @ np.array([1.0, 0.0])  # one batched expm per sample time
    assert tr.ok
    assert_allclose(tr.x, exact, atol=2e-3)  # O(dt) from the zero-order hold


def test_flc_zoh_error_shrinks_with_dt():
    errs = []
    A = np.array([[0.0, 1.0], [-4.0, -4.0]])
    for dt in (0.02, 0.01, 0.005):
        p, ps = plant_from_text(LINEAR.replace("dt = 0.01", f"dt = {dt}"))
        tr = simulate(p, design_flc(analyse(p, ps)), integrator="rk45", t_final=1.0)
        exact = expm(A * tr.t[-1]) @ np.array([1.0, 0.0])
        errs.append(np.max(np.abs(tr.x[-1] - exact)))
    assert errs[0] > errs[1] > errs[2]
    assert errs[1] / errs[2] == pytest.approx(2.0, rel=0.25)  # first order in dt


def test_backward_euler_converges_to_solve_ivp_as_dt_shrinks():
    p, ps = load_plant(PLANTS_DIR / "pendulum.toml")
    a = analyse(p, ps)
    diffs = []
    for dt in (0.01, 0.005, 0.0025):
        law = design_flc(a)
        be = simulate(p, law, dt=dt, t_final=3.0)
        ref = simulate(p, law, dt=dt, t_final=3.0, integrator="rk45")
        diffs.append(np.max(np.abs(be.y - ref.y)))
    assert diffs[0] > diffs[1] > diffs[2]
    assert diffs[0] / diffs[1] == pytest.approx(2.0, rel=0.3)
    assert diffs[2] < 0.01


def test_pendulum_table_4_within_justified_tolerances():
    """Table 4: DT-NMPC 2.7 s, 5.58 %, 1.6 N m; FLC 5 s, 17.14 %, 9.4 (= max|v|).

    With the input held between samples (rk45 plant) docs/paper-analysis.md sec. 5 has DT-NMPC 5.46 %
    and 2.73 s in a 1 % band, FLC 17.0 % and 5.05 s; the paper's own integration is
    unknown, so overshoot is checked to 0.25 points and settling to 0.1 s.
    """
    p, ps = load_plant(PLANTS_DIR / "pendulum.toml")
    a = analyse(p, ps)
    d = simulate(p, design_dtnmpc(a), integrator="rk45")
    f = simulate(p, design_flc(a), integrator="rk45")
    md = batch_metrics(d.t, d.y.T, d.r[:, 0], d.u.T)  # one channel: (K + 1, 1) -> (N = 1, K + 1)
    assert md["overshoot_pct"][0] == pytest.approx(5.58, abs=0.25)
    assert md["u_max_abs"][0] == pytest.approx(1.642, abs=1e-3)
    d1 = batch_metrics(d.t, d.y.T, d.r[:, 0], d.u.T, band=0.01)
    f1 = batch_metrics(f.t, f.y.T, f.r[:, 0], f.u.T, f.v.T, band=0.01)
    assert d1["settling_time_s"][0] == pytest.approx(2.7, abs=0.1)
    assert f1["settling_time_s"][0] == pytest.approx(5.0, abs=0.1)
    assert f1["overshoot_pct"][0] == pytest.approx(17.14, abs=0.25)
    assert f1["v_max_abs"][0] == pytest.approx(3 * math.pi, rel=1e-9)  # the table's "9.4"
    assert f1["u_max_abs"][0] == pytest.approx(0.94, abs=0.005)      # the torque applied


def test_singular_status_when_decoupling_vanishes():
    text = GOOD.replace('g = ["0", "c"]', 'g = ["0", "cos(x1)"]').replace(
        "x0 = [1.0, 0.0]", "x0 = [0.0, 0.0]").replace("reference = 0.0", "reference = 2.0")
    p, ps = plant_from_text(text)
    tr = simulate(p, design_flc(analyse(p, ps)))
    assert tr.status == "singular"
    assert "vanished" in tr.message
    assert 0 < tr.t[-1] < 2.0 and len(tr.t) == len(tr.x) == len(tr.u)
    m = compute_metrics(tr)
    assert m.settling_time_s is None and m.u_max_abs is not None


def test_diverged_status():
    # unstable plant x' = x + u with an input limit too small to hold it
    text = '''
name = "runaway"
[model]
states = ["x"]
input = "u"
f = ["x"]
g = ["1"]
h = "x"
[simulation]
dt = 0.01
t_final = 30.0
x0 = [1.0]
reference = 0.0
u_max = 0.1
u_min = -0.1
divergence_limit = 1000.0
[controllers.flc]
gains = [1.0]
'''
    p, ps = plant_from_text(text)
    tr = simulate(p, design_flc(analyse(p, ps)))
    assert tr.status == "diverged"
    assert "divergence_limit" in tr.message
    assert tr.t[-1] < 30.0


@pytest.mark.parametrize("x0, singular", [(1.0, True), (2.0, False)])
def test_newton_failure_status(x0, singular):
    # x' = x^2 (input limited to 1e-6): z - x0 - dt z^2 = 0 has no real root when 4 dt x0 > 1;
    # from x0 = 1 the first Newton Jacobian 1 - 2 dt z is exactly singular
    p, ps = plant_from_text(NO_ROOT.replace("X0", str(x0)))
    tr = simulate(p, design_flc(analyse(p, ps)))
    assert tr.status == "newton_failed"
    assert ("singular" in tr.message) == singular
    assert tr.t[-1] == 0.0 and len(tr.x) == 1


@pytest.mark.parametrize("method", ["rk45", "radau"])
def test_integrator_failed_status(method):
    # the exact solution 1/(1 - t) blows up inside the first step of 2 s
    p, ps = plant_from_text(NO_ROOT.replace("X0", "1.0").replace("dt = 0.5", "dt = 2.0").replace(
        "t_final = 5.0", "t_final = 10.0"))
    tr = simulate(p, design_flc(analyse(p, ps)), integrator=method)
    assert tr.status == "integrator_failed"
    assert "solve_ivp" in tr.message


def test_domain_error_status():
    # sqrt of a level that the controller drives negative
    text = '''
name = "tank"
[model]
states = ["h1"]
input = "q"
f = ["-sqrt(h1)"]
g = ["1"]
h = "h1"
[simulation]
dt = 0.1
t_final = 5.0
x0 = [1.0]
reference = -1.0
[controllers.flc]
gains = [5.0]
'''
    p, ps = plant_from_text(text)
    tr = simulate(p, design_flc(analyse(p, ps)))
    assert tr.status == "domain_error"
    assert "cannot be evaluated" in tr.message


def test_saturation_limits_the_applied_input():
    p, ps = load_plant(PLANTS_DIR / "cart_pendulum.toml")
    tr = simulate(p, design_flc(analyse(p, ps)))
    assert np.max(np.abs(tr.u[:-1])) <= 30.0 + 1e-12


def test_input_disturbance_acts_only_in_its_window():
    text = GOOD + '''
[[simulation.disturbances]]
target = "input"
shape = "pulse"
amplitude = 1.0
start = 0.5
stop = 1.0
'''
    p, ps = plant_from_text(text)
    law = design_flc(analyse(p, ps))
    dist = simulate(p, law)
    assert_allclose(simulate(p, law).y, dist.y)  # deterministic
    p0, p0_settings = plant_from_text(GOOD)
    clean = simulate(p0, design_flc(analyse(p0, p0_settings)))
    assert np.max(np.abs(dist.y - clean.y)) > 1e-3  # the pulse acts
    i = np.searchsorted(dist.t, 0.5)
    assert_allclose(dist.y[:i], clean.y[:i], atol=1e-12)  # not before it starts


def test_plant_parameter_mismatch_changes_the_plant_not_the_model():
    text = GOOD.replace("reference = 0.0", "reference = 0.0\nplant_parameters = { k = 3.0 }")
    p, ps = plant_from_text(text)
    assert p.parameter_values[0] == 2.0 and ps.plant_parameter_values[0] == 3.0
    assert ps.plant_parameter_values[1] == 1.5  # c = k/2 follows the plant's k
    law = design_flc(analyse(p, ps))
    assert law.evaluate(0.0, [1.0, 0.0])[0] == pytest.approx(
        design_flc(analyse(*plant_from_text(GOOD))).evaluate(0.0, [1.0, 0.0])[0])


def test_discrete_and_exact_lie_coincide_for_pendulum():
    p, ps = load_plant(PLANTS_DIR / "pendulum.toml")
    a = analyse(p, ps)
    law = design_dtnmpc(a)
    x, xp = [1.0, 0.3], [0.99, 0.31]
    assert law.evaluate(0.0, x, xp)[0] == pytest.approx(law.evaluate(0.0, x, x)[0], rel=1e-14)


def test_discrete_lie_uses_backward_difference_flexible_joint():
    # notes sec. 3: L_f^3 h uses (sin x1^k - sin x1^(k-1)) / (x1^k - x1^(k-1)) in place of cos(x1)
    p, ps = load_plant(PLANTS_DIR / "flexible_joint.toml")
    a = analyse(p, ps)
    law = design_dtnmpc(a)
    x, xp = [1.0, 0.5, 0.2], [0.9, 0.45, 0.2]
    u_disc = law.evaluate(0.0, x, xp)[0]
    u_exact_prev = law.evaluate(0.0, x, x)[0]
    assert u_disc != pytest.approx(u_exact_prev, rel=1e-6)
    # the same law with cos(x1) replaced by the difference quotient, computed by hand
    d, e, fj, bb, al, c = 9.81, 10.0, 100.0, 0.0002, 2.0, 0.02
    q = (math.sin(1.0) - math.sin(0.9)) / 0.1
    lf = [1.0 - math.pi, 0.5, -d * math.sin(1.0) - e * 0.5 + fj * 0.2]
    lf3 = -d * q * 0.5 - e * lf[2] + fj * (-bb * 0.5 - al * 0.2)
    ty = [1, 0.88, 0.88 ** 2 / 2, 0.88 ** 3 / 6]
    s = sum(w * v for w, v in zip(ty, lf + [lf3]))
    H = fj * c
    u = -(0.33 * ty[3] * H * s) / (0.33 * ty[3] ** 2 * H ** 2 + 0.032 * 33 * 0.03)
    assert u_disc == pytest.approx(u, rel=1e-9)


def test_solve_small_matches_numpy():
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 4, 5):
        J = rng.normal(size=(n, n)) + 3 * np.eye(n)
        r = rng.normal(size=n)
        assert_allclose(solve_small(J.tolist(), r.tolist()), np.linalg.solve(J, r), rtol=1e-10)


# --- internal symbols never collide with the plant file's names -------------------------------

_RENAMED_TEMPLATE = '''
name = "rename"
[parameters]
{P} = 2.0
{Q} = "{P}/2"
[model]
states = ["{S1}", "{S2}"]
input = "{U}"
f = ["{S2}", "-{P}*{S1} - {S2} + 0.3*sin({S1})"]
g = ["0", "{Q}"]
h = "{S1}"
[simulation]
dt = 0.01
t_final = 1.0
x0 = [1.0, 0.0]
reference = {REF}
[[simulation.disturbances]]
target = "{S2}"
shape = "step"
amplitude = 0.2
start = 0.3
[controllers.dtnmpc]
Ty = 0.5
lambda = 0.01
kh = 10
Rbar = 0.1
lie = "discrete"
[controllers.flc]
bessel_settling_time = 1.0
'''

#: Names the simulator, the laws, the equilibrium solver and the Newton update once used for
#: their own symbols, and look-alikes.
_INTERNAL_LIKE = ["d__0", "d__1", "u__eq", "u__in", "u_d__", "u_d", "xk__0", "xk__1", "dt__",
                  "x__prev", "s1__prev", "p__prev", "S1__prev", "x0", "x1", "cse0", "r0", "a00",
                  "u", "d0", "dt", "Dummy_1", "x"]


def _renamed_runs(names, reference):
    from dtnmpc_cli.batch import simulate_batch
    p, ps = plant_from_text(_RENAMED_TEMPLATE.format(REF=reference, **names))
    a = analyse(p, ps)
    out = []
    for law in (design_dtnmpc(a), design_flc(a)):
        tr = simulate(p, law)
        b = simulate_batch(p, law, n_scenarios=2)
        out.append((tr, b))
    return out


_ORDINARY = {"P": "k", "Q": "c", "S1": "s1", "S2": "s2", "U": "u"}


def _valid_name():
    from hypothesis import strategies as st

    from dtnmpc_cli.expressions import check_identifier

    def ok(name):
        try:
            check_identifier(name)
            return True
        except ValueError:
            return False
    return (st.sampled_from(_INTERNAL_LIKE)
            | st.from_regex(r"[A-Za-z][A-Za-z0-9_]{0,10}", fullmatch=True)).filter(ok)


def _check_same(runs, ref_runs):
    for (tr, b), (tr0, b0) in zip(runs, ref_runs):
        assert tr.status == tr0.status == "ok"
        for key in ("x", "u", "y", "v"):
            assert_allclose(getattr(tr, key), getattr(tr0, key), rtol=1e-12, atol=1e-14,
                            err_msg=f"{tr.controller}: {key}")
        for key in ("y", "u", "v"):
            assert_allclose(getattr(b, key), getattr(b0, key), rtol=1e-12, atol=1e-14,
                            err_msg=f"batch {tr.controller}: {key}")


@pytest.mark.slow
@pytest.mark.parametrize("reference", ["0.5", '"0.5 + 0.2*sin(t)"'])
def test_renaming_to_internal_like_names_changes_no_number(reference):
    # each collision once seen: a parameter d__0 / u__eq, a state x__prev / u__in
    ref = _renamed_runs(_ORDINARY, reference)
    for names in ({"P": "d__0", "Q": "u__eq", "S1": "x", "S2": "x__prev", "U": "u"},
                  {"P": "dt__", "Q": "u_d__", "S1": "xk__0", "S2": "u__in", "U": "d__1"},
                  {"P": "u_d", "Q": "d0", "S1": "s1", "S2": "s1__prev", "U": "u__eq"}):
        _check_same(_renamed_runs(names, reference), ref)


@pytest.mark.slow
def test_renaming_any_parameter_or_state_changes_no_number():
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st
    ref = {r: _renamed_runs(_ORDINARY, r) for r in ("0.5", '"0.5 + 0.2*sin(t)"')}

    @settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck))
    @given(st.lists(_valid_name(), min_size=5, max_size=5, unique=True),
           st.sampled_from(sorted(ref)))
    def check(names, reference):
        _check_same(_renamed_runs(dict(zip(("P", "Q", "S1", "S2", "U"), names)), reference), ref[reference])

    check()


# --- sign(): derivatives are taken through one tidy step (no DiracDelta reaches the code) -----

_COULOMB = '''
name = "coulomb"
[model]
states = ["x", "v"]
input = "u"
f = ["v", "-x - 0.4*v - 0.05*sign(v) + 0.1*abs(x)"]
g = ["0", "1"]
h = "x"
[simulation]
dt = 0.01
t_final = 6.0
x0 = [0.0, 0.0]
reference = {REF}
[controllers.dtnmpc]
Ty = 0.5
lambda = 0.001
kh = 10
Rbar = 0.1
lie = "{LIE}"
[controllers.flc]
bessel_settling_time = 2.0
'''


@pytest.mark.slow
@pytest.mark.parametrize("lie", ["discrete", "exact"])
@pytest.mark.parametrize("reference", ['"0.5*sin(2*t)"', '"0.5*sin(2*t) + 0.1*sign(t - 1) + 0.1*abs(t - 2)"'])
def test_coulomb_friction_plant_runs_with_both_controllers(lie, reference):
    # A reference that keeps the mass moving: at rest Coulomb friction sticks, and backward
    # Euler then has no solution (newton_failed, honestly); while it moves, both laws track.
    p, ps = plant_from_text(_COULOMB.format(REF=reference, LIE=lie))
    a = analyse(p, ps)
    for law in (design_dtnmpc(a), design_flc(a)):
        for expr in law.expressions:
            assert not sp.sympify(expr).has(sp.DiracDelta)
        tr = simulate(p, law)
        assert tr.ok, tr.message
        assert np.all(np.isfinite(tr.u[:-1]))
        late = tr.t > 3.0
        # FLC cancels the friction exactly; DT-NMPC (Ty = 0.5) lags the 2 rad/s sine by ~30 %
        assert np.max(np.abs(tr.y - tr.r)[late]) < (0.02 if law.name == "flc" else 0.2), law.name


def test_coulomb_friction_first_order_plant_settles():
    p, ps = plant_from_text(_COULOMB.format(REF="0.5", LIE="exact").replace(
        'states = ["x", "v"]', 'states = ["x"]').replace(
        'f = ["v", "-x - 0.4*v - 0.05*sign(v) + 0.1*abs(x)"]', 'f = ["-x - 0.1*sign(x)"]').replace(
        'g = ["0", "1"]', 'g = ["1"]').replace("x0 = [0.0, 0.0]", "x0 = [1.0]"))
    a = analyse(p, ps)
    for law in (design_dtnmpc(a), design_flc(a)):
        tr = simulate(p, law)
        assert tr.ok, tr.message
        m = compute_metrics(tr)
        assert m.settling_time_s is not None and abs(m.steady_state_error) < 1e-3, law.name


def test_newton_jacobian_of_sign_is_zero_almost_everywhere():
    # n = 1 and n = 2 closed-form Newton updates and the general one agree on a sign() plant
    from dtnmpc_cli.kernels import general_newton_update as _general_update
    from dtnmpc_cli.kernels import plant_kernels
    p, ps = plant_from_text(_COULOMB.format(REF="0.5", LIE="exact"))
    kern = plant_kernels(p)
    z, x = [0.3, -0.2], [0.31, -0.19]
    closed = kern.newton_update(*z, *x, 0.7, 0.0, 0.1, 0.01)
    general = _general_update(kern, z, x, 0.7, [0.0, 0.1], [], 0.01, 2)
    assert_allclose(closed, general, rtol=1e-13)


# --- the closed-form Newton update is built without sympy simplification -------------------

MAGNETIC_SUSPENSION = '''
name = "magnetic-suspension"
description = "Khalil's magnetic suspension: L(y) = L1 + L0/(1 + y/a), parameters symbolic in fractions"
[parameters]
m = 0.1
k = 0.001
grav = 9.81
a = 0.05
L0 = 0.01
L1 = 0.02
R = 1.0
[model]
states = ["y", "v", "i"]
input = "u"
f = ["v", "grav - k/m*v - L0*a*i**2/(2*m*(a + y)**2)", "(-R*i + L0*a*v*i/(a + y)**2)/(L1 + L0/(1 + y/a))"]
g = ["0", "0", "1/(L1 + L0/(1 + y/a))"]
h = "y"
[simulation]
dt = 0.001
t_final = 0.5
x0 = [0.05, 0.0, 6.0]
reference = 0.06
[controllers.dtnmpc]
Ty = 0.05
lambda = 0.001
kh = 10
Rbar = 0.1
[controllers.flc]
bessel_settling_time = 0.2
'''


@pytest.mark.slow
def test_magnetic_suspension_check_and_simulate_finish(write_plant, tmp_path):
    # sympy's det/adjugate of I - dt J ran without end on this plant; the update is now
    # built in stages. Run in a subprocess so that a regression fails instead of hanging.
    import subprocess
    import sys
    path = write_plant(MAGNETIC_SUSPENSION)
    for cmd in (["check", str(path)], ["simulate", str(path), "--json"]):
        out = subprocess.run([sys.executable, "-m", "dtnmpc_cli", *cmd], capture_output=True,
                             text=True, timeout=90)
        assert out.returncode in (0, 1), out.stderr
        assert "internal error" not in out.stderr and "Traceback" not in out.stderr


def test_staged_newton_update_equals_general_iteration():
    from dtnmpc_cli.kernels import general_newton_update as _general_update
    from dtnmpc_cli.kernels import plant_kernels
    p, ps = plant_from_text(MAGNETIC_SUSPENSION)
    kern = plant_kernels(p)
    assert kern.newton_update is not None
    pv = list(p.parameter_values)
    z, x = [0.051, 0.02, 6.1], [0.05, 0.0, 6.0]
    closed = kern.newton_update(*z, *x, 1.3, 0.0, 0.01, -0.02, *pv, 0.001)
    general = _general_update(kern, z, x, 1.3, [0.0, 0.01, -0.02], pv, 0.001, 3)
    assert_allclose(closed, general, rtol=1e-12)


# --- rk45 / radau end on a stiff plant; unknown integrators are refused ----------------------

STIFF = '''
name = "stiff"
[parameters]
k = K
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
[controllers.flc]
bessel_settling_time = 1.0
'''


@pytest.mark.parametrize("k", ["1e8", "1e12"])
def test_rk45_on_a_stiff_plant_ends_integrator_failed(k):
    import time
    p, ps = plant_from_text(STIFF.replace("K", k))
    start = time.process_time()
    tr = simulate(p, design_flc(analyse(p, ps)), integrator="rk45")
    assert time.process_time() - start < 30  # a bound, not a benchmark: it took hours
    assert tr.status == "integrator_failed"
    assert "stiff" in tr.message and "backward-euler" in tr.message
    assert len(tr.t) >= 1 and np.all(np.isfinite(tr.x))


def test_ode_evaluations_are_bounded_by_max_steps():
    # a small max_steps also bounds a non-stiff run's evaluations over the whole run
    p, ps = plant_from_text(STIFF.replace("K", "1.0").replace("t_final = 2.0", "t_final = 2.0\nmax_steps = 300"))
    tr = simulate(p, design_flc(analyse(p, ps)), integrator="rk45")
    assert tr.status == "integrator_failed" and "max_steps" in tr.message
    assert simulate(p, design_flc(analyse(p, ps)), integrator="backward-euler").ok


def test_unknown_integrator_is_refused():
    from dtnmpc_cli.errors import SpecError
    p, ps = plant_from_text(LINEAR)
    with pytest.raises(SpecError, match="euler"):
        simulate(p, design_flc(analyse(p, ps)), integrator="euler")


# --- a fractional power of a negative state: domain_error, single run and batch alike -------

@pytest.mark.parametrize("f, x0, ref", [("-k*x**(1/3)", -1.0, -2.0), ("-k*x**(1/3)", 1.0, -2.0),
                                        ("-k*x + (x + 0.5)**1.5", 1.0, -1.0),
                                        ("-k*x - (x + 2)**(2/3)", 0.0, -3.0)])
@pytest.mark.parametrize("controller", ["dtnmpc", "flc"])
def test_negative_base_fractional_power_is_a_domain_error_in_both_simulators(f, x0, ref, controller):
    from dtnmpc_cli.batch import simulate_batch
    text = f'''
name = "root"
[parameters]
k = 1.0
[model]
states = ["x"]
input = "u"
f = ["{f}"]
g = ["1"]
h = "x"
[simulation]
dt = 0.01
t_final = 3.0
x0 = [{x0}]
reference = {ref}
[controllers.dtnmpc]
Ty = 0.2
lambda = 0.001
kh = 10
Rbar = 0.1
offset_free = false
[controllers.flc]
bessel_settling_time = 0.5
'''
    p, ps = plant_from_text(text)
    a = analyse(p, ps)
    law = design_dtnmpc(a) if controller == "dtnmpc" else design_flc(a)
    tr = simulate(p, law)
    b = simulate_batch(p, law, n_scenarios=1)
    assert tr.status == b.status_names()[0] == "domain_error", tr.message
    # the same failing sample: the time the message names, and the samples kept
    import re
    assert float(re.search(r"t = ([-0-9.e+]+) s", tr.message).group(1)) == pytest.approx(b.fail_time[0])
    k = len(tr.t)
    assert_allclose(b.y[0, :k], tr.y, rtol=1e-12, atol=1e-13)  # both (K + 1, 1)
    assert np.all(np.isnan(b.y[0, k:]))
    assert "not real-valued" in tr.message


# ---------------------------------------------------------------- square MIMO plants

MIMO_LINEAR = LINEAR_MIMO_MODEL + """[simulation]
dt = DT
t_final = 3.0
x0 = [0.1, 0.0, 0.2]
reference = [0.5, -0.3]
integrator = "rk45"
[controllers.flc]
gains = [["6.25", "5.0"], ["3.0"]]
"""


def _mimo_flc_error(dt, integrator="rk45"):
    """Largest deviation of the FLC loop from its decoupled closed form (continuous time)."""
    from scipy.linalg import expm
    p, ps = plant_from_text(MIMO_LINEAR.replace("DT", repr(dt)))
    tr = simulate(p, design_flc(analyse(p, ps)), integrator=integrator)
    assert tr.status == "ok" and tr.u.shape == (len(tr.t), 2) and tr.y.shape == (len(tr.t), 2)
    # e1'' + 5 e1' + 6.25 e1 = 0 and e2' + 3 e2 = 0 (law (5) decouples the outputs)
    A1 = np.array([[0.0, 1.0], [-6.25, -5.0]])
    e1 = (expm(A1 * tr.t[:, None, None]) @ [0.1 - 0.5, 0.0])[:, 0]  # one batched expm per sample time
    e2 = (0.2 + 0.3) * np.exp(-3.0 * tr.t)
    return max(np.max(np.abs(tr.y[:, 0] - 0.5 - e1)), np.max(np.abs(tr.y[:, 1] + 0.3 - e2)))


def test_mimo_flc_on_a_linear_plant_gives_the_decoupled_closed_form_responses():
    """Against scipy's expm of each output's error dynamics; the zero-order hold's error is O(dt)."""
    errors = [_mimo_flc_error(dt) for dt in (0.004, 0.002, 0.001)]
    assert errors[-1] < 2e-3
    assert errors[0] / errors[1] == pytest.approx(2.0, rel=0.15)  # first order in dt
    assert errors[1] / errors[2] == pytest.approx(2.0, rel=0.15)


def test_radau_on_a_plant_of_two_inputs_gives_the_closed_form_and_rk45s_trajectory():
    """Regression: radau on a plant of several inputs failed at its first step ("domain_error ...
    can only concatenate tuple"). It is the closed form to O(dt), and rk45's run, with and without
    an input disturbance (the Jacobian radau asks for adds it)."""
    errors = [_mimo_flc_error(dt, "radau") for dt in (0.004, 0.002)]
    assert errors[1] < 4e-3
    assert errors[0] / errors[1] == pytest.approx(2.0, rel=0.15)  # first order in dt: the hold, not radau
    text = MIMO_LINEAR.replace("DT", "0.01").replace("t_final = 3.0", "t_final = 1.0")
    disturbed = text + """[[simulation.disturbances]]
target = "u2"
shape = "sine"
amplitude = 0.5
frequency_hz = 2.0
start = 0.2
"""
    for case in (text, disturbed):
        p, ps = plant_from_text(case)
        law = design_flc(analyse(p, ps))
        runs = [simulate(p, law, integrator=method) for method in ("radau", "rk45")]
        assert [r.status for r in runs] == ["ok", "ok"], runs[0].message
        assert_allclose(runs[0].x, runs[1].x, rtol=0, atol=1e-7)  # both to tolerances 1e-9 / 1e-11


@pytest.mark.parametrize("integrator", ["backward-euler", "rk45", "radau"])
@pytest.mark.parametrize("where", ["law", "plant"])
def test_an_error_of_the_code_propagates_and_is_not_a_domain_error(monkeypatch, integrator, where):
    """Only the model's math domain errors become a ``domain_error`` status; a TypeError or
    ValueError of the code itself (a tuple plus a float) propagates out of simulate."""
    from dtnmpc_cli.kernels import plant_kernels
    p, ps = plant_from_text(LINEAR)
    law = design_flc(analyse(p, ps))

    def broken(*args):
        return (1.0, 2.0) + 0.0  # TypeError: can only concatenate tuple (not "float") to tuple

    if where == "law":
        law.function("math")
        monkeypatch.setitem(law._compiled, "math", broken)
    else:
        kern = plant_kernels(p, "math")
        for name in ("rhs", "rhs_jac"):
            monkeypatch.setattr(kern, name, broken)
        monkeypatch.setattr(kern, "_build_newton_update", None)
        monkeypatch.setattr(kern, "_newton_update", broken)
    with pytest.raises(TypeError, match="concatenate tuple"):
        simulate(p, law, integrator=integrator, t_final=0.1)


#: x' = -x + g u with g = 1e-320 (a denormal): the FLC input (r - x + x) / g overflows to inf
#: without raising, while the decoupling term g is finite and does not vanish
TINY_GAIN = {1: """
name = "tiny-gain"
[model]
states = ["x"]
input = "u"
f = ["-x"]
g = ["1e-320"]
h = "x"
[simulation]
dt = 0.01
t_final = 1.0
x0 = [0.0]
reference = 1.0
[controllers.flc]
gains = [1.0]
""", 2: """
name = "tiny-gain-2"
[model]
states = ["x1", "x2"]
inputs = ["u1", "u2"]
f = ["-x1", "-x2"]
g = [["1e-320", "0"], ["0", "1"]]
h = ["x1", "x2"]
[simulation]
dt = 0.01
t_final = 1.0
x0 = [0.0, 0.0]
reference = [1.0, 0.5]
[controllers.flc]
gains = [[1.0], [1.0]]
"""}


@pytest.mark.parametrize("m", [1, 2])
def test_a_law_that_is_not_finite_is_a_domain_error_in_both_simulators_for_every_m(m):
    """Regression: the one-input run did not test the law's finiteness (it ended ``diverged`` one
    step later, the batch ``domain_error``); every m now ends as the batch does, at the sample."""
    from dtnmpc_cli.batch import simulate_batch
    p, ps = plant_from_text(TINY_GAIN[m])
    law = design_flc(analyse(p, ps))
    tr = simulate(p, law)
    assert tr.status == "domain_error" and "not finite" in tr.message and len(tr.t) == 1
    b = simulate_batch(p, law, n_scenarios=2)
    assert b.status_names() == ["domain_error"] * 2 and list(b.fail_time) == [0.0, 0.0]


def test_mimo_run_saturates_each_input_to_its_own_limit_and_detects_a_singular_matrix():
    text = MIMO_LINEAR.replace("DT", "0.01").replace('integrator = "rk45"', 'u_min = [-0.5, -10.0]\nu_max = [0.5, 10.0]')
    p, ps = plant_from_text(text)
    tr = simulate(p, design_flc(analyse(p, ps)))
    assert tr.status == "ok"
    assert np.max(np.abs(tr.u[:-1, 0])) <= 0.5 + 1e-15 and np.max(np.abs(tr.u[:-1, 1])) > 0.5
    # g's columns become parallel where x1 = 1: A(x) = [[1, 0.3 x1], [0.5, 0.15]] is singular there
    sing, sing_settings = plant_from_text(MIMO_LINEAR.replace("DT", "0.01").replace('g = [["0", "0"], ["1", "0.3"], ["0.5", "1"]]',
                                        'g = [["0", "0"], ["1", "0.3*x1"], ["0.5", "0.15"]]')
                           .replace("reference = [0.5, -0.3]", "reference = [1.5, -0.3]"))
    res = simulate(sing, design_flc(analyse(sing, sing_settings)))
    assert res.status == "singular" and "decoupling matrix A(x) became singular" in res.message


# ---------------------------------------------------------------- one shape for every m

FIRST_ORDER = '''
name = "first-order"
[model]
states = ["x"]
input = "u"
f = ["-x"]
g = ["1"]
h = "x"
[simulation]
dt = 0.01
t_final = 3.0
x0 = [0.0]
reference = 1.0
[controllers.dtnmpc]
Ty = 0.5
lambda = 0.01
kh = 10
Rbar = 0.1
[controllers.flc]
gains = [2.0]
'''


def _assert_documented_shapes(tr, n, m):
    K1 = len(tr.t)
    assert tr.t.shape == (K1,) and tr.x.shape == (K1, n) and tr.m == m
    for name in ("u", "v", "y", "r"):
        assert getattr(tr, name).shape == (K1, m), name
    assert tr.u_ss is None or tr.u_ss.shape == (K1, m)
    for i in range(m):
        ch = tr.channel(i)
        assert ch.y.shape == ch.r.shape == ch.u.shape == ch.v.shape == (K1,)
        assert_allclose(ch.y, tr.y[:, i], rtol=0, atol=0)
        assert_allclose(ch.u, tr.u[:, i], rtol=0, atol=0)
        assert tr.channel(tr.output_names[i]).index == tr.channel(tr.input_names[i]).index == i


def test_every_trajectory_array_is_2d_for_one_and_for_several_inputs():
    """The documented shapes for m = 1 and m = 2, both controllers, a full and a truncated run."""
    from conftest import MIMO_GOOD
    siso, mimo = plant_from_text(FIRST_ORDER), plant_from_text(MIMO_GOOD)
    for (p, ps), m in ((siso, 1), (mimo, 2)):
        a = analyse(p, ps)
        for law in (design_dtnmpc(a), design_flc(a)):
            _assert_documented_shapes(simulate(p, law, t_final=0.5), p.n, m)
            failed = simulate(p, law, t_final=0.5, x0=[1e9] * p.n)  # outside divergence_limit at once
            assert failed.status != "ok" and len(failed.t) < 5
            _assert_documented_shapes(failed, p.n, m)
    with pytest.raises(KeyError, match="no output or input 'nope'"):
        simulate(siso[0], design_flc(analyse(*siso)), t_final=0.1).channel("nope")


def test_first_order_loop_metrics_equal_the_discrete_closed_form():
    """x' = -x + u, FLC u = x + k (r - x): backward Euler (eq. 6) gives e_(k+1) = a e_k exactly,
    a = 1 - k dt / (1 + dt), so every metric of the 2-D trajectory has a closed form."""
    from dtnmpc_cli.metrics import channel_metrics
    p, ps = plant_from_text(FIRST_ORDER)
    tr = simulate(p, design_flc(analyse(p, ps)))
    k, dt, K = 2.0, 0.01, 300
    a = 1.0 - k * dt / (1.0 + dt)
    e = a ** np.arange(K + 1)                    # r - y, from y0 = 0 to r = 1
    assert_allclose(tr.y[:, 0], 1.0 - e, rtol=0, atol=1e-12)
    m = compute_metrics(tr)
    first = lambda level: math.ceil(math.log(level) / math.log(a)) * dt  # noqa: E731  first sample with e <= level
    assert m.settling_time_s == pytest.approx(first(0.02), abs=1e-12)
    assert m.rise_time_s == pytest.approx(first(0.1) - first(0.9), abs=1e-12)
    assert m.overshoot_pct == 0.0
    assert m.iae == pytest.approx(dt * np.sum(0.5 * (e[1:] + e[:-1])), rel=1e-10)
    assert m.ise == pytest.approx(dt * np.sum(0.5 * (e[1:] ** 2 + e[:-1] ** 2)), rel=1e-10)
    assert m.steady_state_error == pytest.approx(e[-1], rel=1e-9)
    assert m.rms_error == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-10)
    u = 1.0 + (k - 1.0) * e                      # u_k = x_k + k (r - x_k)
    assert m.u_max_abs == pytest.approx(k, rel=1e-12) and m.v_max_abs == pytest.approx(k, rel=1e-12)
    assert m.effort == pytest.approx(dt * np.sum(u[:-1] ** 2), rel=1e-10)
    assert m.du_max_abs == pytest.approx(k - 1.0, rel=1e-12)   # u_ss = 1 holds x = 1
    # the per-channel form of the same run: the same numbers, split into output and input
    ch = channel_metrics(tr)
    assert list(ch.outputs) == ["y"] and list(ch.inputs) == ["u"]
    assert ch.outputs["y"].settling_time_s == m.settling_time_s and ch.inputs["u"]["effort"] == m.effort


@pytest.mark.parametrize("m", [2, 3])
def test_m_decoupled_first_order_loops_each_give_the_discrete_closed_form(m):
    """m copies of x' = -x + u (FLC gain 2) run by the loop written for m inputs: each channel is
    e_(k+1) = a e_k exactly, a = 1 - k dt / (1 + dt), as the one-input loop gives it."""
    states = [f"x{i}" for i in range(m)]
    refs = [1.0, -0.5, 2.0][:m]
    text = f"""
name = "first-order-x{m}"
[model]
states = {states}
inputs = {[f"u{i}" for i in range(m)]}
f = {[f"-{x}" for x in states]}
g = {[["1" if i == j else "0" for j in range(m)] for i in range(m)]}
h = {states}
[simulation]
dt = 0.01
t_final = 3.0
x0 = {[0.0] * m}
reference = {refs}
[controllers.flc]
gains = {[[2.0]] * m}
""".replace("'", '"')
    p, ps = plant_from_text(text)
    tr = simulate(p, design_flc(analyse(p, ps)))
    a = 1.0 - 2.0 * 0.01 / (1.0 + 0.01)
    e = a ** np.arange(301)
    assert tr.ok and tr.y.shape == (301, m)
    for i, r in enumerate(refs):
        assert_allclose(tr.y[:, i], r * (1.0 - e), rtol=0, atol=1e-12)
    one_plant, one_settings = plant_from_text(FIRST_ORDER)
    one = simulate(one_plant, design_flc(analyse(one_plant, one_settings)))
    assert_allclose(tr.y[:, 0], one.y[:, 0], rtol=0, atol=1e-13)  # the 1 x 1 case of the same loop


# ---------------------------------------------------------------- unstable zero dynamics

#: h = x1 reaches the reference while x2' = a x2 + x1 (a = 1: eigenvalue +1, unseen by the output)
#: grows like e^t: by t = 10 s x2 is about 2e4, far below the divergence limit.
UNSTABLE_ZERO_DYNAMICS = '''
name = "unstable-zero-dynamics"
[parameters]
a = 1.0
[model]
states = ["x1", "x2"]
input = "u"
f = ["-x1", "a*x2 + x1"]
g = ["1", "0"]
h = "x1"
[simulation]
dt = 0.01
t_final = 10.0
x0 = [0.0, 0.0]
reference = 1.0
[controllers.dtnmpc]
Ty = 0.3
lambda = 0.001
kh = 10
Rbar = 1.0
[controllers.flc]
poles = ["-3"]
'''


def test_output_settled_while_a_hidden_state_diverges_is_not_settled():
    from dtnmpc_cli.batch import simulate_batch
    from dtnmpc_cli.pipeline import simulate_plant
    plant, plant_settings = plant_from_text(UNSTABLE_ZERO_DYNAMICS)
    law = design_flc(analyse(plant, plant_settings))
    # the output settles (e' = -3 e) while x2 grows like e^t: by its output alone the run "settled"
    tr = simulate(plant, law)
    assert tr.x[-1, 1] > 1e4 and tr.x[-1, 1] / tr.x[-101, 1] == pytest.approx(math.e, rel=0.02)
    ch = tr.channel(0)
    assert batch_metrics(ch.t, ch.y[None], ch.r, ch.u[None])["settling_time_s"][0] < 2.0
    assert tr.status == "ok" and not tr.at_rest and compute_metrics(tr).settling_time_s is None
    assert any("the state x2 is still moving at the end of the run" in w for w in tr.warnings), tr.warnings
    result = simulate_plant((plant, plant_settings))
    for run in result.runs:
        assert run.stability.unstable_at_reference and run.status == "ok" and not run.settled
    assert any("x2 is still moving" in w and "unstable at the reference" in w for w in result.warnings)
    # the batch, both ways, agrees lane by lane
    for keep in ("trajectories", "metrics"):
        out = simulate_batch(plant, law, np.tile(plant_settings.plant_parameter_values, (3, 1)), keep=keep)
        m = out.measure(False) if keep == "trajectories" else out.metrics
        assert np.isnan(m["settling_time_s"]).all()


def test_stable_loops_come_to_rest():
    # the pendulum's loops are stable at the reference and settle: their states are at rest
    from dtnmpc_cli.pipeline import simulate_plant
    result = simulate_plant(PLANTS_DIR / "pendulum.toml")
    assert all(not r.stability.unstable_at_reference and r.trajectory.at_rest and r.settled for r in result.runs)


def test_a_jacobian_that_is_zero_over_zero_where_the_plant_is_not_says_so():
    # x2' = -k x1 - x2 |x| + c u: smooth, but d/dx2 = |x| + x2^2/|x| is 0/0 at x = 0, where the run
    # starts; backward Euler needs it, rk45 does not
    from dtnmpc_cli.batch import STATUS_CODES, simulate_batch
    text = GOOD.replace('"-k*x1 - x2"', '"-k*x1 - x2*sqrt(x1**2 + x2**2)"').replace("x0 = [1.0, 0.0]",
                                                                                   "x0 = [0.0, 0.0]")
    assert text != GOOD
    plant, plant_settings = plant_from_text(text)
    law = design_flc(analyse(plant, plant_settings))
    run = simulate(plant, law)
    assert run.status == "newton_failed" and "cannot be evaluated at x = [0, 0] although the plant can" in run.message
    assert (simulate_batch(plant, law, n_scenarios=2).status == STATUS_CODES["newton_failed"]).all()
    assert simulate(plant, law, integrator="rk45").status == "ok"
