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
from .expressions import Name, UnknownNameError, names_used, parse_expression
from .numeric import derived_parameter_functions
from .spec import PlantSpec

__all__ = ["SymbolicPlant", "NotSingleInputError", "single_channel", "build_plant", "parse_at_key",
           "finite_at_key", "parameter_scope", "TIME"]

#: The time symbol used in references.
TIME = sp.Symbol("t", real=True)


class NotSingleInputError(DtnmpcError, TypeError):
    """A single-input field (``h``, ``u_min``, ...) was read on a plant of several inputs.

    Those fields would silently give the first channel; read the per-channel tuples
    (``outputs``, ``u_lower``, ...) instead.
    """


def single_channel(values: tuple, what: str, plant_name: str):
    """The one entry of a per-channel tuple, read by a single-input field.

    Raises
    ------
    NotSingleInputError
        When there are several channels (never the first in silence).
    """
    if len(values) != 1:
        raise NotSingleInputError(
            f"{what} is a single-input field, but the plant {plant_name!r} has {len(values)} inputs; "
            "use the per-channel tuple instead")
    return values[0]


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
    f : sympy.Matrix, shape (n, 1)
    g : sympy.Matrix, shape (n, m)
        Column j is the input vector field g_j of input j (n x 1 for one input, as before).
    outputs : tuple of sympy.Expr, length m
        h_1 ... h_m.
    units : dict of str to str
    file : str
        The plant file, named in messages.

    The model only: what a file sets beside it (x0, references, input limits, the
    simulated plant's parameters, disturbances, tunings) is a
    :class:`~dtnmpc_cli.settings.PlantSettings`, passed beside the plant.

    The single-input fields ``input_name``, ``output_name`` and ``h`` are properties:
    for m = 1 they are the only channel's values, for m > 1 reading one raises
    :class:`NotSingleInputError` (never the first channel in silence).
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
    f: sp.Matrix
    g: sp.Matrix
    outputs: tuple[sp.Expr, ...]
    units: dict[str, str]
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
        return single_channel(values, what, self.name)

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

    def unit(self, name: str) -> str:
        """The unit of a state, an input or an output ('' when not given).

        An output's unit is ``units[output name]``, else (one output) ``units["y"]``, else,
        when h is a bare state, that state's unit. The unit ``"1"`` (dimensionless) is ''
        (a label never reads "max |u| 1.39 1").
        """
        single = len(self.output_names) == 1
        if name in self.output_names or (single and name == "y"):
            i = 0 if single and name == "y" else self.output_names.index(name)
            oname = self.output_names[i]
            unit = self.units.get(oname) or (self.units.get("y") if single else "")
            if not unit and self.outputs[i] in self.states:
                unit = self.units.get(str(self.outputs[i]), "")
            return _dimensioned(unit or "")
        return _dimensioned(self.units.get(name, ""))

    def nominal_substitutions(self) -> dict[sp.Symbol, float]:
        """Parameter symbol -> nominal value."""
        return {s: float(v) for s, v in zip(self.parameters, self.parameter_values)}

    def parameter_vector(self, overrides: Mapping[str, float] | None = None,
                         base: np.ndarray | None = None, pinned=()):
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
            change (:meth:`PlantSettings.simulated_parameters
            <dtnmpc_cli.settings.PlantSettings.simulated_parameters>` pins the ones
            ``simulation.plant_parameters`` sets: they override the plant itself, not its
            formula).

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


def parse_at_key(source, names, key: str, file: str, **kw):
    """Parse an expression of the file, a :class:`SpecError` naming ``file`` and ``key`` if it is bad."""
    try:
        return parse_expression(source, names, **kw)
    except ExpressionError as exc:
        raise SpecError(str(exc), file=file, key=key) from None


def finite_at_key(value, key: str, file: str, what: str) -> float:
    """A constant's finite value, or a :class:`SpecError` naming ``file`` and ``key``."""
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
        value = finite_at_key(value, key, file, f"parameter {pname!r}")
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
        expr, _ = parse_at_key(source, model_names, key, file)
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
    _check_output_names(m, states, outputs, file)

    plant = SymbolicPlant(
        name=spec.name, description=spec.description, state_names=tuple(m.states),
        input_names=tuple(input_names), output_names=tuple(m.output_names), states=states,
        parameter_names=tuple(spec.parameters), parameters=tuple(params),
        parameter_definitions=tuple(defs), parameter_values=np.array(values, dtype=float),
        f=f, g=g, outputs=outputs, units=dict(m.units), file=file)
    return plant


def _check_output_names(m, states: tuple, outputs: tuple, file: str) -> None:
    """Refuse an output name that would label other data: another state's name, or an input's.

    An output is labelled, and takes its unit, by its name; named like a state it is
    read as that state (``outputs = ["x3", "x1"]`` with ``h = ["x1", "x3"]`` would write
    x1 in a column named ``y_x3``), named like an input it takes that input's unit.
    """
    by_name = {s.name: s for s in states}
    for i, (name, h_i) in enumerate(zip(m.output_names, outputs)):
        key = "model.output" if not m.is_mimo else f"model.outputs[{i}]"
        if (m.outputs is None) if m.is_mimo else ("output" not in m.model_fields_set):
            continue  # a name the file did not give (a bare state's own, y<i>, or y): not the file's mistake
        if name in m.input_names:
            raise SpecError(f"the output name {name!r} is an input's name: the output would be labelled, "
                            "and get the unit of, the input; give it a name of its own", file=file, key=key)
        if name in by_name and h_i != by_name[name]:
            raise SpecError(f"the output name {name!r} is a state's name, but the output is h = {h_i}, not "
                            f"{name}: its data would be labelled as the state {name!r} (and get its unit); "
                            f"name the output after what h measures, or as the state h is", file=file, key=key)


def _dimensioned(unit: str) -> str:
    """A unit as labels show it: '' for the dimensionless "1"."""
    return "" if unit.strip() == "1" else unit


def _mentions(source: str, name: str) -> bool:
    """Whether the expression uses ``name`` as a name (on its syntax tree: ``1.e+3`` does not use e)."""
    return name in names_used(source)


def parameter_scope(plant: SymbolicPlant) -> dict:
    """The names a setting may use: each parameter, with its nominal value."""
    return {n: Name(s, float(v)) for n, s, v in zip(plant.parameter_names, plant.parameters,
                                                      plant.parameter_values)}
