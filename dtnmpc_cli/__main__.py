"""``python -m dtnmpc_cli``: the same as the ``dtnmpc`` command."""

from .cli import main

main()
