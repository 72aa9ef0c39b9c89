"""The vector relative degree and decoupling matrix (dtnmpc_cli.analysis.decoupling), against
hand derivations, Markov parameters of linear plants and the inverse mass matrix."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp
from analysis_plants import MIMO_DIR, mimo_text
from conftest import GOOD, PLANTS_DIR, plant_from_text

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.pipeline import load_plant


def test_pendulum_relative_degree_and_decoupling():
    a = analyse(*load_plant(PLANTS_DIR / "pendulum.toml"))
    assert a.relative_degree == 2
    assert str(a.decoupling_term) == "c"
    assert a.decoupling_at_x0 == pytest.approx(1 / (0.104 * 0.98 ** 2), rel=1e-12)
    assert a.singular_set == ()


def test_trigonometric_identity_is_recognised_as_zero():
    # L_g h = c (sin^2 + cos^2 - 1) = 0 identically: the relative degree is 2, not 1
    text = GOOD.replace('g = ["0", "c"]', '["c*(sin(x2)**2 + cos(x2)**2 - 1)", "c"]'.join(['g = ', '']))
    a = analyse(*plant_from_text(text))
    assert a.relative_degree == 2


def test_relative_degree_five_warns():
    text = '''
name = "chain5"
[model]
states = ["x1", "x2", "x3", "x4", "x5"]
input = "u"
f = ["x2", "x3", "x4", "x5", "0"]
g = ["0", "0", "0", "0", "1"]
h = "x1"
[simulation]
dt = 0.01
t_final = 1.0
x0 = [1.0, 0.0, 0.0, 0.0, 0.0]
[controllers.dtnmpc]
Ty = 0.5
lambda = 0.001
kh = 10
Rbar = 0.1
'''
    a = analyse(*plant_from_text(text))
    assert a.relative_degree == 5
    assert any("not Hurwitz" in w for w in a.warnings)


def test_truncated_exponential_is_hurwitz_only_up_to_degree_4():
    # the fact behind the warning (docs/paper-analysis.md sec. 3), checked independently with numpy
    from math import factorial
    for deg, tau in [(2, 0.6), (3, 0.88), (4, 1.0), (5, 1.0), (5, 0.3), (6, 1.0)]:
        coeffs = [tau ** i / factorial(i) for i in range(deg + 1)][::-1]
        stable = bool(np.all(np.roots(coeffs).real < 0))
        assert stable == (deg <= 4), deg


def _num(expr, plant, x):
    fn = sp.lambdify(list(plant.states) + list(plant.parameters), expr, "numpy")
    return np.asarray(fn(*x, *plant.parameter_values), dtype=float)


def test_two_link_arm_decoupling_matrix_is_the_inverse_mass_matrix():
    """A(x) = M(q)^-1 for outputs q1, q2 (relative degree [2, 2]), against numpy's inverse of the
    mass matrix written by hand (Spong et al. sec. 7.4) at random joint angles."""
    p, ps = load_plant(MIMO_DIR / "two_link_arm.toml")
    a = analyse(p, ps)
    assert a.relative_degrees == (2, 2)
    assert a.zero_dynamics_dimension == 0 and a.minimum_phase is True
    assert a.failure is None
    m1 = m2 = 1.0
    l1, lc1, lc2 = 1.0, 0.5, 0.5
    i1 = i2 = 1.0 / 12
    ia = m1 * lc1 ** 2 + m2 * (l1 ** 2 + lc2 ** 2) + i1 + i2
    ib = m2 * l1 * lc2
    id_ = m2 * lc2 ** 2 + i2
    rng = np.random.default_rng(5)
    for _ in range(20):
        x = np.concatenate([rng.uniform(-np.pi, np.pi, 2), rng.uniform(-3, 3, 2)])
        c2 = np.cos(x[1])
        mass = np.array([[ia + 2 * ib * c2, id_ + ib * c2], [id_ + ib * c2, id_]])
        np.testing.assert_allclose(_num(a.decoupling_matrix, p, x), np.linalg.inv(mass), rtol=1e-12, atol=0)
    c2 = np.cos(ps.x0[1])
    mass0 = np.array([[ia + 2 * ib * c2, id_ + ib * c2], [id_ + ib * c2, id_]])
    np.testing.assert_allclose(a.decoupling_matrix_at_x0, np.linalg.inv(mass0), rtol=1e-12)
    # det A = 1 / det M never vanishes: nothing in the singular set
    assert a.singular_set == ()
    assert a.controllable is True and a.input_state_linearizable is True


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_linear_mimo_relative_degrees_and_decoupling_against_markov_parameters(seed):
    """x' = A x + B u, y = C x: rho_i is the first k with C_i A^(k-1) B != 0, row i of the
    decoupling matrix is C_i A^(rho_i - 1) B (integer matrices: exact)."""
    rng = np.random.default_rng(seed)
    n = 4
    a_mat = rng.integers(-2, 3, (n, n))
    b_mat = np.zeros((n, 2), dtype=int)
    b_mat[3, 0] = 1
    b_mat[rng.integers(0, 4), 1] = rng.integers(1, 3)
    c_mat = np.zeros((2, n), dtype=int)
    c_mat[0, 0] = 1
    c_mat[1, rng.integers(0, 4)] = 1
    names = [f"x{i + 1}" for i in range(n)]

    def lin(row):
        return " + ".join(f"({int(c)})*{nm}" for c, nm in zip(row, names) if c) or "0"
    text = mimo_text(names, ["u1", "u2"], [lin(r) for r in a_mat],
                      [[str(int(v)) for v in r] for r in b_mat], [lin(r) for r in c_mat],
                      [0.3, -0.2, 0.1, 0.4], "[0.0, 0.0]")
    try:
        p, ps = plant_from_text(text)
    except Exception as exc:  # a row of C equal to another gives duplicate default names
        pytest.skip(f"degenerate draw: {exc}")
    a = analyse(p, ps)
    expected_rho, rows = [], []
    for i in range(2):
        for k in range(n):
            row = c_mat[i] @ np.linalg.matrix_power(a_mat, k) @ b_mat
            if np.any(row != 0):
                expected_rho.append(k + 1)
                rows.append(row)
                break
        else:
            expected_rho.append(None)
    if None in expected_rho:
        assert a.relative_degrees is None and a.failure is not None
        return
    assert a.relative_degrees == tuple(expected_rho)
    np.testing.assert_array_equal(a.decoupling_matrix_at_x0, np.array(rows, dtype=float))
    ctrb = np.hstack([np.linalg.matrix_power(a_mat, k) @ b_mat for k in range(n)])
    assert a.controllability_rank == np.linalg.matrix_rank(ctrb)


def test_mimo_output_not_reached_has_no_relative_degree():
    text = mimo_text(["x1", "x2", "x3"], ["u1", "u2"], ["x2", "0", "-x3"], [["0", "0"], ["1", "1"], ["0", "0"]],
                      ["x1", "x3"], [0.1, 0.0, 0.2])
    a = analyse(*plant_from_text(text))
    assert a.relative_degrees is None
    assert len(a.output_lie_derivatives[1]) == 4  # h_2, L_f h_2 .. L_f^3 h_2: never reached
    assert "not controllable" in a.failure  # an output no input reaches makes the plant uncontrollable


def test_mimo_relative_degree_five_warns_per_output():
    states = [f"x{i}" for i in range(1, 7)]
    f = ["x2", "x3", "x4", "x5", "0", "0"]
    g = [["0", "0"]] * 4 + [["1", "0"], ["0", "1"]]
    a = analyse(*plant_from_text(mimo_text(states, ["u1", "u2"], f, g, ["x1", "x6"], [0.0] * 6)))
    assert a.relative_degrees == (5, 1)
    assert [w for w in a.warnings if "relative degree 5" in w and "output x1" in w]
    assert not [w for w in a.warnings if "output x6" in w]


def test_decoupling_zero_at_x0_is_a_failure():
    text = GOOD.replace('g = ["0", "c"]', 'g = ["0", "x1"]').replace("x0 = [1.0, 0.0]", "x0 = [0.0, 0.0]")
    a = analyse(*plant_from_text(text))
    assert a.relative_degree == 2 and a.decoupling_at_x0 == 0.0
    assert "initial state" in a.failure


def test_one_input_is_the_one_vector_of_the_vector_relative_degree():
    # pendulum: theta' = omega, omega' = ... + c u, y = theta: L_g h = 0, L_g L_f h = c, rho = (2,)
    from dtnmpc_cli.analysis import decoupling_matrix, relative_degree
    p, ps = load_plant(PLANTS_DIR / "pendulum.toml")
    rhos, lie, input_lie = relative_degree(p)
    assert rhos == (2,)
    theta, omega = p.states
    assert lie[0][:2] == [theta, omega] and len(lie[0]) == 3
    c = {s.name: s for s in p.parameters}["c"]
    assert input_lie[0] == [[0], [c]]
    assert decoupling_matrix(rhos, input_lie) == sp.Matrix([[c]])
