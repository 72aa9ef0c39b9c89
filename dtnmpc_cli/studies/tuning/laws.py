"""What the tuning search does for each registered law, in one table keyed by the registry.

The registry (:mod:`dtnmpc_cli.controllers`) describes each law; the search needs
a few things more, which only the studies layer may know (the registry cannot
import it): the DT-NMPC weightings a search may cover, the law's search spaces
(:mod:`.spaces`), the file's own tuning as a candidate, the note a result
carries, and how a tuning is written into the plant file's table.
:data:`LAW_SEARCHES` holds them by registry name (a test checks that its keys
are :func:`~dtnmpc_cli.controllers.controller_names`); the search looks a law up
with :func:`law_search` instead of testing for a name.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from ...controllers import controller, file_tuning
from ...controllers.dtnmpc import mimo_tuning_arguments
from ...controllers.flc import channel_gains
from ...controllers.weighting import WEIGHTINGS, describe_error_polynomial, weighting_matrix
from ...errors import SpecError
from ...settings import PlantSettings
from ...symbolic import SymbolicPlant
from .spaces import Candidate, DtnmpcSpace, FlcSpace, SearchSpace, paper_only

__all__ = ["LawSearch", "LAW_SEARCHES", "law_search", "current_candidate"]


@dataclass(frozen=True)
class LawSearch:
    """What the tuning search varies, and writes, for one registered law.

    Attributes
    ----------
    weightings : callable
        ``weightings(plant, settings, weighting) -> tuple of str``: the DT-NMPC weightings searched
        for the ``weighting`` asked (None: the file's), checked; ``()`` for a law without.
    spaces : callable
        ``spaces(plant, analysis, weightings, dt) -> list of SearchSpace``.
    current : callable
        ``current(plant, analysis, dt) -> Candidate``: the file's own tuning.
    note : callable
        ``note(plant, analysis, tuning, dt) -> str``: what the chosen tuning's report adds.
    write : callable
        ``write(table, tuning)``: the tuning written into the file's ``[controllers.NAME]`` table.
    """

    weightings: Callable[[SymbolicPlant, PlantSettings, str | None], tuple[str, ...]]
    spaces: Callable[..., list[SearchSpace]]
    current: Callable[..., Candidate]
    note: Callable[..., str]
    write: Callable[..., None]


# ---- DT-NMPC, law (20)

def _dtnmpc_weightings(plant: SymbolicPlant, settings: PlantSettings, weighting: str | None) -> tuple[str, ...]:
    w = weighting or file_tuning(settings, "dtnmpc").weighting
    if w not in (*WEIGHTINGS, "any"):
        raise SpecError(f"unknown weighting {w!r}; choose paper, integral, derivative or any")
    paper_only(plant, w, from_file=weighting is None)  # the file's own weighting: name the file and the key
    return tuple(WEIGHTINGS) if w == "any" else (w,)


def _dtnmpc_spaces(plant: SymbolicPlant, analysis, weightings: Sequence[str], dt: float) -> list[SearchSpace]:
    return [DtnmpcSpace(plant, analysis, w, dt) for w in weightings]


def _dtnmpc_current(plant: SymbolicPlant, analysis, dt: float) -> Candidate:
    t = file_tuning(analysis.settings, "dtnmpc")
    tuning = {"Ty": t.Ty if not isinstance(t.Ty, (list, tuple)) else list(t.Ty), "lambda": float(t.lambda_),
              "kh": int(t.kh), "Rbar": t.Rbar if not isinstance(t.Rbar, (list, tuple)) else list(t.Rbar),
              "weighting": t.weighting}
    if t.derivative_weights is not None:
        tuning["derivative_weights"] = [float(q) for q in t.derivative_weights]
    return Candidate("dtnmpc", tuning, mimo_tuning_arguments(t, tuple(analysis.relative_degrees), dt, plant))


def _dtnmpc_note(plant: SymbolicPlant, analysis, tuning: dict, dt: float) -> str:
    """The error dynamics at lambda = 0 of the chosen weighting(s), per output for several."""
    taus = tuning["Ty"] if isinstance(tuning["Ty"], (list, tuple)) else [tuning["Ty"]]
    parts = [describe_error_polynomial(weighting_matrix(tuning["weighting"], tau, rho, tuning["kh"], dt,
                                                        tuning.get("derivative_weights")))
             for tau, rho in zip(taus, analysis.relative_degrees)]
    if plant.m == 1:
        return "error dynamics at lambda = 0 (the weighting's target; with lambda the loop's poles differ): " + parts[0]
    return "error dynamics at lambda = 0 (the weighting's target; with lambda the loop's poles differ): " + "; ".join(f"{name}: {part}"
                                                        for name, part in zip(plant.output_names, parts))


def _dtnmpc_write(table, tuning: dict) -> None:
    for key in ("Ty", "lambda", "kh", "Rbar"):
        table[key] = tuning[key]
    if tuning["weighting"] != "paper" or "weighting" in table:
        table["weighting"] = tuning["weighting"]
    if "derivative_weights" in tuning:
        table["derivative_weights"] = [float(q) for q in tuning["derivative_weights"]]
    elif "derivative_weights" in table:
        del table["derivative_weights"]


# ---- FLC, law (5)

def _no_weightings(plant: SymbolicPlant, settings: PlantSettings, weighting: str | None) -> tuple[str, ...]:
    return ()


def _flc_spaces(plant: SymbolicPlant, analysis, weightings: Sequence[str], dt: float) -> list[SearchSpace]:
    return [FlcSpace(plant, analysis, dt)]


def _flc_current(plant: SymbolicPlant, analysis, dt: float) -> Candidate:
    flc = file_tuning(analysis.settings, "flc")
    gains = [float(g) for i, rho in enumerate(analysis.relative_degrees)
             for g in channel_gains(plant, flc, i, rho)[0]]
    tuning = {k: getattr(flc, k) for k in ("gains", "poles", "bessel_settling_time") if getattr(flc, k) is not None}
    return Candidate("flc", tuning, tuple(gains))


def _no_note(plant: SymbolicPlant, analysis, tuning: dict, dt: float) -> str:
    return ""


def _flc_write(table, tuning: dict) -> None:
    for key in ("gains", "poles"):
        if key in table:
            del table[key]
    table["bessel_settling_time"] = tuning["bessel_settling_time"]


#: The search of each registered law, by registry name (the keys are ``controller_names()``).
LAW_SEARCHES: dict[str, LawSearch] = {
    "dtnmpc": LawSearch(_dtnmpc_weightings, _dtnmpc_spaces, _dtnmpc_current, _dtnmpc_note, _dtnmpc_write),
    "flc": LawSearch(_no_weightings, _flc_spaces, _flc_current, _no_note, _flc_write),
}


def law_search(name: str) -> LawSearch:
    """The search of the registered controller ``name``.

    Raises
    ------
    SpecError
        For a name that is not registered (as the registry words it).
    """
    return LAW_SEARCHES[controller(name).name]


def current_candidate(plant: SymbolicPlant, analysis, controller: str, dt: float) -> Candidate:
    """The file's own tuning of ``controller`` as a candidate (the values of its parametric law)."""
    return law_search(controller).current(plant, analysis, dt)
