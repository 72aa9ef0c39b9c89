"""Candidate loops per second of `dtnmpc tune` against looping the single-run simulator.

Run: python benchmarks/bench_tune.py [--budget N]

One search (flexible joint, paper weighting, docs/tune.md's first target:
settling <= 3 s, overshoot <= 0.5 %, |u| <= 75 V) of N candidate loops of
1000 steps each (dt = 0.01 s, t_final = 10 s), timed end to end (compiling
the parametric law, screening, refining, the stability checks and the Pareto
set included). Baseline, in the same run: the single-run simulator looped over
candidates with the same law (compiled once). Target: N >= 2000 in <= 60 s on
one core.

Then the checks on the plant (docs/tune.md): the same search alone against the
verification of its answer and of every Pareto point with rk45, timed in the
same run; target: at most 30 % of the search.
"""

from __future__ import annotations

import argparse
import itertools
import time

from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.controllers import design_dtnmpc
from dtnmpc_cli.pipeline import load_plant
from dtnmpc_cli.plants import shipped_plant
from dtnmpc_cli.simulate import simulate
from dtnmpc_cli.studies.tuning import Specs, TuningStudy, dtnmpc_candidate, tune
from dtnmpc_cli.studies.tuning.search import prepare_study
from dtnmpc_cli.studies.tuning.verification import MAX_VERIFIED, verify_many


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--budget", type=int, default=2000)
    ap.add_argument("--loop", type=int, default=40, help="candidates of the single-run baseline")
    args = ap.parse_args()
    plant, plant_settings = load_plant(shipped_plant("flexible_joint.toml"))
    steps = int(round(plant_settings.simulation.t_final / plant_settings.simulation.dt))

    t0 = time.perf_counter()
    r = tune(plant, plant_settings, "dtnmpc", Specs(3.0, 0.5, 75.0), budget=args.budget, seed=0)
    el = time.perf_counter() - t0
    rate = r.evaluated / el
    print(f"tune search : {r.evaluated} loops x {steps} steps in {el:7.2f} s  = {rate:8.1f} loops/s "
          f"(feasible: {r.feasible}, {r.tuning})")

    a = analyse(plant, plant_settings)
    base = design_dtnmpc(a, dt=0.01, parametric=True)
    cands = [dtnmpc_candidate(0.5 + 0.01 * i, 0.002, 33, 0.03, "paper", None, 3, 0.01) for i in range(args.loop)]
    simulate(plant, base.with_tuning_values(cands[0].values), t_final=0.1)  # compile once
    t0 = time.perf_counter()
    for c in cands:
        simulate(plant, base.with_tuning_values(c.values))
    el_loop = time.perf_counter() - t0
    loop_rate = args.loop / el_loop
    print(f"single runs : {args.loop} loops x {steps} steps in {el_loop:7.2f} s  = {loop_rate:8.1f} loops/s")

    study = TuningStudy(plant, a, "dtnmpc", Specs())
    big = [dtnmpc_candidate(0.5 + 1e-4 * i, 0.002, 33, 0.03, "paper", None, 3, 0.01) for i in range(args.budget)]
    t0 = time.perf_counter()
    study.evaluate(big)
    el_b = time.perf_counter() - t0
    print(f"batch only  : {args.budget} loops in {el_b:7.2f} s  = {args.budget / el_b:8.1f} loops/s")
    print(f"speed-up of the whole search over looping single runs: {rate / loop_rate:.1f}x; "
          f"target {'met' if r.evaluated >= 2000 and el <= 60 else 'NOT met'} (>= 2000 loops in <= 60 s)")

    # the checks on the plant against the search alone, same run: the search as it ran before them
    # (screen, refine, pick the least-IAE stable candidate, its Pareto set), then the verification of
    # the answer and of every Pareto point with rk45
    specs = Specs(3.0, 0.5, 75.0)
    t0 = time.perf_counter()
    bare, current = prepare_study(plant, plant_settings, "dtnmpc", specs)
    bare.run(args.budget, 0, extra=[current])
    best, _ = bare.best_eligible()
    front = bare.pareto(best)
    el_search = time.perf_counter() - t0
    t0 = time.perf_counter()
    # as tune does: the first feasible candidates and every Pareto point, one rk45 batch
    order = list(itertools.islice(bare.feasible_order(), MAX_VERIFIED))
    verify_many(bare, order + front)
    el_verify = time.perf_counter() - t0
    share = el_verify / el_search
    print(f"search alone: {el_search:7.2f} s; verification ({len(order)} candidates + {len(front)} Pareto "
          f"points, rk45): "
          f"{el_verify:7.2f} s = {100 * share:.0f} % of the search; target <= 30 %: "
          f"{'met' if share <= 0.3 else 'NOT met'}")


if __name__ == "__main__":
    main()
