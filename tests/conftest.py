"""Shared fixtures: the shipped plants and a known-good plant text to mutate."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PLANTS_DIR = ROOT / "plants"
SHIPPED = sorted(p.name for p in PLANTS_DIR.glob("*.toml"))

GOOD = '''
name = "test-plant"
[parameters]
k = 2.0
c = "k/2"
[model]
states = ["x1", "x2"]
input = "u"
f = ["x2", "-k*x1 - x2"]
g = ["0", "c"]
h = "x1"
[simulation]
dt = 0.01
t_final = 2.0
x0 = [1.0, 0.0]
reference = 0.0
[controllers.dtnmpc]
Ty = 0.5
lambda = 0.01
kh = 10
Rbar = 0.1
[controllers.flc]
gains = [4.0, 4.0]
'''


@pytest.fixture
def plants_dir() -> Path:
    return PLANTS_DIR


@pytest.fixture
def write_plant(tmp_path):
    """Write plant text to a file and return its path."""
    def _write(text: str | bytes, name: str = "plant.toml") -> Path:
        p = tmp_path / name
        if isinstance(text, bytes):
            p.write_bytes(text)
        else:
            p.write_text(text)
        return p
    return _write


#: A known-good square plant of two inputs (two decoupled double integrators, coupled in g).
MIMO_GOOD = '''
name = "test-mimo"
[parameters]
k = 2.0
[model]
states = ["x1", "x2", "x3", "x4"]
inputs = ["u1", "u2"]
f = ["x2", "-k*x1", "x4", "-x3"]
g = [["0", "0"], ["1", "0.5"], ["0", "0"], ["0", "1"]]
h = ["x1", "x3"]
[simulation]
dt = 0.01
t_final = 2.0
x0 = [1.0, 0.0, 0.5, 0.0]
reference = [0.0, 0.2]
u_min = [-10.0, -10.0]
u_max = 10.0
[controllers.dtnmpc]
Ty = [0.5, 0.5]
lambda = 0.01
kh = 10
Rbar = 0.1
[controllers.flc]
gains = [[4.0, 4.0], [4.0, 4.0]]
'''
