"""A hostile file cannot make a reader's report grow with it: corrupt ranges are coalesced and capped.

Memory on such files is measured by benchmarks/bench_hostile.py (a figure, not a test here).
"""

from __future__ import annotations

import struct
from pathlib import Path

from logs import tlog_log, ubx_log

from windscope.ingest import dataflash, tlog, ubx
from windscope.ingest.report import MAX_CORRUPT_RANGES, IngestReport

# One FMT (id 0x81, 19 bytes long), then "A3 95 81" over and over: a 19-byte record, then 2 bytes that are no record.
_FMT = struct.pack("<3sBB4s16s64s", b"\xa3\x95\x80", 0x81, 19, b"HOST", b"QII", b"TimeUS,A,B")


def test_ranges_that_touch_are_merged_and_those_beyond_the_cap_only_counted() -> None:
    report = IngestReport(path="x", format="dataflash", size_bytes=10_000)
    report.add_corrupt_range(0, 5)
    report.add_corrupt_range(5, 9)  # touches: merged
    report.add_corrupt_range(7, 8)  # inside: merged
    for k in range(MAX_CORRUPT_RANGES + 10):
        report.add_corrupt_range(20 + 3 * k, 21 + 3 * k)
    report.add_corrupt_range(21 + 3 * (MAX_CORRUPT_RANGES + 9), 5000)  # touches the last omitted one
    assert report.corrupt_ranges[0] == (0, 9)
    assert len(report.corrupt_ranges) == MAX_CORRUPT_RANGES
    assert report.corrupt_ranges_omitted == 11
    assert report.corrupt_bytes == 9 + (MAX_CORRUPT_RANGES + 10) + (5000 - 21 - 3 * (MAX_CORRUPT_RANGES + 9))
    assert "_last_corrupt_end" not in report.to_dict() and report.to_dict()["corrupt_ranges_omitted"] == 11
    assert not report.clean


def test_dataflash_report_of_the_issue_file_is_capped(tmp_path: Path) -> None:
    path = tmp_path / "hostile.bin"
    path.write_bytes(_FMT + b"\xa3\x95\x81" * 20_000)
    result = dataflash.read_messages_with_report(path)
    report = result[1]
    total = report.dropped["corrupt range"]
    assert total > 2_000
    assert len(report.corrupt_ranges) == MAX_CORRUPT_RANGES
    assert report.corrupt_ranges_omitted == total - MAX_CORRUPT_RANGES
    assert report.corrupt_ranges[:2] == [(len(_FMT) + 19, len(_FMT) + 21), (len(_FMT) + 40, len(_FMT) + 42)]
    assert report.corrupt_bytes == 2 * total
    assert result[0]["HOST"].num_rows == total  # every record between the damage is kept


def test_ubx_and_tlog_reports_are_capped(tmp_path: Path) -> None:
    for build, read, garbage in ((ubx_log, ubx.read, b"\xb5\x62\xff\x00"), (tlog_log, tlog.read, b"\x00garbage")):
        folder = tmp_path / build.__name__
        folder.mkdir()
        path = build(folder)
        clean = path.read_bytes()
        path.write_bytes((clean + garbage) * (MAX_CORRUPT_RANGES + 50))
        report = read(path).report
        assert len(report.corrupt_ranges) == MAX_CORRUPT_RANGES, build.__name__
        assert report.corrupt_ranges_omitted >= 49, build.__name__
