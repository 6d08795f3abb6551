"""What a raw log holds, for ``windscope info``: format, streams and record types with counts and rates,
time span on the device clock and in UTC, and the corruption report."""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Any

import numpy as np

from windscope.ingest.detect import detect, read_any
from windscope.schemas import arrowcols

__all__ = ["summarize"]


def _iso(ns: int) -> str:
    return dt.datetime.fromtimestamp(ns / 1e9, tz=dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def summarize(path: str | Path, *, strict: bool = False) -> dict[str, Any]:
    """Read ``path`` with the reader its content calls for and describe what came out."""
    fmt = detect(path)
    result = read_any(path, strict=strict)
    streams: dict[str, Any] = {}
    first: list[int] = []
    last: list[int] = []
    for name, table in result.streams.items():
        rows = table.num_rows
        entry: dict[str, Any] = {"rows": rows}
        if rows:
            device = arrowcols.to_numpy(table.column("device_ns"))
            utc = arrowcols.to_numpy(table.column("utc_ns"))
            span = (int(device.max()) - int(device.min())) / 1e9
            entry.update(
                device_start_s=int(device.min()) / 1e9,
                device_end_s=int(device.max()) / 1e9,
                rate_hz=round((rows - 1) / span, 3) if span > 0 else None,
            )
            first.append(int(np.min(utc)))
            last.append(int(np.max(utc)))
        streams[name] = entry
    report = result.report.to_dict()
    clock = result.clock.to_dict() if result.clock else None
    summary: dict[str, Any] = {
        "file": str(path),
        "format": fmt,
        "size_bytes": result.report.size_bytes,
        "streams": streams,
        "records": report["records"],
        "clock": clock,
        "report": {
            k: report[k] for k in ("dropped", "corrupt_ranges", "corrupt_ranges_omitted", "truncated", "warnings")
        },
    }
    if first and result.clock is not None:
        summary["utc_start"] = _iso(min(first))
        summary["utc_end"] = _iso(max(last))
    return summary
