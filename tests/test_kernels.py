"""kernels: compiled plant functions, the Newton pieces and the singular test, on floats and lanes."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import PLANTS_DIR, SHIPPED
from numpy.testing import assert_allclose, assert_array_equal

from dtnmpc_cli.kernels import (
    SINGULAR_TOL,
    decoupling_vanished,
    general_newton_update,
    newton_predictor,
    plant_kernels,
    solve_small,
)
from dtnmpc_cli.pipeline import load_plant


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_solve_small_matches_numpy_on_floats_and_lanes(n):
    rng = np.random.default_rng(n)
    N = 7
    A = rng.normal(size=(N, n, n)) + 3 * np.eye(n)
    b = rng.normal(size=(N, n))
    ref = np.linalg.solve(A, b[..., None])[..., 0]
    for lane in range(N):  # floats
        got = solve_small([[float(A[lane, i, j]) for j in range(n)] for i in range(n)],
                          [float(v) for v in b[lane]])
        assert_allclose(got, ref[lane], rtol=1e-12, atol=1e-12)
    got = solve_small([[A[:, i, j] for j in range(n)] for i in range(n)], [b[:, i] for i in range(n)])
    assert_allclose(np.stack(got, axis=1), ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_solve_small_takes_constant_entries_beside_lanes(n):
    # a compiled Jacobian returns its constant entries as numbers, the others as lanes
    rng = np.random.default_rng(10 + n)
    N = 4
    A = rng.normal(size=(N, n, n)) + 3 * np.eye(n)
    A[:, 0, :] = A[0, 0, :]  # the first row is constant over the lanes
    b = rng.normal(size=(N, n))
    J = [[float(A[0, 0, j]) for j in range(n)]] + [[A[:, i, j] for j in range(n)] for i in range(1, n)]
    got = solve_small(J, [b[:, i] for i in range(n)])
    assert_allclose(np.stack(got, axis=1), np.linalg.solve(A, b[..., None])[..., 0], rtol=1e-12, atol=1e-12)


def test_decoupling_vanished_same_verdict_on_floats_and_lanes():
    dec0 = np.array([2.0, 2.0, 2.0, -1.0, -1.0, 1.0])
    dec = np.array([2.0 * SINGULAR_TOL, 3.0 * SINGULAR_TOL, -0.5, -2.0, 0.3, np.nan])
    lanes = decoupling_vanished(dec, dec0)
    floats = [bool(decoupling_vanished(float(a), float(b))) for a, b in zip(dec, dec0)]
    # below the tolerance, and any sign change (or no sign: NaN) since x0, vanished
    assert floats == [True, False, True, False, True, True]
    assert_array_equal(lanes, floats)


@pytest.mark.parametrize("name", SHIPPED)
def test_kernels_are_cached_and_the_newton_update_is_built_on_first_use(name):
    plant, plant_settings = load_plant(PLANTS_DIR / name)
    k = plant_kernels(plant, "math")
    assert plant_kernels(plant, "math") is k
    if plant.n <= 3:
        assert k._build_newton_update is not None  # not compiled until a step needs it
        update = k.newton_update
        assert k._build_newton_update is None and k.newton_update is update


@pytest.mark.parametrize("name", SHIPPED)
def test_general_update_equals_the_closed_form_update_on_floats_and_lanes(name):
    plant, plant_settings = load_plant(PLANTS_DIR / name)
    n = plant.n
    p = [float(v) for v in plant.parameter_values]
    rng = np.random.default_rng(3)
    x = list(plant_settings.x0 + rng.uniform(-0.1, 0.1, n))
    xp = list(plant_settings.x0 + rng.uniform(-0.1, 0.1, n))
    z = newton_predictor(x, xp)
    assert_allclose(z, 2 * np.array(x) - np.array(xp), rtol=0, atol=0)
    d, dt = [0.0] * n, 0.01
    u = 0.3 if plant.m == 1 else (0.3, -0.2)  # several inputs: one sequence of m (kernels' packing)
    km, kn = plant_kernels(plant, "math"), plant_kernels(plant, "numpy")
    general = general_newton_update(km, z, x, u, d, p, dt, n)
    if km.newton_update is not None:
        assert_allclose(general, km.newton_update(*z, *x, u, *d, *p, dt), rtol=1e-10, atol=1e-12)
    # lanes: two identical lanes give the float result in each
    L = [np.array([v, v]) for v in z], [np.array([v, v]) for v in x]
    u_lanes = np.array([u, u]) if plant.m == 1 else [np.array([v, v]) for v in u]
    lanes = general_newton_update(kn, L[0], L[1], u_lanes, d, p, dt, n)
    assert_allclose(np.stack([np.broadcast_to(v, (2,)) for v in lanes]), np.array([general, general]).T,
                    rtol=1e-12, atol=1e-14)


def test_singular_newton_system_raises_on_floats():
    from dtnmpc_cli.kernels import solve_small, solve_small_dense

    class OneState:  # dF/dx = 1/dt: I - dt dF/dx = 0
        n = 1
        solve = staticmethod(solve_small)

        @staticmethod
        def rhs_jac(z, u):
            return [0.0, 100.0]

    with pytest.raises(ZeroDivisionError):
        general_newton_update(OneState, [0.0], [0.0], 0.0, [0.0], [], 0.01, 1)
    OneState.solve = staticmethod(solve_small_dense)  # the float solve of plants of several inputs
    with pytest.raises(ZeroDivisionError):
        general_newton_update(OneState, [0.0], [0.0], 0.0, [0.0], [], 0.01, 1)
