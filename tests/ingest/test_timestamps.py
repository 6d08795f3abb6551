"""Time stamps as people write them: each accepted form, offsets that move the date, zones, and what is refused."""

from __future__ import annotations

import datetime as dt
from zoneinfo import ZoneInfo

import numpy as np
import pyarrow as pa
import pytest

from windscope.ingest.timestamps import parse_stamps, utc_from_local, zone_problem

UTC = dt.UTC


def ns(*fields: int, micro_ns: int = 0, tz: dt.tzinfo = UTC) -> int:
    """Nanoseconds since 1970 of a wall-clock time in ``tz``, computed by Python's own datetime."""
    moment = dt.datetime(*fields, tzinfo=tz)
    return (int(moment.timestamp()) * 1_000_000_000) + micro_ns


def parse_one(stamp: str, zone: str = "UTC", unix: bool = True) -> int | None:
    values, ok = parse_stamps(pa.array([stamp]), timezone=zone, unix=unix)
    return int(values[0]) if ok[0] else None


@pytest.mark.parametrize(
    ("stamp", "expected"),
    [
        ("2025-08-12T12:00:00.003Z", ns(2025, 8, 12, 12, micro_ns=3_000_000)),
        ("2025-08-12T12:00:00.003+00:00", ns(2025, 8, 12, 12, micro_ns=3_000_000)),  # datetime.isoformat()
        ("2025-08-12 12:00:00.003Z", ns(2025, 8, 12, 12, micro_ns=3_000_000)),
        ("2025-08-12T14:00:00.003+02:00", ns(2025, 8, 12, 12, micro_ns=3_000_000)),
        ("2025-08-12T07:00:00.003-0500", ns(2025, 8, 12, 12, micro_ns=3_000_000)),
        ("2025-08-12T07:00:00.003-05", ns(2025, 8, 12, 12, micro_ns=3_000_000)),
        ("2025-08-12T17:45:00+05:45", ns(2025, 8, 12, 12)),
        ("2025-08-12 12:00:00", ns(2025, 8, 12, 12)),
        ("2025-08-12T12:00", ns(2025, 8, 12, 12)),
        ("  2025-08-12T12:00:00Z\t", ns(2025, 8, 12, 12)),
        ("2025-08-12T12:00:00.1Z", ns(2025, 8, 12, 12, micro_ns=100_000_000)),
        ("2025-08-12T12:00:00.123456Z", ns(2025, 8, 12, 12, micro_ns=123_456_000)),
        ("2025-08-12T12:00:00.123456789Z", ns(2025, 8, 12, 12, micro_ns=123_456_789)),
        ("2025-08-12T12:00:00.1234567891234Z", ns(2025, 8, 12, 12, micro_ns=123_456_789)),  # cut at 1 ns
        ("1754999999", 1_754_999_999_000_000_000),
        ("1754999999.25", 1_754_999_999_250_000_000),
        ("1754999999.000000001", 1_754_999_999_000_000_001),
    ],
)
def test_each_accepted_form(stamp: str, expected: int) -> None:
    assert parse_one(stamp) == expected


@pytest.mark.parametrize(
    ("stamp", "expected"),
    [
        # An offset east of Greenwich just after midnight is the previous day in UTC, and the reverse.
        ("2025-08-12T01:30:00+02:00", ns(2025, 8, 11, 23, 30)),
        ("2025-08-11T20:30:00-0500", ns(2025, 8, 12, 1, 30)),
        ("2025-01-01T00:30:00+01:00", ns(2024, 12, 31, 23, 30)),
        ("2024-12-31T23:30:00-01:00", ns(2025, 1, 1, 0, 30)),
        ("2024-03-01T00:30:00+01", ns(2024, 2, 29, 23, 30)),  # back into a leap day
        ("2023-03-01T00:30:00+0100", ns(2023, 2, 28, 23, 30)),
    ],
)
def test_offsets_that_change_the_date(stamp: str, expected: int) -> None:
    assert parse_one(stamp) == expected


def test_python_isoformat_round_trips() -> None:
    rng = np.random.default_rng(11)
    moments = []
    seconds, micros, offsets = (
        rng.integers(lo, hi, 300) for lo, hi in ((946_684_800, 4_102_444_799), (0, 999_999), (-720, 840))
    )
    for second, micro, minutes in zip(seconds, micros, offsets, strict=True):
        zone = dt.timezone(dt.timedelta(minutes=int(minutes)))
        moments.append(dt.datetime.fromtimestamp(int(second), tz=zone).replace(microsecond=int(micro)))
    values, ok = parse_stamps(pa.array([m.isoformat() for m in moments]))
    assert ok.all()
    expected = [int(m.timestamp()) * 1_000_000_000 + m.microsecond * 1000 for m in moments]
    assert values.tolist() == expected


@pytest.mark.parametrize(
    ("zone", "wall", "expected"),
    [
        ("Europe/Berlin", "2025-08-12 14:00:00", ns(2025, 8, 12, 12)),  # summer: +02:00
        ("Europe/Berlin", "2025-01-12 13:00:00", ns(2025, 1, 12, 12)),  # winter: +01:00
        ("America/New_York", "2025-08-12T08:00:00.5", ns(2025, 8, 12, 12, micro_ns=500_000_000)),
        ("Asia/Kolkata", "2025-08-12 00:00:00", ns(2025, 8, 11, 18, 30)),  # date changes
        ("+05:30", "2025-08-12 00:00:00", ns(2025, 8, 11, 18, 30)),
        ("-0300", "2025-08-12 09:00:00", ns(2025, 8, 12, 12)),
        ("UTC", "2025-08-12 12:00:00", ns(2025, 8, 12, 12)),
    ],
)
def test_stamps_without_an_offset_are_in_the_campaign_zone(zone: str, wall: str, expected: int) -> None:
    assert parse_one(wall, zone) == expected
    assert parse_one(wall.replace(" ", "T") + "Z", zone) == parse_one(wall.replace(" ", "T") + "Z")  # Z wins


def test_daylight_saving_gap_and_repeated_hour() -> None:
    berlin = ZoneInfo("Europe/Berlin")
    # 02:30 on 2025-03-30 never happened in Berlin; 02:30 on 2025-10-26 happened twice: the first is taken.
    assert parse_one("2025-03-30 02:30:00", "Europe/Berlin") is None
    first = dt.datetime(2025, 10, 26, 2, 30, tzinfo=berlin, fold=0)
    assert parse_one("2025-10-26 02:30:00", "Europe/Berlin") == int(first.timestamp()) * 1_000_000_000
    values, exists = utc_from_local(np.array([0, 1_743_301_800_000_000_000]), "Europe/Berlin")
    assert exists.tolist() == [True, False] and values[0] == -3_600_000_000_000


@pytest.mark.parametrize(
    "stamp",
    [
        "2025-13-01T00:00:00Z",
        "2025-02-29T00:00:00Z",  # not a leap year
        "2025-04-31T00:00:00Z",
        "2025-08-12T24:00:00Z",
        "2025-08-12T12:00:00+2",
        "2025-08-12T12:00:00 +02:00",
        "2025/08/12 12:00:00",
        "12/08/2025 12:00:00",
        "12:00:00",
        "2025-08-12",
        "12.5",  # seconds since power-on, not a date
        "4102444800",  # 2100-01-01: beyond the bounds
        "9999999999999999999999",
        "",
        "NaN",
    ],
)
def test_what_is_not_a_stamp(stamp: str) -> None:
    assert parse_one(stamp) is None


def test_unix_seconds_can_be_refused_and_nulls_are_not_stamps() -> None:
    assert parse_one("1754999999.25", unix=False) is None
    values, ok = parse_stamps(pa.chunked_array([["2025-08-12T12:00:00Z", None], ["1754999999"]]))
    assert ok.tolist() == [True, False, True] and values[1] == 0


def test_zone_problems() -> None:
    assert zone_problem("Europe/Berlin") is None and zone_problem("UTC") is None and zone_problem("+02:00") is None
    assert "unknown time zone 'Mars/Olympus'" in str(zone_problem("Mars/Olympus"))
