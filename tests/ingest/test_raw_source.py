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

BYTES_FORMATS = {"dataflash", "ulog", "tlog", "ubx", "gill", "rpm", "mapped-csv"}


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


def test_a_ulog_raw_source_is_parsed_from_its_bytes(real_data: Path, tmp_path: Path) -> None:
    # pyulog seeks in the bytes already read: the file on disk is gone, and cut bytes read as the cut file does.
    data = (real_data / "px4-sample.ulg").read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[:300_000])
    from_path = read_any(cut)
    cut.unlink()
    from_bytes = read_any(RawSource(cut, data[:300_000]))
    assert _equal(dict(from_bytes.streams), dict(from_path.streams))
    assert from_bytes.report.to_dict() == from_path.report.to_dict()


def test_a_mapped_csv_raw_source_is_decoded_from_its_bytes(tmp_path: Path) -> None:
    # The mapping beside the CSV is read from disk; the CSV's own bytes come from the source (the file now differs).
    csv = tmp_path / "station.csv"
    csv.write_text("time,u,v\n2024-05-29T16:26:40Z,1.5,0\n2024-05-29T16:26:41Z,2.5,0\n", encoding="utf-8")
    (tmp_path / "station.csv.mapping.toml").write_text(
        'stream = "wind_ref"\nfile = "station.csv"\n[time]\ncolumn = "time"\n'
        '[columns]\nwind_e = { column = "u" }\nwind_n = { column = "v" }\nstatus = { value = 0 }\n',
        encoding="utf-8",
    )
    source = RawSource(csv, csv.read_bytes())
    csv.write_text("time,u,v\n", encoding="utf-8")
    table = read_any(source).streams["wind_ref"]
    assert table.column("wind_e").to_pylist() == [1.5, 2.5]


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
