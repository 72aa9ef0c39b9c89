"""Lie derivatives, brackets and the tidy step of every derivative (dtnmpc_cli.analysis.lie), against
hand derivations, finite differences and the bounded size of the symbolic work."""

from __future__ import annotations

import time

import numpy as np
import pytest
import sympy as sp
from analysis_plants import one_state
from conftest import GOOD, PLANTS_DIR, plant_from_text
from hypothesis import given, settings
from hypothesis import strategies as st

from dtnmpc_cli.analysis import analyse, brackets, expanded_size, lie_bracket, lie_derivative, tidy_derivative
from dtnmpc_cli.pipeline import load_plant


def test_lie_derivative_and_bracket_by_hand():
    x1, x2 = sp.symbols("x1 x2", real=True)
    f = sp.Matrix([x2, -sp.sin(x1)])
    g = sp.Matrix([0, sp.cos(x1)])
    assert lie_derivative(x1 ** 2, f, [x1, x2]) == 2 * x1 * x2
    # [f, g] = (dg/dx) f - (df/dx) g = [[0,0],[-sin x1, 0]] [x2, -sin x1] - [[0,1],[-cos x1,0]] [0, cos x1]
    br = lie_bracket(f, g, [x1, x2])
    assert sp.simplify(br[0] + sp.cos(x1)) == 0
    assert sp.simplify(br[1] + x2 * sp.sin(x1)) == 0


def test_tora_controllability_rank_drops_where_cos_theta_vanishes():
    # the claim of plants/tora.toml: rank [g, ad_f g, ad_f^2 g, ad_f^3 g] = 4 generically, 3 at theta = pi/2
    p, ps = load_plant(PLANTS_DIR / "tora.toml")
    C = sp.Matrix.hstack(*brackets(p.f, p.g, p.states, 4)).subs(p.nominal_substitutions())
    fn = sp.lambdify(list(p.states), C, "numpy")
    for theta, rank in [(0.3, 4), (1.2, 4), (np.pi / 2, 3), (-np.pi / 2, 3)]:
        M = np.array(fn(0.2, -0.1, theta, 0.4), dtype=float)
        assert np.linalg.matrix_rank(M, tol=1e-9 * np.abs(M).max()) == rank, theta


def _params(k):
    return "\n".join(f"a{i} = {i + 1}.0" for i in range(k))


@pytest.mark.parametrize("k", [12, 16, 24])
def test_products_of_many_binomials_are_bounded(k):
    g = "*".join(f"(x+a{i})" for i in range(k))
    start = time.process_time()
    a = analyse(*one_state(g, params=_params(k)))
    assert a.relative_degree == 1
    assert time.process_time() - start < 15


@pytest.mark.slow
@pytest.mark.parametrize("k", [8, 10, 12])
@pytest.mark.parametrize("shape", ["{s}", "sqrt(x-5)*({s})"])
def test_sums_of_reciprocals_are_bounded(k, shape):
    g = shape.format(s="+".join(f"1/(x+a{i})" for i in range(k)))
    start = time.process_time()
    a = analyse(*one_state(g, f="5-x" if "sqrt" in shape else "-x", x0="6.0", params=_params(k)))
    assert a.relative_degree == 1
    assert time.process_time() - start < 15


@pytest.mark.slow
def test_nested_power_sum_is_bounded_and_honest():
    text = GOOD.replace('g = ["0", "c"]', 'g = ["((x1+x2+2)**99+1)**99", "1"]').replace(
        "x0 = [1.0, 0.0]", "x0 = [0.1, 0.0]")
    start = time.process_time()
    a = analyse(*plant_from_text(text))
    assert time.process_time() - start < 15
    assert a.relative_degree == 1
    assert a.decoupling_at_x0 is None and "cannot be evaluated at x0" in a.failure


X, Y = sp.symbols("x y", real=True)


@pytest.mark.parametrize("expr", [
    sp.sign(X), sp.sign(X * Y), sp.sign(sp.sin(X)) * X, sp.Abs(X), sp.Abs(X) ** 3, sp.Abs(sp.sin(X) + Y),
    sp.sign(sp.sqrt(X) - 1), sp.Abs(sp.sign(X)), sp.Abs(sp.log(X)) * sp.sign(X), X * sp.sign(X) ** 2,
])
@pytest.mark.parametrize("order", [1, 2, 3])
def test_tidy_derivative_leaves_no_distributions(expr, order):
    d = expr
    for _ in range(order):
        d = tidy_derivative(sp.diff(d, X))
    assert not d.has(sp.DiracDelta) and not d.has(sp.Derivative)
    # away from the kinks the tidy derivative is the ordinary one (central differences)
    fn = sp.lambdify([X, Y], expr, "math")
    dfn = sp.lambdify([X, Y], d, "math")
    for xv, yv in [(0.37, 0.8), (2.3, -0.4)]:
        h = 1e-2
        stencil = {1: [-0.5, 0, 0.5], 2: [1, -2, 1], 3: [-0.5, 1, 0, -1, 0.5]}[order]
        offsets = range(-(len(stencil) // 2), len(stencil) // 2 + 1)
        fd = sum(c * fn(xv + o * h, yv) for c, o in zip(stencil, offsets)) / h ** order
        np.testing.assert_allclose(float(dfn(xv, yv)), fd, rtol=1e-3 if order < 3 else 1e-2, atol=1e-3)


def test_derivative_of_abs_is_sign():
    assert tidy_derivative(sp.diff(sp.Abs(X), X)) == sp.sign(X)
    assert tidy_derivative(sp.diff(sp.sign(X), X)) == 0


@pytest.mark.slow
@pytest.mark.parametrize("k", [10, 12, 24, 40])
def test_tidy_derivative_is_bounded_on_products(k):
    a = sp.symbols(f"a0:{k}", real=True)
    prod = sp.Mul(*[X + ai for ai in a])
    start = time.process_time()
    d = tidy_derivative(sp.diff(prod, X))
    assert time.process_time() - start < 5
    vals = {X: 0.3, **{ai: 0.1 * (i + 1) for i, ai in enumerate(a)}}
    np.testing.assert_allclose(float(d.subs(vals)), float(sp.diff(prod, X).subs(vals)), rtol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(1, 4), min_size=1, max_size=5))
def test_expanded_size_predicts_expand_mul(term_counts):
    syms = iter(sp.symbols("s0:40", real=True))
    factors = [sp.Add(*[next(syms) for _ in range(t)]) for t in term_counts]
    expr = sp.Mul(*factors)
    actual = sum(1 for _ in sp.preorder_traversal(sp.expand_mul(expr)))
    predicted = expanded_size(expr, 10 ** 9)
    assert actual / 3 <= predicted <= 3 * actual + 3
