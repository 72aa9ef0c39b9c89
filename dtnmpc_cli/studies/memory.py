"""The memory plan of a study of batched runs, shared by ``basin`` and ``tune``.

Both size their chunks with the Monte Carlo memory plan
(:func:`~dtnmpc_cli.studies.montecarlo.plan_memory`) computed without a budget,
then refuse, with a message of their own words, a study whose estimate is above it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..symbolic import SymbolicPlant

__all__ = ["StudyPlan", "study_plan"]


@dataclass(frozen=True)
class StudyPlan:
    """A memory plan and what it was measured against.

    Attributes
    ----------
    plan : MemoryPlan
        :func:`~dtnmpc_cli.studies.montecarlo.plan_memory` with no budget applied.
    steps : int
        Closed-loop steps per run.
    budget_gib : float
        The memory budget, GiB.
    """

    plan: object
    steps: int
    budget_gib: float

    @property
    def over_budget(self) -> bool:
        """Whether the estimate exceeds the budget."""
        return self.plan.total > self.budget_gib * 2 ** 30


def study_plan(plant: SymbolicPlant, runs: int, controllers: int, parameters: int, *,
               t_final: float | None = None, processes: int = 1, chunk_size: int | None = None,
               keep: str | None = None, memory_budget_gib: float | None = None) -> StudyPlan:
    """The memory plan of ``runs`` x ``controllers`` runs of the plant's ``simulation`` steps.

    Parameters
    ----------
    plant : SymbolicPlant
        Its ``simulation.t_final`` (or ``t_final``) and ``dt`` fix the steps per run.
    runs, controllers, parameters : int
        Runs (cells, lanes), controllers, and the per-run numbers counted as parameters.
    t_final : float, optional
    processes : int
        Processes that each hold a chunk.
    chunk_size : int, optional
        The largest chunk (default :data:`~dtnmpc_cli.studies.montecarlo.DEFAULT_CHUNK`).
    keep : {"trajectories", "metrics"}, optional
    memory_budget_gib : float, optional
        Default :data:`~dtnmpc_cli.studies.montecarlo.DEFAULT_MEMORY_BUDGET_GIB`.

    Returns
    -------
    StudyPlan
    """
    from .montecarlo import DEFAULT_CHUNK, DEFAULT_MEMORY_BUDGET_GIB, plan_memory
    budget = DEFAULT_MEMORY_BUDGET_GIB if memory_budget_gib is None else float(memory_budget_gib)
    sim = plant.spec.simulation
    tf = float(sim.t_final if t_final is None else t_final)
    steps = max(1, int(round(tf / float(sim.dt))))
    plan = plan_memory(runs, controllers, steps, parameters, processes=processes,
                       chunk_size=DEFAULT_CHUNK if chunk_size is None else chunk_size,
                       budget_gib=math.inf, keep=keep)
    return StudyPlan(plan, steps, budget)
