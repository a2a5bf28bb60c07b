"""Rows of numbers from CSV text (poses for `nvmp ik`, leg lengths for `nvmp fk`).

Accepted: comma-, semicolon-, tab- or space-separated numbers, one row per line; blank lines and
lines starting with '#' are skipped; an optional header row (a first row of names, none of them a
number) is skipped. When the caller gives the column `names` it wants and the header row names
them all (any case, any order), those columns are taken by name and every other column is ignored
(CSV quoting allowed): so `nvmp fk` reads what `nvmp ik` prints (row, A..F, out of range) and
`nvmp ik` what `nvmp fk` prints. Anything else is an error that names the source, the line and,
for a field that is not a number, the column.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Sequence

import numpy as np

_SPLIT = re.compile(r"[,;\t ]+")


class RowsError(ValueError):
    """Input that is not a table of numbers; the message names the source, the line (and column)."""


def _number(field: str) -> float | None:
    try:
        return float(field)
    except ValueError:
        return None


def _delimiter(line: str) -> str | None:
    """The header row's delimiter: ',' if it has one, else ';' or tab; None: runs of spaces."""
    return next((d for d in (",", ";", "\t") if d in line), None)


def _fields(line: str, delimiter: str | None) -> list[str]:
    if delimiter is None:
        return line.split()
    return next(csv.reader([line], delimiter=delimiter, skipinitialspace=True))


def parse_rows(text: str, columns: int, source: str = "<input>", names: Sequence[str] | None = None) -> np.ndarray:
    """Parse `text` into an (n, columns) float array; NaN and infinity are rejected.

    `names` (length `columns`): the header names to pick columns by, when the header row has them.
    """
    if names is not None and len(names) != columns:
        raise ValueError(f"expected {columns} column names, got {len(names)}")
    rows: list[list[float]] = []
    header_allowed = True
    picked: list[int] | None = None  # column indices by name, from the header row
    delimiter: str | None = None
    width = 0
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        if picked is not None:
            fields = _fields(stripped, delimiter)
            if len(fields) < width:
                raise RowsError(
                    f"{source}: line {number}: expected {width} fields as in the header row, got {len(fields)}"
                )
            fields = [fields[j] for j in picked]
            where = [j + 1 for j in picked]
        else:
            fields = [f for f in _SPLIT.split(stripped) if f]
            where = list(range(1, len(fields) + 1))
        values = [_number(f) for f in fields]
        if header_allowed and all(v is None for v in values):  # a header row: names only
            header_allowed = False
            header = [f.strip().lower() for f in _fields(stripped, _delimiter(stripped))]
            wanted = [n.lower() for n in names] if names is not None else []
            if wanted and all(header.count(n) == 1 for n in wanted):
                delimiter, width = _delimiter(stripped), len(header)
                picked = [header.index(n) for n in wanted]
            continue
        header_allowed = False
        for k, value in enumerate(values):
            if value is None:
                raise RowsError(f"{source}: line {number}, column {where[k]}: not a number: {fields[k].strip()[:40]!r}")
        if len(values) != columns:
            raise RowsError(f"{source}: line {number}: expected {columns} numbers, got {len(values)}")
        for k, value in enumerate(values):
            if not math.isfinite(value):
                raise RowsError(
                    f"{source}: line {number}, column {where[k]}: {fields[k].strip()[:40]!r} is NaN or infinity"
                )
        rows.append(values)
    if not rows:
        raise RowsError(f"{source}: no rows of {columns} numbers found")
    return np.array(rows, dtype=np.float64)
