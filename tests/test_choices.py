"""The closed word sets: each Literal and its tuple agree, and the plant file refuses other words."""

from __future__ import annotations

import tomllib
import typing

import pytest
from conftest import GOOD

from dtnmpc_cli import choices
from dtnmpc_cli.errors import SpecError
from dtnmpc_cli.loader import spec_from_mapping

PAIRS = [(choices.Integrator, choices.INTEGRATORS), (choices.LieMode, choices.LIE_MODES),
         (choices.Weighting, choices.WEIGHTINGS), (choices.DisturbanceShape, choices.DISTURBANCE_SHAPES),
         (choices.Language, choices.LANGUAGES), (choices.Precision, choices.PRECISIONS)]


@pytest.mark.parametrize("literal, words", PAIRS)
def test_each_tuple_is_its_literal_in_order(literal, words):
    assert typing.get_args(literal) == words
    assert len(set(words)) == len(words)


def test_the_documented_words():
    # written out here, independently of the module, as the README and the plant files spell them
    assert choices.INTEGRATORS == ("backward-euler", "rk45", "radau")
    assert choices.WEIGHTINGS == ("paper", "integral", "derivative")
    assert choices.LIE_MODES == ("discrete", "exact")
    assert choices.LANGUAGES == ("c", "python") and choices.PRECISIONS == ("double", "single")
    assert set(choices.FIGURE_FORMATS) <= set(choices.REPORT_FORMATS)


def test_words_lists_them_as_a_sentence():
    assert choices.words(("a",)) == "a"
    assert choices.words(("a", "b")) == "a or b"
    assert choices.words(("a", "b", "c"), "and") == "a, b and c"


@pytest.mark.parametrize("table, key", [("simulation", "integrator")])
def test_the_plant_file_refuses_another_word_listing_the_choices(table, key):
    data = tomllib.loads(GOOD)
    data[table][key] = "euler"
    with pytest.raises(SpecError) as err:
        spec_from_mapping(data)
    assert f"{table}.{key}" in str(err.value)
    assert "'backward-euler', 'rk45' or 'radau'" in str(err.value)
