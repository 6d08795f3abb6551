"""Error messages of the binary readers that the per-format tests do not reach: each names file and place."""

from __future__ import annotations

from pathlib import Path

import pytest
from logs import dataflash_log, tlog_log, ulog_log

from windscope.errors import CorruptFileError, FormatError, TruncatedFileError, WindscopeError
from windscope.ingest import dataflash, tlog, ulog
from windscope.ingest.registry import READERS


@pytest.mark.parametrize("reader", [dataflash.read, tlog.read, ulog.read])
def test_unreadable_path(tmp_path: Path, reader: object) -> None:
    with pytest.raises(FormatError, match=r"cannot read the file.*check the path"):
        reader(tmp_path)  # type: ignore[operator]


@pytest.mark.parametrize("fmt", sorted(READERS))
def test_missing_file(tmp_path: Path, fmt: str) -> None:
    with pytest.raises(WindscopeError, match=r"nothing-here"):
        READERS[fmt].load()(tmp_path / "nothing-here")  # type: ignore[call-arg]


def test_dataflash_cut_inside_a_record_header(tmp_path: Path) -> None:
    path = dataflash_log(tmp_path)
    path.write_bytes(path.read_bytes() + b"\xa3")
    with pytest.raises(TruncatedFileError, match=rf"{path.name} at byte \d+: the file ends inside a record header"):
        dataflash.read(path, strict=True)
    result = dataflash.read(path)
    assert result.report.truncated


def test_tlog_garbage_in_strict_mode(tmp_path: Path) -> None:
    path = tlog_log(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[:40] + b"\x00garbage\x00" + data[40:])
    with pytest.raises(CorruptFileError, match=r"at byte \d+: .*bytes that are not a time stamp followed by a MAVLink"):
        tlog.read(path, strict=True)


def test_ulog_that_is_not_a_ulog(tmp_path: Path) -> None:
    path = ulog_log(tmp_path)
    path.write_bytes(b"ULog\x01\x12\x35" + b"\xff" * 40)
    with pytest.raises(CorruptFileError, match=r"small\.ulg: pyulog could not parse .*a message length points outside"):
        ulog.read(path, strict=True)
