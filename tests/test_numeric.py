"""compile_exprs: wide and large expressions compile and evaluate like their exact values."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import sympy as sp

from dtnmpc_cli.numeric import compile_exprs

x = sp.Symbol("x", real=True)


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
