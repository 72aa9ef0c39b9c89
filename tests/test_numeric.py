"""compile_exprs: wide and large expressions compile and evaluate like their exact values."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import sympy as sp

from dtnmpc_cli.numeric import compile_exprs

x = sp.Symbol("x", real=True)


@pytest.mark.slow
@pytest.mark.parametrize("width", [65, 1000, 5000])
@pytest.mark.parametrize("module", ["math", "numpy"])
def test_wide_sums_and_products_compile(width, module):
    a = sp.symbols(f"a0:{width}", real=True)
    total = sp.Add(*[ai * x ** (i % 5) for i, ai in enumerate(a)])
    product = sp.Mul(*[1 + ai * x for ai in a[:200]])
    fn = compile_exprs([x, *a], [total, product], module)
    vals = [0.5] + [1.0 / (i + 1) for i in range(width)]
    got = fn(*vals)
    expected_sum = math.fsum(vals[1 + i] * 0.5 ** (i % 5) for i in range(width))
    expected_prod = math.prod(1 + vals[1 + i] * 0.5 for i in range(min(width, 200)))
    np.testing.assert_allclose(float(got[0]), expected_sum, rtol=1e-12)
    np.testing.assert_allclose(float(got[1]), expected_prod, rtol=1e-12)


@pytest.mark.slow
def test_expanded_product_of_twelve_binomials_compiles_quickly():
    # 4096 terms: sympy's own lambdify fails with a RecursionError in the compiler
    a = sp.symbols("a0:12", real=True)
    e = sp.expand(sp.Mul(*[x + ai for ai in a]))
    start = time.process_time()
    fn = compile_exprs([x, *a], [e])
    assert time.process_time() - start < 30
    vals = [0.3] + [float(i + 1) for i in range(12)]
    exact = math.prod(0.3 + v for v in vals[1:])
    np.testing.assert_allclose(fn(*vals)[0], exact, rtol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("names", [["e", "x0"], ["sign", "pi"], ["x0", "x1"], ["lambda_", "inf"]])
def test_argument_names_that_shadow_the_namespace(names):
    # large expressions take the path that does not rename every argument: unsafe names still work
    s = [sp.Symbol(n, real=True) for n in names]
    big = sp.Add(*[s[0] ** (i % 3) * s[1] * sp.Integer(i + 1) for i in range(4000)]) + sp.exp(1) + sp.sin(s[1])
    small = s[0] * sp.E + sp.sign(s[1]) + sp.pi
    for expr in (big, small):
        fn = compile_exprs(s, [expr, sp.sin(s[1])])
        ref = float(expr.subs({s[0]: 0.7, s[1]: -1.3}).evalf())
        np.testing.assert_allclose(float(fn(0.7, -1.3)[0]), ref, rtol=1e-10)


# --- one CSE pass shared by the simulators and code generation -------------------------------

def _some_exprs():
    a, b, c = sp.symbols("a b c", real=True)
    u = sp.Dummy("u")
    exprs = [sp.sin(a + b) * (a + b) ** 2 + c * sp.sin(a + b), (a + b) ** 2 - u * c,
             sp.Piecewise((a / (a - b), abs(a - b) > 1e-8), (sp.cos(a), True))]
    return [a, b, c, u], exprs


@pytest.mark.parametrize("module", ["math", "numpy"])
def test_compiled_function_is_sympys_cse_bit_for_bit(module):
    # the simulator's numbers are those of lambdify(..., cse=True) on the positional arguments
    args, exprs = _some_exprs()
    positional = [sp.Symbol(f"_arg{i}") for i in range(len(args))]
    ren = dict(zip(args, positional))
    ref = sp.lambdify(positional, [e.xreplace(ren) for e in exprs], modules=module, cse=True)
    fn = compile_exprs(args, exprs, module)
    rng = np.random.default_rng(1)
    for _ in range(200):
        vals = list(rng.uniform(-3, 3, len(args)))
        assert [float(v) for v in fn(*vals)] == [float(v) for v in ref(*vals)]


def test_cse_form_has_prefixed_temporaries_and_is_what_compile_exprs_prints():
    import inspect

    from dtnmpc_cli.numeric import CSE_PREFIX, compile_form, cse_form
    args, exprs = _some_exprs()
    form = cse_form(args, exprs)
    assert cse_form(args, exprs) is form  # cached: one CSE run per expression list
    names = [str(s) for s, _ in form.temporaries]
    assert names and all(n.startswith(CSE_PREFIX) for n in names)
    source = inspect.getsource(compile_exprs(args, exprs))
    for s, _ in form.temporaries:
        assert f"{s} = " in source
    assert inspect.getsource(compile_form(form)) == source
    # the form evaluates to the expressions
    env = dict(zip(form.args, [0.3, -0.4, 1.1, 0.7]))
    for s, e in form.temporaries:
        env[s] = float(e.xreplace(env).evalf())
    for out, e in zip(form.outputs, exprs):
        exact = float(e.xreplace(dict(zip(args, [0.3, -0.4, 1.1, 0.7]))).evalf())
        assert math.isclose(float(out.xreplace(env).evalf()), exact, rel_tol=1e-12)


def test_staged_definitions_keep_their_form_and_prefix():
    from dtnmpc_cli.numeric import CSE_PREFIX, cse_form
    r = sp.Dummy("r")
    form = cse_form([x], [sp.sin(r) + r ** 2, sp.sin(r) * 2], definitions=[(r, x + 1)])
    assert any(str(s).startswith(CSE_PREFIX) for s, _ in form.temporaries)
    fn = compile_exprs([x], [sp.sin(r) + r ** 2, sp.sin(r) * 2], definitions=[(r, x + 1)])
    np.testing.assert_allclose(fn(0.5), [math.sin(1.5) + 2.25, 2 * math.sin(1.5)], rtol=1e-14)


def test_numpy_compilations_are_cached():
    from dtnmpc_cli.numeric import compile_numpy, function_of_time, numpy_function
    t = sp.Symbol("t", real=True)
    w = sp.sin(2 * t) + 1
    f = function_of_time(w, t)
    assert function_of_time(w, t) is f
    np.testing.assert_allclose(f(np.array([0.0, 0.25])), [1.0, math.sin(0.5) + 1], rtol=1e-15)
    assert compile_numpy([x], x ** 2) is compile_numpy([x], x ** 2)
    assert numpy_function(sp.sinh, 1) is numpy_function(sp.sinh, 1)
    np.testing.assert_allclose(numpy_function(sp.sinh, 1)(np.array([0.5])), [math.sinh(0.5)], rtol=1e-15)


def test_reference_samples_compile_w_once(monkeypatch):
    # reference_samples is called for every run: w(t) is compiled on the first call only
    import tomllib

    from conftest import GOOD

    from dtnmpc_cli.loader import spec_from_mapping
    from dtnmpc_cli.settings import reference_samples
    from dtnmpc_cli.setup import plant_from_spec
    plant, plant_settings = plant_from_spec(spec_from_mapping(tomllib.loads(
        GOOD.replace("reference = 0.0", 'reference = "0.5*sin(1.3*t)"'))))
    t = np.linspace(0.0, 1.0, 11)
    first = reference_samples(plant, plant_settings, t)
    calls = []
    real = sp.lambdify
    monkeypatch.setattr(sp, "lambdify", lambda *a, **k: calls.append(a) or real(*a, **k))
    np.testing.assert_array_equal(reference_samples(plant, plant_settings, t), first)
    np.testing.assert_allclose(first, 0.5 * np.sin(1.3 * t), rtol=1e-15)
    assert calls == []


def test_every_lambdify_of_the_package_is_in_numeric():
    # numeric.py is the one sympy-to-numbers seam
    import re
    from pathlib import Path

    import dtnmpc_cli
    for path in Path(dtnmpc_cli.__file__).parent.rglob("*.py"):
        if path.name == "numeric.py":
            continue
        code = [line.split("#")[0] for line in path.read_text().splitlines()]
        assert not any(re.search(r"\blambdify\s*\(", line) for line in code), path.name
