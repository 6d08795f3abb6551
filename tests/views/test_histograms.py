"""The body-drag histograms before and after the grid reduction."""

from __future__ import annotations

from pathlib import Path

import polars as pl
import pyarrow.parquet as pq
from views_support import ROTATIONS, Views


def test_histograms_show_before_and_after(views: Views) -> None:
    summary = views.summary
    png, parquet = (Path(p) for p in summary.histograms)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = pl.from_arrow(pq.read_table(parquet))
    assert isinstance(table, pl.DataFrame)
    totals = dict(table.group_by("stage").agg(pl.col("count").sum()).iter_rows())
    assert totals["after"] == summary.splits["train"]
    assert totals["before"] == (summary.windows["kept"] - summary.splits["test"]) * ROTATIONS
