"""The memory plan of a study: chunks, the metrics-only mode, the estimate against the budget."""

from __future__ import annotations

import pytest
from conftest import PLANTS_DIR

from dtnmpc_cli.errors import SpecError
from dtnmpc_cli.setup import load_plant
from dtnmpc_cli.studies.memory import format_gib, plan_memory, study_plan


def test_memory_plan_bounds_the_chunk_and_refuses_beyond_the_budget():
    # a run of 2e6 steps: with full trajectories one scenario at a time ...
    long = plan_memory(200, 1, 2_000_000, 1, keep="trajectories")
    assert long.chunk == 1 and long.total < 2 * 2 ** 30
    # ... so the default plan runs it metrics-only, all 200 scenarios in one chunk, in bounded memory
    lean = plan_memory(200, 1, 2_000_000, 1)
    assert lean.keep == "metrics" and lean.chunk == 200 and lean.total < 0.5 * 2 ** 30
    assert plan_memory(10_000, 2, 2_000_000, 1).chunk >= 1000  # large lane counts, smaller blocks
    # short runs keep the full trajectories (results unchanged)
    assert plan_memory(10_000, 2, 1000, 3).keep == "trajectories"
    big = plan_memory(10_000_000, 1, 200, 191)  # the largest N with 191 parameters
    assert big.total < 2 * 2 ** 30 and big.per_process * big.processes < 300 * 2 ** 20
    with pytest.raises(SpecError) as info:
        plan_memory(10_000_000, 2, 200, 191, budget_gib=0.5)
    from dtnmpc_cli.cli import FLAGS  # the library names parameters, the command line its flags
    msg = info.value.format(FLAGS)
    assert "needs an estimated" in msg and "0.5 GiB" in msg and "fewer --samples" in msg
    assert "fewer samples" in str(info.value)
    with pytest.raises(SpecError) as info:
        plan_memory(10, 1, 50_000_000, 1)
    assert "shorter --t-final" in info.value.format(FLAGS) and "shorter t_final" in str(info.value)


def test_study_plan_counts_the_file_steps_and_applies_no_budget():
    plant, plant_settings = load_plant(PLANTS_DIR / "pendulum.toml")
    sim = plant_settings.simulation
    sp = study_plan(plant_settings.simulation, 100, 2, 3, memory_budget_gib=1e-6)
    assert sp.steps == round(sim.t_final / sim.dt) and sp.budget_gib == 1e-6 and sp.over_budget
    assert sp.plan.total == plan_memory(100, 2, sp.steps, 3, budget_gib=float("inf")).total
    assert not study_plan(plant_settings.simulation, 100, 2, 3).over_budget
    assert study_plan(plant_settings.simulation, 10, 1, 3, t_final=2 * sim.t_final).steps == 2 * sp.steps


def test_format_gib():
    assert format_gib(1.5 * 2 ** 30) == "1.50 GiB" and format_gib(0) == "0.00 GiB"
