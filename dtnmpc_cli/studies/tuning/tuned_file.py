"""The tuned plant file: the original text with the tuned controller tables, everything else kept."""

from __future__ import annotations

from collections.abc import Sequence

from ...loader import spec_from_text
from ...settings import LoadedPlant
from ...setup import plant_from_spec
from .laws import law_search
from .results import TuneOutcome, TuneResult

__all__ = ["tuned_file_text", "tuned_plant"]


def tuned_file_text(text: str, results: Sequence[TuneResult]) -> str:
    """The plant file's text with the tuned controller tables; everything else unchanged.

    Parameters
    ----------
    text : str
        The original file.
    results : sequence of TuneResult
        Those with a tuning are written.

    Returns
    -------
    str
    """
    import tomlkit  # lazy: only a run that writes the file needs it, the others save its start-up
    doc = tomlkit.parse(text)
    for r in results:
        if r.tuning is None:
            continue
        law_search(r.controller).write(doc["controllers"][r.controller], r.tuning)
    return tomlkit.dumps(doc)


def tuned_plant(source_text: str, file: str, outcome: TuneOutcome) -> LoadedPlant:
    """The plant and settings of the tuned file (validated as ``simulate`` would read it)."""
    text = tuned_file_text(source_text, outcome.results)
    return plant_from_spec(spec_from_text(text, file), file)
