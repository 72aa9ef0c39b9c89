"""The one finite-or-None test, round-off cleaning and formatters of dtnmpc_cli.formatting."""

import ast
import math
import pathlib

import numpy as np
import pytest

from dtnmpc_cli.formatting import (
    clean_complex,
    clean_number,
    clean_vector,
    finite_or_none,
    format_complex,
    format_modulus,
    format_number,
    format_vector,
)

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "dtnmpc_cli"


@pytest.mark.parametrize("value, expected", [(None, None), (math.nan, None), (math.inf, None), (-math.inf, None),
                                             (np.float64(2.5), 2.5), (3, 3.0), (np.nan, None)])
def test_finite_or_none(value, expected):
    assert finite_or_none(value) == expected


def test_clean_number_rounds_noise_snaps_the_grid_and_never_gives_minus_zero():
    assert clean_number(2.5100000000000002) == 2.51
    assert clean_number(2.5099999, grid=0.01) == 2.51
    assert clean_number(1e-15, scale=1.0) == 0.0
    assert math.copysign(1.0, clean_number(-1e-15, scale=1.0)) == 1.0
    assert clean_number(1e-11, scale=1.0) == 1e-11
    assert clean_number(math.nan) is None
    assert clean_vector([1.0, 1e-14, math.nan]) == [1.0, 0.0, None]
    assert clean_complex(complex(-4.0, 1e-15)) == [-4.0, 0.0]


@pytest.mark.parametrize("z, text", [(complex(-4, 0), "-4"), (complex(-4, 4.59), "-4+4.59j"),
                                     (complex(-4, -4.59), "-4-4.59j"), (complex(0.123456, 1e-13), "0.1235")])
def test_format_complex(z, text):
    assert format_complex(z) == text


def test_format_number_vector_modulus_and_labels():
    assert format_number(None) == "n/a"
    assert format_number(None, ".4g", "-") == "-"
    assert format_number(3.14159, ".3g", unit="s") == "3.14 s"
    assert format_vector([1.0, 2.5]) == "[1, 2.5]"
    assert format_vector(np.array([1.23456, 2.0]), ".4g") == "[1.235, 2]"
    assert format_vector([1.0, 1e-14, math.nan], clean=True) == "[1, 0, nan]"
    assert format_modulus(1.0 + 4e-8) == "1 + 4e-08"
    assert format_modulus(0.5) == "0.5"


def _local_functions(tree):
    return {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}


def test_no_module_keeps_its_own_copy_of_the_formatters():
    """The class of duplicates this module replaced: a local eigenvalue, vector or modulus formatter."""
    copies = {"_fmt_complex", "_fmt_c", "_complex", "_fmt_vec", "format_modulus", "_num", "_g"}
    for path in PACKAGE.rglob("*.py"):
        if path.name == "formatting.py":
            continue
        found = _local_functions(ast.parse(path.read_text())) & copies
        assert not found, f"{path.relative_to(PACKAGE)} defines its own {sorted(found)}"


def test_format_imports_nothing_of_ours():
    tree = ast.parse((PACKAGE / "formatting.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            assert node.module == "__future__", node.module
        elif isinstance(node, ast.Import):
            assert all(a.name in ("json", "math") for a in node.names)
