"""The tuned plant file: the original text with the tuned controller tables, everything else kept."""

from __future__ import annotations

from collections.abc import Sequence

from ...loader import spec_from_text
from ...settings import LoadedPlant
from ...setup import plant_from_spec
from .laws import law_search
from .results import TuneOutcome, TuneResult
from .specs import SPEC_KEYS, Specs

__all__ = ["tuned_file_text", "tuned_plant", "tuned_comment"]

#: How the header comment names each spec (the unit of max |u| is the input's).
_SPEC_WORDS = {"settling_time_s": ("settling time", "s"), "overshoot_pct": ("overshoot", "%"),
               "u_max_abs": ("max |u|", "")}


def tuned_comment(result: TuneResult, specs: Specs | None = None, unit_u: str = "") -> str:
    """The comment a written ``[controllers.NAME]`` header carries: by ``dtnmpc tune``, to which specs, and
    whether the tuning meets them (the nearest tuning of an infeasible search is written too).

    Parameters
    ----------
    result : TuneResult
    specs : Specs, optional
        The specs searched for (left out: the comment names none).
    unit_u : str
        The unit of max |u| ("" when not known).
    """
    parts = []
    for key in SPEC_KEYS:
        limit = None if specs is None else getattr(specs, key)
        if limit is None:
            continue
        word, unit = _SPEC_WORDS[key]
        unit = unit_u if key == "u_max_abs" else unit
        parts.append(f"{word} <= {limit:g}" + (f" {unit}" if unit else ""))
    text = "# written by dtnmpc tune"
    if specs is not None:
        text += ": " + (", ".join(parts) if parts else "no specs")
        text += "" if result.feasible else " (nearest tuning: misses them)"
    elif not result.feasible:
        text += " (nearest tuning: misses the specs)"
    return text


def _input_unit(doc) -> str:
    """The unit of u in the file's ``[model]`` (its inputs' common one; "" when not given or they differ)."""
    try:
        model = doc["model"]
        names = model["inputs"] if "inputs" in model else [model["input"]]
        units = model.get("units", {})
        found = {str(units.get(str(n), "")) for n in names}
    except (KeyError, TypeError, AttributeError):
        return ""
    return found.pop() if len(found) == 1 else ""


def tuned_file_text(text: str, results: Sequence[TuneResult], specs: Specs | None = None) -> str:
    """The plant file's text with the tuned controller tables; everything else unchanged.

    The header of each table written carries a comment saying so (:func:`tuned_comment`), in place of the
    comment it had on its line (e.g. ``# the paper's tuning``), aligned where that one was; every other
    comment and key of the file is kept.

    Parameters
    ----------
    text : str
        The original file.
    results : sequence of TuneResult
        Those with a tuning are written.
    specs : Specs, optional
        The specs of the search, named in the comment.

    Returns
    -------
    str
    """
    import tomlkit  # lazy: only a run that writes the file needs it, the others save its start-up
    doc = tomlkit.parse(text)
    unit_u = _input_unit(doc)
    for r in results:
        if r.tuning is None:
            continue
        table = doc["controllers"][r.controller]
        law_search(r.controller).write(table, r.tuning)
        trivia = getattr(table, "trivia", None)
        if trivia is not None:  # a [controllers.NAME] table (an inline table has no header line)
            trivia.comment_ws = trivia.comment_ws or "  "
            trivia.comment = tuned_comment(r, specs, unit_u)
    return tomlkit.dumps(doc)


def tuned_plant(source_text: str, file: str, outcome: TuneOutcome) -> LoadedPlant:
    """The plant and settings of the tuned file (validated as ``simulate`` would read it)."""
    text = tuned_file_text(source_text, outcome.results, outcome.specs)
    return plant_from_spec(spec_from_text(text, file), file)
