"""Cost of one closed-loop step of a square MIMO plant: the two-link arm (n = 4, m = 2).

Run: python benchmarks/bench_mimo.py [--repeat N]

In one process, after a warm-up run that compiles everything, the two-link arm
is simulated with each controller for t_final = 5 s and 50 s (dt = 0.01 s, backward
Euler: 500 and 5000 steps); the marginal cost per step is the difference of the
median times over the difference of steps, so compile and set-up costs cancel.
The single-input pendulum (DT-NMPC, backward Euler) is measured the same way in
the same run, as the baseline of this machine at this moment.

Target (issue "Square MIMO plants"): at most 40 us per step for the two-link arm.
The batch simulator does not take plants of several inputs yet: its target
(N = 10 000, >= 1 M scenario-steps/s) is not measured here.
"""

from __future__ import annotations

import argparse
import statistics
import time

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.controllers import design
from dtnmpc_cli.pipeline import load_plant
from dtnmpc_cli.simulate import simulate

TARGET_US = 40.0


def per_step(plant, law, repeat: int) -> float:
    """Marginal seconds per step (median over ``repeat`` pairs of a short and a long run)."""
    simulate(plant, law, t_final=1.0)  # compile
    short, long_ = 5.0, 50.0
    times = {short: [], long_: []}
    for _ in range(repeat):
        for tf in (short, long_):
            t0 = time.process_time()
            tr = simulate(plant, law, t_final=tf)
            times[tf].append(time.process_time() - t0)
            if tr.status != "ok":
                raise SystemExit(f"{plant.name} {law.name}: the run ended {tr.status}: {tr.message}")
    steps = (long_ - short) / float(plant.spec.simulation.dt)
    return (statistics.median(times[long_]) - statistics.median(times[short])) / steps


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    pend = load_plant("pendulum")
    base = per_step(pend, design(analyse(pend), "dtnmpc"), args.repeat)
    print(f"baseline: pendulum (n = 2, m = 1), DT-NMPC: {base * 1e6:.2f} us per step")
    arm = load_plant("two_link_arm")
    a = analyse(arm)
    for name in ("dtnmpc", "flc"):
        cost = per_step(arm, design(a, name), args.repeat)
        verdict = "meets" if cost * 1e6 <= TARGET_US else "misses"
        print(f"two-link arm (n = 4, m = 2), {name}: {cost * 1e6:.2f} us per step "
              f"({cost / base:.1f} x the baseline; {verdict} the {TARGET_US:g} us target)")


if __name__ == "__main__":
    main()
