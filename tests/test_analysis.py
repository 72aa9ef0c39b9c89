"""Symbolic analysis against hand derivations and the paper's printed brackets (sec. 4.1)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
import sympy as sp

from conftest import GOOD, PLANTS_DIR, plant_from_text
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

from dtnmpc_cli.analysis import (_Sampler, expanded_size, is_identically_zero, numeric_rank,
                                 tidy_derivative)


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
