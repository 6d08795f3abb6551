"""Mapped CSV: other teams' data turned into a canonical stream by a small TOML mapping file.

A mapping describes one CSV and the one canonical stream it feeds. A full example, for a wind station
logging ``timestamp,u,v,ws,wd,temp``::

    file = "station_east.csv"      # the CSV, relative to this mapping file; may not leave its folder
    stream = "wind_ref"            # imu | attitude | gnss | position | rotors | wind_ref | events | params
    delimiter = ","                # optional, default ","
    skip_rows = 0                  # optional: lines to skip before the header line

    [time]
    column = "timestamp"
    format = "auto"                # auto | iso8601 | unix_s | unix_ms | unix_us | unix_ns | "strftime:%d/%m/%Y %H:%M"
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
``"bad value in <column>"``; in strict mode the first one raises with its line number.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import polars as pl
import pyarrow as pa

from windscope.errors import FormatError, ManifestError, ReaderOptionError, TruncatedFileError
from windscope.ingest.clock import ClockModel
from windscope.ingest.common import MAPPING_SUFFIX
from windscope.ingest.report import IngestReport, ReadResult
from windscope.ingest.tables import drop_out_of_range, stream_table
from windscope.ingest.timestamps import ACCEPTED_FORMS, parse_stamps, quote, utc_from_local, zone_problem
from windscope.physics import enu_flu_euler_from_ned_frd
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
_STAMP_FORMATS = ("auto", "iso8601")
_BODY_FLIPPED = ("acc_y", "acc_z", "gyr_y", "gyr_z")
_VERTICALS = ("vel_u", "wind_u", "pos_u")


@dataclass(frozen=True)
class _Column:
    field: str
    column: str | None
    constant: float | str | None
    unit: str
    scale: float
    offset: float


def _find_mapping(path: Path) -> Path:
    if path.name.endswith(".toml"):
        return path
    sibling = path.with_name(path.name + MAPPING_SUFFIX)
    if sibling.is_file():
        return sibling
    raise ManifestError(path, "file", f"no mapping file: expected {sibling.name} next to the CSV")


def _inside(mapping: Path, relative: str, key: str) -> Path:
    folder = mapping.parent.resolve()
    target = (folder / relative).resolve()
    if not target.is_relative_to(folder):
        raise ManifestError(mapping, key, f"'{relative}' is outside the mapping file's folder {folder}")
    if not target.is_file():
        raise ManifestError(mapping, key, f"'{relative}' does not exist next to the mapping file")
    return target


def _load(mapping: Path) -> dict[str, Any]:
    try:
        with open(mapping, "rb") as handle:
            return tomllib.load(handle)
    except tomllib.TOMLDecodeError as err:
        raise ManifestError(mapping, "(file)", f"not valid TOML: {err}") from err


def _canonical_unit(stream: str, field: str) -> str:
    metadata: dict[bytes, bytes] = reader_schema(stream).field(field).metadata or {}
    return metadata.get(b"unit", b"").decode()


def _parse_columns(mapping: Path, config: dict[str, Any], stream: str, global_frame: str) -> list[_Column]:
    spec = STREAMS[stream]
    mappable = set(spec.names) - {"utc_ns", "device_ns"}
    raw = config.get("columns")
    if not isinstance(raw, dict) or not raw:
        raise ManifestError(mapping, "columns", "a [columns] table mapping canonical fields to CSV columns is needed")
    columns: list[_Column] = []
    for key, value in raw.items():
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
        unknown = set(entry) - {"column", "value", "unit", "scale", "offset"}
        if unknown:
            raise ManifestError(mapping, f"columns.{key}", f"unknown keys {sorted(unknown)}")
        if ("column" in entry) == ("value" in entry):
            raise ManifestError(mapping, f"columns.{key}", "give exactly one of 'column' or 'value'")
        target_unit = _canonical_unit(stream, field)
        unit = str(entry.get("unit", target_unit))
        if unit not in UNITS:
            raise ManifestError(mapping, f"columns.{key}.unit", f"unknown unit '{unit}' (known: {', '.join(UNITS)})")
        is_text = pa.types.is_string(reader_schema(stream).field(field).type)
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
            )
        )
    return columns


def _parse_time(time: dict[str, Any], zone: str, values: pl.Series) -> pl.Series:
    """Nanoseconds since the Unix epoch (UTC) for each row, null where the stamp does not parse."""
    fmt = str(time.get("format", "auto"))
    text = values.str.strip_chars()
    if fmt in _TIME_FORMATS:
        factor = _TIME_FORMATS[fmt]
        # Decimal stamps are split at the point so that 1714557600.25 s stays exact in integer ns;
        # only other spellings (1.7e9) go through float.
        parts = text.str.extract_groups(r"^([+-]?)(\d+)(?:\.(\d{1,9})\d*)?$")
        sign = pl.Series(np.where(parts.struct.field("1").to_numpy() == "-", -1, 1))
        whole = parts.struct.field("2").cast(pl.Int64, strict=False)
        fraction = parts.struct.field("3").fill_null("0").str.pad_end(9, "0").cast(pl.Int64, strict=False)
        exact = sign * (whole * factor + fraction * factor // 1_000_000_000)
        approximate = (text.cast(pl.Float64, strict=False) * factor).round().cast(pl.Int64, strict=False)
        return exact.fill_null(approximate)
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
    if fmt not in _TIME_FORMATS and fmt not in _STAMP_FORMATS and not fmt.startswith("strftime:"):
        known = ", ".join([*_STAMP_FORMATS, *_TIME_FORMATS])
        raise ManifestError(mapping, "time.format", f"unknown time format '{fmt}' ({known}, strftime:...)")


def _time_error(csv: Path, mapping: Path, time: dict[str, Any], line: int) -> FormatError:
    fmt = str(time.get("format", "auto"))
    forms = ACCEPTED_FORMS if fmt in _STAMP_FORMATS else f"time.format = {fmt!r}"
    return FormatError(
        csv,
        f"the time stamp in column '{time['column']}' is not in a form windscope reads: {quote(_csv_line(csv, line))}",
        line=line,
        hint=f"accepted: {forms}; fix the row, or set the [time] format in {mapping.name}",
    )


def _csv_line(csv: Path, line: int) -> str:
    """Line ``line`` (1-based) of the CSV as text, for an error message."""
    with open(csv, encoding="utf-8", errors="replace", newline="") as handle:
        for number, text in enumerate(handle, start=1):
            if number == line:
                return text.rstrip("\n")
    return ""


def _read_csv(mapping: Path, csv: Path, delimiter: str, skip_rows: int) -> pl.DataFrame:
    options: dict[str, Any] = {
        "separator": delimiter,
        "skip_rows": skip_rows,
        "infer_schema": False,
        "truncate_ragged_lines": True,
        "encoding": "utf8-lossy",  # a damaged byte spoils its own row (a bad value), not the whole file
    }
    try:
        return pl.read_csv(csv, **options)
    except (pl.exceptions.PolarsError, UnicodeDecodeError) as err:
        first_error = err
    try:
        # A stray quote character swallows the rest of the file; without quoting every other row still parses.
        return pl.read_csv(csv, quote_char=None, **options)
    except (pl.exceptions.PolarsError, UnicodeDecodeError):
        raise FormatError(csv, f"not a readable CSV file ({first_error})", line=skip_rows + 1) from first_error


def _convert(column: _Column, values: npt.NDArray[np.float64], target_unit: str) -> npt.NDArray[np.float64]:
    _, scale_from, offset_from = UNITS[column.unit]
    _, scale_to, offset_to = UNITS.get(target_unit, ("none", 1.0, 0.0))
    base = (values * column.scale + column.offset) * scale_from + offset_from
    converted: npt.NDArray[np.float64] = (base - offset_to) / scale_to
    return converted


def read(path: str | Path, *, strict: bool = False, timezone: str = "UTC") -> ReadResult:
    """Read a CSV through its TOML mapping into one canonical stream.

    Args:
        path: the mapping file, or the CSV with ``<csv name>.mapping.toml`` next to it.
        strict: raise on the first row whose time or a required value does not parse.
        timezone: the campaign's zone (its ``site.timezone``), for stamps without an offset when the
            mapping gives no ``time.timezone``.

    Returns:
        ``{stream: table}``, the report (``records["csv row"]``, drops per column) and an identity
        clock (method ``"mapped-csv-time"``, uncertainty from ``time.uncertainty_s``).

    Raises:
        ManifestError: the mapping names an unknown stream, field, unit or column, mixes dimensions,
            or points outside its folder.
        FormatError: strict mode and a row does not parse, no row's time stamp parses, or the CSV cannot be
            read at all.
        ReaderOptionError: ``timezone`` is not a time zone.
    """
    mapping = _find_mapping(Path(path))
    config = _load(mapping)
    stream = config.get("stream")
    if stream not in STREAMS:
        raise ManifestError(mapping, "stream", f"unknown stream {stream!r} (streams: {', '.join(STREAMS)})")
    if not isinstance(config.get("file"), str):
        raise ManifestError(mapping, "file", "the CSV file name is missing")
    csv = _inside(mapping, config["file"], "file")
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
    columns = _parse_columns(mapping, config, stream, global_frame)

    skip_rows = int(config.get("skip_rows", 0))
    frame_data = _read_csv(mapping, csv, str(config.get("delimiter", ",")), skip_rows)
    for key, name in [("time.column", time["column"])] + [(f"columns.{c.field}", c.column) for c in columns]:
        if name is not None and name not in frame_data.columns:
            raise ManifestError(
                mapping, key, f"column '{name}' is not in {csv.name} (columns: {', '.join(frame_data.columns)})"
            )

    report = IngestReport(path=str(csv), format=FORMAT, size_bytes=csv.stat().st_size)
    n = frame_data.height
    report.count("csv row", n)
    schema = reader_schema(stream)
    keep = np.ones(n, dtype=bool)
    first_bad: tuple[int, str] | None = None

    def reject(bad: npt.NDArray[np.bool_], column: str) -> None:
        nonlocal first_bad
        bad = bad & keep
        if not bad.any():
            return
        report.drop(f"bad value in {column}", int(bad.sum()))
        row = int(np.flatnonzero(bad)[0])
        if first_bad is None or row < first_bad[0]:
            first_bad = (row, column)
        keep[bad] = False

    with open(csv, "rb") as handle:
        handle.seek(max(csv.stat().st_size - 1, 0))
        last_row_cut = n > 0 and handle.read(1) not in {b"\n", b""}
    if last_row_cut:
        # Without its newline the last row may have lost digits ("2.75" -> "2.7"): it cannot be trusted.
        if strict:
            raise TruncatedFileError(
                csv,
                "the last row has no newline, so it may be cut off",
                line=skip_rows + n + 1,
                hint="end the file with a newline, or read without strict to drop that row",
            )
        report.truncated = True
        report.drop("truncated")
        keep[-1] = False

    device_series = _parse_time(time, zone, frame_data[time["column"]])
    bad_time = device_series.is_null().to_numpy()
    if keep.any() and bad_time[keep].all():
        # Not one complete row has a time this mapping can read: the stamps' form, not a row, is wrong.
        raise _time_error(csv, mapping, time, int(np.flatnonzero(keep)[0]) + skip_rows + 2)
    reject(bad_time, time["column"])
    device_ns = device_series.fill_null(0).to_numpy().astype(np.int64)

    values: dict[str, Any] = {}
    for column in columns:
        field = schema.field(column.field)
        if pa.types.is_string(field.type):
            if column.column is None:
                values[column.field] = [str(column.constant)] * n
            else:
                text = frame_data[column.column]
                if not field.nullable:
                    reject(text.is_null().to_numpy(), column.column)
                values[column.field] = text.fill_null("").to_list()
            continue
        if column.column is None:
            raw = np.full(n, float(column.constant if column.constant is not None else np.nan))
        else:
            text = frame_data[column.column].str.strip_chars()
            parsed = text.cast(pl.Float64, strict=False)
            unparseable = (parsed.is_null() & text.is_not_null() & (text != "")).to_numpy()
            missing = parsed.is_null().to_numpy()
            reject(unparseable | (missing & (not field.nullable)), column.column)
            raw = parsed.fill_null(np.nan).to_numpy()
        converted = _convert(column, raw, _canonical_unit(stream, column.field))
        if pa.types.is_integer(field.type):
            info = np.iinfo(field.type.to_pandas_dtype())
            finite = np.isfinite(converted)
            fits = finite & (np.round(converted) == converted) & (converted >= info.min) & (converted <= info.max)
            label = column.column if column.column is not None else f"value of {column.field}"
            reject(~fits & (finite | (not field.nullable)), label)
        values[column.field] = converted

    if body_frame == "FRD":
        for name in _BODY_FLIPPED:
            if name in values:
                values[name] = -values[name]
    if global_frame == "NED":
        for name in _VERTICALS:
            if name in values:
                values[name] = -values[name]
        if stream == "attitude":
            angles = ("roll", "pitch", "yaw")
            enu_angles = enu_flu_euler_from_ned_frd(*(values.get(name, np.full(n, np.nan)) for name in angles))
            values.update({name: angle for name, angle in zip(angles, enu_angles, strict=True) if name in values})
    if stream == "wind_ref":
        if "speed" not in values and "wind_e" in values and "wind_n" in values:
            values["speed"] = np.hypot(values["wind_e"], values["wind_n"])
        if "wind_e" not in values and "wind_n" not in values and "speed" in values and "direction" in values:
            toward = np.radians(values["direction"]) + np.pi  # direction is where the wind comes from
            values["wind_e"] = values["speed"] * np.sin(toward)
            values["wind_n"] = values["speed"] * np.cos(toward)
    if "instance" in schema.names and "instance" not in values:
        values["instance"] = np.zeros(n)
    missing_required = [f.name for f in schema if not f.nullable and f.name not in values and not f.name.endswith("ns")]
    if missing_required:
        raise ManifestError(
            mapping, "columns", f"stream '{stream}' needs {', '.join(missing_required)}: map a column or a value"
        )

    if strict and first_bad is not None:
        row, bad_column = first_bad
        if bad_column == time["column"]:
            raise _time_error(csv, mapping, time, skip_rows + row + 2)
        raise FormatError(
            csv,
            f"bad value in column '{bad_column}'",
            line=skip_rows + row + 2,  # the header is line skip_rows + 1
            hint="fix the row or read without strict to drop it",
        )
    kept = {
        k: (v[keep] if isinstance(v, np.ndarray) else [x for x, ok in zip(v, keep, strict=True) if ok])
        for k, v in values.items()
    }
    device_ns = device_ns[keep]
    uncertainty_s = float(time.get("uncertainty_s", 1.0))
    clock = ClockModel(
        offset_ns=0,
        drift_ppm=0.0,
        d0_ns=int(device_ns.min()) if device_ns.size else 0,
        uncertainty_s=uncertainty_s,
        method="mapped-csv-time",
        note=f"stamps of {csv.name} as mapped by {mapping.name}",
    )
    streams = drop_out_of_range({stream: stream_table(stream, device_ns, clock, kept)}, report)
    return ReadResult(streams=streams, report=report, clock=clock)
