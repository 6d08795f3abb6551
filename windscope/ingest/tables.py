"""Building reader tables: exactly ``reader_schema(stream)``, rows in stable device-clock order."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa

from windscope.ingest.clock import ClockModel
from windscope.schemas.streams import reader_schema

__all__ = ["stream_table"]


def stream_table(
    stream: str, device_ns: npt.ArrayLike, clock: ClockModel | None, columns: Mapping[str, Any]
) -> pa.Table:
    """A reader table of ``stream`` with rows sorted by ``device_ns`` (stable).

    Args:
        stream: canonical stream name.
        device_ns: the device stamps, one per row.
        clock: maps device stamps to ``utc_ns``; ``None`` makes ``utc_ns`` equal ``device_ns``.
        columns: field name -> numpy array, Arrow array or list, one value per row (in the order of
            ``device_ns``); fields left out are null. In a nullable float column NaN means "not reported"
            and is stored as null.

    Returns:
        A table with exactly ``reader_schema(stream)``.
    """
    schema = reader_schema(stream)
    stamps = np.asarray(device_ns, dtype=np.int64)
    order = np.argsort(stamps, kind="stable")
    in_order = bool(np.all(order[1:] >= order[:-1])) if len(order) else True
    utc_ns = stamps if clock is None else clock.to_utc(stamps)
    arrays: list[pa.Array] = []
    for field in schema:
        if field.name == "utc_ns":
            value: Any = utc_ns
        elif field.name == "device_ns":
            value = stamps
        else:
            value = columns.get(field.name)
        if value is None:
            arrays.append(pa.nulls(len(stamps), type=field.type))
        elif isinstance(value, pa.Array | pa.ChunkedArray):
            sorted_value = value if in_order else value.take(pa.array(order))
            arrays.append(
                pa.array(sorted_value, type=field.type)
                if isinstance(value, pa.ChunkedArray)
                else sorted_value.cast(field.type)
            )
        elif isinstance(value, np.ndarray):
            sorted_np = value if in_order else value[order]
            arrays.append(pa.array(sorted_np, type=field.type, from_pandas=field.nullable))
        else:
            arrays.append(pa.array([value[i] for i in order], type=field.type))
    return pa.Table.from_arrays(arrays, schema=schema)
