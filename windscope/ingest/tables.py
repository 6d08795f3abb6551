"""Building reader tables: exactly ``reader_schema(stream)``, rows in stable device-clock order.

Values no sensor can report (a latitude beyond 90 degrees, NaN or infinite accelerations, a negative rotor
speed) are damage or a sensor fault, not data: :func:`drop_out_of_range` drops the rows holding one and counts them
per reason (``"lat out of range"``, ``"rpm_2 out of range"``, ``"acc_x not finite"``): never kept, never lost
without a count.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc

from windscope.ingest.clock import ClockModel
from windscope.ingest.report import IngestReport
from windscope.schemas import arrowcols
from windscope.schemas.streams import MAX_ROTORS, reader_schema

__all__ = ["VALUE_LIMITS", "EventRows", "drop_out_of_range", "stream_table"]

# Closed intervals of physically possible values; a null (not reported) value is always acceptable.
# Finite means "not NaN, not infinite"; the bounds are those of the quantity, not of any one sensor.
_INF = float("inf")
_FINITE = (-_INF, _INF)
VALUE_LIMITS: dict[str, dict[str, tuple[float, float]]] = {
    "imu": {name: _FINITE for name in ("acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z", "temperature")},
    "attitude": {name: _FINITE for name in ("roll", "pitch", "yaw")},
    "gnss": {
        "lat": (-90.0, 90.0),
        "lon": (-180.0, 180.0),
        "alt": _FINITE,
        **{name: _FINITE for name in ("vel_e", "vel_n", "vel_u")},
        **{name: (0.0, _INF) for name in ("h_acc", "v_acc", "s_acc")},
    },
    "rotors": {
        **{f"rpm_{i}": (0.0, _INF) for i in range(1, MAX_ROTORS + 1)},
        **{f"pwm_{i}": (0.0, _INF) for i in range(1, MAX_ROTORS + 1)},
    },
    "wind_ref": {
        "wind_e": _FINITE,
        "wind_n": _FINITE,
        "wind_u": _FINITE,
        "speed": (0.0, _INF),
        "direction": (0.0, 360.0),
        "speed_of_sound": (0.0, _INF),
        "sonic_temperature": _FINITE,
    },
    "params": {"value": _FINITE},
}


def stream_table(
    stream: str,
    device_ns: npt.ArrayLike,
    clock: ClockModel | None,
    columns: Mapping[str, Any],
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
    stamps = np.asarray(
        arrowcols.to_numpy(device_ns) if isinstance(device_ns, pa.Array | pa.ChunkedArray) else device_ns,
        dtype=np.int64,
    )
    # Readers give their rows in time order nearly always: checking costs a byte per row, a sort's order eight.
    in_order = bool(np.all(stamps[1:] >= stamps[:-1]))
    order = np.zeros(0, dtype=np.intp) if in_order else np.argsort(stamps, kind="stable")
    utc_ns = stamps if clock is None else clock.to_utc(stamps)
    arrays: list[pa.Array] = []
    # Fields left out share one all-null array per type: a four-rotor logger leaves twelve of the rotors table's
    # columns out, and an array each would cost twelve buffers of the table's length (48 MB for 500,000 rows).
    nulls: dict[pa.DataType, pa.Array] = {}
    for field in schema:
        if field.name == "utc_ns":
            value: Any = utc_ns
        elif field.name == "device_ns":
            value = stamps
        else:
            value = columns.get(field.name)
        if value is None:
            if field.type not in nulls:
                nulls[field.type] = pa.nulls(len(stamps), type=field.type)
            arrays.append(nulls[field.type])
        elif isinstance(value, pa.Array | pa.ChunkedArray):
            sorted_value = value if in_order else value.take(arrowcols.from_numpy(order))
            arrays.append(arrowcols.column(sorted_value, field.type))
        elif isinstance(value, np.ndarray):
            sorted_np = value if in_order else value[order]
            arrays.append(arrowcols.column(sorted_np, field.type, nan_is_null=field.nullable))
        else:
            rows = range(len(stamps)) if in_order else order
            arrays.append(arrowcols.column([value[i] for i in rows], field.type))
    return pa.Table.from_arrays(arrays, schema=schema)


class EventRows:
    """The ``events`` stream gathered one event at a time: events are few (mode and arming changes, messages)."""

    def __init__(self) -> None:
        self._device_ns: list[int] = []
        self._kinds: list[str] = []
        self._texts: list[str] = []
        self._codes: list[int | None] = []

    def add(self, device_ns: int, kind: str, text: str, code: int | None) -> None:
        """One event: ``kind`` is ``"mode"``, ``"arm"``, ``"message"``...; ``code`` its number, if any."""
        self._device_ns.append(device_ns)
        self._kinds.append(kind)
        self._texts.append(text)
        self._codes.append(code)

    def table(self, clock: ClockModel | None) -> pa.Table:
        """The events as a reader table (see :func:`stream_table`)."""
        columns = {"kind": self._kinds, "text": self._texts, "code": self._codes}
        return stream_table("events", np.array(self._device_ns, dtype=np.int64), clock, columns)


def drop_out_of_range(streams: Mapping[str, pa.Table], report: IngestReport) -> dict[str, pa.Table]:
    """The reader tables without the rows holding a value outside :data:`VALUE_LIMITS`, counted in ``report``.

    Args:
        streams: stream name -> reader table.
        report: the reader's report; each dropped row is counted once, under its first failing column.

    Returns:
        The same streams with only physically possible rows (row order kept).
    """
    return {stream: _in_range(stream, table, report) for stream, table in streams.items()}


def _in_range(stream: str, table: pa.Table, report: IngestReport) -> pa.Table:
    keep = np.ones(table.num_rows, dtype=bool)
    for name, (low, high) in VALUE_LIMITS.get(stream, {}).items():
        values = table.column(name)
        finite = pc.is_finite(values).fill_null(arrowcols.TRUE)
        inside = pc.and_(
            pc.greater_equal(values, arrowcols.scalar(low, pa.float64())),
            pc.less_equal(values, arrowcols.scalar(high, pa.float64())),
        ).fill_null(arrowcols.TRUE)
        not_finite = ~np.asarray(arrowcols.to_numpy(finite), dtype=bool) & keep
        outside = ~np.asarray(arrowcols.to_numpy(inside), dtype=bool) & keep & ~not_finite
        for reason, bad in ((f"{name} not finite", not_finite), (f"{name} out of range", outside)):
            count = int(np.count_nonzero(bad))
            if count:
                report.drop(reason, count)
                keep &= ~bad
    return table if keep.all() else table.filter(arrowcols.from_numpy(keep))
