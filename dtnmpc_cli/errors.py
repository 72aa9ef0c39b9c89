"""The exception family of dtnmpc.

Every error the library raises on purpose derives from :class:`DtnmpcError`.
The CLI translates them into messages and exit codes; nothing else does.
This module imports nothing of ours.
"""

from __future__ import annotations

import re
from collections.abc import Mapping

__all__ = ["DtnmpcError", "SpecError", "ExpressionError", "AnalysisError", "AnalysisRefused", "parameter",
           "name_parameters"]

#: Brackets a parameter's name in a message (see :func:`parameter`).
_MARK = "\x1f"
_MARKED = re.compile(_MARK + r"([A-Za-z_][A-Za-z0-9_]*)" + _MARK)


def parameter(name: str) -> str:
    """A library parameter's name, marked in a message so that a front end can name it its way.

    The library speaks of its parameters (``workers``, ``memory_budget_gib``); the
    command line translates each into its flag (``--workers``, ``--memory-budget``)
    at its edge with :func:`name_parameters`. Unmarked, the text shows the name.
    """
    return f"{_MARK}{name}{_MARK}"


def name_parameters(text: str, names: Mapping[str, str] | None = None) -> str:
    """``text`` with each :func:`parameter` shown as ``names[parameter]`` (default: its own name)."""
    names = names or {}
    return _MARKED.sub(lambda m: names.get(m.group(1), m.group(1)), text)


class DtnmpcError(Exception):
    """Base class of every error dtnmpc raises deliberately."""


class ExpressionError(DtnmpcError, ValueError):
    """An expression in a plant file is malformed, unsafe or unknown.

    The message says what is wrong; the caller adds the key path.
    """


class SpecError(DtnmpcError, ValueError):
    """A plant file (or a command-line value) is bad input.

    Parameters
    ----------
    message : str
        What is wrong and, where possible, what to change.
    file : str, optional
        The file the input came from.
    key : str, optional
        The key path inside the file, for example ``controllers.dtnmpc.kh``.
    line : int, optional
        The line number, for TOML syntax errors.
    """

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None,
                 line: int | None = None):
        self.marked_message, self.marked_key = message, key  # parameters marked (:func:`parameter`)
        self.message = name_parameters(message)
        self.file = file
        self.key = None if key is None else name_parameters(key)
        self.line = line
        super().__init__(self.format())

    def format(self, names: Mapping[str, str] | None = None) -> str:
        """``file:line: key: message``; ``names`` shows each marked parameter its way (a flag)."""
        parts = []
        if self.file:
            parts.append(self.file + (f":{self.line}" if self.line is not None else ""))
        if self.marked_key:
            parts.append(name_parameters(self.marked_key, names))
        parts.append(name_parameters(self.marked_message, names))
        return ": ".join(parts)

    def with_file(self, file: str) -> SpecError:
        """Return a copy of this error that names ``file``."""
        return SpecError(self.marked_message, file=file, key=self.marked_key, line=self.line)


class AnalysisError(DtnmpcError):
    """The plant is valid but cannot be analysed or controlled as asked."""


class AnalysisRefused(AnalysisError):
    """The plant file is valid, but its analysis refuses to design a law (not controllable,
    relative degree not defined at x0): nothing can be simulated.

    Attributes
    ----------
    file : str
        The plant file.
    plant_name : str
        Its ``name``.
    failure : str
        Why, as :attr:`Analysis.failure` says it (without the file).
    """

    def __init__(self, file: str, plant_name: str, failure: str):
        self.file, self.plant_name, self.failure = file, plant_name, failure
        super().__init__(f"{file}: {failure}" if file else failure)
