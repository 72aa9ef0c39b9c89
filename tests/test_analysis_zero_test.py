"""The numeric zero test and ranks (dtnmpc_cli.analysis.zero_test): relative to each expression's
rounding-error scale, three-valued, independent of units."""

from __future__ import annotations

import time

import pytest
import sympy as sp
from analysis_plants import one_state
from conftest import GOOD, plant_from_text

from dtnmpc_cli.analysis import Sampler, analyse, is_identically_zero, numeric_rank


@pytest.mark.parametrize("gain", ["1e-3", "1e-11", "1e-15", "1e-60", "1e-250", "-3e-200"])
@pytest.mark.parametrize("g", ["kg", "kg*(1 + x**2)", "kg*cos(x)**2 + kg", "kg*exp(x)"])
def test_small_input_gain_is_not_zero(gain, g):
    a = analyse(*one_state(g, params=f"kg = {gain}"))
    assert a.relative_degree == 1
    assert a.decoupling_at_x0 != 0.0
    assert a.failure is None


@pytest.mark.parametrize("scale", ["1", "1e-12", "1e-200", "1e12", "1e200"])
def test_zero_up_to_round_off_is_zero_at_every_scale(scale):
    # L_g h = kg*(sin^2 + cos^2 - 1) + kg*(x - x**2/x) = 0 identically: rho = 2, not 1
    text = GOOD.replace("k = 2.0", f"k = 2.0\nkg = {scale}").replace(
        'g = ["0", "c"]', 'g = ["kg*(sin(x2)**2 + cos(x2)**2 - 1)*(x1 + 3)", "kg"]')
    assert analyse(*plant_from_text(text)).relative_degree == 2


@pytest.mark.parametrize("g", ["exp(x + 1000)", "(x**2 + 1e150)**3", "cosh(800 + x)",
                               "exp(1000*(1 + x**2))"])
def test_overflow_everywhere_is_not_determined_never_a_verdict(g):
    a = analyse(*one_state(g))
    assert a.relative_degree is None
    assert a.relative_degree_undetermined
    assert "not determined" in a.failure and "never reaches" not in a.failure
    assert a.controllable is not False


@pytest.mark.parametrize("entry", ["exp(x1 + 1000)", "(x1**2 + 1e150)**3"])
def test_rank_from_overflowing_rows_is_not_determined(entry):
    text = GOOD.replace('g = ["0", "c"]', f'g = ["0", "c*{entry}"]')
    p, ps = plant_from_text(text)
    sampler = Sampler(p, ps.x0)
    assert numeric_rank(sp.Matrix([[sp.exp(p.states[0] + 1000), 0], [0, 1]]), sampler) is None
    a = analyse(p, ps)
    assert a.controllable is None and a.involutive is not False
    assert "not controllable" not in (a.failure or "")


def test_full_rank_at_one_state_is_enough():
    p, ps = one_state("sqrt(x - 5)", f="5 - x", x0="6.0")
    x = p.states[0]
    assert numeric_rank(sp.Matrix([[sp.sqrt(x - 5)]]), Sampler(p, ps.x0)) == 1


@pytest.mark.parametrize("c", [5, 20, -7.5])
@pytest.mark.parametrize("g", ["sqrt(x - {c})", "log(x - {c})", "sqrt(x - {c})*(1/(x + 1) + 1/(x + 2))",
                               "asin(x - {c} - 0.5)"])
def test_domain_away_from_the_sample_box_uses_states_near_x0(c, g):
    start = time.process_time()
    a = analyse(*one_state(g.format(c=c), f=f"{c} - x", x0=f"{c + 0.6}"))
    assert a.relative_degree == 1 and a.failure is None
    assert time.process_time() - start < 10


def test_is_identically_zero_is_three_valued():
    p, ps = one_state("1")
    x = p.states[0]
    s = Sampler(p, ps.x0)
    assert is_identically_zero(sp.sin(x) ** 2 + sp.cos(x) ** 2 - 1, s) is True
    assert is_identically_zero(sp.Float(1e-13) * x, s) is False
    assert is_identically_zero(sp.exp(x + 1000) - sp.exp(x + 1000) * sp.cos(x) ** 2, s) is None


def test_equilibrate_does_not_change_the_rank_and_removes_the_units():
    # D_r M D_c with powers of ten: the rank (numpy's SVD of the unscaled matrix, singular by
    # construction) is kept, and equilibrating the scaled and the unscaled matrix gives one result
    import numpy as np

    from dtnmpc_cli.analysis import equilibrate, rank_at
    rng = np.random.default_rng(3)
    base = rng.normal(size=(4, 3)) @ rng.normal(size=(3, 5))  # rank 3
    d_r, d_c = 2.0 ** rng.integers(-40, 40, 4), 2.0 ** rng.integers(-40, 40, 5)
    scaled = d_r[:, None] * base * d_c[None, :]
    assert rank_at(scaled, np.zeros_like(scaled)) == np.linalg.matrix_rank(base) == 3
    e = equilibrate(scaled)  # the units (2^-40 .. 2^40) are gone: every row and column peaks near 1
    assert np.all(np.abs(e).max(axis=1) >= 0.5) and np.all(np.abs(e).max(axis=1) <= 2.0)
    assert np.all(np.abs(e).max(axis=0) >= 0.5) and np.all(np.abs(e).max(axis=0) <= 2.0)
    assert np.linalg.matrix_rank(e) == 3


def test_matrix_at_sets_round_off_to_zero_and_keeps_small_entries():
    import numpy as np

    from dtnmpc_cli.analysis import finite_scale, matrix_at
    p, ps = one_state("1")
    x = p.states[0]
    # sin(pi x) at x = 1 is 1.2e-16 (round-off: 0); 1e-13 x is a small but true entry; x**2 at 0 has
    # a NaN scale (0 log 0) that finite_scale replaces by |value|
    got = matrix_at(sp.Matrix([[sp.sin(sp.pi * x), sp.Float(1e-13) * x]]), p, np.array([1.0]))
    np.testing.assert_array_equal(got, [[0.0, 1e-13]])
    assert matrix_at(sp.Matrix([[sp.log(x - 2)]]), p, np.array([1.0])) is None
    np.testing.assert_array_equal(finite_scale(np.array([0.0, np.nan]), np.array([np.nan, np.nan])), [0.0, np.nan])
