"""DT-NMPC weightings: closed forms of T_hat and of the lambda = 0 error dynamics, checked in closed loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import signal

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.controllers import design_dtnmpc
from dtnmpc_cli.controllers.weighting import (
    derivative_damping,
    describe_error_polynomial,
    error_damping,
    error_polynomial,
    gram_matrix,
    prediction_row,
    row_derivative,
    weighting_matrix,
)
from dtnmpc_cli.errors import SpecError
from dtnmpc_cli.loader import spec_from_text
from dtnmpc_cli.metrics import compute_metrics
from dtnmpc_cli.pipeline import check_plant
from dtnmpc_cli.setup import plant_from_spec
from dtnmpc_cli.simulate import simulate

DOUBLE_INTEGRATOR = '''
name = "double-integrator"
[model]
states = ["x1", "x2"]
input = "u"
f = ["x2", "0"]
g = ["0", "1"]
h = "x1"
[simulation]
dt = {dt}
t_final = 8.0
x0 = [0.0, 0.0]
reference = 1.0
[controllers.dtnmpc]
Ty = {tau}
lambda = 0.0
kh = {kh}
Rbar = 0.1
lie = "exact"
{extra}
'''


def test_gram_matrix_entries_are_the_integrals():
    # integral over [0, h] of s^i/i! s^j/j! ds, by quadrature
    h, rho = 0.7, 3
    s = np.linspace(0.0, h, 20001)
    T = np.array([s ** i / math.factorial(i) for i in range(rho + 1)])
    quad = np.array([[np.trapezoid(T[i] * T[j], s) for j in range(rho + 1)] for i in range(rho + 1)])
    assert_allclose(gram_matrix(h, rho), quad, rtol=1e-7)
    assert gram_matrix(h, 2)[2, 2] == pytest.approx(h ** 5 / 20, rel=1e-15)


def test_paper_matrix_is_rank_one_and_its_polynomial_the_truncated_exponential():
    tau, rho = 0.9, 3
    T = weighting_matrix("paper", tau, rho, 33, 0.01)
    assert np.linalg.matrix_rank(T) == 1
    c = error_polynomial(T)
    assert_allclose(c / c[-1], [6 / tau ** 3, 6 / tau ** 2, 3 / tau, 1.0], rtol=1e-14)


@pytest.mark.parametrize("tau", [0.05, 0.3, 1.0, 7.0])
def test_paper_damping_is_0707_whatever_tau(tau):
    zeta, wn = error_damping(error_polynomial(weighting_matrix("paper", tau, 2, 14, 0.01)))
    assert zeta == pytest.approx(1 / math.sqrt(2), rel=1e-14)
    assert wn == pytest.approx(math.sqrt(2) / tau, rel=1e-14)


def test_integral_damping_closed_form():
    # c = [h^3/6, h^4/8, h^5/20]: zeta = sqrt(120)/16, whatever h
    for h in (0.1, 0.5, 2.0):
        c = error_polynomial(weighting_matrix("integral", 0.3, 2, int(round(h / 0.01)), 0.01))
        assert_allclose(c, [h ** 3 / 6, h ** 4 / 8, h ** 5 / 20], rtol=1e-12)
        assert error_damping(c)[0] == pytest.approx(math.sqrt(120) / 16, rel=1e-12)


def test_any_positive_combination_of_prediction_points_keeps_damping_at_most_0707():
    rng = np.random.default_rng(3)
    for _ in range(200):
        k = rng.integers(1, 6)
        taus, w = rng.uniform(0.01, 3.0, k), rng.uniform(0.0, 1.0, k)
        T = sum(wj * np.outer(prediction_row(tj, 2), prediction_row(tj, 2)) for wj, tj in zip(w, taus))
        c = error_polynomial(T)
        assert c[1] ** 2 <= 2 * c[0] * c[2] * (1 + 1e-12)  # Cauchy-Schwarz
        assert error_damping(c)[0] <= 1 / math.sqrt(2) + 1e-12


@pytest.mark.parametrize("alpha, zeta", [(0.0, 0.70711), (1.0, 0.94868), (2.0, 1.17851)])
def test_derivative_weighting_polynomial_and_damping(alpha, zeta):
    tau = 0.8
    q = alpha * tau ** 2
    T = weighting_matrix("derivative", tau, 2, 10, 0.01, [q, 0.0])
    c = error_polynomial(T)
    # e'' (tau^2/4 + q) + e' (tau/2 + q/tau) + e/2, times k_h dt tau^2
    expected = 10 * 0.01 * tau ** 2 * np.array([0.5, tau / 2 + q / tau, tau ** 2 / 4 + q])
    assert_allclose(c, expected, rtol=1e-14)
    assert error_damping(c)[0] == pytest.approx(zeta, abs=5e-6)
    assert derivative_damping(alpha) == pytest.approx(zeta, abs=5e-6)
    assert derivative_damping(alpha) == pytest.approx(
        math.sqrt((0.25 + alpha + alpha ** 2) / (0.5 + 2 * alpha)), rel=1e-14)


def test_row_derivative():
    assert_allclose(row_derivative(0.5, 3, 1), [0, 1, 0.5, 0.125], rtol=1e-15)
    assert_allclose(row_derivative(0.5, 3, 3), [0, 0, 0, 1], rtol=1e-15)


def _double_integrator(tau, extra="", dt=0.001, kh=10):
    text = DOUBLE_INTEGRATOR.format(tau=tau, extra=extra, dt=dt, kh=kh)
    return plant_from_spec(spec_from_text(text, "di.toml"), "di.toml")


@pytest.mark.parametrize("extra, kh, zeta_expected", [
    ("", 10, 1 / math.sqrt(2)),
    ('weighting = "integral"', 1000, math.sqrt(120) / 16),  # horizon h = 1 s
    ('weighting = "derivative"\nderivative_weights = [0.36, 0.0]', 10, derivative_damping(1.0)),
])
def test_closed_loop_follows_the_lambda0_polynomial(extra, kh, zeta_expected):
    """Double integrator, lambda = 0, exact Lie derivatives: y follows c_0 / (c_2 s^2 + c_1 s + c_0)."""
    plant, plant_settings = _double_integrator(0.6, extra, kh=kh)
    law = design_dtnmpc(analyse(plant, plant_settings))
    c = np.array(law.design.error_polynomial_lambda0)
    assert error_damping(c)[0] == pytest.approx(zeta_expected, rel=1e-12)
    tr = simulate(plant, law)
    assert tr.status == "ok"
    _, y_ref = signal.step(([c[0]], c[::-1]), T=tr.t)
    # backward Euler at dt = 1e-3: first-order error, a few 1e-3
    assert_allclose(tr.y[:, 0], y_ref, atol=4e-3)
    m = compute_metrics(tr)
    zeta = zeta_expected
    overshoot = 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2)) if zeta < 1 else 0.0
    assert m.overshoot_pct == pytest.approx(overshoot, abs=0.15)


def test_paper_weighting_law_reduces_to_the_general_row_form():
    """The general law with T_hat = k_h dt T_y T_y^T is the paper's law (20), at random states."""
    from dtnmpc_cli.pipeline import load_plant
    from dtnmpc_cli.plants import shipped_plant
    from dtnmpc_cli.studies.tuning import dtnmpc_candidate
    plant, plant_settings = load_plant(shipped_plant("flexible_joint.toml"))
    a = analyse(plant, plant_settings)
    law = design_dtnmpc(a)
    general = design_dtnmpc(a, dt=0.01, parametric=True).with_tuning_values(
        dtnmpc_candidate(0.88, 0.032, 33, 0.03, "paper", None, 3, 0.01).values)
    rng = np.random.default_rng(0)
    f1, f2 = law.function("math"), general.function("math")
    for _ in range(50):
        x, xp = rng.normal(size=3), rng.normal(size=3)
        assert_allclose(f2(0.3, *x, *xp, law.u_d)[0], f1(0.3, *x, *xp, law.u_d)[0], rtol=1e-12)


def test_check_prints_the_error_polynomial(tmp_path):
    res = check_plant(_double_integrator(0.6, 'weighting = "integral"', dt=0.01))
    text = describe_error_polynomial(res.laws["dtnmpc"].design.T_hat)
    assert "damping 0.6847" in text
    # k_h matters for the integral weighting: the "k_h cancels" note is not shown
    assert not any("cancels" in n for n in res.notes)
    rho3 = describe_error_polynomial(weighting_matrix("paper", 0.88, 3, 33, 0.01))
    assert "roots" in rho3


@pytest.mark.parametrize("extra, fragment", [
    ('weighting = "derivative"', "needs derivative_weights"),
    ('derivative_weights = [1.0, 0.0]', "applies to weighting = 'derivative' only"),
    ('weighting = "derivative"\nderivative_weights = [-1.0, 0.0]', ">= 0"),
    ('weighting = "chen"', "weighting"),
])
def test_bad_weighting_keys(extra, fragment):
    with pytest.raises(SpecError, match="controllers.dtnmpc") as exc:
        _double_integrator(0.6, extra)
    assert fragment in exc.value.format()


def test_wrong_number_of_derivative_weights_names_the_key():
    plant, plant_settings = _double_integrator(0.6, 'weighting = "derivative"\nderivative_weights = [1.0]')
    with pytest.raises(SpecError) as exc:
        design_dtnmpc(analyse(plant, plant_settings))
    assert "controllers.dtnmpc.derivative_weights" in exc.value.format()


def test_laws_paper_weighting_is_this_module_s():
    """laws.prediction_weights / weighting_matrix are the paper weighting here, bit for bit."""
    from dtnmpc_cli.controllers import dtnmpc as laws
    from dtnmpc_cli.controllers.weighting import prediction_row
    for tau, rho, kh, dt in [(0.88, 3, 33, 0.01), (0.6, 2, 14, 0.01), (2.5, 1, 7, 0.05)]:
        np.testing.assert_array_equal(laws.prediction_weights(tau, rho), prediction_row(tau, rho))
        np.testing.assert_array_equal(laws.weighting_matrix(tau, rho, kh, dt),
                                      weighting_matrix("paper", tau, rho, kh, dt))
