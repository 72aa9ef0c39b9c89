"""Whole-process time of `dtnmpc check plants/pendulum.toml` against importing sympy, numpy, scipy.

Run: python benchmarks/bench_check.py [--repeat N]

Both are measured in the same run, alternating, so machine noise hits both alike;
the figure of merit is the ratio of medians (target <= 2).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def wall(cmd: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(cmd, check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
    return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--plant", default="plants/pendulum.toml")
    args = ap.parse_args()
    py = sys.executable
    baseline = [py, "-c", "import sympy, numpy, scipy, scipy.optimize, scipy.signal"]
    check = [py, "-m", "dtnmpc_cli", "check", args.plant]
    wall(baseline), wall(check)  # warm the file cache
    base_t, check_t = [], []
    for _ in range(args.repeat):
        base_t.append(wall(baseline))
        check_t.append(wall(check))
    b, c = statistics.median(base_t), statistics.median(check_t)
    print(f"import sympy+numpy+scipy : median {b * 1000:7.1f} ms  (min {min(base_t) * 1000:.1f})")
    print(f"dtnmpc check {args.plant}: median {c * 1000:7.1f} ms  (min {min(check_t) * 1000:.1f})")
    print(f"ratio (median)           : {c / b:.2f}   target <= 2")


if __name__ == "__main__":
    main()
