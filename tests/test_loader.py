"""Loading and validating plant files: key paths, lines, cross-field rules."""

from __future__ import annotations

import tomllib

import pytest

from conftest import GOOD, PLANTS_DIR, SHIPPED
from dtnmpc_cli.errors import SpecError
from dtnmpc_cli.loader import format_loc, load_spec, spec_from_mapping
from dtnmpc_cli.pipeline import load_plant


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_plants_load(name):
    plant = load_plant(PLANTS_DIR / name)
    assert plant.n == len(plant.spec.model.states)
    assert plant.x0.shape == (plant.n,)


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
    plant = load_plant(PLANTS_DIR / "pendulum.toml")
    values = dict(zip(plant.parameter_names, plant.parameter_values))
    assert values["a"] == pytest.approx(9.81 / 0.98, rel=1e-15)
    assert values["c"] == pytest.approx(1 / (0.104 * 0.98 ** 2), rel=1e-15)


def test_parameter_vector_propagates_overrides():
    plant = load_plant(PLANTS_DIR / "pendulum.toml")
    v = dict(zip(plant.parameter_names, plant.parameter_vector({"m": 0.2})))
    assert v["b"] == pytest.approx(0.099 / (0.2 * 0.98 ** 2))
    assert v["a"] == pytest.approx(9.81 / 0.98)


def test_parameter_referring_to_later_one_is_refused():
    data = tomllib.loads(GOOD.replace('c = "k/2"', 'c = "z/2"\nz = 1.0'))
    from dtnmpc_cli.symbolic import build_plant
    with pytest.raises(SpecError) as info:
        build_plant(spec_from_mapping(data), "p.toml")
    assert info.value.key == "parameters.c"
    assert "unknown name 'z'" in info.value.message


def test_oversized_file_is_refused(tmp_path):
    p = tmp_path / "big.toml"
    p.write_text("# " + "x" * 2_000_000)
    with pytest.raises(SpecError, match="limited"):
        load_spec(p)
