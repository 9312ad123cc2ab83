"""User-facing errors: bad input is reported as one line naming the file and the problem.

The CLI catches :class:`MbwError` and prints ``mbw: error: <message>`` on stderr with exit
code 2 and no traceback. Raise these from readers and validators *before* any training.
"""

from __future__ import annotations

import os


def one_line(text: str) -> str:
    """``text`` with line breaks, tabs and other control characters escaped (``\\n``), so that
    an exception message quoted inside ours (from a corrupt file, say) cannot break the line."""
    return "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in text)


class MbwError(Exception):
    """An error the user can fix; its message is shown as a single line."""

    def __init__(self, message: object = "") -> None:
        super().__init__(one_line(str(message)))


class InputError(MbwError):
    """A problem with a file or folder the user gave us."""

    def __init__(self, path: str | os.PathLike | None, problem: str) -> None:
        self.path = None if path is None else os.fspath(path)
        self.problem = problem
        super().__init__(problem if path is None else f"{self.path}: {problem}")

    def __reduce__(self):  # picklable (e.g. across processes) despite the two-argument __init__
        return type(self), (self.path, self.problem)


class UnsafePickleError(InputError):
    """A pickle tried to load something other than numpy arrays and builtin containers."""


class ConfigError(MbwError):
    """A configuration value is missing, unknown or inconsistent."""
