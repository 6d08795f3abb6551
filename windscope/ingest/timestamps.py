"""Time stamps as people write them, parsed a whole column at a time: the Gill reader's line stamps and the
mapped CSV's time column.

Accepted forms (one table for both readers):

=============================================  ====================================  ===========================
form                                           example                               read as
=============================================  ====================================  ===========================
ISO 8601, ``Z``                                ``2025-08-12T12:00:00.003Z``          UTC
ISO 8601, UTC offset ``±HH:MM``                ``2025-08-12T12:00:00.003+00:00``     local time at that offset
ISO 8601, UTC offset ``±HHMM`` or ``±HH``      ``2025-08-12 07:00:00-0500``          local time at that offset
ISO 8601, no offset                            ``2025-08-12 14:00:00.5``             the campaign's time zone
Unix seconds                                   ``1754999999.25``                     seconds since 1970, UTC
=============================================  ====================================  ===========================

Between date and time a ``T`` or a space; seconds may be left out (``12:00``) and carry any number of
fractional digits (read to the nanosecond; further digits are cut). Python's ``datetime.isoformat()`` writes the
second form. An offset may move the date (``2025-08-12T01:00:00+02:00`` is 2025-08-11 23:00 UTC). The campaign's
time zone is an IANA name (``Europe/Berlin``, with its daylight saving time: an hour that the clocks skip is not a
time and is rejected, one they repeat is read as its first occurrence), ``UTC``, or a fixed offset (``+02:00``).
Unix seconds must fall between 2000 and 2100, so that a counter of seconds since power-on is never taken for a
date; an offset may be at most 14 hours (the widest in use).
"""

from __future__ import annotations

import re

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc

from windscope.ingest.common import MAX_UTC_US, MIN_UTC_US, string_buffers
from windscope.schemas import arrowcols

# polars is imported only where a named time zone (an IANA name) is checked or applied: stamps in UTC or at a fixed
# offset, the default campaign's, never need it, and importing it cost an ingest of that campaign tens of MB of peak
# RSS (benchmarks/RESULTS.md, issue 12 item 7).

__all__ = ["ACCEPTED_FORMS", "UTC_NAMES", "parse_stamps", "quote", "utc_from_local", "zone_problem"]

#: The accepted forms in one line, for error messages.
ACCEPTED_FORMS = (
    "ISO 8601 such as 2025-08-12T12:00:00.003Z, 2025-08-12 12:00:00.003+02:00 or 2025-08-12T07:00:00-0500, "
    "with T or a space and any fractional digits, in the campaign's time zone when no offset is given; "
    "or Unix seconds such as 1754999999.25"
)
#: Spellings of UTC itself.
UTC_NAMES = frozenset({"UTC", "Z", "GMT", "Etc/UTC"})

_ISO_ONLY = r"^\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}(?::\d{2}(?:\.\d+)?)?(?:Z|[+-]\d{2}(?::?\d{2})?)?$"
_UNIX_ONLY = r"^\d{1,12}(?:\.\d+)?$"
_ZERO, _COLON, _POINT, _Z, _MINUS = (ord(c) for c in "0:.Z-")
_SIGNS = np.array([ord("+"), ord("-")])
_FIXED_OFFSET = re.compile(r"^([+-])(\d{2}):?(\d{2})$")
_NS = 1_000_000_000
# The years whose every instant fits int64 nanoseconds since 1970.
_FIRST_YEAR, _LAST_YEAR = 1678, 2261
# The widest UTC offsets in use are -12:00 and +14:00; a wider one is damage.
_MAX_OFFSET_MINUTES = 14 * 60
_Int = npt.NDArray[np.int64]
_Bool = npt.NDArray[np.bool_]


def zone_problem(zone: str) -> str | None:
    """Why ``zone`` is not a time zone windscope can apply (``None`` when it is one)."""
    if zone in UTC_NAMES or _FIXED_OFFSET.match(zone):
        return None
    import polars as pl

    try:
        pl.Series([0], dtype=pl.Datetime("ns")).dt.replace_time_zone(zone)
    except pl.exceptions.PolarsError:
        return f"unknown time zone {zone!r}: give an IANA name like 'Europe/Berlin', 'UTC', or an offset like '+02:00'"
    return None


def utc_from_local(local_ns: _Int, zone: str) -> tuple[_Int, _Bool]:
    """UTC nanoseconds of wall-clock times (ns since 1970 as if they were UTC) in ``zone``, and which exist.

    Args:
        local_ns: wall-clock readings.
        zone: an IANA name, a spelling of UTC, or a fixed offset ``±HH:MM`` (checked with :func:`zone_problem`).

    Returns:
        ``(utc_ns, exists)``: a wall-clock time inside a daylight-saving gap does not exist (``exists`` False,
        its ``utc_ns`` 0); one in the repeated hour is read as its first occurrence.
    """
    local = np.asarray(local_ns, dtype=np.int64)
    if zone in UTC_NAMES:
        return local, np.ones(local.shape, dtype=bool)
    fixed = _FIXED_OFFSET.match(zone)
    if fixed:
        sign = 1 if fixed.group(1) == "+" else -1
        offset = sign * (int(fixed.group(2)) * 3600 + int(fixed.group(3)) * 60) * _NS
        return local - offset, np.ones(local.shape, dtype=bool)
    import polars as pl

    utc = (
        pl.Series(local, dtype=pl.Int64)
        .cast(pl.Datetime("ns"))
        .dt.replace_time_zone(zone, ambiguous="earliest", non_existent="null")
        .dt.epoch("ns")
    )
    exists = utc.is_not_null().to_numpy()
    return utc.fill_null(0).to_numpy().astype(np.int64), exists


class _Text:
    """The bytes of some rows of a column of stamps, read as windows at positions counted from each row's start."""

    # Zero bytes after the last stamp keep every read a valid index: the windows reach at most this far past a
    # stamp's end (nine fractional digits after a stamp without any), and a row read there is rejected anyway.
    _PADDING = 32

    def __init__(self, data: npt.NDArray[np.uint8], offsets: _Int, rows: _Int) -> None:
        self.data = np.concatenate([data, np.zeros(self._PADDING, dtype=np.uint8)])
        self.first = offsets[:-1][rows]
        self.length = offsets[1:][rows] - self.first

    def window(self, position: _Int | int, width: int) -> npt.NDArray[np.uint8]:
        """The ``width`` bytes from ``position`` of each row, one row each (one gather for all of them)."""
        windows = np.lib.stride_tricks.sliding_window_view(self.data, width)
        block: npt.NDArray[np.uint8] = windows[self.first + position]
        return block


def _fraction_ns(window: npt.NDArray[np.uint8], count: _Int) -> _Int:
    """The first ``count`` digits after the point of ``window`` (which starts at the point) as nanoseconds."""
    ns = np.zeros(window.shape[0], dtype=np.int64)
    count = np.clip(count, 0, 9)
    for k in range(9):
        ns += np.where(k < count, window[:, 1 + k].astype(np.int64) - _ZERO, 0) * 10 ** (8 - k)
    return ns


def _column(block: npt.NDArray[np.uint8], column: _Int | int) -> _Int:
    if isinstance(column, int):
        return block[:, column].astype(np.int64)
    return np.take_along_axis(block, column[:, None], axis=1)[:, 0].astype(np.int64)


def _two_digits(block: npt.NDArray[np.uint8], column: _Int | int) -> _Int:
    return (_column(block, column) - _ZERO) * 10 + _column(block, column + 1) - _ZERO


def parse_stamps(stamps: pa.Array | pa.ChunkedArray, *, timezone: str = "UTC", unix: bool = True) -> tuple[_Int, _Bool]:
    """Nanoseconds since the Unix epoch (UTC) of each stamp, and which stamps are in an accepted form.

    Args:
        stamps: the stamps as text (surrounding white space is ignored; null and empty are not stamps).
        timezone: the zone of stamps written without an offset (see :func:`utc_from_local`).
        unix: also accept Unix seconds.

    Returns:
        ``(utc_ns, ok)``; ``utc_ns`` is 0 where ``ok`` is False.
    """
    text = pc.utf8_trim_whitespace(stamps.cast(pa.large_string()))
    if isinstance(text, pa.ChunkedArray):
        text = text.combine_chunks()
    # The patterns only say which form a stamp has (a match is much cheaper than capturing groups); once the
    # form is known every field stands at a known position, read straight from the bytes.
    is_iso = np.asarray(arrowcols.to_numpy(pc.match_substring_regex(text, _ISO_ONLY).fill_null(arrowcols.FALSE)))
    is_unix = np.zeros(len(text), dtype=bool)
    others = np.flatnonzero(~is_iso)
    if unix and others.size:
        candidates = text.take(arrowcols.from_numpy(others))
        unix_shaped = pc.match_substring_regex(candidates, _UNIX_ONLY).fill_null(arrowcols.FALSE)
        is_unix[others] = np.asarray(arrowcols.to_numpy(unix_shaped))
    utc_ns = np.zeros(len(text), dtype=np.int64)
    ok = np.zeros(len(text), dtype=bool)
    data, offsets = string_buffers(text)
    for rows, parse in ((np.flatnonzero(is_iso), _iso_ns), (np.flatnonzero(is_unix), _unix_ns)):
        if rows.size:
            utc_ns[rows], ok[rows] = parse(_Text(data, offsets, rows), timezone)
    return np.where(ok, utc_ns, 0), ok


def _iso_ns(raw: _Text, timezone: str) -> tuple[_Int, _Bool]:
    """UTC ns of ISO-shaped stamps (``YYYY-MM-DD?HH:MM[:SS[.f]][zone]``) and which are real times."""
    head, length = raw.window(0, 19), raw.length
    year = _two_digits(head, 0) * 100 + _two_digits(head, 2)
    month, day, hour, minute = (_two_digits(head, column) for column in (5, 8, 11, 14))
    has_seconds = (length > 16) & (head[:, 16] == _COLON)
    second = np.where(has_seconds, _two_digits(head, 17), 0)
    tail = np.where(has_seconds, 19, 16)
    # The zone is at the end: Z, or a sign followed by HH:MM, HHMM or HH (no sign can stand in the fraction).
    end = raw.window(length - 6, 6)
    utc_mark = end[:, 5] == _Z
    zone_width = np.where(utc_mark, 1, 0)
    for width in (3, 5, 6):
        signed = ~utc_mark & (length - width >= tail) & np.isin(end[:, 6 - width], _SIGNS)
        zone_width[signed] = width
    has_offset = zone_width >= 3
    sign = np.where(_column(end, np.clip(6 - zone_width, 0, 5)) == _MINUS, -1, 1)
    hours_at = np.select([zone_width == 6, zone_width == 5], [1, 2], 4)
    offset_hours = np.where(has_offset, _two_digits(end, hours_at), 0)
    offset_minutes = np.where(zone_width >= 5, _two_digits(end, 4), 0)
    zone_start = length - zone_width
    after_seconds = raw.window(tail, 10)
    fraction = (after_seconds[:, 0] == _POINT) & (tail < zone_start)
    fraction_ns = _fraction_ns(after_seconds, np.where(fraction, zone_start - tail - 1, 0))

    real = (year >= _FIRST_YEAR) & (year <= _LAST_YEAR) & (month >= 1) & (month <= 12) & (day >= 1)
    real &= (hour < 24) & (minute < 60) & (second <= 60)
    real &= (offset_minutes < 60) & (offset_hours * 60 + offset_minutes <= _MAX_OFFSET_MINUTES)
    months = np.where(real, (year - 1970) * 12 + month - 1, 0)
    first_day = months.astype("datetime64[M]").astype("datetime64[D]").astype(np.int64)
    month_length = (months + 1).astype("datetime64[M]").astype("datetime64[D]").astype(np.int64) - first_day
    real &= day <= month_length
    civil_ns = ((first_day + day - 1) * 86_400 + hour * 3600 + minute * 60 + second) * _NS + fraction_ns
    utc_ns = civil_ns - sign * (offset_hours * 3600 + offset_minutes * 60) * _NS
    naive = np.flatnonzero(real & (zone_width == 0))
    if naive.size:
        utc_ns[naive], exists = utc_from_local(civil_ns[naive], timezone)
        real[naive[~exists]] = False
    return utc_ns, real


def _unix_ns(raw: _Text, _timezone: str) -> tuple[_Int, _Bool]:
    """UTC ns of Unix-second stamps (``S[.f]``, up to 12 whole digits) and which fall inside the bounds (Unix
    seconds carry their own zone, so ``_timezone`` is not used)."""
    head, length = raw.window(0, 13), raw.length
    is_point = (head == _POINT) & (np.arange(13) < length[:, None])
    point = np.where(is_point.any(axis=1), is_point.argmax(axis=1), length)
    seconds = np.zeros(length.size, dtype=np.int64)
    for k in range(12):
        seconds = np.where(k < point, seconds * 10 + head[:, k].astype(np.int64) - _ZERO, seconds)
    fraction_ns = _fraction_ns(raw.window(point, 10), length - point - 1)
    inside = (seconds >= MIN_UTC_US // 1_000_000) & (seconds < MAX_UTC_US // 1_000_000)
    return np.where(inside, seconds, 0) * _NS + fraction_ns, inside


def quote(line: str, width: int = 80) -> str:
    """A raw line as it may be shown in a one-line error: control characters escaped, at most ``width`` long."""
    shown = line.rstrip("\r")
    cut = shown[:width] + ("..." if len(shown) > width else "")
    return repr(cut)
