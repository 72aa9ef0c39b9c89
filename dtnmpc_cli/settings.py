"""What a plant file sets beside its model: the operating point, references, limits and tables.

A :class:`~dtnmpc_cli.symbolic.SymbolicPlant` is the model only (states, inputs,
f, G, h and parameters). The rest of the file, the initial state x0, the
references w_i(t), the input limits, the simulated plant's parameter values
(``simulation.plant_parameters``) and the validated ``[simulation]``,
``[controllers]`` and ``[montecarlo]`` tables, is a :class:`PlantSettings`,
built by :func:`build_settings` and passed beside the plant.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import sympy as sp

from .errors import ExpressionError, SpecError
from .expressions import parse_complex
from .numeric import function_of_time
from .spec import ControllersSpec, MonteCarloSpec, PlantSpec, SimulationSpec
from .symbolic import TIME, SymbolicPlant, finite_at_key, parameter_scope, parse_at_key, single_channel

__all__ = ["PlantSettings", "LoadedPlant", "build_settings", "run_settings", "reference_samples", "references_at"]


@dataclass(frozen=True, eq=False)
class PlantSettings:
    """The settings of a plant file, validated: everything but the model.

    Attributes
    ----------
    x0 : numpy.ndarray, shape (n,)
        The initial state (``simulation.x0``), also the operating point the
        analysis samples around.
    references : tuple of sympy.Expr, length m
        w_i(t), in ``TIME`` and the parameters.
    u_lower, u_upper : tuple of (float or None), length m
        Per-input limits (None: no limit).
    plant_parameter_values : numpy.ndarray, shape (p,)
        Values of the simulated plant (differs from the nominal ones where
        ``simulation.plant_parameters`` says).
    simulation : SimulationSpec
    controllers : ControllersSpec
        The tunings, one table per configured law.
    montecarlo : MonteCarloSpec
    spec : PlantSpec
        The whole validated file they were read from (a file with some keys
        replaced is built again from it: :func:`dtnmpc_cli.setup.with_overrides`).
    file : str
        The plant file, named in messages.

    The single-input fields ``reference``, ``u_min`` and ``u_max`` are properties:
    for m = 1 the only channel's values, for m > 1 reading one raises
    :class:`~dtnmpc_cli.symbolic.NotSingleInputError`.
    """

    x0: np.ndarray
    references: tuple[sp.Expr, ...]
    u_lower: tuple[float | None, ...]
    u_upper: tuple[float | None, ...]
    plant_parameter_values: np.ndarray
    simulation: SimulationSpec
    controllers: ControllersSpec
    montecarlo: MonteCarloSpec
    spec: PlantSpec
    file: str = "<input>"

    @property
    def reference(self) -> sp.Expr:
        """The reference w(t) (one input only; see ``references``)."""
        return single_channel(self.references, "reference", self.spec.name)

    @property
    def u_min(self) -> float | None:
        """The lower input limit (one input only; see ``u_lower``)."""
        return single_channel(self.u_lower, "u_min", self.spec.name)

    @property
    def u_max(self) -> float | None:
        """The upper input limit (one input only; see ``u_upper``)."""
        return single_channel(self.u_upper, "u_max", self.spec.name)

    @property
    def reference_is_constant(self) -> bool:
        """Whether no reference depends on time."""
        return not any(w.has(TIME) for w in self.references)

    @property
    def pinned_parameters(self) -> tuple[str, ...]:
        """The parameters ``simulation.plant_parameters`` sets (they override the plant, not its formula)."""
        return tuple(self.simulation.plant_parameters)

    def nominal_references(self, plant: SymbolicPlant, t: float | None = None) -> list[float]:
        """Every reference with the nominal parameters, as numbers (at time ``t``; constant ones need none).

        Parameters
        ----------
        plant : SymbolicPlant
        t : float, optional
            Required when a reference varies in time.

        Returns
        -------
        list of float, length m
        """
        subs = plant.nominal_substitutions()
        exprs = [w.subs(subs) for w in self.references]
        if t is not None:
            exprs = [w.subs(TIME, t) for w in exprs]
        return [float(w) for w in exprs]

    def simulated_parameters(self, plant: SymbolicPlant, overrides: Mapping[str, float]):
        """The simulated plant's parameter values with some overridden (Monte Carlo draws).

        Derived parameters follow their definitions, except the ones the file sets in
        ``simulation.plant_parameters``, which keep their values (they override the
        plant itself, not its formula).

        Parameters
        ----------
        plant : SymbolicPlant
        overrides : mapping of str to float or numpy.ndarray of shape (N,)

        Returns
        -------
        list of float or numpy.ndarray
            One entry per parameter, in declaration order.
        """
        return plant.parameter_vector(overrides, base=self.plant_parameter_values,
                                      pinned=self.pinned_parameters)


class LoadedPlant(NamedTuple):
    """A plant file read: its model and, beside it, its settings (``plant, settings = load_plant(...)``)."""

    plant: SymbolicPlant
    settings: PlantSettings


def build_settings(spec: PlantSpec, plant: SymbolicPlant, file: str = "<input>") -> PlantSettings:
    """Parse a spec's settings against its plant: x0, references, limits, plant parameters, gains.

    Parameters
    ----------
    spec : PlantSpec
        The validated file the plant was built from (:func:`dtnmpc_cli.symbolic.build_plant`).
    plant : SymbolicPlant
    file : str
        Named in error messages.

    Returns
    -------
    PlantSettings

    Raises
    ------
    SpecError
        For an ``x0``, a limit or a plant parameter that is not a finite constant, a
        reference in unknown names, ``u_min >= u_max``, or an FLC gain or pole that
        does not parse.
    """
    names = parameter_scope(plant)
    mimo = plant.m > 1
    sim = spec.simulation
    x0 = []
    for i, src in enumerate(sim.x0):
        _, value = parse_at_key(src, names, f"simulation.x0[{i}]", file)
        x0.append(finite_at_key(value, f"simulation.x0[{i}]", file, "x0"))
    count = plant.m
    if mimo:
        sources = sim.reference if isinstance(sim.reference, list) else [sim.reference] * count
        references = tuple(parse_at_key(src, names, f"simulation.reference[{i}]", file, allow_time=True,
                                        time_symbol=TIME)[0] for i, src in enumerate(sources))
    else:
        references = (parse_at_key(sim.reference, names, "simulation.reference", file, allow_time=True,
                                   time_symbol=TIME)[0],)
    limits: list[tuple[float | None, ...]] = []
    for key in ("u_min", "u_max"):
        src = getattr(sim, key)
        if src is None:
            limits.append((None,) * count)
            continue
        if isinstance(src, list):
            limits.append(tuple(finite_at_key(parse_at_key(item, names, f"simulation.{key}[{j}]", file)[1],
                                              f"simulation.{key}[{j}]", file, key)
                                for j, item in enumerate(src)))
            continue
        _, value = parse_at_key(src, names, f"simulation.{key}", file)
        limits.append((finite_at_key(value, f"simulation.{key}", file, key),) * count)
    for j, (lo, hi) in enumerate(zip(*limits)):
        if lo is not None and hi is not None and lo >= hi:
            if mimo:
                raise SpecError(f"u_min ({lo}) must be below u_max ({hi}) for input {plant.input_names[j]!r}",
                                file=file, key=f"simulation.u_min[{j}]" if isinstance(sim.u_min, list)
                                else "simulation.u_min")
            raise SpecError(f"u_min ({lo}) must be below u_max ({hi})", file=file, key="simulation.u_min")

    plant_values = [float(v) for v in plant.parameter_values]
    if sim.plant_parameters:
        overrides = {}
        for pname, src in sim.plant_parameters.items():
            key = f"simulation.plant_parameters.{pname}"
            _, value = parse_at_key(src, names, key, file)
            overrides[pname] = finite_at_key(value, key, file, f"plant parameter {pname!r}")
        plant_values = [float(v) for v in plant.parameter_vector(overrides)]
        for pname, d, v in zip(plant.parameter_names, plant.parameter_definitions, plant_values):
            if math.isfinite(v):
                continue
            if pname in overrides:
                raise SpecError(f"plant parameter {pname!r} evaluates to a non-finite value",
                                file=file, key=f"simulation.plant_parameters.{pname}")
            cause = next((o for o in overrides if d is not None and sp.Symbol(o, real=True) in d.free_symbols),
                         next(iter(overrides)))
            raise SpecError(f"with this value the derived parameter {pname!r} = {d} is undefined or not "
                            f"finite (division by zero, log of zero, ...)", file=file,
                            key=f"simulation.plant_parameters.{cause}")
    _validate_flc_gains(spec.controllers, names, file)
    return PlantSettings(x0=np.array(x0, dtype=float), references=references, u_lower=limits[0],
                         u_upper=limits[1], plant_parameter_values=np.array(plant_values, dtype=float),
                         simulation=sim, controllers=spec.controllers, montecarlo=spec.montecarlo,
                         spec=spec, file=file)


def _validate_flc_gains(controllers: ControllersSpec, names: dict, file: str) -> None:
    flc = controllers.flc
    if flc is None:
        return
    for i, row in enumerate(flc.gains or ()):
        for k, src in (enumerate(row) if isinstance(row, list) else [(None, row)]):
            key = f"controllers.flc.gains[{i}]" + ("" if k is None else f"[{k}]")
            _, value = parse_at_key(src, names, key, file)
            finite_at_key(value, key, file, "a gain")
    for i, row in enumerate(flc.poles or ()):
        for k, src in (enumerate(row) if isinstance(row, list) else [(None, row)]):
            try:
                parse_complex(src)
            except ExpressionError as exc:
                key = f"controllers.flc.poles[{i}]" + ("" if k is None else f"[{k}]")
                raise SpecError(str(exc), file=file, key=key) from None


def run_settings(law: Any, settings: PlantSettings | None,
                 simulation: SimulationSpec | None = None) -> tuple[PlantSettings, SimulationSpec]:
    """The settings of a run: the ones given, else the ones the law was designed with (``law.settings``,
    a :class:`~dtnmpc_cli.controllers.law.CompiledLaw`'s).

    Returns
    -------
    (PlantSettings, SimulationSpec)
        The settings, and the ``[simulation]`` table to run with (``simulation`` when
        given, e.g. with t_final replaced by :func:`dtnmpc_cli.setup.simulation_settings`).

    Raises
    ------
    ValueError
        When neither is known (a law built by hand, without settings).
    """
    if settings is None:
        settings = law.settings
    if settings is None:
        raise ValueError("the law carries no plant settings: pass the settings "
                         "(plant, settings = load_plant(...))")
    designed = getattr(law, "settings", None)
    if designed is not None and settings is not designed and tuple(settings.references) != tuple(designed.references):
        # the law tracks the references it was designed for: a run against others would show one
        # reference while the law holds another
        raise ValueError(f"the law was designed for the references {list(designed.references)}, these settings "
                         f"have {list(settings.references)}: design the law from these settings "
                         "(analyse(plant, settings), then design)")
    return settings, settings.simulation if simulation is None else simulation


def reference_samples(plant: SymbolicPlant, settings: PlantSettings, t: np.ndarray,
                      output: int | None = None) -> np.ndarray:
    """w(t) at the given times (nominal parameters), shape like ``t``; NaN where undefined.

    ``output`` picks output i's reference w_i (required for a plant of several outputs).
    """
    t = np.asarray(t, dtype=float)
    w = (settings.reference if output is None else settings.references[output]).subs(plant.nominal_substitutions())
    if not w.has(TIME):
        return np.full_like(t, float(w), dtype=float)
    fn = function_of_time(w, TIME)
    with np.errstate(all="ignore"):
        return np.asarray(fn(t), dtype=float) * np.ones_like(t)


def references_at(plant: SymbolicPlant, settings: PlantSettings, t: np.ndarray) -> np.ndarray:
    """Every output's reference at the times ``t``: shape (K,) for one output, (K, m) for m outputs."""
    if plant.m == 1:
        return reference_samples(plant, settings, t)
    return np.stack([reference_samples(plant, settings, t, i) for i in range(plant.m)], axis=-1)
