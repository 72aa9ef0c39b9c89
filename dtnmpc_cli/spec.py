"""Pydantic models of a plant file.

The models check the *shape* of a plant file: key names (``extra="forbid"``,
so a typo is an error that names it), types, ranges and cross-field rules.
Expressions stay text here; :mod:`dtnmpc_cli.symbolic` parses them, because
what a name means depends on the declarations around it.
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Literal, Optional, Union

from pydantic import (BaseModel, BeforeValidator, ConfigDict, Field, StrictFloat, StrictInt, StrictStr,
                      field_validator, model_validator)

from .errors import SpecError
from .expressions import MAX_MAGNITUDE, check_identifier

__all__ = [
    "ExprValue", "ModelSpec", "SimulationSpec", "DisturbanceSpec", "DtnmpcTuning",
    "FlcTuning", "ControllersSpec", "MonteCarloSpec", "PlantSpec", "check_cross_fields",
]

#: A number, or an expression as a string.
ExprValue = Union[StrictInt, StrictFloat, StrictStr]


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
NumberOrText = Annotated[Union[StrictStr, StrictFloat], BeforeValidator(_number)]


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
    """The ``[model]`` table: x' = f(x) + g(x) u, y = h(x) (paper eq. 1)."""

    states: list[StrictStr] = Field(min_length=1, max_length=12,
                                    description="ordered state names, x_1 ... x_n")
    input: StrictStr = Field(description="the input name, u")
    f: list[ExprValue] = Field(description="drift vector field f(x), one entry per state")
    g: list[ExprValue] = Field(description="input vector field g(x), one entry per state")
    h: ExprValue = Field(description="the output y = h(x)")
    output: StrictStr = Field("y", description="a name for the output, used in tables and plots "
                                                "(an identifier, like the state names)")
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
    def _input(cls, v: str) -> str:
        return check_identifier(v)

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


class DisturbanceSpec(_Strict):
    """One disturbance: added to the input, or to one state's derivative."""

    target: StrictStr = Field(description="'input' or a state name")
    shape: Literal["step", "pulse", "sine"] = "step"
    amplitude: Number
    start: Number = Field(0.0, ge=0)
    stop: Optional[Number] = None
    frequency_hz: Optional[PositiveFinite] = None

    @model_validator(mode="after")
    def _window(self) -> "DisturbanceSpec":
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
    reference: ExprValue = Field(0.0, description="the reference w(t): a number or an expression of t")
    integrator: Literal["backward-euler", "rk45", "radau"] = "backward-euler"
    u_min: Optional[ExprValue] = Field(None, description="lower input limit (saturation)")
    u_max: Optional[ExprValue] = Field(None, description="upper input limit (saturation)")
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
    def _times(self) -> "SimulationSpec":
        if self.t_final <= self.dt:
            raise ValueError(f"t_final ({self.t_final}) must be larger than dt ({self.dt})")
        steps = self.t_final / self.dt
        if steps > self.max_steps:
            raise ValueError(f"t_final/dt = {steps:.3g} steps exceeds max_steps = {self.max_steps}; "
                             "raise dt or max_steps")
        return self


class DtnmpcTuning(_Strict):
    """``[controllers.dtnmpc]``: the tuning of law (20)."""

    Ty: Number = Field(
        gt=0, le=1e3, description="prediction time tau of T_y = [1, tau, tau^2/2!, ...] (eq. 9), s")
    lambda_: Number = Field(alias="lambda", ge=0, le=1e12,
                                                   description="weight of the input (eq. 12)")
    kh: Count = Field(gt=0, le=100000, description="prediction horizon k_h (eq. 12)")
    Rbar: Number = Field(gt=0, le=1e12,
                                                description="input weighting R_bar; R = k_h R_bar (eq. 16)")
    lie: Literal["discrete", "exact"] = Field(
        "discrete", description="'discrete': the paper's backward-difference Lie derivatives; 'exact'")
    offset_free: bool = Field(True, description="use the steady-state input u_d (paper sec. 3.2)")
    weighting: Literal["paper", "integral", "derivative"] = Field(
        "paper", description="T_hat: 'paper' (k_h dt T_y T_y^T), 'integral' (Chen et al. 2003: Gram "
                             "matrix of T(s) over [0, k_h dt]) or 'derivative' (adds derivative_weights)")
    derivative_weights: Optional[list[Number]] = Field(
        None, max_length=12, description="q_1 .. q_rho of weighting = 'derivative' (each >= 0)")

    @model_validator(mode="after")
    def _weights(self) -> "DtnmpcTuning":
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

    gains: Optional[list[ExprValue]] = Field(None, description="k_0 ... k_(rho-1)")
    poles: Optional[list[NumberOrText]] = Field(
        None, description="closed-loop poles of the linearised error dynamics")
    bessel_settling_time: Optional[PositiveFinite] = Field(
        None, description="settling time of Bessel poles, s")

    @model_validator(mode="after")
    def _exactly_one(self) -> "FlcTuning":
        given = [k for k in ("gains", "poles", "bessel_settling_time") if getattr(self, k) is not None]
        if len(given) != 1:
            which = ", ".join(given) if given else "none"
            raise ValueError("give exactly one of gains, poles, bessel_settling_time "
                             f"(given: {which})")
        for key in ("gains", "poles"):
            v = getattr(self, key)
            if v is not None and not (1 <= len(v) <= 12):
                raise ValueError(f"{key} must have between 1 and 12 entries")
        return self


class ControllersSpec(_Strict):
    """The ``[controllers]`` table."""

    dtnmpc: Optional[DtnmpcTuning] = None
    flc: Optional[FlcTuning] = None

    @model_validator(mode="after")
    def _some(self) -> "ControllersSpec":
        if self.dtnmpc is None and self.flc is None:
            raise ValueError("give at least one of [controllers.dtnmpc] and [controllers.flc]")
        return self


class MonteCarloSpec(_Strict):
    """The optional ``[montecarlo]`` table."""

    samples: Optional[Count] = Field(None, ge=1, le=10_000_000)
    seed: Optional[Count] = Field(None, ge=0)
    vary: dict[StrictStr, StrictStr] = Field(default_factory=dict)


class PlantSpec(_Strict):
    """A whole plant file."""

    name: StrictStr = Field(min_length=1, max_length=64)
    description: StrictStr = Field("", max_length=4000)
    parameters: dict[StrictStr, ExprValue] = Field(default_factory=dict)
    model: ModelSpec
    simulation: SimulationSpec
    controllers: ControllersSpec
    montecarlo: MonteCarloSpec = Field(default_factory=MonteCarloSpec)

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
    if len(m.f) != n:
        raise SpecError(f"f has {len(m.f)} entries but there are {n} states; give one per state",
                        key="model.f")
    if len(m.g) != n:
        raise SpecError(f"g has {len(m.g)} entries but there are {n} states; give one per state",
                        key="model.g")
    declared = list(spec.parameters) + m.states + [m.input]
    clash = sorted({name for name in declared if declared.count(name) > 1})
    if clash:
        raise SpecError(f"names declared twice (as parameter, state or input): {', '.join(clash)}",
                        key="model.states" if set(clash) & set(m.states) else "model.input")
    known = set(m.states) | {m.input, "y", m.output}
    unknown = sorted(set(m.units) - known)
    if unknown:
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
    targets = ["input", *m.states]
    for i, d in enumerate(sim.disturbances):
        if d.target not in targets:
            raise SpecError(f"target {d.target!r} is neither 'input' nor a state ({', '.join(m.states)})",
                            key=f"simulation.disturbances[{i}].target")
    for name in spec.montecarlo.vary:
        if name not in spec.parameters:
            raise SpecError(f"{name!r} is not a declared parameter", key=f"montecarlo.vary.{name}")
