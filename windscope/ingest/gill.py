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

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc

from windscope.errors import CorruptFileError, FormatError, ReaderOptionError
from windscope.ingest.clock import ClockModel
from windscope.ingest.common import (
    HEX_DIGITS,
    RawSource,
    ends_with_newline,
    last_line_cut,
    line_at,
    line_blocks,
    read_source,
    string_buffers,
    xor_of,
)
from windscope.ingest.report import IngestReport, ReadResult
from windscope.ingest.tables import drop_out_of_range, stream_table
from windscope.ingest.timestamps import ACCEPTED_FORMS, parse_stamps, quote, zone_problem
from windscope.schemas import arrowcols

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
    path: str | Path | RawSource,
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
    scan = _scan(data, timezone)
    layout_name = max(scan.layout_counts, key=lambda name: scan.layout_counts[name])
    layout_bit = 1 << list(LAYOUTS).index(layout_name)
    cut = not ends_with_newline(data)

    # The file-wide facts are known now (stamped or not, the layout): judge each sentence line by them.
    judged: list[tuple[_Sentences, npt.NDArray[np.bool_]]] = []
    layout_lines = 0
    first_bad: _Line | None = scan.first_damage
    codes = list(scan.codes)
    for sentences in scan.sentences:
        layout_ok = (sentences.layouts & layout_bit) != 0
        layout_lines += int(np.count_nonzero(layout_ok))
        time_ok = sentences.stamp_ok if scan.stamped else ~sentences.has_stamp
        bad_stamp = sentences.has_stamp & ~sentences.stamp_ok
        sound = time_ok & layout_ok
        damaged = np.flatnonzero(~sound)
        # A last line that lost its end and does not parse is "truncated" rather than "malformed".
        truncated = cut and bool(sentences.lines.size) and sentences.lines[-1] == scan.line_count and not layout_ok[-1]
        codes[_MALFORMED] += int(damaged.size) - int(truncated)
        if damaged.size:
            k = int(damaged[0])
            kind = _BAD_STAMP if bad_stamp[k] else _MALFORMED
            first_bad = _earliest(first_bad, _Line(int(sentences.lines[k]), int(sentences.starts[k]), kind))
        if truncated:
            codes[_TRUNCATED] += 1
            first_bad = _earliest(first_bad, _Line(scan.line_count, int(sentences.starts[-1]), _TRUNCATED))
        judged.append((sentences, sound))
    if scan.cut_line is not None:
        # The cut last line was no sentence at all, or failed its checksum: counted as truncated instead.
        codes[scan.cut_line.kind] -= 1
        codes[_TRUNCATED] += 1
        first_bad = _earliest(first_bad, _Line(scan.cut_line.line, scan.cut_line.start, _TRUNCATED))
    if strict and first_bad is not None:
        _raise_first(path, data, first_bad)
    if not scan.stamped and rate_hz is None and scan.first_bad_stamp is not None:
        raise _stamp_error(path, data, scan.first_bad_stamp)
    for code, count in enumerate(codes):
        if code and count:
            report.drop(_REASONS[code], count)
    report.truncated = codes[_TRUNCATED] > 0

    if not scan.stamped and scan.first_content is not None and (rate_hz is None or not rate_hz > 0):
        raise FormatError(
            path,
            "the lines carry no time stamps, so the samples cannot be placed in time",
            line=scan.first_content,
            hint="pass rate_hz=<the instrument's output rate> or log through a time-stamping logger",
        )
    # Nothing kept still makes a table (with no rows).
    parts: list[tuple[dict[str, npt.NDArray[Any]], npt.NDArray[np.int64]]] = [
        ({name: np.zeros(0) for name in _WIND_COLUMNS}, np.zeros(0, dtype=np.int64))
    ]
    for sentences, sound in judged:
        rows = np.flatnonzero(sound)
        if not rows.size:
            continue
        fields = pc.extract_regex(sentences.bodies.take(arrowcols.from_numpy(rows)), LAYOUTS[layout_name])
        status = fields.field("status")
        faulty = arrowcols.to_numpy(pc.invert(pc.is_in(status, arrowcols.strings(sorted(_OK_STATUS)))))
        for entry in pc.value_counts(status.filter(arrowcols.from_numpy(faulty))).to_pylist():
            report.drop(f"status {entry['values']}", int(entry["counts"]))
        keep = rows[~faulty]
        if scan.stamped or rate_hz is None:  # unstamped lines get this far only with a rate (checked above)
            device_ns = sentences.stamp_ns[keep]
        else:
            device_ns = np.rint(sentences.sample_index[keep] * (1e9 / rate_hz)).astype(np.int64)
        kept = fields.filter(arrowcols.from_numpy(~faulty))
        parts.append((_wind_columns(kept, layout_name, north_offset_deg), device_ns))
    report.count(layout_name, layout_lines)
    columns = {name: np.concatenate([part[0][name] for part in parts]) for name in _WIND_COLUMNS}
    device_ns = np.concatenate([part[1] for part in parts])
    wind = stream_table("wind_ref", device_ns, None, columns)
    table = drop_out_of_range({"wind_ref": wind}, report)["wind_ref"]
    clock: ClockModel | None = None
    if scan.stamped and table.num_rows:
        clock = ClockModel(
            offset_ns=0,
            drift_ppm=0.0,
            d0_ns=int(table["device_ns"][0].as_py()),
            uncertainty_s=0.005,
            method="logger-stamp",
            confidence=0.9,
            note="stamps of the NTP-disciplined logging computer",
        )
    elif scan.stamped:
        report.warnings.append(
            "no valid sample, so nothing to place in time; set a clock override for this station in campaign.toml"
        )
    else:
        report.warnings.append(
            "the log has no time stamps of its own: utc_ns equals the sample time from rate_hz; "
            "set a clock override for this station in campaign.toml"
        )
    return ReadResult(streams={"wind_ref": table}, report=report, clock=clock)


# Why a line is dropped, as one byte per line: 0 kept, then the reasons in report order.
_REASONS = ("", "malformed", "checksum", "truncated")
_MALFORMED, _CHECKSUM, _TRUNCATED = 1, 2, 3
_BAD_STAMP = 4  # a malformed line whose sentence holds but whose stamp is not one (only its message differs)
_WIND_COLUMNS = ("wind_e", "wind_n", "wind_u", "speed", "direction", "status", "speed_of_sound", "sonic_temperature")


@dataclass(frozen=True)
class _Line:
    """A line named in a message: its number, the byte offset of its start, and what is wrong with it."""

    line: int
    start: int
    kind: int


def _earliest(first: _Line | None, other: _Line) -> _Line:
    """The earlier of two damaged lines; on the same line the later finding (the more specific one) wins."""
    return other if first is None or other.line <= first.line else first


@dataclass(frozen=True)
class _Sentences:
    """The lines of one block whose sentence checksum holds: what judging them needs once the file is known."""

    lines: npt.NDArray[np.int64]
    starts: npt.NDArray[np.int64]
    sample_index: npt.NDArray[np.int64]  # the line's place among the lines with content (unstamped logs' time)
    has_stamp: npt.NDArray[np.bool_]
    stamp_ok: npt.NDArray[np.bool_]
    stamp_ns: npt.NDArray[np.int64]
    bodies: pa.Array
    layouts: npt.NDArray[np.uint8]  # bit k: the body matches the k-th of LAYOUTS


@dataclass
class _Scan:
    """What the first pass over the lines found: the file-wide facts and the sentences to judge by them."""

    sentences: list[_Sentences] = field(default_factory=list)
    codes: list[int] = field(default_factory=lambda: [0] * len(_REASONS))
    layout_counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(LAYOUTS, 0))
    stamped: bool = False
    line_count: int = 0
    content_lines: int = 0
    first_content: int | None = None
    first_damage: _Line | None = None
    first_bad_stamp: _Line | None = None  # the first sentence whose stamp is not one
    cut_line: _Line | None = None  # the last line, cut off, when it is no sentence or fails its checksum


def _scan(data: bytes, timezone: str) -> _Scan:
    """One pass over the lines, a block at a time: count the damage that needs no file-wide fact, keep the rest."""
    scan = _Scan()
    # Where the last line starts when it has no newline (it may have lost characters); -1 when it has one.
    cut_line_start = -1 if ends_with_newline(data) else data.rfind(b"\n") + 1
    for block in line_blocks(data):
        scan.line_count = block.first_line + len(block.text) - 1
        content = arrowcols.to_numpy(pc.not_equal(pc.utf8_trim_whitespace(block.text), arrowcols.EMPTY_STRING))
        rows = np.flatnonzero(content)
        if not rows.size:
            continue
        raw = block.text.take(arrowcols.from_numpy(rows))
        lines, starts = block.first_line + rows, block.starts[rows]
        sample_index = scan.content_lines + np.arange(rows.size)
        scan.content_lines += int(rows.size)
        if scan.first_content is None:
            scan.first_content = int(lines[0])

        parts = pc.extract_regex(raw, _LINE)
        framed_ok = arrowcols.to_numpy(parts.is_valid())
        line_fields = list(parts.type)
        blanks = pa.StructArray.from_arrays([arrowcols.column([""], f.type) for f in line_fields], fields=line_fields)
        parts = parts.fill_null(blanks[0])
        framed = pc.not_equal(parts.field("cs"), arrowcols.EMPTY_STRING)
        body = pc.if_else(framed, parts.field("body"), parts.field("nbody"))
        stated = _hex_value(pc.if_else(framed, parts.field("cs"), parts.field("ncs")))
        checksum_ok = framed_ok & (sentence_checksums(body) == stated)
        stamp = parts.field("stamp")
        has_stamp = arrowcols.to_numpy(pc.not_equal(stamp, arrowcols.EMPTY_STRING))
        stamp_ns, stamp_ok = parse_stamps(stamp, timezone=timezone)
        stamp_ok &= has_stamp
        scan.stamped |= bool(np.any(stamp_ok & framed_ok))

        good = np.flatnonzero(checksum_ok)
        bodies = body.take(arrowcols.from_numpy(good))
        layouts = np.zeros(good.size, dtype=np.uint8)
        for bit, (name, regex) in enumerate(LAYOUTS.items()):
            matches = np.asarray(arrowcols.to_numpy(pc.match_substring_regex(bodies, regex)), dtype=bool)
            layouts |= matches.astype(np.uint8) << np.uint8(bit)
            scan.layout_counts[name] += int(np.count_nonzero(matches))
        # A sentence of no layout at all is malformed whatever the file's layout: judged now, not kept.
        codes = np.where(framed_ok, np.where(checksum_ok, 0, _CHECKSUM), _MALFORMED).astype(np.uint8)
        codes[good[layouts == 0]] = _MALFORMED
        for code in (_MALFORMED, _CHECKSUM):
            scan.codes[code] += int(np.count_nonzero(codes == code))
        damaged = np.flatnonzero(codes)
        if damaged.size:
            k = int(damaged[0])
            sentence_with_bad_stamp = checksum_ok[k] and has_stamp[k] and not stamp_ok[k]
            kind = _BAD_STAMP if sentence_with_bad_stamp else int(codes[k])
            scan.first_damage = _earliest(scan.first_damage, _Line(int(lines[k]), int(starts[k]), kind))
            if starts[-1] == cut_line_start and codes[-1]:
                scan.cut_line = _Line(int(lines[-1]), int(starts[-1]), int(codes[-1]))
        bad_stamps = np.flatnonzero(checksum_ok & has_stamp & ~stamp_ok)
        if bad_stamps.size and scan.first_bad_stamp is None:
            k = int(bad_stamps[0])
            scan.first_bad_stamp = _Line(int(lines[k]), int(starts[k]), _BAD_STAMP)
        fits = layouts != 0
        good, bodies, layouts = good[fits], bodies.filter(arrowcols.from_numpy(fits)), layouts[fits]
        scan.sentences.append(
            _Sentences(
                lines=lines[good],
                starts=starts[good],
                sample_index=sample_index[good],
                has_stamp=has_stamp[good],
                stamp_ok=stamp_ok[good],
                stamp_ns=stamp_ns[good],
                bodies=bodies,
                layouts=layouts,
            )
        )
    return scan


def _stamp_error(path: Path, data: bytes, line: _Line) -> FormatError:
    return FormatError(
        path,
        f"the time stamp is not in a form windscope reads: {quote(line_at(data, line.start))}",
        line=line.line,
        hint=f"accepted: {ACCEPTED_FORMS}",
    )


def _raise_first(path: Path, data: bytes, first: _Line) -> None:
    if first.kind == _CHECKSUM:
        raise CorruptFileError(
            path, "the sentence checksum does not match its contents", line=first.line, hint=_STRICT_HINT
        )
    if first.kind == _TRUNCATED:
        raise last_line_cut(path, first.line)
    if first.kind == _BAD_STAMP:
        raise _stamp_error(path, data, first)
    raise FormatError(path, "the line is not a Gill sentence of this file's layout", line=first.line, hint=_STRICT_HINT)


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


def _wind_columns(fields: pa.StructArray, layout: str, north_offset: float) -> dict[str, npt.NDArray[Any]]:
    """The ``wind_ref`` columns of sentences of one layout, in m/s and degrees, turned to true north."""
    n = len(fields)
    names = {fields.type.field(i).name for i in range(fields.type.num_fields)}

    def column(name: str) -> _Float:
        text = fields.field(name)
        empty = pc.equal(text, arrowcols.EMPTY_STRING)
        values = pc.cast(pc.if_else(empty, pa.nulls(1, text.type)[0], text), pa.float64())
        return np.asarray(arrowcols.to_numpy(values), dtype=np.float64)

    units = arrowcols.to_numpy(fields.field("unit")).astype(str)
    to_mps = np.ones(n)
    for unit, factor in _TO_MPS.items():
        to_mps[units == unit] = factor
    rotation = np.full(n, np.radians(north_offset))
    if "ref" in names:
        rotation[arrowcols.to_numpy(fields.field("ref")).astype(str) == "T"] = 0.0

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
    return columns
