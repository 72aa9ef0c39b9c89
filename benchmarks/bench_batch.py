"""Scenario-steps per second of the batch simulator: pendulum, DT-NMPC, backward Euler.

Run: python benchmarks/bench_batch.py [--steps K] [--only backward-euler|rk45]

Measures N = 1, 100 and 10000 scenarios (one core), and, in the same run, the
single-run simulator looped over scenarios as the baseline. Target: at least
2 million scenario-steps per second at N = 10000. Also measures a whole
``run_montecarlo`` study of N = 10000 in this process (drawing, chunking,
metrics and aggregation included), against the bare batch figure of the same run.

rk45: the lanes (scipy's RK45 on all lanes at once, :mod:`dtnmpc_cli.ode_lanes`) at
N = 100 and 1000 against the one-by-one path they replace (one single-run ``simulate``
with solve_ivp per scenario, 100 scenarios), in the same run, with the speed-up.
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
    ap.add_argument("--only", choices=("backward-euler", "rk45"), help="measure one integrator only")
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

    if args.only != "backward-euler":
        rk45(plant, plant_settings, law, params, T, args.steps)
    if args.only == "rk45":
        return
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


def rk45(plant, plant_settings, law, params, T: float, steps: int) -> None:
    """rk45 lanes at N = 100 and 1000 against the one-by-one path (single runs), same run."""
    settings = simulation_settings(plant_settings, t_final=T, integrator="rk45")
    short = simulation_settings(plant_settings, t_final=0.1, integrator="rk45")
    simulate_batch(plant, law, params(10), simulation=short)  # compile once
    n_loop = 100
    P = params(n_loop)
    simulate(plant, law, simulation=short, parameter_values=P[0])
    el = best_of(lambda: [simulate(plant, law, simulation=settings, parameter_values=P[i]) for i in range(n_loop)], 1)
    loop_rate = n_loop * steps / el
    print(f"rk45 one by one (single runs), {n_loop} scenarios: {el:8.3f} s  "
          f"{loop_rate / 1e3:8.1f} k scenario-steps/s  ({el / n_loop * 1e3:.1f} ms per run)")
    for N in (100, 1000):
        P = params(N)
        el = best_of(lambda P=P: simulate_batch(plant, law, P, simulation=settings), 3 if N < 1000 else 2)
        rate = N * steps / el
        print(f"rk45 lanes N = {N:5d}: {el:8.3f} s  {rate / 1e3:8.1f} k scenario-steps/s  "
              f"speed-up over one by one: {rate / loop_rate:.1f}x")


if __name__ == "__main__":
    main()
