"""Moving columns between polars and numpy the same way in every view module (nulls become NaN)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import polars as pl
import pyarrow as pa

Array = npt.NDArray[np.float64]


def as_frame(table: pa.Table) -> pl.DataFrame:
    """A pyarrow Table as a polars DataFrame."""
    frame = pl.from_arrow(table)
    assert isinstance(frame, pl.DataFrame)  # a Table always converts to a DataFrame
    return frame


def column(frame: pl.DataFrame, name: str) -> Array:
    """One column as float64, nulls as NaN."""
    return frame[name].cast(pl.Float64).fill_null(np.nan).to_numpy()


def stack(frame: pl.DataFrame, names: Sequence[str]) -> Array:
    """Columns side by side, shape (rows, len(names)), nulls as NaN."""
    return np.column_stack([column(frame, name) for name in names])
