"""The closed loop: sampling, zero-order hold, plant integrators.

The controller samples the state every ``dt`` and holds its input until the
next sample. The plant is integrated between samples by

- ``backward-euler``: the paper's eq. (6), x_(k+1) = x_k + dt (f(x_(k+1)) +
  g(x_(k+1)) u_k), solved by Newton's method with the analytic Jacobian;
- ``rk45`` / ``radau``: scipy.integrate.solve_ivp with tight tolerances, for
  checking the discretisation error of the former.

One loop serves every number of inputs m: :func:`closed_loop` writes its one
description out for m (one input is the 1 x 1 case, unrolled to the float arithmetic
of a loop written for it). Its checks come in the batch's order, so a run and a lane
end with the same status: the law raising a math domain error, or its decoupling
term or inputs not finite, is ``domain_error``; the decoupling term (det A(x) for
m > 1) vanished is ``singular``.

A run that fails returns a :class:`Trajectory` with a status and the partial
trajectory; it does not raise (a bad argument, such as an unknown integrator,
is a :class:`~dtnmpc_cli.errors.SpecError` before the run starts). An exception
that is not a math domain error of the model (:func:`~dtnmpc_cli.steps.is_model_domain_error`)
is a bug and propagates.
"""

from __future__ import annotations

import linecache
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

from .controllers.law import CompiledLaw
from .errors import SpecError
from .formatting import format_vector
from .kernels import (  # noqa: F401
    NEWTON_MAXITER,
    NEWTON_TOL,
    SINGULAR_TOL,
    PlantKernels,
    decoupling_vanished,
    general_newton_update,
    plant_kernels,
    plant_output,
    solve_small,
)
from .settings import PlantSettings, references_at, run_settings
from .spec import SimulationSpec
from .steps import (
    INTEGRATORS,
    MODEL_EVALUATION_ERRORS,
    STATUS_OK,
    Hold,
    LawStep,
    RestWatch,
    StateFeedback,
    Status,
    is_model_domain_error,
    measure,
    rest_message,
    run_length,
    state_bounds,
)
from .symbolic import SymbolicPlant

__all__ = ["Trajectory", "Channel", "simulate", "closed_loop", "ode_right_hand_side",
           "ODE_MAX_EVALUATIONS_PER_SAMPLE"]


@dataclass(frozen=True, eq=False)  # arrays: no element-wise ==
class Channel:
    """Output channel i of a :class:`Trajectory` with its input i, as 1-D arrays.

    A square plant pairs output i with input i (the FLC's virtual input v_i is
    output i's); one channel is what the single-channel metrics, tables and
    figures read. Get it with :meth:`Trajectory.channel`.

    Attributes
    ----------
    index : int
    output_name, input_name : str
        Empty when the trajectory carries no names.
    controller : str
    t : numpy.ndarray, shape (K + 1,)
    y, r : numpy.ndarray, shape (K + 1,)
        Output i and its reference.
    u, v : numpy.ndarray, shape (K + 1,)
        Input i and virtual input i (NaN for DT-NMPC).
    u_ss : numpy.ndarray, shape (K + 1,), or None
    u_limits : (float or None, float or None)
        Input i's limits.
    dt : float
    ok : bool
        Whether the run reached its end (status "ok").
    at_rest : bool
        Whether the state came to rest at the end (:class:`~dtnmpc_cli.steps.RestWatch`);
        a run that is not is not settled.
    """

    index: int
    output_name: str
    input_name: str
    controller: str
    t: np.ndarray
    y: np.ndarray
    r: np.ndarray
    u: np.ndarray
    v: np.ndarray
    u_ss: np.ndarray | None
    u_limits: tuple
    dt: float
    ok: bool
    at_rest: bool = True


@dataclass(eq=False)
class Trajectory:
    """One closed-loop run.

    Every signal is 2-D with one column per channel, for any number of inputs m
    (one input is m = 1: column 0; ``y[:, 0]`` is the output as a 1-D array).
    :meth:`channel` gives output i with input i as 1-D arrays, by index or name.

    Attributes
    ----------
    controller : str
    t : numpy.ndarray, shape (K + 1,)
        Sample times (truncated at a failure).
    x : numpy.ndarray, shape (K + 1, n)
        States at the samples.
    u : numpy.ndarray, shape (K + 1, m)
        Input applied from each sample to the next (after saturation); the
        last row is the law at the final sample, not applied.
    y, r : numpy.ndarray, shape (K + 1, m)
        Outputs and references (a square plant has as many outputs as inputs).
    v : numpy.ndarray, shape (K + 1, m)
        FLC virtual inputs (NaN for DT-NMPC).
    status : str
        "ok" or one of FAILURE_STATUSES.
    message : str
    state_names : tuple of str
    dt : float
    t_final : float
        The requested end time.
    u_ss : numpy.ndarray, shape (K + 1, m), or None
        The steady-state input of the reference equilibrium at each sample (nominal
        model; quasi-static along a time-varying reference), NaN where none was found.
    u_limits : (float or None, float or None), or (tuple, tuple) of length m for m > 1
        The input limits that were applied (as :attr:`dtnmpc_cli.steps.Hold.limits`).
    output_names, input_names : tuple of str, length m
        The plant's names (empty for a trajectory built without them).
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
    output_names: tuple = ()
    input_names: tuple = ()
    #: Whether the state came to rest at the end of the run (False: not settled; the reason is in
    #: ``warnings``).
    at_rest: bool = True

    @property
    def ok(self) -> bool:
        return self.status == STATUS_OK

    @property
    def m(self) -> int:
        """The number of inputs (and outputs): the columns of ``u``."""
        return self.u.shape[1]

    def channel(self, key: int | str = 0) -> Channel:
        """Output i and input i as 1-D arrays.

        Parameters
        ----------
        key : int or str
            The channel's index, or an output or input name (``traj.channel("theta")``).

        Returns
        -------
        Channel

        Raises
        ------
        KeyError
            For a name that is neither an output nor an input; IndexError for an index
            outside 0 .. m - 1.
        """
        if isinstance(key, str):
            names = [*self.output_names, *self.input_names]
            if key not in names:
                raise KeyError(f"no output or input {key!r}; outputs: {', '.join(self.output_names) or 'none'}, "
                               f"inputs: {', '.join(self.input_names) or 'none'}")
            i = names.index(key) % max(len(self.output_names), 1)
        else:
            i = int(key)
            if not 0 <= i < self.m:
                raise IndexError(f"channel {key} of a trajectory of {self.m} channel(s)")
        lo, hi = self.u_limits
        if self.m > 1:
            lo, hi = lo[i], hi[i]
        name = (lambda names: names[i] if len(names) > i else "")
        return Channel(i, name(self.output_names), name(self.input_names), self.controller, self.t,
                       self.y[:, i], self.r[:, i], self.u[:, i], self.v[:, i],
                       None if self.u_ss is None else self.u_ss[:, i], (lo, hi), self.dt, self.ok, self.at_rest)

    def __repr__(self) -> str:  # a summary: the arrays would print tens of thousands of characters
        return (f"<Trajectory {self.controller}: {self.status}, {len(self.t)} samples, "
                f"states {', '.join(self.state_names)}, dt {self.dt:g} s, t_final {self.t_final:g} s, "
                f"{self.integrator}>")


def simulate(plant: SymbolicPlant, law: CompiledLaw, settings: PlantSettings | None = None, *,
             simulation: SimulationSpec | None = None, t_final: float | None = None,
             dt: float | None = None, integrator: str | None = None,
             parameter_values: Sequence[float] | None = None,
             x0: Sequence[float] | None = None,
             disturbance_amplitudes: Sequence[float] | None = None,
             unstable_at_reference: bool = False) -> Trajectory:
    """Simulate one closed loop.

    Built from the steps of :mod:`dtnmpc_cli.steps` (measure, estimate, law, hold,
    integrate) on floats, by the loop :func:`closed_loop` writes for the law's m inputs.

    Parameters
    ----------
    plant : SymbolicPlant
    law : CompiledLaw
        Designed for the same plant (its model: nominal parameters).
    settings : PlantSettings, optional
        The plant file's settings: x0, references, input limits, the simulated plant's
        parameters (default: the ones the law was designed with, ``law.settings``).
    simulation : SimulationSpec, optional
        The simulation settings (dt, t_final, integrator, disturbances, state limits,
        divergence limit, max_steps), validated as the file's ``[simulation]`` table is
        (:func:`dtnmpc_cli.setup.simulation_settings`); default: ``settings.simulation``.
    t_final, dt : float, optional
        Override the settings.
    integrator : {"backward-euler", "rk45", "radau"}, optional
    parameter_values : array of shape (m,), optional
        Parameters of the simulated plant (default: the file's plant parameters).
    x0 : array of shape (n,), optional
    disturbance_amplitudes : array of shape (D,), optional
        Amplitudes of the file's D disturbances (default: as in the file).
    unstable_at_reference : bool
        Whether the loop is known unstable at the reference (``LocalStability.unstable_at_reference``;
        :func:`~dtnmpc_cli.pipeline.simulate_plant` passes it): the check that the state came to
        rest (:class:`~dtnmpc_cli.steps.RestWatch`, which decides ``Trajectory.at_rest``) then
        counts any growth at the end, not only a clear one.

    Returns
    -------
    Trajectory
        u, v, y, r and u_ss of shape (K + 1, m), one column per channel (m = 1 for one input).
    """
    settings, sim = run_settings(law, settings, simulation)
    dt, t_final, steps = run_length(sim, t_final, dt)
    integrator = integrator or sim.integrator
    if integrator not in INTEGRATORS:
        raise SpecError(f"unknown integrator {integrator!r}; choose one of {', '.join(INTEGRATORS)}",
                        key="simulation.integrator")
    p = [float(v) for v in (settings.plant_parameter_values if parameter_values is None else parameter_values)]
    x = [float(v) for v in (settings.x0 if x0 is None else x0)]
    hold = Hold(plant, settings, disturbance_amplitudes, sim)
    integrate = _integrator(plant_kernels(plant, "math"), p, hold, integrator, int(sim.max_steps), dt)
    law_step = LawStep(law, "math", np.arange(steps + 1) * dt)
    loop = closed_loop(law_step.m)
    xs_list, us_list, vs_list, status = loop(plant, law_step, StateFeedback(), integrate, x, dt, steps,
                                             float(sim.divergence_limit), state_bounds(plant, sim),
                                             hold.u_lo.tolist(), hold.u_hi.tolist())
    return _trajectory(plant, settings, law_step, hold, xs_list, us_list, vs_list, p, dt, t_final, integrator,
                       status, unstable_at_reference)


#: The closed loop of one run on floats (:func:`closed_loop` specialises it for m inputs): at each
#: sample the steps of :mod:`dtnmpc_cli.steps` (estimate, law, the singular test, hold, integrate,
#: the divergence and state-limit tests), in the batch's order of checks. A line holding ``@`` is
#: written once per input j with ``@`` -> j; ``{U}`` and ``{V}`` are the m inputs as the plant's
#: kernels take them (a float for one input, a tuple of m), ``{NAN}`` the same of NaNs, ``{UVD}``
#: the names of the law's outputs and ``{UD}`` its last m arguments, u_d at sample k.
_LOOP_SOURCE = """
def loop(plant, law_step, estimator, integrate, x, dt, steps, limit, bounds, lo, hi):
    status = OK
    law_fn = law_step.fn
    estimated = not estimator.identity
    lo@, hi@ = lo[@], hi[@]
    ud@ = law_step.u_d_columns[@]
    nan = {NAN}
    inf = math.inf
    xprev = xh = xhprev = x
    dec0 = None
    xs_list = []  # lists while running (fast appends), arrays at the end
    us_list = []
    vs_list = []
    for k in range(steps + 1):
        t = k * dt
        if k == 0 and bounds and outside(x, bounds) is not None:
            status = bounds_failure(plant, x, bounds, t)
            xs_list.append(x)
            us_list.append(nan)
            vs_list.append(nan)
            break
        if estimated:  # the estimate step; x itself under state feedback
            xhprev, xh = xh, estimator(None, x)
        else:
            xhprev, xh = xprev, x
        try:
            {UVD} = law_fn(t, *xh, *xhprev, {UD})  # the law step (LawStep.fn)
            # math-mode powers of negative bases are complex: float() raises TypeError, a domain error
            u@ = float(u@)
            v@ = float(v@)
            dec = float(dec)
        except MODEL_EVALUATION_ERRORS as exc:
            if not is_model_domain_error(exc):
                raise
            u@ = v@ = math.nan
            dec = law_step.decoupling_alone(t, xh, xhprev)
            if dec is None or dec != 0.0:  # else a division by the vanished decoupling term: singular
                status = law_failure(law_step, t, x, exc)
                xs_list.append(x)
                us_list.append(nan)
                vs_list.append(nan)
                break
        if dec0 is None:
            dec0 = dec if dec != 0.0 else 1.0
            floor = SINGULAR_TOL * abs(dec0)
            positive = dec0 > 0
        # the decoupling term not finite, vanished (decoupling_vanished(dec, dec0) on floats, without a
        # call per sample: |dec| <= floor or a sign change), or an input not finite, as in the batch
        if not (floor < abs(dec) < inf) or (dec > 0) is not positive or {NOT_FINITE}:
            status = law_failure(law_step, t, x, None, dec, dec0, {U})
            xs_list.append(x)
            us_list.append(nan)
            vs_list.append(nan)
            break
        u@ = lo@ if u@ < lo@ else hi@ if u@ > hi@ else u@  # the hold step: each input to its limits
        xs_list.append(x)
        us_list.append({U})
        vs_list.append({V})
        if k == steps:
            break
        t_next = t + dt
        try:
            z, failure = integrate(t, t_next, x, xprev, {U})
        except MODEL_EVALUATION_ERRORS as exc:
            if not is_model_domain_error(exc):
                raise
            z, failure = None, cannot_evaluate(x, exc)
        if failure is not None:
            status = (failure[0], f"at t = {t_next:.4g} s: {failure[1]}")
            break
        bad = False
        for zi in z:
            if not (abs(zi) <= limit):  # also catches NaN
                bad = True
                break
        if bad:
            status = diverged(z, limit, t_next)
            xs_list.append(z)
            us_list.append(nan)
            vs_list.append(nan)
            break
        if bounds and outside(z, bounds) is not None:
            status = bounds_failure(plant, z, bounds, t_next)
            xs_list.append(z)
            us_list.append(nan)
            vs_list.append(nan)
            break
        xprev, x = x, z
    return xs_list, us_list, vs_list, status
"""

_LOOPS: dict[int, Callable] = {}


def closed_loop(m: int) -> Callable:
    """The closed loop of one run for m inputs, :data:`_LOOP_SOURCE` written out for m (cached).

    One description for every m: the per-input lines are unrolled, so that one input runs
    the float arithmetic of a loop written for it (no lists of one input), and m inputs the
    same steps on m floats.

    Returns
    -------
    callable
        ``loop(plant, law_step, estimator, integrate, x, dt, steps, limit, bounds, lo, hi)
        -> (states, inputs, virtual_inputs, status)``: lists of the samples' x (n floats), u and
        v (as the kernels take them) and the run's :data:`~dtnmpc_cli.steps.Status`; ``lo``,
        ``hi`` are the m input limits.
    """
    if m not in _LOOPS:
        def inputs(prefix: str) -> str:
            names = [f"{prefix}{j}" for j in range(m)]
            return names[0] if m == 1 else "(" + ", ".join(names) + ",)"  # the kernels' input argument
        source = _LOOP_SOURCE.replace("{U}", inputs("u")).replace("{V}", inputs("v"))
        source = source.replace("{NAN}", "math.nan" if m == 1 else "(" + "math.nan, " * m + ")")
        source = source.replace("{UVD}", ", ".join([*(f"u{j}" for j in range(m)), *(f"v{j}" for j in range(m)),
                                                    "dec"]))
        source = source.replace("{UD}", ", ".join(f"ud{j}[k]" for j in range(m)))
        source = source.replace("{NOT_FINITE}", " or ".join(f"u{j} - u{j} != 0.0" for j in range(m)))
        lines = []
        for line in source.splitlines():
            lines += [line.replace("@", str(j)) for j in range(m)] if "@" in line else [line]
        source = "\n".join(lines) + "\n"
        filename = f"<dtnmpc closed loop, m = {m}>"
        linecache.cache[filename] = (len(source), None, source.splitlines(True), filename)  # for tracebacks
        namespace: dict[str, Any] = {"math": math, "OK": (STATUS_OK, ""), "SINGULAR_TOL": SINGULAR_TOL,
                     "MODEL_EVALUATION_ERRORS": MODEL_EVALUATION_ERRORS,
                     "is_model_domain_error": is_model_domain_error, "outside": _outside,
                     "bounds_failure": _bounds_failure, "law_failure": _law_failure,
                     "cannot_evaluate": _cannot_evaluate, "diverged": _diverged}
        exec(compile(source, filename, "exec"), namespace)  # noqa: S102 - our own template, no input
        _LOOPS[m] = namespace["loop"]
    return _LOOPS[m]


def _trajectory(plant: SymbolicPlant, settings: PlantSettings, law_step: LawStep, hold: Hold, xs_list: list,
                us_list: list, vs_list: list, p: list, dt: float, t_final: float, integrator: str,
                status: Status, unstable_at_reference: bool = False) -> Trajectory:
    """The :class:`Trajectory` of a finished loop: the samples as arrays of one column per channel."""
    count, n, m = len(xs_list), plant.n, law_step.m
    ts = np.arange(count) * dt
    xs = np.array(xs_list, dtype=float).reshape(count, n)
    with np.errstate(all="ignore"):  # the measure step, every sample at once
        ys = measure(plant_output(plant, "numpy"), xs.T, p, count).reshape(count, m)
    u_ss = law_step.equilibrium_inputs()
    rs = references_at(plant, settings, ts).reshape(count, m)
    warnings = list(law_step.warnings)
    at_rest = True
    if status[0] == STATUS_OK:  # the output may look settled while a state it does not see still moves
        watch = RestWatch(count - 1)
        watch.observe_history(xs)
        moving = watch.moving(RestWatch.GROWTH_UNSTABLE if unstable_at_reference else RestWatch.GROWTH)
        if moving.any():
            at_rest = False
            warnings.append(f"{law_step.name}: "
                            + rest_message(watch, plant.state_names, moving, dt, unstable_at_reference))
    return Trajectory(controller=law_step.name, t=ts, x=xs, u=np.array(us_list, dtype=float).reshape(count, m),
                      y=ys, r=rs,
                      v=np.array(vs_list, dtype=float).reshape(count, m), status=status[0], message=status[1],
                      state_names=plant.state_names, dt=dt, t_final=t_final, integrator=integrator,
                      warnings=warnings,
                      u_ss=None if u_ss is None else np.asarray(u_ss, dtype=float)[:count].reshape(count, m),
                      u_limits=hold.limits, output_names=tuple(plant.output_names),
                      input_names=tuple(plant.input_names), at_rest=at_rest)


def _cannot_evaluate(x, exc) -> Status:
    return ("domain_error", f"the plant cannot be evaluated near x = {format_vector(x, '.4g')}: {exc}")


def _diverged(z, limit: float, t_next: float) -> Status:
    return ("diverged", f"the state left |x| <= {limit:g} (divergence_limit) at t = {t_next:.4g} s: "
                        f"x = {format_vector(z, '.4g')}")


def _law_failure(law_step: LawStep, t: float, x, exc: BaseException | None, dec: float = math.nan,
                 dec0: float = math.nan, u=None) -> Status:
    """Why the law step stopped the run at sample time t: it raised ``exc`` (a model domain error),
    its decoupling term is not finite, vanished (``singular``), or its inputs ``u`` are not finite."""
    where = f"the {law_step.name} law cannot be evaluated at t = {t:.4g} s, x = {format_vector(x, '.4g')}: "
    if exc is not None:
        return ("domain_error", where + ("it is not real-valued there (a fractional power of a negative number)"
                                         if isinstance(exc, TypeError) else str(exc)))
    if not math.isfinite(dec):
        return ("domain_error", where + f"its decoupling term is {dec} there")
    if decoupling_vanished(dec, dec0):
        if law_step.m == 1:
            return ("singular",
                    f"the decoupling term L_g L_f^{law_step.relative_degree - 1} h vanished by t = {t:.4g} s "
                    f"(value {dec:.3g} at x = {format_vector(x, '.4g')}, {dec0:.3g} at x0): the relative "
                    "degree is not defined there")
        return ("singular", f"the decoupling matrix A(x) became singular by t = {t:.4g} s (det A = {dec:.3g} at "
                            f"x = {format_vector(x, '.4g')}, {dec0:.3g} at x0): the vector relative degree is "
                            "not defined there")
    return ("domain_error", where + f"it is not finite there (u = {format_vector(np.ravel(u), '.4g')})")


def _outside(x, bounds):
    for i, lo, hi in bounds:
        if not (lo <= x[i] <= hi):
            return i
    return None


def _bounds_failure(plant, x, bounds, t) -> Status:
    i = _outside(x, bounds)
    _, lo, hi = next(b for b in bounds if b[0] == i)
    return ("out_of_bounds", f"the state {plant.state_names[i]} = {x[i]:.6g} left its limits [{lo:g}, {hi:g}] "
                             f"(simulation.limits) at t = {t:.4g} s")


def _integrator(kern: PlantKernels, p, hold: Hold, method: str, total_budget: int, dt: float) -> Callable:
    """The integrate step on floats: ``(t, t_next, x, xprev, u) -> (state, None)`` or ``(None, Status)``.

    ``u`` is the held input; the hold's disturbances act over the interval (for backward
    Euler at its end, t_next; solve_ivp evaluates them wherever it samples the plant).
    """
    if method != "backward-euler":
        return _ode_stepper(kern, p, hold.disturbance, method, total_budget)
    return partial(_backward_euler_step, kern, p, dt, kern.n, hold.disturbance)


def _disturbed_input(u, du):
    """The held input plus the input disturbance, as the plant's kernels take it: ``u + du`` for one
    input (floats), the m sums as a tuple of floats for several (``du`` an array of m)."""
    if u.__class__ is float:
        return u + du
    return tuple(a + b for a, b in zip(u, du.tolist()))


def _backward_euler_step(kern: PlantKernels, p, dt, n, dist, t, t_next, x, xprev, u):
    """One step of eq. (6) from t to t_next by Newton's method: (state, None) or (None, Status)."""
    if dist is not None:
        du, d = dist(t_next)
        u = _disturbed_input(u, du)
    else:  # one input plus 0.0 (-0.0 -> 0.0), as the batch's u + du; m inputs: a tuple as held
        u, d = (u + 0.0 if u.__class__ is float else u), _ZEROS[n]
    z = [2.0 * a - b for a, b in zip(x, xprev)]  # kernels.newton_predictor, inline
    update = kern.newton_update
    for _ in range(NEWTON_MAXITER):
        try:
            if update is not None:  # n <= 3: the iteration in closed form
                zn = update(*z, *x, u, *d, *p, dt)
            else:
                zn = general_newton_update(kern, z, x, u, d, p, dt, n)
        except (ZeroDivisionError, np.linalg.LinAlgError):
            kern.rhs(*z, u, *p)  # a plant that cannot be evaluated here is a domain error
            try:
                kern.rhs_jac(*z, u, *p)
            except MODEL_EVALUATION_ERRORS as exc:  # the plant can, its Jacobian cannot
                if not is_model_domain_error(exc):
                    raise
                return None, ("newton_failed", "the backward-Euler step needs the plant's Jacobian dF/dx, "
                              f"which cannot be evaluated at x = {format_vector(z, '.4g')} although the plant "
                              "can (a 0/0 such as d(v sqrt(v^2))/dv at v = 0): write the model without it "
                              "(v*abs(v) for v*sqrt(v**2); sqrt(vx**2 + vy**2 + 1e-12) for a norm), or use "
                              "integrator = 'rk45', which needs no Jacobian")
            return None, _newton_failure(x, singular=True)
        size = 0.0
        scale = 1.0
        for i in range(n):
            a = zn[i]
            if a.__class__ is complex:  # a power of a negative base, in math mode
                return None, ("domain_error", f"the plant is not real-valued near x = {format_vector(x, '.4g')} "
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
    return None, _newton_failure(x)


_ZEROS = {n: [0.0] * n for n in range(1, 13)}


def _newton_failure(x, singular: bool = False) -> Status:
    why = " (its Jacobian I - dt dF/dx is singular)" if singular else ""
    return ("newton_failed", f"Newton's method for the backward-Euler step did not converge{why} "
                             f"from x = {format_vector(x, '.4g')} (try a smaller dt, or integrator = 'radau')")


#: solve_ivp may evaluate the plant at most this many times between two samples; a plant
#: that needs more is stiff for the method (rk45 with k = 1e8 would take hours).
ODE_MAX_EVALUATIONS_PER_SAMPLE = 20000


class _TooManyEvaluations(Exception):
    pass


def ode_right_hand_side(kern: PlantKernels, p, dist, u) -> Callable:
    """``f(t, z)``: the plant over a sample interval with the input ``u`` held, as solve_ivp sees it.

    The disturbances ``dist`` (:attr:`~dtnmpc_cli.steps.Hold.disturbance`, or None) are
    evaluated at t; ``z`` is solve_ivp's array of n (its entries numpy floats). The batch's
    lanes ask it whether a lane's plant raises a model domain error where their numpy
    evaluation is not finite (:mod:`dtnmpc_cli.batch`).
    """
    n = kern.n
    if dist is None:
        return lambda t, z: kern.rhs(*z, u, *p)

    def rhs(t, z):
        du, dx = dist(t)
        vals = kern.rhs(*z, _disturbed_input(u, du), *p)
        return [vals[i] + dx[i] for i in range(n)]

    return rhs


def _ode_stepper(kern: PlantKernels, p, dist, method: str, total_budget: int):
    """The integrate step by solve_ivp between two samples, plant evaluations bounded.

    ``step(t0, t1, x, xprev, u) -> (state, None)`` or ``(None, Status)``. At most ODE_MAX_EVALUATIONS_PER_SAMPLE per sample interval and ``total_budget``
    over the run (``simulation.max_steps``); beyond, the step ends ``integrator_failed``.
    """
    from scipy.integrate import solve_ivp  # here: only rk45 / radau need it (start-up time)
    n = kern.n
    meth = "RK45" if method == "rk45" else "Radau"
    used = [0]

    def step(t0, t1, x, xprev, u):
        limit = min(ODE_MAX_EVALUATIONS_PER_SAMPLE, max(total_budget - used[0], 0))
        count = [0]
        rhs = ode_right_hand_side(kern, p, dist, u)

        def fun(t, z):
            count[0] += 1
            if count[0] > limit:
                raise _TooManyEvaluations
            return rhs(t, z)

        def jac(t, z):
            out = kern.rhs_jac(*z, u if dist is None else _disturbed_input(u, dist(t)[0]), *p)
            return np.array(out[n:], dtype=float).reshape(n, n)

        kw = {"jac": jac} if meth == "Radau" else {}
        try:
            sol = solve_ivp(fun, (t0, t1), x, method=meth, rtol=1e-9, atol=1e-11, **kw)
        except _TooManyEvaluations:
            other = "'backward-euler' or 'radau'" if meth == "RK45" else "'backward-euler'"
            where = ("in one sample interval" if limit == ODE_MAX_EVALUATIONS_PER_SAMPLE
                     else "in the whole run (simulation.max_steps)")
            return None, ("integrator_failed", f"solve_ivp ({meth}) needed more than {limit} plant "
                                               f"evaluations {where} from t = {t0:.4g} s: the plant is "
                                               f"stiff for this method; use integrator = {other}")
        finally:
            used[0] += count[0]
        if not sol.success:
            return None, ("integrator_failed", f"solve_ivp ({meth}) failed: {sol.message}")
        return [float(v) for v in sol.y[:, -1]], None

    return step
