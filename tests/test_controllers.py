"""The controller registry: one description per controller, used wherever controllers are treated alike."""

from __future__ import annotations

import pytest
from conftest import PLANTS_DIR

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.controllers import (
    CONTROLLERS,
    controller,
    controller_label,
    controller_names,
    design,
    has_virtual_input,
    tuning_from_mapping,
)
from dtnmpc_cli.errors import SpecError
from dtnmpc_cli.output.plotting import COLORS, LABELS, STYLES
from dtnmpc_cli.pipeline import load_plant
from dtnmpc_cli.spec import DtnmpcTuning, FlcTuning


def test_registry_describes_both_controllers():
    assert controller_names() == ("dtnmpc", "flc")
    assert controller("dtnmpc").tuning_model is DtnmpcTuning and controller("flc").tuning_model is FlcTuning
    assert [has_virtual_input(n) for n in controller_names()] == [False, True]
    assert has_virtual_input("pid") is False
    # the labels, colours and styles every table and figure uses are the registry's
    assert LABELS == {n: c.label for n, c in CONTROLLERS.items()}
    assert [controller_label(n) for n in ("dtnmpc", "flc", "other")] == ["DT-NMPC", "FLC", "other"]
    assert COLORS == {n: c.colour for n, c in CONTROLLERS.items()}
    assert STYLES == {n: c.line_style for n, c in CONTROLLERS.items()}


def test_unknown_controller_and_bad_tuning_raise_spec_error_naming_the_key():
    a = analyse(*load_plant(PLANTS_DIR / "pendulum.toml"))
    with pytest.raises(SpecError, match="unknown controller 'pid'; choose dtnmpc or flc"):
        design(a, "pid")
    with pytest.raises(SpecError) as err:
        design(a, "dtnmpc", {"Ty": 0.5, "lambda": -1, "kh": 10, "Rbar": 0.1})
    assert err.value.key == "controllers.dtnmpc.lambda" and "pendulum.toml" in str(err.value)
    with pytest.raises(SpecError, match="must be a DtnmpcTuning or a mapping"):
        design(a, "dtnmpc", 3.0)


def test_a_tuning_from_python_equals_the_same_tuning_in_the_file():
    plant, plant_settings = load_plant(PLANTS_DIR / "pendulum.toml")
    a = analyse(plant, plant_settings)
    t = plant_settings.controllers.dtnmpc
    same = tuning_from_mapping(plant, "dtnmpc", t.model_dump(by_alias=True, exclude_none=True))
    x = [3.0, 0.2]
    assert design(a, "dtnmpc", same).evaluate(0.0, x) == design(a, "dtnmpc").evaluate(0.0, x)
    other = design(a, "dtnmpc", {**t.model_dump(by_alias=True, exclude_none=True), "lambda": 10.0})
    assert other.evaluate(0.0, x)[0] != design(a, "dtnmpc").evaluate(0.0, x)[0]
