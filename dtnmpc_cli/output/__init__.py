"""The output layer: everything a command shows or writes, and nothing it computes.

- :mod:`.documents` every ``--json`` document and :func:`~.documents.dumps`;
- :mod:`.console` the rich renderables (tables, derivations) of every command;
- :mod:`.tables` CSV and Markdown text;
- :mod:`.writers` what each command writes into ``--out``;
- :mod:`.files` atomic writers and the check of an output folder;
- :mod:`.plotting`, :mod:`.basin_plots` the figures (matplotlib, imported on use).

The modules here are given results (:mod:`dtnmpc_cli.pipeline`'s and the
studies'), import their types for annotations only, and never run a design or
a simulation. Numbers are formatted by :mod:`dtnmpc_cli.formatting`, which lives
below every layer (the simulation layers' messages use it too).

Importing this package imports nothing else.
"""

__all__: list[str] = []
