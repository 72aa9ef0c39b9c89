"""The numeric assembly of multi-input laws, against the full matrix form of law (20) and law (5)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import block_diag

from dtnmpc_cli.controllers.assembly import DtnmpcAssembly, FlcAssembly, det_small
from dtnmpc_cli.controllers.weighting import weighting_matrix
from dtnmpc_cli.kernels import solve_small_dense


def _law20_full(A, M_blocks, t_hats, rhos, lam_r, u_d):
    """u = u_d - (H^T T H + lambda R)^(-1) H^T T (M + H u_d), with H, T and M built in full."""
    m = A.shape[0]
    T = block_diag(*t_hats)
    rows = sum(r + 1 for r in rhos)
    H = np.zeros((rows, m))
    offset = 0
    for i, rho in enumerate(rhos):
        H[offset + rho, :] = A[i, :]
        offset += rho + 1
    M = np.concatenate(M_blocks)
    N = H.T @ T @ H + np.diag(lam_r)
    return u_d - np.linalg.solve(N, H.T @ T @ (M + H @ u_d))


@pytest.mark.parametrize("m, rhos", [(1, [2]), (2, [1, 2]), (3, [2, 1, 3])])
def test_dtnmpc_assembly_equals_the_full_matrix_law(m, rhos):
    rng = np.random.default_rng(m)
    dt, kh = 0.01, 10
    t_hats = [weighting_matrix("paper", 0.3 + 0.1 * i, r, kh, dt) for i, r in enumerate(rhos)]
    for _ in range(5):
        A = rng.normal(size=(m, m)) + 2 * np.eye(m)
        M_blocks = [rng.normal(size=r + 1) for r in rhos]
        u_d = rng.normal(size=m)
        lam_r = rng.uniform(1e-3, 1e-1, size=m)
        s = [float(t[r] @ Mb) for t, r, Mb in zip(t_hats, rhos, M_blocks)]
        d = [t[r, r] for t, r in zip(t_hats, rhos)]
        assembly = DtnmpcAssembly(tuple(d), tuple(lam_r))
        scalar, lanes = assembly.scalar, assembly.lanes
        pieces = [*A.ravel().tolist(), *s]
        expected = _law20_full(A, M_blocks, t_hats, rhos, lam_r, u_d)
        out = scalar(pieces, list(u_d))
        assert_allclose(out[:m], expected, rtol=1e-10, atol=1e-12)
        assert all(math.isnan(v) for v in out[m:2 * m])
        assert out[2 * m] == pytest.approx(np.linalg.det(A), rel=1e-12)
        # lanes: three copies of the same point give the same numbers
        lane_out = lanes([np.full(3, p) for p in pieces], [np.full(3, v) for v in u_d])
        for j in range(m):
            assert_allclose(lane_out[j], expected[j], rtol=1e-10, atol=1e-12)
        assert_allclose(lane_out[2 * m], np.linalg.det(A), rtol=1e-12)


def test_one_input_assembly_is_the_scalar_closed_form():
    """For m = 1 the assembly is the division the SISO law writes out."""
    A, s, d, lam_r, u_d = 1.7, -0.4, 2.5e-3, 1e-4, 0.3
    scalar = DtnmpcAssembly((d,), (lam_r,)).scalar
    u = scalar([A, s], [u_d])[0]
    assert u == pytest.approx(u_d - A * (s + d * A * u_d) / (d * A ** 2 + lam_r), rel=1e-14)


@pytest.mark.parametrize("m", [1, 2, 4])
def test_flc_assembly_solves_a_u_equals_v_minus_b(m):
    rng = np.random.default_rng(10 + m)
    A = rng.normal(size=(m, m)) + 3 * np.eye(m)
    v, b = rng.normal(size=m), rng.normal(size=m)
    scalar, lanes = FlcAssembly(m).scalar, FlcAssembly(m).lanes
    pieces = [*A.ravel().tolist(), *v, *b]
    out = scalar(pieces, [0.0] * m)
    assert_allclose(out[:m], np.linalg.solve(A, v - b), rtol=1e-11)
    assert_allclose(out[m:2 * m], v)
    lane = lanes([np.full(2, p) for p in pieces], [np.zeros(2)] * m)
    assert_allclose(np.array(lane[:m])[:, 0], np.linalg.solve(A, v - b), rtol=1e-11)


def test_singular_matrix_gives_nan_inputs_not_an_exception():
    scalar, lanes = FlcAssembly(2).scalar, FlcAssembly(2).lanes
    out = scalar([1.0, 2.0, 2.0, 4.0, 1.0, 1.0, 0.0, 0.0], [0.0, 0.0])
    assert math.isnan(out[0]) and out[4] == 0.0
    lane = lanes([np.array([1.0, 1.0]), np.array([2.0, 0.0]), np.array([2.0, 0.0]), np.array([4.0, 1.0]),
                  np.ones(2), np.ones(2), np.zeros(2), np.zeros(2)], [np.zeros(2)] * 2)
    assert math.isnan(lane[0][0]) and lane[0][1] == pytest.approx(1.0)


def test_small_solvers_against_numpy():
    rng = np.random.default_rng(3)
    for m in (1, 2, 3, 5):
        A = rng.normal(size=(m, m))
        b = rng.normal(size=m)
        assert_allclose(solve_small_dense(A.tolist(), b.tolist()), np.linalg.solve(A, b), rtol=1e-9)
        assert det_small(A.tolist()) == pytest.approx(np.linalg.det(A), rel=1e-9)


def _run_program(assembly, pieces, u_d):
    """Execute the printed assembly (its text is Python too) on floats: the exported code's arithmetic."""
    m = assembly.m
    a = [[f"A_{i}_{j}" for j in range(m)] for i in range(m)]
    names = assembly.piece_names()
    env = {a[i][j]: pieces[i * m + j] for i in range(m) for j in range(m)}
    env.update(zip(names, pieces[m * m:]))
    env.update({f"ud_{j}": u for j, u in enumerate(u_d)})
    env["M"] = [[env[a[i][j]] for j in range(m)] for i in range(m)]
    env["det"] = det_small(env["M"])
    out = []
    for step in assembly.program(a, names, [f"ud_{j}" for j in range(m)], "M", "det", repr):
        if step.kind in ("let", "input"):
            env[step.name] = eval(step.value, {}, env)
            if step.kind == "input":
                out.append(env[step.name])
        elif step.kind == "nonzero":
            assert env[step.name] != 0
        elif step.kind == "vector":
            env[step.name] = [eval(e, {}, env) for e in step.value]
        elif step.kind == "matrix":
            env[step.name] = [[eval(e, {}, env) for e in row] for row in step.value]
        else:
            env[step.name] = solve_small_dense(env[step.value[0]], env[step.value[1]])
    return out


@pytest.mark.parametrize("m", [2, 3, 4])
def test_printed_program_is_the_float_assembly_bit_for_bit(m):
    """The C and Python emitters print :meth:`program`, and the simulator's float assembly is
    generated from it: run by a separate small interpreter of its steps, it gives the same
    numbers exactly (the generator adds nothing and drops nothing)."""
    rng = np.random.default_rng(20 + m)
    for assembly, extra in ((DtnmpcAssembly(tuple(rng.uniform(1e-3, 1.0, m)), tuple(rng.uniform(1e-4, 1e-2, m))), m),
                            (FlcAssembly(m), 2 * m)):
        for _ in range(5):
            pieces = [*(rng.normal(size=(m, m)) + 2 * np.eye(m)).ravel().tolist(), *rng.normal(size=extra).tolist()]
            u_d = rng.normal(size=m).tolist()
            assert _run_program(assembly, pieces, u_d) == assembly.scalar(pieces, u_d)[:m]


@pytest.mark.parametrize("m", [1, 2, 3])
def test_the_laws_float_function_is_scalar(m):
    """The closure the compiled law calls per sample computes :meth:`scalar`'s numbers exactly."""
    rng = np.random.default_rng(40 + m)
    for assembly, extra in ((DtnmpcAssembly(tuple(rng.uniform(1e-3, 1.0, m)), tuple(rng.uniform(1e-4, 1e-2, m))), m),
                            (FlcAssembly(m), 2 * m)):
        pieces = [*(rng.normal(size=(m, m)) + 2 * np.eye(m)).ravel().tolist(), *rng.normal(size=extra).tolist()]
        u_d = rng.normal(size=m).tolist()
        assert assembly.float_function(pieces, u_d) == assembly.scalar(pieces, u_d)


def test_an_assembly_pickles_after_use_and_regenerates_its_functions():
    """A law may travel to a worker process: the generated functions are a cache, not state."""
    import pickle
    assembly = DtnmpcAssembly((0.1, 0.2), (0.01, 0.02))
    pieces, u_d = [1.0, 0.3, 0.2, 1.0, 0.5, -0.5], [0.1, 0.2]
    out = assembly.scalar(pieces, u_d)
    again = pickle.loads(pickle.dumps(assembly))
    assert again == assembly and again.scalar(pieces, u_d) == out
