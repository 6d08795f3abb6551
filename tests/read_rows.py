"""What a reader kept, as a multiset of rows: the fuzz suites compare strict with lenient mode, and damage with its
intact prefix, by it."""

from __future__ import annotations

import collections
import math
from typing import Any

from windscope.ingest.report import ReadResult

Rows = collections.Counter[tuple[str, tuple[Any, ...]]]


def rows(result: ReadResult) -> Rows:
    """Every row of every stream without ``utc_ns`` (the clock fit spans the whole file), NaN made comparable."""
    found: Rows = collections.Counter()
    for stream, table in result.streams.items():
        names = [n for n in table.column_names if n != "utc_ns"]
        for row in table.select(names).to_pylist():
            values = tuple("NaN" if isinstance(v, float) and math.isnan(v) else v for v in row.values())
            found[(stream, values)] += 1
    return found
