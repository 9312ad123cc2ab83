"""User-facing errors: bad input is reported as one line naming the file and the problem.

The CLI catches :class:`MbwError` and prints ``mbw: error: <message>`` on stderr with exit
code 2 and no traceback. Raise these from readers and validators *before* any training.
"""

from __future__ import annotations

import os


class MbwError(Exception):
    """An error the user can fix; its message is shown as a single line."""


class InputError(MbwError):
    """A problem with a file or folder the user gave us."""

    def __init__(self, path: str | os.PathLike | None, problem: str) -> None:
        self.path = None if path is None else os.fspath(path)
        self.problem = problem
        super().__init__(problem if path is None else f"{self.path}: {problem}")


class UnsafePickleError(InputError):
    """A pickle tried to load something other than numpy arrays and builtin containers."""


class ConfigError(MbwError):
    """A configuration value is missing, unknown or inconsistent."""
