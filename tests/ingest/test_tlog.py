"""MAVLink .tlog reader: logs built here with pymavlink's own encoder, then damaged on purpose."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import pytest
from pymavlink.dialects.v10 import ardupilotmega as mavlink_v1
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from windscope.errors import CorruptFileError, FormatError, TruncatedFileError
from windscope.ingest import tlog
from windscope.schemas.streams import reader_schema

T0_US = 1_717_000_000_000_000  # 2024-05-29


def _vehicle() -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def _record(stamp_us: int, packet: bytes) -> bytes:
    return struct.pack(">Q", stamp_us) + packet


def _flight(path: Path, n: int = 20) -> tuple[Path, list[int]]:
    """A tlog of ``n`` 10 Hz cycles; returns the path and the byte offset of each record."""
    mav = _vehicle()
    out = bytearray()
    offsets: list[int] = []

    def add(stamp: int, message: mavlink.MAVLink_message) -> None:
        offsets.append(len(out))
        out.extend(_record(stamp, message.pack(mav)))

    add(T0_US, mavlink.MAVLink_param_value_message(b"ANGLE_MAX", 4500.0, mavlink.MAV_PARAM_TYPE_REAL32, 2, 0))
    for k in range(n):
        t = T0_US + k * 100_000
        mode = 0 if k < n // 2 else 5  # STABILIZE then LOITER
        armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if k >= 2 else 0
        add(
            t,
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR,
                mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | armed,
                mode,
                mavlink.MAV_STATE_ACTIVE,
                3,
            ),
        )
        add(t + 1000, mavlink.MAVLink_attitude_message(k * 100, 0.1, 0.2, math.radians(30.0), 0.0, 0.0, 0.0))
        add(t + 2000, mavlink.MAVLink_scaled_imu_message(k * 100, 10, 20, -1000, 1, 2, 3, 0, 0, 0, 2550))
        add(
            t + 3000,
            mavlink.MAVLink_gps_raw_int_message(
                k * 100_000, 3, 473_977_420, 85_455_940, 488_000, 80, 120, 500, 9000, 14, 0, 900, 1500, 300, 0
            ),
        )
        add(
            t + 4000,
            mavlink.MAVLink_servo_output_raw_message(k * 100_000, 0, 1100, 1200, 1300, 1400, 0, 0, 0, 0),
        )
    add(T0_US + n * 100_000, mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, b"Landed"))
    path.write_bytes(bytes(out))
    return path, offsets


def test_streams_units_and_frames(tmp_path: Path) -> None:
    path, _ = _flight(tmp_path / "flight.tlog")
    result = tlog.read(path, strict=True)
    assert result.report.records["ATTITUDE"] == 20 and result.report.clean
    for stream, table in result.streams.items():
        assert table.schema.equals(reader_schema(stream), check_metadata=True)
    attitude = result.streams["attitude"].to_pylist()[0]
    assert attitude["device_ns"] == (T0_US + 1000) * 1000 == attitude["utc_ns"]
    assert attitude["roll"] == pytest.approx(0.1) and attitude["pitch"] == pytest.approx(-0.2)
    assert attitude["yaw"] == pytest.approx(math.radians(60.0))
    imu = result.streams["imu"].to_pylist()[0]
    assert imu["acc_x"] == pytest.approx(0.0980665) and imu["acc_y"] == pytest.approx(-0.196133)
    assert imu["acc_z"] == pytest.approx(9.80665) and imu["gyr_z"] == pytest.approx(-0.003)
    assert imu["temperature"] == pytest.approx(25.5)
    gnss = result.streams["gnss"].to_pylist()[0]
    assert gnss["lat"] == pytest.approx(47.397742) and gnss["alt"] == pytest.approx(488.0)
    assert gnss["vel_e"] == pytest.approx(5.0) and gnss["vel_n"] == pytest.approx(0.0, abs=1e-9)
    assert gnss["vel_u"] is None and gnss["fix_type"] == 3 and gnss["num_sv"] == 14
    assert gnss["h_acc"] == pytest.approx(0.9) and gnss["s_acc"] == pytest.approx(0.3)
    rotors = result.streams["rotors"]
    assert rotors.column("pwm_4").to_pylist()[0] == 1400 and rotors.column("rpm_1").null_count == 20
    events = [(e["kind"], e["text"]) for e in result.streams["events"].to_pylist()]
    assert events == [
        ("mode", "STABILIZE"),
        ("arm", "DISARMED"),
        ("arm", "ARMED"),
        ("mode", "LOITER"),
        ("message", "Landed"),
    ]
    assert result.streams["params"].to_pylist()[0]["name"] == "ANGLE_MAX"
    clock = result.clock
    assert clock is not None and clock.method == "logger-stamp"
    assert clock.uncertainty_s == 0.5 and clock.confidence == 0.3


def test_mavlink_v1_packets_are_read(tmp_path: Path) -> None:
    mav = mavlink_v1.MAVLink(None, srcSystem=1, srcComponent=1)
    packet = mavlink_v1.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)
    assert packet[0] == 0xFE
    path = tmp_path / "v1.tlog"
    path.write_bytes(_record(T0_US, packet) * 3)
    assert tlog.read(path).streams["attitude"].num_rows == 3


def test_bad_crc_is_dropped_and_strict_raises(tmp_path: Path) -> None:
    path, offsets = _flight(tmp_path / "crc.tlog")
    data = bytearray(path.read_bytes())
    data[offsets[2] + 8 + 12] ^= 0x55  # inside the first ATTITUDE payload
    path.write_bytes(bytes(data))
    result = tlog.read(path)
    assert result.report.dropped == {"crc": 1}
    assert result.streams["attitude"].num_rows == 19 and not result.report.corrupt_ranges
    with pytest.raises(CorruptFileError, match=rf"crc\.tlog at byte {offsets[2] + 8}: MAVLink packet with a bad CRC"):
        tlog.read(path, strict=True)


def test_garbage_is_skipped_to_the_next_record(tmp_path: Path) -> None:
    path, offsets = _flight(tmp_path / "garbage.tlog")
    data = path.read_bytes()
    cut = offsets[30]
    path.write_bytes(data[:cut] + bytes(range(40, 77)) + data[cut:])
    result = tlog.read(path)
    assert result.report.corrupt_ranges == [(cut, cut + 37)]
    total = sum(table.num_rows for table in tlog.read(tmp_path / "garbage.tlog").streams.values())
    assert total == sum(t.num_rows for t in tlog.read(_flight(tmp_path / "clean.tlog")[0]).streams.values())
    with pytest.raises(CorruptFileError, match=rf"garbage\.tlog at byte {cut}: bytes that are not a time stamp"):
        tlog.read(path, strict=True)


def test_truncated_packet(tmp_path: Path) -> None:
    path, _ = _flight(tmp_path / "cut.tlog")
    path.write_bytes(path.read_bytes()[:-5])
    result = tlog.read(path)
    assert result.report.truncated and result.report.dropped == {"truncated packet": 1}
    assert result.streams["events"].to_pylist()[-1]["text"] == "LOITER"
    with pytest.raises(TruncatedFileError, match=r"cut\.tlog at byte \d+: the file ends inside a packet"):
        tlog.read(path, strict=True)


def test_unknown_message_ids_are_counted(tmp_path: Path) -> None:
    path, _ = _flight(tmp_path / "unknown.tlog", n=2)
    # A v2 packet with message id 0xABCDE, which no dialect defines; its CRC cannot be checked.
    unknown = bytes([0xFD, 2, 0, 0, 0, 1, 1, 0xDE, 0xBC, 0x0A, 7, 7, 0, 0])
    path.write_bytes(path.read_bytes() + _record(T0_US + 10**6, unknown))
    result = tlog.read(path)
    assert result.report.records["UNKNOWN_703710"] == 1 and not result.report.dropped


def test_raw_imu_is_not_mapped(tmp_path: Path) -> None:
    mav = _vehicle()
    packet = mavlink.MAVLink_raw_imu_message(0, 10, 20, -4096, 1, 2, 3, 0, 0, 0).pack(mav)
    path = tmp_path / "raw.tlog"
    path.write_bytes(_record(T0_US, packet))
    result = tlog.read(path)
    assert result.streams["imu"].num_rows == 0 and any("RAW_IMU" in w for w in result.report.warnings)


def test_system_time_difference_is_noted(tmp_path: Path) -> None:
    mav = _vehicle()
    packet = mavlink.MAVLink_system_time_message(T0_US - 250_000, 1000).pack(mav)
    path = tmp_path / "time.tlog"
    path.write_bytes(_record(T0_US, packet))
    assert any("+0.250 s" in w for w in tlog.read(path).report.warnings)


def test_not_a_tlog(tmp_path: Path) -> None:
    path = tmp_path / "text.tlog"
    path.write_bytes(b"hello, this is not telemetry\n" * 10)
    with pytest.raises(FormatError, match=r"text\.tlog at byte 0: no MAVLink packet with a ground-station time stamp"):
        tlog.read(path)
