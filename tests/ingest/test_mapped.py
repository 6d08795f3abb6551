"""Mapped CSV: a TOML mapping turns a foreign CSV into a canonical stream."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from windscope.errors import FormatError, ManifestError, ReaderOptionError
from windscope.ingest import mapped
from windscope.schemas.streams import reader_schema

STATION_CSV = """timestamp,u,v,ws,wd,temp
2024-05-01T12:00:00.000,1.0,2.0,36.0,270,68
2024-05-01T12:00:00.500,1.5,not-a-number,36.0,270,68
2024-05-01T12:00:01.000,2.0,1.0,18.0,180,
"""

MAPPING = """file = "station_east.csv"
stream = "wind_ref"
[time]
column = "timestamp"
format = "iso8601"
timezone = "+02:00"
uncertainty_s = 0.2
[columns]
wind_e = { column = "u", unit = "m/s" }
wind_n = { column = "v", unit = "knots" }
speed = { column = "ws", unit = "km/h" }
direction = { column = "wd", unit = "deg" }
sonic_temperature = { column = "temp", unit = "degF" }
status = { value = 0 }
"""


def _write(tmp_path: Path, mapping: str = MAPPING, csv: str = STATION_CSV) -> Path:
    (tmp_path / "station_east.csv").write_text(csv)
    path = tmp_path / "station_east.toml"
    path.write_text(mapping)
    return path


def test_units_time_zone_and_bad_rows(tmp_path: Path) -> None:
    result = mapped.read(_write(tmp_path))
    table = result.streams["wind_ref"]
    assert table.schema.equals(reader_schema("wind_ref"), check_metadata=True)
    rows = table.to_pylist()
    assert len(rows) == 2 and result.report.dropped == {"bad value in v": 1}
    assert result.report.records == {"csv row": 3}
    # 12:00 at +02:00 is 10:00 UTC.
    assert rows[0]["device_ns"] == 1_714_557_600_000_000_000 == rows[0]["utc_ns"]
    assert rows[0]["wind_n"] == pytest.approx(2.0 * 1852 / 3600)
    assert rows[0]["speed"] == pytest.approx(10.0)
    assert rows[0]["sonic_temperature"] == pytest.approx(20.0)
    assert rows[1]["sonic_temperature"] is None  # empty cell in an optional field: null, row kept
    assert rows[0]["status"] == 0
    clock = result.clock
    assert clock is not None and clock.method == "mapped-csv-time" and clock.uncertainty_s == 0.2


def test_strict_names_the_line(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match=r"station_east\.csv line 3: bad value in column 'v'"):
        mapped.read(_write(tmp_path), strict=True)


def test_csv_with_sibling_mapping_and_derived_wind(tmp_path: Path) -> None:
    csv = tmp_path / "mast.csv"
    csv.write_text("t;speed;dir\n1714557600.25;5;90\n1714557600;10;180\nlater;1;1\n")
    (tmp_path / "mast.csv.mapping.toml").write_text(
        'file = "mast.csv"\nstream = "wind_ref"\ndelimiter = ";"\n'
        '[time]\ncolumn = "t"\nformat = "unix_s"\n'
        '[columns]\nspeed = "speed"\ndirection = { column = "dir", unit = "deg" }\nstatus = { value = 0 }\n'
    )
    result = mapped.read(csv)
    rows = result.streams["wind_ref"].to_pylist()
    assert [r["device_ns"] for r in rows] == [1_714_557_600_000_000_000, 1_714_557_600_250_000_000]  # sorted
    assert rows[0]["wind_n"] == pytest.approx(10.0) and rows[0]["wind_e"] == pytest.approx(0.0, abs=1e-9)
    assert rows[1]["wind_e"] == pytest.approx(-5.0)  # wind from the east blows toward the west
    assert result.report.dropped == {"bad value in t": 1}


def test_ned_and_frd_frames_are_converted(tmp_path: Path) -> None:
    (tmp_path / "imu.csv").write_text("ms,ax,ay,az,gz\n1000,0.1,0.2,-9.8,1.0\n")
    (tmp_path / "imu.toml").write_text(
        'file = "imu.csv"\nstream = "imu"\n[time]\ncolumn = "ms"\nformat = "unix_ms"\n'
        '[columns]\nacc_x = "ax"\nacc_y = "ay"\nacc_z = "az"\ngyr_x = { value = 0 }\ngyr_y = { value = 0 }\n'
        'gyr_z = { column = "gz", unit = "deg/s" }\n[frame]\nbody = "FRD"\n'
    )
    row = mapped.read(tmp_path / "imu.toml").streams["imu"].to_pylist()[0]
    assert row["device_ns"] == 1_000_000_000 and row["instance"] == 0
    assert (row["acc_x"], row["acc_y"], row["acc_z"]) == pytest.approx((0.1, -0.2, 9.8))
    assert row["gyr_z"] == pytest.approx(-math.pi / 180)
    (tmp_path / "att.csv").write_text("time,r,p,y\n01/05/2024 10:00:00.000000,10,5,90\n")
    (tmp_path / "att.toml").write_text(
        'file = "att.csv"\nstream = "attitude"\n[time]\ncolumn = "time"\nformat = "strftime:%d/%m/%Y %H:%M:%S.%f"\n'
        '[columns]\nroll = { column = "r", unit = "deg" }\npitch = { column = "p", unit = "deg" }\n'
        'yaw = { column = "y", unit = "deg" }\n[frame]\nglobal = "NED"\nbody = "FRD"\n'
    )
    att = mapped.read(tmp_path / "att.toml").streams["attitude"].to_pylist()[0]
    assert att["device_ns"] == 1_714_557_600_000_000_000
    assert (att["roll"], att["pitch"], att["yaw"]) == pytest.approx((math.radians(10), math.radians(-5), 0.0))


def test_ned_vertical_is_mapped_as_down(tmp_path: Path) -> None:
    mapping = MAPPING.replace("status = { value = 0 }", 'status = { value = 0 }\nwind_d = "u"\n[frame]\nglobal = "NED"')
    rows = mapped.read(_write(tmp_path, mapping)).streams["wind_ref"].to_pylist()
    assert rows[0]["wind_u"] == pytest.approx(-1.0)
    with pytest.raises(ManifestError, match=r"key 'columns.wind_u': with global = 'NED' map the down component"):
        mapped.read(_write(tmp_path, mapping.replace("wind_d", "wind_u")))


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("wind_e = {", "wind_east = {", r"key 'columns.wind_east': not a field of stream 'wind_ref'"),
        ('column = "u"', 'column = "uu"', r"key 'columns.wind_e': column 'uu' is not in station_east\.csv"),
        ('unit = "knots"', 'unit = "furlongs"', r"key 'columns.wind_n.unit': unknown unit 'furlongs'"),
        ('unit = "km/h"', 'unit = "degC"', r"key 'columns.speed.unit': 'degC' is a temperature but speed is a speed"),
        ('stream = "wind_ref"', 'stream = "wind"', r"key 'stream': unknown stream 'wind'"),
        (
            'file = "station_east.csv"',
            'file = "../station_east.csv"',
            r"key 'file': '\.\./station_east\.csv' is outside",
        ),
        ('format = "iso8601"', 'format = "julian"', r"key 'time.format': unknown time format 'julian'"),
        ('timezone = "+02:00"', 'timezone = "Mars/Olympus"', r"key 'time.timezone': unknown time zone"),
        ("status = { value = 0 }", "", r"key 'columns': stream 'wind_ref' needs status"),
    ],
)
def test_mapping_errors_name_the_key(tmp_path: Path, old: str, new: str, message: str) -> None:
    assert old in MAPPING
    (tmp_path / "station_east.csv").write_text(STATION_CSV)
    with pytest.raises(ManifestError, match=message):
        mapped.read(_write(tmp_path, MAPPING.replace(old, new)))


def test_csv_without_mapping(tmp_path: Path) -> None:
    csv = tmp_path / "lonely.csv"
    csv.write_text("a,b\n1,2\n")
    with pytest.raises(ManifestError, match=r"lonely\.csv: key 'file': no mapping file: expected lonely\.csv\.mapping"):
        mapped.read(csv)


def test_integer_fields_reject_fractions(tmp_path: Path) -> None:
    mapping = MAPPING.replace("status = { value = 0 }", 'status = "ws"')
    result = mapped.read(_write(tmp_path, mapping, STATION_CSV.replace("36.0,270", "36.5,270", 1)))
    assert result.report.dropped == {"bad value in ws": 1, "bad value in v": 1}
    assert np.array_equal(result.streams["wind_ref"].column("status").to_numpy(), [18])


def _station(tmp_path: Path, stamps: list[str], time: str = "") -> Path:
    (tmp_path / "mast.csv").write_text("t,ws,wd\n" + "".join(f"{stamp},2.0,90\n" for stamp in stamps))
    path = tmp_path / "mast.toml"
    path.write_text(
        f'file = "mast.csv"\nstream = "wind_ref"\n[time]\ncolumn = "t"\n{time}'
        '[columns]\nspeed = "ws"\ndirection = "wd"\nstatus = { value = 0 }\n'
    )
    return path


def test_stamps_as_people_write_them_in_one_column(tmp_path: Path) -> None:
    noon = 1_754_999_999_000_000_000 + 1_000_000_000  # 2025-08-12T12:00:00Z
    stamps = [
        "2025-08-12T12:00:00.003+00:00",  # datetime.isoformat()
        "2025-08-12 14:00:00.003+02:00",
        "2025-08-12T07:00:00.003-0500",
        "2025-08-13T01:00:00.003+13",  # the offset moves the date back
        "2025-08-12T12:00:00.003Z",
        "2025-08-12 12:00:00.003",
        "1755000000.003",
    ]
    result = mapped.read(_station(tmp_path, stamps), strict=True)
    assert result.streams["wind_ref"]["device_ns"].to_pylist() == [noon + 3_000_000] * len(stamps)
    # "iso8601" is the same reader without Unix seconds.
    result = mapped.read(_station(tmp_path, stamps, 'format = "iso8601"\n'))
    assert result.report.dropped == {"bad value in t": 1}


def test_stamps_without_an_offset_take_the_mapping_or_the_campaign_zone(tmp_path: Path) -> None:
    noon = 1_755_000_000_000_000_000
    local = ["2025-08-12 14:00:00", "2025-08-12T12:00:00Z"]
    read = mapped.read(_station(tmp_path, local), timezone="Europe/Berlin")
    assert read.streams["wind_ref"]["device_ns"].to_pylist() == [noon, noon]
    mapping = _station(tmp_path, local, 'timezone = "America/New_York"\n')
    new_york = mapped.read(mapping, timezone="Europe/Berlin").streams["wind_ref"]["device_ns"].to_pylist()
    assert new_york == [noon, noon + 6 * 3_600_000_000_000]  # 14:00 at -04:00 is 18:00 UTC (rows in time order)
    with pytest.raises(ReaderOptionError, match=r"mast\.toml: option timezone of the mapped-csv reader: unknown"):
        mapped.read(_station(tmp_path, local), timezone="Mars/Olympus")


def test_a_local_time_the_clocks_skipped_is_a_bad_row(tmp_path: Path) -> None:
    # Europe/Berlin skipped 02:00-03:00 on 2024-03-31 (before, such a row failed the whole file as an unknown zone).
    mapping = _station(tmp_path, ["2024-03-31 01:30:00", "2024-03-31 02:30:00", "2024-03-31 03:30:00"])
    result = mapped.read(mapping, timezone="Europe/Berlin")
    assert result.report.dropped == {"bad value in t": 1}
    assert result.streams["wind_ref"]["device_ns"].to_pylist() == [1_711_845_000_000_000_000, 1_711_848_600_000_000_000]


def test_time_stamps_in_a_form_not_understood_quote_the_line(tmp_path: Path) -> None:
    mapping = _station(tmp_path, ["12/08/2025 12:00", "12/08/2025 12:01"])
    message = (
        r"mast\.csv line 2: the time stamp in column 't' is not in a form windscope reads: '12/08/2025 12:00,2\.0,90' "
        r"\(accepted: ISO 8601 such as .* or Unix seconds such as 1754999999\.25; fix the row, or set the \[time\] "
        r"format in mast\.toml\)"
    )
    with pytest.raises(FormatError, match=message):
        mapped.read(mapping)
    mapping = _station(tmp_path, ["2025-08-12T12:00:00Z", "noon"])
    assert mapped.read(mapping).report.dropped == {"bad value in t": 1}
    with pytest.raises(FormatError, match=r"mast\.csv line 3: the time stamp in column 't' .*: 'noon,2\.0,90'"):
        mapped.read(mapping, strict=True)


def _one_line(data: bytes, start: int, *_: int) -> int:
    """A block of one line: chunks as small as they come."""
    return data.find(b"\n", start) + 1 or len(data)


def test_text_fields_keep_their_text_across_chunks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Small chunks, so that the kept text of several chunks is joined.
    monkeypatch.setattr(mapped, "block_end", _one_line)
    (tmp_path / "ev.csv").write_text("t,kind,msg\n1714557600,mode,LOITER\n1714557601,arm,\n1714557600.5,message,hi\n")
    (tmp_path / "ev.toml").write_text(
        'file = "ev.csv"\nstream = "events"\n[time]\ncolumn = "t"\nformat = "unix_s"\n'
        '[columns]\nkind = "kind"\ntext = "msg"\ncode = { value = 3 }\n'
    )
    result = mapped.read(tmp_path / "ev.toml")
    rows = result.streams["events"].to_pylist()
    assert [(r["kind"], r["text"], r["code"]) for r in rows] == [("mode", "LOITER", 3), ("message", "hi", 3)]
    assert result.report.dropped == {"bad value in msg": 1} and result.report.records == {"csv row": 3}
    with pytest.raises(FormatError, match=r"ev\.csv line 3: bad value in column 'msg'"):
        mapped.read(tmp_path / "ev.toml", strict=True)


def test_a_quoted_cell_across_lines_stays_whole_and_a_stray_quote_spoils_only_its_chunk(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(mapped, "block_end", _one_line)
    rows = ['1714557600,message,"two\nlines"', "1714557601,mode,AUTO"]
    (tmp_path / "ev.csv").write_text("t,kind,msg\n" + "\n".join(rows) + "\n")
    (tmp_path / "ev.toml").write_text(
        'file = "ev.csv"\nstream = "events"\n[time]\ncolumn = "t"\nformat = "unix_s"\n'
        '[columns]\nkind = "kind"\ntext = "msg"\n'
    )
    result = mapped.read(tmp_path / "ev.toml", strict=True)
    assert result.streams["events"]["text"].to_pylist() == ["two\nlines", "AUTO"]
    # A stray quote: its chunk grows to the limit and then reads without quoting; the rows after it read as ever.
    monkeypatch.setattr(mapped, "_MAX_QUOTED_LINES", 3)
    rows = ['1714557600,message,"never closed'] + [f"{1714557601 + k},mode,M{k}" for k in range(8)]
    (tmp_path / "ev.csv").write_text("t,kind,msg\n" + "\n".join(rows) + "\n")
    result = mapped.read(tmp_path / "ev.toml")
    assert result.streams["events"]["text"].to_pylist() == ['"never closed'] + [f"M{k}" for k in range(8)]


def test_an_empty_csv_and_an_index_on_text_are_refused(tmp_path: Path) -> None:
    (tmp_path / "ev.csv").write_text("")
    (tmp_path / "ev.toml").write_text(
        'file = "ev.csv"\nstream = "events"\n[time]\ncolumn = "t"\nformat = "unix_s"\n'
        '[columns]\nkind = "kind"\ntext = "msg"\n'
    )
    with pytest.raises(FormatError, match=r"ev\.csv line 1: not a readable CSV file \(empty CSV\)"):
        mapped.read(tmp_path / "ev.toml")
    (tmp_path / "ev.toml").write_text(
        'file = "ev.csv"\nstream = "events"\n[time]\ncolumn = "t"\nformat = "unix_s"\n'
        '[columns]\nkind = "kind"\ntext = { column = "msg", index = 0 }\n'
    )
    with pytest.raises(ManifestError, match=r"key 'columns.text.index': text is text, not a number of a vector cell"):
        mapped.read(tmp_path / "ev.toml")
