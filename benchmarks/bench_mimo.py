"""Cost of one closed-loop step of a square MIMO plant: the two-link arm (n = 4, m = 2).

Run: python benchmarks/bench_mimo.py [--repeat N]

In one process, after a warm-up run that compiles everything, the two-link arm
is simulated with each controller for t_final = 5 s and 50 s (dt = 0.01 s, backward
Euler: 500 and 5000 steps); the marginal cost per step is the difference of the
median times over the difference of steps, so compile and set-up costs cancel.
The single-input pendulum (DT-NMPC, backward Euler) is measured the same way in
the same run, as the baseline of this machine at this moment.

Target (issue "Square MIMO plants"): at most 40 us per step for the two-link arm.

The batch simulator is measured too (``--batch-steps K``, default 200): N = 10 000
two-link arms (m2 within +-20 %) for K steps, one core, as scenario-steps per second
(target >= 1 M/s), against the single-input pendulum batch (DT-NMPC, N = 10 000,
the ``bench_batch.py`` figure) of the same run as the baseline.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.batch import simulate_batch
from dtnmpc_cli.controllers import design
from dtnmpc_cli.pipeline import load_plant, simulation_settings
from dtnmpc_cli.simulate import simulate

TARGET_US = 40.0
#: Scenario-steps per second of the batch simulator at N = 10 000 on the two-link arm.
TARGET_BATCH_RATE = 1e6
BATCH_N = 10_000


def batch_rate(plant, law, name: str, steps: int, repeat: int) -> float:
    """Scenario-steps per second of ``BATCH_N`` scenarios (``name`` varied +-20 %) over ``steps`` steps."""
    rng = np.random.default_rng(0)
    i = plant.parameter_names.index(name)
    vals = plant.parameter_values[i] * (1 + 0.2 * rng.uniform(-1, 1, BATCH_N))
    P = np.column_stack([np.broadcast_to(np.asarray(c, float), (BATCH_N,))
                         for c in plant.parameter_vector({name: vals})])
    dt = float(law.settings.simulation.dt)
    simulate_batch(plant, law, P[:10], simulation=simulation_settings(law.settings, t_final=2 * dt))  # compile
    settings = simulation_settings(law.settings, t_final=steps * dt)
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        b = simulate_batch(plant, law, P, simulation=settings)
        best = min(best, time.process_time() - t0)
    failed = int((b.status != 0).sum())
    if failed:
        print(f"  ({plant.name} {law.name}: {failed} of {BATCH_N} runs failed)")
    return BATCH_N * steps / best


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
    steps = (long_ - short) / float(law.settings.simulation.dt)
    return (statistics.median(times[long_]) - statistics.median(times[short])) / steps


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--batch-steps", type=int, default=200, help="steps of the N = 10 000 batch runs")
    args = ap.parse_args()
    pend, pend_settings = load_plant("pendulum")
    base = per_step(pend, design(analyse(pend, pend_settings), "dtnmpc"), args.repeat)
    print(f"baseline: pendulum (n = 2, m = 1), DT-NMPC: {base * 1e6:.2f} us per step")
    arm, arm_settings = load_plant("two_link_arm")
    a = analyse(arm, arm_settings)
    for name in ("dtnmpc", "flc"):
        cost = per_step(arm, design(a, name), args.repeat)
        verdict = "meets" if cost * 1e6 <= TARGET_US else "misses"
        print(f"two-link arm (n = 4, m = 2), {name}: {cost * 1e6:.2f} us per step "
              f"({cost / base:.1f} x the baseline; {verdict} the {TARGET_US:g} us target)")
    repeat = max(1, min(args.repeat, 2))
    siso = batch_rate(pend, design(analyse(pend, pend_settings), "dtnmpc"), "m", args.batch_steps, repeat)
    print(f"batch baseline: pendulum, DT-NMPC, N = {BATCH_N}: {siso / 1e6:.3f} M scenario-steps/s")
    for name in ("dtnmpc", "flc"):
        rate = batch_rate(arm, design(a, name), "m2", args.batch_steps, repeat)
        verdict = "meets" if rate >= TARGET_BATCH_RATE else "misses"
        print(f"batch two-link arm, {name}, N = {BATCH_N}: {rate / 1e6:.3f} M scenario-steps/s "
              f"({rate / siso:.2f} x the pendulum batch; {verdict} the {TARGET_BATCH_RATE / 1e6:g} M/s target)")


if __name__ == "__main__":
    main()
