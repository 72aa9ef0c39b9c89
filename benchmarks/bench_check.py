"""Whole-process time of `dtnmpc check` and `dtnmpc simulate` against importing what a check needs.

Run: python benchmarks/bench_check.py [--repeat N] [--plant FILE] [--python PY] [--compare PY ...]

The baseline is a bare interpreter importing sympy, numpy and scipy.optimize,
the libraries a check cannot do without (the analysis is symbolic, the
equilibrium and stability steps use scipy.optimize). Everything else `check`
spends is the tool's own start-up and work: typer, pydantic and rich, the
plant's validation and analysis, the design and linearisation of both laws
and printing the table. `simulate` adds the two closed-loop runs. All are
measured in the same run, alternating round by round, so machine noise hits
them alike; the figure of merit is the ratio of medians (target <= 1.5). The
median of the per-round ratios (each command over the baseline run just
before it) is printed too: it is less sensitive to load that drifts during
the run.

Every command runs as a user's shell runs an installed tool:

- with bytecode caching on: a PYTHONDONTWRITEBYTECODE in the calling
  environment (some development shells set it) would make every run
  recompile the tool's modules from source, which no installed copy does
  (pip compiles them once). The warm-up run writes the cache.
- from an empty temporary folder, so that each interpreter imports the
  package it has installed, never a checkout that happens to be the current
  folder (``python -m`` puts the current folder first on ``sys.path``); the
  plant is given by its absolute path. The location each interpreter imports
  is printed.

The console entry point pauses the garbage collector during its imports and
freezes what they built before the work starts (``cli._end_startup``), which
makes the libraries' own import cheaper in ``check`` than in the bare
baseline. So that this gain is not mistaken for the tool's own start-up
getting smaller, the same imports with the collector paused are timed too
(``baseline, collector paused``) and each command's ratio to that second
baseline is printed beside the figure of merit.

``--compare PY`` times another interpreter (e.g. the main branch's venv) in
the same rounds, each against its own baseline (its own sympy, numpy, scipy).

Each timed command's exit status is checked: a command that fails (the tool is
not importable by this interpreter, the plant is bad) stops the benchmark with
its stderr and exit status 1, instead of timing a quick failure.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGET = 1.5
BASELINE_CODE = "import sympy, numpy, scipy.optimize"
#: the same imports as the tool's entry point makes them: no collection while they run
BASELINE_PAUSED_CODE = "import gc; gc.disable(); import sympy, numpy, scipy.optimize"


def _env() -> dict:
    return {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def wall(cmd: list[str], cwd: str) -> float:
    """Wall time of one run of ``cmd``; exit loudly when it fails."""
    start = time.perf_counter()
    proc = subprocess.run(cmd, check=False, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=cwd,
                          env=_env())
    elapsed = time.perf_counter() - start
    if proc.returncode != 0:
        sys.stderr.write(f"bench_check: {' '.join(cmd)} exited {proc.returncode}; nothing was measured\n"
                         + proc.stderr.decode(errors="replace")[-2000:])
        raise SystemExit(1)
    return elapsed


def package_location(py: str, cwd: str) -> str:
    """Where ``py`` imports dtnmpc_cli from, run from ``cwd``."""
    proc = subprocess.run([py, "-c", "import dtnmpc_cli, os; print(os.path.dirname(dtnmpc_cli.__file__))"],
                          check=False, capture_output=True, text=True, cwd=cwd, env=_env())
    if proc.returncode != 0:
        sys.stderr.write(f"bench_check: {py} cannot import dtnmpc_cli; nothing was measured\n"
                         + proc.stderr[-2000:])
        raise SystemExit(1)
    return proc.stdout.strip()


def _summary(times: list[float]) -> str:
    q1, _, q3 = statistics.quantiles(times, n=4) if len(times) > 1 else (times[0],) * 3
    return (f"median {statistics.median(times) * 1000:7.1f} ms  min {min(times) * 1000:7.1f}  "
            f"quartiles {q1 * 1000:.0f}-{q3 * 1000:.0f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15, help="Rounds (each runs every command once).")
    ap.add_argument("--plant", default="plants/pendulum.toml",
                    help="Plant file, relative to the checkout or absolute.")
    ap.add_argument("--python", default=sys.executable, help="Interpreter to run the tool with.")
    ap.add_argument("--compare", action="append", default=[], metavar="PY",
                    help="Another interpreter to time in the same rounds (repeatable).")
    args = ap.parse_args()
    plant = Path(args.plant)
    plant = plant if plant.is_absolute() else ROOT / plant
    if not plant.is_file():
        sys.exit(f"bench_check: no plant file {plant}")
    pythons = [args.python, *args.compare]
    commands = {
        "baseline": lambda py: [py, "-c", BASELINE_CODE],
        "paused": lambda py: [py, "-c", BASELINE_PAUSED_CODE],
        "check": lambda py: [py, "-m", "dtnmpc_cli", "check", str(plant)],
        "simulate": lambda py: [py, "-m", "dtnmpc_cli", "simulate", str(plant)],
    }
    with tempfile.TemporaryDirectory(prefix="bench_check-") as cwd:
        for py in pythons:
            print(f"{py}: dtnmpc_cli from {package_location(py, cwd)}")
            for make in commands.values():  # warm the file and bytecode caches; fail early
                wall(make(py), cwd)
        times = {(py, name): [] for py in pythons for name in commands}
        for _ in range(args.repeat):
            for py in pythons:
                for name, make in commands.items():
                    times[py, name].append(wall(make(py), cwd))
    print(f"{args.repeat} rounds; plant {plant}; baseline: python -c {BASELINE_CODE!r}")
    for py in pythons:
        base = times[py, "baseline"]
        print(f"\n{py}")
        paused = times[py, "paused"]
        print(f"  baseline : {_summary(base)}")
        print(f"  baseline, collector paused: {_summary(paused)}")
        for name in ("check", "simulate"):
            t = times[py, name]
            ratio = statistics.median(t) / statistics.median(base)
            paired = statistics.median(c / b for c, b in zip(t, base))
            print(f"  {name:9s}: {_summary(t)}")
            print(f"  {'':9s}  ratio of medians {ratio:.2f} (per-round median {paired:.2f})   "
                  f"target <= {TARGET}   {'met' if ratio <= TARGET else 'NOT MET'}")
            print(f"  {'':9s}  against the paused baseline {statistics.median(t) / statistics.median(paused):.2f}")


if __name__ == "__main__":
    main()
