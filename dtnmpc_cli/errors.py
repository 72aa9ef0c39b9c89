"""The exception family of dtnmpc.

Every error the library raises on purpose derives from :class:`DtnmpcError`.
The CLI translates them into messages and exit codes; nothing else does.
This module imports nothing of ours.
"""

from __future__ import annotations

__all__ = ["DtnmpcError", "SpecError", "ExpressionError", "AnalysisError"]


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
        self.message = message
        self.file = file
        self.key = key
        self.line = line
        super().__init__(self.format())

    def format(self) -> str:
        parts = []
        if self.file:
            parts.append(self.file + (f":{self.line}" if self.line is not None else ""))
        if self.key:
            parts.append(self.key)
        parts.append(self.message)
        return ": ".join(parts)

    def with_file(self, file: str) -> "SpecError":
        """Return a copy of this error that names ``file``."""
        return SpecError(self.message, file=file, key=self.key, line=self.line)


class AnalysisError(DtnmpcError):
    """The plant is valid but cannot be analysed or controlled as asked."""
