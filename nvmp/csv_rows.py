"""Rows of numbers from CSV text (poses for `nvmp ik`, leg lengths for `nvmp fk`).

Accepted: comma-, semicolon-, tab- or space-separated numbers, one row per line; blank lines and
lines starting with '#' are skipped; an optional header row (a first row that is not all
numbers) is skipped. Anything else is an error that names the source and the line.
"""

from __future__ import annotations

import math
import re

import numpy as np

_SPLIT = re.compile(r"[,;\t ]+")


class RowsError(ValueError):
    """Input that is not a table of numbers; the message names the source and the line."""


def parse_rows(text: str, columns: int, source: str = "<input>") -> np.ndarray:
    """Parse `text` into an (n, columns) float array; NaN and infinity are rejected."""
    rows: list[list[float]] = []
    header_allowed = True
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = [f for f in _SPLIT.split(stripped) if f]
        try:
            values = [float(f) for f in fields]
        except ValueError:
            if header_allowed:
                header_allowed = False
                continue
            raise RowsError(f"{source}:{number}: not a number in {stripped[:80]!r}") from None
        header_allowed = False
        if len(values) != columns:
            raise RowsError(f"{source}:{number}: expected {columns} numbers, got {len(values)}")
        if not all(math.isfinite(v) for v in values):
            raise RowsError(f"{source}:{number}: NaN or infinity in {stripped[:80]!r}")
        rows.append(values)
    if not rows:
        raise RowsError(f"{source}: no rows of {columns} numbers found")
    return np.array(rows, dtype=np.float64)
