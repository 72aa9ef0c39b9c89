"""Scenario-steps per second of the batch simulator: pendulum, DT-NMPC, backward Euler.

Run: python benchmarks/bench_batch.py [--steps K]

Measures N = 1, 100 and 10000 scenarios (one core), and, in the same run, the
single-run simulator looped over scenarios as the baseline. Target: at least
2 million scenario-steps per second at N = 10000. Also measures a whole
``run_montecarlo`` study of N = 10000 in this process (drawing, chunking,
metrics and aggregation included), against the bare batch figure of the same run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.batch import simulate_batch
from dtnmpc_cli.controllers import design_dtnmpc
from dtnmpc_cli.pipeline import load_plant, simulation_settings
from dtnmpc_cli.plants import shipped_plant
from dtnmpc_cli.simulate import simulate


def best_of(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000, help="closed-loop steps per scenario (dt = 0.01 s)")
    args = ap.parse_args()
    plant, plant_settings = load_plant(shipped_plant("pendulum.toml"))
    law = design_dtnmpc(analyse(plant, plant_settings))
    T = args.steps * 0.01
    rng = np.random.default_rng(0)
    i_m = plant.parameter_names.index("m")

    def params(N):
        m = plant.parameter_values[i_m] * (1 + 0.2 * rng.uniform(-1, 1, N))
        return np.column_stack([np.broadcast_to(np.asarray(c, float), (N,))
                                for c in plant.parameter_vector({"m": m})])

    simulate_batch(plant, law, params(10), simulation=simulation_settings(plant_settings, t_final=0.1))  # compile once
    settings = simulation_settings(plant_settings, t_final=T)
    rates = {}
    for N in (1, 100, 10000):
        P = params(N)
        el = best_of(lambda P=P: simulate_batch(plant, law, P, simulation=settings), 3 if N < 10000 else 2)
        rates[N] = N * args.steps / el
        print(f"batch   N = {N:6d}: {el:8.3f} s  {rates[N] / 1e6:8.3f} M scenario-steps/s")
    n_loop = 100
    P = params(n_loop)
    simulate(plant, law, parameter_values=P[0], t_final=0.1)
    el = best_of(lambda: [simulate(plant, law, parameter_values=P[i], t_final=T) for i in range(n_loop)], 2)
    loop_rate = n_loop * args.steps / el
    print(f"single-run loop, {n_loop} scenarios: {el:8.3f} s  {loop_rate / 1e6:8.3f} M scenario-steps/s")
    from dtnmpc_cli.loader import read_plant_text
    from dtnmpc_cli.studies.montecarlo import parse_vary, run_montecarlo
    text = read_plant_text(shipped_plant("pendulum.toml"))
    varies = [parse_vary("m", "20%", plant, "m")]
    run_montecarlo(plant, plant_settings, text, ["dtnmpc"], 10, varies, t_final=0.1)  # compile once
    el = best_of(lambda: run_montecarlo(plant, plant_settings, text, ["dtnmpc"], 10000, varies, t_final=T), 1)
    mc_rate = 10000 * args.steps / el
    print(f"run_montecarlo N = 10000 (in process): {el:8.3f} s  {mc_rate / 1e6:8.3f} M scenario-steps/s "
          f"({mc_rate / rates[10000]:.2f} of the bare batch)")
    print(f"speed-up of the batch at N = 10000 over the loop: {rates[10000] / loop_rate:.1f}x   "
          f"target >= 2 M scenario-steps/s at N = 10000: {'met' if rates[10000] >= 2e6 else 'NOT met'}")


if __name__ == "__main__":
    main()
