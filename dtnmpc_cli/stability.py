"""Local stability of the closed loops at the reference equilibrium.

Two linearisations at the rest point x* of the loop (the equilibrium where
h(x*) = w, nominal model):

- **continuous**: the loop x' = f(x) + g(x) u(x) with the law applied
  continuously (the exact Lie derivatives; the discrete ones coincide with
  them at rest), linearised by central differences; stable when every
  eigenvalue has a negative real part;
- **sampled**: the one-step map of the loop as the simulator runs it, i.e.
  the controller samples x_k, the input is held over [t_k, t_k + dt) (zero-order
  hold) and the plant is advanced by the file's integrator. With the paper's
  discrete Lie derivatives the law also reads the previous sample x_(k-1), so
  the map acts on the augmented state (x_k, x_(k-1)):

      x_(k+1) = Phi(x_k, u(x_k, x_(k-1))),      x_k -> x_k.

  Its Jacobian at (x*, x*) is

      [[Phi_x + Phi_u K_x, Phi_u K_p],
       [I,                 0        ]]

  with K_x, K_p the law's derivatives along the current and the previous
  sample (Richardson-extrapolated central differences) and, for backward Euler
  (eq. 6, the implicit equation x_(k+1) = x_k + dt F(x_(k+1), u_k) that the
  simulator's Newton iteration solves), Phi_x = (I - dt A)^(-1),
  Phi_u = (I - dt A)^(-1) dt B; for ``rk45`` / ``radau`` (an accurate
  integration of the held input) the exact zero-order hold
  [Phi_x, Phi_u] = expm([[A, B], [0, 0]] dt)[:n]. A = dF/dx and B = g(x*)
  are exact (compiled Jacobian). Stable when every modulus is below 1.

For a square plant of m inputs the same maps are formed with B = g(x*) of
shape (n, m), the law's slopes K_x, K_p of shape (m, n) and u* in R^m, the
equilibrium f(x*) + g(x*) u* = 0, h(x*) = w of the m outputs; an input at or
beyond its own limit at the equilibrium is said per input. The law is always
called through its record (:meth:`CompiledLaw.evaluate`).

Neither is computed when the reference equilibrium lies on the singular set (the decoupling
term L_g L_f^(rho-1) h, or for m inputs det A(x), vanishes there by the analysis's relative zero
test or the simulator's ``|dec(x*)| <= 1e-8 |dec(x0)|``, or is not finite): no law of this
relative degree can hold the reference, and the linearisation would only print round-off.

Linearisation cannot decide when an eigenvalue is on the boundary (a real
part within ``REL_TOL`` of the largest |eigenvalue| of 0, or a modulus within
``REL_TOL`` max |z - 1| + ``ABS_TOL_SAMPLED`` + the estimated error of the law's
slopes of 1), or when the closed-loop Jacobian is absurd (not finite, or
entries beyond ``ABSURD_SCALE`` times the plant's own scale max(1, |df/dx|,
|g|)): the verdict is then ``None``, "not decided by linearisation", never
"stable" or "unstable".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .controllers.law import CompiledLaw
from .equilibrium import find_equilibrium
from .formatting import format_modulus, format_vector
from .kernels import SINGULAR_TOL, plant_kernels
from .settings import PlantSettings, run_settings
from .spectra import UNDECIDED, classify_continuous, classify_sampled, eigenvalue_bounds
from .spectra import vouched as _vouched
from .symbolic import SymbolicPlant

__all__ = ["LocalStability", "SampledStability", "local_stability", "sampled_stability",
           "stability_verdict", "ABSURD_SCALE", "ON_SINGULAR_SET", "ON_SINGULAR_SET_MIMO",
           "decoupling_vanishes_at", "SATURATED_AT_REFERENCE"]

#: Relative step of the law's central differences (the discrete Lie derivatives
#: are difference quotients already; a smaller step would lose digits to them).
LAW_STEP = 1e-4

#: Jacobian entries beyond this many times the plant's own scale are round-off of a
#: near-division by zero, not a linearisation: the verdict is "not decided".
ABSURD_SCALE = 1e12
#: The note of a loop whose reference equilibrium lies on the singular set.
ON_SINGULAR_SET = ("not computed: the reference equilibrium lies on the singular set "
                   "(L_g L_f^(rho-1) h = 0 there)")
#: Its form for a plant of several inputs: the decoupling matrix A(x) is singular there.
ON_SINGULAR_SET_MIMO = ("not computed: the reference equilibrium lies on the singular set "
                        "(det A(x) = 0 there, A the decoupling matrix)")


@dataclass(frozen=True)
class SampledStability:
    """Eigenvalues of the one-step map of the sampled loop.

    Attributes
    ----------
    eigenvalues : numpy.ndarray of complex, shape (n,) or (2 n,), or None
        Shape (2 n,) when the law reads the previous sample (``augmented``).
    stable : bool or None
        All moduli < 1; None when not computed or not decided by linearisation.
    note : str
    dt : float
    integrator : str
    augmented : bool
        The map acts on (x_k, x_(k-1)).
    """

    eigenvalues: np.ndarray | None
    stable: bool | None
    note: str
    dt: float
    integrator: str
    augmented: bool = False

    @property
    def spectral_radius(self) -> float | None:
        """max |z|, or None."""
        return None if self.eigenvalues is None else float(np.max(np.abs(self.eigenvalues)))


@dataclass(frozen=True)
class LocalStability:
    """Eigenvalues of one linearised closed loop.

    Attributes
    ----------
    controller : str
    equilibrium : numpy.ndarray of shape (n,) or None
    eigenvalues : numpy.ndarray of complex, shape (n,), or None
        Of the continuous loop.
    stable : bool or None
        All real parts negative; None when not computed or not decided by
        linearisation.
    note : str
    sampled : SampledStability or None
        The sampled loop (None only when built without it).
    """

    controller: str
    equilibrium: np.ndarray | None
    eigenvalues: np.ndarray | None
    stable: bool | None
    note: str = ""
    sampled: SampledStability | None = None
    #: The reference equilibrium lies on the singular set: no law can hold the reference.
    on_singular_set: bool = False

    @property
    def unstable_at_reference(self) -> bool:
        """Whether the loop is decided unstable at the reference: as sampled (the run's loop),
        or in continuous time when the sampled loop was not computed. False when the input limits
        keep the loop off the reference (:attr:`saturated_at_reference`): it cannot rest there."""
        if self.saturated_at_reference is not None:
            return False
        if self.sampled is not None and self.sampled.stable is not None:
            return self.sampled.stable is False
        return self.stable is False

    @property
    def saturated_at_reference(self) -> str | None:
        """Why the saturated loop cannot rest at the reference (the equilibrium needs an input
        beyond its limits), from the sampled or continuous note; None when it can."""
        for part in (self.sampled, self):
            if part is not None and SATURATED_AT_REFERENCE in part.note:
                return part.note[part.note.index(SATURATED_AT_REFERENCE):]
        return None


def _sorted(eig: np.ndarray) -> np.ndarray:
    return eig[np.lexsort((eig.imag, eig.real))]


def local_stability(plant: SymbolicPlant, law: CompiledLaw, settings: PlantSettings | None = None, *,
                    dt: float | None = None, integrator: str | None = None) -> LocalStability:
    """Linearise a closed loop at the reference equilibrium (nominal model), continuous and sampled.

    Parameters
    ----------
    plant : SymbolicPlant
    law : CompiledLaw
    settings : PlantSettings, optional
        References, limits, x0, ``[simulation]`` (default: ``law.settings``, as designed).
    dt : float, optional
        Sampling time of the sampled loop (default: the settings').
    integrator : {"backward-euler", "rk45", "radau"}, optional
        Default: the settings'.

    Returns
    -------
    LocalStability
    """
    settings, sim = run_settings(law, settings)
    dt = float(sim.dt if dt is None else dt)
    integrator = integrator or sim.integrator

    def none(note):
        return LocalStability(law.name, None, None, None, note,
                              SampledStability(None, None, note, dt, integrator))

    if not settings.reference_is_constant:
        return none("not computed: the reference varies in time")
    m = plant.m
    w = settings.nominal_references(plant)  # one per output: find_equilibrium takes the list for any m
    eq = find_equilibrium(plant, w, x0=settings.x0)
    where = f"h(x) = {w[0]:g}" if m == 1 else f"h(x) = w = {format_vector(np.array(w), '.6g')}"
    if eq is None:
        return none(f"not computed: no equilibrium with {where} was found")
    xs, _ = eq
    kern = plant_kernels(plant, "math")
    p = [float(v) for v in plant.parameter_values]
    t = float(sim.t_final)
    on_set = ON_SINGULAR_SET if plant.m == 1 else ON_SINGULAR_SET_MIMO  # the MIMO form names det A(x)
    why = decoupling_vanishes_at(plant, law, xs, settings)
    if why:
        note = on_set.replace("= 0", why)
        return LocalStability(law.name, xs, None, None, note, SampledStability(None, None, note, dt, integrator),
                              on_singular_set=True)

    def closed(x):
        u = _law_input(law, t, x, x)
        return np.array(kern.rhs(*x, _plant_input(u), *p), dtype=float)

    notes = []
    try:
        rest = _rest_point(closed, xs)
    except (ValueError, ZeroDivisionError, OverflowError) as exc:
        return none(f"not computed: {exc}")
    if rest is None:
        u_d = "u_d is not its equilibrium input" if m == 1 else "u_d is not its equilibrium input vector"
        return none("not computed: the loop does not rest at the reference equilibrium "
                    f"x* = {format_vector(xs)} ({u_d}) and no rest point was found near it")
    if rest is not xs and np.max(np.abs(rest - xs) / (1.0 + np.abs(xs))) > 1e-6:
        notes.append(f"the loop rests at x = {format_vector(rest)}, not at the reference equilibrium "
                     f"x* = {format_vector(xs)} (u_d is not the equilibrium input); linearised there")
        xs = rest
        why = decoupling_vanishes_at(plant, law, xs, settings)
        if why:
            note = on_set.replace("the reference equilibrium", "the loop's rest point").replace("= 0", why)
            return LocalStability(law.name, xs, None, None, note,
                                  SampledStability(None, None, note, dt, integrator), on_singular_set=True)
    try:
        J = _central_jacobian(closed, xs)
    except (ValueError, ZeroDivisionError, OverflowError) as exc:
        return LocalStability(law.name, xs, None, None, f"not computed: {exc}",
                              SampledStability(None, None, f"not computed: {exc}", dt, integrator))
    sampled = sampled_stability(plant, law, xs, settings, dt=dt, integrator=integrator)
    u_star = _law_input(law, t, xs, xs)
    absurd = _absurd(J, _plant_scale(plant, kern, xs, u_star, p))
    if absurd:
        return LocalStability(law.name, xs, None, None, f"{UNDECIDED}: the closed-loop Jacobian {absurd}",
                              sampled)
    eig = _sorted(np.linalg.eigvals(J))
    stable, note = classify_continuous(eig)
    try:  # the Jacobian's error, by doubling the step, and what it does to the eigenvalues
        worst = float(np.max(eigenvalue_bounds(J, float(np.linalg.norm(J - _central_jacobian(closed, xs, 2e-5), 2)))[2]))
    except (ValueError, ZeroDivisionError, OverflowError, np.linalg.LinAlgError):
        worst = math.inf
    stable, note = _vouched(eig, stable, note, worst)
    sat = _saturation_note(plant, settings, u_star)
    if sat.startswith(SATURATED_AT_REFERENCE):
        # the eigenvalues are the unsaturated law's; the saturated loop has no rest point at x*
        return LocalStability(law.name, xs, eig, None, "not computed: " + "; ".join(s for s in (*notes, sat) if s),
                              sampled)
    note = "; ".join(s for s in (note, *notes, sat) if s)
    return LocalStability(law.name, xs, eig, stable, note, sampled)


def _law_input(law: CompiledLaw, t: float, x, xp) -> np.ndarray:
    """The law's input u(x_k, x_(k-1)) through its record (:meth:`CompiledLaw.evaluate`), shape (m,)."""
    return np.atleast_1d(np.asarray(law.evaluate(t, x, xp)[0], dtype=float))


def _plant_input(u: np.ndarray):
    """u as the plant kernels take it: a float for one input, the array of m for several."""
    return float(u[0]) if len(u) == 1 else u


def _rest_point(closed, xs: np.ndarray) -> np.ndarray | None:
    """xs itself when the loop rests there; else the loop's rest point nearest it, or None."""
    r = closed(xs)
    if np.all(np.isfinite(r)) and np.max(np.abs(r)) <= 1e-7 * (1.0 + float(np.max(np.abs(xs)))):
        return xs
    # imported at the top of this module (ahead of .equilibrium's import) it measurably slowed
    # a check (bench_check): here for start-up time; it is loaded by then anyway
    from scipy import optimize

    def residual(x):
        try:
            v = closed(x)
        except (ValueError, ZeroDivisionError, OverflowError):
            return np.full(len(xs), 1e10)
        return np.where(np.isfinite(v), v, 1e10)

    with np.errstate(all="ignore"):
        sol = optimize.root(residual, xs, method="hybr", tol=1e-13)
    if np.all(np.isfinite(sol.x)) and np.max(np.abs(residual(sol.x))) <= 1e-9 * (1 + np.max(np.abs(sol.x))):
        return sol.x
    return None


def _input_limits(settings: PlantSettings, j: int = 0) -> tuple[float, float]:
    lo, hi = settings.u_lower[j], settings.u_upper[j]
    return (-math.inf if lo is None else float(lo), math.inf if hi is None else float(hi))


#: The note's words when the reference equilibrium needs an input beyond its limits.
SATURATED_AT_REFERENCE = "the input limits are active at the equilibrium"


def _saturation_note(plant: SymbolicPlant, settings: PlantSettings, u_star) -> str:
    """Whether the equilibrium input u* (float, or shape (m,)) is beyond or on a limit, or ""."""
    u = np.atleast_1d(np.asarray(u_star, dtype=float))
    if plant.m == 1:
        u_star = float(u[0])
        lo, hi = _input_limits(settings)
        tol = 1e-9 * (1.0 + abs(u_star))
        if u_star < lo - tol or u_star > hi + tol:
            return (f"{SATURATED_AT_REFERENCE}: it needs u* = {u_star:.6g}, outside "
                    f"[{lo:g}, {hi:g}], so the saturated loop cannot rest at the reference")
        if abs(u_star - lo) <= tol or abs(u_star - hi) <= tol:
            return (f"the input sits on its limit at the equilibrium (u* = {u_star:.6g}): saturation is "
                    "not differentiable there")
        return ""
    beyond, on = [], []
    for j, name in enumerate(plant.input_names):
        lo, hi = _input_limits(settings, j)
        uj = float(u[j])
        tol = 1e-9 * (1.0 + abs(uj))
        if uj < lo - tol or uj > hi + tol:
            beyond.append(f"{name}* = {uj:.6g}, outside [{lo:g}, {hi:g}]")
        elif abs(uj - lo) <= tol or abs(uj - hi) <= tol:
            on.append(f"{name}* = {uj:.6g}")
    if beyond:
        return (f"{SATURATED_AT_REFERENCE}: it needs " + "; ".join(beyond)
                + ", so the saturated loop cannot rest at the reference")
    if on:
        return (f"an input sits on its limit at the equilibrium ({', '.join(on)}): saturation is "
                "not differentiable there")
    return ""


def _plant_jacobian(kern, xs: np.ndarray, u_star, p: list) -> np.ndarray:
    """dF/dx at (x*, u*), shape (n, n): the compiled symbolic Jacobian, or, where it cannot be
    evaluated (a removable 0/0 such as d(v |v|)/dv at v = 0 through sqrt(v^2)), Richardson-
    extrapolated central differences of F itself."""
    n = len(xs)
    ui = _plant_input(np.atleast_1d(np.asarray(u_star, dtype=float)))
    try:
        with np.errstate(all="ignore"):
            A = np.array(kern.rhs_jac(*xs, ui, *p)[n:], dtype=float).reshape(n, n)
        if np.all(np.isfinite(A)):
            return A
    except (ValueError, ZeroDivisionError, OverflowError, TypeError):
        pass
    return _central_jacobian(lambda x: kern.rhs(*x, ui, *p), xs)


def _central_jacobian(fn, xs: np.ndarray, step: float = 1e-5) -> np.ndarray:
    """d fn/dx at xs, shape (k, n) for fn: (n,) -> (k,), by central differences of step
    ``step`` (1 + |x_j|), Richardson-extrapolated (4 D(h/2) - D(h)) / 3 so that the h^2 term
    cancels. Raises what ``fn`` raises."""
    n = len(xs)
    cols = []
    for j in range(n):
        e = np.zeros(n)
        e[j] = 1.0

        def d(h, e=e):
            return (np.asarray(fn(xs + h * e), dtype=float) - np.asarray(fn(xs - h * e), dtype=float)) / (2 * h)
        h = step * (1.0 + abs(xs[j]))
        cols.append((4.0 * d(h / 2) - d(h)) / 3.0)
    return np.stack(cols, axis=-1)


def _input_matrix(kern, xs: np.ndarray, u_star: np.ndarray, p: list) -> np.ndarray:
    """B = g(x*), shape (n, m): central differences of F in each input (F is affine in u, so
    the difference is g(x*) to round-off)."""
    cols = []
    for j in range(len(u_star)):
        du = 1.0 + abs(float(u_star[j]))
        up, um = u_star.copy(), u_star.copy()
        up[j] += du
        um[j] -= du
        cols.append((np.array(kern.rhs(*xs, _plant_input(up), *p), dtype=float)
                     - np.array(kern.rhs(*xs, _plant_input(um), *p), dtype=float)) / (2 * du))
    return np.stack(cols, axis=1)


def sampled_stability(plant: SymbolicPlant, law: CompiledLaw, x_star, settings: PlantSettings | None = None,
                      *, dt: float, integrator: str) -> SampledStability:
    """Eigenvalues of the sampled loop's one-step map at a rest point x_star.

    Parameters
    ----------
    plant : SymbolicPlant
    law : CompiledLaw
    x_star : array of shape (n,)
        A rest point of the loop (nominal model).
    settings : PlantSettings, optional
        Input limits and ``[simulation]`` (default: ``law.settings``).
    dt : float
    integrator : {"backward-euler", "rk45", "radau"}

    Returns
    -------
    SampledStability
    """
    settings, sim = run_settings(law, settings)
    n = plant.n
    xs = np.asarray(x_star, dtype=float)
    kern = plant_kernels(plant, "math")
    p = [float(v) for v in plant.parameter_values]
    t = float(sim.t_final)
    augmented = law.uses_previous_state()

    def fail(note):
        return SampledStability(None, None, f"not computed: {note}", dt, integrator, augmented)

    try:
        u_star = _law_input(law, t, xs, xs)
        sat = _saturation_note(plant, settings, u_star)
        if sat.startswith(SATURATED_AT_REFERENCE):
            return fail(sat)
        A = _plant_jacobian(kern, xs, u_star, p)
        B = _input_matrix(kern, xs, u_star, p)  # (n, m)
        K_x, K_p, K_err = _law_jacobian(law, t, xs, augmented)
    except (ValueError, ZeroDivisionError, OverflowError) as exc:
        return fail(str(exc))
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        return fail("the Jacobian is not finite")
    scale = max(1.0, float(np.max(np.abs(A), initial=0.0)), float(np.max(np.abs(B), initial=0.0)))
    absurd = _absurd(np.concatenate([(B @ K_x).ravel(), (B @ K_p).ravel()]), scale)
    if absurd:
        return SampledStability(None, None, f"{UNDECIDED}: the law's Jacobian g(x*) du/dx {absurd}", dt,
                                integrator, augmented)
    if integrator == "backward-euler":
        M = np.eye(n) - dt * A
        if np.linalg.cond(M) > 1e14:
            return fail("I - dt dF/dx is singular at the equilibrium (the backward-Euler step is not defined)")
        phi_x = np.linalg.solve(M, np.eye(n))
        phi_u = np.linalg.solve(M, dt * B)
    else:
        phi_x, phi_u = _zero_order_hold(A, B, dt)
    Jd = _one_step_jacobian(phi_x, phi_u, K_x, K_p, augmented)
    if not np.all(np.isfinite(Jd)):
        return SampledStability(None, None, f"{UNDECIDED}: the one-step map's Jacobian is not finite", dt,
                                integrator, augmented)
    eig = _sorted(np.linalg.eigvals(Jd))
    # the law's slopes are the only differenced part: their error moves Jd by |Phi_u| |dK|
    error = 10.0 * float(np.linalg.norm(phi_u)) * K_err
    # and an eigenvalue moves by its condition number times that (first order)
    try:
        error = max(error, float(np.max(eigenvalue_bounds(Jd, error)[2])))
    except (ValueError, np.linalg.LinAlgError):
        error = math.inf
    stable, note = classify_sampled(eig, error)
    if integrator == "backward-euler":
        # backward Euler damps (|1/(1 - j w dt)| < 1): say when the exact hold disagrees
        exact = np.linalg.eigvals(_one_step_jacobian(*_zero_order_hold(A, B, dt), K_x, K_p, augmented))
        exact_stable, _ = classify_sampled(exact, error) if np.all(np.isfinite(exact)) else (None, "")
        if exact_stable is not stable and stable is not False:
            word = "unstable" if exact_stable is False else UNDECIDED
            note = "; ".join(s for s in (note, (
                f"with an exact zero-order hold of the plant (rk45/radau) the map is {word} "
                f"(max |z| = {format_modulus(float(np.max(np.abs(exact))))}): backward Euler's numerical damping "
                "decides the simulated verdict")) if s)
    if sat:
        stable = None
        note = "; ".join(s for s in (f"{UNDECIDED}: {sat}", note) if s)
    return SampledStability(eig, stable, note, dt, integrator, augmented)


def decoupling_vanishes_at(plant: SymbolicPlant, law: CompiledLaw, x, settings: PlantSettings | None = None) -> str:
    """Whether x lies on the singular set: the law's decoupling term is zero or not finite there.

    Zero is the analysis's relative zero test (|dec| <= ZERO_TOLERANCE times its
    rounding-error scale) or the simulator's singular test |dec(x)| <= SINGULAR_TOL |dec(x0)|
    (an equilibrium solved to round-off sits 1e-150 off a root, not on it); not finite
    is NaN or inf, or the same test on 1/dec, |dec(x)| >= |dec(x0)| / SINGULAR_TOL (a
    pole such as 1/x1 at x1 = 1e-31).

    Parameters
    ----------
    plant : SymbolicPlant
    law : CompiledLaw
        Its ``decoupling_term`` is in (t, x, x_prev, u_d).
    x : array of shape (n,)
    settings : PlantSettings, optional
        x0 (the singular test's scale), ``[simulation]`` (default: ``law.settings``).

    Returns
    -------
    str
        ``"= 0"``, ``"is not finite"``, or ``""`` (not on the singular set).
    """
    from .analysis.zero_test import ZERO_TOLERANCE, evaluate_with_scale  # start-up time: see _rest_point
    settings, sim = run_settings(law, settings)
    if plant.m > 1:
        return _determinant_vanishes_at(plant, law, x, settings)
    dec = law.decoupling_term
    if dec is None:
        return ""
    n = plant.n
    t = float(sim.t_final)

    def value(state):
        vals = [t, *state, *state, law.u_d]
        env = {a: np.array([float(v)]) for a, v in zip(law.args, vals)}
        v, sc = evaluate_with_scale([dec], env, 1)
        return float(v[0, 0]), float(sc[0, 0])

    v, scale = value(np.asarray(x, dtype=float)[:n])
    if not math.isfinite(v):
        return "is not finite"
    if abs(v) <= ZERO_TOLERANCE * scale:
        return "= 0"
    v0, _ = value(np.asarray(settings.x0, dtype=float))
    return _against_x0(lambda state: value(state)[0], np.asarray(x, dtype=float)[:n], v, v0)


def _against_x0(fn, x: np.ndarray, v: float, v0: float) -> str:
    """The simulator's singular test of the value v = fn(x) against v0 = fn(x0): ``"= 0"`` when
    |v| <= SINGULAR_TOL |v0|, ``"is not finite"`` when 1/v passes the same test (a pole of the
    term), else whether the set is within the equilibrium's reach (:func:`_within_reach`);
    ``""`` when v0 gives no scale (zero or not finite)."""
    if not (math.isfinite(v0) and v0 != 0.0):
        return ""
    if abs(v) <= SINGULAR_TOL * abs(v0):
        return "= 0"
    if SINGULAR_TOL * abs(v) >= abs(v0):
        return "is not finite"
    return _within_reach(fn, x, v)


def _determinant_vanishes_at(plant: SymbolicPlant, law: CompiledLaw, x, settings: PlantSettings) -> str:
    """:func:`decoupling_vanishes_at` for m > 1 inputs: the law's output det A(x) (the
    decoupling matrix's determinant), by the simulator's test |det A(x)| <= SINGULAR_TOL
    |det A(x0)| (and its reciprocal for a pole), or not finite."""
    t = float(settings.simulation.t_final)

    def det(state):
        try:
            return float(law.evaluate(t, state)[2])
        except (ValueError, ZeroDivisionError, OverflowError):
            return math.nan
    v = det(np.asarray(x, dtype=float)[:plant.n])
    if not math.isfinite(v):
        return "is not finite"
    if v == 0.0:
        return "= 0"
    return _against_x0(det, np.asarray(x, dtype=float)[:plant.n], v, det(np.asarray(settings.x0, dtype=float)))


#: How far from the true equilibrium a solved one may lie, relative to 1 + |x*|: where the singular
#: set passes through the equilibrium, its equations lose rank and the solve is only accurate to
#: about the square root of the residual accepted (sqrt(1e-15) ~ 3e-8 for the arm stretched straight).
EQUILIBRIUM_REACH = 1e-7


def _within_reach(value, x: np.ndarray, v: float) -> str:
    """"= 0 ..." when the decoupling term (or det A) ``value`` would vanish within
    :data:`EQUILIBRIUM_REACH` of x to first order: |v| <= reach * sum_j |d value/dx_j| (1 + |x_j|)."""
    try:
        grad = _central_jacobian(lambda state: [value(state)], x)[0]
    except (ValueError, ZeroDivisionError, OverflowError):
        return ""
    if not np.all(np.isfinite(grad)):
        return ""
    slope = float(np.sum(np.abs(grad) * (1.0 + np.abs(x))))
    if slope > 0.0 and abs(v) <= EQUILIBRIUM_REACH * slope:
        return (f"= 0 within the equilibrium's accuracy: {v:.3g} there, a relative move of "
                f"{abs(v) / slope:.2g} in x reaches 0")
    return ""


def _plant_scale(plant: SymbolicPlant, kern, xs: np.ndarray, u_star, p: list) -> float:
    """max(1, |dF/dx|, |g|) at the rest point: the size of the plant's own linearisation."""
    u_star = np.atleast_1d(np.asarray(u_star, dtype=float))
    try:
        A = _plant_jacobian(kern, xs, u_star, p).ravel()
        B = _input_matrix(kern, xs, u_star, p).ravel()
    except (ValueError, ZeroDivisionError, OverflowError, TypeError):
        return 1.0
    vals = np.concatenate([A, B])
    vals = vals[np.isfinite(vals)]
    return max(1.0, float(np.max(np.abs(vals), initial=0.0)))


def _absurd(entries: np.ndarray, scale: float) -> str:
    """Why a Jacobian is no linearisation (not finite, or beyond ABSURD_SCALE scale), or ""."""
    entries = np.asarray(entries, dtype=float)
    if not np.all(np.isfinite(entries)):
        return "is not finite"
    big = float(np.max(np.abs(entries), initial=0.0))
    if big > ABSURD_SCALE * scale:
        return (f"has an entry of {big:.3g}, beyond {ABSURD_SCALE:g} times the plant's scale {scale:.3g} "
                "(max of 1, |df/dx|, |g|): its eigenvalues would be round-off, not a linearisation")
    return ""


def _zero_order_hold(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH of x' = A x + B u over dt: expm([[A, B], [0, 0]] dt) = [[Phi, Gamma], [0, I]].

    A has shape (n, n), B (n, m); returns Phi (n, n) and Gamma (n, m).
    """
    n, m = B.shape
    Z = np.zeros((n + m, n + m))
    Z[:n, :n] = A * dt
    Z[:n, n:] = B * dt
    E = _expm_small(Z)
    return E[:n, :n], E[:n, n:]


def _expm_small(Z: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small matrix: scaling and squaring of a Taylor series.

    With ||Z / 2^s||_1 <= 1/2 the 20-term series is exact to round-off; this is
    ~50 times faster than scipy.linalg.expm for the (n + 1)-square matrices here.
    """
    norm = float(np.max(np.sum(np.abs(Z), axis=0))) if Z.size else 0.0
    s = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    X = Z / 2.0 ** s
    term = np.eye(len(Z))
    E = term.copy()
    for k in range(1, 21):
        term = term @ X / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def _one_step_jacobian(phi_x, phi_u, K_x, K_p, augmented: bool) -> np.ndarray:
    """[[Phi_x + Phi_u K_x, Phi_u K_p], [I, 0]] (or its top-left block when not augmented).

    phi_x (n, n), phi_u (n, m), K_x and K_p (m, n).
    """
    n = len(phi_u)
    top_x = phi_x + phi_u @ K_x
    if not augmented:
        return top_x
    Jd = np.zeros((2 * n, 2 * n))
    Jd[:n, :n] = top_x
    Jd[:n, n:] = phi_u @ K_p
    Jd[n:, :n] = np.eye(n)
    return Jd


def _law_jacobian(law: CompiledLaw, t: float, xs: np.ndarray, augmented: bool
                  ) -> tuple[np.ndarray, np.ndarray, float]:
    """du/dx_k and du/dx_(k-1) at (x*, x*), Richardson-extrapolated central differences.

    The extrapolation (4 D(h/2) - D(h)) / 3 cancels the h^2 error term, so a
    cubic such as -x^3 gives an exactly zero slope at 0. The error estimate is
    the 2-norm of the change of [K_x, K_p] when the step is doubled. The law is
    called through its record (:meth:`CompiledLaw.evaluate`).

    Returns
    -------
    K_x, K_p : numpy.ndarray, shape (m, n)
    error : float
    """
    n = len(xs)
    m = law.layout.m

    def u(x, xp):
        return _law_input(law, t, x, xp)

    def slope(j, which):
        def d(h):
            e = np.zeros(n)
            e[j] = h
            if which == 0:
                return (u(xs + e, xs) - u(xs - e, xs)) / (2 * h)
            return (u(xs, xs + e) - u(xs, xs - e)) / (2 * h)
        h = LAW_STEP * (1.0 + abs(xs[j]))
        d1, d2, d4 = d(h / 2), d(h), d(2 * h)
        return (4.0 * d1 - d2) / 3.0, (4.0 * d2 - d4) / 3.0

    zero = np.zeros(m)
    sx = [slope(j, 0) for j in range(n)]
    sp_ = [slope(j, 1) for j in range(n)] if augmented else [(zero, zero)] * n
    K_x = np.array([a for a, _ in sx]).T
    K_p = np.array([a for a, _ in sp_]).T
    # one input: the 2n differences in the order [x_k slopes, x_(k-1) slopes], as floats
    error = float(np.linalg.norm(np.concatenate([a - b for a, b in sx + sp_])))
    return K_x, K_p, error


def stability_verdict(stabilities) -> tuple[str, str]:
    """One line on the designed laws' local stability, worst first.

    Parameters
    ----------
    stabilities : sequence of LocalStability

    Returns
    -------
    (level, text)
        level is "singular" (a reference equilibrium on the singular set: the law
        cannot hold the reference), "saturated" (the reference equilibrium needs an
        input beyond its limits: the saturated loop cannot rest there), "unstable",
        "undecided" (eigenvalues on the
        boundary, or an absurd Jacobian), "not_computed" (no linearisation was made,
        e.g. for a reference that varies in time: nothing is claimed) or "ok".
    """
    singular, saturated, unstable, undecided, not_computed = [], [], [], [], []

    def not_decided(x) -> bool:
        return x is not None and x.stable is None and (x.eigenvalues is not None or x.note.startswith(UNDECIDED))

    for st in stabilities:
        s = st.sampled
        if st.on_singular_set:
            singular.append(st.controller)
        elif st.saturated_at_reference is not None:
            saturated.append((st.controller, st.saturated_at_reference))
        elif s is not None and s.stable is False:
            both = "in continuous time and " if st.stable is False else ""  # the design itself, not the sampling
            unstable.append(f"{st.controller} is unstable {both}as sampled (dt = {s.dt:g} s, {s.integrator}; "
                            f"max |z| = {format_modulus(s.spectral_radius)})")
        elif st.stable is False:
            unstable.append(f"{st.controller} is unstable in continuous time (linearised at the reference)")
        elif not_decided(s) or not_decided(st):
            undecided.append(st.controller)
        elif st.stable is None and st.note.startswith("not computed"):
            not_computed.append(f"{st.controller} ({st.note[len('not computed: '):]})")
        elif s is not None and s.stable is None and s.note.startswith("not computed"):
            # stable in continuous time says nothing of the sampled loop the run is
            not_computed.append(f"{st.controller} as sampled ({s.note[len('not computed: '):]})")
    if singular:
        where = ("(det A(x) = 0 there, A the decoupling matrix)" if any(
            "det A(x)" in st.note for st in stabilities if st.on_singular_set) else "(L_g L_f^(rho-1) h = 0 there)")
        return "singular", (f"the law ({', '.join(singular)}) cannot hold the reference: "
                            f"the reference equilibrium lies on the singular set {where}")
    if saturated:
        return "saturated", (f"the law ({', '.join(c for c, _ in saturated)}) cannot hold the reference: "
                             f"{saturated[0][1]}")
    if unstable:
        return "unstable", "the designed law " + "; ".join(unstable)
    if undecided:
        return "undecided", ("the laws can be designed; local stability of " + ", ".join(undecided)
                             + f" {UNDECIDED}")
    if not_computed:
        return "not_computed", ("the laws can be designed; their local stability was not computed: "
                                + "; ".join(not_computed))
    return "ok", "the laws can be designed"
