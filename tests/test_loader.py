"""Loading and validating plant files: key paths, lines, cross-field rules."""

from __future__ import annotations

import copy
import math
import tomllib
import typing

import numpy as np
import pydantic
import pytest
from conftest import GOOD, PLANTS_DIR, SHIPPED, plant_from_text

from dtnmpc_cli.errors import SpecError
from dtnmpc_cli.loader import format_loc, load_spec, spec_from_mapping
from dtnmpc_cli.pipeline import load_plant
from dtnmpc_cli.spec import PlantSpec


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_plants_load(name):
    plant, plant_settings = load_plant(PLANTS_DIR / name)
    assert plant.n == len(plant_settings.spec.model.states)
    assert plant_settings.x0.shape == (plant.n,)


def test_format_loc():
    assert format_loc(("controllers", "dtnmpc", "kh")) == "controllers.dtnmpc.kh"
    assert format_loc(("model", "f", 1)) == "model.f[1]"


def test_typo_suggests_the_right_key():
    data = tomllib.loads(GOOD.replace("Rbar = 0.1", "Rbarr = 0.1"))
    with pytest.raises(SpecError) as info:
        spec_from_mapping(data, "p.toml")
    assert info.value.key == "controllers.dtnmpc.Rbarr"
    assert "did you mean 'Rbar'" in info.value.message


def test_lambda_key_is_the_paper_symbol():
    spec = spec_from_mapping(tomllib.loads(GOOD))
    assert spec.controllers.dtnmpc.lambda_ == 0.01


def test_derived_parameters_evaluate_in_order():
    plant, plant_settings = load_plant(PLANTS_DIR / "pendulum.toml")
    values = dict(zip(plant.parameter_names, plant.parameter_values))
    assert values["a"] == pytest.approx(9.81 / 0.98, rel=1e-15)
    assert values["c"] == pytest.approx(1 / (0.104 * 0.98 ** 2), rel=1e-15)


def test_parameter_vector_propagates_overrides():
    plant, plant_settings = load_plant(PLANTS_DIR / "pendulum.toml")
    v = dict(zip(plant.parameter_names, plant.parameter_vector({"m": 0.2})))
    assert v["b"] == pytest.approx(0.099 / (0.2 * 0.98 ** 2))
    assert v["a"] == pytest.approx(9.81 / 0.98)


def test_parameter_referring_to_later_one_is_refused():
    data = tomllib.loads(GOOD.replace('c = "k/2"', 'c = "z/2"\nz = 1.0'))
    from dtnmpc_cli.setup import plant_from_spec
    with pytest.raises(SpecError) as info:
        plant_from_spec(spec_from_mapping(data), "p.toml")
    assert info.value.key == "parameters.c"
    assert "unknown name 'z'" in info.value.message


def test_oversized_file_is_refused(tmp_path):
    p = tmp_path / "big.toml"
    p.write_text("# " + "x" * 2_000_000)
    with pytest.raises(SpecError, match="limited"):
        load_spec(p)


# --- every unknown key gets a suggestion; every problem is listed ------------------------

def _all_tables():
    """(TOML table header, one of its keys) for every table of a plant file."""
    from dtnmpc_cli.spec import (
        ControllersSpec,
        DisturbanceSpec,
        DtnmpcTuning,
        FlcTuning,
        ModelSpec,
        MonteCarloSpec,
        PlantSpec,
        SimulationSpec,
    )
    tables = {"": PlantSpec, "model": ModelSpec, "simulation": SimulationSpec,
              "controllers": ControllersSpec, "controllers.dtnmpc": DtnmpcTuning,
              "controllers.flc": FlcTuning, "montecarlo": MonteCarloSpec,
              "simulation.disturbances[0]": DisturbanceSpec}
    for table, model in tables.items():
        for name, field in model.model_fields.items():
            yield table, field.alias or name


def _misspell(key: str) -> str:
    # drop one inner letter (or double the last one for short keys)
    return key[:-1] + key[-1] * 2 if len(key) <= 3 else key[:2] + key[3:]


@pytest.mark.parametrize("table, key", list(_all_tables()))
def test_every_unknown_key_gets_did_you_mean(table, key):
    data = tomllib.loads(GOOD + '[[simulation.disturbances]]\ntarget = "input"\namplitude = 1.0\n')
    node = data
    for part in table.replace("[0]", "").split(".") if table else []:
        node = node.setdefault(part, {})
        if isinstance(node, list):
            node = node[0]
    wrong = _misspell(key)
    if wrong in node:
        pytest.skip("the misspelling is itself a key")
    node[wrong] = node.pop(key, 1.0)
    with pytest.raises(SpecError) as info:
        spec_from_mapping(data, "p.toml")
    text = info.value.format()
    assert f"unknown key {wrong!r}; did you mean {key!r}?" in text, text


def test_all_problems_are_listed_with_their_key_paths():
    text = (GOOD.replace("Rbar = 0.1", "Rbar = -1").replace("dt = 0.01", "dt = 0")
            .replace("Ty = 0.5", 'Ty = "soon"'))
    with pytest.raises(SpecError) as info:
        spec_from_mapping(tomllib.loads(text), "p.toml")
    message = info.value.format()
    assert "(and 2 more problems:" in message
    for key in ("simulation.dt", "controllers.dtnmpc.Ty", "controllers.dtnmpc.Rbar"):
        assert key in message, message


@pytest.mark.parametrize("key, old, new", [
    ("controllers.dtnmpc.Rbar", "Rbar = 0.1", 'Rbar = "0,1"'),
    ("controllers.dtnmpc.Ty", "Ty = 0.5", 'Ty = "0,5"'),
    ("controllers.dtnmpc.lambda", "lambda = 0.01", 'lambda = "10,0"'),
    ("simulation.dt", "dt = 0.01", 'dt = "0,01"'),
])
def test_decimal_comma_is_explained(key, old, new):
    with pytest.raises(SpecError) as info:
        spec_from_mapping(tomllib.loads(GOOD.replace(old, new)), "p.toml")
    assert info.value.key == key
    assert "decimal point" in info.value.message


@pytest.mark.parametrize("old, new, attr, value", [
    ("kh = 10", "kh = 10.0", "kh", 10),
    ("kh = 10", "kh = 1e3", "kh", 1000),
])
def test_float_with_integer_value_is_a_count(old, new, attr, value):
    spec = spec_from_mapping(tomllib.loads(GOOD.replace(old, new)))
    got = getattr(spec.controllers.dtnmpc, attr)
    assert got == value and isinstance(got, int)


@pytest.mark.parametrize("bad", ["10.5", "1e-3", "inf", "nan"])
def test_float_without_integer_value_is_not_a_count(bad):
    with pytest.raises(SpecError) as info:
        spec_from_mapping(tomllib.loads(GOOD.replace("kh = 10", f"kh = {bad}")))
    assert info.value.key == "controllers.dtnmpc.kh"


# --- identifiers match in full --------------------------------------------------------------

SUFFIXES = ["\n", "\r\n", " ", "\t", "\n\n"]


@pytest.mark.parametrize("suffix", SUFFIXES)
@pytest.mark.parametrize("where", ["name", "state", "input", "output", "parameter", "units"])
def test_names_with_trailing_whitespace_are_refused(where, suffix):
    data = tomllib.loads(GOOD)
    if where == "name":
        data["name"] += suffix
        key = "name"
    elif where == "state":
        data["model"]["states"][1] += suffix
        key = "model.states"
    elif where == "input":
        data["model"]["input"] += suffix
        key = "model.input"
    elif where == "output":
        data["model"]["output"] = "y" + suffix
        key = "model.output"
    elif where == "parameter":
        data["parameters"]["q" + suffix] = 1.0
        key = "parameters"
    else:
        data["model"]["units"] = {"x1" + suffix: "m"}
        key = "model.units"
    with pytest.raises(SpecError) as info:
        spec_from_mapping(data, "p.toml")
    assert info.value.key.startswith(key), info.value.format()


@pytest.mark.parametrize("output", ["$\\theta$", "y" * 40, "1y", "sin", "a b"])
def test_output_name_is_an_identifier(output):
    data = tomllib.loads(GOOD)
    data["model"]["output"] = output
    with pytest.raises(SpecError) as info:
        spec_from_mapping(data, "p.toml")
    assert info.value.key == "model.output"


# --- long integers and parameters ----------------------------------------------------------

@pytest.mark.parametrize("digits", [4301, 5001, 20000])
@pytest.mark.parametrize("old, template, line, key", [
    ("kh = 10", "kh = {n}", 20, "controllers.dtnmpc.kh"),
    ("k = 2.0", "k = {n}", 4, "parameters.k"),
    ("t_final = 2.0", "t_final = -{n}", 14, "simulation.t_final"),
    ("x0 = [1.0, 0.0]", "x0 = [{n}, 0.0]", 15, "simulation.x0"),
])
def test_integers_beyond_pythons_digit_limit_name_line_and_key(old, template, line, key, digits):
    from dtnmpc_cli.loader import spec_from_text
    text = GOOD.replace(old, template.format(n="9" * digits))
    with pytest.raises(SpecError) as info:
        spec_from_text(text, "p.toml")
    assert (info.value.line, info.value.key) == (line, key)
    assert f"{digits} digits" in info.value.message


def test_parameter_declared_below_says_move_it_up():
    from dtnmpc_cli.setup import plant_from_spec
    for text in (GOOD.replace('c = "k/2"', 'c = "z/2"\nz = 1.0'),
                 GOOD.replace('k = 2.0\nc = "k/2"', 'c = "k/2"\nk = 2.0')):
        with pytest.raises(SpecError) as info:
            plant_from_spec(spec_from_mapping(tomllib.loads(text)), "p.toml")
        assert info.value.key == "parameters.c"
        assert "declared below it; move it up" in info.value.message


@pytest.mark.parametrize("definition, value", [
    ("1/k", 0), ("1/k", 0.0), ("log(k)", 0), ("sqrt(k - 1.5)", 1.0), ("1/(k - 1)", 1), ("exp(k)", 1000.0),
])
def test_plant_parameter_that_breaks_a_derived_one_is_bad_input(definition, value):
    from dtnmpc_cli.setup import plant_from_spec
    text = GOOD.replace('c = "k/2"', f'c = "{definition}"').replace(
        "reference = 0.0", f"reference = 0.0\nplant_parameters = {{ k = {value} }}")
    with pytest.raises(SpecError) as info:
        plant_from_spec(spec_from_mapping(tomllib.loads(text)), "p.toml")
    assert info.value.key == "simulation.plant_parameters.k"
    assert "'c'" in info.value.message


def test_parameter_vector_with_a_breaking_override_gives_nan_not_an_exception():
    plant, plant_settings = load_plant(PLANTS_DIR / "pendulum.toml")
    v = dict(zip(plant.parameter_names, plant.parameter_vector({"m": 0.0})))
    assert not np.isfinite(v["c"])


# --- units -----------------------------------------------------------------------------------

@pytest.mark.parametrize("units, output, expected", [
    ('{ x1 = "m" }', None, "m"),                    # h = x1 inherits the unit of x1
    ('{ x1 = "m" }', "pos", "m"),
    ('{ x1 = "m", y = "cm" }', None, "cm"),          # an explicit output unit wins
    ('{ x1 = "m", pos = "mm" }', "pos", "mm"),
    ('{ x2 = "m/s" }', None, ""),
])
def test_output_unit(units, output, expected):
    from dtnmpc_cli.setup import plant_from_spec
    extra = f"\nunits = {units}" + (f'\noutput = "{output}"' if output else "")
    plant, plant_settings = plant_from_spec(spec_from_mapping(tomllib.loads(GOOD.replace('h = "x1"', 'h = "x1"' + extra))))
    assert plant.unit(plant.output_name) == expected
    assert plant.unit("x1") == ("m" if "x1 =" in units else "")


def test_output_unit_not_inherited_when_h_is_not_a_bare_state():
    from dtnmpc_cli.setup import plant_from_spec
    text = GOOD.replace('h = "x1"', 'h = "2*x1"\nunits = { x1 = "m" }')
    plant, plant_settings = plant_from_spec(spec_from_mapping(tomllib.loads(text)))
    assert plant.unit(plant.output_name) == ""


# --- huge integers in every real-valued key ---------------------------------------------------


#: GOOD with every optional real-valued key given, so that each can be replaced.
_FULL = tomllib.loads(GOOD + '''
[montecarlo]
samples = 4
''')
_FULL["simulation"].update(
    u_min=-5.0, u_max=5.0, divergence_limit=1e6, limits={"x1": [-10.0, 10.0]}, plant_parameters={"k": 2.5},
    disturbances=[{"target": "input", "shape": "sine", "amplitude": 0.1, "start": 0.0, "stop": 1.0,
                   "frequency_hz": 1.0}])
_FULL["controllers"]["dtnmpc"].update(weighting="derivative", derivative_weights=[1.0, 1.0])
#: Keys that exclude each other: each alternative is tried when the key is not in _FULL.
_ALTERNATIVES = [{"controllers": {"flc": {"poles": [-1.0, -2.0]}}},
                 {"controllers": {"flc": {"bessel_settling_time": 1.0}}}]


def _accepts_float(tp) -> bool:
    if tp is float:
        return True
    return any(_accepts_float(a) for a in typing.get_args(tp) if not isinstance(a, (str, int, float)))


def _submodel(tp):
    """(model class, is a list) of a field holding a table or an array of tables, else None."""
    if isinstance(tp, type) and issubclass(tp, pydantic.BaseModel):
        return tp, False
    for a in typing.get_args(tp):
        found = _submodel(a)
        if found:
            return found[0], found[1] or typing.get_origin(tp) is list
    return None


def _real_valued_keys(model=PlantSpec, path=()):
    """Every key path whose value may hold a float, by introspecting the pydantic models."""
    for name, info in model.model_fields.items():
        key = info.alias or name
        sub = _submodel(info.annotation)
        if sub:
            yield from _real_valued_keys(sub[0], path + ((key, 0) if sub[1] else (key,)))
        elif _accepts_float(info.annotation):
            yield path + (key,)


def _huge(v, huge):
    if isinstance(v, list):
        return v[:-1] + [_huge(v[-1], huge)]
    if isinstance(v, dict):
        return {k: _huge(x, huge) for k, x in v.items()}
    return huge


def _with_huge(path, huge):
    for base in [_FULL] + [_merge(copy.deepcopy(_FULL), alt) for alt in _ALTERNATIVES]:
        data = copy.deepcopy(base)
        node = data
        try:
            for part in path[:-1]:
                node = node[part]
            value = node[path[-1]]
        except (KeyError, IndexError):
            continue
        node[path[-1]] = _huge(value, huge)
        return data
    raise AssertionError(f"add a valid value of {path} to _FULL (or _ALTERNATIVES) of this test")


def _merge(data, alt):
    for k, v in alt.items():
        if k == "flc":
            data[k] = v  # gains, poles and bessel_settling_time exclude each other
        elif isinstance(v, dict):
            _merge(data.setdefault(k, {}), v)
        else:
            data[k] = v
    return data


REAL_KEYS = sorted(_real_valued_keys(), key=str)


def test_the_introspection_finds_the_known_real_valued_keys():
    names = {".".join(str(p) for p in k) for k in REAL_KEYS}
    assert {"simulation.t_final", "simulation.divergence_limit", "simulation.limits", "simulation.dt",
            "controllers.dtnmpc.lambda", "controllers.flc.poles", "simulation.disturbances.0.amplitude",
            "parameters", "simulation.x0"} <= names


@pytest.mark.parametrize("sign", [1, -1])
@pytest.mark.parametrize("path", REAL_KEYS, ids=lambda k: ".".join(map(str, k)))
def test_every_real_valued_key_refuses_a_huge_integer_naming_file_and_key(path, sign):
    # TOML integers have no size limit; float(10**400) raises OverflowError (an internal error)
    from dtnmpc_cli.setup import plant_from_spec
    data = _with_huge(path, sign * 10 ** 400)
    with pytest.raises(SpecError) as info:  # expression-valued keys are checked when parsed
        plant_from_spec(spec_from_mapping(data, "big.toml"), "big.toml")
    err = info.value
    top = ".".join(str(p) for p in path if not isinstance(p, int))
    assert err.file == "big.toml"
    assert err.key and err.key.replace("[0]", "").startswith(top.split(".disturbances")[0]), err.key
    assert "1e+300" in err.message or "1e300" in err.message or "less than" in err.message \
        or "greater than" in err.message, err.message


@pytest.mark.parametrize("path", REAL_KEYS, ids=lambda k: ".".join(map(str, k)))
def test_every_real_valued_key_takes_an_integer_up_to_1e300(path):
    # the bound refuses only what cannot be a float; in range, an integer is a number as before
    from dtnmpc_cli.setup import plant_from_spec
    data = _with_huge(path, 3)
    try:
        plant_from_spec(spec_from_mapping(data, "ok.toml"), "ok.toml")
    except SpecError as err:  # a range or cross-field rule, never an overflow
        assert "1e+300" not in err.message and "internal" not in err.message


@pytest.mark.parametrize("key, line", [("t_final = 10.0", "t_final = {}"),
                                       ("divergence_limit = 1e6", "divergence_limit = {}"),
                                       ("limits = {{ x1 = [-10.0, 10.0] }}", "limits = {{ x1 = [-1, {}] }}")])
def test_huge_integer_literal_in_a_file_exits_2(write_plant, key, line):
    from typer.testing import CliRunner

    from dtnmpc_cli.cli import app
    text = GOOD.replace("t_final = 2.0", "t_final = 2.0\n" + line.format(10 ** 400)
                        if "t_final" not in key else line.format(10 ** 400))
    path = write_plant(text)
    for command in (["check", str(path)], ["simulate", str(path), "--json"]):
        result = CliRunner().invoke(app, command)
        assert result.exit_code == 2, (command, result.output)
        assert "plant.toml" in result.output and "internal error" not in result.output


# --- plant_parameters overrides of derived parameters survive a variation ---------------------

_PEND_TEXT = (PLANTS_DIR / "pendulum.toml").read_text()


@pytest.mark.parametrize("override, vary, untouched", [
    ("c = 5.0", "grav", "c"),          # c does not depend on grav
    ("c = 5.0", "m", "c"),             # c = 1/(m l^2) depends on m: still the file's plant
    ("a = 12.0, b = 0.3", "fr", "a"),  # b = fr/(m l^2): the override, not the formula
])
def test_parameter_vector_keeps_plant_parameter_overrides_of_derived_parameters(write_plant, override, vary,
                                                                                 untouched):
    text = _PEND_TEXT.replace('integrator = "backward-euler"',
                              f'integrator = "backward-euler"\nplant_parameters = {{ {override} }}')
    plant, plant_settings = load_plant(write_plant(text))
    given = dict(tomllib.loads("x = {" + override + "}")["x"])
    base = dict(zip(plant.parameter_names, plant_settings.plant_parameter_values))
    for k, v in given.items():
        assert base[k] == v
    nominal = dict(zip(plant.parameter_names, plant.parameter_values))
    new = dict(zip(plant.parameter_names, plant_settings.simulated_parameters(
        plant, {vary: np.array([nominal[vary], 1.1 * nominal[vary]])})))
    for k, v in given.items():
        np.testing.assert_array_equal(np.broadcast_to(new[k], (2,)), [v, v])
    # what the file does not override still follows its formula
    if vary == "m":
        np.testing.assert_allclose(new["b"], 0.099 / (np.array([0.104, 0.1144]) * 0.98 ** 2), rtol=1e-15)
    # the controllers' model (nominal base) is not pinned
    model = dict(zip(plant.parameter_names, plant.parameter_vector({vary: 1.1 * nominal[vary]})))
    if vary == "m":
        assert model["c"] == pytest.approx(1 / (1.1 * 0.104 * 0.98 ** 2), rel=1e-15)
    assert untouched in new


def test_montecarlo_with_zero_spread_equals_simulate_on_a_file_with_plant_parameters(write_plant):
    # review case: montecarlo --vary grav=normal:9.81:1e-12 gave the nominal plant's metrics
    from dtnmpc_cli.pipeline import simulate_plant
    from dtnmpc_cli.studies.montecarlo import study
    text = _PEND_TEXT.replace('integrator = "backward-euler"',
                              'integrator = "backward-euler"\nplant_parameters = { c = 5.0, b = 0.5 }')
    path = write_plant(text)
    sim = simulate_plant(path, "flc")
    mc = study(path, samples=3, seed=1, vary=["grav=normal:9.81:1e-12"], controller="flc")
    run = sim.runs[0]
    res = mc.results[0]
    assert (res.status == 0).all() and run.status == "ok"
    for key in ("overshoot_pct", "iae", "u_max_abs", "settling_time_s"):
        assert getattr(run.metrics, key) is not None, key
        np.testing.assert_allclose(res.metrics[key], getattr(run.metrics, key), rtol=1e-6, err_msg=key)
    nominal = simulate_plant(write_plant(_PEND_TEXT, "nominal.toml"), "flc").runs[0]
    assert abs(nominal.metrics.iae - run.metrics.iae) > 1e-3  # the overrides matter


# --- square MIMO plant files ------------------------------------------------------------------

MIMO_DIR = PLANTS_DIR  # the square MIMO plants ship with the others


def _mimo(text=None):
    from conftest import MIMO_GOOD

    from dtnmpc_cli.setup import plant_from_spec
    return plant_from_spec(spec_from_mapping(tomllib.loads(text or MIMO_GOOD)), "mimo.toml")


def test_mimo_plant_fields():
    import sympy as sp
    p, ps = _mimo()
    assert p.m == 2 and p.is_mimo
    assert p.input_names == ("u1", "u2")
    assert p.output_names == ("x1", "x3")  # bare state names
    assert p.g.shape == (4, 2)
    x1, x2, x3, x4 = p.states
    assert p.outputs == (x1, x3)
    assert p.g[1, 1] == sp.Float(0.5) and p.g[3, 1] == 1 and p.g[3, 0] == 0
    assert [float(w) for w in ps.references] == [0.0, 0.2]
    assert ps.u_lower == (-10.0, -10.0) and ps.u_upper == (10.0, 10.0)  # a number applies to every input
    assert ps.reference_is_constant


def test_mimo_default_output_names_and_explicit_names():
    from conftest import MIMO_GOOD
    p, ps = _mimo(MIMO_GOOD.replace('h = ["x1", "x3"]', 'h = ["x1", "x1 + x3"]'))
    assert p.output_names == ("x1", "y2")
    q, q_settings = _mimo(MIMO_GOOD.replace('h = ["x1", "x3"]', 'h = ["x1", "x3"]\noutputs = ["pos", "angle"]'))
    assert q.output_names == ("pos", "angle")


def test_mimo_single_input_fields_refuse_instead_of_giving_the_first_channel():
    from dtnmpc_cli.symbolic import NotSingleInputError
    p, ps = _mimo()
    for obj, name in ((p, "input_name"), (p, "output_name"), (p, "h"), (ps, "reference"), (ps, "u_min"),
                      (ps, "u_max")):
        with pytest.raises(NotSingleInputError, match=name):
            getattr(obj, name)


@pytest.mark.parametrize("name", [n for n in SHIPPED if "input = " in (PLANTS_DIR / n).read_text()])
def test_siso_plants_keep_their_single_input_fields(name):
    p, ps = load_plant(PLANTS_DIR / name)
    assert p.m == 1 and not p.is_mimo
    assert p.g.shape == (p.n, 1)
    assert p.input_names == (p.input_name,) and p.output_names == (p.output_name,)
    assert p.outputs == (p.h,) and ps.references == (ps.reference,)
    assert ps.u_lower == (ps.u_min,) and ps.u_upper == (ps.u_max,)
    assert p.input_name == ps.spec.model.input and p.output_name == ps.spec.model.output


def test_mimo_per_channel_tunings_and_expressions_of_t():
    from conftest import MIMO_GOOD

    from dtnmpc_cli.controllers.dtnmpc import per_channel
    from dtnmpc_cli.controllers.flc import channel_gains
    from dtnmpc_cli.symbolic import TIME

    def per_output(value, m):
        return per_channel(value, m, "controllers.dtnmpc", p)
    text = (MIMO_GOOD.replace("reference = [0.0, 0.2]", 'reference = [0.0, "0.2 + 0.1*sin(t)"]')
            .replace("u_max = 10.0", "u_max = [10.0, 5.0]").replace("Rbar = 0.1", "Rbar = [0.1, 0.2]"))
    p, ps = _mimo(text)
    assert ps.references[1].has(TIME) and not ps.reference_is_constant
    assert ps.u_upper == (10.0, 5.0)
    assert per_output(ps.controllers.dtnmpc.Rbar, 2) == [0.1, 0.2]
    assert per_output(ps.controllers.dtnmpc.Ty, 2) == [0.5, 0.5]
    assert [channel_gains(p, ps.controllers.flc, i, 2)[0].tolist() for i in range(2)] == [[4.0, 4.0]] * 2
    q, q_settings = _mimo(text.replace("gains = [[4.0, 4.0], [4.0, 4.0]]", "bessel_settling_time = [1.0, 2.0]"))
    assert q_settings.controllers.flc.bessel_settling_time == [1.0, 2.0]


def test_mimo_disturbance_targets_an_input_by_name():
    from conftest import MIMO_GOOD
    text = MIMO_GOOD.replace("[controllers.dtnmpc]",
                             '[[simulation.disturbances]]\ntarget = "u2"\namplitude = 1.0\n[controllers.dtnmpc]')
    assert _mimo(text).settings.simulation.disturbances[0].target == "u2"


MIMO_SHIPPED = ("planar_vtol", "quadruple_tank_minphase", "quadruple_tank_nonminphase", "two_link_arm")


@pytest.mark.parametrize("path", [MIMO_DIR / f"{n}.toml" for n in MIMO_SHIPPED], ids=lambda p: p.stem)
def test_shipped_mimo_plants_load(path):
    p, ps = load_plant(path)
    assert p.is_mimo and p.g.shape == (p.n, p.m) and len(p.outputs) == p.m


def test_bad_mimo_catalogue_names_key_paths():
    """Every bad MIMO file of the catalogue fails validation with its key path (loader level;
    the CLI test runs the same catalogue for exit 2)."""
    from bad_plants import CATALOGUE

    from dtnmpc_cli.loader import spec_from_text
    from dtnmpc_cli.setup import plant_from_spec
    cases = [c for c in CATALOGUE if c[0].startswith(("mimo-", "siso-"))]
    assert len(cases) >= 30
    for case_id, content, fragment in cases:
        with pytest.raises(SpecError) as info:
            plant_from_spec(spec_from_text(content, "bad.toml"), "bad.toml")
        assert fragment in str(info.value), (case_id, str(info.value))
        assert "bad.toml" in str(info.value)
@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan], ids=["inf", "-inf", "nan"])
@pytest.mark.parametrize("path", REAL_KEYS, ids=lambda k: ".".join(map(str, k)))
def test_every_real_valued_key_refuses_inf_and_nan_naming_file_and_key(path, value):
    # TOML has inf and nan; the models' allow_inf_nan=False refuses them at every float key
    from dtnmpc_cli.setup import plant_from_spec
    data = _with_huge(path, value)
    with pytest.raises(SpecError) as info:
        plant_from_spec(spec_from_mapping(data, "inf.toml"), "inf.toml")
    err = info.value
    top = ".".join(str(p) for p in path if not isinstance(p, int))
    assert err.file == "inf.toml"
    assert err.key and err.key.replace("[0]", "").startswith(top.split(".disturbances")[0]), err.key
    assert "internal" not in err.message


def test_every_cross_field_problem_is_listed():
    """Beyond the model's shape, each broken rule of a file is reported, not only the first."""
    from conftest import MIMO_GOOD
    text = (MIMO_GOOD.replace("reference = [0.0, 0.2]", "reference = [0.0, 0.2, 0.3]")
            .replace("u_max = 10.0", "u_max = [10.0]").replace("x0 = [1.0, 0.0, 0.5, 0.0]", "x0 = [1.0]"))
    with pytest.raises(SpecError) as info:
        build_plant_from_text(text)
    err = info.value
    assert err.key == "simulation.reference"
    assert "(and 2 more problems: simulation.u_max:" in err.message and "simulation.x0:" in err.message
    # one problem alone reads as before
    with pytest.raises(SpecError) as one:
        build_plant_from_text(MIMO_GOOD.replace("u_max = 10.0", "u_max = [10.0]"))
    assert one.value.key == "simulation.u_max" and "more problem" not in one.value.message


def build_plant_from_text(text):
    from dtnmpc_cli.setup import plant_from_spec
    return plant_from_spec(spec_from_mapping(tomllib.loads(text), "mimo.toml"), "mimo.toml")


def test_one_entry_inputs_list_points_at_the_single_input_form():
    from conftest import MIMO_GOOD
    text = (MIMO_GOOD.replace('inputs = ["u1", "u2"]', 'inputs = ["u1"]'))
    with pytest.raises(SpecError) as info:
        build_plant_from_text(text)
    assert info.value.key == "model.inputs" and 'writes input = "u" instead' in info.value.message


@pytest.mark.parametrize("old, new, key, message", [
    # a parameter may be an integer, a number or a formula: nan is no finite number (not "no integer")
    ("k = 2.0", "k = nan", "parameters.k", "the value should be a finite number"),
    # Ty, Rbar: one number or one per channel; the list member says what is wrong inside the list
    ("Rbar = 0.1", "Rbar = [1.0, -1.0]", "controllers.dtnmpc.Rbar[1]", "the value should be greater than 0"),
])
def test_a_union_reports_what_is_wrong_with_the_value_not_another_members_type(old, new, key, message):
    assert old in GOOD
    with pytest.raises(SpecError) as info:
        spec_from_mapping(tomllib.loads(GOOD.replace(old, new)), "p.toml")
    assert info.value.key == key and info.value.message.startswith(message), (info.value.key, info.value.message)
    assert "valid integer" not in info.value.message and "valid number (got [" not in info.value.message


def test_the_controllers_table_has_one_key_per_registered_controller_in_its_order():
    # the registry decides: each registered controller has its optional table, with its tuning model
    from dtnmpc_cli.controllers import CONTROLLERS
    from dtnmpc_cli.spec import ControllersSpec
    fields = ControllersSpec.model_fields
    assert list(fields) == list(CONTROLLERS)
    for name, ctl in CONTROLLERS.items():
        assert fields[name].annotation == ctl.tuning_model | None
    with pytest.raises(SpecError, match=r"give at least one of \[controllers\.dtnmpc\] and \[controllers\.flc\]"):
        spec_from_mapping({**tomllib.loads(GOOD), "controllers": {}})


@pytest.mark.parametrize("mimo, old, new, key", [
    (True, 'h = ["x1", "x3"]', 'h = ["x1", "x3"]\noutputs = ["x3", "x1"]', "model.outputs[0]"),  # swapped
    (True, 'h = ["x1", "x3"]', 'h = ["x1", "x3"]\noutputs = ["pos", "u2"]', "model.outputs[1]"),  # an input's
    (False, 'h = "x1"', 'h = "x1"\noutput = "x2"', "model.output"),  # another state's, with its unit
    (False, 'h = "x1"', 'h = "x1"\noutput = "u"', "model.output"),
])
def test_an_output_name_that_would_label_other_data_is_refused(mimo, old, new, key):
    from conftest import MIMO_GOOD
    text = (MIMO_GOOD if mimo else GOOD).replace(old, new)
    with pytest.raises(SpecError) as err:
        plant_from_text(text)
    assert err.value.key == key and "name" in str(err.value)


@pytest.mark.parametrize("mimo, old, new", [
    (True, 'h = ["x1", "x3"]', 'h = ["x1", "x3"]\noutputs = ["x1", "angle"]'),  # a state's own name
    (True, 'h = ["x1", "x3"]', 'h = ["x1", "x3"]\noutputs = ["pos", "angle"]'),
    (False, 'h = "x1"', 'h = "x1"\noutput = "x1"'),
    (False, 'h = "x1"', 'h = "x1"\noutput = "position"'),
])
def test_an_output_named_as_what_it_measures_is_accepted(mimo, old, new):
    from conftest import MIMO_GOOD
    plant, _ = plant_from_text((MIMO_GOOD if mimo else GOOD).replace(old, new))
    assert plant.output_names[0] in ("x1", "pos", "position")


@pytest.mark.parametrize("old, new, key, words", [
    ("lambda = 0.01", "lambda = -1", "controllers.dtnmpc.lambda", "the value should be greater than or equal to 0"),
    ('input = "u"', 'input = ["u"]', "model.input", "inputs = [...]"),
])
def test_pydantic_messages_speak_of_the_value_and_hint_the_other_form(old, new, key, words):
    with pytest.raises(SpecError) as err:
        plant_from_text(GOOD.replace(old, new))
    text = str(err.value.format({}))
    assert key in text and words in text and "Input should be" not in text


def test_a_default_output_name_is_not_the_files_mistake():
    """A state named y with the output left unnamed (its default name is y): accepted, as before;
    naming the output y while h is another state is refused. Found by the renaming property test."""
    text = GOOD.replace('states = ["x1", "x2"]', 'states = ["x1", "y"]').replace(
        'f = ["x2", "-k*x1 - x2"]', 'f = ["y", "-k*x1 - y"]')
    plant, _ = plant_from_text(text)
    assert plant.output_names == ("y",)
    with pytest.raises(SpecError) as err:
        plant_from_text(text.replace('h = "x1"', 'h = "x1"\noutput = "y"'))
    assert err.value.key == "model.output"
