"""Controllability and involutivity (dtnmpc_cli.analysis.controllability), against hand
examples and independent of the units of states, input and time."""

from __future__ import annotations

import time

import numpy as np
import pytest
import sympy as sp
from analysis_plants import MIMO_DIR, UNIT_FAMILY, scaled_plant
from conftest import GOOD, PLANTS_DIR, plant_from_text
from hypothesis import given, settings
from hypothesis import strategies as st

from dtnmpc_cli.analysis import Sampler, analyse, numeric_rank
from dtnmpc_cli.pipeline import load_plant


def test_uncontrollable_plant():
    text = GOOD.replace('f = ["x2", "-k*x1 - x2"]', 'f = ["-x1", "-x2"]').replace('g = ["0", "c"]', 'g = ["c", "0"]')
    a = analyse(*plant_from_text(text))
    assert not a.controllable and a.controllability_rank == 1
    assert "not controllable" in a.failure


def test_ball_beam_is_not_involutive():
    a = analyse(*load_plant(PLANTS_DIR / "ball_beam.toml"))
    assert a.controllable
    assert not a.involutive and not a.input_state_linearizable


def test_non_involutive_hand_example():
    # f = [x3^2, x3, 0], g = e3: ad_f g = -(2 x3, 1, 0); [g, ad_f g] = (-2, 0, 0) leaves span{g, ad_f g}
    text = '''
name = "noninv"
[model]
states = ["x1", "x2", "x3"]
input = "u"
f = ["x3**2 + x2", "x3", "0"]
g = ["0", "0", "1"]
h = "x2"
[simulation]
dt = 0.01
t_final = 1.0
x0 = [0.0, 0.0, 0.0]
[controllers.flc]
gains = [1.0, 1.0]
'''
    a = analyse(*plant_from_text(text))
    assert not a.involutive


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(UNIT_FAMILY))
@settings(max_examples=12, deadline=None, derandomize=True)
@given(exponents=st.lists(st.integers(-6, 6), min_size=6, max_size=6))
def test_controllability_and_involutivity_do_not_depend_on_units(name, exponents):
    states, f, g, h, params, controllable, involutive = UNIT_FAMILY[name]
    n = len(states)
    x_scales = [10.0 ** e for e in exponents[:n]] + [10.0 ** exponents[0]] * max(0, n - 4)
    x_scales = x_scales[:n]
    plant, plant_settings = scaled_plant(states, f, g, h, x_scales, 10.0 ** exponents[4], 10.0 ** exponents[5], params)
    a = analyse(plant, plant_settings)
    if isinstance(controllable, tuple):
        assert a.controllable in controllable, (x_scales, a.controllability_rank, a.warnings)
    else:
        assert a.controllable is controllable, (x_scales, a.controllability_rank, a.warnings)
        assert not any("differs from" in w for w in a.warnings)
    if controllable is True:
        assert a.controllability_rank == n
    elif controllable is False:
        assert a.controllability_rank < n and "not controllable" in a.failure
    # the numeric generic rank alone is unit-free: full for the controllable plants, below n otherwise
    rank = numeric_rank(sp.Matrix.hstack(*a.brackets), Sampler(plant, plant_settings.x0))
    assert (rank == n) is (controllable is True)
    if involutive is not None:
        assert a.involutive is involutive


@pytest.mark.slow
@pytest.mark.parametrize("scale", [1e-6, 1e-3, 1.0, 1e3, 1e6])
@pytest.mark.parametrize("name", sorted(UNIT_FAMILY))
def test_unit_family_at_uniform_extreme_scales(name, scale):
    states, f, g, h, params, controllable, involutive = UNIT_FAMILY[name]
    n = len(states)
    for x_scales, u_scale, t_scale in (([scale] * n, 1.0, 1.0), ([1.0] * n, scale, 1.0),
                                       ([1.0] * n, 1.0, scale),
                                       ([scale ** (k % 2 * 2 - 1) for k in range(n)], scale, 1 / scale)):
        a = analyse(*scaled_plant(states, f, g, h, x_scales, u_scale, t_scale, params))
        allowed = controllable if isinstance(controllable, tuple) else (controllable,)
        assert a.controllable in allowed, (x_scales, u_scale, t_scale, a.controllability_rank)
        if involutive is not None:
            assert a.involutive is involutive


@pytest.mark.parametrize("path", ["motor", "chain"])
def test_relative_degree_n_implies_controllable(path):
    # review reproducers: rho = n, yet a raw singular-value cutoff said rank 2 of 3 (exit 1)
    states, f, g, h, params, *_ = UNIT_FAMILY["dc-motor" if path == "motor" else "fast-chain"]
    a = analyse(*scaled_plant(states, f, g, "th" if path == "motor" else "x1", [1.0] * len(states),
                             1.0, 1.0, params))
    assert a.relative_degree == len(states) and a.decoupling_at_x0
    assert a.controllable and a.controllability_rank == len(states) and a.failure is None


def test_mimo_controllability_and_involutivity_by_hand():
    """A linear plant: G_i are constant distributions (involutive), rank of [B, AB, ...] by hand;
    the planar VTOL with eps = 0: G_1 is not involutive (the bracket [g_1, ad_f g_2] =
    [0, -cos th, 0, -sin th, 0, 0] is perpendicular to g_1 in the (dx, dy) plane) and A(x) has rank 1."""
    from conftest import MIMO_GOOD
    p, ps = plant_from_text(MIMO_GOOD)
    a = analyse(p, ps)
    assert a.controllable is True and a.controllability_rank == 4
    assert a.distribution_ranks == (2, 4, 4, 4)
    assert a.distribution_involutive == (True, True, True)
    assert a.input_state_linearizable is True
    assert a.relative_degrees == (2, 2)
    np.testing.assert_allclose(a.decoupling_matrix_at_x0, [[1.0, 0.5], [0.0, 1.0]])

    v, v_settings = load_plant(MIMO_DIR / "planar_vtol.toml")
    b = analyse(v, v_settings)
    assert b.relative_degrees == (2, 2)
    assert b.decoupling_rank == 1
    assert b.distribution_ranks[0] == 2 and b.distribution_involutive[0] is True
    assert b.distribution_involutive[1] is False
    assert any(n.startswith("G_1 ") and "[g_1, ad_f g_2]" in n for n in b.notes)
    assert b.input_state_linearizable is False and b.controllable is True
    assert "singular at every state" in b.failure


@pytest.mark.slow
def test_bracket_growth_is_bounded_and_reported():
    # coupled trigonometric 8-state plant: ad_f^k g grows about tenfold per order
    n = 8
    st = [f"x{i}" for i in range(1, n + 1)]
    f = [f"x{i % n + 1}*sin(x{(i + 1) % n + 1}) + cos(x{i})*x{(i + 2) % n + 1}" for i in range(1, n + 1)]
    q = lambda items: "[" + ", ".join(f'"{e}"' for e in items) + "]"
    text = (f'name = "c8"\n[model]\nstates = {q(st)}\ninput = "u"\nf = {q(f)}\n'
            f'g = {q(["0"] * (n - 1) + ["1"])}\nh = "x1"\n[simulation]\ndt = 0.01\nt_final = 1.0\n'
            f'x0 = {[0.1] * n}\n[controllers.flc]\nbessel_settling_time = 2.0\n')
    start = time.perf_counter()
    a = analyse(*plant_from_text(text))
    assert time.perf_counter() - start < 60
    assert a.relative_degree == 4
    assert a.controllable is None and a.involutive is None and a.input_state_linearizable is None
    assert any("not determined" in n for n in a.notes)
    assert a.failure is None  # undetermined is not a failure
