"""settings: what a plant file sets beside its model, validated, and passed beside the plant."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import GOOD, MIMO_GOOD, plant_from_text
from numpy.testing import assert_allclose

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.errors import SpecError
from dtnmpc_cli.settings import LoadedPlant, PlantSettings, reference_samples, references_at
from dtnmpc_cli.setup import load_plant, with_overrides
from dtnmpc_cli.symbolic import NotSingleInputError, SymbolicPlant

#: What a symbolic plant is: the model (states, inputs, f, G, h, parameters), names and units.
MODEL_FIELDS = {"name", "description", "state_names", "input_names", "output_names", "states",
                "parameter_names", "parameters", "parameter_definitions", "parameter_values", "f", "g",
                "outputs", "units", "file", "_cache"}


def test_the_symbolic_plant_is_the_model_only():
    assert {f.name for f in dataclasses.fields(SymbolicPlant)} == MODEL_FIELDS
    settings = {f.name for f in dataclasses.fields(PlantSettings)}
    assert {"x0", "references", "u_lower", "u_upper", "plant_parameter_values", "simulation",
            "controllers", "montecarlo"} <= settings
    assert not settings & (MODEL_FIELDS - {"file"})


def test_load_plant_gives_the_model_and_its_settings():
    loaded = load_plant("pendulum")
    assert isinstance(loaded, LoadedPlant)
    plant, settings = loaded
    assert isinstance(plant, SymbolicPlant) and isinstance(settings, PlantSettings)
    assert_allclose(settings.x0, [math.pi, 0.0], rtol=0, atol=0)
    assert settings.reference_is_constant and settings.nominal_references(plant) == [0.0]
    assert (settings.u_min, settings.u_max) == (None, None)
    assert settings.simulation.dt == 0.01 and settings.controllers.dtnmpc is not None
    assert settings.file == plant.file and settings.file.endswith("pendulum.toml")


def test_single_input_fields_of_the_settings_refuse_several_inputs():
    plant, settings = plant_from_text(MIMO_GOOD)
    assert settings.references[1] == 0.2 and settings.u_lower == (-10.0, -10.0)
    for name in ("reference", "u_min", "u_max"):
        with pytest.raises(NotSingleInputError, match=name):
            getattr(settings, name)


@pytest.mark.parametrize("old, new, key", [
    ("reference = 0.0", "reference = 0.0\nu_min = 10.0\nu_max = 10.0", "simulation.u_min"),  # u_min >= u_max
    ("x0 = [1.0, 0.0]", 'x0 = ["x1", 0.0]', "simulation.x0[0]"),                          # not a constant
    ("reference = 0.0", 'reference = "nope"', "simulation.reference"),                    # unknown name
    ("gains = [4.0, 4.0]", 'gains = ["1/0", 4.0]', "controllers.flc.gains[0]"),            # not finite
])
def test_bad_settings_name_the_key(old, new, key):
    with pytest.raises(SpecError) as err:
        plant_from_text(GOOD.replace(old, new))
    assert err.value.key == key


def test_simulated_parameters_keep_what_the_file_overrides():
    # c = k/2 is derived; simulation.plant_parameters sets c = 5 for the simulated plant: a draw of k
    # moves the nominal c with it but never the simulated one
    text = GOOD.replace("reference = 0.0", "reference = 0.0\nplant_parameters = { c = 5.0 }")
    plant, settings = plant_from_text(text)
    assert_allclose(settings.plant_parameter_values, [2.0, 5.0], rtol=0)
    assert_allclose(plant.parameter_values, [2.0, 1.0], rtol=0)
    k = np.array([2.0, 3.0, 4.0])
    simulated = settings.simulated_parameters(plant, {"k": k})
    assert_allclose(simulated[0], k, rtol=0) and simulated[1] == 5.0
    assert_allclose(plant.parameter_vector({"k": k})[1], k / 2, rtol=0)  # the model's formula


def test_references_at_sample_times_against_the_closed_form():
    plant, settings = plant_from_text(GOOD.replace("reference = 0.0", 'reference = "0.5*sin(k*t)"'))
    t = np.linspace(0.0, 2.0, 21)
    assert_allclose(reference_samples(plant, settings, t), 0.5 * np.sin(2.0 * t), rtol=1e-14, atol=1e-15)
    assert not settings.reference_is_constant
    assert settings.nominal_references(plant, t=0.3) == [pytest.approx(0.5 * math.sin(0.6), rel=1e-14)]
    mimo, mimo_settings = plant_from_text(MIMO_GOOD)
    assert_allclose(references_at(mimo, mimo_settings, t), np.tile([0.0, 0.2], (21, 1)), rtol=0)


def test_the_analysis_is_made_at_the_settings_operating_point():
    # x' = [x2, -k x1 - x2 + cos(x1) u], y = x1: the decoupling term L_g L_f h = cos(x1) depends on x0
    text = GOOD.replace('g = ["0", "c"]', 'g = ["0", "cos(x1)"]')
    plant, settings = plant_from_text(text)
    assert analyse(plant, settings).decoupling_matrix_at_x0[0, 0] == pytest.approx(math.cos(1.0), rel=1e-14)
    moved_plant, moved = with_overrides(settings, {"simulation.x0[0]": 0.3})
    assert moved.x0[0] == 0.3 and settings.x0[0] == 1.0  # a new file; the old settings unchanged
    assert analyse(moved_plant, moved).decoupling_matrix_at_x0[0, 0] == pytest.approx(math.cos(0.3), rel=1e-14)


def test_a_law_keeps_the_settings_it_was_designed_with():
    from dtnmpc_cli.controllers import design
    from dtnmpc_cli.simulate import simulate
    plant, settings = load_plant("pendulum")
    law = design(analyse(plant, settings), "flc")
    assert law.settings is settings
    shifted = dataclasses.replace(settings, x0=np.array([1.0, 0.0]))
    assert simulate(plant, law, t_final=0.1).x[0, 0] == math.pi          # the law's settings by default
    assert simulate(plant, law, shifted, t_final=0.1).x[0, 0] == 1.0      # or the ones given
