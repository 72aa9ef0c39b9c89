"""The steps both closed-loop simulators are built from: measure, estimate, law, hold, integrate.

At each sample k (time t = k dt) a loop

1. **measures** the output, y = h(x) (:func:`measure`);
2. **estimates** the state from it (:class:`StateFeedback`: the identity, x_hat = x,
   the place of a state estimator later);
3. evaluates the **law** at the estimate, u, v, dec = law(t, x_hat, x_hat_prev, u_d(t))
   (:class:`LawStep`, the one place that calls the controller), and applies the
   singular test :func:`~dtnmpc_cli.kernels.decoupling_vanished`;
4. **holds** the input over the sample interval (:class:`Hold`): saturated to
   [u_min, u_max], held constant (zero-order hold), with the file's disturbances added;
5. **integrates** the plant to t + dt with the file's integrator (the single run's
   :mod:`dtnmpc_cli.simulate`, the batch's :mod:`dtnmpc_cli.batch`).

The single run (:func:`dtnmpc_cli.simulate.simulate`) applies them to floats, the
batch (:func:`dtnmpc_cli.batch.simulate_batch`) to lanes, arrays of shape (N,) with
one entry per scenario. A step that fails reports a :data:`Status`, the pair
``(status, message)`` with ``status`` one of :data:`FAILURE_STATUSES`.

Since the state is measured in full, the single run measures all samples at once
after its loop (one numpy call instead of one per sample); the batch measures at
every sample, because a lane failing there keeps its last output.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from . import choices
from .controllers import has_virtual_input
from .controllers.law import CompiledLaw
from .settings import PlantSettings
from .spec import DisturbanceSpec, SimulationSpec
from .symbolic import SymbolicPlant

__all__ = ["Status", "STATUS_OK", "FAILURE_STATUSES", "INTEGRATORS", "MODEL_EVALUATION_ERRORS",
           "is_model_domain_error", "LawStep", "StateFeedback", "Hold", "measure", "lanes",
           "disturbance_function", "disturbance_on_lanes", "state_bounds", "run_length", "RestWatch", "rest_message"]

#: A step's verdict: (status, message); status "ok" or one of FAILURE_STATUSES.
Status = tuple[str, str]

#: The status of a run that ended at t_final without a failure.
STATUS_OK = "ok"
#: Short failure words a run may end with.
FAILURE_STATUSES = ("singular", "diverged", "newton_failed", "integrator_failed", "domain_error",
                    "out_of_bounds")

#: The plant integrators a run may use.
INTEGRATORS = choices.INTEGRATORS

#: The exception classes by which a compiled model expression (math mode) may say it cannot be
#: evaluated at a point; :func:`is_model_domain_error` tells which of them are the model's.
MODEL_EVALUATION_ERRORS = (ZeroDivisionError, ValueError, OverflowError, TypeError)


def is_model_domain_error(exc: BaseException) -> bool:
    """Whether an exception raised while evaluating the model is a math domain error of the model.

    The model's: a division by zero, an overflow (``math.exp(1000)``), a math domain error
    (``log`` or ``sqrt`` of a negative number, ``floor`` of NaN), a singular matrix
    (:class:`numpy.linalg.LinAlgError`), and a value that is not real (in math mode a
    fractional power of a negative number is complex, and the next math function, comparison
    or ``float()`` raises a TypeError naming ``complex``). Anything else, such as a TypeError
    adding a tuple to a float, is a bug of the code: the caller re-raises it instead of
    reporting a ``domain_error``.

    A ValueError is the model's when a math function raised it from the compiled model code
    (the innermost frame of its traceback is generated code, a file name in angle brackets such
    as ``<lambdifygenerated-3>``), whatever its wording: Python 3.14 words ``math.sqrt(-1)`` as
    "expected a nonnegative input", not "math domain error". The wordings of Python 3.11-3.13
    are recognised too, for a math function called from one of our own helpers.

    Parameters
    ----------
    exc : BaseException
        Caught as one of :data:`MODEL_EVALUATION_ERRORS`.

    Returns
    -------
    bool
    """
    if isinstance(exc, (ZeroDivisionError, OverflowError, np.linalg.LinAlgError)):
        return True
    text = str(exc)
    if isinstance(exc, TypeError):
        return "complex" in text
    if isinstance(exc, ValueError):
        return _raised_in_generated_code(exc) or "math domain error" in text or "NaN" in text
    return False


def _raised_in_generated_code(exc: BaseException) -> bool:
    """Whether the innermost Python frame of ``exc``'s traceback is code compiled from the model
    (lambdify's ``<lambdifygenerated-N>``, an assembly's ``<DtnmpcAssembly m=2>``): a C math function
    called there adds no frame of its own."""
    tb = exc.__traceback__
    if tb is None:
        return False
    while tb.tb_next is not None:
        tb = tb.tb_next
    name = tb.tb_frame.f_code.co_filename
    return name.startswith("<") and name.endswith(">")


def run_length(sim: SimulationSpec, t_final: float | None, dt: float | None) -> tuple[float, float, int]:
    """(dt, t_final, number of sample intervals K >= 1): the arguments, else the ``[simulation]``
    settings' ``sim``."""
    dt = float(sim.dt if dt is None else dt)
    t_final = float(sim.t_final if t_final is None else t_final)
    return dt, t_final, max(1, int(round(t_final / dt)))


def lanes(value, N: int) -> np.ndarray:
    """Broadcast a compiled function's output (a number or an array) to shape (N,)."""
    arr = np.asarray(value, dtype=float)
    if arr.shape == (N,):
        return arr
    return np.broadcast_to(arr, (N,)).copy()


def measure(output, x, p, size: int) -> np.ndarray:
    """y = h(x) for ``size`` states at once (numpy), NaN where h is undefined.

    Parameters
    ----------
    output : callable
        The compiled output for ``numpy``: ``PlantKernels.output`` or
        :func:`~dtnmpc_cli.kernels.plant_output`.
    x : sequence of n arrays of shape (size,)
        The states, one array per state (the samples of a run, or the lanes of a batch).
    p : sequence of m floats or arrays of shape (size,)
    size : int

    Returns
    -------
    numpy.ndarray, shape (size, m)
        One column per output, for every m (call it under ``numpy.errstate(all="ignore")``:
        h may be undefined at some states).
    """
    return np.array([lanes(v, size) for v in output(*x, *p)]).T  # np.array: cheaper than np.stack per call


class StateFeedback:
    """The estimate step of full state feedback: the law sees the measured state, x_hat = x.

    A state estimator would take this place, ``estimate(y, x_hat_prev, u_prev) -> x_hat``;
    ``identity`` tells a loop it may skip the call.
    """

    identity = True

    def __call__(self, y, x):
        return x


class LawStep:
    """The law at the samples of one run: the one place that calls the controller.

    Parameters
    ----------
    law : CompiledLaw
    module : {"math", "numpy"}
        Floats (single run) or lanes (batch).
    times : numpy.ndarray, shape (K + 1,)
        The sample times.

    Attributes
    ----------
    fn : callable
        The compiled law, ``fn(t, *x_hat, *x_hat_prev, u_d) -> [u, v, dec]``.
    u_d : numpy.ndarray, shape (K + 1,), or (K + 1, m) for m > 1
        The steady-state input at each sample (as :meth:`CompiledLaw.steady_state_inputs`).
    u_d_columns : list of m lists of K + 1 floats
        u_d of each input at the samples (the law's last m arguments at sample k are
        ``u_d_columns[j][k]``).
    """

    def __init__(self, law: CompiledLaw, module: str, times: np.ndarray):
        self.law = law
        self.name = law.name
        self.relative_degree = law.relative_degree
        self.has_virtual_input = has_virtual_input(law.name)
        self.times = times
        self.m = law.layout.m
        self.fn = law.function(module)
        self.u_d = law.steady_state_inputs(times)
        self.u_d_columns = np.reshape(self.u_d, (len(times), self.m)).T.tolist()

    def __call__(self, k: int, t: float, x, xprev) -> list:
        """[u_1..u_m, v_1..v_m, dec] at sample k: floats, or lanes as the compiled function returns them.

        ``dec`` is the decoupling term L_g L_f^(rho-1) h (m = 1) or det A(x) (m > 1).
        """
        return self.fn(t, *x, *xprev, *[column[k] for column in self.u_d_columns])

    def on_lanes(self, k: int, t: float, x, xprev, N: int) -> tuple[list, list, np.ndarray]:
        """u, v as lists of m lanes of shape (N,) and dec of shape (N,) at sample k, for every m."""
        out = [lanes(q, N) for q in self.fn(t, *x, *xprev, *[column[k] for column in self.u_d_columns])]
        return out[:self.m], out[self.m:2 * self.m], out[2 * self.m]

    def decoupling_alone(self, t: float, x, xprev) -> float | None:
        """The decoupling term when the law itself raised (a division by it); None if it raises too."""
        try:
            return float(self.fn(t, *x, *xprev, *([0.0] * self.m))[2 * self.m])
        except MODEL_EVALUATION_ERRORS as exc:
            if not is_model_domain_error(exc):
                raise
            return None

    def equilibrium_inputs(self) -> np.ndarray:
        """u_ss at every sample time (nominal model), NaN where no equilibrium was found."""
        return self.law.equilibrium_inputs(self.times)

    @property
    def warnings(self) -> list:
        """The law's design warnings and what its quasi-static u_d had to hold at these samples."""
        return [*self.law.warnings, *self.law.steady_state_warnings(self.times)]


class Hold:
    """Between two samples: the input saturated, held constant, and the disturbances added.

    Parameters
    ----------
    plant : SymbolicPlant
    settings : PlantSettings
        The input limits.
    amplitudes : sequence of float or of arrays of shape (N,), optional
        The file's disturbances' amplitudes (default: as in the file; arrays for lanes).
    simulation : SimulationSpec, optional
        The simulation settings whose disturbances act (default: ``settings.simulation``).

    Attributes
    ----------
    u_lo, u_hi : numpy.ndarray, shape (m,)
        The input limits (infinite where the file sets none), for every m.
    limits : (float or None, float or None), or (tuple, tuple) of length m for m > 1
    disturbance : callable or None
        ``d(t) -> (du, [dx_1..dx_n])`` (:func:`disturbance_function`).
    disturbance_lanes : callable or None
        The same at lanes of their own times, ``d(t, lanes) -> (du, dx)``
        (:func:`disturbance_on_lanes`: the batch's adaptive integrator).
    """

    def __init__(self, plant: SymbolicPlant, settings: PlantSettings, amplitudes=None,
                 simulation: SimulationSpec | None = None):
        self.n = plant.n
        self.m = plant.m
        lower, upper = settings.u_lower, settings.u_upper
        self.u_lo = np.array([-math.inf if v is None else v for v in lower], dtype=float)
        self.u_hi = np.array([math.inf if v is None else v for v in upper], dtype=float)
        self._limits = list(zip(self.u_lo.tolist(), self.u_hi.tolist()))
        self.limits = (lower[0], upper[0]) if plant.m == 1 else (lower, upper)
        sim = settings.simulation if simulation is None else simulation
        self.disturbance = disturbance_function(sim.disturbances, plant.state_names, amplitudes,
                                                plant.input_names)
        self.disturbance_lanes = disturbance_on_lanes(sim.disturbances, plant.state_names, amplitudes,
                                                      plant.input_names)

    def saturate(self, u: Sequence[float]) -> list[float]:
        """The m inputs, each clipped to its own [u_lo, u_hi] (NaN stays NaN): floats.

        The single run's loop does this inline (:func:`dtnmpc_cli.simulate.simulate`).
        """
        out = []
        for q, lo, hi in zip(u, self.u_lo.tolist(), self.u_hi.tolist()):
            out.append(lo if q < lo else hi if q > hi else q)
        return out

    def saturate_lanes(self, u) -> list:
        """:meth:`saturate` lane by lane: u a sequence of m lanes of shape (N,) (or an array of
        shape (m, N)), each input to its own limits; a list of m lanes."""
        return [np.clip(q, lo, hi) for q, (lo, hi) in zip(u, self._limits)]

    def disturbed(self, t: float, zero_dx=None):
        """(du, dx): the disturbances acting over the interval ending at ``t``.

        ``zero_dx`` is returned as dx when there are none (None, or n zeros or lanes); du is
        as :func:`disturbance_function` gives it (0.0 when there are none).
        """
        if self.disturbance is None:
            return 0.0, zero_dx
        return self.disturbance(t)

    def disturbed_lanes(self, t: float, zero_dx=None):
        """:meth:`disturbed` for inputs on lanes: du as a list of m (a number or a lane of shape
        (N,) each), to add to the m input lanes, for every m."""
        if self.disturbance is None:
            return [0.0] * self.m, zero_dx
        du, dx = self.disturbance(t)
        return list(np.reshape(du, (self.m, -1))), dx


def disturbance_function(disturbances: Sequence[DisturbanceSpec], state_names: Sequence[str],
                         amplitudes: Sequence[float] | None = None, input_names: Sequence[str] = ("input",)):
    """Build d(t) -> (input disturbance, state disturbances).

    Parameters
    ----------
    disturbances : sequence of DisturbanceSpec
    state_names : sequence of str
    amplitudes : sequence of float or of numpy.ndarray of shape (N,), optional
        Replace each disturbance's amplitude (per-scenario studies; arrays give
        one value per scenario, and d(t) then returns arrays).
    input_names : sequence of str, optional
        For m > 1 inputs, their names: a disturbance targets an input by name and
        du is then an array of shape (m,). One input is targeted as ``"input"``.

    Returns
    -------
    callable or None
        ``d(t) -> (du, [dx_1..dx_n])``; None when there are no disturbances.
    """
    if not disturbances:
        return None
    index = {name: i for i, name in enumerate(state_names)}
    n = len(state_names)
    if len(input_names) > 1:
        return _input_vector_disturbance(disturbances, index, n, list(input_names), amplitudes)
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


def _input_vector_disturbance(disturbances, index: dict, n: int, input_names: list, amplitudes):
    """d(t) for m > 1 inputs: du of shape (m,), each disturbance on the input it names.

    With amplitudes given as lanes of shape (N,), du is of shape (m, N) while a disturbance
    acts (and (m,) when none does).
    """
    m = len(input_names)
    inputs = {name: j for j, name in enumerate(input_names)}
    amps = [float(d.amplitude) for d in disturbances] if amplitudes is None else list(amplitudes)
    items = [(d.target, d.shape, a, float(d.start), math.inf if d.stop is None else float(d.stop),
              float(d.frequency_hz or 0.0)) for d, a in zip(disturbances, amps)]

    def d(t: float):
        du = [0.0] * m
        dx = [0.0] * n
        for target, shape, amp, start, stop, freq in items:
            if not (start <= t < stop):
                continue
            val = amp * math.sin(2 * math.pi * freq * (t - start)) if shape == "sine" else amp
            if target in inputs:
                du[inputs[target]] = du[inputs[target]] + val
            else:
                dx[index[target]] += val
        return np.array(np.broadcast_arrays(*du), dtype=float), dx

    return d


def disturbance_on_lanes(disturbances: Sequence[DisturbanceSpec], state_names: Sequence[str],
                         amplitudes: Sequence | None = None, input_names: Sequence[str] = ("input",)):
    """:func:`disturbance_function` for lanes that each have their own time.

    The batch's adaptive integrator evaluates the plant of each lane at its own times
    inside a sample interval; this is d(t) of each lane, with the single run's arithmetic
    (the disturbances added in the file's order, from 0.0, the sine as
    ``amp * sin(2 pi f (t - start))``).

    Parameters
    ----------
    disturbances, state_names, input_names
        As for :func:`disturbance_function`.
    amplitudes : sequence of float or of numpy.ndarray of shape (N,), optional

    Returns
    -------
    callable or None
        ``d(t, lanes) -> (du, dx)``: ``t`` of shape (l,) the times of the lanes ``lanes`` (int
        array into the N amplitudes); du a list of m arrays of shape (l,), one per input, dx a list
        of n; None when there are no disturbances.
    """
    if not disturbances:
        return None
    index = {name: i for i, name in enumerate(state_names)}
    n, m = len(state_names), max(1, len(input_names))
    inputs = {name: j for j, name in enumerate(input_names)} if m > 1 else {"input": 0}
    amps = [float(d.amplitude) for d in disturbances] if amplitudes is None else list(amplitudes)
    items = [(d.target, d.shape, a, float(d.start), math.inf if d.stop is None else float(d.stop),
              float(d.frequency_hz or 0.0)) for d, a in zip(disturbances, amps)]

    def d(t: np.ndarray, which: np.ndarray):
        t = np.asarray(t, dtype=float)
        du = [np.zeros(t.shape) for _ in range(m)]
        dx = [np.zeros(t.shape) for _ in range(n)]
        for target, shape, amp, start, stop, freq in items:
            on = (start <= t) & (t < stop)
            if not on.any():
                continue
            a = np.asarray(amp, dtype=float)
            a = a[which] if a.ndim else a
            val = a * np.sin(2 * math.pi * freq * (t - start)) if shape == "sine" else np.broadcast_to(a, t.shape)
            if target in inputs:
                j = inputs[target]
                du[j] = np.where(on, du[j] + val, du[j])
            else:
                i = index[target]
                dx[i] = np.where(on, dx[i] + val, dx[i])
        return du, dx

    return d


def state_bounds(plant: SymbolicPlant, sim: SimulationSpec) -> list[tuple[int, float, float]]:
    """``simulation.limits`` of the settings ``sim`` as (state index, low, high), in state order."""
    limits = sim.limits
    return [(i, float(limits[name][0]), float(limits[name][1]))
            for i, name in enumerate(plant.state_names) if name in limits]



class RestWatch:
    """Whether a run's state has come to rest at its end, sample by sample (floats or lanes).

    A loop can bring its output to the reference while a state it does not see keeps
    moving (unstable zero dynamics: x2' = x2 + x1 with h = x1 grows like e^t below the
    divergence limit; an internal oscillation that grows). Such a run is not settled,
    whatever its output did. The last 40 % of the run is split into two windows of 20 %;
    a state is still moving when its range (max - min) over the later window exceeds
    ``growth`` times its range over the earlier one and is at least 10 % of its range
    over the whole run and 1e-6 of its magnitude (not a ripple: a residual wiggle inside
    the settling band can grow with the phase). This sees growth, monotone or oscillating;
    a decaying or converging state, a constant drift and a steady oscillation faster than
    the windows do not pass.
    A window cannot tell a state in transit to another rest point from one that diverges:
    both are reported as not at rest, which is true of both.

    Parameters
    ----------
    steps : int
        Sample intervals K of the run; runs of fewer than 10 are not judged.
    """

    #: Share of the run each of the two watched windows covers, at its end.
    WINDOW = 0.2
    #: Growth of the range that counts: for a loop linearised stable (or not decided) at the
    #: reference a clear one (a stable loop's slow swing changes its windowed range by up to
    #: about 1.4 with the phase), for a loop check finds unstable there any growth.
    GROWTH = 1.5
    GROWTH_UNSTABLE = 1.05

    def __init__(self, steps: int):
        self.steps = int(steps)
        w = max(2, int(round(self.WINDOW * self.steps)))
        self.width = w
        self.first = self.steps - 2 * w + 1 if self.steps >= 10 else None  # the earlier window's first sample
        # (3, n[, N]): the whole run, the earlier window, the later window
        self.lo: np.ndarray | None = None
        self.hi: np.ndarray | None = None

    def observe(self, k: int, x) -> None:
        """Take the state at sample k: a sequence of n floats, or of n arrays of shape (N,)."""
        if self.first is None:
            return
        xa = np.asarray([np.asarray(v, dtype=float) for v in x])
        if self.lo is None or self.hi is None:
            self.lo = np.stack([xa, np.full_like(xa, np.inf), np.full_like(xa, np.inf)])
            self.hi = np.stack([xa, np.full_like(xa, -np.inf), np.full_like(xa, -np.inf)])
        rows = [0] if k < self.first else [0, 1] if k < self.first + self.width else [0, 2]
        for j in rows:
            self.lo[j] = np.fmin(self.lo[j], xa)
            self.hi[j] = np.fmax(self.hi[j], xa)

    def observe_history(self, xs: np.ndarray) -> None:
        """Take a whole run at once: ``xs`` of shape (K + 1, n), K = ``steps``."""
        xs = np.asarray(xs, dtype=float)
        if self.first is None or xs.shape[0] != self.steps + 1:
            return
        a, b = self.first, self.first + self.width
        with np.errstate(invalid="ignore"):
            self.lo = np.stack([np.nanmin(xs, axis=0), np.nanmin(xs[a:b], axis=0), np.nanmin(xs[b:], axis=0)])
            self.hi = np.stack([np.nanmax(xs, axis=0), np.nanmax(xs[a:b], axis=0), np.nanmax(xs[b:], axis=0)])

    def ranges(self) -> np.ndarray:
        """(3, n[, N]): each state's range over the whole run, the earlier and the later window."""
        if self.lo is None or self.hi is None:
            raise ValueError("no state observed yet")
        return self.hi - self.lo

    def moving(self, growth: float = GROWTH) -> np.ndarray:
        """Per state (and lane), whether it is still moving at the end: bool, (n,) or (n, N)."""
        if self.lo is None or self.hi is None:
            return np.zeros((), dtype=bool)
        whole, early, late = self.ranges()
        with np.errstate(invalid="ignore"):
            floor = 1e-6 * np.maximum(1.0, np.fmax(np.abs(self.lo[0]), np.abs(self.hi[0])))
            return (late > growth * early) & (late >= 0.1 * whole) & (late > floor)

    def seconds(self, dt: float) -> float:
        """The length of one watched window, s."""
        return self.width * dt


def rest_message(watch: RestWatch, state_names: Sequence[str], which: np.ndarray, dt: float,
                 unstable: bool) -> str:
    """Why a single run is not settled although its output may be: the states ``which`` (bool, (n,))."""
    _, early, late = watch.ranges()
    names = [state_names[int(j)] for j in np.flatnonzero(which)]
    i = int(np.flatnonzero(which)[0])
    why = ("the loop is unstable at the reference equilibrium (dtnmpc check) and the state is leaving it: "
           "it diverges while the output may look settled, or it goes to another rest point with the same "
           "output; run longer to tell" if unstable else
           "run longer to see whether it comes to rest, e.g. at another equilibrium with the same output")
    subject = f"the state {names[0]} is" if len(names) == 1 else f"the states {', '.join(names)} are"
    return (f"not settled: {subject} still moving at the end of the run "
            f"({state_names[i]} ranged over {late[i]:.3g} in the last {watch.seconds(dt):.4g} s against "
            f"{early[i]:.3g} in the {watch.seconds(dt):.4g} s before); {why}")
