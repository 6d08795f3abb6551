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
(``"millis backwards"``) are dropped by reason; a final line cut off without its newline that does not parse is
``"truncated"``. ``strict=True`` raises on the first such line instead, with its line number.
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
from windscope.ingest.common import drop_by_reason, last_line_cut, read_source, split_lines
from windscope.ingest.report import IngestReport, ReadResult
from windscope.ingest.tables import drop_out_of_range, stream_table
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


def read(path: str | Path, *, strict: bool = False) -> ReadResult:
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
    lines, ends_with_newline = split_lines(data)

    meta: dict[str, tuple[str, int]] = {}
    header_index = -1
    for index, line in enumerate(lines):
        stripped = line.strip()
        if stripped.startswith("#"):
            key, sep, value = stripped.lstrip("#").partition(":")
            if sep:
                meta[key.strip().lower()] = (value.strip(), index + 1)
        elif stripped:
            header_index = index
            break
    if header_index < 0:
        raise FormatError(path, "no header line (millis,rpm_1,...)", hint="is this a rotor-speed logger CSV?")
    rotors = _rotor_numbers(path, lines[header_index], header_index + 1)

    body = pa.array(lines[header_index + 1 :], type=pa.large_string())
    line_numbers = np.arange(header_index + 2, header_index + 2 + len(body))
    trimmed = pc.utf8_trim_whitespace(body)
    content = pc.and_(pc.not_equal(trimmed, ""), pc.invert(pc.starts_with(trimmed, "#")))
    body = body.filter(content)
    line_numbers = line_numbers[content.to_numpy(zero_copy_only=False)]

    columns = len(rotors) + 1
    found_columns = pc.add(pc.count_substring(body, ","), 1).to_numpy(zero_copy_only=False)
    numeric = pc.match_substring_regex(body, rf"^{_NUMBER}(?:,{_NUMBER}){{{columns - 1}}}$")
    numeric_np = numeric.to_numpy(zero_copy_only=False)
    problems = np.full(len(body), "", dtype=object)
    problems[~numeric_np] = "non-numeric"
    problems[found_columns != columns] = "wrong column count"

    cells = pc.list_flatten(pc.split_pattern(body.filter(numeric), ","))
    values = np.asarray(pc.cast(pc.utf8_trim_whitespace(cells), pa.float64()).to_numpy(), dtype=np.float64)
    values = values.reshape(-1, columns)
    table_values = np.zeros((len(body), columns))
    table_values[numeric_np] = values
    millis = table_values[:, 0].astype(np.int64)
    rpm = table_values[:, 1:]
    problems[numeric_np & np.any(rpm < 0, axis=1)] = "negative rpm"
    usable = problems == ""
    reach = np.maximum.accumulate(np.where(usable, millis, np.iinfo(np.int64).min))
    earlier = np.concatenate([[np.iinfo(np.int64).min], reach[:-1]])
    problems[usable & (millis < earlier)] = "millis backwards"
    if not ends_with_newline and line_numbers.size and line_numbers[-1] == len(lines):
        # The logger ends every line with a newline; without it the last number may be cut ("1920" -> "19").
        problems[-1] = "truncated"

    if strict and np.any(problems != ""):
        first = int(np.flatnonzero(problems != "")[0])
        _raise(path, str(problems[first]), int(line_numbers[first]), int(found_columns[first]), columns)
    drop_by_reason(report, problems)
    report.truncated = "truncated" in report.dropped
    keep = problems == ""
    report.count("row", int(np.count_nonzero(keep)))

    device_ns = millis[keep] * 1_000_000
    order = np.argsort(device_ns, kind="stable")
    device_ns, rpm = device_ns[order], rpm[keep][order]
    clock = _clock(path, meta, device_ns, report)
    speeds = {f"rpm_{rotor}": rpm[:, position] for position, rotor in enumerate(rotors)}
    streams = drop_out_of_range({"rotors": stream_table("rotors", device_ns, clock, speeds)}, report)
    return ReadResult(streams=streams, report=report, clock=clock)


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
    path: Path, meta: dict[str, tuple[str, int]], device_ns: npt.NDArray[np.int64], report: IngestReport
) -> ClockModel | None:
    if RTC_START not in meta:
        report.warnings.append(
            "no rtc_start line: the log has no absolute time; set a clock override for this device in campaign.toml"
        )
        return None
    value, line = meta[RTC_START]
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
