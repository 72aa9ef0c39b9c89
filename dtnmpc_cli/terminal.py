"""The terminal side of the command line: lazy consoles, visible text, JSON and path listings.

Everything here writes to the terminal and nothing else; the commands themselves are in
:mod:`dtnmpc_cli.cli`. rich is imported only when something is printed (a ``--json`` run
that warns of nothing never loads it).
"""

from __future__ import annotations

import os
import sys
from typing import TYPE_CHECKING

from .formatting import visible

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress, TaskID

__all__ = ["LazyConsole", "stdout", "stderr", "ProgressBar", "visible", "escape", "print_json", "print_paths"]


class LazyConsole:
    """A rich Console made on first use: a ``--json`` run that prints no warning never imports rich."""

    def __init__(self, **options):
        self._options = options
        self._console: Console | None = None

    def real(self) -> Console:
        """The console itself, made on the first call."""
        if self._console is None:
            from rich.console import Console  # start-up time: rich only when something is printed
            self._console = Console(**self._options)
        return self._console

    def __getattr__(self, name):
        return getattr(self.real(), name)

    # rich's Live and Progress (given console=stderr) enter the console as a context
    def __enter__(self):
        return self.real().__enter__()

    def __exit__(self, *exc):
        return self.real().__exit__(*exc)


# emoji=False: a ":name:" in a file name, unit or value is shown as written, never as an emoji
#: The tables and documents a command prints.
stdout = LazyConsole(highlight=False, soft_wrap=False, emoji=False)
#: Errors, warnings, progress and (with ``--json``) the paths written.
stderr = LazyConsole(stderr=True, highlight=False, emoji=False)


class ProgressBar:
    """A transient progress bar on stderr that appears at the first report, once the input is known to be good.

    Off a terminal it shows nothing (rich would print an empty line when it stops).
    """

    def __init__(self, label: str, unit: str):
        self.label, self.unit = label, unit
        self._bar: tuple[Progress, TaskID] | None = None

    def update(self, done: float, total: float | None) -> None:
        if self._bar is None:
            if not stderr.is_terminal:
                return
            # start-up time: rich's progress bar only when a study reports progress on a terminal
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
            count = ([TextColumn("{task.percentage:>3.0f}%")] if self.unit == "percent"
                     else [MofNCompleteColumn(), TextColumn(self.unit)])
            bar = Progress(TextColumn(self.label), BarColumn(), *count, TimeRemainingColumn(),
                           console=stderr.real(), transient=True)
            self._bar = bar, bar.add_task(self.label, total=total)
            bar.start()
        bar, task = self._bar
        bar.update(task, completed=done, total=total)

    def stop(self) -> None:
        if self._bar is not None:
            self._bar[0].stop()


def escape(text: str) -> str:
    """Text for rich: control characters made visible, then markup escaped."""
    # start-up time: imported when the command runs
    from rich.markup import escape as rich_escape
    return rich_escape(visible(text))


def print_json(doc: dict) -> None:
    """Print a document as JSON on stdout (the one writer, :func:`dtnmpc_cli.formatting.dumps`)."""
    # start-up time: imported when the command runs (the one JSON writer, without numpy)
    from .formatting import dumps
    sys.stdout.write(dumps(doc) + "\n")
    sys.stdout.flush()


def print_paths(paths, to_stderr: bool = False) -> None:
    """Written files, one path per line exactly as written: never wrapped, never read as markup."""
    stream = sys.stderr if to_stderr else sys.stdout
    stream.flush()
    for path in paths:
        # the bytes as written, but a control byte shown as \xHH (a newline would read as two paths)
        raw = os.fsencode(os.fspath(path))
        data = b"".join(bytes([c]) if 32 <= c != 127 else f"\\x{c:02x}".encode() for c in raw) + b"\n"
        buffer = getattr(stream, "buffer", None)
        if buffer is not None:
            buffer.write(data)
            buffer.flush()
        else:
            stream.write(os.fsdecode(data))
    stream.flush()
