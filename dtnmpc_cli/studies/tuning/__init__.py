"""Tuning to specs: search the controller tuning that meets settling, overshoot and |u| specs.

Among the tunings whose closed loop meets every given spec (settling time,
overshoot, max |u|; a spec left out is not constrained) and whose sampled-data
loop is stable at the reference (:func:`~dtnmpc_cli.stability.local_stability`,
"not decided" does not count), the search returns the one of least IAE. Every
candidate is one lane of the batch simulator, on a law compiled once with the
tuning as extra arguments; a plant of m >= 1 outputs is searched by one path (one
output is the 1-channel case).

The package, one job per module:

- :mod:`.specs` the specs and how metrics are judged against them (worst-case columns);
- :mod:`.spaces` the candidates and the search space of each law (unit cube -> tuning);
- :mod:`.laws` what the search does for each registered law, keyed by the registry;
- :mod:`.study` the search of one controller (screen, refine, pick; the memory plan of its lanes);
- :mod:`.results` the result records and the metrics as ``simulate --json`` reports them;
- :mod:`.search` the entry points :func:`tune` and :func:`tune_plant`;
- :mod:`.tuned_file` the plant file with the tuned tables.
"""

# the constants (SPEC_KEYS, DEFAULT_BUDGET, ...) are documented in their modules; importable here as before
from .laws import current_candidate
from .results import TuneOutcome, TuneResult
from .search import DEFAULT_BUDGET as DEFAULT_BUDGET
from .search import DEFAULT_SEED as DEFAULT_SEED
from .search import tune, tune_plant
from .spaces import Candidate, dtnmpc_candidate, flc_candidate
from .specs import SPEC_KEYS as SPEC_KEYS
from .specs import Specs, spec_warnings, worst_case, worst_case_metrics
from .study import REFINE_ROUNDS as REFINE_ROUNDS
from .study import SCREEN_FRACTION as SCREEN_FRACTION
from .study import TuningStudy, plan_lanes
from .tuned_file import tuned_file_text, tuned_plant

__all__ = ["Specs", "Candidate", "TuneResult", "TuneOutcome", "TuningStudy", "tune", "tune_plant",
           "tuned_file_text", "tuned_plant", "spec_warnings", "current_candidate", "dtnmpc_candidate",
           "flc_candidate", "worst_case", "worst_case_metrics", "plan_lanes"]
