"""The one table printer of the benchmarks: a :class:`Table` (columns, rows, number formats) that
prints as markdown, and a :class:`Report` (the tables and notes a script prints, in order) that
writes the same rows as JSON (``--json PATH``, written atomically through :mod:`mbw.io.atomic`).

A cell holds a plain value (a number, a string, ``None`` for an empty cell, a list for a cell
made of several numbers); the table's formats turn it into the printed text, the JSON keeps the
value (NaN and infinities as ``null``, numpy scalars and arrays as numbers and lists)::

    report = Report("video_seek", args)
    t = report.table(["video", "reader", "open (ms)"], formats={"open (ms)": ".0f"})
    t.add("mp4", "mbw", 12.3)
    print(t.markdown())
    report.write(args.json)
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mbw.io.atomic import write_text_atomic

#: a column's format: a format spec for numbers (``".3f"``, ``".1%"``, ``"+d"``) or a function of the cell
Format = str | Callable[[Any], str]


def add_json_argument(parser: argparse.ArgumentParser) -> None:
    """The ``--json PATH`` option every benchmark has: the printed tables' rows, as JSON."""
    parser.add_argument("--json", type=Path, default=None, metavar="PATH",
                        help="also write the printed tables (their rows, as values) to this JSON file")


def _plain(value: Any) -> Any:
    """``value`` as JSON can hold it: numpy scalars and arrays as Python numbers and lists,
    NaN and infinities as None, paths as strings."""
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


class Table:
    """A markdown table: ``columns`` (names), rows added by :meth:`add`, each column printed with
    its entry of ``formats`` (default: floats with ``digits`` decimals, the rest as ``str``; ``empty``
    for ``None``). With ``stream``, the header is printed at the first
    row and every row as it is added (for long runs); :meth:`markdown` still gives the whole table."""

    def __init__(self, columns: Sequence[str], title: str = "", formats: Mapping[str, Format] | None = None,
                 digits: int = 3, stream: bool = False, empty: str = "") -> None:
        if len(set(columns)) != len(columns):
            raise ValueError(f"repeated column names in {list(columns)}")
        unknown = set(formats or {}) - set(columns)
        if unknown:
            raise ValueError(f"formats for columns the table does not have: {sorted(unknown)}")
        self.columns = list(columns)
        self.title = title
        self.formats = dict(formats or {})
        self.digits = digits
        self.stream = stream
        self.empty = empty
        self.rows: list[dict[str, Any]] = []

    def add(self, *values: Any, **named: Any) -> dict[str, Any]:
        """Append a row: the cells in column order, or by name (``**{"open (ms)": 3.2}``); a column
        left out is an empty cell. Returns the row."""
        if len(values) > len(self.columns):
            raise ValueError(f"{len(values)} cells for {len(self.columns)} columns")
        row = dict(zip(self.columns, values))
        unknown = set(named) - set(self.columns)
        if unknown:
            raise ValueError(f"no column {sorted(unknown)} in {self.columns}")
        if set(named) & set(row):
            raise ValueError(f"cells given twice: {sorted(set(named) & set(row))}")
        row.update(named)
        row = {c: row.get(c) for c in self.columns}
        if self.stream:
            if not self.rows:
                print(self.header(), flush=True)
            print(self.line(row), flush=True)
        self.rows.append(row)
        return row

    def cell(self, column: str, value: Any) -> str:
        """The printed text of ``value`` in ``column``."""
        if value is None:
            return self.empty
        fmt = self.formats.get(column)
        if callable(fmt):
            return fmt(value)
        if isinstance(value, bool | str):
            return str(value)
        if fmt is not None:
            return format(value, fmt)
        if isinstance(value, float | np.floating):
            return f"{value:.{self.digits}f}"
        return str(value)

    def header(self) -> str:
        """The title (when there is one) and the table's two header lines."""
        head = "| " + " | ".join(self.columns) + " |\n|" + "---|" * len(self.columns)
        return f"{self.title}\n\n{head}" if self.title else head

    def line(self, row: Mapping[str, Any]) -> str:
        """One row as a markdown line."""
        return "| " + " | ".join(self.cell(c, row.get(c)) for c in self.columns) + " |"

    def markdown(self) -> str:
        """The whole table (title, header, one line per row)."""
        return "\n".join([self.header(), *(self.line(r) for r in self.rows)])

    def as_json(self) -> dict[str, Any]:
        """The title, the columns and the rows (name -> value), JSON-ready."""
        return {"title": self.title, "columns": self.columns, "rows": _plain(self.rows)}


class Report:
    """What one run of a benchmark printed: its tables and notes, in order, for ``--json``.
    ``args`` (the parsed command line) is saved with them."""

    def __init__(self, name: str, args: argparse.Namespace | None = None) -> None:
        self.name = name
        self.args = dict(vars(args)) if args is not None else {}
        self.items: list[Table | str] = []
        self.data: dict[str, Any] = {}

    def table(self, columns: Sequence[str], title: str = "", formats: Mapping[str, Format] | None = None,
              digits: int = 3, stream: bool = False, empty: str = "") -> Table:
        """A new :class:`Table`, kept by the report (printing it is the caller's)."""
        t = Table(columns, title=title, formats=formats, digits=digits, stream=stream, empty=empty)
        self.items.append(t)
        return t

    def note(self, text: str, file: Any = None) -> None:
        """Print ``text`` (a line that is not a table: a summary, the machine) and keep it."""
        print(text, file=file or sys.stdout, flush=True)
        self.items.append(text)

    @property
    def tables(self) -> list[Table]:
        return [t for t in self.items if isinstance(t, Table)]

    def as_json(self) -> dict[str, Any]:
        """The benchmark's name, its command line, the tables and notes in order, and ``data``
        (anything else a script keeps, e.g. raw per-run timings)."""
        out: dict[str, Any] = {
            "benchmark": self.name,
            "command": ["python", "-m", f"benchmarks.{self.name}", *sys.argv[1:]],
            "args": _plain(self.args),
            "items": [t.as_json() if isinstance(t, Table) else {"note": t} for t in self.items],
        }
        if self.data:
            out["data"] = _plain(self.data)
        return out

    def write(self, path: str | Path | None) -> None:
        """Write :meth:`as_json` to ``path`` atomically; nothing when ``path`` is None."""
        if path is not None:
            write_text_atomic(path, json.dumps(self.as_json(), indent=1, allow_nan=False) + "\n")
