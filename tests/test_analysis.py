"""Symbolic analysis against hand derivations and the paper's printed brackets (sec. 4.1)."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
import sympy as sp
from conftest import GOOD, PLANTS_DIR, plant_from_text
from hypothesis import given, settings
from hypothesis import strategies as st

from dtnmpc_cli.analysis import analyse, lie_bracket, lie_derivative
from dtnmpc_cli.pipeline import load_plant


def sym(plant, name):
    return {s.name: s for s in (*plant.states, *plant.parameters)}[name]


def test_lie_derivative_and_bracket_by_hand():
    x1, x2 = sp.symbols("x1 x2", real=True)
    f = sp.Matrix([x2, -sp.sin(x1)])
    g = sp.Matrix([0, sp.cos(x1)])
    assert lie_derivative(x1 ** 2, f, [x1, x2]) == 2 * x1 * x2
    # [f, g] = (dg/dx) f - (df/dx) g = [[0,0],[-sin x1, 0]] [x2, -sin x1] - [[0,1],[-cos x1,0]] [0, cos x1]
    br = lie_bracket(f, g, [x1, x2])
    assert sp.simplify(br[0] + sp.cos(x1)) == 0
    assert sp.simplify(br[1] + x2 * sp.sin(x1)) == 0


def test_flexible_joint_matches_paper_section_4_1():
    p = load_plant(PLANTS_DIR / "flexible_joint.toml")
    a = analyse(p)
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


def test_pendulum_relative_degree_and_decoupling():
    a = analyse(load_plant(PLANTS_DIR / "pendulum.toml"))
    assert a.relative_degree == 2
    assert str(a.decoupling_term) == "c"
    assert a.decoupling_at_x0 == pytest.approx(1 / (0.104 * 0.98 ** 2), rel=1e-12)
    assert a.singular_set == ()


def test_relative_degree_below_order_and_zero_dynamics_note():
    text = GOOD.replace('h = "x1"', 'h = "x2"')
    a = analyse(plant_from_text(text))
    assert a.relative_degree == 1
    assert a.transformation is None
    assert any("zero" in n for n in a.notes)


def test_vanishing_decoupling_term_is_located():
    text = GOOD.replace('g = ["0", "c"]', 'g = ["0", "c*cos(x1)"]')
    a = analyse(plant_from_text(text))
    assert a.relative_degree == 2
    assert any("cos(x1) = 0" in s for s in a.singular_set)


def test_decoupling_zero_at_x0_is_a_failure():
    text = GOOD.replace('g = ["0", "c"]', 'g = ["0", "x1"]').replace("x0 = [1.0, 0.0]", "x0 = [0.0, 0.0]")
    a = analyse(plant_from_text(text))
    assert a.relative_degree == 2 and a.decoupling_at_x0 == 0.0
    assert "initial state" in a.failure


def test_trigonometric_identity_is_recognised_as_zero():
    # L_g h = c (sin^2 + cos^2 - 1) = 0 identically: the relative degree is 2, not 1
    text = GOOD.replace('g = ["0", "c"]', '["c*(sin(x2)**2 + cos(x2)**2 - 1)", "c"]'.join(['g = ', '']))
    a = analyse(plant_from_text(text))
    assert a.relative_degree == 2


def test_uncontrollable_plant():
    text = GOOD.replace('f = ["x2", "-k*x1 - x2"]', 'f = ["-x1", "-x2"]').replace('g = ["0", "c"]', 'g = ["c", "0"]')
    a = analyse(plant_from_text(text))
    assert not a.controllable and a.controllability_rank == 1
    assert "not controllable" in a.failure


def test_ball_beam_is_not_involutive():
    a = analyse(load_plant(PLANTS_DIR / "ball_beam.toml"))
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
    a = analyse(plant_from_text(text))
    assert not a.involutive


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
    a = analyse(plant_from_text(text))
    assert a.relative_degree == 5
    assert any("not Hurwitz" in w for w in a.warnings)


def test_truncated_exponential_is_hurwitz_only_up_to_degree_4():
    # the fact behind the warning (docs/paper-analysis.md sec. 3), checked independently with numpy
    from math import factorial
    for deg, tau in [(2, 0.6), (3, 0.88), (4, 1.0), (5, 1.0), (5, 0.3), (6, 1.0)]:
        coeffs = [tau ** i / factorial(i) for i in range(deg + 1)][::-1]
        stable = bool(np.all(np.roots(coeffs).real < 0))
        assert stable == (deg <= 4), deg


def test_tora_controllability_rank_drops_where_cos_theta_vanishes():
    # the claim of plants/tora.toml: rank [g, ad_f g, ad_f^2 g, ad_f^3 g] = 4 generically, 3 at theta = pi/2
    from dtnmpc_cli.analysis import brackets
    p = load_plant(PLANTS_DIR / "tora.toml")
    C = sp.Matrix.hstack(*brackets(p.f, p.g, p.states, 4)).subs(p.nominal_substitutions())
    fn = sp.lambdify(list(p.states), C, "numpy")
    for theta, rank in [(0.3, 4), (1.2, 4), (np.pi / 2, 3), (-np.pi / 2, 3)]:
        M = np.array(fn(0.2, -0.1, theta, 0.4), dtype=float)
        assert np.linalg.matrix_rank(M, tol=1e-9 * np.abs(M).max()) == rank, theta


def test_bracket_growth_is_bounded_and_reported():
    # coupled trigonometric 8-state plant: ad_f^k g grows about tenfold per order
    n = 8
    st = [f"x{i}" for i in range(1, n + 1)]
    f = [f"x{i % n + 1}*sin(x{(i + 1) % n + 1}) + cos(x{i})*x{(i + 2) % n + 1}" for i in range(1, n + 1)]
    q = lambda items: "[" + ", ".join(f'"{e}"' for e in items) + "]"
    text = (f'name = "c8"\n[model]\nstates = {q(st)}\ninput = "u"\nf = {q(f)}\n'
            f'g = {q(["0"] * (n - 1) + ["1"])}\nh = "x1"\n[simulation]\ndt = 0.01\nt_final = 1.0\n'
            f'x0 = {[0.1] * n}\n[controllers.flc]\nbessel_settling_time = 2.0\n')
    import time
    start = time.perf_counter()
    a = analyse(plant_from_text(text))
    assert time.perf_counter() - start < 60
    assert a.relative_degree == 4
    assert a.controllable is None and a.involutive is None and a.input_state_linearizable is None
    assert any("not determined" in n for n in a.notes)
    assert a.failure is None  # undetermined is not a failure


# --- the numeric zero test: relative to each expression's scale, or "not determined" -------

import time

from dtnmpc_cli.analysis import _Sampler, expanded_size, is_identically_zero, numeric_rank, tidy_derivative


def one_state(g, f="-x", x0="1.0", h="x", params=""):
    return plant_from_text(f'''
name = "one"
[parameters]
{params}
[model]
states = ["x"]
input = "u"
f = ["{f}"]
g = ["{g}"]
h = "{h}"
[simulation]
dt = 0.01
t_final = 1.0
x0 = [{x0}]
[controllers.flc]
bessel_settling_time = 1.0
''')


@pytest.mark.parametrize("gain", ["1e-3", "1e-11", "1e-15", "1e-60", "1e-250", "-3e-200"])
@pytest.mark.parametrize("g", ["kg", "kg*(1 + x**2)", "kg*cos(x)**2 + kg", "kg*exp(x)"])
def test_small_input_gain_is_not_zero(gain, g):
    a = analyse(one_state(g, params=f"kg = {gain}"))
    assert a.relative_degree == 1
    assert a.decoupling_at_x0 != 0.0
    assert a.failure is None


@pytest.mark.parametrize("scale", ["1", "1e-12", "1e-200", "1e12", "1e200"])
def test_zero_up_to_round_off_is_zero_at_every_scale(scale):
    # L_g h = kg*(sin^2 + cos^2 - 1) + kg*(x - x**2/x) = 0 identically: rho = 2, not 1
    text = GOOD.replace("k = 2.0", f"k = 2.0\nkg = {scale}").replace(
        'g = ["0", "c"]', 'g = ["kg*(sin(x2)**2 + cos(x2)**2 - 1)*(x1 + 3)", "kg"]')
    assert analyse(plant_from_text(text)).relative_degree == 2


@pytest.mark.parametrize("g", ["exp(x + 1000)", "(x**2 + 1e150)**3", "cosh(800 + x)",
                               "exp(1000*(1 + x**2))"])
def test_overflow_everywhere_is_not_determined_never_a_verdict(g):
    a = analyse(one_state(g))
    assert a.relative_degree is None
    assert a.relative_degree_undetermined
    assert "not determined" in a.failure and "never reaches" not in a.failure
    assert a.controllable is not False


@pytest.mark.parametrize("entry", ["exp(x1 + 1000)", "(x1**2 + 1e150)**3"])
def test_rank_from_overflowing_rows_is_not_determined(entry):
    text = GOOD.replace('g = ["0", "c"]', f'g = ["0", "c*{entry}"]')
    p = plant_from_text(text)
    sampler = _Sampler(p)
    assert numeric_rank(sp.Matrix([[sp.exp(p.states[0] + 1000), 0], [0, 1]]), sampler) is None
    a = analyse(p)
    assert a.controllable is None and a.involutive is not False
    assert "not controllable" not in (a.failure or "")


def test_full_rank_at_one_state_is_enough():
    p = one_state("sqrt(x - 5)", f="5 - x", x0="6.0")
    x = p.states[0]
    assert numeric_rank(sp.Matrix([[sp.sqrt(x - 5)]]), _Sampler(p)) == 1


@pytest.mark.parametrize("c", [5, 20, -7.5])
@pytest.mark.parametrize("g", ["sqrt(x - {c})", "log(x - {c})", "sqrt(x - {c})*(1/(x + 1) + 1/(x + 2))",
                               "asin(x - {c} - 0.5)"])
def test_domain_away_from_the_sample_box_uses_states_near_x0(c, g):
    start = time.process_time()
    a = analyse(one_state(g.format(c=c), f=f"{c} - x", x0=f"{c + 0.6}"))
    assert a.relative_degree == 1 and a.failure is None
    assert time.process_time() - start < 10


def test_is_identically_zero_is_three_valued():
    p = one_state("1")
    x = p.states[0]
    s = _Sampler(p)
    assert is_identically_zero(sp.sin(x) ** 2 + sp.cos(x) ** 2 - 1, s) is True
    assert is_identically_zero(sp.Float(1e-13) * x, s) is False
    assert is_identically_zero(sp.exp(x + 1000) - sp.exp(x + 1000) * sp.cos(x) ** 2, s) is None


# --- bounded symbolic work: every family ends within seconds of CPU time --------------------

def _params(k):
    return "\n".join(f"a{i} = {i + 1}.0" for i in range(k))


@pytest.mark.parametrize("k", [12, 16, 24])
def test_products_of_many_binomials_are_bounded(k):
    g = "*".join(f"(x+a{i})" for i in range(k))
    start = time.process_time()
    a = analyse(one_state(g, params=_params(k)))
    assert a.relative_degree == 1
    assert time.process_time() - start < 15


@pytest.mark.parametrize("k", [8, 10, 12])
@pytest.mark.parametrize("shape", ["{s}", "sqrt(x-5)*({s})"])
def test_sums_of_reciprocals_are_bounded(k, shape):
    g = shape.format(s="+".join(f"1/(x+a{i})" for i in range(k)))
    start = time.process_time()
    a = analyse(one_state(g, f="5-x" if "sqrt" in shape else "-x", x0="6.0", params=_params(k)))
    assert a.relative_degree == 1
    assert time.process_time() - start < 15


def test_nested_power_sum_is_bounded_and_honest():
    text = GOOD.replace('g = ["0", "c"]', 'g = ["((x1+x2+2)**99+1)**99", "1"]').replace(
        "x0 = [1.0, 0.0]", "x0 = [0.1, 0.0]")
    start = time.process_time()
    a = analyse(plant_from_text(text))
    assert time.process_time() - start < 15
    assert a.relative_degree == 1
    assert a.decoupling_at_x0 is None and "cannot be evaluated at x0" in a.failure


# --- tidy_derivative ------------------------------------------------------------------------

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


def _condition(entry: str) -> str:
    """The condition of a singular-set entry, without its "(sources)" suffix."""
    return entry.split(" (")[0]


MAGLEV_TEXT = '''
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
[simulation]
dt = 0.01
t_final = 3.0
x0 = [0.024, 0.0, 2.377]
reference = 0.02
[controllers.dtnmpc]
Ty = 0.1
lambda = 1.8e-7
kh = 10
Rbar = 0.1
'''


@pytest.mark.parametrize("text, condition", [
    (MAGLEV_TEXT, "i = 0"),                                                  # decoupling -2 k i/(m L z^2)
    (GOOD.replace('g = ["0", "c"]', 'g = ["0", "c*x1**2"]'), "x1 = 0"),       # c x1^2, det -c^2 x1^4
    (GOOD.replace('g = ["0", "c"]', 'g = ["0", "c*cos(x1)"]'), "cos(x1) = 0"),
    ((PLANTS_DIR / "cart_pendulum.toml").read_text(), "cos(theta) = 0"),
])
def test_singular_set_lists_each_condition_once_with_all_its_sources(text, condition):
    """A factor of both the decoupling term and the controllability determinant is one entry."""
    a = analyse(plant_from_text(text))
    conditions = [_condition(s) for s in a.singular_set]
    assert len(conditions) == len(set(conditions)), a.singular_set
    (entry,) = [s for s in a.singular_set if _condition(s) == condition]
    assert entry == f"{condition} (decoupling term; controllability rank drops)"


def test_singular_set_keeps_a_lone_source_as_before():
    # the decoupling term x1 - 1 (g = [0, x1 - 1]): det[g, ad_f g] = -(x1 - 1)^2 shares the factor
    text = GOOD.replace('g = ["0", "c"]', 'g = ["0", "x1 - 1"]')
    a = analyse(plant_from_text(text))
    assert a.singular_set == ("x1 - 1 = 0 (decoupling term; controllability rank drops)",)
    # only the determinant vanishes (relative degree 1, output x2, g = [x1, 1], decoupling 1)
    text = GOOD.replace('g = ["0", "c"]', 'g = ["x1", "1"]').replace('h = "x1"', 'h = "x2"')
    a = analyse(plant_from_text(text))
    assert a.singular_set == ("k*x1**2 + x1 - x2 + 1 = 0 (controllability rank drops)",)
    # only the decoupling term vanishes (x1 (1 + x2^2)): listed without a source, as ever
    text = GOOD.replace('g = ["0", "c"]', 'g = ["0", "1 + x2**2"]').replace('h = "x1"', 'h = "x1*x2"')
    a = analyse(plant_from_text(text))
    assert a.singular_set == ("x1 = 0",)


@pytest.mark.parametrize("name", sorted(p.stem for p in PLANTS_DIR.glob("*.toml")))
def test_shipped_plants_list_no_condition_twice(name):
    a = analyse(load_plant(PLANTS_DIR / f"{name}.toml"))
    conditions = [_condition(s) for s in a.singular_set]
    assert len(conditions) == len(set(conditions)), a.singular_set


# --- verdicts do not depend on units -------------------------------------------------------

def scaled_plant(states, f, g, h, x_scales, u_scale, t_scale, params=None):
    """The plant in the units x_i = c_i z_i, u = d w, t = tau s (text of a plant file).

    z' = tau C^-1 (f(C z) + g(C z) d w): each state, the input and time get their own unit.
    """
    import re

    def sub(e):
        for s, c in zip(states, x_scales):
            e = re.sub(rf"\b{s}\b", f"({c!r}*{s})", e)
        return e
    fz = [f"({float(t_scale)!r}/{float(c)!r})*({sub(e)})" for e, c in zip(f, x_scales)]
    gz = [f"({float(t_scale * u_scale)!r}/{float(c)!r})*({sub(e)})" for e, c in zip(g, x_scales)]
    par = "".join(f"{k} = {v!r}\n" for k, v in (params or {}).items())
    text = (f'name = "scaled"\n[parameters]\n{par}[model]\nstates = {states!r}\ninput = "u"\n'
            f"f = {fz!r}\ng = {gz!r}\nh = {sub(h)!r}\n[simulation]\ndt = 0.01\nt_final = 1.0\n"
            f"x0 = {[0.0] * len(states)!r}\nreference = 0.0\n[controllers.flc]\n"
            "bessel_settling_time = 1.0\n").replace("'", '"')
    return plant_from_text(text)


_MOTOR = dict(J=1e-5, b=1e-6, K=0.02, R=0.5, L=1e-4)
#: (states, f, g, h, params, controllable, involutive); outputs with rho < n where possible,
#: so that the verdict rests on the rank tests alone (not on the relative degree n).
#: "twin-modes" is uncontrollable through equal coefficients, not through a zero row: once the
#: units are folded into float constants, its exact symbolic rank may come out 2 while the numeric
#: rank is 1, so the verdict may be "not determined" (None), but never "controllable".
UNIT_FAMILY = {
    "dc-motor": (["th", "w", "i"], ["w", "(K*i - b*w)/J", "(-R*i - K*w)/L"], ["0", "0", "1/L"], "i",
                 _MOTOR, True, True),
    "fast-chain": (["x1", "x2", "x3", "x4"], ["a*x2", "a*x3", "a*x4", "0"], ["0", "0", "0", "1"], "x4",
                   {"a": 3000.0}, True, True),
    "nonlinear-involutive": (["x1", "x2", "x3"], ["x2 + x1**2", "a*x3", "0"], ["0", "0", "2 + cos(x1)"],
                             "x2", {"a": 3000.0}, True, True),
    "not-involutive": (["x1", "x2", "x3"], ["x3**2 + x2", "x3", "0"], ["0", "0", "1"], "x2", {}, True, False),
    "motor-with-decoupled-mode": (["th", "w", "i", "x4"], ["w", "(K*i - b*w)/J", "(-R*i - K*w)/L", "-x4"],
                                  ["0", "0", "1/L", "0"], "i", _MOTOR, False, None),
    "twin-modes": (["x1", "x2"], ["-p*x1", "-p*x2"], ["1", "1"], "x1", {"p": 2000.0}, (False, None), True),
}


@pytest.mark.parametrize("name", sorted(UNIT_FAMILY))
@settings(max_examples=12, deadline=None, derandomize=True)
@given(exponents=st.lists(st.integers(-6, 6), min_size=6, max_size=6))
def test_controllability_and_involutivity_do_not_depend_on_units(name, exponents):
    states, f, g, h, params, controllable, involutive = UNIT_FAMILY[name]
    n = len(states)
    x_scales = [10.0 ** e for e in exponents[:n]] + [10.0 ** exponents[0]] * max(0, n - 4)
    x_scales = x_scales[:n]
    plant = scaled_plant(states, f, g, h, x_scales, 10.0 ** exponents[4], 10.0 ** exponents[5], params)
    a = analyse(plant)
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
    rank = numeric_rank(sp.Matrix.hstack(*a.brackets), _Sampler(plant))
    assert (rank == n) is (controllable is True)
    if involutive is not None:
        assert a.involutive is involutive


@pytest.mark.parametrize("scale", [1e-6, 1e-3, 1.0, 1e3, 1e6])
@pytest.mark.parametrize("name", sorted(UNIT_FAMILY))
def test_unit_family_at_uniform_extreme_scales(name, scale):
    states, f, g, h, params, controllable, involutive = UNIT_FAMILY[name]
    n = len(states)
    for x_scales, u_scale, t_scale in (([scale] * n, 1.0, 1.0), ([1.0] * n, scale, 1.0),
                                       ([1.0] * n, 1.0, scale),
                                       ([scale ** (k % 2 * 2 - 1) for k in range(n)], scale, 1 / scale)):
        a = analyse(scaled_plant(states, f, g, h, x_scales, u_scale, t_scale, params))
        allowed = controllable if isinstance(controllable, tuple) else (controllable,)
        assert a.controllable in allowed, (x_scales, u_scale, t_scale, a.controllability_rank)
        if involutive is not None:
            assert a.involutive is involutive


@pytest.mark.parametrize("path", ["motor", "chain"])
def test_relative_degree_n_implies_controllable(path):
    # review reproducers: rho = n, yet a raw singular-value cutoff said rank 2 of 3 (exit 1)
    states, f, g, h, params, *_ = UNIT_FAMILY["dc-motor" if path == "motor" else "fast-chain"]
    a = analyse(scaled_plant(states, f, g, "th" if path == "motor" else "x1", [1.0] * len(states),
                             1.0, 1.0, params))
    assert a.relative_degree == len(states) and a.decoupling_at_x0
    assert a.controllable and a.controllability_rank == len(states) and a.failure is None


# --- square MIMO plants -----------------------------------------------------------------------

MIMO_DIR = PLANTS_DIR  # the square MIMO plants ship with the others


def _mimo_text(states, inputs, f, g, h, x0, reference=None):
    ref = "" if reference is None else f"reference = {reference}\n"
    return f'''
name = "mimo-test"
[model]
states = {states!r}
inputs = {inputs!r}
f = {f!r}
g = {g!r}
h = {h!r}
[simulation]
dt = 0.01
t_final = 1.0
x0 = {x0!r}
{ref}[controllers.flc]
bessel_settling_time = 1.0
'''.replace("'", '"')


def _num(expr, plant, x):
    fn = sp.lambdify(list(plant.states) + list(plant.parameters), expr, "numpy")
    return np.asarray(fn(*x, *plant.parameter_values), dtype=float)


def test_two_link_arm_decoupling_matrix_is_the_inverse_mass_matrix():
    """A(x) = M(q)^-1 for outputs q1, q2 (relative degree [2, 2]), against numpy's inverse of the
    mass matrix written by hand (Spong et al. sec. 7.4) at random joint angles."""
    p = load_plant(MIMO_DIR / "two_link_arm.toml")
    a = analyse(p)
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
    c2 = np.cos(p.x0[1])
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
    text = _mimo_text(names, ["u1", "u2"], [lin(r) for r in a_mat],
                      [[str(int(v)) for v in r] for r in b_mat], [lin(r) for r in c_mat],
                      [0.3, -0.2, 0.1, 0.4], "[0.0, 0.0]")
    try:
        p = plant_from_text(text)
    except Exception as exc:  # a row of C equal to another gives duplicate default names
        pytest.skip(f"degenerate draw: {exc}")
    a = analyse(p)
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
    p = load_plant(path)
    a = analyse(p)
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


def test_mimo_controllability_and_involutivity_by_hand():
    """A linear plant: G_i are constant distributions (involutive), rank of [B, AB, ...] by hand;
    the planar VTOL with eps = 0: G_1 is not involutive (the bracket [g_1, ad_f g_2] =
    [0, -cos th, 0, -sin th, 0, 0] is perpendicular to g_1 in the (dx, dy) plane) and A(x) has rank 1."""
    from conftest import MIMO_GOOD
    p = plant_from_text(MIMO_GOOD)
    a = analyse(p)
    assert a.controllable is True and a.controllability_rank == 4
    assert a.distribution_ranks == (2, 4, 4, 4)
    assert a.distribution_involutive == (True, True, True)
    assert a.input_state_linearizable is True
    assert a.relative_degrees == (2, 2)
    np.testing.assert_allclose(a.decoupling_matrix_at_x0, [[1.0, 0.5], [0.0, 1.0]])

    v = load_plant(MIMO_DIR / "planar_vtol.toml")
    b = analyse(v)
    assert b.relative_degrees == (2, 2)
    assert b.decoupling_rank == 1
    assert b.distribution_ranks[0] == 2 and b.distribution_involutive[0] is True
    assert b.distribution_involutive[1] is False
    assert any(n.startswith("G_1 ") and "[g_1, ad_f g_2]" in n for n in b.notes)
    assert b.input_state_linearizable is False and b.controllable is True
    assert "singular at every state" in b.failure


def test_mimo_decoupling_singular_at_x0_only():
    """A(x) = [[1, 0], [0, x1]] is invertible except on x1 = 0, where x0 lies: not defined at x0."""
    text = _mimo_text(["x1", "x2"], ["u1", "u2"], ["0", "0"], [["1", "0"], ["0", "x1"]], ["x1", "x2"],
                      [0.0, 1.0], "[0.5, 0.5]")
    a = analyse(plant_from_text(text))
    assert a.relative_degrees == (1, 1)
    assert a.decoupling_rank == 2
    assert "not defined at the initial state" in a.failure and "singular" in a.failure
    assert a.singular_set == ("x1 = 0",)
    # the same plant from x0 off the singular set is fine
    b = analyse(plant_from_text(text.replace("x0 = [0.0, 1.0]", "x0 = [0.2, 1.0]")))
    assert b.failure is None and b.zero_dynamics_dimension == 0


def test_mimo_output_not_reached_has_no_relative_degree():
    text = _mimo_text(["x1", "x2", "x3"], ["u1", "u2"], ["x2", "0", "-x3"], [["0", "0"], ["1", "1"], ["0", "0"]],
                      ["x1", "x3"], [0.1, 0.0, 0.2])
    a = analyse(plant_from_text(text))
    assert a.relative_degrees is None
    assert len(a.output_lie_derivatives[1]) == 4  # h_2, L_f h_2 .. L_f^3 h_2: never reached
    assert "not controllable" in a.failure  # an output no input reaches makes the plant uncontrollable


def test_mimo_relative_degree_five_warns_per_output():
    states = [f"x{i}" for i in range(1, 7)]
    f = ["x2", "x3", "x4", "x5", "0", "0"]
    g = [["0", "0"]] * 4 + [["1", "0"], ["0", "1"]]
    a = analyse(plant_from_text(_mimo_text(states, ["u1", "u2"], f, g, ["x1", "x6"], [0.0] * 6)))
    assert a.relative_degrees == (5, 1)
    assert [w for w in a.warnings if "relative degree 5" in w and "output x1" in w]
    assert not [w for w in a.warnings if "output x6" in w]


def test_siso_analysis_has_the_vector_fields_with_m_1():
    for name in ("pendulum.toml", "two_tank.toml", "flexible_joint.toml"):
        p = load_plant(PLANTS_DIR / name)
        a = analyse(p)
        assert a.m == 1
        assert a.relative_degrees == (a.relative_degree,)
        assert a.output_lie_derivatives == (a.lie_derivatives,)
        assert a.decoupling_matrix.shape == (1, 1) and a.decoupling_matrix[0, 0] == a.decoupling_term
        np.testing.assert_array_equal(a.decoupling_matrix_at_x0, [[a.decoupling_at_x0]])
        assert a.decoupling_determinant == a.decoupling_term
        assert a.zero_dynamics_dimension == p.n - a.relative_degree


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
    with_sign, without = analyse(plant_from_text(THREE_TANK_SIGN)), analyse(plant_from_text(smooth))
    assert without.zeros is not None and len(without.zeros) == 1
    assert with_sign.zeros is not None and with_sign.minimum_phase is True
    np.testing.assert_allclose(np.real(with_sign.zeros), np.real(without.zeros), rtol=1e-9)
    # the zero of x2' = -(k1 + k3) ... linearised by hand: d/dh2 of the h2 row at x* with h1, h3 held
    x = without.zero_dynamics_equilibrium[0]
    k, A = 2.2147e-4, 0.0154
    by_hand = (-k / (2 * np.sqrt(x[0] - x[1])) - k / (2 * np.sqrt(x[2] - x[1])) - k / (2 * np.sqrt(x[1]))) / A
    np.testing.assert_allclose(np.real(with_sign.zeros[0]), by_hand, rtol=1e-9)
