"""Marginal cost of one closed-loop step: pendulum, DT-NMPC, backward Euler.

Run: python benchmarks/bench_step.py [--repeat N]

Whole-process runs of `dtnmpc simulate plants/pendulum.toml --controller dtnmpc`
with two lengths (t_final 10 s and 1000 s, dt = 0.01: 1000 and 100000 steps);
the marginal cost per step is the difference of the median times over the
difference of steps, so start-up and compile costs cancel (the long run is long
enough that start-up noise of +-0.1 s is small against it). A straightforward
loop (lambdify to numpy, scipy.optimize.fsolve per backward-Euler step) is
measured the same way in the same run as the baseline, with 10 s and 100 s
runs. Target: <= 15 us per step.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

NAIVE = r'''
import sys, numpy as np, sympy as sp
from scipy.optimize import fsolve
T = float(sys.argv[1]); dt = 0.01
th, om, u = sp.symbols("theta omega u")
a, b, c = 9.81 / 0.98, 0.099 / (0.104 * 0.98**2), 1 / (0.104 * 0.98**2)
F = sp.lambdify([th, om, u], [om, -a * sp.sin(th) - b * om + c * u], "numpy")
Ty = np.array([1, 0.6, 0.18]); kh, lam, Rbar = 14, 0.02, 0.1
lie = sp.lambdify([th, om], [th, om, -a * sp.sin(th) - b * om], "numpy")
x = np.array([np.pi, 0.0]); xs = [x]
for k in range(int(round(T / dt))):
    M = np.array(lie(*x)); H = np.array([0, 0, c]); Th = kh * dt * np.outer(Ty, Ty)
    uk = -(H @ Th @ M) / (H @ Th @ H + lam * kh * Rbar)
    x = fsolve(lambda z: z - x - dt * np.array(F(z[0], z[1], uk)), x, xtol=1e-10)
    xs.append(x)
print(xs[-1])
'''


def wall(cmd: list[str]) -> float:
    start = time.perf_counter()
    out = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    if out.returncode not in (0,):
        raise SystemExit(f"{' '.join(cmd)} failed: {out.stderr.decode()[-500:]}")
    return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    py = sys.executable

    def ours(T):
        return [py, "-m", "dtnmpc_cli", "simulate", "plants/pendulum.toml", "--controller", "dtnmpc",
                "--t-final", str(T), "--json"]

    def naive(T):
        return [py, "-c", NAIVE, str(T)]

    results = {}
    for name, make, short, long_ in (("dtnmpc", ours, 10.0, 1000.0),
                                     ("naive lambdify+fsolve", naive, 10.0, 100.0)):
        steps = (long_ - short) / 0.01
        wall(make(short))
        a, b = [], []
        for _ in range(args.repeat):
            a.append(wall(make(short)))
            b.append(wall(make(long_)))
        marginal = (statistics.median(b) - statistics.median(a)) / steps
        results[name] = marginal
        print(f"{name:24s}: t_final {short:g} s median {statistics.median(a):.3f} s, "
              f"t_final {long_:g} s median {statistics.median(b):.3f} s -> "
              f"{marginal * 1e6:6.2f} us per step")
    r = results["naive lambdify+fsolve"] / results["dtnmpc"]
    print(f"speed-up over the straightforward loop: {r:.1f}x   target: dtnmpc <= 15 us per step")


if __name__ == "__main__":
    main()
