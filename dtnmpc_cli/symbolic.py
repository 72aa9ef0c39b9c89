"""The symbolic plant: a validated spec turned into sympy objects.

Parameters stay symbols (so derivations print as ``-a*sin(theta) - b*omega``)
and carry nominal numeric values beside them. Derived parameters
(``a = "grav/l"``) keep their definitions so that a changed base parameter
(Monte Carlo, plant mismatch) propagates to everything derived from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
import sympy as sp

from .errors import ExpressionError, SpecError
from .expressions import Name, UnknownNameError, names_used, parse_complex, parse_expression
from .numeric import derived_parameter_functions, function_of_time
from .spec import PlantSpec

__all__ = ["SymbolicPlant", "build_plant", "reference_samples", "TIME"]

#: The time symbol used in references.
TIME = sp.Symbol("t", real=True)


@dataclass(frozen=True, eq=False)
class SymbolicPlant:
    """A control-affine plant x' = f(x) + g(x) u, y = h(x) (paper eq. 1).

    Attributes
    ----------
    name, description : str
    state_names : tuple of str, length n
    input_name, output_name : str
    states : tuple of sympy.Symbol, length n
    parameter_names : tuple of str, length m
    parameters : tuple of sympy.Symbol, length m
    parameter_definitions : tuple of sympy.Expr or None, length m
        The expression of a derived parameter in the parameters before it; None
        for a parameter given as a plain number.
    parameter_values : numpy.ndarray, shape (m,)
        Nominal values, the controllers' model.
    plant_parameter_values : numpy.ndarray, shape (m,)
        Values of the simulated plant (differs where ``simulation.plant_parameters`` says).
    f, g : sympy.Matrix, shape (n, 1)
    h : sympy.Expr
    reference : sympy.Expr
        w(t), in ``TIME`` and parameters.
    x0 : numpy.ndarray, shape (n,)
    u_min, u_max : float or None
    units : dict of str to str
    spec : PlantSpec
    file : str
    """

    name: str
    description: str
    state_names: tuple[str, ...]
    input_name: str
    output_name: str
    states: tuple[sp.Symbol, ...]
    parameter_names: tuple[str, ...]
    parameters: tuple[sp.Symbol, ...]
    parameter_definitions: tuple[sp.Expr | None, ...]
    parameter_values: np.ndarray
    plant_parameter_values: np.ndarray
    f: sp.Matrix
    g: sp.Matrix
    h: sp.Expr
    reference: sp.Expr
    x0: np.ndarray
    u_min: float | None
    u_max: float | None
    units: dict[str, str]
    spec: PlantSpec
    file: str = "<input>"
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def n(self) -> int:
        """Number of states."""
        return len(self.states)

    @property
    def reference_is_constant(self) -> bool:
        return not self.reference.has(TIME)

    def unit(self, name: str) -> str:
        """The unit of a state, the input or the output ('' when not given).

        The output's unit is ``units[output name]``, else ``units["y"]``, else, when h is a
        bare state, that state's unit.
        """
        if name in ("y", self.output_name):
            unit = self.units.get(self.output_name) or self.units.get("y")
            if not unit and self.h in self.states:
                unit = self.units.get(str(self.h), "")
            return unit or ""
        return self.units.get(name, "")

    def nominal_substitutions(self) -> dict[sp.Symbol, float]:
        """Parameter symbol -> nominal value."""
        return {s: float(v) for s, v in zip(self.parameters, self.parameter_values)}

    def parameter_vector(self, overrides: Mapping[str, float] | None = None,
                         base: np.ndarray | None = None, pinned=None):
        """Evaluate all parameters, derived ones included, with some values overridden.

        Parameters
        ----------
        overrides : mapping of str to float or numpy.ndarray of shape (N,), optional
            New values of some parameters. Derived parameters whose definition uses an
            overridden (or recomputed) one are recomputed; the others keep their value
            in ``base``. An overridden derived parameter keeps the value given.
        base : numpy.ndarray, shape (m,), optional
            Values to start from (default: nominal).
        pinned : collection of str, optional
            Derived parameters that keep their ``base`` value even when their inputs
            change. By default, when ``base`` is the simulated plant's values, the
            parameters set in ``simulation.plant_parameters``: they override the plant
            itself, not its formula (Monte Carlo varies the plant the file describes).

        Returns
        -------
        list of float or numpy.ndarray
            One entry per parameter, in declaration order.
        """
        overrides = dict(overrides or {})
        unknown = set(overrides) - set(self.parameter_names)
        if unknown:
            raise SpecError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
        if "defs" not in self._cache:
            self._cache["defs"] = derived_parameter_functions(self.parameters, self.parameter_definitions)
            self._cache["deps"] = _dependencies(self.parameters, self.parameter_definitions)
        if pinned is None:
            pinned = ()
            if base is not None and np.array_equal(np.asarray(base, dtype=float), self.plant_parameter_values,
                                                   equal_nan=True):
                pinned = tuple(self.spec.simulation.plant_parameters)
        return _propagate(self.parameter_names, self._cache["defs"],
                          self.parameter_values if base is None else base, overrides,
                          self._cache["deps"], pinned)


def _dependencies(params, defs) -> list[frozenset]:
    """For each parameter, the indices of the earlier parameters its definition uses."""
    index = {p: i for i, p in enumerate(params)}
    return [frozenset() if d is None else frozenset(index[s] for s in d.free_symbols if s in index)
            for d in defs]


def _propagate(names, funcs, base, overrides, deps=None, pinned=()):
    """Parameter values from ``base`` with ``overrides``, recomputing what depends on them.

    A derived parameter is recomputed only when one of its inputs was overridden or
    recomputed, and never when it is itself overridden or ``pinned`` (then it keeps its
    given or base value), so a value that does not follow its formula in ``base`` (an
    override of the simulated plant) survives a change of an unrelated parameter.
    """
    values: list = []
    changed: set[int] = set()
    for i, name in enumerate(names):
        uses_changed = bool(changed) if deps is None else bool(deps[i] & changed)
        if name in overrides:
            values.append(overrides[name])
            changed.add(i)
        elif funcs[i] is not None and uses_changed and name not in pinned:
            # a derived value that cannot be computed (1/m with m = 0) is NaN; callers check
            try:
                with np.errstate(all="ignore"):
                    values.append(funcs[i](*values))
            except (ZeroDivisionError, OverflowError, ValueError):
                values.append(math.nan)
            changed.add(i)
        else:
            values.append(float(base[i]))
    return values


def reference_samples(plant: SymbolicPlant, t: np.ndarray) -> np.ndarray:
    """w(t) at the given times (nominal parameters), shape like ``t``; NaN where undefined."""
    t = np.asarray(t, dtype=float)
    w = plant.reference.subs(plant.nominal_substitutions())
    if not w.has(TIME):
        return np.full_like(t, float(w), dtype=float)
    fn = function_of_time(w, TIME)
    with np.errstate(all="ignore"):
        return np.asarray(fn(t), dtype=float) * np.ones_like(t)


def _parse(source, names, key: str, file: str, **kw):
    try:
        return parse_expression(source, names, **kw)
    except ExpressionError as exc:
        raise SpecError(str(exc), file=file, key=key) from None


def _finite_value(value, key: str, file: str, what: str) -> float:
    if value is None:
        raise SpecError(f"{what} must be a constant (numbers, pi and parameters only)", file=file, key=key)
    if not math.isfinite(value):
        raise SpecError(f"{what} evaluates to a non-finite value ({value})", file=file, key=key)
    return float(value)


def build_plant(spec: PlantSpec, file: str = "<input>") -> SymbolicPlant:
    """Parse every expression of a spec and assemble the symbolic plant.

    Parameters
    ----------
    spec : PlantSpec
    file : str
        Named in error messages.

    Returns
    -------
    SymbolicPlant

    Raises
    ------
    SpecError
        For unknown names, unsafe or malformed expressions, non-finite
        parameters, a time-dependent model, or an ``x0`` that is not constant.
    """
    # parameters, in order; each may use those above it
    names: dict[str, Name] = {}
    params: list[sp.Symbol] = []
    defs: list[sp.Expr | None] = []
    values: list[float] = []
    declared = list(spec.parameters)
    for index, (pname, source) in enumerate(spec.parameters.items()):
        key = f"parameters.{pname}"
        try:
            expr, value = parse_expression(source, names)
        except UnknownNameError as exc:
            message = str(exc)
            if exc.name in declared[index:]:
                where = "itself" if exc.name == pname else f"parameters.{exc.name}, declared below it"
                message = (f"unknown name {exc.name!r}: it refers to {where}; move it up "
                           "(a parameter may use only the parameters declared above it)")
            raise SpecError(message, file=file, key=key) from None
        except ExpressionError as exc:
            raise SpecError(str(exc), file=file, key=key) from None
        if value is None:
            raise SpecError("a parameter must be a number or an expression of the parameters above it",
                            file=file, key=key)
        value = _finite_value(value, key, file, f"parameter {pname!r}")
        sym = sp.Symbol(pname, real=True)
        params.append(sym)
        defs.append(None if isinstance(source, (int, float)) or expr.is_number else expr)
        values.append(value)
        names[pname] = Name(sym, value)

    m = spec.model
    states = tuple(sp.Symbol(s, real=True) for s in m.states)
    model_names = dict(names)
    for s, sym in zip(m.states, states):
        model_names[s] = Name(sym, None)
    if m.input in model_names:
        raise SpecError("the input name clashes with a parameter or state", file=file, key="model.input")

    def model_expr(source, key):
        if isinstance(source, str) and _mentions(source, m.input):
            raise SpecError(f"the input {m.input!r} may not appear in f, g or h; the model is "
                            "x' = f(x) + g(x) u, so put the input's coefficient in g",
                            file=file, key=key)
        expr, _ = _parse(source, model_names, key, file)
        return expr

    f = sp.Matrix([model_expr(src, f"model.f[{i}]") for i, src in enumerate(m.f)])
    g = sp.Matrix([model_expr(src, f"model.g[{i}]") for i, src in enumerate(m.g)])
    h = model_expr(m.h, "model.h")
    if all(e == 0 for e in g):
        raise SpecError("g is zero everywhere: the input does not act on the plant", file=file, key="model.g")
    if not h.free_symbols & set(states):
        raise SpecError("h does not depend on any state", file=file, key="model.h")

    sim = spec.simulation
    x0 = []
    for i, src in enumerate(sim.x0):
        _, value = _parse(src, names, f"simulation.x0[{i}]", file)
        x0.append(_finite_value(value, f"simulation.x0[{i}]", file, "x0"))
    reference, _ = _parse(sim.reference, names, "simulation.reference", file, allow_time=True,
                          time_symbol=TIME)
    limits = []
    for key in ("u_min", "u_max"):
        src = getattr(sim, key)
        if src is None:
            limits.append(None)
            continue
        _, value = _parse(src, names, f"simulation.{key}", file)
        limits.append(_finite_value(value, f"simulation.{key}", file, key))
    if limits[0] is not None and limits[1] is not None and limits[0] >= limits[1]:
        raise SpecError(f"u_min ({limits[0]}) must be below u_max ({limits[1]})", file=file,
                        key="simulation.u_min")

    plant_values = list(values)
    if sim.plant_parameters:
        overrides = {}
        for pname, src in sim.plant_parameters.items():
            key = f"simulation.plant_parameters.{pname}"
            _, value = _parse(src, names, key, file)
            overrides[pname] = _finite_value(value, key, file, f"plant parameter {pname!r}")
        plant_values = [float(v) for v in _propagate(
            tuple(spec.parameters), derived_parameter_functions(params, defs), values, overrides,
            _dependencies(params, defs))]
        for pname, d, v in zip(spec.parameters, defs, plant_values):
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

    plant = SymbolicPlant(
        name=spec.name, description=spec.description, state_names=tuple(m.states),
        input_name=m.input, output_name=m.output, states=states,
        parameter_names=tuple(spec.parameters), parameters=tuple(params),
        parameter_definitions=tuple(defs), parameter_values=np.array(values, dtype=float),
        plant_parameter_values=np.array(plant_values, dtype=float), f=f, g=g, h=h,
        reference=reference, x0=np.array(x0, dtype=float), u_min=limits[0], u_max=limits[1],
        units=dict(m.units), spec=spec, file=file)
    _validate_flc_gains(plant, file)
    return plant


def _mentions(source: str, name: str) -> bool:
    """Whether the expression uses ``name`` as a name (on its syntax tree: ``1.e+3`` does not use e)."""
    return name in names_used(source)


def _validate_flc_gains(plant: SymbolicPlant, file: str) -> None:
    flc = plant.spec.controllers.flc
    if flc is None:
        return
    names = {n: Name(s, float(v)) for n, s, v in zip(plant.parameter_names, plant.parameters,
                                                       plant.parameter_values)}
    if flc.gains is not None:
        for i, src in enumerate(flc.gains):
            _, value = _parse(src, names, f"controllers.flc.gains[{i}]", file)
            _finite_value(value, f"controllers.flc.gains[{i}]", file, "a gain")
    if flc.poles is not None:
        for i, src in enumerate(flc.poles):
            try:
                parse_complex(src)
            except ExpressionError as exc:
                raise SpecError(str(exc), file=file, key=f"controllers.flc.poles[{i}]") from None


def flc_gain_values(plant: SymbolicPlant) -> list[float] | None:
    """The numeric FLC gains given in the file (None when another design is used)."""
    flc = plant.spec.controllers.flc
    if flc is None or flc.gains is None:
        return None
    names = {n: Name(s, float(v)) for n, s, v in zip(plant.parameter_names, plant.parameters,
                                                       plant.parameter_values)}
    return [float(parse_expression(src, names)[1]) for src in flc.gains]


def flc_pole_values(plant: SymbolicPlant) -> list[complex] | None:
    """The FLC poles given in the file (None when another design is used)."""
    flc = plant.spec.controllers.flc
    if flc is None or flc.poles is None:
        return None
    return [parse_complex(p) for p in flc.poles]
