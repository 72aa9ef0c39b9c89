"""Local stability against eigenvalues computed by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import PLANTS_DIR
from numpy.testing import assert_allclose

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.controllers import design_dtnmpc, design_flc
from dtnmpc_cli.pipeline import load_plant
from dtnmpc_cli.stability import local_stability


def test_pendulum_flc_eigenvalues_are_the_designed_poles():
    p, ps = load_plant(PLANTS_DIR / "pendulum.toml")
    st = local_stability(p, design_flc(analyse(p, ps)))
    b = 0.099 / (0.104 * 0.98 ** 2)
    expected = np.roots([1.0, 0.7 + b, 3.0])  # s^2 + (0.7 + b) s + 3 (paper eq. 31's loop)
    assert_allclose(np.sort_complex(st.eigenvalues), np.sort_complex(expected), atol=1e-6)
    assert st.stable


def test_pendulum_dtnmpc_eigenvalues_by_hand():
    # linearised at 0: u = -K x with K from law (20); x'' = -a x - b x' + c u
    p, ps = load_plant(PLANTS_DIR / "pendulum.toml")
    st = local_stability(p, design_dtnmpc(analyse(p, ps)))
    a, b, c = 9.81 / 0.98, 0.099 / (0.104 * 0.98 ** 2), 1 / (0.104 * 0.98 ** 2)
    ty = np.array([1, 0.6, 0.18])
    k = 0.14 * ty[2] * c / (0.14 * ty[2] ** 2 * c ** 2 + 0.02 * 1.4)
    # u = -k (x + 0.6 x' + 0.18 (-a x - b x'))
    K = k * np.array([1 - 0.18 * a, 0.6 - 0.18 * b])
    A = np.array([[0.0, 1.0], [-a - c * K[0], -b - c * K[1]]])
    assert_allclose(np.sort_complex(st.eigenvalues), np.sort_complex(np.linalg.eigvals(A)), atol=1e-5)


def test_time_varying_reference_is_not_linearised(tmp_path):
    from conftest import GOOD
    path = tmp_path / "p.toml"
    path.write_text(GOOD.replace("reference = 0.0", 'reference = "0.5*sin(t)"'))
    p, ps = load_plant(path)
    st = local_stability(p, design_flc(analyse(p, ps)))
    assert st.eigenvalues is None and "varies" in st.note


# ---------------------------------------------------------------------------
# Sampled-data stability: the one-step map of the loop as the simulator runs it
# ---------------------------------------------------------------------------

import functools  # noqa: E402

from conftest import ON_SET, SHIPPED  # noqa: E402
from scipy import signal  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from dtnmpc_cli import simulate as simulate_module  # noqa: E402
from dtnmpc_cli.cli import app  # noqa: E402
from dtnmpc_cli.pipeline import check_plant, simulate_plant  # noqa: E402
from dtnmpc_cli.simulate import simulate  # noqa: E402
from dtnmpc_cli.spectra import ABS_TOL_SAMPLED, REL_TOL, classify_sampled  # noqa: E402
from dtnmpc_cli.stability import stability_verdict  # noqa: E402

INTEGRATORS = ("backward-euler", "rk45", "radau")

# x' = u, y = x: every law is u = -k (x - w), so the sampled map is z = 1 - k dt for
# backward Euler and for the exact hold alike (F does not depend on x).
INTEGRATOR_PLANT = '''
name = "integrator"
[parameters]
k = {k}
[model]
states = ["x"]
input = "u"
f = ["0"]
g = ["1"]
h = "x"
[simulation]
dt = {dt}
t_final = 1.0
x0 = [1.0]
reference = 0.5
integrator = "{integrator}"
[controllers.dtnmpc]
Ty = {ty}
lambda = {lam}
kh = 7
Rbar = 0.1
[controllers.flc]
gains = ["k"]
'''

# Magnetic levitation: x' = [vz, g - (k/m) i^2/z^2, -(R/L) i], g = [0, 0, 1/L], h = z.
# The DT-NMPC loop at dt = 0.01 s is stable in continuous time (eigenvalues in the left
# half-plane) but its one-step map has |z| = 1.008: the run ends "ok" in a limit cycle
# (ball about 5 mm off at t_final, over 200 % overshoot).
MAGLEV = '''
name = "maglev"
[parameters]
grav = 9.81
m = 0.02
k = 2e-5
R = 10.0
L = 0.5
[model]
states = ["z", "vz", "i"]
input = "u"
f = ["vz", "grav - (k/m)*i**2/z**2", "-(R/L)*i"]
g = ["0", "0", "1/L"]
h = "z"
units = { z = "m", vz = "m/s", i = "A", u = "V" }
[simulation]
dt = 0.01
t_final = 3.0
x0 = [0.024, 0.0, 2.3770906587675618]   # at rest: i = z sqrt(g m / k)
reference = 0.02
[controllers.dtnmpc]
Ty = 0.1
lambda = 1.8e-7
kh = 10
Rbar = 0.1
lie = "discrete"
'''

# Zero dynamics x2' = -x2^3 (relative degree 1, h = x1): the linearisation has an
# eigenvalue exactly 0 (continuous) and exactly 1 (sampled): the cubic decides.
CUBIC_ZERO_DYNAMICS = '''
name = "cubic-zero-dynamics"
[model]
states = ["x1", "x2"]
input = "u"
f = ["x2", "x2 - x2**3"]
g = ["1", "1"]
h = "x1"
[simulation]
dt = 0.01
t_final = 2.0
x0 = [1.0, 0.0]
reference = 0.0
integrator = "{integrator}"
[controllers.dtnmpc]
Ty = 0.3
lambda = 0.01
kh = 5
Rbar = 0.1
[controllers.flc]
gains = [2.0]
'''


def _plant(tmp_path, text, name="p.toml"):
    path = tmp_path / name
    path.write_text(text)
    return load_plant(path)


def _match(a, b):
    """Pair the eigenvalues of b with those of a (nearest first); return b reordered."""
    b = list(b)
    out = []
    for z in a:
        i = int(np.argmin([abs(z - w) for w in b]))
        out.append(b.pop(i))
    return np.array(out)


@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("k, dt", [(5.0, 0.1), (25.0, 0.1), (1.0, 0.01)])
def test_integrator_flc_sampled_eigenvalue_is_one_minus_k_dt(tmp_path, integrator, k, dt):
    p, ps = _plant(tmp_path, INTEGRATOR_PLANT.format(k=k, dt=dt, integrator=integrator, ty=0.5, lam=0.01))
    st = local_stability(p, design_flc(analyse(p, ps)))
    assert_allclose(st.eigenvalues, [-k], rtol=1e-8)
    assert st.stable is True  # continuous time: always stable
    assert_allclose(st.sampled.eigenvalues, [1.0 - k * dt], rtol=1e-9, atol=1e-12)
    assert st.sampled.stable is (abs(1.0 - k * dt) < 1.0)
    assert st.sampled.dt == dt and st.sampled.integrator == integrator


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_integrator_dtnmpc_sampled_eigenvalue_closed_form(tmp_path, integrator):
    # rho = 1: u = -k (x - w) with k = dt Ty / (dt Ty^2 + lambda Rbar) (kh cancels)
    dt, ty, lam = 0.05, 0.02, 1e-5
    p, ps = _plant(tmp_path, INTEGRATOR_PLANT.format(k=1.0, dt=dt, integrator=integrator, ty=ty, lam=lam))
    st = local_stability(p, design_dtnmpc(analyse(p, ps)))
    k = dt * ty / (dt * ty ** 2 + lam * 0.1)
    assert k * dt > 2  # continuous-stable, sampled-unstable
    assert st.stable is True
    assert_allclose(st.sampled.eigenvalues, [1.0 - k * dt], rtol=1e-9)
    assert st.sampled.stable is False


def test_integrator_at_k_dt_two_is_not_decided(tmp_path):
    p, ps = _plant(tmp_path, INTEGRATOR_PLANT.format(k=20.0, dt=0.1, integrator="backward-euler", ty=0.5, lam=0.01))
    st = local_stability(p, design_flc(analyse(p, ps)))
    assert_allclose(st.sampled.eigenvalues, [-1.0], atol=1e-12)
    assert st.sampled.stable is None
    assert "not decided by linearisation" in st.sampled.note


SECOND_ORDER = '''
name = "second-order"
[parameters]
a = 3.0
b = 0.4
c = 2.0
[model]
states = ["x1", "x2"]
input = "u"
f = ["x2", "-a*x1 - b*x2"]
g = ["0", "c"]
h = "x1"
[simulation]
dt = {dt}
t_final = 2.0
x0 = [1.0, 0.0]
reference = 0.3
integrator = "{integrator}"
[controllers.flc]
gains = [{k0}, {k1}]
'''


@pytest.mark.parametrize("integrator", ["rk45", "radau"])
@pytest.mark.parametrize("dt, k0, k1", [(0.01, 9.0, 6.0), (0.1, 40.0, 12.0), (0.2, 40.0, 12.0)])
def test_second_order_zoh_matches_cont2discrete(tmp_path, integrator, dt, k0, k1):
    # FLC: u = (-k0 (x1 - w) - k1 x2 + a x1 + b x2) / c, i.e. u = K x + const
    p, ps = _plant(tmp_path, SECOND_ORDER.format(dt=dt, integrator=integrator, k0=k0, k1=k1))
    st = local_stability(p, design_flc(analyse(p, ps)))
    a, b, c = 3.0, 0.4, 2.0
    A = np.array([[0.0, 1.0], [-a, -b]])
    B = np.array([[0.0], [c]])
    Ad, Bd, *_ = signal.cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), dt, method="zoh")
    K = np.array([[(a - k0) / c, (b - k1) / c]])
    ref = np.linalg.eigvals(Ad + Bd @ K)
    assert_allclose(_match(ref, st.sampled.eigenvalues), ref, rtol=1e-8, atol=1e-10)
    assert st.sampled.stable is bool(np.max(np.abs(ref)) < 1)


def _step_map_jacobian_by_simulator(plant, law, xs, dt, h=1e-5):
    """Reference: central differences of the simulator's own step (its Newton iteration and
    the compiled law) on the augmented state (x_k, x_(k-1))."""
    n = plant.n
    kern = simulate_module.plant_kernels(plant, "math")
    fn = law.function("math")
    p = [float(v) for v in plant.parameter_values]

    def step(y):
        x, xp = list(y[:n]), list(y[n:])
        u = fn(0.0, *x, *xp, law.u_d)[0]
        z, err = simulate_module._backward_euler_step(kern, p, dt, n, None, 0.0, dt, x, xp, u)
        assert err is None
        return np.concatenate([z, x])

    y0 = np.concatenate([xs, xs])
    J = np.empty((2 * n, 2 * n))
    for j in range(2 * n):
        e = np.zeros(2 * n)
        e[j] = h * (1 + abs(y0[j]))
        J[:, j] = (step(y0 + e) - step(y0 - e)) / (2 * e[j])
    return J


def test_maglev_continuous_stable_but_unstable_as_sampled(tmp_path):
    p, ps = _plant(tmp_path, MAGLEV)
    law = design_dtnmpc(analyse(p, ps))
    st = local_stability(p, law)
    assert st.stable is True and np.all(st.eigenvalues.real < 0)
    s = st.sampled
    assert s.augmented and len(s.eigenvalues) == 6  # the discrete Lie derivatives read x_(k-1)
    assert s.stable is False
    assert s.spectral_radius == pytest.approx(1.008, abs=0.001)
    # independent reference 1: finite differences through the simulator's Newton step
    J = _step_map_jacobian_by_simulator(p, law, st.equilibrium, 0.01)
    ref = np.linalg.eigvals(J)
    assert_allclose(np.sort(np.abs(ref)), np.sort(np.abs(s.eigenvalues)), atol=2e-5)
    # independent reference 2: the real run from a small offset grows like max|z|^k
    x0 = st.equilibrium + np.array([1e-7, 0.0, 0.0])
    tr = simulate(p, law, x0=x0, t_final=8.0)
    dev = np.abs(tr.y - 0.02)
    env = lambda k0: dev[k0:k0 + 200].max()  # noqa: E731 (over several periods of the mode)
    rate = (env(600) / env(200)) ** (1 / 400)
    assert rate == pytest.approx(s.spectral_radius, abs=5e-4)


def test_maglev_run_ends_ok_yet_check_says_unstable(tmp_path):
    path = tmp_path / "maglev.toml"
    path.write_text(MAGLEV)
    res = simulate_plant(path)
    run = res.runs[0]
    # the failure the sampled check exists for: status ok, but a limit cycle, not a rest
    assert run.status == "ok" and run.metrics.settling_time_s is None
    assert run.metrics.overshoot_pct > 100 and abs(run.metrics.steady_state_error) > 1e-3
    assert any("unstable as sampled" in w for w in res.warnings)
    runner = CliRunner()
    out = runner.invoke(app, ["check", str(path)])
    assert out.exit_code == 0
    assert "UNSTABLE" in out.output and "OK: the laws can be designed" not in out.output
    doc = json.loads(runner.invoke(app, ["check", str(path), "--json"]).stdout)
    sampled = doc["stability"][0]["sampled"]
    assert sampled["stable"] is False and len(sampled["eigenvalues"]) == 6
    assert max(np.hypot(*z) for z in sampled["eigenvalues"]) == pytest.approx(1.008, abs=0.001)
    assert doc["stability"][0]["stable"] is True  # the continuous verdict, unchanged
    assert any("unstable as sampled" in w for w in doc["warnings"])
    sim = json.loads(runner.invoke(app, ["simulate", str(path), "--json"]).stdout)
    assert sim["results"][0]["stability"]["sampled"]["stable"] is False


@pytest.mark.parametrize("integrator", ["backward-euler", "rk45"])
@pytest.mark.parametrize("plant_name, controller", [("pendulum.toml", "flc"), ("flexible_joint.toml", "flc"),
                                                    ("pendulum.toml", "dtnmpc")])
def test_sampled_eigenvalues_converge_to_exp_lambda_dt(plant_name, controller, integrator):
    p, ps = load_plant(PLANTS_DIR / plant_name)
    a = analyse(p, ps)
    errors = []
    for dt in (0.01, 0.005, 0.0025):
        law = design_flc(a) if controller == "flc" else design_dtnmpc(a, dt=dt)
        st = local_stability(p, law, dt=dt, integrator=integrator)
        ref = np.exp(st.eigenvalues * dt)  # the continuous loop of the law designed at this dt
        assert st.sampled.augmented is False
        errors.append(np.max(np.abs(_match(ref, st.sampled.eigenvalues) - ref)))
    # the sampling error is O(dt^2) per step: halving dt quarters it (for DT-NMPC faster
    # still, since its gain shrinks with dt through T_hat = k_h dt T_y T_y^T)
    assert errors[2] < errors[1] < errors[0] < 0.01
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    if controller == "flc":
        assert_allclose(ratios, [4.0, 4.0], rtol=0.1)
    else:
        assert min(ratios) > 3.6


@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("controller", ["flc", "dtnmpc"])
def test_boundary_eigenvalue_is_not_decided(tmp_path, integrator, controller):
    p, ps = _plant(tmp_path, CUBIC_ZERO_DYNAMICS.format(integrator=integrator))
    a = analyse(p, ps)
    st = local_stability(p, design_flc(a) if controller == "flc" else design_dtnmpc(a))
    assert np.min(np.abs(st.eigenvalues)) < 1e-9  # the zero-dynamics eigenvalue, ~0 (or -1e-12)
    assert st.stable is None and "not decided by linearisation" in st.note
    assert np.min(np.abs(np.abs(st.sampled.eigenvalues) - 1)) < 1e-9
    assert st.sampled.stable is None and "not decided by linearisation" in st.sampled.note
    level, text = stability_verdict([st])
    assert level == "undecided" and "not decided by linearisation" in text


def test_check_reports_not_decided(tmp_path):
    path = tmp_path / "cubic.toml"
    path.write_text(CUBIC_ZERO_DYNAMICS.format(integrator="backward-euler"))
    runner = CliRunner()
    out = runner.invoke(app, ["check", str(path)])
    assert out.exit_code == 0 and "not decided" in out.output
    doc = json.loads(runner.invoke(app, ["check", str(path), "--json"]).stdout)
    for st in doc["stability"]:
        assert st["stable"] is None and st["sampled"]["stable"] is None


def test_sampled_tolerance_scales_with_the_spectrum():
    # decided just outside the band, undecided inside it
    tol = REL_TOL * 1.0 + ABS_TOL_SAMPLED
    assert classify_sampled(np.array([0.0, 1.0 + 3 * tol]))[0] is False
    assert classify_sampled(np.array([0.0, 1.0 - 3 * tol]))[0] is True
    assert classify_sampled(np.array([0.0, 1.0 + tol / 3]))[0] is None
    assert classify_sampled(np.array([0.0, 1.0 - tol / 3]))[0] is None


# plant file -> {controller: (continuous stable, sampled stable)} with the file's dt and integrator
SHIPPED_SAMPLED = {
    "pendulum.toml": {"dtnmpc": (True, True), "flc": (True, True)},
    "flexible_joint.toml": {"dtnmpc": (False, False), "flc": (True, True)},
    "cart_pendulum.toml": {"dtnmpc": (True, True), "flc": (True, True)},
    "two_tank.toml": {"dtnmpc": (True, True), "flc": (True, True)},
    # the FLC leaves TORA's undamped internal oscillator (eigenvalues +-1j): not decided in
    # continuous time; backward Euler damps it (|z| = 1/sqrt(1 + dt^2)), which the note says
    "tora.toml": {"dtnmpc": (True, True), "flc": (None, True)},
    "ball_beam.toml": {},  # relative degree not defined at x0: no law
    # square MIMO plants (their shipped runs settle, except the non-minimum-phase tank's,
    # whose unstable zero dynamics both laws leave in the loop: it ends domain_error)
    "quadruple_tank_minphase.toml": {"dtnmpc": (True, True), "flc": (True, True)},
    "quadruple_tank_nonminphase.toml": {"dtnmpc": (False, False), "flc": (False, False)},
    "two_link_arm.toml": {"dtnmpc": (True, True), "flc": (True, True)},
    "planar_vtol.toml": {},  # A(x) singular everywhere: no law
}


@functools.cache
def _checked(name):
    """check_plant of a shipped plant, once per test session (several tests read it)."""
    return check_plant(PLANTS_DIR / name)


def test_every_shipped_plant_has_a_sampled_verdict():
    assert sorted(SHIPPED_SAMPLED) == SHIPPED


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_plants_sampled_verdicts(name):
    res = _checked(name)
    got = {st.controller: (st.stable, st.sampled.stable) for st in res.stability}
    assert got == SHIPPED_SAMPLED[name]
    for st in res.stability:
        assert st.sampled.dt == res.settings.simulation.dt
        assert st.sampled.integrator == res.settings.simulation.integrator
        if res.plant.is_mimo:  # linearised as for one input: n continuous eigenvalues, n sampled
            assert st.eigenvalues.shape == (res.plant.n,) and st.sampled.eigenvalues.shape == (res.plant.n,)
        else:
            assert st.sampled.eigenvalues is not None
    if name == "tora.toml":
        flc = next(st for st in res.stability if st.controller == "flc")
        assert "exact zero-order hold" in flc.sampled.note


def test_flexible_joint_dtnmpc_sampled_modulus():
    st = next(s for s in check_plant(PLANTS_DIR / "flexible_joint.toml").stability if s.controller == "dtnmpc")
    # continuous +0.6287 -> backward Euler 1 / (1 - 0.6287 dt)
    assert st.sampled.spectral_radius == pytest.approx(1.0 / (1.0 - 0.6287 * 0.01), abs=1e-4)


def test_saturation_active_at_the_equilibrium_is_said(tmp_path):
    from conftest import GOOD
    # x1 = 1 needs u* = k x1 / c = 2; the limit 1 cannot hold it there
    text = GOOD.replace("reference = 0.0", "reference = 1.0\nu_min = -1.0\nu_max = 1.0")
    p, ps = _plant(tmp_path, text)
    st = local_stability(p, design_flc(analyse(p, ps)))
    assert st.sampled.stable is None and st.sampled.eigenvalues is None
    assert "input limits are active at the equilibrium" in st.sampled.note
    assert "input limits are active" in st.note
    # the saturated loop cannot rest at x*: no stability is claimed, and the verdict is never "ok"
    assert st.stable is None and st.note.startswith("not computed: ")
    level, verdict = stability_verdict([st])
    assert level == "saturated" and "cannot hold the reference" in verdict and "u* = 2" in verdict
    # ... and check fails (exit 1, status "failed"), as for a reference on the singular set
    from typer.testing import CliRunner

    from dtnmpc_cli.cli import app
    path = tmp_path / "saturated.toml"
    path.write_text(text)
    r = CliRunner().invoke(app, ["check", str(path), "--json"])
    assert r.exit_code == 1, r.output
    doc = json.loads(r.stdout)
    assert doc["status"] == "failed" and "cannot hold the reference" in doc["failure"]


def test_rest_point_away_from_the_reference_is_used_and_said(tmp_path):
    from conftest import GOOD
    text = GOOD.replace("reference = 0.0", "reference = 1.0").replace("Rbar = 0.1", "Rbar = 0.1\noffset_free = false")
    p, ps = _plant(tmp_path, text)
    law = design_dtnmpc(analyse(p, ps))
    assert law.u_d == 0.0
    st = local_stability(p, law)
    assert "rests at" in st.note
    # it is a rest point of the loop (law and plant, nominal model)
    u = law.evaluate(0.0, st.equilibrium)[0]
    kern = simulate_module.plant_kernels(p, "math")
    assert_allclose(kern.rhs(*st.equilibrium, u, *p.parameter_values), [0.0, 0.0], atol=1e-9)
    assert abs(st.equilibrium[0] - 1.0) > 1e-3


def test_time_varying_reference_sampled_not_computed(tmp_path):
    from conftest import GOOD
    p, ps = _plant(tmp_path, GOOD.replace("reference = 0.0", 'reference = "0.5*sin(t)"'))
    st = local_stability(p, design_dtnmpc(analyse(p, ps)))
    assert st.sampled.eigenvalues is None and st.sampled.stable is None
    assert "varies" in st.sampled.note


def test_simulate_override_of_dt_and_integrator_reaches_the_sampled_map():
    res = simulate_plant(PLANTS_DIR / "pendulum.toml", "flc", t_final=1.0, dt=0.02, integrator="rk45")
    s = res.runs[0].stability.sampled
    assert s.dt == 0.02 and s.integrator == "rk45"
    assert_allclose(_match(np.exp(res.runs[0].stability.eigenvalues * 0.02), s.eigenvalues),
                    np.exp(res.runs[0].stability.eigenvalues * 0.02), atol=1e-3)


# ---------------------------------------------------------------------------
# k_h cancels from law (20)
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["pendulum.toml", "flexible_joint.toml", "cart_pendulum.toml"])
def test_kh_cancels_from_the_dtnmpc_law(tmp_path, name):
    text = (PLANTS_DIR / name).read_text()
    import re
    laws = []
    for kh in (1, 37):
        p, ps = _plant(tmp_path, re.sub(r"(?m)^kh = \d+", f"kh = {kh}", text), f"kh{kh}.toml")
        assert ps.controllers.dtnmpc.kh == kh
        laws.append(design_dtnmpc(analyse(p, ps)))
    rng = np.random.default_rng(3)
    n = laws[0].plant.n
    fns = [law.function("math") for law in laws]
    for _ in range(50):
        x, xp = rng.normal(0, 1, n), rng.normal(0, 1, n)
        t, ud = float(rng.uniform(0, 5)), float(rng.normal())
        u1, u2 = (fn(t, *x, *xp, ud)[0] for fn in fns)
        assert_allclose(u1, u2, rtol=1e-12, atol=1e-14)


def test_check_notes_that_kh_cancels():
    res = check_plant(PLANTS_DIR / "pendulum.toml")
    assert any("k_h cancels" in n for n in res.notes)
    runner = CliRunner()
    doc = json.loads(runner.invoke(app, ["check", str(PLANTS_DIR / "pendulum.toml"), "--json"]).stdout)
    assert any("k_h cancels" in n for n in doc["notes"])
    assert "k_h cancels" in runner.invoke(app, ["check", str(PLANTS_DIR / "pendulum.toml")]).output


STIFF = '''
name = "stiff"
[parameters]
k = 1e8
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
integrator = "{integrator}"
[controllers.flc]
gains = [4.62]
'''


@pytest.mark.parametrize("integrator", ["backward-euler", "rk45"])
def test_stiff_plant_slow_eigenvalue_is_decided(tmp_path, integrator):
    # eigenvalues -1e8 and -4.62: the band is relative to the spectrum, but not so wide
    # that the slow, well-determined mode becomes "not decided"
    p, ps = _plant(tmp_path, STIFF.format(integrator=integrator))
    st = local_stability(p, design_flc(analyse(p, ps)))
    # u = -4.62 x - (z - x): x' = -4.62 x, z' = -k (z - x)
    assert_allclose(np.sort(st.eigenvalues.real), [-1e8, -4.62], rtol=1e-6)
    assert st.stable is True
    # z - x relaxes within a sample, so x' = u over the hold: x_(k+1) = (1 - 4.62 dt) x_k
    slow = st.sampled.eigenvalues[np.argmax(np.abs(st.sampled.eigenvalues))]
    assert abs(slow) == pytest.approx(1 - 4.62 * 0.01, rel=1e-6)
    assert st.sampled.stable is True


def test_error_of_the_law_slopes_widens_the_band():
    eig = np.array([0.5, 1.0 + 1e-6])
    assert classify_sampled(eig)[0] is False
    assert classify_sampled(eig, error=1e-5)[0] is None


# The reference equilibrium on the singular set. By hand, with f = [x2, -x1 - x2]:
# - h = x1^2 + x2^2, g = [0, 1]: L_g h = 2 x2 (relative degree 1); rest needs x1' = x2 = 0,
#   so x* = (sqrt(w), 0) with u* = x1*: the decoupling term 2 x2 is 0 at x*.
# - h = x1^2 + x2^2, g = [1, 0], w = 0: L_g h = 2 x1 and h(x*) = 0 forces x* = (0, 0).
# - h = x1, g = [0, 1/x1], w = 0: L_g L_f h = 1/x1 (relative degree 2) and x* = (0, 0), a pole.
ON_SET_CASES = {
    "2*x2 = 0 at x* = (0.5, 0)": (ON_SET.format(g='["0", "1"]', h="x1**2 + x2**2", w=0.25, gains="[4.0]"),
                                  [0.5, 0.0], "= 0"),
    "2*x1 = 0 at x* = (0, 0)": (ON_SET.format(g='["1", "0"]', h="x1**2 + x2**2", w=0.0, gains="[4.0]"),
                                [0.0, 0.0], "= 0"),
    "1/x1 not finite at x* = (0, 0)": (ON_SET.format(g='["0", "1/x1"]', h="x1", w=0.0, gains="[4.0, 4.0]"),
                                       [0.0, 0.0], "is not finite"),
}


@pytest.mark.parametrize("case", sorted(ON_SET_CASES))
def test_reference_equilibrium_on_the_singular_set_is_not_computed(case, tmp_path):
    text, x_star, why = ON_SET_CASES[case]
    path = tmp_path / "on_set.toml"
    path.write_text(text)
    p, ps = load_plant(path)
    a = analyse(p, ps)
    assert a.failure is None and a.decoupling_at_x0 != 0  # x0 itself is fine
    note = f"not computed: the reference equilibrium lies on the singular set (L_g L_f^(rho-1) h {why} there)"
    for law in (design_dtnmpc(a), design_flc(a)):
        st = local_stability(p, law)
        assert_allclose(st.equilibrium, x_star, atol=1e-9)
        assert st.on_singular_set and st.stable is None and st.eigenvalues is None and st.note == note
        assert st.sampled.stable is None and st.sampled.eigenvalues is None and st.sampled.note == note
    runner = CliRunner()
    out = runner.invoke(app, ["check", str(path)])
    assert out.exit_code == 1, out.output
    assert "OK" not in out.output and "e+2" not in out.output  # no absurd eigenvalues printed
    assert "cannot hold the reference" in out.output
    res = runner.invoke(app, ["check", str(path), "--json"])
    assert res.exit_code == 1
    doc = json.loads(res.stdout)
    assert doc["status"] == "failed" and "cannot hold the reference" in doc["failure"]
    for st in doc["stability"]:
        assert st["stable"] is None and st["eigenvalues"] is None and st["note"] == note
        assert st["sampled"]["stable"] is None and st["sampled"]["eigenvalues"] is None
    level, _ = stability_verdict([local_stability(p, design_flc(a))])
    assert level == "singular"


def test_absurd_jacobian_is_not_decided_never_stable(tmp_path):
    # x' = -x1 + u, FLC gain 1e14: the closed-loop Jacobian -1 - 1e14 is 1e14 times the plant's
    # scale 1; its central differences are round-off, so neither verdict is stated as fact
    path = tmp_path / "huge_gain.toml"
    path.write_text('''
name = "huge-gain"
[model]
states = ["x1"]
input = "u"
f = ["-x1"]
g = ["1"]
h = "x1"
[simulation]
dt = 0.01
t_final = 2.0
x0 = [1.0]
reference = 0.5
[controllers.flc]
gains = [1e14]
''')
    p, ps = load_plant(path)
    st = local_stability(p, design_flc(analyse(p, ps)))
    assert st.stable is None and st.eigenvalues is None and st.note.startswith("not decided by linearisation")
    assert "1e+12 times the plant's scale" in st.note
    assert st.sampled.stable is None and st.sampled.eigenvalues is None
    assert st.sampled.note.startswith("not decided by linearisation")
    assert stability_verdict([st])[0] == "undecided"
    out = CliRunner().invoke(app, ["check", str(path)])
    assert out.exit_code == 0 and "NOT DECIDED" in out.output and "OK:" not in out.output
    assert "(stable)" not in out.output and "(unstable)" not in out.output
    # a moderate gain (1e3) is decided as ever: FLC cancels -x1, leaving x1' = -1e3 (x1 - w)
    path.write_text(path.read_text().replace("gains = [1e14]", "gains = [1e3]"))
    p, ps = load_plant(path)
    st = local_stability(p, design_flc(analyse(p, ps)))
    assert st.stable is True
    assert_allclose(st.eigenvalues, [-1000.0], rtol=1e-6)


# ---------------------------------------------------------------------------
# Square MIMO loops: the same linearisation with B = g(x*) of n x m and K of m x n
# ---------------------------------------------------------------------------

from conftest import LINEAR_MIMO_MODEL, plant_from_text  # noqa: E402
from scipy import linalg  # noqa: E402

# x1' = x2, x2' = -x1 - 0.5 x2 + 0.2 x3 + u1 + 0.3 u2, x3' = -2 x3 + 0.5 u1 + u2; y = (x1, x3):
# relative degrees (2, 1), A_dec = [[1, 0.3], [0.5, 1]], no zero dynamics (2 + 1 = n)
LIN_A = np.array([[0.0, 1.0, 0.0], [-1.0, -0.5, 0.2], [0.0, 0.0, -2.0]])
LIN_B = np.array([[0.0, 0.0], [1.0, 0.3], [0.5, 1.0]])
LIN_GAINS = ([6.0, 5.0], [10.0])  # s^2 + 5 s + 6 (roots -2, -3) and s + 10


def _linear_mimo_text(integrator="backward-euler", dt=0.05, lie="exact"):
    return LINEAR_MIMO_MODEL + f'''[simulation]
dt = {dt}
t_final = 2.0
integrator = "{integrator}"
x0 = [0.1, 0.0, 0.2]
reference = [0.5, 0.2]
[controllers.dtnmpc]
Ty = [0.4, 0.2]
lambda = 1e-12
kh = 10
Rbar = [1.0, 2.0]
lie = "{lie}"
[controllers.flc]
gains = [[{LIN_GAINS[0][0]}, {LIN_GAINS[0][1]}], [{LIN_GAINS[1][0]}]]
'''


def _linear_mimo(integrator="backward-euler", dt=0.05, lie="exact"):
    return plant_from_text(_linear_mimo_text(integrator, dt, lie))


def _linear_flc_gain():
    """K of the FLC u = A_dec^(-1) (v - b) on the linear plant, by hand: u = K x + const."""
    (k10, k11), (k20,) = LIN_GAINS
    A_dec = np.array([[1.0, 0.3], [0.5, 1.0]])
    dv = np.array([[-k10, -k11, 0.0], [0.0, 0.0, -k20]])  # v1 = -k10 (x1 - w1) - k11 x2, v2 = -k20 (x3 - w2)
    db = np.array([LIN_A[1], LIN_A[2]])  # b1 = L_f^2 x1 = row 2 of A x, b2 = L_f x3 = row 3
    return np.linalg.solve(A_dec, dv - db)


def test_linear_mimo_flc_continuous_eigenvalues_are_the_error_polynomials_roots():
    p, ps = _linear_mimo()
    st = local_stability(p, design_flc(analyse(p, ps)))
    (k10, k11), (k20,) = LIN_GAINS
    expected = np.concatenate([np.roots([1.0, k11, k10]), np.roots([1.0, k20])])
    assert_allclose(np.sort_complex(st.eigenvalues), np.sort_complex(expected), rtol=1e-6)
    assert st.stable is True and st.note == ""
    assert_allclose(st.equilibrium, [0.5, 0.0, 0.2], atol=1e-12)
    # the hand-derived K gives the same closed loop A + B K
    assert_allclose(np.sort_complex(np.linalg.eigvals(LIN_A + LIN_B @ _linear_flc_gain())),
                    np.sort_complex(expected), rtol=1e-9)


def test_linear_mimo_dtnmpc_continuous_eigenvalues_are_the_truncated_exponentials():
    # lambda -> 0 (1e-12), exact Lie derivatives: output i obeys sum_k tau_i^k / k! e_i^(k) = 0
    p, ps = _linear_mimo()
    st = local_stability(p, design_dtnmpc(analyse(p, ps)))
    expected = np.concatenate([np.roots([0.4 ** 2 / 2, 0.4, 1.0]), np.roots([0.2, 1.0])])
    assert_allclose(np.sort_complex(st.eigenvalues), np.sort_complex(expected), rtol=1e-6)
    assert st.stable is True and not st.sampled.augmented


@pytest.mark.parametrize("integrator, dt", [("backward-euler", 0.05), ("backward-euler", 0.2), ("rk45", 0.05)])
def test_linear_mimo_flc_sampled_map_against_hand_computed_matrix(integrator, dt):
    p, ps = _linear_mimo(integrator, dt)
    st = local_stability(p, design_flc(analyse(p, ps)))
    K = _linear_flc_gain()
    n = 3
    if integrator == "backward-euler":
        phi_x = np.linalg.inv(np.eye(n) - dt * LIN_A)
        phi_u = phi_x @ (dt * LIN_B)
    else:
        E = linalg.expm(np.block([[LIN_A, LIN_B], [np.zeros((2, n + 2))]]) * dt)
        phi_x, phi_u = E[:n, :n], E[:n, n:]
    expected = np.linalg.eigvals(phi_x + phi_u @ K)  # FLC has no memory: the map acts on x_k only
    s = st.sampled
    assert not s.augmented and s.integrator == integrator and s.dt == dt
    assert_allclose(np.sort_complex(s.eigenvalues), np.sort_complex(expected), rtol=1e-7)
    assert s.stable is bool(np.max(np.abs(expected)) < 1)


def test_mimo_discrete_lie_map_is_augmented_and_converges_to_exp_lambda_dt():
    # y1's L_f h1 = x2 + 0.1 x1^2 is nonlinear, so its discrete Lie derivative reads x_(k-1)
    # (on the linear plant the backward differences are exact): the map has 2 n eigenvalues,
    # and as dt -> 0 the n slowest approach exp(lambda dt) of the continuous loop
    errors = []
    for dt in (0.004, 0.002):
        p, ps = plant_from_text(_linear_mimo_text(dt=dt, lie="discrete").replace('f = ["x2",', 'f = ["x2 + 0.1*x1**2",'))
        st = local_stability(p, design_dtnmpc(analyse(p, ps), dt=dt))
        s = st.sampled
        assert s.augmented and s.eigenvalues.shape == (6,) and s.stable is True and st.stable is True
        ref = np.exp(st.eigenvalues * dt)
        errors.append(np.max(np.abs(_match(ref, s.eigenvalues) - ref)))
    assert errors[1] < errors[0] < 1e-3


def test_linear_mimo_input_on_its_limit_is_said():
    # the equilibrium input by hand (A x* + B u* = 0 at x* = (0.5, 0, 0.2)); u1's limit put on it
    xs = np.array([0.5, 0.0, 0.2])
    u_star = np.linalg.lstsq(LIN_B, -LIN_A @ xs, rcond=None)[0]
    text_limits = f"u_min = [-100.0, -100.0]\nu_max = [{float(u_star[0])!r}, 100.0]\n"
    p, ps = plant_from_text(_linear_mimo_text().replace("reference = [0.5, 0.2]\n",
                                                    "reference = [0.5, 0.2]\n" + text_limits))
    st = local_stability(p, design_flc(analyse(p, ps)))
    assert "an input sits on its limit at the equilibrium (u1* = " in st.note
    assert st.sampled.stable is None  # saturation is not differentiable there
    beyond, beyond_settings = plant_from_text(_linear_mimo_text().replace(
        "reference = [0.5, 0.2]\n", f"reference = [0.5, 0.2]\nu_max = [{float(u_star[0]) / 2!r}, 100.0]\n"))
    st = local_stability(beyond, design_flc(analyse(beyond, beyond_settings)))
    assert st.sampled.eigenvalues is None and "the input limits are active" in st.sampled.note
    assert "u1* = " in st.sampled.note and "input limits are active" in st.note
    assert st.stable is None and stability_verdict([st])[0] == "saturated"


def _rosenbrock_zeros(plant, x_star):
    """Finite zeros of the linearisation (A, B, C) at x_star: det [[A - s I, B], [C, 0]] = 0.

    A, B, C by sympy's Jacobians of f + g u and h (u* from g(x*) u* = -f(x*)), independent
    of the stability module; the zeros are the finite generalised eigenvalues of the pencil.
    """
    import sympy as sp
    subs = plant.nominal_substitutions()
    at = dict(zip(plant.states, x_star))
    f = plant.f.subs(subs)
    g = plant.g.subs(subs)
    g_num = np.array(g.subs(at), dtype=float)
    u_star = np.linalg.lstsq(g_num, -np.array(f.subs(at), dtype=float).ravel(), rcond=None)[0]
    F = f + g * sp.Matrix(u_star)
    x = sp.Matrix(plant.states)
    A = np.array(F.jacobian(x).subs(at), dtype=float)
    C = np.array(sp.Matrix(plant.outputs).subs(subs).jacobian(x).subs(at), dtype=float)
    n, m = g_num.shape
    M = np.block([[A, g_num], [C, np.zeros((m, m))]])
    N = np.block([[np.eye(n), np.zeros((n, m))], [np.zeros((m, n + m))]])
    z = linalg.eigvals(M, N)
    return z[np.isfinite(z)]


def test_nonminimum_phase_tank_flc_keeps_the_unstable_zero():
    # FLC cancels the zero dynamics: its closed loop has the plant's transmission zeros as
    # eigenvalues, the unstable one (~0.0128) among them
    res = _checked("quadruple_tank_nonminphase.toml")
    st = next(s for s in res.stability if s.controller == "flc")
    zeros = _rosenbrock_zeros(res.plant, st.equilibrium)
    unstable_zero = zeros[zeros.real > 0]
    assert unstable_zero.shape == (1,)
    positive = st.eigenvalues[st.eigenvalues.real > 0]
    assert positive.shape == (1,) and st.stable is False
    assert_allclose(positive, unstable_zero, rtol=1e-6)
    # the other zero is also an eigenvalue; the remaining two are the error polynomials' roots
    assert_allclose(_match(zeros, st.eigenvalues), zeros, rtol=1e-6)
    level, text = stability_verdict(res.stability)
    assert level == "unstable" and "flc is unstable in continuous time and as sampled" in text


@pytest.mark.parametrize("name", ["quadruple_tank_minphase.toml", "two_link_arm.toml"])
def test_shipped_mimo_loops_stable_and_their_runs_settle(name):
    res = _checked(name)
    for st in res.stability:
        assert st.stable is True and st.sampled.stable is True and st.note == ""
    assert stability_verdict(res.stability)[0] == "ok"
    if name.startswith("quadruple"):
        # minimum phase: FLC's loop has the zeros as eigenvalues, all in the left half-plane
        st = next(s for s in res.stability if s.controller == "flc")
        zeros = _rosenbrock_zeros(res.plant, st.equilibrium)
        assert np.all(zeros.real < 0)
        assert_allclose(_match(zeros, st.eigenvalues), zeros, rtol=1e-6)


def test_mimo_simulate_json_and_table_carry_the_stability(tmp_path):
    path = tmp_path / "linear_mimo.toml"
    path.write_text(_linear_mimo_text().replace("t_final = 2.0", "t_final = 0.5"))
    runner = CliRunner()
    out = runner.invoke(app, ["simulate", str(path), "--json"])
    assert out.exit_code == 0, out.output
    doc = json.loads(out.stdout)
    for item in doc["results"]:
        st = item["stability"]
        assert st["stable"] is True and len(st["eigenvalues"]) == 3
        assert st["sampled"]["stable"] is True and len(st["sampled"]["eigenvalues"]) == 3
        assert st["sampled"]["spectral_radius"] < 1
    table = runner.invoke(app, ["simulate", str(path)])
    assert table.exit_code == 0 and "eigenvalues at reference" in table.output and "(stable)" in table.output
    check = runner.invoke(app, ["check", str(path), "--json"])
    doc = json.loads(check.stdout)
    assert doc["verdict"] == "the laws can be designed" and all(s["sampled"]["stable"] for s in doc["stability"])


def test_mimo_check_table_shows_the_unstable_loop():
    from rich.console import Console

    from dtnmpc_cli.output.console import check_renderables
    console = Console(width=200, record=True)
    for part in check_renderables(_checked("quadruple_tank_nonminphase.toml")):
        console.print(part)
    text = console.export_text()
    assert "UNSTABLE" in text and "(unstable)" in text and "0.0128" in text and "sampled |z| (flc)" in text


def test_planar_vtol_singular_decoupling_is_never_stable():
    # eps = 0: A(x) singular at every state; no law, no stability claimed, verdict FAILED
    res = _checked("planar_vtol.toml")
    assert res.failure is not None and "singular at every state" in res.failure
    assert res.stability == () and res.laws == {}
    doc = json.loads(CliRunner().invoke(app, ["check", "planar_vtol", "--json"]).stdout)
    assert doc["stability"] == [] and doc["status"] == "failed" and "OK" not in doc["verdict"]


# x' = -x + g(x) u with A(x) = g(x) (h = x): det A = x1 (zero at the reference x1 = 0) or
# 1/x1 (a pole there); A(x0) = I is regular, so the laws are designed
MIMO_ON_SET = '''
name = "mimo-on-set"
[model]
states = ["x1", "x2"]
inputs = ["u1", "u2"]
f = ["-x1", "-x2"]
g = [["{g11}", "0"], ["0", "1"]]
h = ["x1", "x2"]
[simulation]
dt = 0.01
t_final = 2.0
x0 = [1.0, 1.0]
reference = [0.0, 0.5]
[controllers.dtnmpc]
Ty = 0.5
lambda = 0.01
kh = 10
Rbar = 0.1
[controllers.flc]
gains = [[4.0], [4.0]]
'''


@pytest.mark.parametrize("g11, why", [("x1", "= 0"), ("1/x1", "is not finite")])
def test_mimo_reference_equilibrium_on_the_singular_set_is_not_computed(g11, why, tmp_path):
    path = tmp_path / "on_set.toml"
    path.write_text(MIMO_ON_SET.format(g11=g11))
    note = ("not computed: the reference equilibrium lies on the singular set "
            f"(det A(x) {why} there, A the decoupling matrix)")
    res = check_plant(path)
    assert len(res.stability) == 2
    for st in res.stability:
        assert_allclose(st.equilibrium, [0.0, 0.5], atol=1e-9)
        assert st.on_singular_set and st.stable is None and st.eigenvalues is None and st.note == note
        assert st.sampled.stable is None and st.sampled.eigenvalues is None and st.sampled.note == note
    assert "cannot hold the reference" in res.failure and "det A(x)" in res.failure
    level, text = stability_verdict(res.stability)
    assert level == "singular" and "det A(x) = 0 there" in text
    out = CliRunner().invoke(app, ["check", str(path), "--json"])
    assert out.exit_code == 1
    doc = json.loads(out.stdout)
    assert doc["status"] == "failed" and all(s["stable"] is None for s in doc["stability"])


POINT_MASS_DRAG = '''
name = "pointmass-2d-drag"
[parameters]
m = 2.0
cd = 0.3
[model]
states = ["px", "py", "vx", "vy"]
inputs = ["Fx", "Fy"]
f = ["vx", "vy", "-cd*vx*sqrt(vx**2 + vy**2)/m", "-cd*vy*sqrt(vx**2 + vy**2)/m"]
g = [["0", "0"], ["0", "0"], ["1/m", "0"], ["0", "1/m"]]
h = ["px", "py"]
[simulation]
dt = 0.01
t_final = 10.0
x0 = [0.0, 0.0, 0.0, 0.0]
reference = [2.0, -1.0]
[controllers.dtnmpc]
Ty = [0.6, 0.8]
lambda = 1e-4
kh = 10
Rbar = [1.0, 1.0]
[controllers.flc]
gains = [[6.0, 5.0], [2.0, 3.0]]
'''


def test_sampled_loop_through_a_removable_zero_over_zero_in_the_jacobian():
    # d(vx sqrt(vx^2 + vy^2))/dvx = sqrt(.) + vx^2 / sqrt(.) is 0/0 at rest although the drag is
    # smooth there (its derivative is 0): the sampled map was "not computed: float division by
    # zero" and the verdict still said OK. At rest the plant is two double integrators: under FLC
    # u = m v, v_i = -k_i0 (p_i - r_i) - k_i1 v_i, the map is (I - dt A)^-1 (I - dt B K), by hand.
    from conftest import plant_from_text
    plant, plant_settings = plant_from_text(POINT_MASS_DRAG)
    law = design_flc(analyse(plant, plant_settings))
    st = local_stability(plant, law)
    dt = 0.01
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    Bv = np.zeros((4, 2))
    Bv[2, 0] = Bv[3, 1] = 1.0
    K = np.array([[6.0, 0.0, 5.0, 0.0], [0.0, 2.0, 0.0, 3.0]])
    phi = np.linalg.solve(np.eye(4) - dt * A, np.eye(4) - dt * Bv @ K)
    assert st.sampled.stable is True
    assert_allclose(st.sampled.spectral_radius, max(abs(np.linalg.eigvals(phi))), rtol=1e-7)


def test_a_sampled_loop_not_computed_is_no_ok():
    from dtnmpc_cli.stability import LocalStability, SampledStability
    st = LocalStability("flc", np.zeros(2), np.array([-1.0, -2.0]), True, "",
                        SampledStability(None, None, "not computed: float division by zero", 0.01, "backward-euler"))
    level, text = stability_verdict([st])
    assert level == "not_computed" and "flc as sampled (float division by zero)" in text


ARM_KINEMATIC = '''
name = "arm-kinematic"
[parameters]
l1 = 1.0
l2 = 1.0
c = 0.5
[model]
states = ["q1", "q2"]
inputs = ["w1", "w2"]
outputs = ["ex", "ey"]
f = ["-c*q1", "-c*q2"]
g = [["1", "0"], ["0", "1"]]
h = ["l1*cos(q1) + l2*cos(q1 + q2)", "l1*sin(q1) + l2*sin(q1 + q2)"]
[simulation]
dt = 0.01
t_final = 6.0
x0 = [0.0, 1.5]
reference = REF
[controllers.dtnmpc]
Ty = 0.3
lambda = 1e-4
kh = 10
Rbar = 1.0
[controllers.flc]
bessel_settling_time = 1.0
'''


@pytest.mark.parametrize("reference, on_set", [("[2.0, 0.0]", True), ("[0.0, 0.0]", True), ("[1.2, 0.9]", False)])
def test_reference_on_the_singular_set_is_found_although_solved_only_to_the_square_root(reference, on_set):
    # det A = l1 l2 sin(q2): the arm stretched straight (|w| = l1 + l2 = 2) or folded (w = 0) has
    # q2 = 0 or pi. There the equilibrium equations lose rank, the solve stops at q2 ~ 3e-8
    # (the square root of the residual), and |det A| = 3e-8 passed the relative test 1e-8 |det A(x0)|:
    # FLC was "unstable in continuous time", DT-NMPC "stable".
    from conftest import plant_from_text
    plant, plant_settings = plant_from_text(ARM_KINEMATIC.replace("REF", reference))
    a = analyse(plant, plant_settings)
    for law in (design_dtnmpc(a), design_flc(a)):
        st = local_stability(plant, law)
        assert st.on_singular_set is on_set, (reference, law.name, st.note)
        if not on_set:
            assert st.stable is True and st.sampled.stable is True


def _chain_text(n: int) -> str:
    states = [f"x{i}" for i in range(1, n + 1)]
    q = lambda items: "[" + ", ".join(f'"{s}"' for s in items) + "]"  # noqa: E731
    return (f'name = "chain{n}"\n[model]\nstates = {q(states)}\ninput = "u"\n'
            f'f = {q(states[1:] + ["0"])}\ng = {q(["0"] * (n - 1) + ["1"])}\nh = "x1"\n'
            f'[simulation]\ndt = 0.01\nt_final = 10.0\nx0 = {[0.0] * n}\nreference = 1.0\n'
            '[controllers.flc]\nbessel_settling_time = 1.0\n')


@pytest.mark.parametrize("n", [3, 10])
def test_eigenvalues_of_an_ill_conditioned_loop_are_exact_or_not_vouched_for(tmp_path, n):
    """A chain of n integrators under FLC with Bessel poles: the closed loop's eigenvalues are the
    designed poles exactly. Its companion Jacobian is ill-conditioned for n = 10, and the finite
    differences printed -15.64+-12.11j where the poles are -4.68+-12.39j ...: then the verdict is
    not decided (and says why) instead of 'stable' on wrong numbers."""
    res = check_plant(_plant(tmp_path, _chain_text(n)))
    (st,) = [s for s in res.stability if s.controller == "flc"]
    poles = np.array([complex(*z) for z in res.laws["flc"].design.as_dict()["poles"]])
    err = max(min(abs(e - p) for p in poles) for e in st.eigenvalues)
    if err <= 1e-3 * float(np.max(np.abs(poles))):
        assert st.stable is True  # accurate: vouched for
    else:
        assert st.stable is None and "known only to about" in st.note
        assert st.sampled.stable is None and "known only to about" in st.sampled.note
    if n == 3:
        assert err <= 1e-6 and st.stable is True and st.sampled.stable is True
