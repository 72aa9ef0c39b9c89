"""The output layer: everything a command shows or writes, and nothing it computes.

- :mod:`.format` numbers for people and documents: the one finite-or-None
  helper, the round-off cleaning, the number, vector and complex formatters;
- :mod:`.documents` every ``--json`` document and :func:`~.documents.dumps`;
- :mod:`.console` the rich renderables (tables, derivations) of every command;
- :mod:`.tables` CSV and Markdown text;
- :mod:`.writers` what each command writes into ``--out``;
- :mod:`.files` atomic writers and the check of an output folder;
- :mod:`.plotting`, :mod:`.basin_plots` the figures (matplotlib, imported on use).

Importing this package imports nothing else (the helpers of :mod:`.format` are
used by the simulation layers' messages, which must not pull in rich or
matplotlib).
"""

__all__: list[str] = []
