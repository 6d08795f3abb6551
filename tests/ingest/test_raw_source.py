"""A file already read (RawSource) is decoded from its bytes, never read again, and gives what its path gives."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pyarrow as pa
import pytest

from windscope.errors import FormatError, ReaderOptionError
from windscope.ingest.common import RawSource, read_source
from windscope.ingest.detect import detect, read_any, read_campaign_file
from windscope.ingest.registry import READERS

BYTES_FORMATS = {"dataflash", "tlog", "ubx", "gill", "rpm"}


def _campaign_file(campaign: Path, fmt: str) -> Path:
    for path in sorted((campaign / "raw").rglob("*")):
        if path.is_file() and detect(path) == fmt:
            return path
    raise AssertionError(f"the quick campaign has no {fmt} file")


def _equal(a: dict[str, pa.Table], b: dict[str, pa.Table]) -> bool:
    return a.keys() == b.keys() and all(a[k].equals(b[k], check_metadata=True) for k in a)


def test_the_registry_says_which_readers_take_bytes() -> None:
    assert {name for name, entry in READERS.items() if entry.takes_bytes} == BYTES_FORMATS


@pytest.mark.parametrize("fmt", ["dataflash", "ubx", "gill", "rpm"])
def test_a_raw_source_reads_nothing_from_disk_and_gives_what_the_path_gives(
    quick_campaign: Path, tmp_path: Path, fmt: str
) -> None:
    original = _campaign_file(quick_campaign, fmt)
    path = tmp_path / original.name
    shutil.copyfile(original, path)
    from_path = read_campaign_file(path)
    source = RawSource(path, path.read_bytes())
    path.unlink()  # any read of the file now fails
    from_bytes = read_campaign_file(source)
    assert _equal(dict(from_bytes.streams), dict(from_path.streams))
    assert from_bytes.report.to_dict() == from_path.report.to_dict()
    assert from_bytes.report.path == str(path)
    assert detect(source) == fmt


def test_a_raw_source_of_a_real_log_decodes_like_its_path(real_data: Path) -> None:
    path = real_data / "arducopter-3.3-log171.bin"
    from_bytes = read_any(RawSource(path, path.read_bytes()))
    assert _equal(dict(from_bytes.streams), dict(read_any(path).streams))


def test_readers_that_open_the_path_are_given_the_path(real_data: Path) -> None:
    # pyulog reads the ULog file itself: given a RawSource whose bytes are cut short, it still reads the whole file.
    path = real_data / "px4-sample.ulg"
    cut = RawSource(path, path.read_bytes()[:8192])
    assert _equal(dict(read_any(cut).streams), dict(read_any(path).streams))


def test_read_source_hands_back_the_bytes_and_names_the_path(tmp_path: Path) -> None:
    source = RawSource(tmp_path / "absent.bin", b"\xa3\x95")
    assert read_source(source) == (tmp_path / "absent.bin", b"\xa3\x95")
    assert str(source) == str(tmp_path / "absent.bin")
    with pytest.raises(FormatError, match=re.escape("absent.bin: cannot read the file")):
        read_source(tmp_path / "absent.bin")


def test_an_option_the_reader_does_not_take_is_refused_for_a_raw_source(real_data: Path) -> None:
    path = real_data / "ublox-mixed.ubx"
    with pytest.raises(ReaderOptionError, match=re.escape("the ubx reader takes no option 'timezone'")):
        read_any(RawSource(path, path.read_bytes()), timezone="UTC")
