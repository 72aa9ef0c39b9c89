"""Shared fixtures and helpers: the shipped plants, plant texts to mutate, building a plant from
text, the README's command table, and watching worker processes."""

from __future__ import annotations

import os

# One BLAS thread: the suite's linear algebra is on tiny matrices, where OpenBLAS's thread start-up
# costs more than the work (10-20x on a loaded 2-core machine). Set before numpy is first imported;
# worker processes and subprocesses inherit it. An explicit setting in the environment wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import re
import time
import tomllib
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


#: x' = x^2 with the input limited to 1e-6: backward Euler's z - x0 - dt z^2 = 0 has no real root
#: when 4 dt x0 > 1 (replace X0 by the initial state).
NO_ROOT = '''
name = "no-root"
[model]
states = ["x"]
input = "u"
f = ["x**2"]
g = ["1"]
h = "x"
[simulation]
dt = 0.5
t_final = 5.0
x0 = [X0]
reference = 0.0
u_min = -0.000001
u_max = 0.000001
[controllers.flc]
gains = [1.0]
'''

#: A plant whose reference equilibrium may lie on the singular set: format with g, h, w and gains.
ON_SET = '''
name = "on-singular-set"
[model]
states = ["x1", "x2"]
input = "u"
f = ["x2", "-x1 - x2"]
g = {g}
h = "{h}"
[simulation]
dt = 0.01
t_final = 2.0
x0 = [1.0, 0.5]
reference = {w}
[controllers.dtnmpc]
Ty = 0.5
lambda = 0.01
kh = 10
Rbar = 0.1
[controllers.flc]
gains = {gains}
'''

#: The model of a linear square plant: y1 = x1 of relative degree 2, y2 = x3 of relative
#: degree 1, A = [[1, 0.3], [0.5, 1]] (the MIMO law and simulation tests add their tables).
LINEAR_MIMO_MODEL = '''
name = "linear-mimo"
[model]
states = ["x1", "x2", "x3"]
inputs = ["u1", "u2"]
f = ["x2", "-x1 - 0.5*x2 + 0.2*x3", "-2*x3"]
g = [["0", "0"], ["1", "0.3"], ["0.5", "1"]]
h = ["x1", "x3"]
'''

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


def plant_from_text(text: str):
    """The symbolic plant of a plant file's text (validated as a file is)."""
    from dtnmpc_cli.loader import spec_from_mapping
    from dtnmpc_cli.setup import plant_from_spec
    return plant_from_spec(spec_from_mapping(tomllib.loads(text)))


def readme_commands() -> list[str]:
    """The commands of the README's command table (`dtnmpc NAME ...` rows; options skipped)."""
    names = []
    for line in (ROOT / "README.md").read_text(encoding="utf-8").splitlines():
        m = re.match(r"\| `dtnmpc ([a-z][a-z-]*)\b", line)
        if m and m.group(1) not in names:
            names.append(m.group(1))
    return names


# --- processes (Linux /proc) ---------------------------------------------------------------------

def children_of(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(entry))
    return out


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def wait_for_workers(proc, n=2, timeout=60.0) -> list[int]:
    """The pids of ``n`` multiprocessing workers of ``proc``, once they have started."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        kids = [k for k in children_of(proc.pid) if _is_worker(k)]
        if len(kids) >= n:
            return kids
        time.sleep(0.2)
    raise AssertionError("workers did not start")


def _is_worker(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            cmd = fh.read()
    except OSError:
        return False
    return b"spawn_main" in cmd
