"""The safe expression parser: allowlist, guards against hostile input, fuzzing."""

from __future__ import annotations

import math
import time

import pytest
import sympy as sp
from hypothesis import given, settings, strategies as st

from dtnmpc_cli.errors import ExpressionError
from dtnmpc_cli.expressions import (FUNCTIONS, Name, check_identifier, parse_complex,
                                    parse_expression)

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
