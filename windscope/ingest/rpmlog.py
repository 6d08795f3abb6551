"""Reader of our rotor-speed logger's CSV: the ``rotors`` stream.

The format (defined by this project; :mod:`windscope.sim.rpm_writer` writes it)::

    # windscope rotor-speed logger
    # rtc_start: 2021-07-21 18:02:11
    # window_ms: 250
    # pulses_per_rev: 21
    millis,rpm_1,rpm_2,rpm_3,rpm_4
    250,0.00,0.00,0.00,0.00
    500,4525.71,4514.29,4537.14,4525.71

An Arduino counts hall-sensor edges per rotor over fixed windows of ``window_ms`` and logs one row at the END
of each window, stamped with ``millis()`` since power-on; ``rpm = edges * 60 / (pulses_per_rev * window_s)``,
so values are multiples of ``60 / (21 * 0.25) = 11.43`` rpm with the defaults. ``rtc_start`` is the
battery-backed RTC's time at power-on in whole seconds (its resolution), UTC, not disciplined.

The comment lines are optional (``key: value``; lines starting with ``#`` are comments anywhere); the header
names ``millis`` first, then one column per rotor, ``rpm_1``, ``rpm1``, ``motor_1`` or ``motor1``.

Time: ``device_ns = millis * 1e6``, the raw stamp, which is the end of the counting window (a consumer wanting
the window's centre subtracts ``window_ms / 2``). The clock model puts millis 0 at ``rtc_start``: offset
``rtc_start`` seconds, drift 0, method ``"rtc-start"``, uncertainty 2 s (whole-second, undisciplined RTC),
confidence 0.1. Without ``rtc_start`` there is no clock: ``utc_ns`` equals ``device_ns`` and the report warns.

Accounting: rows with the wrong column count (``"wrong column count"``), a value that is not a number
(``"non-numeric"``), a negative rpm (``"negative rpm"``) or a millis stamp below an earlier one
(``"millis backwards"``) are dropped by reason; a final line without its newline is ``"truncated"`` even when it
parses (its last number may have lost digits). ``strict=True`` raises on the first such line instead, with its
line number.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc

from windscope.errors import FormatError
from windscope.ingest.clock import ClockModel
from windscope.ingest.common import RawSource, ends_with_newline, last_line_cut, line_blocks, read_source
from windscope.ingest.report import IngestReport, ReadResult
from windscope.ingest.tables import drop_out_of_range, stream_table
from windscope.schemas import arrowcols
from windscope.schemas.streams import MAX_ROTORS

__all__ = ["BANNER", "RTC_START", "STAMP_COLUMN", "read"]

#: The logger's first line; format detection looks for it.
BANNER = "# windscope rotor-speed logger"
#: The comment key of the RTC's time at power-on (``# rtc_start: YYYY-MM-DD HH:MM:SS``).
RTC_START = "rtc_start"
#: The first header column: ``millis()`` at the end of each counting window.
STAMP_COLUMN = "millis"

_ROTOR_COLUMN = re.compile(r"^(?:rpm|motor)_?(\d+)$", re.IGNORECASE)
_RTC_START = re.compile(r"^(\d{4}-\d{2}-\d{2})[ T](\d{2}:\d{2}:\d{2})Z?$")
_NUMBER = r"\s*-?\d+(?:\.\d+)?\s*"
_STRICT_HINT = "read without strict=True to drop such lines and keep the rest"
# Lines per block: every line is split into its cells, and a block's Arrow and numpy temporaries take about 40 bytes
# per cell; 8192 lines of five cells keep them near 2 MB (4x fewer lines than the text helpers' default, at the cost
# of a few percent of the read time in per-block calls).
_BLOCK_LINES = 1 << 13


def read(path: str | Path | RawSource, *, strict: bool = False) -> ReadResult:
    """Read a rotor-speed logger CSV into the ``rotors`` stream.

    Args:
        path: the CSV file.
        strict: raise on the first bad line instead of dropping and counting it.

    Returns:
        ``ReadResult`` with ``{"rotors": table}``, the report and the RTC clock model (``None`` without an
        ``rtc_start`` line).

    Raises:
        FormatError: unreadable file, no or a wrong header, a bad ``rtc_start``, or (strict) a bad line.
        TruncatedFileError: (strict) the last line is cut off.
    """
    path, data = read_source(path)
    report = IngestReport(path=str(path), format="rpmlog", size_bytes=len(data))
    rtc_start, rows = _scan(path, data)
    # The rows are parsed: the file's bytes are not needed for the table (freed here unless the caller holds them).
    del data

    if strict and rows.first_problem is not None:
        problem, line, found = rows.first_problem
        _raise(path, problem, line, found, len(rows.rotors) + 1)
    for code, count in enumerate(rows.codes):
        if code and count:
            report.drop(_PROBLEMS[code], count)
    report.truncated = rows.codes[_TRUNCATED] > 0
    report.count("row", rows.filled)

    # Already in time order: a row whose millis is below an earlier one's was dropped ("millis backwards").
    # Contiguous views of the filled part of the columns: the table's arrays share their memory, without a copy.
    device_ns = rows.device_ns[: rows.filled]
    clock = _clock(path, rtc_start, device_ns, report)
    speeds = {f"rpm_{rotor}": rows.rpm[position, : rows.filled] for position, rotor in enumerate(rows.rotors)}
    streams = drop_out_of_range({"rotors": stream_table("rotors", device_ns, clock, speeds)}, report)
    return ReadResult(streams=streams, report=report, clock=clock)


def _scan(path: Path, data: bytes) -> tuple[tuple[str, int] | None, _Rows]:
    """The last ``rtc_start`` comment before the header (value, line) and the data lines after it, judged.

    Raises:
        FormatError: no header, or not a rotor-speed header.
    """
    # The logger ends every line with a newline; without it the last number may be cut ("1920" -> "19").
    cut_line_start = data.rfind(b"\n") + 1 if not ends_with_newline(data) else -1
    rtc_start: tuple[str, int] | None = None
    rows: _Rows | None = None
    for block in line_blocks(data, block_lines=_BLOCK_LINES):
        text, first_line, starts = block.text, block.first_line, block.starts
        if rows is None:
            trimmed = pc.utf8_trim_whitespace(text)
            comment = arrowcols.to_numpy(pc.starts_with(trimmed, "#"))
            blank = arrowcols.to_numpy(pc.equal(trimmed, arrowcols.EMPTY_STRING))
            header = np.flatnonzero(~comment & ~blank)
            before = len(text) if not header.size else int(header[0])
            rtc_start = _last_rtc_start(text.slice(0, before), first_line) or rtc_start
            if not header.size:
                continue
            line = first_line + before
            rotors = _rotor_numbers(path, str(text[before]), line)
            rows = _Rows(rotors, _most_rows(data, int(starts[before]), len(rotors) + 1))
            text, first_line, starts = text.slice(before + 1), line + 1, starts[before + 1 :]
        rows.add(text, first_line, starts, cut_line_start)
    if rows is None:
        raise FormatError(path, "no header line (millis,rpm_1,...)", hint="is this a rotor-speed logger CSV?")
    return rtc_start, rows


def _most_rows(data: bytes, header_start: int, columns: int) -> int:
    """At most how many rows can follow the header that starts at byte ``header_start``.

    No more than the newlines from the header on (each line after the header follows one), and no more than one
    per ``2 * columns`` bytes: a row is at least one digit per column, a comma between columns and a newline (the
    last line may lack its newline, hence the ``+ 1``).
    """
    return min(data.count(b"\n", header_start), (len(data) - header_start + 1) // (2 * columns))


# Why a line is dropped, one byte per line (0 keeps it).
_PROBLEMS = ("", "wrong column count", "non-numeric", "negative rpm", "millis backwards", "truncated")
_WRONG_COUNT, _NON_NUMERIC, _NEGATIVE, _BACKWARDS, _TRUNCATED = 1, 2, 3, 4, 5
_COMMENT_KEY = r"^\s*#*\s*(?P<key>[^:]*?)\s*:\s*(?P<value>.*?)\s*$"


def _last_rtc_start(comments: pa.Array, first_line: int) -> tuple[str, int] | None:
    """The value and line number of the last ``rtc_start`` comment among lines before the header."""
    fields = pc.extract_regex(comments, _COMMENT_KEY)
    key = fields.field("key")
    keys = pc.utf8_lower(key.fill_null(arrowcols.scalar("", key.type)))
    found = np.flatnonzero(arrowcols.to_numpy(pc.equal(keys, arrowcols.scalar(RTC_START, pa.string()))))
    if not found.size:
        return None
    last = int(found[-1])
    return str(fields.field("value")[last]), first_line + last


class _Rows:
    """The data lines after the header, judged a block at a time; the rows kept go straight into their columns.

    The columns are allocated once for the most rows the file can hold (:func:`_most_rows`) and filled in file
    order: a page of them takes memory only once a row is written to it, so the columns cost what the kept rows
    need, without a list of per-block pieces and their concatenation, and the table uses them as they are.
    """

    def __init__(self, rotors: list[int], capacity: int) -> None:
        self.rotors = rotors
        self.columns = len(rotors) + 1
        self.pattern = rf"^{_NUMBER}(?:,{_NUMBER}){{{self.columns - 1}}}$"
        self.codes = [0] * len(_PROBLEMS)
        self.first_problem: tuple[str, int, int] | None = None  # reason, line, columns found
        self.device_ns = np.empty(capacity, dtype=np.int64)
        self.rpm = np.empty((len(rotors), capacity), dtype=np.float64)  # one contiguous row per rotor
        self.filled = 0  # rows written so far
        self.reach = np.iinfo(np.int64).min  # the largest millis of a usable line so far

    def add(self, text: pa.Array, first_line: int, starts: npt.NDArray[np.int64], cut_line_start: int) -> None:
        """Judge the lines ``text`` (the first is line ``first_line``, starting at the byte ``starts[0]``)."""
        trimmed = pc.utf8_trim_whitespace(text)
        content = pc.and_(pc.not_equal(trimmed, arrowcols.EMPTY_STRING), pc.invert(pc.starts_with(trimmed, "#")))
        kept = np.flatnonzero(arrowcols.to_numpy(content))
        if not kept.size:
            return
        body = text if kept.size == len(text) else text.take(arrowcols.from_numpy(kept))
        split = pc.split_pattern(body, ",")  # one split gives both the column counts and the cells
        found_columns = arrowcols.to_numpy(pc.list_value_length(split))
        numeric = np.asarray(arrowcols.to_numpy(pc.match_substring_regex(body, self.pattern)), dtype=bool)
        problems = np.where(numeric, 0, _NON_NUMERIC).astype(np.uint8)
        problems[found_columns != self.columns] = _WRONG_COUNT

        # The pattern lets only ASCII whitespace around a number, so the ASCII trim is the whole trim (and faster).
        cells = pc.list_flatten(split if numeric.all() else split.filter(arrowcols.from_numpy(numeric)))
        numbers = pc.cast(pc.ascii_trim_whitespace(cells), pa.float64())
        values = np.asarray(arrowcols.to_numpy(numbers), dtype=np.float64)
        values = values.reshape(-1, self.columns)
        millis = np.zeros(len(body), dtype=np.int64)
        millis[numeric] = values[:, 0].astype(np.int64)
        negative = np.zeros(len(body), dtype=bool)
        negative[numeric] = np.any(values[:, 1:] < 0, axis=1)
        problems[negative] = _NEGATIVE
        usable = problems == 0
        reach = np.maximum.accumulate(np.where(usable, millis, np.iinfo(np.int64).min))
        np.maximum(reach, self.reach, out=reach)
        earlier = np.concatenate([[self.reach], reach[:-1]])
        problems[usable & (millis < earlier)] = _BACKWARDS
        self.reach = int(reach[-1])
        if cut_line_start >= 0 and starts[kept[-1]] == cut_line_start:
            problems[-1] = _TRUNCATED

        for code, count in enumerate(np.bincount(problems, minlength=len(_PROBLEMS))):
            self.codes[code] += int(count)
        bad = np.flatnonzero(problems)
        if bad.size and self.first_problem is None:
            k = int(bad[0])
            self.first_problem = (_PROBLEMS[problems[k]], first_line + int(kept[k]), int(found_columns[k]))
        good = problems == 0
        end = self.filled + int(np.count_nonzero(good))
        np.multiply(millis[good], 1_000_000, out=self.device_ns[self.filled : end])
        self.rpm[:, self.filled : end] = values[good[numeric], 1:].T
        self.filled = end


def _rotor_numbers(path: Path, header: str, line: int) -> list[int]:
    names = [name.strip() for name in header.split(",")]
    expected = "expected millis followed by rpm_1, rpm_2, ... (or rpm1, motor1)"
    if names[0].lower() != STAMP_COLUMN or len(names) < 2:
        raise FormatError(path, f"header {header.strip()!r} is not a rotor-speed header", line=line, hint=expected)
    numbers = []
    for name in names[1:]:
        match = _ROTOR_COLUMN.match(name)
        if match is None:
            raise FormatError(path, f"header column {name!r} is not a rotor column", line=line, hint=expected)
        numbers.append(int(match.group(1)))
    if len(set(numbers)) != len(numbers) or min(numbers) < 1 or max(numbers) > MAX_ROTORS:
        raise FormatError(
            path,
            f"header rotor numbers {numbers} must be distinct and between 1 and {MAX_ROTORS}",
            line=line,
            hint=expected,
        )
    return numbers


def _raise(path: Path, problem: str, line: int, found: int, columns: int) -> None:
    if problem == "truncated":
        raise last_line_cut(path, line)
    messages = {
        "wrong column count": f"expected {columns} columns, found {found}",
        "non-numeric": "a value is not a number",
        "negative rpm": "a rotor speed is negative",
        "millis backwards": "millis is smaller than on an earlier line (the logger reset or the line is damaged)",
    }
    raise FormatError(path, messages[problem], line=line, hint=_STRICT_HINT)


def _clock(
    path: Path, rtc_start: tuple[str, int] | None, device_ns: npt.NDArray[np.int64], report: IngestReport
) -> ClockModel | None:
    if rtc_start is None:
        report.warnings.append(
            "no rtc_start line: the log has no absolute time; set a clock override for this device in campaign.toml"
        )
        return None
    value, line = rtc_start
    match = _RTC_START.match(value)
    try:
        start = np.datetime64(f"{match.group(1)}T{match.group(2)}", "s") if match else None
    except ValueError:
        start = None
    if start is None:
        raise FormatError(
            path, f"rtc_start {value!r} is not a date and time", line=line, hint="expected YYYY-MM-DD HH:MM:SS (UTC)"
        )
    return ClockModel(
        offset_ns=int(start.astype(np.int64)) * 1_000_000_000,
        drift_ppm=0.0,
        d0_ns=int(device_ns[0]) if device_ns.size else 0,
        uncertainty_s=2.0,
        method="rtc-start",
        confidence=0.1,
        note="RTC time at power-on, whole seconds, undisciplined",
    )
