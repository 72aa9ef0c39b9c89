"""Studies: many closed-loop runs of one plant, and the places they run.

- :mod:`.executor` this process, N local processes or a Dask cluster;
- :mod:`.cache` the per-process plant and law cache every study's workers share;
- :mod:`.montecarlo` robustness under uncertain parameters;
- :mod:`.tuning` the search of a tuning meeting specs;
- :mod:`.basin` region-of-attraction maps.

What a study shows or writes lives in :mod:`dtnmpc_cli.output`; the paper's tables beside
the measured values (:mod:`dtnmpc_cli.reproduce`) run the front door, so they sit above it.
"""

__all__: list[str] = []
