"""Equilibria at the reference: f(x*) + g(x*) u* = 0 with h(x*) = w.

Used for the offset-free steady-state input u_d of DT-NMPC (paper sec. 3.2)
and for the local stability of the closed loops.
"""

from __future__ import annotations

import numpy as np
import sympy as sp
from scipy import optimize

from .numeric import compile_exprs
from .symbolic import SymbolicPlant

__all__ = ["find_equilibrium", "equilibrium_inputs"]


def _equilibrium_function(plant: SymbolicPlant):
    """(x_1..x_n, u, p_1..p_m) -> [f_1 + g_1 u, ..., f_n + g_n u, h], compiled once per plant.

    ``check`` and ``simulate`` look for the same equilibrium for the steady-state input and
    for each law's linearisation; compiling it once saves the repeated code generation. The
    compiled code does not depend on the placeholder for u (compile_exprs renames the
    arguments), so the numbers are those of a fresh compilation.
    """
    key = ("equilibrium", "math")
    if key not in plant._cache:
        u = sp.Dummy("u_eq", real=True)  # never a name of the plant file
        exprs = list(plant.f + plant.g * u) + [plant.h]
        plant._cache[key] = compile_exprs(list(plant.states) + [u] + list(plant.parameters), exprs, "math")
    return plant._cache[key]


def find_equilibrium(plant: SymbolicPlant, w: float, parameter_values=None,
                     tol: float = 1e-9) -> tuple[np.ndarray, float] | None:
    """Solve f(x) + g(x) u = 0, h(x) = w for (x, u).

    Several starting points are tried (x0, the origin, x0 with small
    offsets); of the solutions found, the one nearest x0 is returned.

    Parameters
    ----------
    plant : SymbolicPlant
    w : float
        The constant reference.
    parameter_values : array of shape (m,), optional
        Default: nominal.
    tol : float
        Largest residual accepted.

    Returns
    -------
    (x_star, u_star) or None
        x_star has shape (n,).
    """
    n = plant.n
    fn = _equilibrium_function(plant)
    p = [float(v) for v in (plant.parameter_values if parameter_values is None else parameter_values)]

    def residual(z):
        try:
            vals = fn(*z, *p)
        except (ValueError, ZeroDivisionError, OverflowError):
            return np.full(n + 1, 1e10)
        r = np.array(vals, dtype=float)
        r[-1] -= w
        return np.where(np.isfinite(r), r, 1e10)

    starts = [np.append(plant.x0, 0.0), np.zeros(n + 1)]
    rng = np.random.default_rng(7)
    starts += [np.append(plant.x0 + rng.normal(0, 0.5, n), 0.0) for _ in range(4)]
    best = None
    for z0 in starts:
        with np.errstate(all="ignore"):
            sol = optimize.root(residual, z0, method="hybr", tol=1e-13)
        if not np.all(np.isfinite(sol.x)):
            continue
        if np.max(np.abs(residual(sol.x))) <= tol * (1 + abs(w)):
            dist = np.linalg.norm(sol.x[:n] - plant.x0)
            if best is None or dist < best[0] - 1e-12:
                best = (dist, sol.x)
    if best is None:
        return None
    return best[1][:n].copy(), float(best[1][n])


def equilibrium_inputs(plant: SymbolicPlant, w: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, int]:
    """Quasi-static equilibrium inputs along a reference: u*(t_k) with h(x*) = w(t_k).

    Each sample's solve starts from the previous sample's solution (nominal model).

    Parameters
    ----------
    plant : SymbolicPlant
    w : numpy.ndarray, shape (K,)
        The reference at the samples.

    Returns
    -------
    u : numpy.ndarray, shape (K,)
        Where no equilibrium is found, the last one found (0 before the first).
    misses : int
        How many samples had none.
    """
    n = plant.n
    fn = _equilibrium_function(plant)
    p = [float(v) for v in plant.parameter_values]
    out = np.zeros(len(w))
    misses = 0
    first = find_equilibrium(plant, float(w[0])) if len(w) and np.isfinite(w[0]) else None
    z = np.append(first[0], first[1]) if first is not None else np.append(plant.x0, 0.0)
    last_u = 0.0
    for k, wk in enumerate(w):
        if not np.isfinite(wk):
            out[k] = last_u
            misses += 1
            continue

        def residual(zz, wk=wk):
            try:
                r = np.array(fn(*zz, *p), dtype=float)
            except (ValueError, ZeroDivisionError, OverflowError):
                return np.full(n + 1, 1e10)
            r[-1] -= wk
            return np.where(np.isfinite(r), r, 1e10)

        with np.errstate(all="ignore"):
            sol = optimize.root(residual, z, method="hybr", tol=1e-13)
        if np.all(np.isfinite(sol.x)) and np.max(np.abs(residual(sol.x))) <= tol * (1 + abs(wk)):
            z = sol.x
            last_u = float(z[n])
        else:
            misses += 1
        out[k] = last_u
    return out, misses
