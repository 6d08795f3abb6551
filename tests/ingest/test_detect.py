"""Format detection by content, whatever the file is called, and dispatch through read_any."""

from __future__ import annotations

import functools
import inspect
import operator
import shutil
import struct
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from windscope.errors import ReaderOptionError, UnknownFormatError
from windscope.ingest.detect import FORMATS, detect, read_any, read_campaign_file
from windscope.ingest.registry import READERS

REAL = Path(__file__).resolve().parents[1] / "data" / "real"


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("arducopter-3.3-log171.bin", "dataflash"),
        ("arduplane-truncated-64k.BIN", "dataflash"),
        ("px4-sample.ulg", "ulog"),
        ("ublox-mixed.ubx", "ubx"),
    ],
)
def test_real_files_even_renamed(tmp_path: Path, name: str, expected: str) -> None:
    assert detect(REAL / name) == expected
    renamed = tmp_path / "capture.txt"
    shutil.copyfile(REAL / name, renamed)
    assert detect(renamed) == expected


def _tlog_bytes(records: int) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    packet = mavlink.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)
    return b"".join(struct.pack(">Q", 1_717_000_000_000_000 + k) + packet for k in range(records))


@pytest.mark.parametrize("records", [1, 3, 500])
def test_tlog(tmp_path: Path, records: int) -> None:
    path = tmp_path / "flight.bin"
    path.write_bytes(_tlog_bytes(records))
    assert detect(path) == "tlog"


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (b"\x02Q,229,002.74,M,00,\x0316\r\n\x02Q,230,002.70,M,00,\x0310\r\n", "gill"),
        (b"2024-05-01T12:00:00.100 Q,349,000.05,M,00,15\r\n", "gill"),
        (b"$IIMWV,120,R,002.10,M,A*38\r\n", "gill"),
        (
            b"# windscope rotor-speed logger v1\nrtc_start,2024-05-01T12:00:00Z\nmillis,rpm_1,rpm_2\n0,5000,5100\n",
            "rpm",
        ),
        (b"millis,rpm_1,rpm_2,rpm_3,rpm_4\n10,5000,5001,5002,5003\n", "rpm"),
    ],
)
def test_text_formats_with_wrong_extensions(tmp_path: Path, content: bytes, expected: str) -> None:
    path = tmp_path / "data.ulg"
    path.write_bytes(content)
    assert detect(path) == expected


def _station_csv(folder: Path, name: str, stamp: str) -> Path:
    """A one-row wind CSV with its sibling mapping (time stamps read in the default "auto" form)."""
    csv = folder / name
    csv.write_text(f"time,ws\n{stamp},3.5\n")
    folder.joinpath(name + ".mapping.toml").write_text(
        f'file = "{name}"\nstream = "wind_ref"\n[time]\ncolumn = "time"\n'
        '[columns]\nspeed = "ws"\ndirection = { value = 90.0 }\nstatus = { value = 0 }\n'
    )
    return csv


def test_mapping_file_and_csv_with_a_sibling_mapping(tmp_path: Path) -> None:
    csv = _station_csv(tmp_path, "east.dat", "1717000000")
    mapping = tmp_path / "east.dat.mapping.toml"
    assert detect(mapping) == "mapped-csv"
    assert detect(csv) == "mapped-csv"
    result = read_any(csv)
    assert result.report.format == "mapped-csv" and result.streams["wind_ref"].num_rows == 1


def test_read_any_refuses_an_option_the_reader_does_not_take(tmp_path: Path) -> None:
    csv = _station_csv(tmp_path, "east.dat", "1717000000")
    with pytest.raises(
        ReaderOptionError,
        match=r"east\.dat: the mapped-csv reader takes no option 'north_offset_deg' \(it takes timezone\)",
    ):
        read_any(csv, north_offset_deg=10.0)
    with pytest.raises(ReaderOptionError, match=r"the ulog reader takes no option 'rate_hz', 'timezone' \(it takes no"):
        read_any(REAL / "px4-sample.ulg", timezone="UTC", rate_hz=4.0)
    assert read_any(csv, timezone="+01:00").streams["wind_ref"].num_rows == 1


def test_every_registered_reader_takes_exactly_its_declared_options() -> None:
    # The registry's declarations are what read_any checks against: they must be the readers' own signatures.
    assert FORMATS == ("dataflash", "ulog", "tlog", "ubx", "gill", "rpm", "mapped-csv", "rosbag2", "mcap")
    for name, entry in READERS.items():
        parameters = inspect.signature(entry.load()).parameters
        assert list(parameters)[:2] == ["path", "strict"], name
        assert set(parameters) - {"path", "strict"} == entry.options, name
        assert entry.campaign_facts <= entry.options, name


def test_a_campaign_file_gets_the_campaign_facts_its_format_needs(tmp_path: Path) -> None:
    body = "Q,000,002.00,M,00,"
    checksum = f"{functools.reduce(operator.xor, body.encode(), 0):02X}"
    sonic = tmp_path / "sonic.txt"
    sonic.write_text(f"2024-05-01 14:00:00 \x02{body}\x03{checksum}\n")
    got = read_campaign_file(sonic, north_offset_deg=90.0, timezone="Europe/Berlin").streams["wind_ref"].to_pylist()
    assert got[0]["device_ns"] == 1_714_564_800_000_000_000  # 14:00 at +02:00
    assert got[0]["direction"] == pytest.approx(90.0)  # the north offset turned the instrument's 0 deg
    csv = _station_csv(tmp_path, "mast.csv", "2024-05-01 14:00:00")
    result = read_campaign_file(csv, north_offset_deg=10.0, timezone="Europe/Berlin")
    assert result.streams["wind_ref"]["device_ns"].to_pylist() == [1_714_564_800_000_000_000]
    assert result.report.warnings == [
        "the station's north_offset_deg (10) is not applied to a mapped-csv file: "
        "its wind is taken as given (east and north)"
    ]
    assert read_campaign_file(REAL / "px4-sample.ulg", timezone="Europe/Berlin").report.format == "ulog"


def test_read_any_dispatches_to_the_ulog_and_tlog_readers(tmp_path: Path) -> None:
    assert read_any(REAL / "px4-sample.ulg").report.format == "ulog"
    path = tmp_path / "link.log"
    path.write_bytes(_tlog_bytes(4))
    result = read_any(path, strict=True)
    assert result.report.format == "tlog" and result.streams["attitude"].num_rows == 4


@pytest.mark.parametrize("content", [b"just some notes\n", b"", bytes(range(256))])
def test_unknown_content(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "mystery.bin"
    path.write_bytes(content)
    with pytest.raises(
        UnknownFormatError,
        match=r"mystery\.bin at byte 0: unrecognised content; first bytes .*supported formats: dataflash, ulog, tlog",
    ):
        detect(path)
