"""The rotor-speed reader on the shortest valid rows, where every byte becomes table cells (the hostile-memory case).

The reader parses rows straight into columns allocated for the most rows the file can hold; these tests pin that
the table it builds is exactly the file's rows. The expected values are written here from the rows as generated,
never by the reader.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from windscope.ingest import common, rpmlog
from windscope.schemas.streams import MAX_ROTORS, reader_schema

RTC = 1_716_999_999  # 2024-05-29 16:26:39
HEAD = "# windscope rotor-speed logger\n# rtc_start: 2024-05-29 16:26:39\nmillis,rpm_1,rpm_2,rpm_3,rpm_4\n"


def shortest_rows(count: int) -> tuple[list[int], list[list[int]], str]:
    """``count`` rows of single digits (10 bytes each): millis rising by 0 or 1 (repeats are valid), rpm 0-9."""
    rng = np.random.default_rng(12)
    millis = np.minimum(np.cumsum(rng.integers(0, 2, count)), 9).tolist()
    rpm = rng.integers(0, 10, (count, 4)).tolist()
    lines = "".join(f"{m},{a},{b},{c},{d}\n" for m, (a, b, c, d) in zip(millis, rpm, strict=True))
    return millis, rpm, lines


def read_with_blocks(path: Path, monkeypatch: pytest.MonkeyPatch, block_lines: int) -> rpmlog.ReadResult:
    with monkeypatch.context() as patch:
        patch.setattr(rpmlog, "line_blocks", functools.partial(common.line_blocks, block_lines=block_lines))
        return rpmlog.read(path, strict=True)


@pytest.mark.parametrize("block_lines", [1, 7, 8192])
def test_shortest_valid_rows_decode_to_their_values(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, block_lines: int
) -> None:
    millis, rpm, lines = shortest_rows(3000)
    path = tmp_path / "short.csv"
    path.write_text(HEAD + lines)
    result = read_with_blocks(path, monkeypatch, block_lines)
    table = result.streams["rotors"]
    assert table.schema == reader_schema("rotors")
    assert result.report.clean and result.report.records == {"row": 3000}
    got = table.to_pydict()
    assert got["device_ns"] == [m * 1_000_000 for m in millis]
    assert got["utc_ns"] == [RTC * 1_000_000_000 + m * 1_000_000 for m in millis]
    for rotor in range(4):
        assert got[f"rpm_{rotor + 1}"] == [float(row[rotor]) for row in rpm]
    for name in [f"rpm_{i}" for i in range(5, MAX_ROTORS + 1)] + [f"pwm_{i}" for i in range(1, MAX_ROTORS + 1)]:
        assert table.column(name).null_count == 3000, name


def test_rows_among_dropped_lines_and_a_cut_last_line(tmp_path: Path) -> None:
    # One rotor, rows of the shortest length a file allows (4 bytes), between lines of every kind that is dropped or
    # skipped: the columns, allocated for the most rows possible, end at the rows kept. The last line has no
    # newline, so it may have lost digits: it is dropped as truncated even though it parses.
    rows = [(0, "0"), (0, "7"), (1, "2.5"), (3, " 4 "), (3, "0")]
    text = "millis,rpm_1\n0,0\n\n# note\n0,7\n1,2,3\n1,2.5\nx,1\n3, 4 \n2,1\n5,-1\n3,0\n3,0"
    path = tmp_path / "mixed.csv"
    path.write_text(text)
    result = rpmlog.read(path)
    assert result.report.dropped == {
        "wrong column count": 1,
        "non-numeric": 1,
        "millis backwards": 1,
        "negative rpm": 1,
        "truncated": 1,
    }
    assert result.report.records == {"row": len(rows)}
    got = result.streams["rotors"].to_pydict()
    assert got["device_ns"] == got["utc_ns"] == [m * 1_000_000 for m, _ in rows]
    assert got["rpm_1"] == [float(value) for _, value in rows]
    assert set(got["rpm_2"]) == {None}


def test_a_file_of_only_the_header_gives_an_empty_table(tmp_path: Path) -> None:
    path = tmp_path / "empty.csv"
    path.write_text(HEAD)
    result = rpmlog.read(path, strict=True)
    assert result.streams["rotors"].num_rows == 0
    assert result.streams["rotors"].schema == reader_schema("rotors")
