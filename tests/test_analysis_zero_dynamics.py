"""Zero dynamics and transmission zeros (dtnmpc_cli.analysis.zero_dynamics), for one input and several,
against closed forms (Johansson's quadruple tank, transfer functions by hand)."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
import sympy as sp
from analysis_plants import MIMO_DIR
from conftest import GOOD, PLANTS_DIR, plant_from_text

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.pipeline import load_plant


def _quadruple_tank_by_hand(path):
    """Equilibrium, linearisation and zeros of the quadruple tank from Johansson (2000) sec. III."""
    data = tomllib.loads(path.read_text())
    prm = data["parameters"]
    w1, w2 = data["simulation"]["reference"]
    gam1, gam2, k1, k2 = prm["gam1"], prm["gam2"], prm["k1"], prm["k2"]
    grav = prm["grav"]
    q1 = prm["a1"] * np.sqrt(2 * grav * w1)
    q2 = prm["a2"] * np.sqrt(2 * grav * w2)
    # outflows: q1 = gam1 k1 v1 + (1 - gam2) k2 v2, q2 = (1 - gam1) k1 v1 + gam2 k2 v2
    v = np.linalg.solve([[gam1 * k1, (1 - gam2) * k2], [(1 - gam1) * k1, gam2 * k2]], [q1, q2])
    h3 = ((1 - gam2) * k2 * v[1] / prm["a3"]) ** 2 / (2 * grav)
    h4 = ((1 - gam1) * k1 * v[0] / prm["a4"]) ** 2 / (2 * grav)
    levels = [w1, w2, h3, h4]
    t = [prm[f"A{i}"] / prm[f"a{i}"] * np.sqrt(2 * levels[i - 1] / grav) for i in range(1, 5)]
    # zeros: det G(s) = 0 <=> (1 + s T3)(1 + s T4) - (1 - gam1)(1 - gam2)/(gam1 gam2) = 0
    poly = np.polysub(np.polymul([t[2], 1.0], [t[3], 1.0]), [(1 - gam1) * (1 - gam2) / (gam1 * gam2)])
    return np.array(levels), v, np.sort(np.roots(poly).real)


@pytest.mark.parametrize("name, minimum_phase", [("quadruple_tank_minphase", True),
                                                 ("quadruple_tank_nonminphase", False)])
def test_quadruple_tank_zeros_against_johansson(name, minimum_phase):
    path = MIMO_DIR / f"{name}.toml"
    p, ps = load_plant(path)
    a = analyse(p, ps)
    assert a.relative_degrees == (1, 1)
    assert a.zero_dynamics_dimension == 2
    levels, v, zeros = _quadruple_tank_by_hand(path)
    x_star, u_star = a.zero_dynamics_equilibrium
    np.testing.assert_allclose(x_star, levels, rtol=1e-8)
    np.testing.assert_allclose(u_star, v, rtol=1e-8)
    got = np.array(a.zeros)
    np.testing.assert_allclose(got.imag, 0.0, atol=1e-12)
    np.testing.assert_allclose(np.sort(got.real), zeros, rtol=1e-7)
    assert a.minimum_phase is minimum_phase
    # Johansson: the zero in the right half-plane exists exactly when gam1 + gam2 < 1
    assert bool(np.max(zeros) < 0) is minimum_phase
    if not minimum_phase:
        assert any("zero dynamics are unstable" in w for w in a.warnings)
    # the decoupling matrix is constant: diag(gam1 k1 / A1, gam2 k2 / A2)
    prm = tomllib.loads(path.read_text())["parameters"]
    np.testing.assert_allclose(a.decoupling_matrix_at_x0,
                               np.diag([prm["gam1"] * prm["k1"] / prm["A1"], prm["gam2"] * prm["k2"] / prm["A2"]]),
                               rtol=1e-14)


def test_transmission_zeros_against_the_transfer_matrix_determinant():
    """The Rosenbrock pencil's finite eigenvalues against the roots of the numerator of
    det(C (sI - A)^-1 B), computed exactly by sympy (adjugate, cancel) for integer systems."""
    from dtnmpc_cli.analysis import transmission_zeros
    s = sp.Symbol("s")
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(6):
        n, m = 4, 2
        a_mat = rng.integers(-3, 4, (n, n))
        b_mat = rng.integers(-2, 3, (n, m))
        c_mat = rng.integers(-2, 3, (m, n))
        a_s, b_s, c_s = sp.Matrix(a_mat), sp.Matrix(b_mat), sp.Matrix(c_mat)
        char = (s * sp.eye(n) - a_s).det()
        det_g = sp.cancel((c_s * (s * sp.eye(n) - a_s).adjugate() * b_s).det() / char)
        num, _den = sp.fraction(sp.together(det_g))
        if num == 0 or (c_mat @ b_mat).shape and np.linalg.matrix_rank(c_mat @ b_mat) < m:
            continue  # not relative degree (1, 1): keep to the generic case
        expected = np.array([complex(r) for r in sp.Poly(num, s).nroots(n=30)]) if sp.degree(num, s) > 0 else np.array([])
        got = transmission_zeros(a_mat.astype(float), b_mat.astype(float), c_mat.astype(float))
        assert len(got) == len(expected)
        np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(expected), rtol=1e-8, atol=1e-10)
        checked += 1
    assert checked >= 3


THREE_TANK_SIGN = '''
name = "three-tank"
[parameters]
A = 0.0154
k1 = 2.2147e-4
k2 = 2.2147e-4
k3 = 2.2147e-4
[model]
states = ["h1", "h2", "h3"]
inputs = ["q1", "q2"]
f = ["-k1*sign(h1 - h2)*sqrt(abs(h1 - h2))/A",
     "(k1*sign(h1 - h2)*sqrt(abs(h1 - h2)) + k3*sign(h3 - h2)*sqrt(abs(h3 - h2)) - k2*sqrt(h2))/A",
     "-k3*sign(h3 - h2)*sqrt(abs(h3 - h2))/A"]
g = [["1/A", "0"], ["0", "0"], ["0", "1/A"]]
h = ["h1", "h3"]
[simulation]
dt = 1.0
t_final = 600.0
x0 = [0.30, 0.10, 0.25]
reference = [0.40, 0.30]
[controllers.dtnmpc]
Ty = [30.0, 30.0]
lambda = 1e-6
kh = 10
Rbar = 1.0
[controllers.flc]
bessel_settling_time = [120.0, 120.0]
'''


def test_mimo_zero_dynamics_of_a_plant_with_sign_are_those_of_its_smooth_form():
    # d sign/dx is a DiracDelta, which the linearisation at x* compiled as a name no printer
    # knows (NameError, "internal error" in check). At x* = [0.4, h2*, 0.3] both differences
    # are positive, so sign = 1 there and the plant linearises as its form without sign.
    smooth = THREE_TANK_SIGN.replace("sign(h1 - h2)*sqrt(abs(h1 - h2))", "sqrt(h1 - h2)").replace(
        "sign(h3 - h2)*sqrt(abs(h3 - h2))", "sqrt(h3 - h2)")
    with_sign, without = analyse(*plant_from_text(THREE_TANK_SIGN)), analyse(*plant_from_text(smooth))
    assert without.zeros is not None and len(without.zeros) == 1
    assert with_sign.zeros is not None and with_sign.minimum_phase is True
    np.testing.assert_allclose(np.real(with_sign.zeros), np.real(without.zeros), rtol=1e-9)
    # the zero of x2' = -(k1 + k3) ... linearised by hand: d/dh2 of the h2 row at x* with h1, h3 held
    x = without.zero_dynamics_equilibrium[0]
    k, A = 2.2147e-4, 0.0154
    by_hand = (-k / (2 * np.sqrt(x[0] - x[1])) - k / (2 * np.sqrt(x[2] - x[1])) - k / (2 * np.sqrt(x[1]))) / A
    np.testing.assert_allclose(np.real(with_sign.zeros[0]), by_hand, rtol=1e-9)


def test_relative_degree_below_order_and_zero_dynamics_note():
    text = GOOD.replace('h = "x1"', 'h = "x2"')
    a = analyse(*plant_from_text(text))
    assert a.relative_degree == 1
    assert a.transformation is None
    assert any("zero" in n for n in a.notes)


# --- one input: the zero dynamics of rho < n, against hand derivations ------------------------

def _siso(states, f, g, h, x0, reference):
    q = lambda items: "[" + ", ".join(f'"{e}"' for e in items) + "]"
    return plant_from_text(f'name = "zd"\n[model]\nstates = {q(states)}\ninput = "u"\nf = {q(f)}\n'
                           f'g = {q(g)}\nh = "{h}"\n[simulation]\ndt = 0.01\nt_final = 1.0\nx0 = {x0!r}\n'
                           f'reference = {reference!r}\n[controllers.flc]\nbessel_settling_time = 1.0\n')


def test_one_input_unstable_internal_dynamics_are_not_minimum_phase():
    # f = [0, x2 + x1], g = [1, 0], h = x1: rho = 1 < n = 2. Holding y = x1 = 0 takes u = 0, and
    # what remains is x2' = x2: one zero at +1. The transfer function C (sI - A)^-1 B = 1/s hides
    # it (the mode is unobservable); the Rosenbrock pencil's determinant is s - 1.
    a = analyse(*_siso(["x1", "x2"], ["0", "x2 + x1"], ["1", "0"], "x1", [0.0, 0.0], 0.0))
    assert a.relative_degree == 1 and a.zero_dynamics_dimension == 1
    np.testing.assert_allclose(a.zeros, [1.0], atol=1e-12)
    assert a.minimum_phase is False
    x_star, u_star = a.zero_dynamics_equilibrium
    np.testing.assert_allclose(x_star, [0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(u_star, [0.0], atol=1e-9)
    assert a.zero_dynamics_note.startswith("unstable (non-minimum phase)")
    # the one-input notes and warnings are those of before: no new warning
    assert not any("zero dynamics are unstable" in w for w in a.warnings)


def test_one_input_stable_zero_dynamics_by_hand():
    # x1' = u, x2' = -3 x2 + x1^2 + x1, y = x1 -> w = 0.5: u* = 0, x2* = (w^2 + w) / 3 = 0.25, and on
    # y = w the zero dynamics x2' = -3 x2 + w^2 + w have the one eigenvalue -3
    a = analyse(*_siso(["x1", "x2"], ["0", "-3*x2 + x1**2 + x1"], ["1", "0"], "x1", [0.4, 0.0], 0.5))
    assert a.zero_dynamics_dimension == 1 and a.minimum_phase is True
    np.testing.assert_allclose(a.zeros, [-3.0], rtol=1e-12)
    np.testing.assert_allclose(a.zero_dynamics_equilibrium[0], [0.5, 0.25], rtol=1e-9)
    # rho = 2 < n = 3: x1' = x2, x2' = u, x3' = -2 x3 + x2 + sin(x1), y = x1 -> on y = 0, x3' = -2 x3
    b = analyse(*_siso(["x1", "x2", "x3"], ["x2", "0", "-2*x3 + x2 + sin(x1)"], ["0", "1", "0"], "x1",
                      [0.1, 0.0, 0.0], 0.0))
    assert b.relative_degree == 2 and b.zero_dynamics_dimension == 1 and b.minimum_phase is True
    np.testing.assert_allclose(b.zeros, [-2.0], rtol=1e-12)


def test_one_input_with_rho_n_has_no_zero_dynamics():
    a = analyse(*load_plant(PLANTS_DIR / "pendulum.toml"))
    assert a.zero_dynamics_dimension == 0 and a.zeros == () and a.minimum_phase is True
    assert a.zero_dynamics_note == "rho = n: no zero dynamics"


def test_one_input_decoupling_zero_at_x0_leaves_the_zero_dynamics_undetermined():
    a = analyse(*load_plant(PLANTS_DIR / "ball_beam.toml"))  # rho = 3 < 4, L_g L_f^2 h = 0 at x0
    assert a.zero_dynamics_dimension == 1 and a.zeros is None and a.minimum_phase is None
    assert "decoupling term vanishes at x0" in a.zero_dynamics_note
