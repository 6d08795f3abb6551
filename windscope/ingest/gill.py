"""Gill WindSonic (2-axis) and WindMaster (3-axis) ASCII reader: the ``wind_ref`` stream.

A line is the logging computer's stamp (optional; then a space, tab or comma) followed by the instrument's
sentence ``<STX>body<ETX>HH`` (``HH`` = XOR of the body bytes, the ones strictly between STX and ETX) or
the WindSonic NMEA form ``$IIMWV,DDD,R,SSS.SS,M,A*HH`` (XOR between ``$`` and ``*``). The body layout is
detected per file from the field count and shapes:

- WindSonic polar ``Q,DDD,SSS.SS,M,SS,`` (direction empty below the speed threshold),
- WindSonic UV ``Q,+UUU.UU,+VVV.VV,M,SS,``,
- WindMaster UVW ``Q,+UUU.UU,+VVV.VV,+WWW.WW,M,+CCC.CC,+TTT.TT,SS,`` (analogue fields may follow),
- WindMaster polar ``Q,DDD,MMM.MM,+WWW.WW,M,+CCC.CC,+TTT.TT,SS,``,
- NMEA ``MWV`` (status ``A`` valid, ``V`` invalid).

Units M (m/s), N (knots), P (mph), K (km/h), F (ft/min) and MWV's S (mph) are converted to m/s; the speed of
sound is converted with the line's unit too (the simulator and the instruments' default both write M).

Sign convention (fixed by this project, the same in :mod:`windscope.sim.gill_writer`): U is the air
velocity toward the instrument's North mark, V toward its West; a polar direction D (where the wind comes
from) with speed S means, in the instrument frame, ``east = -S sin D`` and ``north = -S cos D``. The
instrument frame is rotated to ENU by ``north_offset_deg``, the true azimuth (clockwise from North) of the
instrument's North mark; MWV sentences with reference ``T`` are already true and are not rotated. Where the
instrument left the direction empty (calm), ``wind_e`` and ``wind_n`` are 0 and ``direction`` is null; for
UV layouts the direction is computed and null when the speed is exactly zero.

Accounting: lines with a bad checksum are dropped as ``"checksum"``, lines whose status is not OK as
``"status NN"`` (one reason per code), lines that do not parse as ``"malformed"`` and a final line cut off
without its newline as ``"truncated"``. Whitespace-only lines hold no record and are skipped.

Time stamps, in the forms people write them (:mod:`windscope.ingest.timestamps`):

=============================================  ====================================  ===========================
form                                           example                               read as
=============================================  ====================================  ===========================
ISO 8601, ``Z``                                ``2025-08-12T12:00:00.003Z``          UTC
ISO 8601, UTC offset ``±HH:MM``                ``2025-08-12T12:00:00.003+00:00``     local time at that offset
ISO 8601, UTC offset ``±HHMM`` or ``±HH``      ``2025-08-12 07:00:00-0500``          local time at that offset
ISO 8601, no offset                            ``2025-08-12 14:00:00.5``             ``timezone`` (the campaign's)
Unix seconds                                   ``1754999999.25``                     seconds since 1970, UTC
=============================================  ====================================  ===========================

``T`` or a space between date and time, any number of fractional digits (read to the nanosecond), seconds
optional; an offset may move the date. A stamp in any other form is damage on that line (``"malformed"``);
when no line's stamp is understood the read fails with the first such line quoted and the forms named.

Time: ``device_ns`` is the logging computer's stamp in UTC and the clock model the identity (method
``"logger-stamp"``, 5 ms: the logger is NTP-disciplined). Unstamped logs need ``rate_hz``; then
``device_ns`` is the line index (whitespace-only lines excluded) times ``1e9 / rate_hz`` and there is no clock.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc

from windscope.errors import CorruptFileError, FormatError, ReaderOptionError
from windscope.ingest.clock import ClockModel
from windscope.ingest.common import (
    HEX_DIGITS,
    drop_by_reason,
    last_line_cut,
    read_source,
    split_lines,
    string_buffers,
    xor_of,
)
from windscope.ingest.report import IngestReport, ReadResult
from windscope.ingest.tables import drop_out_of_range, stream_table
from windscope.ingest.timestamps import ACCEPTED_FORMS, parse_stamps, quote, zone_problem

__all__ = ["ETX", "LAYOUTS", "STX", "read", "sentence_checksums"]

STX, ETX = "\x02", "\x03"
# Whatever stands before the sentence and its one separator (beginning and ending with neither a separator nor
# the sentence) is the line's stamp, parsed on its own: a stamp in a form not understood is then told apart from a
# line that is no sentence.
_LINE = (
    r"^(?:(?P<stamp>[^\x02$ \t,](?:[^\x02$]*[^\x02$ \t,])?)[ \t,])?"
    r"(?:\x02(?P<body>[^\x02\x03]*)\x03(?P<cs>[0-9A-Fa-f]{2})|\$(?P<nbody>[^$*]*)\*(?P<ncs>[0-9A-Fa-f]{2}))"
    r"[ \t]*\r?$"
)
_UNSIGNED = r"\d+(?:\.\d+)?"
_SIGNED = r"[+-]\d+(?:\.\d+)?"
_ANALOGUE = r"(?:[+-]?[0-9.]+,?)*"
LAYOUTS: dict[str, str] = {
    "windsonic-polar": (
        rf"^(?P<id>[A-Z]),(?P<dir>\d{{1,3}})?,(?P<speed>{_UNSIGNED}),(?P<unit>[MNPKF]),(?P<status>[0-9A-F]{{2}}),$"
    ),
    "windsonic-uv": (
        rf"^(?P<id>[A-Z]),(?P<u>{_SIGNED}),(?P<v>{_SIGNED}),(?P<unit>[MNPKF]),(?P<status>[0-9A-F]{{2}}),$"
    ),
    "windmaster-uvw": (
        rf"^(?P<id>[A-Z]),(?P<u>{_SIGNED}),(?P<v>{_SIGNED}),(?P<w>{_SIGNED}),(?P<unit>[MNPKF]),"
        rf"(?P<sos>{_SIGNED}),(?P<temp>{_SIGNED}),(?P<status>[0-9A-F]{{2}}),{_ANALOGUE}$"
    ),
    "windmaster-polar": (
        rf"^(?P<id>[A-Z]),(?P<dir>\d{{1,3}})?,(?P<speed>{_UNSIGNED}),(?P<w>{_SIGNED}),(?P<unit>[MNPKF]),"
        rf"(?P<sos>{_SIGNED}),(?P<temp>{_SIGNED}),(?P<status>[0-9A-F]{{2}}),{_ANALOGUE}$"
    ),
    "windsonic-nmea": (
        rf"^(?P<talker>[A-Z]{{2}})MWV,(?P<dir>{_UNSIGNED})?,(?P<ref>[RT]),(?P<speed>{_UNSIGNED}),"
        r"(?P<unit>[MNKPS]),(?P<status>[AV])$"
    ),
}
_OK_STATUS = {"00", "A"}
_TO_MPS = {"M": 1.0, "N": 1852.0 / 3600.0, "P": 0.44704, "S": 0.44704, "K": 1.0 / 3.6, "F": 0.00508}
_STRICT_HINT = "read without strict=True to skip such lines and keep the rest"
_Float = npt.NDArray[np.float64]


def read(
    path: str | Path,
    *,
    strict: bool = False,
    north_offset_deg: float = 0.0,
    rate_hz: float | None = None,
    timezone: str = "UTC",
) -> ReadResult:
    """Read a Gill anemometer ASCII log into the ``wind_ref`` stream.

    Args:
        path: the text log.
        strict: raise on the first truncated, malformed or checksum-failing line.
        north_offset_deg: true azimuth of the instrument's North mark (deg clockwise from true North).
        rate_hz: the instrument's output rate, required only for logs without time stamps.
        timezone: the zone of stamps written without a UTC offset: an IANA name (the campaign's
            ``site.timezone``), ``"UTC"`` or an offset like ``"+02:00"``.

    Returns:
        ``ReadResult`` with ``{"wind_ref": table}``, the report and the identity logger-stamp clock
        (``None`` for unstamped logs).

    Raises:
        FormatError: unreadable file, an unstamped log without ``rate_hz``, stamps of which none is in an
            accepted form, or (strict) a malformed line or stamp.
        CorruptFileError: (strict) a line whose checksum does not match.
        TruncatedFileError: (strict) the last line is cut off.
        ReaderOptionError: ``timezone`` is not a time zone.
    """
    problem = zone_problem(timezone)
    if problem is not None:
        raise ReaderOptionError(f"{path}: option timezone of the gill reader: {problem}")
    path, data = read_source(path)
    report = IngestReport(path=str(path), format="gill", size_bytes=len(data))
    lines, ends_with_newline = split_lines(data)
    raw = pa.array(lines, type=pa.large_string())
    line_numbers = np.arange(1, len(lines) + 1)
    content = pc.not_equal(pc.utf8_trim_whitespace(raw), "").to_numpy(zero_copy_only=False)
    raw, line_numbers = raw.filter(pa.array(content)), line_numbers[content]
    sample_index = np.arange(line_numbers.size)

    parts = pc.extract_regex(raw, _LINE)
    framed_ok = parts.is_valid().to_numpy(zero_copy_only=False)
    parts = parts.fill_null({"stamp": "", "body": "", "cs": "", "nbody": "", "ncs": ""})
    framed = pc.not_equal(parts.field("cs"), "").to_numpy(zero_copy_only=False)
    body = pc.if_else(pa.array(framed), parts.field("body"), parts.field("nbody"))
    stated = _hex_value(pc.if_else(pa.array(framed), parts.field("cs"), parts.field("ncs")))
    checksum_ok = framed_ok & (sentence_checksums(body) == stated)

    layout_name, layout = _detect_layout(body.filter(pa.array(checksum_ok)))
    fields = pc.extract_regex(body, layout)
    layout_ok = checksum_ok & fields.is_valid().to_numpy(zero_copy_only=False)

    stamp = parts.field("stamp")
    has_stamp = pc.not_equal(stamp, "").to_numpy(zero_copy_only=False)
    stamp_ns, stamp_ok = parse_stamps(stamp, timezone=timezone)
    stamp_ok &= has_stamp
    stamped_file = bool(np.any(stamp_ok & framed_ok))
    time_ok = stamp_ok if stamped_file else ~has_stamp
    # A sentence whose checksum holds behind a stamp that is not one: the stamp, not the sentence, is wrong.
    bad_stamp = has_stamp & ~stamp_ok & checksum_ok

    reasons = np.full(line_numbers.size, "", dtype=object)
    reasons[~time_ok | ~layout_ok] = "malformed"
    reasons[framed_ok & ~checksum_ok] = "checksum"
    if not ends_with_newline and line_numbers.size and not layout_ok[-1]:
        reasons[-1] = "truncated"
    status = fields.field("status").fill_null("").to_numpy(zero_copy_only=False)
    damaged = reasons != ""
    if strict and np.any(damaged):
        _raise_first(path, reasons, line_numbers, bad_stamp, lines)
    if not stamped_file and rate_hz is None and np.any(bad_stamp):
        first = int(np.flatnonzero(bad_stamp)[0])
        raise _stamp_error(path, lines, int(line_numbers[first]))
    fault = ~damaged & ~np.isin(status, list(_OK_STATUS))
    reasons[fault] = np.char.add("status ", status[fault].astype(str)).astype(object)
    drop_by_reason(report, reasons)
    if "truncated" in report.dropped:
        report.truncated = True

    keep = reasons == ""
    report.count(layout_name, int(np.count_nonzero(layout_ok)))
    if stamped_file:
        device_ns = stamp_ns[keep]
    elif line_numbers.size:
        if rate_hz is None or not rate_hz > 0:
            raise FormatError(
                path,
                "the lines carry no time stamps, so the samples cannot be placed in time",
                line=int(line_numbers[0]),
                hint="pass rate_hz=<the instrument's output rate> or log through a time-stamping logger",
            )
        device_ns = np.rint(sample_index[keep] * (1e9 / rate_hz)).astype(np.int64)
    else:
        device_ns = np.zeros(0, dtype=np.int64)
    wind = _wind_table(fields.filter(pa.array(keep)), device_ns, layout_name, north_offset_deg)
    table = drop_out_of_range({"wind_ref": wind}, report)["wind_ref"]
    clock: ClockModel | None = None
    if stamped_file and table.num_rows:
        clock = ClockModel(
            offset_ns=0,
            drift_ppm=0.0,
            d0_ns=int(table["device_ns"][0].as_py()),
            uncertainty_s=0.005,
            method="logger-stamp",
            confidence=0.9,
            note="stamps of the NTP-disciplined logging computer",
        )
    elif stamped_file:
        report.warnings.append(
            "no valid sample, so nothing to place in time; set a clock override for this station in campaign.toml"
        )
    else:
        report.warnings.append(
            "the log has no time stamps of its own: utc_ns equals the sample time from rate_hz; "
            "set a clock override for this station in campaign.toml"
        )
    return ReadResult(streams={"wind_ref": table}, report=report, clock=clock)


def _stamp_error(path: Path, lines: list[str], line: int) -> FormatError:
    return FormatError(
        path,
        f"the time stamp is not in a form windscope reads: {quote(lines[line - 1])}",
        line=line,
        hint=f"accepted: {ACCEPTED_FORMS}",
    )


def _raise_first(
    path: Path,
    reasons: npt.NDArray[np.object_],
    line_numbers: npt.NDArray[np.int64],
    bad_stamp: npt.NDArray[np.bool_],
    lines: list[str],
) -> None:
    first = int(np.flatnonzero(reasons != "")[0])
    line = int(line_numbers[first])
    if reasons[first] == "checksum":
        raise CorruptFileError(path, "the sentence checksum does not match its contents", line=line, hint=_STRICT_HINT)
    if reasons[first] == "truncated":
        raise last_line_cut(path, line)
    if bad_stamp[first]:
        raise _stamp_error(path, lines, line)
    raise FormatError(path, "the line is not a Gill sentence of this file's layout", line=line, hint=_STRICT_HINT)


def sentence_checksums(bodies: pa.Array) -> npt.NDArray[np.int64]:
    """The checksum of each sentence body: the XOR of its bytes (-1 for an empty body, which none can match).

    The body is what stands strictly between STX and ETX (or ``$`` and ``*`` in NMEA); the instrument writes
    the checksum as two upper-case hex digits.
    """
    return xor_of(*string_buffers(bodies))


def _hex_value(pairs: pa.Array) -> npt.NDArray[np.int64]:
    """Value of each two-hex-digit string (-2 where there is none)."""
    data, offsets = string_buffers(pairs)
    two = (offsets[1:] - offsets[:-1]) == 2
    result = np.full(len(pairs), -2, dtype=np.int64)
    start = offsets[:-1][two]
    result[two] = HEX_DIGITS[data[start]] * 16 + HEX_DIGITS[data[start + 1]]
    return np.where(result < 0, -2, result)


def _detect_layout(bodies: pa.Array) -> tuple[str, str]:
    """The layout most checksum-valid bodies match (the first layout when there are none)."""
    counts = {name: pc.sum(pc.match_substring_regex(bodies, regex)).as_py() or 0 for name, regex in LAYOUTS.items()}
    name = max(counts, key=lambda key: counts[key])
    return name, LAYOUTS[name]


def _wind_table(fields: pa.StructArray, device_ns: npt.NDArray[np.int64], layout: str, north_offset: float) -> pa.Table:
    n = len(fields)
    names = {fields.type.field(i).name for i in range(fields.type.num_fields)}

    def column(name: str) -> _Float:
        values = pc.cast(pc.if_else(pc.equal(fields.field(name), ""), None, fields.field(name)), pa.float64())
        return np.asarray(values.to_numpy(zero_copy_only=False), dtype=np.float64)

    units = fields.field("unit").to_numpy(zero_copy_only=False).astype(str)
    to_mps = np.ones(n)
    for unit, factor in _TO_MPS.items():
        to_mps[units == unit] = factor
    rotation = np.full(n, np.radians(north_offset))
    if "ref" in names:
        rotation[fields.field("ref").to_numpy(zero_copy_only=False).astype(str) == "T"] = 0.0

    if "speed" in names:
        speed = column("speed") * to_mps
        instrument_dir = column("dir")
        calm = np.isnan(instrument_dir)
        true_dir = np.radians(np.nan_to_num(instrument_dir)) + rotation
        wind_e = np.where(calm, 0.0, -speed * np.sin(true_dir))
        wind_n = np.where(calm, 0.0, -speed * np.cos(true_dir))
        direction = np.where(calm, np.nan, np.degrees(true_dir) % 360.0)
    else:
        east, north = -column("v") * to_mps, column("u") * to_mps
        cos, sin = np.cos(rotation), np.sin(rotation)
        wind_e = east * cos + north * sin
        wind_n = -east * sin + north * cos
        speed = np.hypot(wind_e, wind_n)
        direction = np.where(speed == 0, np.nan, np.degrees(np.arctan2(-wind_e, -wind_n)) % 360.0)
    three_axis = "w" in names
    nulls = np.full(n, np.nan)
    columns = {
        "wind_e": wind_e,
        "wind_n": wind_n,
        "wind_u": column("w") * to_mps if three_axis else nulls,
        "speed": speed,
        "direction": direction,
        "status": np.zeros(n, dtype=np.uint8),
        "speed_of_sound": column("sos") * to_mps if three_axis else nulls,
        "sonic_temperature": column("temp") if three_axis else nulls,
    }
    return stream_table("wind_ref", device_ns, None, columns)
