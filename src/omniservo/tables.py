"""Rows of results as CSV text: one dict per row, the columns in a stated order, floats written
with ``repr`` so they read back exactly (``compare.csv``, a sweep's ``summary.csv``)."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Mapping, Sequence

__all__ = ["rows_csv"]


def rows_csv(rows: Iterable[Mapping[str, object]], columns: Sequence[str]) -> str:
    """``rows`` as CSV text with the header ``columns`` (every row's keys among them)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    return buf.getvalue()
