"""The analysis record and analyse (dtnmpc_cli.analysis.plant_analysis) against the paper's sec. 4.1
and the one path for every number of inputs."""

from __future__ import annotations

import numpy as np
import sympy as sp
from conftest import PLANTS_DIR

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.pipeline import load_plant


def sym(plant, name):
    return {s.name: s for s in (*plant.states, *plant.parameters)}[name]


def test_flexible_joint_matches_paper_section_4_1():
    p, ps = load_plant(PLANTS_DIR / "flexible_joint.toml")
    a = analyse(p, ps)
    x1, x2, x3 = p.states
    c, fj, al, e, bb, d = (sym(p, n) for n in ("c", "fj", "a", "e", "bb", "d"))
    assert a.relative_degree == 3
    g, adg, ad2g = a.brackets
    assert list(g) == [0, 0, c]
    # The paper prints ad_f g = [0, fc, -ac]: that is [g, f], the opposite sign of the
    # convention its own ad_f^2 g follows (ad_f^2 g is even in the sign). We use ad_f g = [f, g].
    assert [sp.simplify(v) for v in adg] == [0, -fj * c, al * c]
    expected_ad2 = [fj * c, -e * fj * c - al * fj * c, -bb * fj * c + al ** 2 * c]
    assert all(sp.simplify(u - v) == 0 for u, v in zip(ad2g, expected_ad2))
    # controllability determinant c^3 / J^2 = c^3 fj^2 (fj = 1/J)
    assert sp.simplify(a.controllability_determinant - c ** 3 * fj ** 2) == 0
    assert a.controllable and a.involutive and a.input_state_linearizable
    # L_f^2 h = -d sin(x1) - e x2 + f x3 (the paper misprints -c x2) and L_g L_f^2 h = f c
    assert sp.simplify(a.lie_derivatives[2] - (-d * sp.sin(x1) - e * x2 + fj * x3)) == 0
    assert sp.simplify(a.decoupling_term - fj * c) == 0
    # L_f^3 h = d x2 cos(x1) ... as derived from (23): the partial of z3 times f
    lf3 = (-d * sp.cos(x1)) * x2 + (-e) * (-d * sp.sin(x1) - e * x2 + fj * x3) + fj * (-bb * x2 - al * x3)
    assert sp.simplify(a.lie_derivatives[3] - lf3) == 0
    assert a.transformation == tuple(a.lie_derivatives[:3])
    assert sp.simplify(a.alpha + lf3 / (fj * c)) == 0
    assert sp.simplify(a.beta - 1 / (fj * c)) == 0


def test_siso_analysis_has_the_vector_fields_with_m_1():
    for name in ("pendulum.toml", "two_tank.toml", "flexible_joint.toml"):
        p, ps = load_plant(PLANTS_DIR / name)
        a = analyse(p, ps)
        assert a.m == 1
        assert a.relative_degrees == (a.relative_degree,)
        assert a.output_lie_derivatives == (a.lie_derivatives,)
        assert a.decoupling_matrix.shape == (1, 1) and a.decoupling_matrix[0, 0] == a.decoupling_term
        np.testing.assert_array_equal(a.decoupling_matrix_at_x0, [[a.decoupling_at_x0]])
        assert a.decoupling_determinant == a.decoupling_term
        assert a.zero_dynamics_dimension == p.n - a.relative_degree
        assert a.lg_lie_derivatives == tuple(row[0] for row in a.input_lie_derivatives[0])
        assert a.relative_degree_defined and a.decoupling_failure is None and a.failure is None
        # the zero dynamics are computed for one input as for several (two tanks: rho = 1 < n = 2)
        assert a.minimum_phase is True and a.zeros is not None


def test_the_one_input_names_are_empty_for_several_inputs():
    a = analyse(*load_plant(PLANTS_DIR / "two_link_arm.toml"))
    assert a.m == 2 and a.relative_degrees == (2, 2)
    assert a.relative_degree is None and a.decoupling_term is None and a.decoupling_at_x0 is None
    assert a.lie_derivatives == () and a.lg_lie_derivatives == ()
    assert a.transformation is None and a.alpha is None and a.beta is None
