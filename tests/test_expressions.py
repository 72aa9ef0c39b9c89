"""The safe expression parser: allowlist, guards against hostile input, fuzzing."""

from __future__ import annotations

import math
import time

import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from dtnmpc_cli.errors import ExpressionError
from dtnmpc_cli.expressions import FUNCTIONS, Name, check_identifier, parse_complex, parse_expression

x = sp.Symbol("x", real=True)
NAMES = {"x": Name(x), "k": Name(sp.Symbol("k", real=True), 2.0)}


def test_basic_expression_matches_hand_built_sympy():
    expr, value = parse_expression("-k*sin(x) + x**2/3 - pi", NAMES)
    k = NAMES["k"].symbol
    assert sp.simplify(expr - (-k * sp.sin(x) + x ** 2 / 3 - sp.pi)) == 0
    assert value is None  # depends on a state


def test_constant_expression_has_value():
    expr, value = parse_expression("k*pi/4 + sqrt(k**2)", NAMES)
    assert value == pytest.approx(2 * math.pi / 4 + 2.0, rel=1e-15)


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_every_listed_function_parses(name):
    arity = FUNCTIONS[name][2]
    text = f"{name}({', '.join(['0.5'] * arity)})"
    _, value = parse_expression(text, NAMES)
    assert math.isfinite(value)


def test_numbers_pass_through():
    assert parse_expression(3, NAMES)[1] == 3.0
    assert parse_expression(0.25, NAMES)[1] == 0.25


@pytest.mark.parametrize("text, fragment", [
    ("__import__('os')", "unknown function"),
    ("x.real", "attribute"),
    ("(lambda: 1)()", "lambda"),
    ("[1, 2]", "list"),
    ("x if x else 1", "if"),
    ("x ^ 2", "**"),
    ("x // 2", "//"),
    ("x < 1", "comparison"),
    ("open('f')", "unknown function"),
    ("sin(x, x)", "argument"),
    ("sin", "function"),
    ("y", "unknown name 'y'"),
    ("t", "time"),
    ("'abc'", "string"),
    ("1j", "complex"),
    ("", "empty"),
    ("x +", "cannot parse"),
    ("k/0", "division by zero"),
    ("log(0)", "undefined"),
    ("sqrt(-1)", "undefined"),
    ("1e308*10", "exceeds"),
    ("x**1000", "exponent"),
    ("9**9**9**9", "exceeds"),
    ("exp(exp(exp(1000)))", "overflows"),
    ("(" * 100 + "x" + ")" * 100, "nested"),
    ("x+" * 600 + "x", "characters"),
    ("x\u00e9", "ASCII"),
])
def test_refused(text, fragment):
    with pytest.raises(ExpressionError) as info:
        parse_expression(text, NAMES)
    assert fragment.lower() in str(info.value).lower()


def test_time_allowed_in_reference():
    tsym = sp.Symbol("t", real=True)
    expr, _ = parse_expression("sin(t)", NAMES, allow_time=True, time_symbol=tsym)
    assert expr == sp.sin(tsym)


@pytest.mark.parametrize("text", ["9**9**9**9", "2**2**2**2**2**2**2", "exp(exp(exp(exp(9))))",
                                  "-" * 950 + "1", "(" * 41 + "1" + ")" * 41,
                                  "10**300*10**300*10**300", "1" * 999])
def test_hostile_expressions_refused_quickly(text):
    start = time.perf_counter()
    with pytest.raises(ExpressionError):
        parse_expression(text, NAMES)
    assert time.perf_counter() - start < 0.5


@pytest.mark.parametrize("name", ["theta", "x_1", "Kb2"])
def test_identifiers_accepted(name):
    assert check_identifier(name) == name


@pytest.mark.parametrize("name", ["1x", "sin", "t", "pi", "lambda", "a.b", "", "_x", "x" * 40, "é"])
def test_identifiers_refused(name):
    with pytest.raises(ValueError):
        check_identifier(name)


def test_parse_complex():
    assert parse_complex("-4+4.59j") == complex(-4, 4.59)
    assert parse_complex("-4-4.59i") == complex(-4, -4.59)
    assert parse_complex(-2) == complex(-2, 0)
    with pytest.raises(ExpressionError):
        parse_complex("__import__('os')")
    with pytest.raises(ExpressionError):
        parse_complex("nan")


ALPHABET = "x k pi t sin cos exp log sqrt abs ( ) + - * / ** , . 0 1 2 9 e j [ ] ' \" lambda : _ ^ % 1e308"


@settings(max_examples=400, deadline=None)
@given(st.one_of(
    st.text(max_size=80),
    st.lists(st.sampled_from(ALPHABET.split(" ")), max_size=40).map("".join),
    st.lists(st.sampled_from(ALPHABET.split(" ")), max_size=40).map(" ".join),
))
def test_fuzz_parser_only_raises_our_error_and_is_fast(text):
    start = time.perf_counter()
    try:
        expr, value = parse_expression(text, NAMES, allow_time=True)
    except ExpressionError:
        pass
    else:
        assert isinstance(expr, sp.Basic)
        assert value is None or math.isfinite(value)
    assert time.perf_counter() - start < 0.5


# --- limits apply to what sympy folds, not to each written operand --------------------------

@settings(max_examples=150, deadline=None)
@given(st.integers(2, 100), st.integers(2, 100), st.sampled_from(["x", "(x+2)", "(k*x+1)", "sin(x)"]))
def test_nested_power_limit_applies_to_the_folded_exponent(p, q, base):
    text = f"({base}**{p})**{q}"
    start = time.perf_counter()
    if p * q > 100:
        with pytest.raises(ExpressionError, match="effective exponent"):
            parse_expression(text, NAMES)
    else:
        expr, _ = parse_expression(text, NAMES)
        assert isinstance(expr, sp.Pow) and abs(expr.exp) <= 100
    assert time.perf_counter() - start < 0.5


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(1, 99), min_size=2, max_size=6))
def test_products_of_powers_fold_under_the_same_limit(exponents):
    text = "*".join(f"x**{e}" for e in exponents)
    if sum(exponents) > 100:
        with pytest.raises(ExpressionError, match="effective exponent"):
            parse_expression(text, NAMES)
    else:
        assert parse_expression(text, NAMES)[0] == x ** sum(exponents)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.integers(1, 300), min_size=2, max_size=20), st.sampled_from(["10**{e}", "1e{e}", "-1e{e}"]),
       st.sampled_from(["x*{c}", "-x*{c}", "{c}*x", "(x+1)*{c}", "sin(x)*{c}"]))
def test_constants_collected_through_a_state_stay_within_the_limit(exponents, number, shape):
    text = shape.replace("{c}", "*".join(number.replace("{e}", str(e)) for e in exponents))
    start = time.perf_counter()
    if sum(exponents) > 300:
        with pytest.raises(ExpressionError, match="1e.300"):
            parse_expression(text, NAMES)
    else:
        parse_expression(text, NAMES)
    assert time.perf_counter() - start < 0.5


@pytest.mark.parametrize("text", [
    "1e200*(x*1e200 + 1)", "(x + 1e300) + 1e300", "x*10**300*10**300", "-x*1e300*1e300",
    "x/1e-300/1e-300", "(x*1e300)*(x*1e300)", "x*1e-300*1e-300",
])
def test_collected_constants_refused(text):
    with pytest.raises(ExpressionError, match="1e.300"):
        parse_expression(text, NAMES)


def test_constants_below_the_limit_still_parse():
    expr, _ = parse_expression("x*1e150*1e150", NAMES)
    assert expr == sp.Float(1e300) * x or float(expr / x) == pytest.approx(1e300)


@pytest.mark.parametrize("name", ["x\n", "x\r\n", "x ", " x", "x\t", "x\n\n", "theta\n"])
def test_identifier_must_match_in_full(name):
    with pytest.raises(ValueError):
        check_identifier(name)


@pytest.mark.parametrize("text, names", [
    ("-x*1.e+3", {"x"}), ("2e5*x", {"x"}), ("1E-3 + e", {"e"}), ("x*1.5e-3", {"x"}),
    ("e*2 + sin(e)", {"e", "sin"}), ("E1", {"E1"}), ("1.e3", set()), ("x +", set()),
])
def test_names_used_reads_the_syntax_tree(text, names):
    from dtnmpc_cli.expressions import names_used
    assert names_used(text) == names


@pytest.mark.parametrize("text", ["10,0", "0,1", "-3,25", " 2,5 "])
def test_decimal_comma_hint(text):
    with pytest.raises(ExpressionError, match="decimal point"):
        parse_expression(text, NAMES)


# --- long flat sums and products are one level; real nesting is still refused -------------------

_MANY = {f"p{i}": Name(sp.Symbol(f"p{i}", real=True)) for i in range(200)}
_MANY_NUMERIC = {f"q{i}": Name(sp.Symbol(f"q{i}", real=True), float(i + 1)) for i in range(200)}


@pytest.mark.parametrize("sep", ["+", "-", "+-"])
def test_flat_sum_of_200_terms_parses_exactly(sep):
    names = [f"p{i}" for i in range(200)]
    seps = [sep[i % len(sep)] for i in range(199)]
    text = names[0] + "".join(s + n for s, n in zip(seps, names[1:]))
    assert len(text) <= 1000
    expr, value = parse_expression(text, _MANY)
    sym = [_MANY[n].symbol for n in names]
    expected = sym[0] + sp.Add(*[(s if c == "+" else -s) for c, s in zip(seps, sym[1:])])
    assert sp.expand(expr - expected) == 0 and value is None


def test_flat_constant_sum_and_product_evaluate_exactly_left_to_right():
    # 1 - 2 + 3 - ... - 200 = -100, with Python's own left-to-right float evaluation
    text = "".join(("" if i == 1 else ("-" if i % 2 == 0 else "+")) + str(i) for i in range(1, 201))
    assert len(text) <= 1000
    expr, value = parse_expression(text, {})
    assert value == -100.0 and expr == -100
    prod_text = "*".join(f"q{i}" for i in range(60)) + "/" + "/".join(f"q{i}" for i in range(60, 120))
    assert len(prod_text) <= 1000
    expr, value = parse_expression(prod_text, _MANY_NUMERIC)
    py = 1.0
    for i in range(60):
        py *= float(i + 1)
    for i in range(60, 120):
        py /= float(i + 1)
    assert value == py  # the same operations in the same order: bit for bit


def test_a_long_flat_sum_costs_no_recursion():
    import sys
    text = "+".join(f"p{i}" for i in range(200))
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(150)  # far below the 200 terms: a recursive walk would fail
    try:
        expr, _ = parse_expression(text, _MANY)
    finally:
        sys.setrecursionlimit(old)
    assert len(expr.args) == 200


@pytest.mark.parametrize("text", [
    "(" * 41 + "x" + ")" * 41,
    "sin(" * 41 + "x" + ")" * 41,
    "x" + "**x" * 45,                      # a power chain nests one level per operator
    "-" * 45 + "x",
    "x+(" * 41 + "x" + ")" * 41,           # parenthesised sums are nesting, not one flat sum
    "x*(x+(" * 20 + "x" + "))" * 20,
])
def test_genuinely_deep_nesting_is_still_refused(text):
    assert len(text) <= 1000
    with pytest.raises(ExpressionError, match="nested deeper|too complex|exponent"):
        parse_expression(text, NAMES)


@pytest.mark.parametrize("text", ["x*1e53*1e54*1e193", "10**53*10**54*10**193*x", "-x*1e53*1e54*1e193",
                                  "x*1e-53*1e-54*1e-193"])
def test_constants_exactly_at_the_limit_are_accepted_whatever_the_rounding(text):
    # 1e53 * 1e54 * 1e193 is 1.0000000000000002e300 in floating point: at the limit, not over it
    # (hypothesis found this case in CI)
    expr, _ = parse_expression(text, NAMES)
    assert expr.free_symbols == {x}
