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


def find_equilibrium(plant: SymbolicPlant, w, parameter_values=None,
                     tol: float = 1e-9, *, x0=None) -> tuple[np.ndarray, float] | tuple[np.ndarray, np.ndarray] | None:
    """Solve f(x) + g(x) u = 0, h(x) = w for (x, u): n + m equations in n + m unknowns.

    Several starting points are tried (x0, the origin, x0 with small
    offsets); of the solutions found, the one nearest x0 is returned.

    Parameters
    ----------
    plant : SymbolicPlant
    w : float, or sequence of m floats
        The constant reference (one per output for a plant of several inputs).
    parameter_values : array of shape (p,), optional
        Default: nominal.
    tol : float
        Largest residual accepted (relative to 1 + max |w_i|).
    x0 : array of shape (n,), optional
        The state to start from and to be nearest to (the file's ``simulation.x0``,
        :attr:`PlantSettings.x0 <dtnmpc_cli.settings.PlantSettings.x0>`); default: the origin.

    Returns
    -------
    (x_star, u_star) or None
        x_star has shape (n,); u_star is a float for one input, an array of shape (m,)
        for several.
    """
    n, m = plant.n, plant.m
    if m == 1:
        w_vec = np.array([float(np.asarray(w, dtype=float).reshape(-1)[0])])
    else:
        w_vec = np.asarray(w, dtype=float).reshape(-1)
        if w_vec.shape != (m,):
            raise ValueError(f"w must have one entry per output ({m}), got shape {np.shape(w)}")
    fn = _residual_function(plant)
    p = [float(v) for v in (plant.parameter_values if parameter_values is None else parameter_values)]
    scale = 1 + float(np.max(np.abs(w_vec)))
    x0 = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float)

    def residual(z):
        try:
            vals = fn(*z, *p)
        except (ValueError, ZeroDivisionError, OverflowError):
            return np.full(n + m, 1e10)
        r = np.array(vals, dtype=float)
        r[n:] -= w_vec
        return np.where(np.isfinite(r), r, 1e10)

    starts = [np.append(x0, np.zeros(m)), np.zeros(n + m)]
    rng = np.random.default_rng(7)
    starts += [np.append(x0 + rng.normal(0, 0.5, n), np.zeros(m)) for _ in range(4)]
    best = None
    for z0 in starts:
        with np.errstate(all="ignore"):
            sol = optimize.root(residual, z0, method="hybr", tol=1e-13)
        if not np.all(np.isfinite(sol.x)):
            continue
        if np.max(np.abs(residual(sol.x))) <= tol * scale:
            dist = np.linalg.norm(sol.x[:n] - x0)
            if best is None or dist < best[0] - 1e-12:
                best = (dist, sol.x)
    if best is None:
        return None
    if m == 1:
        return best[1][:n].copy(), float(best[1][n])
    return best[1][:n].copy(), best[1][n:].copy()


def _residual_function(plant: SymbolicPlant):
    """fn(*x, *u, *params) -> [f + g u (n entries), h_1 .. h_m], compiled once per plant.

    ``check`` and ``simulate`` look for the same equilibrium for the steady-state input and
    for each law's linearisation; compiling it once saves the repeated code generation. The
    compiled code does not depend on the placeholders for u (compile_exprs renames the
    arguments), so the numbers are those of a fresh compilation.
    """
    key = ("equilibrium", "math")
    if key not in plant._cache:
        us = [sp.Dummy("u_eq" if plant.m == 1 else f"u_eq{j}", real=True)  # never a name of the file
              for j in range(plant.m)]
        exprs = list(plant.f + plant.g * sp.Matrix(us)) + list(plant.outputs)
        plant._cache[key] = compile_exprs(list(plant.states) + us + list(plant.parameters), exprs, "math")
    return plant._cache[key]


def equilibrium_inputs(plant: SymbolicPlant, w: np.ndarray, tol: float = 1e-9, *,
                       x0=None) -> tuple[np.ndarray, int]:
    """Quasi-static equilibrium inputs along a reference: u*(t_k) with h(x*) = w(t_k).

    Each sample's solve starts from the previous sample's solution (nominal model).

    Parameters
    ----------
    plant : SymbolicPlant
    w : numpy.ndarray, shape (K,) for one input, (K, m) for m inputs
        The reference at the samples.
    x0 : array of shape (n,), optional
        Where the first solve starts (as for :func:`find_equilibrium`); default: the origin.

    Returns
    -------
    u : numpy.ndarray, shape (K,) for one input, (K, m) for m inputs
        Where no equilibrium is found, the last one found (0 before the first).
    misses : int
        How many samples had none.
    """
    n, m = plant.n, plant.m
    fn = _residual_function(plant)
    p = [float(v) for v in plant.parameter_values]
    w = np.asarray(w, dtype=float)
    w_rows = w.reshape(len(w), 1) if m == 1 else w.reshape(len(w), m)
    out = np.zeros((len(w_rows), m))
    misses = 0
    first = None
    if len(w_rows) and np.all(np.isfinite(w_rows[0])):
        first = find_equilibrium(plant, float(w_rows[0, 0]) if m == 1 else w_rows[0], x0=x0)
    start = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float)
    z = (np.append(first[0], first[1]) if first is not None else np.append(start, np.zeros(m)))
    last_u = np.zeros(m)
    for k, wk in enumerate(w_rows):
        if not np.all(np.isfinite(wk)):
            out[k] = last_u
            misses += 1
            continue

        def residual(zz, wk=wk):
            try:
                r = np.array(fn(*zz, *p), dtype=float)
            except (ValueError, ZeroDivisionError, OverflowError):
                return np.full(n + m, 1e10)
            r[n:] -= wk
            return np.where(np.isfinite(r), r, 1e10)

        with np.errstate(all="ignore"):
            sol = optimize.root(residual, z, method="hybr", tol=1e-13)
        if np.all(np.isfinite(sol.x)) and np.max(np.abs(residual(sol.x))) <= tol * (1 + float(np.max(np.abs(wk)))):
            z = sol.x
            last_u = z[n:].copy()
        else:
            misses += 1
        out[k] = last_u
    return (out[:, 0].copy() if m == 1 else out), misses
