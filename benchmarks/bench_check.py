"""Whole-process time of `dtnmpc check plants/pendulum.toml` against importing what a check needs.

Run: python benchmarks/bench_check.py [--repeat N] [--plant FILE]

The baseline is a bare interpreter importing sympy, numpy and scipy.optimize,
the libraries a check cannot do without (the analysis is symbolic, the
equilibrium and stability steps use scipy.optimize). Everything else `check`
spends is the tool's own start-up and work. Both are measured in the same run,
alternating, so machine noise hits both alike; the figure of merit is the ratio
of medians (target <= 1.5).

Both run as a user's shell runs them, with bytecode caching on: a
PYTHONDONTWRITEBYTECODE in the calling environment (some development shells
set it) would make every run recompile the tool's modules from source, which
no installed copy does (pip compiles them once). The warm-up run writes the
cache.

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
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGET = 1.5


def wall(cmd: list[str], ok_codes: tuple[int, ...] = (0,)) -> float:
    """Wall time of one run of ``cmd``; exit loudly when it fails."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    start = time.perf_counter()
    proc = subprocess.run(cmd, check=False, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT,
                          env=env)
    elapsed = time.perf_counter() - start
    if proc.returncode not in ok_codes:
        sys.stderr.write(f"bench_check: {' '.join(cmd)} exited {proc.returncode}; nothing was measured\n"
                         + proc.stderr.decode(errors="replace")[-2000:])
        raise SystemExit(1)
    return elapsed


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--plant", default="plants/pendulum.toml")
    ap.add_argument("--python", default=sys.executable, help="Interpreter to run both with.")
    args = ap.parse_args()
    py = args.python
    baseline = [py, "-c", "import sympy, numpy, scipy.optimize"]
    check = [py, "-m", "dtnmpc_cli", "check", args.plant]
    wall(baseline), wall(check)  # warm the file cache; also fails early if either cannot run
    base_t, check_t = [], []
    for _ in range(args.repeat):
        base_t.append(wall(baseline))
        check_t.append(wall(check))
    b, c = statistics.median(base_t), statistics.median(check_t)
    ratio = c / b
    print(f"import sympy+numpy+scipy.optimize: median {b * 1000:7.1f} ms  (min {min(base_t) * 1000:.1f})")
    print(f"dtnmpc check {args.plant}: median {c * 1000:7.1f} ms  (min {min(check_t) * 1000:.1f})")
    print(f"ratio (median)                   : {ratio:.2f}   target <= {TARGET}"
          f"   {'met' if ratio <= TARGET else 'NOT MET'}")


if __name__ == "__main__":
    main()
