"""The symbolic plant: a validated spec turned into sympy objects.

Parameters stay symbols (so derivations print as ``-a*sin(theta) - b*omega``)
and carry nominal numeric values beside them. Derived parameters
(``a = "grav/l"``) keep their definitions so that a changed base parameter
(Monte Carlo, plant mismatch) propagates to everything derived from it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from .errors import DtnmpcError, ExpressionError, SpecError
from .expressions import Name, UnknownNameError, names_used, parse_complex, parse_expression
from .numeric import derived_parameter_functions, function_of_time
from .spec import PlantSpec

__all__ = ["SymbolicPlant", "NotSingleInputError", "build_plant", "reference_samples", "references_at", "TIME"]

#: The time symbol used in references.
TIME = sp.Symbol("t", real=True)


class NotSingleInputError(DtnmpcError, TypeError):
    """A single-input field (``h``, ``u_min``, ...) was read on a plant of several inputs.

    Those fields would silently give the first channel; read the per-channel tuples
    (``outputs``, ``u_lower``, ...) instead.
    """


@dataclass(frozen=True, eq=False)
class SymbolicPlant:
    """A control-affine plant x' = f(x) + g(x) u, y = h(x) (paper eq. 1), with m inputs and m outputs.

    Attributes
    ----------
    name, description : str
    state_names : tuple of str, length n
    input_names : tuple of str, length m
    output_names : tuple of str, length m
    states : tuple of sympy.Symbol, length n
    parameter_names : tuple of str, length p
    parameters : tuple of sympy.Symbol, length p
    parameter_definitions : tuple of sympy.Expr or None, length p
        The expression of a derived parameter in the parameters before it; None
        for a parameter given as a plain number.
    parameter_values : numpy.ndarray, shape (p,)
        Nominal values, the controllers' model.
    plant_parameter_values : numpy.ndarray, shape (p,)
        Values of the simulated plant (differs where ``simulation.plant_parameters`` says).
    f : sympy.Matrix, shape (n, 1)
    g : sympy.Matrix, shape (n, m)
        Column j is the input vector field g_j of input j (n x 1 for one input, as before).
    outputs : tuple of sympy.Expr, length m
        h_1 ... h_m.
    references : tuple of sympy.Expr, length m
        w_i(t), in ``TIME`` and parameters.
    x0 : numpy.ndarray, shape (n,)
    u_lower, u_upper : tuple of (float or None), length m
        Per-input limits (None: no limit).
    units : dict of str to str
    spec : PlantSpec
    file : str

    The single-input fields ``input_name``, ``output_name``, ``h``, ``reference``,
    ``u_min`` and ``u_max`` are properties: for m = 1 they are the only channel's values
    (exactly as before), for m > 1 reading one raises :class:`NotSingleInputError`
    (never the first channel in silence).
    """

    name: str
    description: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    states: tuple[sp.Symbol, ...]
    parameter_names: tuple[str, ...]
    parameters: tuple[sp.Symbol, ...]
    parameter_definitions: tuple[sp.Expr | None, ...]
    parameter_values: np.ndarray
    plant_parameter_values: np.ndarray
    f: sp.Matrix
    g: sp.Matrix
    outputs: tuple[sp.Expr, ...]
    references: tuple[sp.Expr, ...]
    x0: np.ndarray
    u_lower: tuple[float | None, ...]
    u_upper: tuple[float | None, ...]
    units: dict[str, str]
    spec: PlantSpec
    file: str = "<input>"
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def n(self) -> int:
        """Number of states."""
        return len(self.states)

    @property
    def m(self) -> int:
        """Number of inputs (= number of outputs: square plants only)."""
        return len(self.input_names)

    @property
    def is_mimo(self) -> bool:
        """Whether the plant has several inputs (and as many outputs)."""
        return self.m > 1

    def _single(self, values: tuple, what: str):
        if len(values) != 1:
            raise NotSingleInputError(
                f"{what} is a single-input field, but the plant {self.name!r} has {self.m} inputs; "
                "use the per-channel tuple instead")
        return values[0]

    @property
    def input_name(self) -> str:
        """The input's name (one input only; see ``input_names``)."""
        return self._single(self.input_names, "input_name")

    @property
    def output_name(self) -> str:
        """The output's name (one input only; see ``output_names``)."""
        return self._single(self.output_names, "output_name")

    @property
    def h(self) -> sp.Expr:
        """The output h(x) (one input only; see ``outputs``)."""
        return self._single(self.outputs, "h")

    @property
    def reference(self) -> sp.Expr:
        """The reference w(t) (one input only; see ``references``)."""
        return self._single(self.references, "reference")

    @property
    def u_min(self) -> float | None:
        """The lower input limit (one input only; see ``u_lower``)."""
        return self._single(self.u_lower, "u_min")

    @property
    def u_max(self) -> float | None:
        """The upper input limit (one input only; see ``u_upper``)."""
        return self._single(self.u_upper, "u_max")

    @property
    def reference_is_constant(self) -> bool:
        return not any(w.has(TIME) for w in self.references)

    def unit(self, name: str) -> str:
        """The unit of a state, an input or an output ('' when not given).

        An output's unit is ``units[output name]``, else (one output) ``units["y"]``, else,
        when h is a bare state, that state's unit.
        """
        single = len(self.output_names) == 1
        if name in self.output_names or (single and name == "y"):
            i = 0 if single and name == "y" else self.output_names.index(name)
            oname = self.output_names[i]
            unit = self.units.get(oname) or (self.units.get("y") if single else "")
            if not unit and self.outputs[i] in self.states:
                unit = self.units.get(str(self.outputs[i]), "")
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


def reference_samples(plant: SymbolicPlant, t: np.ndarray, output: int | None = None) -> np.ndarray:
    """w(t) at the given times (nominal parameters), shape like ``t``; NaN where undefined.

    ``output`` picks output i's reference w_i (required for a plant of several outputs).
    """
    t = np.asarray(t, dtype=float)
    w = (plant.reference if output is None else plant.references[output]).subs(plant.nominal_substitutions())
    if not w.has(TIME):
        return np.full_like(t, float(w), dtype=float)
    fn = function_of_time(w, TIME)
    with np.errstate(all="ignore"):
        return np.asarray(fn(t), dtype=float) * np.ones_like(t)


def references_at(plant: SymbolicPlant, t: np.ndarray) -> np.ndarray:
    """Every output's reference at the times ``t``: shape (K,) for one output, (K, m) for m outputs."""
    if plant.m == 1:
        return reference_samples(plant, t)
    return np.stack([reference_samples(plant, t, i) for i in range(plant.m)], axis=-1)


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
    input_names = m.input_names
    mimo = m.is_mimo
    states = tuple(sp.Symbol(s, real=True) for s in m.states)
    model_names = dict(names)
    for s, sym in zip(m.states, states):
        model_names[s] = Name(sym, None)
    for name in input_names:
        if name in model_names:
            raise SpecError("the input name clashes with a parameter or state", file=file,
                            key="model.inputs" if mimo else "model.input")

    def model_expr(source, key):
        for name in input_names:
            if isinstance(source, str) and _mentions(source, name):
                raise SpecError(f"the input {name!r} may not appear in f, g or h; the model is "
                                "x' = f(x) + g(x) u, so put the input's coefficient in g",
                                file=file, key=key)
        expr, _ = _parse(source, model_names, key, file)
        return expr

    f = sp.Matrix([model_expr(src, f"model.f[{i}]") for i, src in enumerate(m.f)])
    if mimo:
        # validated (spec.check_cross_fields): g is rows of one entry per input, h a list
        rows = [row if isinstance(row, list) else [row] for row in m.g]
        g = sp.Matrix([[model_expr(src, f"model.g[{i}][{j}]") for j, src in enumerate(row)]
                       for i, row in enumerate(rows)])
        outputs = tuple(model_expr(src, f"model.h[{i}]")
                        for i, src in enumerate(m.h if isinstance(m.h, list) else [m.h]))
        for j in range(g.shape[1]):
            if all(e == 0 for e in g[:, j]):
                raise SpecError(f"column {j} of g is zero everywhere: the input {input_names[j]!r} does not "
                                "act on the plant", file=file, key="model.g")
        for i, h_i in enumerate(outputs):
            if not h_i.free_symbols & set(states):
                raise SpecError("h does not depend on any state", file=file, key=f"model.h[{i}]")
    else:
        g = sp.Matrix([model_expr(src, f"model.g[{i}]") for i, src in enumerate(m.g)])
        outputs = (model_expr(m.h, "model.h"),)
        if all(e == 0 for e in g):
            raise SpecError("g is zero everywhere: the input does not act on the plant", file=file, key="model.g")
        if not outputs[0].free_symbols & set(states):
            raise SpecError("h does not depend on any state", file=file, key="model.h")

    sim = spec.simulation
    x0 = []
    for i, src in enumerate(sim.x0):
        _, value = _parse(src, names, f"simulation.x0[{i}]", file)
        x0.append(_finite_value(value, f"simulation.x0[{i}]", file, "x0"))
    count = len(input_names)
    if mimo:
        sources = sim.reference if isinstance(sim.reference, list) else [sim.reference] * count
        references = tuple(_parse(src, names, f"simulation.reference[{i}]", file, allow_time=True,
                                  time_symbol=TIME)[0] for i, src in enumerate(sources))
    else:
        references = (_parse(sim.reference, names, "simulation.reference", file, allow_time=True,
                             time_symbol=TIME)[0],)
    limits: list[tuple[float | None, ...]] = []
    for key in ("u_min", "u_max"):
        src = getattr(sim, key)
        if src is None:
            limits.append((None,) * count)
            continue
        if isinstance(src, list):
            limits.append(tuple(_finite_value(_parse(item, names, f"simulation.{key}[{j}]", file)[1],
                                              f"simulation.{key}[{j}]", file, key)
                                for j, item in enumerate(src)))
            continue
        _, value = _parse(src, names, f"simulation.{key}", file)
        limits.append((_finite_value(value, f"simulation.{key}", file, key),) * count)
    for j, (lo, hi) in enumerate(zip(*limits)):
        if lo is not None and hi is not None and lo >= hi:
            if mimo:
                raise SpecError(f"u_min ({lo}) must be below u_max ({hi}) for input {input_names[j]!r}",
                                file=file, key=f"simulation.u_min[{j}]" if isinstance(sim.u_min, list)
                                else "simulation.u_min")
            raise SpecError(f"u_min ({lo}) must be below u_max ({hi})", file=file, key="simulation.u_min")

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
        input_names=tuple(input_names), output_names=tuple(m.output_names), states=states,
        parameter_names=tuple(spec.parameters), parameters=tuple(params),
        parameter_definitions=tuple(defs), parameter_values=np.array(values, dtype=float),
        plant_parameter_values=np.array(plant_values, dtype=float), f=f, g=g, outputs=outputs,
        references=references, x0=np.array(x0, dtype=float), u_lower=limits[0], u_upper=limits[1],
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
    names = _parameter_names(plant)
    for i, row in enumerate(flc.gains or ()):
        for k, src in (enumerate(row) if isinstance(row, list) else [(None, row)]):
            key = f"controllers.flc.gains[{i}]" + ("" if k is None else f"[{k}]")
            _, value = _parse(src, names, key, file)
            _finite_value(value, key, file, "a gain")
    for i, row in enumerate(flc.poles or ()):
        for k, src in (enumerate(row) if isinstance(row, list) else [(None, row)]):
            try:
                parse_complex(src)
            except ExpressionError as exc:
                key = f"controllers.flc.poles[{i}]" + ("" if k is None else f"[{k}]")
                raise SpecError(str(exc), file=file, key=key) from None


def _parameter_names(plant: SymbolicPlant) -> dict:
    return {n: Name(s, float(v)) for n, s, v in zip(plant.parameter_names, plant.parameters,
                                                      plant.parameter_values)}
