from __future__ import annotations

import collections
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
from pymavlink import mavutil

from windscope.errors import CorruptFileError, TruncatedFileError
from windscope.ingest.dataflash import read, read_messages, read_messages_with_report
from windscope.schemas.streams import reader_schema
from windscope.sim.dataflash_writer import COPTER_FORMATS, DataFlashWriter, MessageFormat

REAL = Path(__file__).resolve().parents[1] / "data" / "real"
COPTER = REAL / "arducopter-3.3-log171.bin"
PLANE = REAL / "arduplane-truncated-64k.BIN"
REPO = Path(__file__).resolve().parents[2]

sys.path.insert(0, str(REPO / "tests" / "sim"))
from test_dataflash_writer import write_small_log  # noqa: E402


def pymavlink_rows(path: Path) -> dict[str, list[dict[str, Any]]]:
    log = mavutil.mavlink_connection(str(path))
    rows: dict[str, list[dict[str, Any]]] = collections.defaultdict(list)
    while (message := log.recv_match()) is not None:
        key = message.get_type()
        if message.fmt.instance_field is not None:
            key = f"{key}[{getattr(message, message.fmt.instance_field)}]"
        values = message.to_dict()
        del values["mavpackettype"]
        rows[key].append({k: v.tolist() if hasattr(v, "tolist") else v for k, v in values.items()})
    return dict(rows)


def same(ours: Any, theirs: Any) -> bool:
    if isinstance(ours, float) and isinstance(theirs, float) and math.isnan(ours) and math.isnan(theirs):
        return True
    return type(ours) is type(theirs) and ours == theirs


def assert_parity(path: Path) -> None:
    tables = read_messages(path)
    expected = pymavlink_rows(path)
    assert sorted(tables) == sorted(expected)
    for key, rows in expected.items():
        table = tables[key]
        assert table.num_rows == len(rows), key
        assert table.column_names == list(rows[0]), key
        for name in table.column_names:
            ours = table.column(name).to_pylist()
            mismatches = [i for i, row in enumerate(rows) if not same(ours[i], row[name])]
            assert not mismatches, (key, name, mismatches[:3], ours[mismatches[0]], rows[mismatches[0]][name])


@pytest.mark.parametrize("path", [COPTER, PLANE], ids=["copter-3.3", "plane-truncated"])
def test_every_message_of_real_logs_matches_pymavlink(path: Path) -> None:
    assert_parity(path)


def test_simulated_log_matches_pymavlink(tmp_path: Path) -> None:
    path = tmp_path / "sim.bin"
    write_small_log(path)
    assert_parity(path)


def test_file_messages_of_copter_4_logs_match_pymavlink(tmp_path: Path) -> None:
    # ArduCopter 4.x logs embed files (@SYS/uarts.txt, crash dumps) as FILE records, LogStructure.h's "NIBZ".
    path = tmp_path / "files.bin"
    formats = {**COPTER_FORMATS, "FILE": MessageFormat(93, "FILE", "NIBZ", ("FileName", "Offset", "Length", "Data"))}
    chunks = ["UARTV1\nSERIAL0 ", "ab\x00c", "x" * 64]
    with DataFlashWriter(path, formats) as log:
        log.add_messages("MSG", {"TimeUS": np.array([60]), "Message": ["ArduCopter V4.5.1 (windscope-sim)"]})
        log.add_messages(
            "FILE",
            {
                "FileName": ["@SYS/uarts.txt", "crash_dump.bin", "crash_dump.bin"],
                "Offset": np.array([0, 0, 4]),
                "Length": np.array([len(c) for c in chunks]),
                "Data": chunks,
            },
        )
    assert_parity(path)
    data = read_messages(path)["FILE"].column("Data").to_pylist()
    # The whole 64-byte field, as pymavlink gives it: a file's own trailing zero bytes are not lost.
    assert data == [c.encode().ljust(64, b"\x00") for c in chunks]


def test_report_of_clean_and_truncated_real_logs() -> None:
    tables, report = read_messages_with_report(COPTER)
    assert report.clean
    assert report.records == {key: table.num_rows for key, table in tables.items()}
    assert report.records["IMU2"] == 11916
    _, plane = read_messages_with_report(PLANE)
    assert plane.truncated and plane.dropped == {"truncated record": 1} and not plane.corrupt_ranges
    with pytest.raises(
        TruncatedFileError, match=r"at byte 65512: the file ends inside a AHR2 record \(21 bytes missing\)"
    ):
        read_messages(PLANE, strict=True)


def record_offsets(path: Path) -> list[int]:
    """Record start offsets by a plain walk of the FMT lengths (the file must be clean)."""
    data = path.read_bytes()
    lengths = {128: 89}
    offsets, position = [], 0
    while position < len(data):
        offsets.append(position)
        if data[position + 2] == 128:
            lengths[data[position + 3]] = data[position + 4]
        position += lengths[data[position + 2]]
    return offsets


@pytest.fixture(scope="module")
def clean_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("df") / "clean.bin"
    write_small_log(path, seconds=2.0)
    return path


def test_garbage_between_records_is_skipped_and_reported(clean_log: Path, tmp_path: Path) -> None:
    data = clean_log.read_bytes()
    cut = record_offsets(clean_log)[500]
    garbage = bytes(range(1, 120))  # no 0xA3 inside: nothing that looks like a header
    path = tmp_path / "garbage.bin"
    path.write_bytes(data[:cut] + garbage + data[cut:])
    tables, report = read_messages_with_report(path)
    assert report.corrupt_ranges == [(cut, cut + len(garbage))]
    assert report.dropped == {"corrupt range": 1}
    clean = read_messages(clean_log)
    for key, table in clean.items():
        assert tables[key].equals(table), key
    with pytest.raises(CorruptFileError, match=rf"at byte {cut}: 119 bytes that are not DataFlash records"):
        read_messages(path, strict=True)


def test_flipped_header_byte_loses_only_that_record(clean_log: Path, tmp_path: Path) -> None:
    data = bytearray(clean_log.read_bytes())
    offsets = record_offsets(clean_log)
    victim = offsets[800]
    victim_type = data[victim + 2]
    data[victim + 1] ^= 0xFF
    path = tmp_path / "flipped.bin"
    path.write_bytes(bytes(data))
    tables, report = read_messages_with_report(path)
    assert report.corrupt_ranges == [(victim, offsets[801])]
    clean = read_messages(clean_log)
    shrunk = {k: clean[k].num_rows - tables[k].num_rows for k in clean if clean[k].num_rows != tables[k].num_rows}
    assert list(shrunk.values()) == [1]
    assert data[victim + 2] == victim_type
    with pytest.raises(CorruptFileError, match=rf"at byte {victim}:"):
        read_messages(path, strict=True)


@pytest.mark.parametrize("keep", [1, 2, 3, 40, 0.37, 0.81])
def test_cut_files_keep_every_complete_record(clean_log: Path, tmp_path: Path, keep: float) -> None:
    data = clean_log.read_bytes()
    offsets = record_offsets(clean_log)
    cut = offsets[-1] + int(keep) if keep >= 1 else int(len(data) * keep)
    path = tmp_path / "cut.bin"
    path.write_bytes(data[:cut])
    tables, report = read_messages_with_report(path)
    complete = [o for o in offsets if o < cut]
    whole = sum(1 for i, o in enumerate(complete) if (offsets[i + 1] if i + 1 < len(offsets) else len(data)) <= cut)
    assert sum(report.records.values()) == whole
    partial = whole < len(complete)
    assert report.truncated == partial
    clean = read_messages(clean_log)
    for key, table in tables.items():
        assert table.equals(clean[key].slice(0, table.num_rows)), key
    if partial:
        with pytest.raises(TruncatedFileError, match=rf"at byte {complete[-1]}: the file ends inside a( \w+)? record"):
            read_messages(path, strict=True)


def test_canonical_streams_of_the_simulated_log(clean_log: Path) -> None:
    result = read(clean_log)
    assert set(result.streams) == {"imu", "attitude", "gnss", "rotors", "events", "params"}
    for stream, table in result.streams.items():
        assert table.schema.equals(reader_schema(stream), check_metadata=True), stream
        device = table.column("device_ns").to_numpy()
        assert (np.diff(device) >= 0).all(), stream
    imu = result.streams["imu"]
    assert set(imu.column("instance").to_pylist()) == {0, 1}
    assert abs(np.mean(imu.column("acc_z").to_numpy()) - 9.81) < 0.05
    raw = read_messages(clean_log)
    assert imu.column("gyr_y").to_numpy()[0] == -raw["IMU[0]"].column("GyrY").to_numpy()[0]
    attitude = result.streams["attitude"]
    yaw = attitude.column("yaw").to_numpy()
    heading = np.radians(raw["ATT"].column("Yaw").to_numpy())
    assert ((yaw > -np.pi) & (yaw <= np.pi)).all()
    np.testing.assert_allclose(np.cos(yaw), np.cos(np.pi / 2 - heading), atol=1e-12)
    gnss = result.streams["gnss"]
    np.testing.assert_allclose(gnss.column("vel_e").to_numpy(), 3.0, atol=1e-6)  # course 90 deg: due east
    np.testing.assert_allclose(gnss.column("vel_u").to_numpy(), 0.5)
    assert gnss.column("h_acc").to_pylist()[0] == 0.8 and gnss.column("fix_type").to_pylist()[0] == 3
    rotors = result.streams["rotors"]
    assert rotors.column("pwm_1").drop_null().to_pylist()[0] == 1501.0
    assert rotors.column("rpm_1").drop_null().to_pylist()[0] == 5400.0
    events = result.streams["events"].to_pylist()
    assert [(e["kind"], e["text"], e["code"]) for e in events if e["kind"] == "mode"] == [
        ("mode", "STABILIZE", 0),
        ("mode", "LOITER", 5),
    ]
    assert result.streams["params"].column("name").to_pylist() == ["ATC_RAT_RLL_P", "MOT_PWM_MIN"]
    # GMS was written as (TimeUS - 11 us) in ms: UTC - device time is constant, no drift.
    clock = result.clock
    assert clock is not None and clock.method == "gps-week-ms" and clock.uncertainty_s == 0.2
    assert clock.drift_ppm == pytest.approx(0.0, abs=1.0)
    assert clock.d0_ns == 50_000  # the first data record; UNIT, MULT and FMTU (TimeUS 0) carry no data time
    utc = result.streams["gnss"].column("utc_ns").to_numpy()
    gps_ns = result.streams["gnss"].column("device_ns").to_numpy()
    expected_utc0 = (315_964_800 + 2300 * 604_800 + 345_600 - 18) * 10**9 + int(gps_ns[0]) - 11_000
    assert abs(int(utc[0]) - expected_utc0) < 1_000_000


def test_log_without_gps_time_has_no_clock(tmp_path: Path) -> None:
    path = tmp_path / "nogps.bin"
    with DataFlashWriter(path) as log:
        log.add_messages("ATT", {"TimeUS": np.array([10, 20]), "Yaw": np.array([0.0, 180.0])})
    result = read(path)
    assert result.clock is None
    assert any("clock override in campaign.toml" in w for w in result.report.warnings)
    attitude = result.streams["attitude"]
    assert attitude.column("utc_ns").to_pylist() == attitude.column("device_ns").to_pylist() == [10_000, 20_000]
    assert attitude.column("yaw").to_pylist() == pytest.approx([np.pi / 2, -np.pi / 2])


def test_real_copter_canonical_output_is_sane() -> None:
    result = read(COPTER)
    imu = result.streams["imu"]
    assert sorted(set(imu.column("instance").to_pylist())) == [0, 1, 2]
    first_second = imu.filter(pa.compute.less(imu.column("device_ns"), imu.column("device_ns")[0].as_py() + 10**9))
    assert 9.3 < float(np.mean(first_second.column("acc_z").to_numpy())) < 10.3
    yaw = result.streams["attitude"].column("yaw").to_numpy()
    assert ((yaw > -np.pi) & (yaw <= np.pi)).all()
    clock = result.clock
    assert clock is not None and abs(clock.drift_ppm) < 100
    utc = result.streams["gnss"].column("utc_ns").to_numpy()
    assert np.datetime64("2015-01-01") < utc.astype("datetime64[ns]").min()
    assert utc.astype("datetime64[ns]").max() < np.datetime64("2017-01-01")
    gnss = result.streams["gnss"]
    assert set(gnss.column("fix_type").to_pylist()) <= {0, 2, 3, 4, 5, 6}
    assert gnss.column("h_acc").null_count == gnss.num_rows
    assert result.report.format == "dataflash"
