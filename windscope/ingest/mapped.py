"""Mapped CSV: other teams' data turned into a canonical stream by a small TOML mapping file.

A mapping describes one CSV and the one canonical stream it feeds. A full example, for a wind station
logging ``timestamp,u,v,ws,wd,temp``::

    file = "station_east.csv"      # the CSV, relative to this mapping file; may not leave its folder
    stream = "wind_ref"            # imu | attitude | gnss | position | rotors | wind_ref | events | params
    delimiter = ","                # optional, default ","
    skip_rows = 0                  # optional: lines to skip before the header line

    [time]
    column = "timestamp"
    format = "auto"                # auto | iso8601 | unix_s | unix_ms | unix_us | unix_ns | elapsed_s (see below)
                                   # | "strftime:%d/%m/%Y %H:%M"
    timezone = "Europe/Berlin"     # optional, for stamps without an offset: the campaign's zone unless given
    uncertainty_s = 0.5            # optional, default 1.0: how well this clock is known to follow UTC

    [columns]                      # canonical field = { column, unit, scale = 1.0, offset = 0.0 }, or "column"
    wind_e = { column = "u", unit = "m/s" }
    wind_n = { column = "v", unit = "knots" }     # converted to the field's canonical unit (m/s)
    speed = { column = "ws", unit = "km/h" }
    direction = { column = "wd", unit = "deg" }
    sonic_temperature = { column = "temp", unit = "degF" }
    status = { value = 0 }                        # a constant for every row

    [frame]                        # optional
    global = "ENU"                 # ENU (default) or NED: then map the vertical as <name>_d, e.g. wind_d
    body = "FLU"                   # FLU (default) or FRD: y and z components change sign

Vector cells: a cell may hold a list, ``"[1.0, 2.0, 3.0]"``, or a list of lists, ``"[[1, 0, 0], [0, 1, 0], [0, 0, 1]]"``
(white space anywhere). ``index`` picks one element, counted from 0 (``[row, column]`` in a list of lists)::

    vel_e = { column = "v", index = 0 }            # "[1.0, 2.0, 3.0]" -> 1.0
    rpm_3 = { column = "rotor_cmd", index = 2, unit = "rpm" }
    pos_u = { column = "track", index = [4, 2] }   # row 4, column 2 of a list of lists

Attitude from one column of quaternions or of rotation matrices, in the declared ``[frame]`` (ENU/FLU, the
default, or NED/FRD), instead of ``roll``/``pitch``/``yaw``::

    quaternion = { column = "q", order = "wxyz" }  # or "xyzw"; rotates body vectors to the global frame
    rotation_matrix = { column = "R" }             # 3x3, rows first: R @ v_body = v_global

A quaternion cell must hold exactly 4 numbers, a matrix cell 3 lists of 3 numbers; quaternions need not be
normalised. A row whose vector cell is not of that shape, has no element at ``index``, or holds something that is
not a number is a bad value of that column, like any other (dropped and counted; strict mode raises, naming the
file, the line, the column and the cell). When not one cell of a vector column can be read, the mapping rather
than a row is wrong, and the read fails with the first such cell quoted.

Time in seconds since the start of the recording (or ms, us, ns), with the start given in the mapping::

    [time]
    column = "t"
    format = "elapsed_s"                # elapsed_s | elapsed_ms | elapsed_us | elapsed_ns
    start = "2024-05-01T12:00:00Z"      # ISO 8601 (a TOML date-time too); without an offset: time.timezone

Each value is ``raw * scale + offset`` in ``unit``, then converted to the canonical unit of the field
(see :data:`UNITS`). Fields the stream does not require may be left out (they are null); ``instance``
defaults to 0. For ``wind_ref``, ``speed`` is derived from ``wind_e``/``wind_n`` when not mapped, and
``wind_e``/``wind_n`` from ``speed`` and ``direction`` (the direction the wind comes from) when not mapped.
For ``attitude`` with ``global = "NED"`` and ``body = "FRD"`` the angles are converted as for PX4 and
ArduPilot: roll kept, pitch negated, yaw = pi/2 - yaw.

Time stamps: ``auto`` (the default) reads the forms people write, row by row (the table is in
:mod:`windscope.ingest.timestamps`): ISO 8601 with ``Z`` (``2025-08-12T12:00:00.003Z``), with any UTC offset
(``+00:00``, ``+02:00``, ``-0500``, ``+02``) or with none (then ``time.timezone``, else the campaign's zone given
to :func:`read`; an IANA name, ``"UTC"`` or an offset like ``"+02:00"``), a ``T`` or a space between date and
time, any number of fractional digits; and Unix seconds (``1754999999.25``, 2000 to 2100). ``iso8601`` is the
same without Unix seconds. ``unix_s``/``_ms``/``_us``/``_ns`` read numbers in that unit, ``strftime:`` a
Python ``strptime`` pattern.

``read`` takes the mapping file, or the CSV itself when ``<csv name>.mapping.toml`` sits next to it.
Rows whose time or a required number does not parse are dropped and counted as
``"bad value in <column>"``; in strict mode the first one raises with its line number. The CSV is read about a
quarter of a megabyte of rows at a time (a quoted cell spanning lines stays whole), and only the rows kept are
held, so memory does not grow with the number of bad rows.
"""

from __future__ import annotations

import datetime
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import polars as pl
import pyarrow as pa

from windscope.errors import FormatError, ManifestError, ReaderOptionError, TruncatedFileError
from windscope.ingest.clock import ClockModel
from windscope.ingest.common import (
    BLOCK_BYTES,
    BLOCK_LINES,
    MAPPING_SUFFIX,
    RawSource,
    block_end,
    ends_with_newline,
    read_source,
)
from windscope.ingest.mapped_source import inside, is_bundle, load_mapping, parse_mapping, unbundle
from windscope.ingest.report import IngestReport, ReadResult
from windscope.ingest.tables import drop_out_of_range, stream_table
from windscope.ingest.timestamps import ACCEPTED_FORMS, parse_stamps, quote, utc_from_local, zone_problem
from windscope.physics import (
    enu_flu_euler_from_ned_frd,
    enu_flu_euler_from_ned_frd_quaternion,
    euler_from_matrix,
    euler_from_quaternion,
)
from windscope.schemas import arrowcols
from windscope.schemas.streams import STREAMS, reader_schema

__all__ = ["MAPPING_SUFFIX", "UNITS", "read"]

FORMAT = "mapped-csv"

# unit -> (dimension, scale, offset): value in the dimension's base unit = value * scale + offset.
UNITS: dict[str, tuple[str, float, float]] = {
    "m/s": ("speed", 1.0, 0.0),
    "knots": ("speed", 1852.0 / 3600.0, 0.0),
    "km/h": ("speed", 1.0 / 3.6, 0.0),
    "mph": ("speed", 0.44704, 0.0),
    "ft/min": ("speed", 0.00508, 0.0),
    "ft/s": ("speed", 0.3048, 0.0),
    "cm/s": ("speed", 0.01, 0.0),
    "mm/s": ("speed", 0.001, 0.0),
    "m/s^2": ("acceleration", 1.0, 0.0),
    "g": ("acceleration", 9.80665, 0.0),
    "mg": ("acceleration", 9.80665e-3, 0.0),
    "deg": ("angle", math.pi / 180.0, 0.0),
    "rad": ("angle", 1.0, 0.0),
    "rad/s": ("angular rate", 1.0, 0.0),
    "deg/s": ("angular rate", math.pi / 180.0, 0.0),
    "rev/min": ("angular rate", 2.0 * math.pi / 60.0, 0.0),
    "rpm": ("angular rate", 2.0 * math.pi / 60.0, 0.0),
    "Hz": ("angular rate", 2.0 * math.pi, 0.0),
    "m": ("length", 1.0, 0.0),
    "km": ("length", 1000.0, 0.0),
    "cm": ("length", 0.01, 0.0),
    "mm": ("length", 0.001, 0.0),
    "ft": ("length", 0.3048, 0.0),
    "s": ("time", 1.0, 0.0),
    "ms": ("time", 1e-3, 0.0),
    "us": ("time", 1e-6, 0.0),
    "degC": ("temperature", 1.0, 0.0),
    "K": ("temperature", 1.0, -273.15),
    "degF": ("temperature", 5.0 / 9.0, -160.0 / 9.0),
    "": ("none", 1.0, 0.0),
}

_TIME_FORMATS = {"unix_s": 1_000_000_000, "unix_ms": 1_000_000, "unix_us": 1_000, "unix_ns": 1}
_ELAPSED_FORMATS = {"elapsed_s": 1_000_000_000, "elapsed_ms": 1_000_000, "elapsed_us": 1_000, "elapsed_ns": 1}
_STAMP_FORMATS = ("auto", "iso8601")
_BODY_FLIPPED = ("acc_y", "acc_z", "gyr_y", "gyr_z")
_VERTICALS = ("vel_u", "wind_u", "pos_u")
_ATTITUDE_SOURCES = {"quaternion": (4,), "rotation_matrix": (3, 3)}
_QUATERNION_ORDERS = {"wxyz": [0, 1, 2, 3], "xyzw": [3, 0, 1, 2]}  # where w, x, y, z stand in the cell
_EULER = ("roll", "pitch", "yaw")
# A global NED vector in ENU swaps x and y and negates z; an FRD body vector in FLU negates y and z. So a rotation
# of FRD body vectors to NED is, between FLU and ENU, NED_TO_ENU @ R @ FRD_TO_FLU (both are their own inverses).
_NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FRD_TO_FLU = np.diag([1.0, -1.0, -1.0])
# A cell that is a list of numbers (brackets kept), or a list of such lists, once white space is removed.
_FLAT_CELL = r"^\[[^\[\]]*\]$"
_NESTED_CELL = r"^\[\[[^\[\]]*\](?:,\[[^\[\]]*\])*\]$"
_Float = npt.NDArray[np.float64]
_Bool = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class _Column:
    field: str
    column: str | None
    constant: float | str | None
    unit: str
    scale: float
    offset: float
    index: tuple[int, ...] | None = None  # the element of a vector cell


@dataclass(frozen=True)
class _Attitude:
    """Roll, pitch and yaw from one column of quaternions or rotation matrices."""

    source: str  # a key of _ATTITUDE_SOURCES
    column: str
    order: str = "wxyz"

    @property
    def shape(self) -> tuple[int, ...]:
        return _ATTITUDE_SOURCES[self.source]


def _find_mapping(path: Path) -> Path:
    if path.name.endswith(".toml"):
        return path
    sibling = path.with_name(path.name + MAPPING_SUFFIX)
    if sibling.is_file():
        return sibling
    raise ManifestError(path, "file", f"no mapping file: expected {sibling.name} next to the CSV")


def _canonical_unit(stream: str, field: str) -> str:
    metadata: dict[bytes, bytes] = reader_schema(stream).field(field).metadata or {}
    return metadata.get(b"unit", b"").decode()


def _index(mapping: Path, key: str, value: Any) -> tuple[int, ...]:
    index = tuple(value) if isinstance(value, list) else (value,)
    if not 1 <= len(index) <= 2 or not all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in index):
        raise ManifestError(
            mapping, key, f"{value!r} is not an element index: give 0, 1, ... or [row, column] for a list of lists"
        )
    return index


def _parse_attitude(mapping: Path, key: str, value: Any, stream: str) -> _Attitude:
    if stream != "attitude":
        raise ManifestError(mapping, f"columns.{key}", f"a {key} gives the attitude stream's angles, not {stream}'s")
    entry: dict[str, Any] = {"column": value} if isinstance(value, str) else dict(value)
    allowed = {"column", "order"} if key == "quaternion" else {"column"}
    unknown = set(entry) - allowed
    if unknown:
        raise ManifestError(mapping, f"columns.{key}", f"unknown keys {sorted(unknown)} (known: {sorted(allowed)})")
    if not isinstance(entry.get("column"), str):
        raise ManifestError(mapping, f"columns.{key}", 'give the column that holds it: column = "..."')
    order = str(entry.get("order", "wxyz"))
    if order not in _QUATERNION_ORDERS:
        raise ManifestError(mapping, f"columns.{key}.order", f"'{order}' is not one of {', '.join(_QUATERNION_ORDERS)}")
    return _Attitude(source=key, column=entry["column"], order=order)


def _parse_columns(
    mapping: Path, config: dict[str, Any], stream: str, global_frame: str
) -> tuple[list[_Column], _Attitude | None]:
    spec = STREAMS[stream]
    mappable = set(spec.names) - {"utc_ns", "device_ns"}
    raw = config.get("columns")
    if not isinstance(raw, dict) or not raw:
        raise ManifestError(mapping, "columns", "a [columns] table mapping canonical fields to CSV columns is needed")
    columns: list[_Column] = []
    attitude: _Attitude | None = None
    for key, value in raw.items():
        if key in _ATTITUDE_SOURCES:
            if attitude is not None:
                raise ManifestError(mapping, f"columns.{key}", f"the attitude is already given by {attitude.source}")
            attitude = _parse_attitude(mapping, key, value, stream)
            continue
        field = key
        if global_frame == "NED" and key.endswith("_d") and key[:-2] + "_u" in mappable:
            field = key[:-2] + "_u"
        elif global_frame == "NED" and key in _VERTICALS:
            raise ManifestError(
                mapping, f"columns.{key}", f"with global = 'NED' map the down component as {key[:-2]}_d"
            )
        if field not in mappable:
            raise ManifestError(
                mapping, f"columns.{key}", f"not a field of stream '{stream}' (fields: {', '.join(sorted(mappable))})"
            )
        entry: dict[str, Any] = {"column": value} if isinstance(value, str) else dict(value)
        unknown = set(entry) - {"column", "value", "unit", "scale", "offset", "index"}
        if unknown:
            raise ManifestError(mapping, f"columns.{key}", f"unknown keys {sorted(unknown)}")
        if ("column" in entry) == ("value" in entry):
            raise ManifestError(mapping, f"columns.{key}", "give exactly one of 'column' or 'value'")
        if "index" in entry and "column" not in entry:
            raise ManifestError(mapping, f"columns.{key}.index", "an index picks an element of a column's cells")
        target_unit = _canonical_unit(stream, field)
        unit = str(entry.get("unit", target_unit))
        if unit not in UNITS:
            raise ManifestError(mapping, f"columns.{key}.unit", f"unknown unit '{unit}' (known: {', '.join(UNITS)})")
        is_text = pa.types.is_string(reader_schema(stream).field(field).type)
        if "index" in entry and is_text:
            raise ManifestError(mapping, f"columns.{key}.index", f"{field} is text, not a number of a vector cell")
        if not is_text and UNITS[unit][0] != UNITS.get(target_unit, ("none", 1.0, 0.0))[0]:
            raise ManifestError(
                mapping,
                f"columns.{key}.unit",
                f"'{unit}' is a {UNITS[unit][0]} but {field} is a {UNITS[target_unit][0]} ({target_unit or 'no unit'})",
            )
        columns.append(
            _Column(
                field=field,
                column=entry.get("column"),
                constant=entry.get("value"),
                unit=unit,
                scale=float(entry.get("scale", 1.0)),
                offset=float(entry.get("offset", 0.0)),
                index=_index(mapping, f"columns.{key}.index", entry["index"]) if "index" in entry else None,
            )
        )
    if attitude is not None:
        clash = sorted({c.field for c in columns} & set(_EULER))
        if clash:
            raise ManifestError(mapping, f"columns.{attitude.source}", f"map either it or {', '.join(clash)}, not both")
    return columns, attitude


def _exact_ns(text: pl.Series, factor: int) -> pl.Series:
    """Numbers in a unit of ``factor`` ns as int64 ns, null where a cell is no number.

    Decimal numbers are split at the point so that 1714557600.25 s stays exact in integer ns; only other
    spellings (1.7e9) go through float.
    """
    parts = text.str.extract_groups(r"^([+-]?)(\d+)(?:\.(\d{1,9})\d*)?$")
    sign = pl.Series(np.where(parts.struct.field("1").to_numpy() == "-", -1, 1))
    whole = parts.struct.field("2").cast(pl.Int64, strict=False)
    fraction = parts.struct.field("3").fill_null("0").str.pad_end(9, "0").cast(pl.Int64, strict=False)
    exact = sign * (whole * factor + fraction * factor // 1_000_000_000)
    approximate = (text.cast(pl.Float64, strict=False) * factor).round().cast(pl.Int64, strict=False)
    return exact.fill_null(approximate)


def _parse_time(time: dict[str, Any], zone: str, start_ns: int, values: pl.Series) -> pl.Series:
    """Nanoseconds since the Unix epoch (UTC) for each row, null where the stamp does not parse."""
    fmt = str(time.get("format", "auto"))
    text = values.str.strip_chars()
    if fmt in _TIME_FORMATS:
        return _exact_ns(text, _TIME_FORMATS[fmt])
    if fmt in _ELAPSED_FORMATS:
        return _exact_ns(text, _ELAPSED_FORMATS[fmt]) + start_ns
    if fmt in _STAMP_FORMATS:
        utc_ns, ok = parse_stamps(text.to_arrow(), timezone=zone, unix=fmt == "auto")
        return pl.Series(values.name, utc_ns).zip_with(pl.Series(ok), pl.Series([None] * len(ok), dtype=pl.Int64))
    # Python's ".%f" (a point and 1-6 digits) is chrono's "%.f" in polars; a bare "%f" is six digits.
    chrono = fmt.removeprefix("strftime:").replace(".%f", "%.f").replace("%f", "%6f").replace("%.6f", "%.f")
    parsed = text.str.to_datetime(format=chrono, time_unit="ns", strict=False)
    if getattr(parsed.dtype, "time_zone", None):
        return parsed.dt.convert_time_zone("UTC").dt.replace_time_zone(None).dt.epoch("ns")
    local = parsed.dt.epoch("ns")
    utc_ns, exists = utc_from_local(local.fill_null(0).to_numpy().astype(np.int64), zone)
    valid = local.is_not_null().to_numpy() & exists
    return pl.Series(values.name, utc_ns).zip_with(pl.Series(valid), pl.Series([None] * len(valid), dtype=pl.Int64))


def _time_zone(mapping: Path, time: dict[str, Any], campaign_zone: str) -> str:
    """The zone of stamps without an offset: the mapping's ``time.timezone``, else the campaign's."""
    if "timezone" in time:
        zone = str(time["timezone"])
        problem = zone_problem(zone)
        if problem is not None:
            raise ManifestError(mapping, "time.timezone", problem)
        return zone
    problem = zone_problem(campaign_zone)
    if problem is not None:
        raise ReaderOptionError(f"{mapping}: option timezone of the mapped-csv reader: {problem}")
    return campaign_zone


def _check_time_format(mapping: Path, time: dict[str, Any]) -> None:
    fmt = str(time.get("format", "auto"))
    known_formats = (*_STAMP_FORMATS, *_TIME_FORMATS, *_ELAPSED_FORMATS)
    if fmt not in known_formats and not fmt.startswith("strftime:"):
        raise ManifestError(
            mapping, "time.format", f"unknown time format '{fmt}' ({', '.join(known_formats)}, strftime:...)"
        )
    if (fmt in _ELAPSED_FORMATS) != ("start" in time):
        problem = (
            f"format '{fmt}' counts from a start: give start = \"2024-05-01T12:00:00Z\""
            if fmt in _ELAPSED_FORMATS
            else f"a start is only used with the elapsed formats ({', '.join(_ELAPSED_FORMATS)})"
        )
        raise ManifestError(mapping, "time.start", problem)


def _start_ns(mapping: Path, time: dict[str, Any], zone: str) -> int:
    """The UTC ns of ``time.start`` (0 without one): an ISO 8601 string or a TOML date-time."""
    if "start" not in time:
        return 0
    start = time["start"]
    text = start.isoformat() if isinstance(start, datetime.datetime) else str(start)
    utc_ns, ok = parse_stamps(arrowcols.strings([text]), timezone=zone, unix=False)
    if not ok[0]:
        raise ManifestError(mapping, "time.start", f"{text!r} is not a date and time (accepted: {ACCEPTED_FORMS})")
    return int(utc_ns[0])


def _csv_line(data: bytes, line: int) -> str:
    """Line ``line`` (1-based) of the CSV as text, for an error message."""
    start = 0
    for _ in range(line - 1):
        start = data.find(b"\n", start) + 1
        if start == 0:
            return ""
    end = data.find(b"\n", start)
    return data[start : len(data) if end < 0 else end].decode("utf-8", errors="replace")


def _time_error(csv: Path, data: bytes, mapping: Path, time: dict[str, Any], line: int) -> FormatError:
    fmt = str(time.get("format", "auto"))
    forms = ACCEPTED_FORMS if fmt in _STAMP_FORMATS else f"time.format = {fmt!r}"
    return FormatError(
        csv,
        f"the time stamp in column '{time['column']}' is not in a form windscope reads: {quote(_csv_line(data, line))}",
        line=line,
        hint=f"accepted: {forms}; fix the row, or set the [time] format in {mapping.name}",
    )


# A chunk's usual size: a row costs polars and the checks about 200 bytes whatever its length, so chunks are a
# quarter of the text readers' blocks. A chunk may grow to pair its quotes up to 4 times that (or twice the lines
# of a block) before a stray quote is assumed.
_CHUNK_BYTES = BLOCK_BYTES // 4
_MAX_QUOTED_BYTES = 4 * _CHUNK_BYTES
_MAX_QUOTED_LINES = 2 * BLOCK_LINES
# How much of polars' message an error quotes (it may hold a whole run-away quoted cell).
_MESSAGE_CHARS = 200


def _chunks(csv: Path, data: bytes, delimiter: str, skip_rows: int) -> Iterator[tuple[bool, pl.DataFrame]]:
    """The CSV's rows as all-text frames of about :data:`_CHUNK_BYTES` each, and whether a frame is the last one.

    There is at least one frame (without rows when the file has none).

    Each chunk is the header line followed by whole lines, cut only where the quote characters before are paired,
    so a quoted cell that spans lines stays in one chunk. A stray quote would make that the rest of the file:
    past a few chunks' worth the cut is made anyway, and the chunk then reads without quoting.
    """
    start = 0
    for _ in range(skip_rows):
        start = data.find(b"\n", start) + 1 or len(data)
    header_end = data.find(b"\n", start) + 1 or len(data)
    header = data[start:header_end]
    header = header if header.endswith(b"\n") else header + b"\n"
    start, line = header_end, skip_rows + 2  # the line the chunk's rows begin at
    while True:
        end, quotes, lines = start, 0, 0
        while end < len(data):
            cut = block_end(data, end, _CHUNK_BYTES)
            quotes += data.count(b'"', end, cut)
            lines += data.count(b"\n", end, cut)
            end = cut
            if quotes % 2 == 0 or end - start > _MAX_QUOTED_BYTES or lines > _MAX_QUOTED_LINES:
                break
        where = skip_rows + 1 if start == header_end else line  # the first chunk may fail on its header
        yield end >= len(data), _read_chunk(csv, header + data[start:end], delimiter, where)
        if end >= len(data):
            return
        start, line = end, line + lines


def _read_chunk(csv: Path, chunk: bytes, delimiter: str, line: int) -> pl.DataFrame:
    """One chunk (the header line, then the lines from ``line`` on) as an all-text frame."""
    options: dict[str, Any] = {
        "separator": delimiter,
        "infer_schema": False,
        "truncate_ragged_lines": True,
        "encoding": "utf8-lossy",  # a damaged byte spoils its own row (a bad value), not the whole file
    }
    try:
        return pl.read_csv(chunk, **options)
    except (pl.exceptions.PolarsError, UnicodeDecodeError) as err:
        first_error = err
    try:
        # A stray quote character swallows the rest of the file; without quoting every other row still parses.
        return pl.read_csv(chunk, quote_char=None, **options)
    except (pl.exceptions.PolarsError, UnicodeDecodeError):
        problem = str(first_error).replace("\n", " ")[:_MESSAGE_CHARS]
        raise FormatError(csv, f"not a readable CSV file ({problem})", line=line) from first_error


def _convert(column: _Column, values: _Float, target_unit: str) -> _Float:
    if column.unit == target_unit and column.scale == 1.0 and column.offset == 0.0:
        return values  # exactly as written (a round trip through the base unit may change the last bit)
    _, scale_from, offset_from = UNITS[column.unit]
    _, scale_to, offset_to = UNITS.get(target_unit, ("none", 1.0, 0.0))
    base = (values * column.scale + column.offset) * scale_from + offset_from
    converted: _Float = (base - offset_to) / scale_to
    return converted


def _cell_numbers(text: pl.Series, shape: tuple[int, ...]) -> tuple[_Float, _Bool]:
    """The numbers of vector cells of exactly ``shape`` (4,) or (3, 3), flattened row by row, and which cells are.

    Cells of another shape, or holding something that is not a number, are not; their numbers are NaN.
    """
    compact = text.str.replace_all(r"\s+", "")
    if len(shape) == 1:
        shaped = compact.str.contains(_FLAT_CELL)
        elements = compact.str.strip_prefix("[").str.strip_suffix("]").str.split(",")
    else:
        shaped = compact.str.contains(_NESTED_CELL)
        rows = compact.str.strip_prefix("[[").str.strip_suffix("]]").str.split("],[")
        row_sizes = rows.list.eval(pl.element().str.count_matches(",") + 1)
        shaped &= (rows.list.len() == shape[0]) & row_sizes.list.eval(pl.element() == shape[1]).list.all()
        elements = rows.list.join(",").str.split(",")
    size = int(np.prod(shape))
    shaped &= elements.list.len() == size
    numbers = np.full((len(text), size), np.nan)
    readable = shaped.fill_null(False).to_numpy().copy()
    for k in range(size):
        element = elements.list.get(k, null_on_oob=True).cast(pl.Float64, strict=False)
        readable &= element.is_not_null().to_numpy()
        numbers[:, k] = element.fill_null(np.nan).to_numpy()
    return numbers, readable


def _cell_element(text: pl.Series, index: tuple[int, ...]) -> pl.Series:
    """Element ``index`` of each vector cell as a number, null where the cell has none or it is not a number."""
    compact = text.str.replace_all(r"\s+", "")
    if len(index) == 1:
        elements = compact.str.strip_prefix("[").str.strip_suffix("]").str.split(",")
        shaped = compact.str.contains(_FLAT_CELL)
        element = elements.list.get(index[0], null_on_oob=True)
    else:
        rows = compact.str.strip_prefix("[[").str.strip_suffix("]]").str.split("],[")
        shaped = compact.str.contains(_NESTED_CELL)
        row = rows.list.get(index[0], null_on_oob=True)
        element = row.str.split(",").list.get(index[1], null_on_oob=True)
    return element.cast(pl.Float64, strict=False).zip_with(shaped.fill_null(False), pl.Series([None], dtype=pl.Float64))


def _expected_cell(index: tuple[int, ...] | None, shape: tuple[int, ...] | None) -> str:
    if shape == (4,):
        return "a list of 4 numbers (a quaternion)"
    if shape == (3, 3):
        return "3 lists of 3 numbers (a rotation matrix)"
    if index is not None and len(index) == 1:
        return f"a list of numbers with an element at index {index[0]}"
    if index is not None:
        return f"a list of lists of numbers with an element at index [{index[0]}, {index[1]}]"
    return "a number"


@dataclass
class _Bad:
    """The first row a column rejected: its place in the file, the column, and for vector cells what was expected."""

    row: int
    column: str
    cell: str | None = None
    expected: str = ""


@dataclass
class _Tally:
    """Over all chunks: rows that reached a check and how many passed it, and the first that did not."""

    reached: int = 0
    passed: int = 0
    first_failed: _Bad | None = None


@dataclass
class _Kept:
    """The rows kept so far, chunk by chunk."""

    device_ns: list[npt.NDArray[np.int64]] = field(default_factory=list)
    values: dict[str, list[Any]] = field(default_factory=dict)

    def add(self, device_ns: npt.NDArray[np.int64], values: dict[str, Any], keep: _Bool) -> None:
        self.device_ns.append(device_ns[keep])
        for name, value in values.items():
            kept = value[keep] if isinstance(value, np.ndarray) else value.filter(arrowcols.from_numpy(keep))
            self.values.setdefault(name, []).append(kept)

    def joined(self) -> tuple[npt.NDArray[np.int64], dict[str, Any]]:
        device_ns = np.concatenate(self.device_ns) if self.device_ns else np.zeros(0, dtype=np.int64)
        values = {
            name: np.concatenate(parts)
            if isinstance(parts[0], np.ndarray)
            else pa.concat_arrays([part.cast(pa.large_string()) for part in parts])
            for name, parts in self.values.items()
        }
        return device_ns, values


def _cell_error(csv: Path, mapping: Path, line: int, bad: _Bad, strict: bool) -> FormatError:
    what = "fix the row, or read without strict to drop it" if strict else "not one cell of the column can be read"
    return FormatError(
        csv,
        f"bad value in column '{bad.column}': {quote(bad.cell or '')} is not {bad.expected}",
        line=line,
        hint=f"{what}; check how {mapping.name} maps the column (index, quaternion or rotation_matrix)",
    )


class _Rows:
    """The rows of the CSV judged chunk by chunk: drops counted, the first failures noted, only kept rows held."""

    def __init__(self, report: IngestReport) -> None:
        self.report = report
        self.rows_before = 0  # rows of the chunks already judged
        self.keep = np.ones(0, dtype=bool)  # the current chunk's rows still kept
        self.first_bad: _Bad | None = None
        self.tallies: dict[str, _Tally] = {}
        self.kept = _Kept()

    def start(self, n: int) -> None:
        self.keep = np.ones(n, dtype=bool)

    def reject(self, bad: _Bool, label: str, cells: pl.Series | None = None, expected: str = "") -> None:
        """Drop the rows ``bad`` of the current chunk as ``"bad value in <label>"`` (each row counted once)."""
        bad = bad & self.keep
        if not bad.any():
            return
        self.report.drop(f"bad value in {label}", int(bad.sum()))
        row = int(np.flatnonzero(bad)[0])
        if self.first_bad is None or self.rows_before + row < self.first_bad.row:
            cell = None if cells is None else cells[row]
            self.first_bad = _Bad(self.rows_before + row, label, cell, expected)
        self.keep[bad] = False

    def tally(self, label: str, reached: _Bool, passed: _Bool, cells: pl.Series, expected: str = "") -> None:
        """Count the rows of the current chunk that reached a check and passed it (a whole-file verdict)."""
        counts = self.tallies.setdefault(label, _Tally())
        counts.reached += int(np.count_nonzero(reached))
        counts.passed += int(np.count_nonzero(passed & reached))
        failed = np.flatnonzero(reached & ~passed)
        if counts.first_failed is None and failed.size:
            counts.first_failed = _Bad(self.rows_before + int(failed[0]), label, cells[int(failed[0])], expected)

    def finish_chunk(self, device_ns: npt.NDArray[np.int64], values: dict[str, Any]) -> None:
        self.kept.add(device_ns, values, self.keep)
        self.rows_before += len(self.keep)


def _chunk_values(
    chunk: pl.DataFrame, columns: list[_Column], attitude: _Attitude | None, stream: str, rows: _Rows
) -> dict[str, Any]:
    """The canonical values of one chunk's rows (numpy arrays, Arrow arrays for text), rejecting bad cells."""
    schema = reader_schema(stream)
    n = chunk.height
    values: dict[str, Any] = {}
    for column in columns:
        field = schema.field(column.field)
        if pa.types.is_string(field.type):
            if column.column is None:
                values[column.field] = arrowcols.repeated_strings(str(column.constant), n)
            else:
                text = chunk[column.column]
                if not field.nullable:
                    rows.reject(text.is_null().to_numpy(), column.column)
                values[column.field] = text.fill_null("").to_arrow()
            continue
        if column.column is None:
            raw = np.full(n, float(column.constant if column.constant is not None else np.nan))
        else:
            text = chunk[column.column].str.strip_chars()
            present = (text.is_not_null() & (text != "")).to_numpy()
            if column.index is None:
                parsed = text.cast(pl.Float64, strict=False)
                expected = ""
            else:
                parsed = _cell_element(text, column.index)
                expected = _expected_cell(column.index, None)
                rows.tally(column.column, present, parsed.is_not_null().to_numpy(), text, expected)
            unreadable = parsed.is_null().to_numpy() & present
            missing = parsed.is_null().to_numpy()
            rows.reject(unreadable | (missing & (not field.nullable)), column.column, text, expected)
            raw = parsed.fill_null(np.nan).to_numpy()
        converted = _convert(column, raw, _canonical_unit(stream, column.field))
        if pa.types.is_integer(field.type):
            info = np.iinfo(field.type.to_pandas_dtype())
            finite = np.isfinite(converted)
            fits = finite & (np.round(converted) == converted) & (converted >= info.min) & (converted <= info.max)
            label = column.column if column.column is not None else f"value of {column.field}"
            rows.reject(~fits & (finite | (not field.nullable)), label)
        values[column.field] = converted
    if attitude is not None:
        text = chunk[attitude.column].str.strip_chars()
        numbers, readable = _cell_numbers(text, attitude.shape)
        expected = _expected_cell(None, attitude.shape)
        present = (text.is_not_null() & (text != "")).to_numpy()
        rows.tally(attitude.column, present, readable, text, expected)
        rows.reject(~readable, attitude.column, text, expected)
        values[attitude.source] = numbers
    return values


def _attitude_angles(attitude: _Attitude, numbers: _Float, ned: bool) -> tuple[_Float, _Float, _Float]:
    """Roll, pitch and yaw (rad, ENU/FLU) of the quaternions (n, 4) or row-major matrices (n, 9) of the cells."""
    if attitude.source == "quaternion":
        wxyz = numbers[:, _QUATERNION_ORDERS[attitude.order]]
        return enu_flu_euler_from_ned_frd_quaternion(wxyz) if ned else euler_from_quaternion(wxyz)
    matrices = numbers.reshape(-1, 3, 3)
    if ned:
        matrices = _NED_TO_ENU @ matrices @ _FRD_TO_FLU
    return euler_from_matrix(matrices)


def read(path: str | Path | RawSource, *, strict: bool = False, timezone: str = "UTC") -> ReadResult:
    """Read a CSV through its TOML mapping into one canonical stream.

    Args:
        path: the mapping file, or the CSV with ``<csv name>.mapping.toml`` next to it; a
            :class:`~windscope.ingest.common.RawSource` of the CSV already read, or of the pair bundled by
            :func:`~windscope.ingest.mapped_source.bundle_bytes` (as an ingest archives it), is decoded from its
            bytes.
        strict: raise on the first row whose time or a required value does not parse.
        timezone: the campaign's zone (its ``site.timezone``), for stamps without an offset when the
            mapping gives no ``time.timezone``.

    Returns:
        ``{stream: table}``, the report (``records["csv row"]``, drops per column) and an identity
        clock (method ``"mapped-csv-time"``, uncertainty from ``time.uncertainty_s``).

    Raises:
        ManifestError: the mapping names an unknown stream, field, unit or column, mixes dimensions,
            or points outside its folder.
        FormatError: strict mode and a row does not parse; no row's time stamp, or no cell of a vector
            column, can be read; or the CSV cannot be read at all.
        TruncatedFileError: strict mode and the last row has no newline.
        ReaderOptionError: ``timezone`` is not a time zone.
    """
    given = path.path if isinstance(path, RawSource) else Path(path)
    # An ingest hands on the pair as one bundle (mapping and CSV, read and hashed once): both are decoded from it.
    bundle = unbundle(path.data, given) if isinstance(path, RawSource) and is_bundle(path.data) else None
    if bundle is None:
        mapping = _find_mapping(given)
        config = load_mapping(mapping)
    else:
        mapping = given if given.name.endswith(".toml") else given.with_name(bundle.mapping_name)
        config = parse_mapping(mapping, bundle.mapping)
    stream = config.get("stream")
    if stream not in STREAMS:
        raise ManifestError(mapping, "stream", f"unknown stream {stream!r} (streams: {', '.join(STREAMS)})")
    if not isinstance(config.get("file"), str):
        raise ManifestError(mapping, "file", "the CSV file name is missing")
    csv = inside(mapping, config["file"], "file") if bundle is None else mapping.parent / bundle.csv_name
    frame = config.get("frame", {})
    global_frame, body_frame = str(frame.get("global", "ENU")), str(frame.get("body", "FLU"))
    if global_frame not in {"ENU", "NED"}:
        raise ManifestError(mapping, "frame.global", f"'{global_frame}' is not ENU or NED")
    if body_frame not in {"FLU", "FRD"}:
        raise ManifestError(mapping, "frame.body", f"'{body_frame}' is not FLU or FRD")
    if stream == "attitude" and (global_frame == "NED") != (body_frame == "FRD"):
        raise ManifestError(mapping, "frame", "attitude angles need global/body frames NED/FRD or ENU/FLU together")
    time = config.get("time")
    if not isinstance(time, dict) or not isinstance(time.get("column"), str):
        raise ManifestError(mapping, "time.column", "a [time] table with the time stamp column is needed")
    _check_time_format(mapping, time)
    zone = _time_zone(mapping, time, timezone)
    start_ns = _start_ns(mapping, time, zone)
    columns, attitude = _parse_columns(mapping, config, stream, global_frame)
    schema = reader_schema(stream)
    _check_required(mapping, stream, columns, attitude)

    if bundle is not None:
        data = bundle.csv
    else:
        _, data = read_source(path if isinstance(path, RawSource) and given.resolve() == csv else csv)
    skip_rows = int(config.get("skip_rows", 0))
    report = IngestReport(path=str(csv), format=FORMAT, size_bytes=len(data))
    rows = _Rows(report)
    cut = not ends_with_newline(data)
    last_row_cut = False
    for is_last, chunk in _chunks(csv, data, str(config.get("delimiter", ",")), skip_rows):
        if rows.rows_before == 0:
            _check_columns(mapping, csv, chunk, time, columns, attitude)
        rows.start(chunk.height)
        if is_last and cut and chunk.height:
            # Without its newline the last row may have lost digits ("2.75" -> "2.7"): it cannot be trusted.
            last_row_cut = True
            report.truncated = True
            report.drop("truncated")
            rows.keep[-1] = False
        time_text = chunk[time["column"]]
        device_series = _parse_time(time, zone, start_ns, time_text)
        bad_time = device_series.is_null().to_numpy()
        rows.tally(time["column"], rows.keep.copy(), ~bad_time, time_text)
        rows.reject(bad_time, time["column"])
        values = _chunk_values(chunk, columns, attitude, stream, rows)
        rows.finish_chunk(device_series.fill_null(0).to_numpy().astype(np.int64), values)
    report.count("csv row", rows.rows_before)

    if strict and last_row_cut:
        raise TruncatedFileError(
            csv,
            "the last row has no newline, so it may be cut off",
            line=data.count(b"\n") + 1,
            hint="end the file with a newline, or read without strict to drop that row",
        )
    for label, tally in rows.tallies.items():
        if tally.reached and not tally.passed and tally.first_failed is not None:
            # Not one row has a readable value here: the mapping (the stamps' form, a cell's shape) is wrong.
            line = tally.first_failed.row + skip_rows + 2  # the header is line skip_rows + 1
            if label == time["column"]:
                raise _time_error(csv, data, mapping, time, line)
            raise _cell_error(csv, mapping, line, tally.first_failed, strict=False)
    if strict and rows.first_bad is not None:
        bad = rows.first_bad
        line = skip_rows + bad.row + 2
        if bad.column == time["column"]:
            raise _time_error(csv, data, mapping, time, line)
        if bad.expected:
            raise _cell_error(csv, mapping, line, bad, strict=True)
        raise FormatError(
            csv, f"bad value in column '{bad.column}'", line=line, hint="fix the row or read without strict to drop it"
        )

    device_ns, values = rows.kept.joined()
    n = len(device_ns)
    if attitude is not None:
        numbers = values.pop(attitude.source)
        values.update(zip(_EULER, _attitude_angles(attitude, numbers, global_frame == "NED"), strict=True))
    _to_canonical_frames(values, stream, global_frame, body_frame, attitude is not None, n)
    if stream == "wind_ref":
        if "speed" not in values and "wind_e" in values and "wind_n" in values:
            values["speed"] = np.hypot(values["wind_e"], values["wind_n"])
        if "wind_e" not in values and "wind_n" not in values and "speed" in values and "direction" in values:
            toward = np.radians(values["direction"]) + np.pi  # direction is where the wind comes from
            values["wind_e"] = values["speed"] * np.sin(toward)
            values["wind_n"] = values["speed"] * np.cos(toward)
    if "instance" in schema.names and "instance" not in values:
        values["instance"] = np.zeros(n)
    uncertainty_s = float(time.get("uncertainty_s", 1.0))
    clock = ClockModel(
        offset_ns=0,
        drift_ppm=0.0,
        d0_ns=int(device_ns.min()) if device_ns.size else 0,
        uncertainty_s=uncertainty_s,
        method="mapped-csv-time",
        note=f"stamps of {csv.name} as mapped by {mapping.name}",
    )
    streams = drop_out_of_range({stream: stream_table(stream, device_ns, clock, values)}, report)
    return ReadResult(streams=streams, report=report, clock=clock)


def _check_required(mapping: Path, stream: str, columns: list[_Column], attitude: _Attitude | None) -> None:
    """Refuse a mapping that leaves a required field of the stream without a column, a value or a derivation."""
    produced = {c.field for c in columns} | (set(_EULER) if attitude is not None else set())
    if stream == "wind_ref" and {"wind_e", "wind_n"} <= produced:
        produced.add("speed")
    if stream == "wind_ref" and {"speed", "direction"} <= produced:
        produced |= {"wind_e", "wind_n"}
    produced.add("instance")  # 0 unless mapped
    schema = reader_schema(stream)
    missing = [f.name for f in schema if not f.nullable and f.name not in produced and not f.name.endswith("ns")]
    if missing:
        raise ManifestError(
            mapping, "columns", f"stream '{stream}' needs {', '.join(missing)}: map a column or a value"
        )


def _check_columns(
    mapping: Path,
    csv: Path,
    chunk: pl.DataFrame,
    time: dict[str, Any],
    columns: list[_Column],
    attitude: _Attitude | None,
) -> None:
    """Refuse a mapping that names a column the CSV's header does not have."""
    needed = [("time.column", time["column"])] + [(f"columns.{c.field}", c.column) for c in columns]
    if attitude is not None:
        needed.append((f"columns.{attitude.source}", attitude.column))
    for key, name in needed:
        if name is not None and name not in chunk.columns:
            raise ManifestError(
                mapping, key, f"column '{name}' is not in {csv.name} (columns: {', '.join(chunk.columns)})"
            )


def _to_canonical_frames(
    values: dict[str, Any], stream: str, global_frame: str, body_frame: str, angles_converted: bool, n: int
) -> None:
    """Turn FRD body components to FLU and NED verticals to up, in place; NED/FRD Euler angles to ENU/FLU."""
    if body_frame == "FRD":
        for name in _BODY_FLIPPED:
            if name in values:
                values[name] = -values[name]
    if global_frame == "NED":
        for name in _VERTICALS:
            if name in values:
                values[name] = -values[name]
        if stream == "attitude" and not angles_converted:
            enu_angles = enu_flu_euler_from_ned_frd(*(values.get(name, np.full(n, np.nan)) for name in _EULER))
            values.update({name: angle for name, angle in zip(_EULER, enu_angles, strict=True) if name in values})
