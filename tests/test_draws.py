"""Parameter draws of a study: the SPEC forms, bad specs, non-physical draws, derived parameters,
and chunked draws equal to one draw."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import PLANTS_DIR

from dtnmpc_cli.errors import SpecError
from dtnmpc_cli.setup import load_plant
from dtnmpc_cli.studies.draws import (
    check_samples,
    check_seed,
    draw_samples,
    iter_parameter_chunks,
    parameter_matrix,
    parse_vary,
    parse_vary_option,
)

PEND = PLANTS_DIR / "pendulum.toml"


@pytest.fixture(scope="module")
def loaded():
    return load_plant(PEND)


@pytest.fixture(scope="module")
def plant(loaded):
    return loaded.plant


@pytest.fixture(scope="module")
def plant_settings(loaded):
    return loaded.settings


def test_spec_forms(plant):
    v = parse_vary("m", "10%", plant, "x")
    assert (v.kind, v.a, v.b) == ("uniform", pytest.approx(0.0936), pytest.approx(0.1144))
    v = parse_vary("m", "0.09:0.12", plant, "x")
    assert (v.kind, v.a, v.b) == ("uniform", 0.09, 0.12)
    v = parse_vary("m", "normal:0.104:0.005", plant, "x")
    assert (v.kind, v.a, v.b) == ("normal", 0.104, 0.005)


@pytest.mark.parametrize("option, fragment", [
    ("m", "NAME=SPEC"), ("m=", "cannot read"), ("m=abc", "cannot read"), ("m=10%%", "cannot read"),
    ("m=0.12:0.09", "LOW < HIGH"), ("m=normal:1", "cannot read"), ("m=normal:1:-1", "must be positive"),
    ("m=normal:1:0", "positive"), ("zz=10%", "unknown parameter 'zz'"), ("m=-5%", "positive percentage"),
    ("m=inf:1", "cannot read"),
])
def test_bad_specs(plant, option, fragment):
    with pytest.raises(SpecError) as info:
        parse_vary_option(option, plant)
    assert fragment in str(info.value)


def test_non_physical_spread_reports_the_count(plant, plant_settings):
    v = parse_vary("m", "normal:0.104:0.1", plant, "--vary m=normal:0.104:0.1")
    draws = draw_samples(plant, [v], 1000, 1)
    expected = int((draws["m"] <= 0).sum())
    assert expected > 0
    with pytest.raises(SpecError) as info:
        parameter_matrix(plant, plant_settings, draws, 1000, [v])
    assert f"{expected} of 1000 samples make 'm' <= 0" in str(info.value)
    assert info.value.key == "--vary m=normal:0.104:0.1"


def test_derived_parameters_follow_the_draws(plant, plant_settings):
    v = parse_vary("m", "20%", plant, "x")
    draws = draw_samples(plant, [v], 50, 2)
    P = parameter_matrix(plant, plant_settings, draws, 50)
    c = P[:, plant.parameter_names.index("c")]
    np.testing.assert_allclose(c, 1 / (draws["m"] * 0.98 ** 2), rtol=1e-14)


def test_chunked_draws_equal_one_draw(plant, plant_settings):
    varies = [parse_vary("m", "normal:0.104:0.002", plant, "x"), parse_vary("l", "0.9:1.1", plant, "y")]
    whole = parameter_matrix(plant, plant_settings, draw_samples(plant, varies, 1001, 5), 1001)
    for chunk in (1, 7, 1000, 5000):
        parts = np.concatenate([P for _, _, P in iter_parameter_chunks(plant, plant_settings, varies, 1001, 5, chunk)])
        assert np.array_equal(parts, whole), chunk


def test_seed_and_samples_are_whole_numbers_in_range():
    assert check_seed(0) == 0 and check_seed(np.int64(7)) == 7 and check_samples(1) == 1
    for bad in (-1, 1.5, True, "3"):
        with pytest.raises(SpecError, match="seed"):
            check_seed(bad)
    for bad, fragment in ((0, "at least 1"), (2.0, "whole number"), (10 ** 12, "above the limit")):
        with pytest.raises(SpecError, match=fragment):
            check_samples(bad)
