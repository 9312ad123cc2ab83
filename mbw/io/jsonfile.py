"""Reading a user's JSON file (skeleton, COCO, sync): one line naming the file when it is
missing or not JSON."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from mbw.errors import InputError


def read_json(path: str | os.PathLike, what: str = "JSON file", missing: str = "file not found") -> Any:
    """The parsed contents of ``path``; :class:`~mbw.errors.InputError` naming it with ``missing``
    when it does not exist, or "not a readable ``what`` (reason)" when it cannot be read or parsed."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, missing) from None
    except (OSError, ValueError) as exc:
        raise InputError(path, f"not a readable {what} ({exc})") from None
