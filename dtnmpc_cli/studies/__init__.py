"""Studies: many closed-loop runs of one plant, and the places they run.

- :mod:`.executor` this process, N local processes or a Dask cluster;
- :mod:`.cache` the per-process plant and law cache every study's workers share;
- :mod:`.montecarlo` robustness under uncertain parameters;
- :mod:`.tuning` the search of a tuning meeting specs;
- :mod:`.basin` region-of-attraction maps;
- :mod:`.reproduce` the paper's tables beside the measured values.

What a study shows or writes lives in :mod:`dtnmpc_cli.output`.
"""

__all__: list[str] = []
