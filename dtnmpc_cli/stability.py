"""Local stability of the closed loops at the reference equilibrium.

The closed loop x' = f(x) + g(x) u(x), with the law applied continuously (the
exact Lie derivatives; the discrete ones coincide with them at rest), is
linearised at the equilibrium where h(x*) = w by central differences, and the
eigenvalues of its Jacobian are returned. Sampling is ignored, so this is a
check of the design, not of the sampled loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .equilibrium import find_equilibrium
from .laws import CompiledLaw
from .simulate import plant_kernels
from .symbolic import SymbolicPlant

__all__ = ["LocalStability", "local_stability"]


@dataclass(frozen=True)
class LocalStability:
    """Eigenvalues of one linearised closed loop.

    Attributes
    ----------
    controller : str
    equilibrium : numpy.ndarray of shape (n,) or None
    eigenvalues : numpy.ndarray of complex, shape (n,), or None
    stable : bool or None
        All real parts negative; None when not computed.
    note : str
    """

    controller: str
    equilibrium: np.ndarray | None
    eigenvalues: np.ndarray | None
    stable: bool | None
    note: str = ""


def local_stability(plant: SymbolicPlant, law: CompiledLaw) -> LocalStability:
    """Linearise a closed loop at the reference equilibrium (nominal model)."""
    if not plant.reference_is_constant:
        return LocalStability(law.name, None, None, None,
                              "not computed: the reference varies in time")
    w = float(plant.reference.subs(plant.nominal_substitutions()))
    eq = find_equilibrium(plant, w)
    if eq is None:
        return LocalStability(law.name, None, None, None,
                              f"not computed: no equilibrium with h(x) = {w:g} was found")
    xs, _ = eq
    kern = plant_kernels(plant, "math")
    fn = law.function("math")
    p = [float(v) for v in plant.parameter_values]
    t = float(plant.spec.simulation.t_final)

    def closed(x):
        u = fn(t, *x, *x, law.u_d)[0]
        return np.array(kern.rhs(*x, u, *p), dtype=float)

    n = plant.n
    J = np.empty((n, n))
    try:
        for j in range(n):
            h = 1e-6 * (1.0 + abs(xs[j]))
            e = np.zeros(n)
            e[j] = h
            J[:, j] = (closed(xs + e) - closed(xs - e)) / (2 * h)
    except (ValueError, ZeroDivisionError, OverflowError) as exc:
        return LocalStability(law.name, xs, None, None, f"not computed: {exc}")
    if not np.all(np.isfinite(J)):
        return LocalStability(law.name, xs, None, None, "not computed: the Jacobian is not finite")
    eig = np.linalg.eigvals(J)
    eig = eig[np.lexsort((eig.imag, eig.real))]
    stable = bool(np.all(eig.real < 0))
    note = "" if stable else ("an eigenvalue has a non-negative real part: the closed loop is not "
                              "locally asymptotically stable at the reference")
    return LocalStability(law.name, xs, eig, stable, note)
