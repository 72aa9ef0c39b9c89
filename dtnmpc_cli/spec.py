"""Pydantic models of a plant file.

The models check the *shape* of a plant file: key names (``extra="forbid"``,
so a typo is an error that names it), types, ranges and cross-field rules.
Expressions stay text here; :mod:`dtnmpc_cli.symbolic` parses them, because
what a name means depends on the declarations around it.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Annotated

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictFloat,
    StrictInt,
    StrictStr,
    field_validator,
    model_validator,
)

from .choices import DisturbanceShape, Integrator, LieMode, Weighting
from .errors import SpecError
from .expressions import MAX_MAGNITUDE, check_identifier

__all__ = [
    "ExprValue", "ModelSpec", "SimulationSpec", "DisturbanceSpec", "DtnmpcTuning",
    "FlcTuning", "ControllersSpec", "MonteCarloSpec", "PlantSpec", "check_cross_fields", "UpperBound"]

#: A number, or an expression as a string.
ExprValue = StrictInt | StrictFloat | StrictStr


def _number(v: object) -> object:
    """An integer becomes a float; one beyond :data:`MAX_MAGNITUDE` is refused (not an OverflowError).

    TOML integers have no size limit, and ``float(10**400)`` raises; a bool is left for the
    strict float check to refuse.
    """
    if isinstance(v, int) and not isinstance(v, bool):
        if abs(v) > MAX_MAGNITUDE:
            raise ValueError(f"the number exceeds {MAX_MAGNITUDE:g} in magnitude")
        return float(v)
    return v


#: Every real-valued key of a plant file: a float or an integer of at most 1e300 in magnitude,
#: held as a float.
Number = Annotated[StrictFloat, BeforeValidator(_number)]

PositiveFinite = Annotated[Number, Field(gt=0)]
#: A :data:`Number` or a text (a pole written as "-1+2j"); one message for a huge integer.
NumberOrText = Annotated[StrictStr | StrictFloat, BeforeValidator(_number)]


def _integral_float(v: object) -> object:
    """``10.0`` stands for 10 where a count is expected; ``10.5`` stays a float (and is refused)."""
    if isinstance(v, float) and math.isfinite(v) and v.is_integer() and abs(v) <= 2 ** 53:
        return int(v)
    return v


#: An integer, also written as a float with an integer value (``kh = 10.0``).
Count = Annotated[StrictInt, BeforeValidator(_integral_float)]

#: A plant's name: it names output files, so letters, digits, '-', '_' and '.' only.
_PLANT_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


class _Strict(BaseModel):
    # allow_inf_nan=False: every float key refuses inf and nan, so no validator re-checks finiteness
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=False, allow_inf_nan=False)


class ModelSpec(_Strict):
    """The ``[model]`` table: x' = f(x) + g(x) u, y = h(x) (paper eq. 1).

    One input (``input = "u"``, ``g`` one entry per state, ``h`` one expression), or a
    square plant of m >= 2 inputs and m outputs (``inputs = [...]``, ``g`` n rows of m
    entries, ``h`` a list of m expressions, optional ``outputs`` names).
    """

    states: list[StrictStr] = Field(min_length=1, max_length=12,
                                    description="ordered state names, x_1 ... x_n")
    input: StrictStr | None = Field(None, description="the input name, u (one input)")
    inputs: list[StrictStr] | None = Field(
        None, min_length=2, max_length=12, description="the input names u_1 ... u_m (m >= 2 inputs)")
    f: list[ExprValue] = Field(description="drift vector field f(x), one entry per state")
    g: list[ExprValue | list[ExprValue]] = Field(
        description="input vector field g(x): one entry per state, or n rows of m entries (one per input)")
    h: ExprValue | list[ExprValue] = Field(description="the output y = h(x), or m outputs")
    output: StrictStr = Field("y", description="a name for the output, used in tables and plots "
                                                "(an identifier, like the state names)")
    outputs: list[StrictStr] | None = Field(
        None, max_length=12, description="names of the m outputs (default: each h entry that is a bare "
                                         "state name, else y1 ... ym)")
    units: dict[StrictStr, StrictStr] = Field(
        default_factory=dict, description="units of states, the input and the output (key 'y' or the output name)")

    @field_validator("states")
    @classmethod
    def _states(cls, v: list[str]) -> list[str]:
        for name in v:
            check_identifier(name)
        if len(set(v)) != len(v):
            dup = sorted({s for s in v if v.count(s) > 1})
            raise ValueError(f"state names must be unique; repeated: {', '.join(dup)}")
        return v

    @field_validator("input")
    @classmethod
    def _input(cls, v: str | None) -> str | None:
        return None if v is None else check_identifier(v)

    @field_validator("inputs", "outputs")
    @classmethod
    def _names(cls, v: list[str] | None) -> list[str] | None:
        if v is None:
            return v
        for name in v:
            check_identifier(name)
        if len(set(v)) != len(v):
            dup = sorted({s for s in v if v.count(s) > 1})
            raise ValueError(f"names must be unique; repeated: {', '.join(dup)}")
        return v

    @field_validator("output")
    @classmethod
    def _output(cls, v: str) -> str:
        return check_identifier(v)

    @field_validator("units")
    @classmethod
    def _units(cls, v: dict[str, str]) -> dict[str, str]:
        for key, unit in v.items():
            check_identifier(key)
            if len(unit) > 40 or not unit.isprintable():
                raise ValueError(f"the unit of {key!r} must be short printable text")
        return v

    @property
    def is_mimo(self) -> bool:
        """Whether the file declares several inputs (``inputs = [...]``)."""
        return self.inputs is not None

    @property
    def input_names(self) -> list[str]:
        """The input names: ``[input]`` or ``inputs``."""
        return list(self.inputs) if self.inputs is not None else ([self.input] if self.input else [])

    @property
    def output_names(self) -> list[str]:
        """The output names: ``[output]`` for one input; else ``outputs`` or the default names
        (each h entry that is a bare state name, else ``y<i>``)."""
        if not self.is_mimo:
            return [self.output]
        if self.outputs is not None:
            return list(self.outputs)
        hs = self.h if isinstance(self.h, list) else [self.h]
        return [h if isinstance(h, str) and h.strip() in self.states else f"y{i + 1}"
                for i, h in enumerate(hs)]


class DisturbanceSpec(_Strict):
    """One disturbance: added to the input, or to one state's derivative."""

    target: StrictStr = Field(description="'input' (one input), an input name (several) or a state name")
    shape: DisturbanceShape = "step"
    amplitude: Number
    start: Number = Field(0.0, ge=0)
    stop: Number | None = None
    frequency_hz: PositiveFinite | None = None

    @model_validator(mode="after")
    def _window(self) -> DisturbanceSpec:
        if self.stop is not None:
            if self.stop <= self.start:
                raise ValueError(f"stop ({self.stop}) must be later than start ({self.start})")
        if self.shape == "pulse" and self.stop is None:
            raise ValueError("a pulse needs a stop time")
        if self.shape == "sine" and self.frequency_hz is None:
            raise ValueError("a sine disturbance needs frequency_hz")
        if self.shape != "sine" and self.frequency_hz is not None:
            raise ValueError("frequency_hz applies to shape = 'sine' only")
        return self


class SimulationSpec(_Strict):
    """The ``[simulation]`` table."""

    dt: PositiveFinite = Field(description="sampling time of the controller and the integrator, s")
    t_final: PositiveFinite = Field(description="simulated time, s")
    x0: list[ExprValue] = Field(description="initial state, numbers or constant expressions")
    reference: ExprValue | list[ExprValue] = Field(
        0.0, description="the reference w(t): a number or an expression of t; one per output for several")
    integrator: Integrator = "backward-euler"
    u_min: ExprValue | list[ExprValue] | None = Field(
        None, description="lower input limit (saturation): a number, or one per input")
    u_max: ExprValue | list[ExprValue] | None = Field(
        None, description="upper input limit (saturation): a number, or one per input")
    disturbances: list[DisturbanceSpec] = Field(default_factory=list, max_length=20)
    plant_parameters: dict[StrictStr, ExprValue] = Field(
        default_factory=dict, description="parameters of the simulated plant that differ from the model's")
    divergence_limit: PositiveFinite = Field(1e6, description="|x| beyond which a run is 'diverged'")
    max_steps: Count = Field(2_000_000, gt=0, le=20_000_000,
                                 description="refuse runs of more steps than this")
    limits: dict[StrictStr, list[Number]] = Field(
        default_factory=dict, description="state name -> [low, high]; leaving the bounds ends a run "
                                          "'out_of_bounds'")

    @model_validator(mode="after")
    def _times(self) -> SimulationSpec:
        if self.t_final <= self.dt:
            raise ValueError(f"t_final ({self.t_final}) must be larger than dt ({self.dt})")
        steps = self.t_final / self.dt
        if steps > self.max_steps:
            raise ValueError(f"t_final/dt = {steps:.3g} steps exceeds max_steps = {self.max_steps}; "
                             "raise dt or max_steps")
        return self


#: A prediction time tau, s.
_TyValue = Annotated[Number, Field(gt=0, le=1e3)]
#: An input weighting R_bar.
_RbarValue = Annotated[Number, Field(gt=0, le=1e12)]


@dataclass(frozen=True)
class UpperBound:
    """The largest value a key allows, readable from the field's metadata (``meta.le``) when the
    key is a number or a list of them (the bound itself is checked on each number)."""

    le: float


class DtnmpcTuning(_Strict):
    """``[controllers.dtnmpc]``: the tuning of law (20).

    ``Ty`` may be one number per output and ``Rbar`` one per input for a plant of several
    inputs (a number applies to every channel).
    """

    Ty: Annotated[_TyValue | list[_TyValue], UpperBound(1e3)] = Field(
        description="prediction time tau of T_y = [1, tau, tau^2/2!, ...] (eq. 9), s; or one per output")
    lambda_: Number = Field(alias="lambda", ge=0, le=1e12,
                                                   description="weight of the input (eq. 12)")
    kh: Count = Field(gt=0, le=100000, description="prediction horizon k_h (eq. 12)")
    Rbar: Annotated[_RbarValue | list[_RbarValue], UpperBound(1e12)] = Field(
        description="input weighting R_bar; R = k_h R_bar (eq. 16); or one per input (R = k_h diag(Rbar))")
    lie: LieMode = Field(
        "discrete", description="'discrete': the paper's backward-difference Lie derivatives; 'exact'")
    offset_free: bool = Field(True, description="use the steady-state input u_d (paper sec. 3.2)")
    weighting: Weighting = Field(
        "paper", description="T_hat: 'paper' (k_h dt T_y T_y^T), 'integral' (Chen et al. 2003: Gram "
                             "matrix of T(s) over [0, k_h dt]) or 'derivative' (adds derivative_weights)")
    derivative_weights: list[Number] | None = Field(
        None, max_length=12, description="q_1 .. q_rho of weighting = 'derivative' (each >= 0)")

    @model_validator(mode="after")
    def _weights(self) -> DtnmpcTuning:
        for k in ("Ty", "Rbar"):
            v = getattr(self, k)
            if isinstance(v, list) and not 1 <= len(v) <= 12:
                raise ValueError(f"{k} must have between 1 and 12 entries")
        if self.weighting == "derivative" and self.derivative_weights is None:
            raise ValueError("weighting = 'derivative' needs derivative_weights = [q_1, ..., q_rho]")
        if self.weighting != "derivative" and self.derivative_weights is not None:
            raise ValueError("derivative_weights applies to weighting = 'derivative' only")
        for q in self.derivative_weights or ():
            if q < 0:
                raise ValueError(f"derivative weights must be >= 0, got {q}")
        return self


class FlcTuning(_Strict):
    """``[controllers.flc]``: law (5) with exactly one design of the gains."""

    gains: list[ExprValue | list[ExprValue]] | None = Field(
        None, description="k_0 ... k_(rho-1); one list per output for several outputs")
    poles: list[NumberOrText | list[NumberOrText]] | None = Field(
        None, description="closed-loop poles of the linearised error dynamics; one list per output")
    bessel_settling_time: PositiveFinite | list[PositiveFinite] | None = Field(
        None, description="settling time of Bessel poles, s; or one per output")

    @model_validator(mode="after")
    def _exactly_one(self) -> FlcTuning:
        given = [k for k in ("gains", "poles", "bessel_settling_time") if getattr(self, k) is not None]
        if len(given) != 1:
            which = ", ".join(given) if given else "none"
            raise ValueError("give exactly one of gains, poles, bessel_settling_time "
                             f"(given: {which})")
        for key in ("gains", "poles"):
            v = getattr(self, key)
            if v is not None and not (1 <= len(v) <= 12):
                raise ValueError(f"{key} must have between 1 and 12 entries")
            for row in (v or ()):
                if isinstance(row, list) and not (1 <= len(row) <= 12):
                    raise ValueError(f"each row of {key} must have between 1 and 12 entries")
        return self


class ControllersSpec(_Strict):
    """The ``[controllers]`` table: one optional table per registered controller
    (:data:`dtnmpc_cli.controllers.CONTROLLERS`, in its order), at least one given."""

    dtnmpc: DtnmpcTuning | None = None
    flc: FlcTuning | None = None

    @model_validator(mode="after")
    def _some(self) -> ControllersSpec:
        names = list(type(self).model_fields)
        if all(getattr(self, name) is None for name in names):
            raise ValueError("give at least one of " + " and ".join(f"[controllers.{n}]" for n in names))
        return self


class MonteCarloSpec(_Strict):
    """The optional ``[montecarlo]`` table."""

    samples: Count | None = Field(None, ge=1, le=10_000_000)
    seed: Count | None = Field(None, ge=0)
    vary: dict[StrictStr, StrictStr] = Field(default_factory=dict)


class PlantSpec(_Strict):
    """A whole plant file."""

    name: StrictStr = Field(min_length=1, max_length=64)
    description: StrictStr = Field("", max_length=4000)
    parameters: dict[StrictStr, ExprValue] = Field(default_factory=dict)
    model: ModelSpec
    simulation: SimulationSpec
    controllers: ControllersSpec
    # mypy, without pydantic's plugin, does not see that every field of MonteCarloSpec has a default
    montecarlo: MonteCarloSpec = Field(default_factory=MonteCarloSpec)  # type: ignore[arg-type]

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not _PLANT_NAME.fullmatch(v):  # fullmatch: a trailing newline is not allowed
            raise ValueError("the name may use letters, digits, '-', '_' and '.', "
                             "starting with a letter or digit (it names output files)")
        return v

    @field_validator("parameters")
    @classmethod
    def _parameters(cls, v: dict[str, object]) -> dict[str, object]:
        if len(v) > 200:
            raise ValueError("at most 200 parameters")
        for name in v:
            check_identifier(name)
        return v



def check_cross_fields(spec: PlantSpec) -> None:
    """Rules that span several tables, each reported at its own key path.

    Raises
    ------
    SpecError
        With ``key`` set to the offending key path.
    """
    m = spec.model
    n = len(m.states)
    _check_input_form(m)
    if len(m.f) != n:
        raise SpecError(f"f has {len(m.f)} entries but there are {n} states; give one per state",
                        key="model.f")
    if len(m.g) != n:
        first_row = m.g[0] if m.g else None
        rows = isinstance(first_row, list) and all(isinstance(r, list) for r in m.g)
        hint = (f"; with several inputs g is {n} rows (one per state) of one entry per input"
                + (f" (this g has {len(m.g)} rows of {len(first_row)}: transposed?)"
                   if isinstance(first_row, list) and len(first_row) == n else "")) if rows else ""
        raise SpecError(f"g has {len(m.g)} entries but there are {n} states; give one per state{hint}",
                        key="model.g")
    _check_square(m)
    inputs = m.input_names
    declared = list(spec.parameters) + m.states + inputs
    clash = sorted({name for name in declared if declared.count(name) > 1})
    if clash:
        raise SpecError(f"names declared twice (as parameter, state or input): {', '.join(clash)}",
                        key="model.states" if set(clash) & set(m.states) else
                        ("model.inputs" if m.is_mimo else "model.input"))
    # beyond the model's shape the rules are independent: every broken one is reported
    problems: list[SpecError] = []

    def attempt(check, *args) -> None:
        try:
            check(*args)
        except SpecError as exc:
            problems.append(exc)

    if m.is_mimo:
        _check_mimo_channels(spec, attempt)
    else:
        attempt(_check_siso_scalars, spec)
    attempt(_check_rest, spec, inputs)
    if problems:
        first, others = problems[0], problems[1:]
        message = first.message
        if others:
            listed = "; ".join(f"{e.key or '(top level)'}: {e.message}" for e in others)
            message += f" (and {len(others)} more problem{'s' if len(others) > 1 else ''}: {listed})"
        raise SpecError(message, key=first.key)


def _check_rest(spec: PlantSpec, inputs) -> None:
    """Units, x0, plant parameters, limits, disturbances and the Monte Carlo table."""
    m = spec.model
    n = len(m.states)
    known = set(m.states) | set(inputs) | {"y"} | set(m.output_names)
    unknown = sorted(set(m.units) - known)
    if unknown:
        if m.is_mimo:
            raise SpecError(f"units given for unknown names: {', '.join(unknown)} "
                            "(use state, input or output names)", key="model.units")
        raise SpecError(f"units given for unknown names: {', '.join(unknown)} "
                        f"(use state names, {m.input!r}, 'y' or the output name)", key="model.units")
    sim = spec.simulation
    if len(sim.x0) != n:
        raise SpecError(f"x0 has {len(sim.x0)} entries but there are {n} states; give one per state",
                        key="simulation.x0")
    for name in sim.plant_parameters:
        if name not in spec.parameters:
            raise SpecError(f"{name!r} is not a declared parameter (declared: "
                            f"{', '.join(spec.parameters) or 'none'})",
                            key=f"simulation.plant_parameters.{name}")
    for name, bounds in sim.limits.items():
        key = f"simulation.limits.{name}"
        if name not in m.states:
            raise SpecError(f"{name!r} is not a state (states: {', '.join(m.states)})", key=key)
        if len(bounds) != 2:
            raise SpecError(f"give [low, high], not {len(bounds)} number(s)", key=key)
        low, high = (float(b) for b in bounds)
        if not low < high:
            raise SpecError(f"low ({low:g}) must be below high ({high:g})", key=key)
    targets = [*inputs, *m.states] if m.is_mimo else ["input", *m.states]
    for i, d in enumerate(sim.disturbances):
        if d.target not in targets:
            if m.is_mimo:
                raise SpecError(f"target {d.target!r} is neither an input ({', '.join(inputs)}) nor a state "
                                f"({', '.join(m.states)})", key=f"simulation.disturbances[{i}].target")
            raise SpecError(f"target {d.target!r} is neither 'input' nor a state ({', '.join(m.states)})",
                            key=f"simulation.disturbances[{i}].target")
    for name in spec.montecarlo.vary:
        if name not in spec.parameters:
            raise SpecError(f"{name!r} is not a declared parameter", key=f"montecarlo.vary.{name}")


def _check_input_form(m: ModelSpec) -> None:
    """Exactly one of ``input`` (one input) and ``inputs`` (several)."""
    if m.input is not None and m.inputs is not None:
        raise SpecError("give either input = \"u\" (one input) or inputs = [...] (several), not both",
                        key="model.inputs")
    if m.input is None and m.inputs is None:
        raise SpecError("this key is required (or inputs = [...] for a plant of several inputs)",
                        key="model.input")
    if m.outputs is not None and not m.is_mimo:
        raise SpecError("outputs names the outputs of a plant of several inputs (inputs = [...]); "
                        "with one input, name the output with output = \"...\"", key="model.outputs")


def _check_square(m: ModelSpec) -> None:
    """g has m columns and h has m entries: only square plants (as many outputs as inputs)."""
    inputs = m.input_names
    count = len(inputs)
    h_count = len(m.h) if isinstance(m.h, list) else 1
    if h_count != count:
        raise SpecError(f"the plant has {h_count} output(s) in h but {count} input(s): only square plants "
                        "(as many outputs as inputs) are supported; give one h entry per input",
                        key="model.h")
    if not m.is_mimo:
        if isinstance(m.h, list):
            raise SpecError("with one input h is one expression, not a list", key="model.h")
        for i, row in enumerate(m.g):
            if isinstance(row, list):
                raise SpecError("with one input each g entry is one expression; for several inputs write "
                                "inputs = [...] and one row of g per state, one entry per input",
                                key=f"model.g[{i}]")
        return
    for i, row in enumerate(m.g):
        if not isinstance(row, list):
            raise SpecError(f"with {count} inputs each row of g (one per state) is a list of {count} entries, "
                            f"one per input ({', '.join(inputs)})", key=f"model.g[{i}]")
        if len(row) != count:
            raise SpecError(f"row {i} of g has {len(row)} entries but there are {count} inputs; "
                            "give one per input", key=f"model.g[{i}]")
    if m.outputs is not None and len(m.outputs) != count:
        raise SpecError(f"outputs has {len(m.outputs)} names but there are {count} outputs in h",
                        key="model.outputs")
    names = m.output_names
    dup = sorted({o for o in names if names.count(o) > 1})
    if dup:
        raise SpecError(f"output names must be unique; repeated: {', '.join(dup)} (name them with "
                        "outputs = [...])", key="model.outputs")


_PER_CHANNEL = ("simulation.reference", "simulation.u_min", "simulation.u_max")


def _check_siso_scalars(spec: PlantSpec) -> None:
    """A plant of one input takes numbers where a plant of several takes one value per channel."""
    sim = spec.simulation
    why = ("a list gives one value per channel of a plant of several inputs (inputs = [...]); "
           "this plant has one input: give one value")
    for key in _PER_CHANNEL:
        if isinstance(getattr(sim, key.split(".")[1]), list):
            raise SpecError(why, key=key)
    d = spec.controllers.dtnmpc
    if d is not None:
        for key in ("Ty", "Rbar"):
            if isinstance(getattr(d, key), list):
                raise SpecError(why, key=f"controllers.dtnmpc.{key}")
    flc = spec.controllers.flc
    if flc is not None:
        if isinstance(flc.bessel_settling_time, list):
            raise SpecError(why, key="controllers.flc.bessel_settling_time")
        for key in ("gains", "poles"):
            for i, row in enumerate(getattr(flc, key) or ()):
                if isinstance(row, list):
                    raise SpecError("one list per output is for a plant of several inputs; this plant has "
                                    f"one input: give {key} as one list of numbers",
                                    key=f"controllers.flc.{key}[{i}]")


def _per_channel(value, count: int, what: str, key: str, required_list: bool = False) -> None:
    """``value`` is one value (unless ``required_list``) or a list of ``count`` values."""
    if isinstance(value, list):
        if len(value) != count:
            raise SpecError(f"{len(value)} entries but there are {count} {what}; give one per {what[:-1]}"
                            + ("" if required_list else " (or one number for all)"), key=key)
    elif required_list:
        raise SpecError(f"give one per {what[:-1]}: a list of {count} entries", key=key)


def _check_mimo_channels(spec: PlantSpec, attempt=None) -> None:
    """Per-output and per-input lists of a square plant of m inputs have m entries.

    ``attempt(check, *args)`` runs each key's check (default: at once, the first problem raises);
    the rest of this function's checks run as one.
    """
    if attempt is None:
        def attempt(check, *args):
            check(*args)
    m = spec.model
    count = len(m.input_names)
    sim = spec.simulation
    if "reference" in sim.model_fields_set:
        attempt(lambda: _per_channel(sim.reference, count, "outputs", "simulation.reference", required_list=True))
    for key in ("u_min", "u_max"):
        v = getattr(sim, key)
        if v is not None:
            attempt(_per_channel, v, count, "inputs", f"simulation.{key}")
    d = spec.controllers.dtnmpc
    if d is not None:
        attempt(_per_channel, d.Ty, count, "outputs", "controllers.dtnmpc.Ty")
        attempt(_per_channel, d.Rbar, count, "inputs", "controllers.dtnmpc.Rbar")
    attempt(_check_mimo_controllers, spec, count)


def _check_mimo_controllers(spec: PlantSpec, count: int) -> None:
    d = spec.controllers.dtnmpc
    if d is not None:
        if d.derivative_weights is not None:
            raise SpecError("derivative_weights is for a plant of one input (not yet for several)",
                            key="controllers.dtnmpc.derivative_weights")
    flc = spec.controllers.flc
    if flc is not None:
        if flc.bessel_settling_time is not None:
            _per_channel(flc.bessel_settling_time, count, "outputs", "controllers.flc.bessel_settling_time")
        for key in ("gains", "poles"):
            rows = getattr(flc, key)
            if rows is None:
                continue
            if len(rows) != count or not all(isinstance(r, list) for r in rows):
                raise SpecError(f"give one list per output ({count} lists), e.g. {key} = [[...], [...]]",
                                key=f"controllers.flc.{key}")
