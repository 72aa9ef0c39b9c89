"""Time of a 101 x 101 region-of-attraction map of the pendulum, per controller, on one core.

Run: python benchmarks/bench_basin.py [--count 101] [--sample 100]

Maps theta in [-pi, pi] x omega in [-8, 8] (10 201 cells, 1000 steps each) with
:func:`dtnmpc_cli.studies.basin.basin_map` in this process, one controller at a time,
and, in the same run, the single-run simulator looped over a random sample of
the same cells as the baseline (its time extrapolated to the whole grid).
Target: at most 10 s per controller.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.pipeline import design, load_plant
from dtnmpc_cli.plants import shipped_plant
from dtnmpc_cli.simulate import simulate
from dtnmpc_cli.studies.basin import basin_map

TARGET_S = 10.0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=101, help="values per axis")
    ap.add_argument("--sample", type=int, default=100, help="cells of the single-run baseline")
    args = ap.parse_args()
    path = shipped_plant("pendulum.toml")
    grid = [f"theta=-pi:pi:{args.count}", f"omega=-8:8:{args.count}"]
    plant, plant_settings = load_plant(path)
    analysis = analyse(plant, plant_settings)
    basin_map(path, ["theta=0:1:2"], t_final=0.1)  # compile once
    cells = args.count ** 2
    steps = int(round(plant_settings.simulation.t_final / plant_settings.simulation.dt))
    rng = np.random.default_rng(0)
    verdicts = []
    for controller in ("dtnmpc", "flc"):
        t0 = time.perf_counter()
        m = basin_map(path, grid, controller)
        el = time.perf_counter() - t0
        law = design(analysis, controller)
        X0 = m.cell_states()[rng.choice(cells, size=args.sample, replace=False)]
        simulate(plant, law, x0=X0[0], t_final=0.1)
        t0 = time.perf_counter()
        for x0 in X0:
            simulate(plant, law, x0=x0)
        loop = (time.perf_counter() - t0) / args.sample * cells
        ok = el <= TARGET_S
        verdicts.append(ok)
        sh = m.results[0].shares()
        print(f"{controller:6s}: basin_map {cells} cells x {steps} steps: {el:7.2f} s "
              f"({cells * steps / el / 1e6:5.2f} M cell-steps/s); single-run loop over {args.sample} cells, "
              f"extrapolated: {loop:7.1f} s; speed-up {loop / el:5.1f}x; settled {sh['settled']:.1%}; "
              f"target <= {TARGET_S:g} s: {'met' if ok else 'NOT met'}")
    print("all targets met" if all(verdicts) else "a target was NOT met")


if __name__ == "__main__":
    main()
