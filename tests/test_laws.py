"""Control laws against the paper's printed matrices and gains, and scipy's pole placement."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import LINEAR_MIMO_MODEL, PLANTS_DIR
from numpy.testing import assert_allclose
from scipy import signal

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.controllers import design_dtnmpc, design_flc
from dtnmpc_cli.controllers.dtnmpc import prediction_weights, weighting_matrix
from dtnmpc_cli.controllers.flc import BESSEL_POLES_1S, bessel_poles, derived_bessel_poles_1s, gains_from_poles
from dtnmpc_cli.pipeline import load_plant


@pytest.fixture(scope="module")
def pendulum():
    return analyse(*load_plant(PLANTS_DIR / "pendulum.toml"))


@pytest.fixture(scope="module")
def flexible():
    return analyse(*load_plant(PLANTS_DIR / "flexible_joint.toml"))


def test_printed_t_hat_flexible_joint():
    # paper sec. 4.1, printed to 4 decimals
    printed = np.array([[0.33, 0.2904, 0.1278, 0.0375], [0.2904, 0.2556, 0.1124, 0.0330],
                        [0.1278, 0.1124, 0.0495, 0.0145], [0.0375, 0.0330, 0.0145, 0.0043]])
    assert_allclose(weighting_matrix(0.88, 3, 33, 0.01), printed, atol=5e-5)


def test_printed_t_hat_pendulum():
    printed = np.array([[0.14, 0.0840, 0.0252], [0.0840, 0.0504, 0.0151], [0.0252, 0.0151, 0.0045]])
    assert_allclose(weighting_matrix(0.6, 2, 14, 0.01), printed, atol=5e-5)


def test_prediction_weights():
    assert_allclose(prediction_weights(0.6, 2), [1.0, 0.6, 0.18], rtol=1e-15)


def test_printed_h_vectors(pendulum, flexible):
    # H = [0, ..., 0, L_g L_f^(rho-1) h]: printed [0, 0, 10] and [0, 0, 0, 2]
    assert_allclose(design_dtnmpc(pendulum).design.H_at_x0, [0, 0, 10.0119], atol=1e-4)
    assert_allclose(design_dtnmpc(flexible).design.H_at_x0, [0, 0, 0, 2.0], atol=1e-12)


def test_pendulum_dtnmpc_first_input(pendulum):
    # docs/paper-analysis.md sec. 2: u(0) = -1.642 (Table 4 quotes 1.6 N m)
    u, _, _ = design_dtnmpc(pendulum).evaluate(0.0, [np.pi, 0.0])
    assert u == pytest.approx(-1.642, abs=5e-4)


def test_dtnmpc_scalar_law_equals_matrix_form_of_eq_20(pendulum):
    # u = -(H^T T H + lambda R)^-1 H^T T M, computed with numpy matrices at an arbitrary state
    law = design_dtnmpc(pendulum)
    x = np.array([0.7, -0.4])
    a, b, c = 9.81 / 0.98, 0.099 / (0.104 * 0.98 ** 2), 1 / (0.104 * 0.98 ** 2)
    M = np.array([x[0], x[1], -a * np.sin(x[0]) - b * x[1]])
    H = np.array([0.0, 0.0, c])
    T = weighting_matrix(0.6, 2, 14, 0.01)
    u_ref = -(H @ T @ M) / (H @ T @ H + 0.02 * 14 * 0.1)
    assert law.evaluate(0.0, x)[0] == pytest.approx(u_ref, rel=1e-12)


def test_flexible_joint_flc_first_input(flexible):
    # 236.5 V = k0 * pi / (f c) (Table 2 quotes 236 V)
    u, v, _ = design_flc(flexible).evaluate(0.0, [0.0, 0.0, 0.0])
    assert u == pytest.approx(236.5, abs=0.05)


def test_flexible_joint_dtnmpc_first_input(flexible):
    # docs/paper-analysis.md sec. 6: 4.83 V, far from the 75 V of Table 2
    u, _, _ = design_dtnmpc(flexible).evaluate(0.0, [0.0, 0.0, 0.0])
    assert u == pytest.approx(4.83, abs=0.01)


def test_bessel_gains_of_the_paper(flexible):
    gains = design_flc(flexible).design.gains
    assert_allclose(gains, [150.569, 69.799, 12.943], atol=2e-3)


@pytest.mark.parametrize("poles", [[-1.0, -2.0], [-4 + 4.59j, -4 - 4.59j], [-5.009, -3.967 + 3.784j, -3.967 - 3.784j],
                                   [-1.0, -2.0, -3.0, -4.0]])
def test_ackermann_matches_scipy_place_poles(poles):
    n = len(poles)
    A = np.diag(np.ones(n - 1), 1)
    B = np.zeros((n, 1))
    B[-1, 0] = 1.0
    K = signal.place_poles(A, B, np.array(poles)).gain_matrix[0]
    assert_allclose(gains_from_poles(poles), K, rtol=1e-9)


def test_paper_pendulum_poles_need_other_gains():
    # notes sec. 2: the printed poles -4 +- 4.59j need [37.07, 8], not [3, 0.7]
    assert_allclose(gains_from_poles([-4 + 4.59j, -4 - 4.59j]), [37.0681, 8.0], atol=1e-4)


@pytest.mark.parametrize("order", [2, 3, 4, 5, 6])
def test_derived_bessel_poles_match_table(order):
    table = np.sort_complex(np.array(BESSEL_POLES_1S[order]))
    derived = np.sort_complex(derived_bessel_poles_1s(order))
    # n = 6: the table's pair -6.3613 +- 4.4018j is 1.2 % off the Bessel shape (the other
    # pairs agree to 0.15 %), so it is checked more loosely; orders 2-5 agree to 0.6 %.
    assert_allclose(np.abs(derived), np.abs(table), rtol=1.5e-2 if order == 6 else 6e-3)


def test_bessel_poles_scale_with_settling_time():
    assert_allclose(bessel_poles(3, 2.0), np.array(BESSEL_POLES_1S[3]) / 2.0)
    p8 = bessel_poles(8, 1.0)
    assert p8.shape == (8,) and np.all(p8.real < 0)


def test_non_conjugate_poles_are_refused():
    from dtnmpc_cli.errors import AnalysisError
    with pytest.raises(AnalysisError):
        gains_from_poles([-1 + 1j, -2.0])


def test_discrete_lie_never_divides_by_zero_when_states_have_not_moved(write_plant):
    # nonlinear terms in several states make cse hoist the backward-difference division
    text = '''
name = "nl4"
[model]
states = ["x1", "x2", "x3", "x4"]
input = "u"
f = ["x2 + 0.1*sin(x1)", "x3 + 0.1*sin(x2)", "x4 + 0.1*sin(x3)", "-sin(x1)"]
g = ["0", "0", "0", "1"]
h = "x1"
[simulation]
dt = 0.01
t_final = 1.0
x0 = [0.5, 0.0, 0.0, 0.0]
[controllers.dtnmpc]
Ty = 0.5
lambda = 0.01
kh = 10
Rbar = 0.1
lie = "discrete"
'''
    from dtnmpc_cli.pipeline import load_plant
    a = analyse(*load_plant(write_plant(text)))
    law = design_dtnmpc(a)
    x = [0.5, 0.1, -0.2, 0.3]
    u_same = law.evaluate(0.0, x, x)[0]
    assert np.isfinite(u_same)
    # the previous state equal to the current one: the exact partials are used
    xp = [0.5 + 1e-12, 0.1, -0.2, 0.3]
    assert law.evaluate(0.0, x, xp)[0] == pytest.approx(u_same, rel=1e-9)
    fn = law.function("numpy")
    with np.errstate(all="raise"):  # no division by zero even in the branch not taken
        out = fn(0.0, *[np.array([v]) for v in x], *[np.array([v]) for v in x], 0.0)
    assert np.isfinite(out[0]).all()


def test_quasi_static_steady_state_input_matches_closed_form(write_plant):
    # pendulum equilibrium at theta = w: -a sin(w) + c u = 0, so u_d(t) = (a / c) sin(w(t))
    from dtnmpc_cli.pipeline import load_plant
    text = (PLANTS_DIR / "pendulum.toml").read_text().replace(
        "reference = 0.0", 'reference = "1.0 + 0.3*sin(t)"')
    p, ps = load_plant(write_plant(text))
    law = design_dtnmpc(analyse(p, ps))
    assert law.quasi_static
    t = np.linspace(0.0, 5.0, 51)
    a, c = 9.81 / 0.98, 1 / (0.104 * 0.98 ** 2)
    assert_allclose(law.steady_state_inputs(t), a / c * np.sin(1.0 + 0.3 * np.sin(t)), rtol=1e-9)


def test_quasi_static_input_removes_the_tracking_offset(write_plant):
    from dtnmpc_cli.pipeline import load_plant
    from dtnmpc_cli.simulate import simulate
    base = (PLANTS_DIR / "pendulum.toml").read_text().replace(
        "reference = 0.0", 'reference = "1.0 + 0.3*sin(t)"').replace('x0 = ["pi", 0.0]', "x0 = [1.0, 0.0]")
    errors = {}
    for offset_free in ("true", "false"):
        p, ps = load_plant(write_plant(base.replace('lie = "discrete"', f'lie = "discrete"\noffset_free = {offset_free}'),
                                   f"p_{offset_free}.toml"))
        tr = simulate(p, design_dtnmpc(analyse(p, ps)))
        errors[offset_free] = np.abs((tr.y - tr.r)[tr.t > 5]).mean()
    assert errors["true"] < 0.1 * errors["false"]


# --- design data is typed and finite ----------------------------------------------------------

def test_quasi_static_u_d_is_a_number_with_a_flag(write_plant):
    from dtnmpc_cli.pipeline import load_plant
    text = (PLANTS_DIR / "pendulum.toml").read_text().replace("reference = 0.0", 'reference = "0.5*sin(t) + 1"')
    law = design_dtnmpc(analyse(*load_plant(write_plant(text))))
    assert law.design.u_d_quasi_static is True
    a, c = 9.81 / 0.98, 1 / (0.104 * 0.98 ** 2)
    assert law.design.u_d == pytest.approx(a / c * np.sin(1.0), rel=1e-9)  # u_d(0)
    const = design_dtnmpc(analyse(*load_plant(PLANTS_DIR / "pendulum.toml")))
    assert const.design.u_d_quasi_static is False and isinstance(const.design.u_d, float)


_TWO_STATE_FLC = '''
name = "design-overflow"
[model]
states = ["x", "v"]
input = "u"
f = ["v", "-x"]
g = ["0", "1"]
h = "x"
[simulation]
dt = 0.01
t_final = 2.0
x0 = [1.0, 0.0]
[controllers.flc]
DESIGN
'''


@pytest.mark.parametrize("design, key", [("bessel_settling_time = 1e-200", "bessel_settling_time"),
                                         ("bessel_settling_time = 1e-160", "bessel_settling_time"),
                                         ("poles = [-1e200, -1e200]", "poles"),
                                         ('poles = ["-1e160+1e160j", "-1e160-1e160j"]', "poles")])
def test_non_finite_flc_design_is_refused_naming_the_key(write_plant, design, key):
    from dtnmpc_cli.errors import SpecError
    from dtnmpc_cli.pipeline import load_plant
    a = analyse(*load_plant(write_plant(_TWO_STATE_FLC.replace("DESIGN", design))))
    with pytest.raises(SpecError) as err:
        design_flc(a)
    assert err.value.key == f"controllers.flc.{key}"
    assert "not finite" in err.value.message


# ---------------------------------------------------------------- square MIMO laws

MIMO_LINEAR = LINEAR_MIMO_MODEL + """[simulation]
dt = 0.01
t_final = 2.0
x0 = [0.1, 0.0, 0.2]
reference = [0.5, "0.3*sin(t)"]
[controllers.dtnmpc]
Ty = [0.4, 0.2]
lambda = 1e-12
kh = 10
Rbar = [1.0, 2.0]
lie = "exact"
[controllers.flc]
gains = [["6.25", "5.0"], ["10.0"]]
"""


def _mimo_analysis(text=MIMO_LINEAR):
    from dtnmpc_cli.loader import spec_from_text
    from dtnmpc_cli.setup import plant_from_spec
    return analyse(*plant_from_spec(spec_from_text(text, "mimo.toml"), "mimo.toml"))


def test_mimo_decoupling_matrix_and_flc_law_against_hand_derivation():
    """y1 = x1 (rho 2: y1'' = -x1 - 0.5 x2 + 0.2 x3 + u1 + 0.3 u2), y2 = x3 (rho 1: y2' = -2 x3 + 0.5 u1 + u2)."""
    a = _mimo_analysis()
    assert a.relative_degrees == (2, 1)
    law = design_flc(a)
    rng = np.random.default_rng(4)
    A = np.array([[1.0, 0.3], [0.5, 1.0]])
    for t in (0.0, 0.7):
        x = rng.normal(size=3)
        w1, w1d, w1dd = 0.5, 0.0, 0.0
        w2, w2d = 0.3 * np.sin(t), 0.3 * np.cos(t)
        v1 = w1dd - 6.25 * (x[0] - w1) - 5.0 * (x[1] - w1d)
        v2 = w2d - 10.0 * (x[2] - w2)
        b = np.array([-x[0] - 0.5 * x[1] + 0.2 * x[2], -2 * x[2]])
        u, v, det = law.evaluate(t, x)
        assert_allclose(v, [v1, v2], rtol=1e-12, atol=1e-12)
        assert_allclose(u, np.linalg.solve(A, np.array([v1, v2]) - b), rtol=1e-10, atol=1e-12)
        assert det == pytest.approx(np.linalg.det(A), rel=1e-12)


def test_mimo_dtnmpc_at_lambda_zero_is_the_decoupled_law_of_truncated_exponentials():
    """As lambda -> 0, law (20) enforces sum_k tau_i^k/k! e_i^(k) = 0 for each output: the FLC
    whose gains are k_ik = (tau_i^k/k!) / (tau_i^rho_i/rho_i!)."""
    a = _mimo_analysis()
    mpc = design_dtnmpc(a, u_d=np.zeros(2))
    tau1, tau2 = 0.4, 0.2
    gains = [[str(1 / (tau1 ** 2 / 2)), str(tau1 / (tau1 ** 2 / 2))], [str(1 / tau2)]]
    flc = design_flc(a, a.settings.controllers.flc.model_copy(update={"gains": gains}))
    rng = np.random.default_rng(5)
    for t in (0.0, 1.3):
        x = rng.normal(size=3)
        assert_allclose(mpc.evaluate(t, x)[0], flc.evaluate(t, x)[0], rtol=1e-6, atol=1e-9)


def test_mimo_per_output_list_of_the_wrong_length_names_its_key():
    from dtnmpc_cli.errors import SpecError
    bad = MIMO_LINEAR.replace("Ty = [0.4, 0.2]", "Ty = [0.4, 0.2, 0.1]")
    with pytest.raises(SpecError) as err:
        design_dtnmpc(_mimo_analysis(bad))
    assert "controllers.dtnmpc.Ty" in str(err.value)


MIMO_THREE = """
name = "three-inputs"
[model]
states = ["x1", "x2", "x3", "x4"]
inputs = ["u1", "u2", "u3"]
f = ["x4", "-x2 + 0.1*x1*x1", "-x3", "-x1"]
g = [["0", "0", "0"], ["0.5", "1", "0"], ["0", "0.2", "1"], ["1", "0.3", "0"]]
h = ["x1", "x2", "x3"]
[simulation]
dt = 0.01
t_final = 1.0
x0 = [0.1, 0.0, 0.2, 0.0]
reference = [0.5, "0.3*sin(t)", 0.1]
[controllers.dtnmpc]
Ty = [0.4, 0.2, 0.3]
lambda = 0.05
kh = 10
Rbar = [1.0, 2.0, 0.5]
[controllers.flc]
bessel_settling_time = [1.0, 0.5, 2.0]
"""


@pytest.mark.parametrize("text", [MIMO_LINEAR, MIMO_LINEAR.replace('lie = "exact"', 'weighting = "integral"'),
                                  MIMO_THREE], ids=["m2", "m2-integral", "m3"])
def test_parametric_mimo_laws_with_the_file_tuning_equal_the_fixed_laws(text):
    """The tuning search's parametric laws (tuning as arguments, d and lambda R read by the
    assembly at evaluation) give the fixed laws' u at random states: floats and lanes."""
    a = _mimo_analysis(text)
    m = a.plant.m
    for design in (design_dtnmpc, design_flc):
        fixed, par = design(a), design(a, parametric=True)
        assert not fixed.tuning_names and len(par.tuning_names) == len(par.tuning_values) > 0
        rng = np.random.default_rng(6)
        n = a.plant.n
        for _ in range(4):
            t, x = rng.uniform(0, 2), rng.normal(size=n)
            xp = x + 0.01 * rng.normal(size=n)
            assert_allclose(par.evaluate(t, x, xp)[0], fixed.evaluate(t, x, xp)[0], rtol=1e-12)
        N = 9
        X, XP = rng.normal(size=(n, N)), rng.normal(size=(n, N))
        ud = [np.full(N, u) for u in np.broadcast_to(np.asarray(fixed.u_d, dtype=float), (m,))]
        ref = np.array(fixed.function("numpy")(0.4, *X, *XP, *ud)[:m])
        lanes = par.with_tuning_values([np.full(N, v) for v in par.tuning_values])
        assert_allclose(np.array(lanes.function("numpy")(0.4, *X, *XP, *ud)[:m]), ref, rtol=1e-12)
        # per-lane values differ: lane j with doubled values equals the law of those values in floats
        vals = [np.where(np.arange(N) % 2 == 0, v, 2 * v) for v in par.tuning_values]
        got = np.array(par.with_tuning_values(vals).function("numpy")(0.4, *X, *XP, *ud)[:m])
        for j in (0, 1):
            one = par.with_tuning_values([float(v[j]) for v in vals]).function("math")
            assert_allclose(got[:, j], one(0.4, *X[:, j], *XP[:, j], *[u[j] for u in ud])[:m], rtol=1e-12)


DECOUPLED = """
name = "decoupled"
[model]
states = ["x1", "x2", "x3"]
inputs = ["u1", "u2"]
f = ["x2", "-sin(x1) - 0.2*x2", "-x3**3"]
g = [["0", "0"], ["1 + 0.5*cos(x1)", "0"], ["0", "2 + x3**2"]]
h = ["x1", "x3"]
[simulation]
dt = 0.01
t_final = 1.0
x0 = [0.3, 0.0, 0.2]
reference = [0.5, "0.3*sin(t)"]
[controllers.dtnmpc]
Ty = [0.4, 0.2]
lambda = 0.05
kh = 10
Rbar = [1.0, 2.0]
[controllers.flc]
gains = [["6.25", "5.0"], ["10.0"]]
"""

#: The same two channels as plants of one input each.
DECOUPLED_ONE = ["""
name = "channel-1"
[model]
states = ["x1", "x2"]
input = "u1"
f = ["x2", "-sin(x1) - 0.2*x2"]
g = ["0", "1 + 0.5*cos(x1)"]
h = "x1"
[simulation]
dt = 0.01
t_final = 1.0
x0 = [0.3, 0.0]
reference = 0.5
[controllers.dtnmpc]
Ty = 0.4
lambda = 0.05
kh = 10
Rbar = 1.0
[controllers.flc]
gains = ["6.25", "5.0"]
""", """
name = "channel-2"
[model]
states = ["x3"]
input = "u2"
f = ["-x3**3"]
g = ["2 + x3**2"]
h = "x3"
[simulation]
dt = 0.01
t_final = 1.0
x0 = [0.2]
reference = "0.3*sin(t)"
[controllers.dtnmpc]
Ty = 0.2
lambda = 0.05
kh = 10
Rbar = 2.0
[controllers.flc]
gains = ["10.0"]
"""]


@pytest.mark.parametrize("weighting", ["paper", "integral"])
@pytest.mark.parametrize("lie", ["discrete", "exact"])
def test_law_of_several_inputs_on_a_decoupled_plant_is_the_stacked_one_input_laws(weighting, lie):
    """As scipy.signal checks a MIMO system against its SISO channels: on a plant whose channels
    do not interact (A(x) diagonal, T_hat and R block diagonal), law (20) and law (5) of two
    inputs give, input for input, the one-input laws of each channel (floats and lanes)."""
    def tuned(text):
        return text.replace('kh = 10', f'kh = 10\nweighting = "{weighting}"\nlie = "{lie}"')
    mimo = _mimo_analysis(tuned(DECOUPLED))
    channels = [_mimo_analysis(tuned(text)) for text in DECOUPLED_ONE]
    u_d = [0.4, -0.1]
    rng = np.random.default_rng(12)
    for design in (design_dtnmpc, design_flc):
        kw = {"u_d": np.array(u_d)} if design is design_dtnmpc else {}
        law = design(mimo, **kw)
        ones = [design(a, **({"u_d": u} if design is design_dtnmpc else {})) for a, u in zip(channels, u_d)]
        for _ in range(6):
            t = rng.uniform(0.0, 2.0)
            x = rng.normal(size=3)
            xp = x + 0.01 * rng.normal(size=3)
            u, v, _ = law.evaluate(t, x, xp)
            parts = [ones[0].evaluate(t, x[:2], xp[:2]), ones[1].evaluate(t, x[2:], xp[2:])]
            assert_allclose(u, [p[0] for p in parts], rtol=1e-12, atol=1e-14)
            if design is design_flc:
                assert_allclose(v, [p[1] for p in parts], rtol=1e-12, atol=1e-14)
        X, XP = rng.normal(size=(3, 5)), rng.normal(size=(3, 5))
        lanes = law.function("numpy")(0.3, *X, *XP, *[np.full(5, u) for u in u_d])
        for j, (one, rows) in enumerate(zip(ones, ([0, 1], [2]))):
            ref = one.function("numpy")(0.3, *X[rows], *XP[rows], np.full(5, u_d[j]))
            assert_allclose(lanes[j], ref[0], rtol=1e-12, atol=1e-14)
