"""The singular set (dtnmpc_cli.analysis.singular_set): each condition once, with all its sources."""

from __future__ import annotations

import pytest
from analysis_plants import mimo_text
from conftest import GOOD, PLANTS_DIR, plant_from_text

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.pipeline import load_plant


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
    a = analyse(*plant_from_text(text))
    conditions = [_condition(s) for s in a.singular_set]
    assert len(conditions) == len(set(conditions)), a.singular_set
    (entry,) = [s for s in a.singular_set if _condition(s) == condition]
    assert entry == f"{condition} (decoupling term; controllability rank drops)"


def test_singular_set_keeps_a_lone_source_as_before():
    # the decoupling term x1 - 1 (g = [0, x1 - 1]): det[g, ad_f g] = -(x1 - 1)^2 shares the factor
    text = GOOD.replace('g = ["0", "c"]', 'g = ["0", "x1 - 1"]')
    a = analyse(*plant_from_text(text))
    assert a.singular_set == ("x1 - 1 = 0 (decoupling term; controllability rank drops)",)
    # only the determinant vanishes (relative degree 1, output x2, g = [x1, 1], decoupling 1)
    text = GOOD.replace('g = ["0", "c"]', 'g = ["x1", "1"]').replace('h = "x1"', 'h = "x2"')
    a = analyse(*plant_from_text(text))
    assert a.singular_set == ("k*x1**2 + x1 - x2 + 1 = 0 (controllability rank drops)",)
    # only the decoupling term vanishes (x1 (1 + x2^2)): listed without a source, as ever
    text = GOOD.replace('g = ["0", "c"]', 'g = ["0", "1 + x2**2"]').replace('h = "x1"', 'h = "x1*x2"')
    a = analyse(*plant_from_text(text))
    assert a.singular_set == ("x1 = 0",)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(p.stem for p in PLANTS_DIR.glob("*.toml")))
def test_shipped_plants_list_no_condition_twice(name):
    a = analyse(*load_plant(PLANTS_DIR / f"{name}.toml"))
    conditions = [_condition(s) for s in a.singular_set]
    assert len(conditions) == len(set(conditions)), a.singular_set


def test_vanishing_decoupling_term_is_located():
    text = GOOD.replace('g = ["0", "c"]', 'g = ["0", "c*cos(x1)"]')
    a = analyse(*plant_from_text(text))
    assert a.relative_degree == 2
    assert any("cos(x1) = 0" in s for s in a.singular_set)


def test_mimo_decoupling_singular_at_x0_only():
    """A(x) = [[1, 0], [0, x1]] is invertible except on x1 = 0, where x0 lies: not defined at x0."""
    text = mimo_text(["x1", "x2"], ["u1", "u2"], ["0", "0"], [["1", "0"], ["0", "x1"]], ["x1", "x2"],
                      [0.0, 1.0], "[0.5, 0.5]")
    a = analyse(*plant_from_text(text))
    assert a.relative_degrees == (1, 1)
    assert a.decoupling_rank == 2
    assert "not defined at the initial state" in a.failure and "singular" in a.failure
    assert a.singular_set == ("x1 = 0",)
    # the same plant from x0 off the singular set is fine
    b = analyse(*plant_from_text(text.replace("x0 = [0.0, 1.0]", "x0 = [0.2, 1.0]")))
    assert b.failure is None and b.zero_dynamics_dimension == 0


def test_the_determinant_uses_sin_squared_plus_cos_squared_is_one_when_it_shortens():
    import sympy as sp

    from dtnmpc_cli.analysis.singular_set import symbolic_determinant
    th, eps, q = sp.symbols("th eps q", real=True)
    rot = sp.Matrix([[sp.cos(th), -eps * sp.sin(th)], [sp.sin(th), eps * sp.cos(th)]])
    assert symbolic_determinant(rot) == eps  # not eps*(sin(th)**2 + cos(th)**2)
    only_cos = sp.Matrix([[1, sp.cos(q) ** 2], [1, 2]])
    assert symbolic_determinant(only_cos) == sp.factor(only_cos.det())  # nothing to apply: as before
