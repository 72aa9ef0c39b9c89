"""The closed loop: sampling, zero-order hold, plant integrators.

The controller samples the state every ``dt`` and holds its input until the
next sample. The plant is integrated between samples by

- ``backward-euler``: the paper's eq. (6), x_(k+1) = x_k + dt (f(x_(k+1)) +
  g(x_(k+1)) u_k), solved by Newton's method with the analytic Jacobian;
- ``rk45`` / ``radau``: scipy.integrate.solve_ivp with tight tolerances, for
  checking the discretisation error of the former.

A run that fails returns a :class:`Trajectory` with a status and the partial
trajectory; it never raises.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import sympy as sp

from .errors import SpecError
from .laws import CompiledLaw
from .numeric import compile_exprs
from .output.format import format_vector
from .spec import DisturbanceSpec
from .symbolic import SymbolicPlant, reference_samples

__all__ = ["Trajectory", "PlantKernels", "plant_kernels", "simulate", "disturbance_function",
           "STATUS_OK", "FAILURE_STATUSES", "INTEGRATORS", "reference_samples", "solve_small"]

STATUS_OK = "ok"
#: Short failure words a run may end with.
FAILURE_STATUSES = ("singular", "diverged", "newton_failed", "integrator_failed", "domain_error",
                    "out_of_bounds")

#: The plant integrators a run may use.
INTEGRATORS = ("backward-euler", "rk45", "radau")

NEWTON_TOL = 1e-10
#: |decoupling| below this fraction of its value at x0 counts as vanished.
SINGULAR_TOL = 1e-8
NEWTON_MAXITER = 30


@dataclass(eq=False)
class Trajectory:
    """One closed-loop run.

    Attributes
    ----------
    controller : str
    t : numpy.ndarray, shape (K + 1,)
        Sample times (truncated at a failure).
    x : numpy.ndarray, shape (K + 1, n)
        States at the samples.
    u : numpy.ndarray, shape (K + 1,)
        Input applied from each sample to the next (after saturation); the
        last entry is the law at the final sample, not applied.
    y, r : numpy.ndarray, shape (K + 1,)
        Output and reference.
    v : numpy.ndarray, shape (K + 1,)
        FLC virtual input (NaN for DT-NMPC).
    status : str
        "ok" or one of FAILURE_STATUSES.
    message : str
    state_names : tuple of str
    dt : float
    t_final : float
        The requested end time.
    u_ss : numpy.ndarray, shape (K + 1,), or None
        The steady-state input of the reference equilibrium at each sample (nominal
        model; quasi-static along a time-varying reference), NaN where none was found.
    u_limits : (float or None, float or None)
        The input limits that were applied.
    """

    controller: str
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    r: np.ndarray
    v: np.ndarray
    status: str
    message: str
    state_names: tuple
    dt: float
    t_final: float
    integrator: str = "backward-euler"
    warnings: list = field(default_factory=list)
    u_ss: np.ndarray | None = None
    u_limits: tuple = (None, None)

    @property
    def ok(self) -> bool:
        return self.status == STATUS_OK

    def __repr__(self) -> str:  # a summary: the arrays would print tens of thousands of characters
        return (f"<Trajectory {self.controller}: {self.status}, {len(self.t)} samples, "
                f"states {', '.join(self.state_names)}, dt {self.dt:g} s, t_final {self.t_final:g} s, "
                f"{self.integrator}>")


@dataclass(eq=False)
class PlantKernels:
    """Compiled plant functions; argument order (x_1..x_n, u, p_1..p_m).

    Attributes
    ----------
    rhs : callable
        -> [F_1 .. F_n], F = f + g u.
    rhs_jac : callable
        -> [F_1 .. F_n, dF_1/dx_1, dF_1/dx_2, ..., dF_n/dx_n] (row-major Jacobian).
    output : callable
        (x_1..x_n, p_1..p_m) -> [h].
    newton_update : callable or None
        For n <= 3, one Newton iteration of the backward-Euler equation in
        closed form: (z_1..z_n, x_1..x_n, u, d_1..d_n, p_1..p_m, dt) ->
        [z_new_1 .. z_new_n], where d is the state disturbance.
    """

    n: int
    rhs: Callable
    rhs_jac: Callable
    output: Callable
    #: builds ``newton_update`` on first use (``check`` linearises without ever needing it)
    _build_newton_update: Callable[[], Callable | None] | None = field(default=None, repr=False)
    _newton_update: Callable | None = field(default=None, repr=False)

    @property
    def newton_update(self) -> Callable | None:
        if self._build_newton_update is not None:
            self._newton_update, self._build_newton_update = self._build_newton_update(), None
        return self._newton_update


def plant_kernels(plant: SymbolicPlant, module: str = "math") -> PlantKernels:
    """Compile the plant's right-hand side, its Jacobian and its output."""
    key = ("kernels", module)
    if key in plant._cache:
        return plant._cache[key]
    from .analysis import tidy_derivative
    # Internal symbols are Dummies: no name a plant file can declare equals them.
    u = sp.Dummy("u", real=True)
    F = plant.f + plant.g * u
    x = sp.Matrix(plant.states)
    jac = [tidy_derivative(e) for e in F.jacobian(x)]
    args = list(plant.states) + [u] + list(plant.parameters)
    k = PlantKernels(
        n=plant.n,
        rhs=compile_exprs(args, list(F), module),
        rhs_jac=compile_exprs(args, list(F) + jac, module),
        output=compile_exprs(list(plant.states) + list(plant.parameters), [plant.h], module),
        _build_newton_update=(lambda: _newton_update(plant, F, jac, u, module)) if plant.n <= 3 else None,
    )
    plant._cache[key] = k
    return k


#: The closed-form Newton update is compiled only when f + g u and its Jacobian have at
#: most this many operations in all; beyond, the general iteration (residual, Jacobian,
#: linear solve) does the same arithmetic in separate calls.
NEWTON_CLOSED_FORM_MAX_OPS = 20000


def _newton_update(plant: SymbolicPlant, F: sp.Matrix, jac: list, u: sp.Symbol, module: str):
    """One Newton iteration of x_new - x - dt (F(x_new, u) + d) = 0, in one compiled call.

    With the residual r(z) and A = I - dt dF/dz, the update is z - A^(-1) r, by Cramer's
    rule (n <= 3). The function is built in stages (r and A first, then Cramer's rule
    in their entries as placeholder symbols), so sympy never forms det(A) or adj(A) of
    the plant's expressions: that can take without end when sympy's automatic
    simplification meets parameters in fractions. Returns None (use the general
    iteration) when the plant's expressions exceed NEWTON_CLOSED_FORM_MAX_OPS.
    """
    n = plant.n
    if sum(sp.count_ops(e) for e in [*F, *jac]) > NEWTON_CLOSED_FORM_MAX_OPS:
        return None
    xk = [sp.Dummy(f"xk{i}", real=True) for i in range(n)]
    d = [sp.Dummy(f"d{i}", real=True) for i in range(n)]
    dt = sp.Dummy("dt", positive=True)
    z = list(plant.states)
    r = [sp.Dummy(f"r{i}") for i in range(n)]
    a = [[sp.Dummy(f"a{i}{j}") for j in range(n)] for i in range(n)]
    definitions = [(r[i], z[i] - xk[i] - dt * (F[i] + d[i])) for i in range(n)]
    definitions += [(a[i][j], (1 if i == j else 0) - dt * jac[i * n + j])
                    for i in range(n) for j in range(n)]
    step = solve_small(a, r)
    update = [z[i] - step[i] for i in range(n)]
    args = [*z, *xk, u, *d, *plant.parameters, dt]
    return compile_exprs(args, update, module, definitions=definitions)


def disturbance_function(disturbances: Sequence[DisturbanceSpec], state_names: Sequence[str],
                         amplitudes: Sequence[float] | None = None):
    """Build d(t) -> (input disturbance, state disturbances).

    Parameters
    ----------
    disturbances : sequence of DisturbanceSpec
    state_names : sequence of str
    amplitudes : sequence of float or of numpy.ndarray of shape (N,), optional
        Replace each disturbance's amplitude (per-scenario studies; arrays give
        one value per scenario, and d(t) then returns arrays).

    Returns
    -------
    callable or None
        ``d(t) -> (du, [dx_1..dx_n])``; None when there are no disturbances.
    """
    if not disturbances:
        return None
    index = {name: i for i, name in enumerate(state_names)}
    n = len(state_names)
    amps = [float(d.amplitude) for d in disturbances] if amplitudes is None else list(amplitudes)
    items = [(d.target, d.shape, a, float(d.start),
              math.inf if d.stop is None else float(d.stop),
              float(d.frequency_hz or 0.0)) for d, a in zip(disturbances, amps)]

    def d(t: float):
        du = 0.0
        dx = [0.0] * n
        for target, shape, amp, start, stop, freq in items:
            if not (start <= t < stop):
                continue
            val = amp * math.sin(2 * math.pi * freq * (t - start)) if shape == "sine" else amp
            if target == "input":
                du += val
            else:
                dx[index[target]] += val
        return du, dx

    return d


def solve_small(J, r):
    """Solve J dx = r for small n (floats or numpy arrays elementwise).

    Parameters
    ----------
    J : list of lists, shape (n, n)
    r : list, length n

    Returns
    -------
    list, length n
    """
    n = len(r)
    if n == 1:
        return [r[0] / J[0][0]]
    if n == 2:
        det = J[0][0] * J[1][1] - J[0][1] * J[1][0]
        return [(r[0] * J[1][1] - J[0][1] * r[1]) / det, (J[0][0] * r[1] - J[1][0] * r[0]) / det]
    if n == 3:
        a, b, c = J
        c0 = b[1] * c[2] - b[2] * c[1]
        c1 = b[2] * c[0] - b[0] * c[2]
        c2 = b[0] * c[1] - b[1] * c[0]
        det = a[0] * c0 + a[1] * c1 + a[2] * c2
        x0 = (r[0] * c0 + a[1] * (b[2] * r[2] - r[1] * c[2]) + a[2] * (r[1] * c[1] - b[1] * r[2])) / det
        x1 = (a[0] * (r[1] * c[2] - b[2] * r[2]) + r[0] * c1 + a[2] * (b[0] * r[2] - r[1] * c[0])) / det
        x2 = (a[0] * (b[1] * r[2] - r[1] * c[1]) + a[1] * (r[1] * c[0] - b[0] * r[2]) + r[0] * c2) / det
        return [x0, x1, x2]
    if isinstance(r[0], np.ndarray):
        A = np.stack([np.stack(row, axis=-1) for row in J], axis=-2)
        b = np.stack(r, axis=-1)
        return list(np.moveaxis(np.linalg.solve(A, b[..., None])[..., 0], -1, 0))
    sol = np.linalg.solve(np.array(J, dtype=float), np.array(r, dtype=float))
    return [float(v) for v in sol]


def simulate(plant: SymbolicPlant, law: CompiledLaw, *, t_final: float | None = None,
             dt: float | None = None, integrator: str | None = None,
             parameter_values: Sequence[float] | None = None,
             x0: Sequence[float] | None = None,
             disturbance_amplitudes: Sequence[float] | None = None) -> Trajectory:
    """Simulate one closed loop.

    Parameters
    ----------
    plant : SymbolicPlant
    law : CompiledLaw
        Designed for the same plant (its model: nominal parameters).
    t_final, dt : float, optional
        Override the plant file.
    integrator : {"backward-euler", "rk45", "radau"}, optional
    parameter_values : array of shape (m,), optional
        Parameters of the simulated plant (default: the file's plant parameters).
    x0 : array of shape (n,), optional
    disturbance_amplitudes : array of shape (D,), optional
        Amplitudes of the file's D disturbances (default: as in the file).

    Returns
    -------
    Trajectory
    """
    sim = plant.spec.simulation
    dt = float(sim.dt if dt is None else dt)
    t_final = float(sim.t_final if t_final is None else t_final)
    integrator = integrator or sim.integrator
    if integrator not in INTEGRATORS:
        raise SpecError(f"unknown integrator {integrator!r}; choose one of {', '.join(INTEGRATORS)}",
                        key="simulation.integrator")
    steps = int(round(t_final / dt))
    if steps < 1:
        steps = 1
    n = plant.n
    p = [float(v) for v in (plant.plant_parameter_values if parameter_values is None else parameter_values)]
    x = [float(v) for v in (plant.x0 if x0 is None else x0)]
    kern = plant_kernels(plant, "math")
    law_fn = law.function("math")
    dist = disturbance_function(sim.disturbances, plant.state_names, disturbance_amplitudes)
    u_lo = -math.inf if plant.u_min is None else plant.u_min
    u_hi = math.inf if plant.u_max is None else plant.u_max
    limit = float(sim.divergence_limit)

    bounds = state_bounds(plant)
    status, message = STATUS_OK, ""
    xprev = x
    dec0 = None
    ode = None
    if integrator != "backward-euler":
        ode = _ode_stepper(kern, p, dist, integrator, int(sim.max_steps))
    u_d = law.steady_state_inputs(np.arange(steps + 1) * dt).tolist()
    xs_list = []  # lists while running (fast appends), arrays at the end
    us_list = []
    vs_list = []
    for k in range(steps + 1):
        t = k * dt
        if k == 0 and bounds and _outside(x, bounds) is not None:
            status, message = "out_of_bounds", _bounds_message(plant, x, bounds, t)
            xs_list.append(x); us_list.append(math.nan); vs_list.append(math.nan)
            break
        try:
            u, v, dec = law_fn(t, *x, *xprev, u_d[k])
            # math-mode powers of negative bases are complex (numpy gives NaN): a domain error
            u, v, dec = float(u), float(v), float(dec)
        except (ZeroDivisionError, ValueError, OverflowError, TypeError) as exc:
            u = v = math.nan
            dec = _safe_dec(law_fn, t, x, xprev, u_d[k])
            if dec is None or dec != 0.0:
                why = ("it is not real-valued there (a fractional power of a negative number)"
                       if isinstance(exc, TypeError) else str(exc))
                status, message = "domain_error", (f"the {law.name} law cannot be evaluated at "
                                                   f"t = {t:.4g} s, x = {format_vector(x, '.4g')}: {why}")
                xs_list.append(x); us_list.append(math.nan); vs_list.append(math.nan)
                break
        if dec0 is None:
            dec0 = dec if dec != 0.0 else 1.0
        # vanished at this sample, or changed sign since x0: it vanished on the way
        if abs(dec) <= SINGULAR_TOL * abs(dec0) or (dec > 0) != (dec0 > 0):
            status = "singular"
            message = (f"the decoupling term L_g L_f^{law.relative_degree - 1} h vanished by "
                       f"t = {t:.4g} s (value {dec:.3g} at x = {format_vector(x, '.4g')}, {dec0:.3g} at x0): the "
                       "relative degree is not defined there")
            xs_list.append(x); us_list.append(math.nan); vs_list.append(math.nan)
            break
        if u < u_lo:
            u = u_lo
        elif u > u_hi:
            u = u_hi
        xs_list.append(x)
        us_list.append(u)
        vs_list.append(v)
        if k == steps:
            break
        t_next = t + dt
        try:
            if ode is None:
                du, dx = dist(t_next) if dist is not None else (0.0, None)
                z, err = _backward_euler(kern, x, xprev, u + du, dx, p, dt, n)
            else:
                z, err = ode(t, t_next, x, u)
        except (ZeroDivisionError, ValueError, OverflowError, TypeError) as exc:
            z, err = None, f"domain_error:the plant cannot be evaluated near x = {format_vector(x, '.4g')}: {exc}"
        if err is not None:
            word, _, text = err.partition(":")
            status, message = word, f"at t = {t_next:.4g} s: {text}"
            break
        bad = False
        for zi in z:
            if not (abs(zi) <= limit):  # also catches NaN
                bad = True
                break
        if bad:
            status = "diverged"
            message = (f"the state left |x| <= {limit:g} (divergence_limit) at t = {t_next:.4g} s: "
                       f"x = {format_vector(z, '.4g')}")
            xs_list.append(z); us_list.append(math.nan); vs_list.append(math.nan)
            break
        if bounds and _outside(z, bounds) is not None:
            status, message = "out_of_bounds", _bounds_message(plant, z, bounds, t_next)
            xs_list.append(z); us_list.append(math.nan); vs_list.append(math.nan)
            break
        xprev, x = x, z
    count = len(xs_list)
    ts = np.arange(count) * dt
    xs = np.array(xs_list, dtype=float).reshape(count, n)
    us = np.array(us_list, dtype=float)
    vs = np.array(vs_list, dtype=float)
    ys = _outputs(plant, xs, p)
    rs = reference_samples(plant, ts)
    u_ss = law.equilibrium_inputs(np.arange(steps + 1) * dt)[:count]
    return Trajectory(controller=law.name, t=ts, x=xs, u=us, y=ys, r=rs, v=vs, status=status,
                      message=message, state_names=plant.state_names, dt=dt, t_final=t_final,
                      integrator=integrator, warnings=list(law.warnings), u_ss=u_ss,
                      u_limits=(plant.u_min, plant.u_max))


def state_bounds(plant: SymbolicPlant) -> list[tuple[int, float, float]]:
    """``simulation.limits`` as (state index, low, high), in state order."""
    limits = plant.spec.simulation.limits
    return [(i, float(limits[name][0]), float(limits[name][1]))
            for i, name in enumerate(plant.state_names) if name in limits]


def _outside(x, bounds):
    for i, lo, hi in bounds:
        if not (lo <= x[i] <= hi):
            return i
    return None


def _bounds_message(plant, x, bounds, t) -> str:
    i = _outside(x, bounds)
    _, lo, hi = next(b for b in bounds if b[0] == i)
    return (f"the state {plant.state_names[i]} = {x[i]:.6g} left its limits [{lo:g}, {hi:g}] "
            f"(simulation.limits) at t = {t:.4g} s")


def _outputs(plant: SymbolicPlant, xs: np.ndarray, p) -> np.ndarray:
    """h at every sample at once (numpy), NaN where it is undefined."""
    fn = plant_kernels(plant, "numpy").output
    with np.errstate(all="ignore"):
        y = fn(*xs.T, *p)[0]
    return np.asarray(y, dtype=float) * np.ones(len(xs))


def _safe_dec(law_fn, t, x, xprev, u_d):
    # the decoupling term alone, when the law itself raised (a division by it)
    try:
        return float(law_fn(t, *x, *xprev, 0.0)[2])
    except (ZeroDivisionError, ValueError, OverflowError, TypeError):
        return None


def _backward_euler(kern: PlantKernels, x, xprev, u, dx, p, dt, n):
    """One step of eq. (6) by Newton's method. Returns (state, error or None)."""
    # predictor: linear extrapolation from the last two samples
    z = [2.0 * a - b for a, b in zip(x, xprev)]
    update = kern.newton_update
    d = dx if dx is not None else _ZEROS[n]
    for _ in range(NEWTON_MAXITER):
        try:
            if update is not None:  # n <= 3: the iteration in closed form
                zn = update(*z, *x, u, *d, *p, dt)
            else:
                zn = _general_update(kern, z, x, u, d, p, dt, n)
        except (ZeroDivisionError, np.linalg.LinAlgError):
            kern.rhs(*z, u, *p)  # a plant that cannot be evaluated here is a domain error
            return None, _newton_message(x, singular=True)
        size = 0.0
        scale = 1.0
        for i in range(n):
            a = zn[i]
            if a.__class__ is complex:  # a power of a negative base, in math mode
                return None, (f"domain_error:the plant is not real-valued near x = {format_vector(x, '.4g')} "
                              "(a fractional power of a negative number)")
            e = abs(a - z[i])
            if e > size:
                size = e
            if abs(a) > scale:
                scale = abs(a)
        z = zn
        if size <= NEWTON_TOL * scale:
            return z, None
        if not math.isfinite(size):
            break
    return None, _newton_message(x)


def _general_update(kern: PlantKernels, z, x, u, d, p, dt, n):
    """One Newton iteration for any n: residual and Jacobian, then a linear solve."""
    out = kern.rhs_jac(*z, u, *p)
    r = [z[i] - x[i] - dt * (out[i] + d[i]) for i in range(n)]
    J = [[(1.0 if i == j else 0.0) - dt * out[n + i * n + j] for j in range(n)] for i in range(n)]
    step = solve_small(J, r)
    return [z[i] - step[i] for i in range(n)]


_ZEROS = {n: [0.0] * n for n in range(1, 13)}


def _newton_message(x, singular: bool = False) -> str:
    why = " (its Jacobian I - dt dF/dx is singular)" if singular else ""
    return (f"newton_failed:Newton's method for the backward-Euler step did not converge{why} "
            f"from x = {format_vector(x, '.4g')} (try a smaller dt, or integrator = 'radau')")


#: solve_ivp may evaluate the plant at most this many times between two samples; a plant
#: that needs more is stiff for the method (rk45 with k = 1e8 would take hours).
ODE_MAX_EVALUATIONS_PER_SAMPLE = 20000


class _TooManyEvaluations(Exception):
    pass


def _ode_stepper(kern: PlantKernels, p, dist, method: str, total_budget: int):
    """solve_ivp between two samples, with the number of plant evaluations bounded.

    At most ODE_MAX_EVALUATIONS_PER_SAMPLE per sample interval and ``total_budget``
    over the run (``simulation.max_steps``); beyond, the step ends ``integrator_failed``.
    """
    from scipy.integrate import solve_ivp
    n = kern.n
    meth = "RK45" if method == "rk45" else "Radau"
    used = [0]

    def step(t0, t1, x, u):
        limit = min(ODE_MAX_EVALUATIONS_PER_SAMPLE, max(total_budget - used[0], 0))
        count = [0]

        def fun(t, z):
            count[0] += 1
            if count[0] > limit:
                raise _TooManyEvaluations
            if dist is not None:
                du, dx = dist(t)
                vals = kern.rhs(*z, u + du, *p)
                return [vals[i] + dx[i] for i in range(n)]
            return kern.rhs(*z, u, *p)

        def jac(t, z):
            du = dist(t)[0] if dist is not None else 0.0
            out = kern.rhs_jac(*z, u + du, *p)
            return np.array(out[n:], dtype=float).reshape(n, n)

        kw = {"jac": jac} if meth == "Radau" else {}
        try:
            sol = solve_ivp(fun, (t0, t1), x, method=meth, rtol=1e-9, atol=1e-11, **kw)
        except _TooManyEvaluations:
            other = "'backward-euler' or 'radau'" if meth == "RK45" else "'backward-euler'"
            where = ("in one sample interval" if limit == ODE_MAX_EVALUATIONS_PER_SAMPLE
                     else "in the whole run (simulation.max_steps)")
            return None, (f"integrator_failed:solve_ivp ({meth}) needed more than {limit} plant "
                          f"evaluations {where} from t = {t0:.4g} s: the plant is stiff for this "
                          f"method; use integrator = {other}")
        finally:
            used[0] += count[0]
        if not sol.success:
            return None, f"integrator_failed:solve_ivp ({meth}) failed: {sol.message}"
        return [float(v) for v in sol.y[:, -1]], None

    return step
