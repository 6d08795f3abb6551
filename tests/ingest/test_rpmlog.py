from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from windscope.errors import FormatError, TruncatedFileError
from windscope.ingest import common, rpmlog
from windscope.schemas.streams import reader_schema
from windscope.sim.rpm_writer import write_rpm_log

RTC = 1_626_890_531  # 2021-07-21 18:02:11
N = 80


def log(path: Path, rotors: int = 4) -> tuple[np.ndarray, np.ndarray]:
    millis = 250 * np.arange(1, N + 1) + 3
    counts = np.random.default_rng(8).integers(0, 1800, (N, rotors))
    write_rpm_log(path, RTC, millis, counts)
    return millis, counts * 60 / (21 * 0.25)


def test_round_trip_schema_and_clock(tmp_path: Path) -> None:
    path = tmp_path / "rpm.csv"
    millis, rpm = log(path)
    result = rpmlog.read(path, strict=True)
    table = result.streams["rotors"]
    assert table.schema == reader_schema("rotors")
    assert result.report.clean
    got = table.to_pydict()
    assert got["device_ns"] == (millis * 1_000_000).tolist()
    assert got["utc_ns"] == (RTC * 1_000_000_000 + millis * 1_000_000).tolist()
    for rotor in range(4):
        np.testing.assert_allclose(got[f"rpm_{rotor + 1}"], rpm[:, rotor], atol=0.005 + 1e-9)
    for column in ("rpm_5", "rpm_8", "pwm_1", "pwm_4"):
        assert set(got[column]) == {None}
    clock = result.clock
    assert clock is not None
    assert (clock.offset_ns, clock.drift_ppm, clock.d0_ns) == (RTC * 1_000_000_000, 0.0, millis[0] * 1_000_000)
    assert (clock.method, clock.uncertainty_s, clock.confidence) == ("rtc-start", 2.0, 0.1)


def test_bad_lines_are_dropped_by_reason(tmp_path: Path) -> None:
    path = tmp_path / "rpm.csv"
    log(path)
    original = path.read_text().splitlines()
    lines = list(original)
    lines[10] = "1503,100.00,200.00"  # line 11
    lines[12] = "2003,100.00,abc,0.00,0.00"
    lines[14] = "2503,100.00,-11.43,0.00,0.00"
    lines[16] = "100,0.00,0.00,0.00,0.00"
    path.write_text("\n".join(lines) + "\n")
    result = rpmlog.read(path)
    assert result.report.dropped == {
        "wrong column count": 1,
        "non-numeric": 1,
        "negative rpm": 1,
        "millis backwards": 1,
    }
    assert result.streams["rotors"].num_rows == N - 4
    assert 100_000_000 not in result.streams["rotors"]["device_ns"].to_pylist()
    with pytest.raises(FormatError, match=r"rpm.csv line 11: expected 5 columns, found 3 \(read without strict"):
        rpmlog.read(path, strict=True)
    for index, message in [
        (12, "line 13: a value is not a number"),
        (14, "line 15: a rotor speed is negative"),
        (16, "line 17: millis is smaller than on an earlier line"),
    ]:
        only = list(original)
        only[index] = lines[index]
        path.write_text("\n".join(only) + "\n")
        with pytest.raises(FormatError, match=message):
            rpmlog.read(path, strict=True)


def test_truncated_last_line(tmp_path: Path) -> None:
    path = tmp_path / "rpm.csv"
    log(path)
    path.write_bytes(path.read_bytes()[:-12])
    result = rpmlog.read(path)
    assert result.report.truncated
    assert result.report.dropped == {"truncated": 1}
    assert result.streams["rotors"].num_rows == N - 1
    with pytest.raises(TruncatedFileError, match=rf"line {N + 5}: the last line is cut off"):
        rpmlog.read(path, strict=True)


def test_header_only_file_without_comments_and_other_column_names(tmp_path: Path) -> None:
    path = tmp_path / "bare.csv"
    path.write_text("millis,motor1,motor2,rpm3\r\n250,11.43,0.00,22.86\r\n500,0.00,11.43,0.00\r\n")
    result = rpmlog.read(path, strict=True)
    assert result.clock is None
    assert any("clock override" in w and "campaign.toml" in w for w in result.report.warnings)
    got = result.streams["rotors"].to_pydict()
    assert got["utc_ns"] == got["device_ns"] == [250_000_000, 500_000_000]
    assert got["rpm_1"] == [11.43, 0.0]
    assert got["rpm_3"] == [22.86, 0.0]
    assert set(got["rpm_4"]) == {None}


def test_header_errors(tmp_path: Path) -> None:
    path = tmp_path / "x.csv"
    path.write_text("# windscope rotor-speed logger\n")
    with pytest.raises(FormatError, match=r"x.csv: no header line \(millis,rpm_1,...\)"):
        rpmlog.read(path)
    path.write_text("time,rpm_1\n1,2\n")
    with pytest.raises(FormatError, match="line 1: header 'time,rpm_1' is not a rotor-speed header"):
        rpmlog.read(path)
    path.write_text("# c\nmillis,rpm_1,speed\n1,2,3\n")
    with pytest.raises(FormatError, match="line 2: header column 'speed' is not a rotor column"):
        rpmlog.read(path)
    path.write_text("millis,rpm_1,rpm_1\n1,2,3\n")
    with pytest.raises(FormatError, match=r"header rotor numbers \[1, 1\] must be distinct and between 1 and 8"):
        rpmlog.read(path)


def test_bad_rtc_start(tmp_path: Path) -> None:
    path = tmp_path / "x.csv"
    path.write_text("# rtc_start: 2021-13-40 25:00:00\nmillis,rpm_1\n250,0.00\n")
    with pytest.raises(FormatError, match=r"line 1: rtc_start '2021-13-40 25:00:00' is not a date and time"):
        rpmlog.read(path)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="cannot read the file"):
        rpmlog.read(tmp_path / "absent.csv")


@pytest.mark.parametrize("cut", [False, True])
def test_blocks_of_any_size_read_the_same(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, cut: bool) -> None:
    # Comments before the header and bad lines spread over many blocks; "millis backwards" looks at every earlier line.
    path = tmp_path / "rpm.csv"
    log(path)
    lines = path.read_text().splitlines()
    lines[0:0] = ["# a comment", "# rtc_start: 2021-07-21 18:02:10"]  # the later rtc_start line is the one kept
    lines[20] = "1503,100.00,200.00"
    lines[30] = "2003,100.00,abc,0.00,0.00"
    lines[40] = "100,0.00,0.00,0.00,0.00"
    lines[50] = "# a comment among the rows"
    data = "\n".join(lines) + "\n"
    path.write_text(data[:-3] if cut else data)

    def read(block_bytes: int, strict: bool) -> object:
        with monkeypatch.context() as patch:
            patch.setattr(rpmlog, "line_blocks", functools.partial(common.line_blocks, block_bytes=block_bytes))
            try:
                result = rpmlog.read(path, strict=strict)
            except FormatError as err:
                return str(err)
        return result.streams["rotors"], result.report.to_dict(), result.clock

    for strict in (False, True):
        expected = read(1 << 20, strict)
        for block_bytes in (1, 9, 100, 1000):
            got = read(block_bytes, strict)
            if isinstance(expected, str):
                assert got == expected, block_bytes
            else:
                assert isinstance(got, tuple) and got[0].equals(expected[0]) and got[1:] == expected[1:], block_bytes
    table, report, clock = read(1 << 20, False)  # type: ignore[misc]
    assert report["dropped"] == {"wrong column count": 1, "non-numeric": 1, "millis backwards": 1} | (
        {"truncated": 1} if cut else {}
    )
    assert clock.offset_ns == RTC * 1_000_000_000
    assert table.num_rows == N - 4 - cut  # three bad rows and one turned into a comment
