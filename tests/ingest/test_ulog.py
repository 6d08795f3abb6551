"""PX4 ULog reader: the real sample log, small logs written here byte by byte, damaged copies."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from windscope.errors import CorruptFileError, FormatError, TruncatedFileError
from windscope.ingest import ulog
from windscope.ingest.report import ReadResult
from windscope.schemas.streams import reader_schema

REAL = Path(__file__).resolve().parents[1] / "data" / "real" / "px4-sample.ulg"

_STRUCT_CODES = {"uint64_t": "Q", "int32_t": "i", "float": "f", "uint8_t": "B", "double": "d"}


class ULogWriter:
    """The smallest ULog writer the tests need: formats, subscriptions, data, parameters, text messages."""

    def __init__(self, start_us: int) -> None:
        self.definitions = bytearray(b"ULog\x01\x12\x35\x01" + struct.pack("<Q", start_us))
        self.data = bytearray()
        self.fields: dict[str, list[tuple[str, str]]] = {}
        self.ids: dict[str, int] = {}

    @staticmethod
    def _message(kind: str, payload: bytes) -> bytes:
        return struct.pack("<HB", len(payload), ord(kind)) + payload

    def topic(self, name: str, fields: list[tuple[str, str]], multi_id: int = 0) -> None:
        if name not in self.fields:
            spec = ";".join(f"{t} {f}" for t, f in fields) + ";"
            self.definitions += self._message("F", f"{name}:{spec}".encode())
            self.fields[name] = fields
        msg_id = len(self.ids)
        self.ids[f"{name}/{multi_id}"] = msg_id
        self.data += self._message("A", struct.pack("<BH", multi_id, msg_id) + name.encode())

    def parameter(self, name: str, value: float) -> None:
        key = f"float {name}".encode()
        self.definitions += self._message("P", bytes([len(key)]) + key + struct.pack("<f", value))

    def row(self, name: str, values: list[float], multi_id: int = 0) -> None:
        codes = "<" + "".join(_STRUCT_CODES[t] for t, _ in self.fields[name])
        payload = struct.pack("<H", self.ids[f"{name}/{multi_id}"]) + struct.pack(codes, *values)
        self.data += self._message("D", payload)

    def sync(self) -> None:
        # PX4 writes these markers so that readers can resynchronise after damage.
        self.data += self._message("S", ULog.SYNC_BYTES)

    def text(self, timestamp_us: int, level: int, message: str) -> None:
        self.data += self._message("L", struct.pack("<BQ", ord(str(level)), timestamp_us) + message.encode())

    def bytes(self) -> bytes:
        return bytes(self.definitions + self.data)


GPS_FIELDS = [
    ("uint64_t", "timestamp"),
    ("uint64_t", "time_utc_usec"),
    ("int32_t", "lat"),
    ("int32_t", "lon"),
    ("int32_t", "alt"),
    ("float", "eph"),
    ("float", "epv"),
    ("float", "s_variance_m_s"),
    ("float", "vel_n_m_s"),
    ("float", "vel_e_m_s"),
    ("float", "vel_d_m_s"),
    ("uint8_t", "fix_type"),
    ("uint8_t", "satellites_used"),
]
ATT_FIELDS = [("uint64_t", "timestamp"), *(("float", f"q[{i}]") for i in range(4))]

UTC0_US = 1_700_000_000_000_000
OFFSET_US = UTC0_US - 10_000_000  # UTC at boot (device time 0)
DRIFT_PPM = 40.0


def _gps_log(path: Path) -> Path:
    writer = ULogWriter(start_us=10_000_000)
    writer.topic("vehicle_gps_position", GPS_FIELDS)
    writer.topic("vehicle_attitude", ATT_FIELDS)
    writer.parameter("MPC_XY_VEL_MAX", 12.0)
    for k in range(50):
        t_us = 10_000_000 + k * 200_000
        utc_us = t_us + OFFSET_US + round(DRIFT_PPM * 1e-6 * (t_us - 10_000_000))
        fix = [1, 3, 6, 8][k % 4]
        writer.row(
            "vehicle_gps_position",
            [t_us, utc_us, 473_977_420, 85_455_940, 488_000, 0.8, 1.2, 0.3, 1.0, 2.0, -0.5, fix, 14],
        )
        heading = math.radians(30.0)
        writer.row("vehicle_attitude", [t_us, math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2)])
        if k % 5 == 4:
            writer.sync()
    writer.text(11_000_000, 6, "Takeoff detected")
    path.write_bytes(writer.bytes())
    return path


@pytest.fixture(scope="module")
def real() -> ReadResult:
    return ulog.read(REAL)


def test_real_log_streams_have_the_topic_row_counts(real: ReadResult) -> None:
    reference = ULog(str(REAL))
    rows = {d.name: len(d.data["timestamp"]) for d in reference.data_list if d.multi_id == 0}
    assert real.streams["imu"].num_rows == rows["sensor_combined"] == real.report.records["sensor_combined"]
    assert real.streams["attitude"].num_rows == rows["vehicle_attitude"]
    assert real.streams["rotors"].num_rows == rows["actuator_outputs"]
    assert real.streams["params"].num_rows == len(reference.initial_parameters) + len(reference.changed_parameters)
    # Unmapped topics are counted too: they are archived raw.
    assert real.report.records["ekf2_innovations"] == rows["ekf2_innovations"]
    for stream, table in real.streams.items():
        assert table.schema.equals(reader_schema(stream), check_metadata=True)
        device = table.column("device_ns").to_numpy()
        assert np.all(np.diff(device) >= 0)


def test_real_log_physics_and_frames(real: ReadResult) -> None:
    imu = real.streams["imu"]
    first_second = imu.column("device_ns").to_numpy() < imu.column("device_ns")[0].as_py() + 1_000_000_000
    acc_z = imu.column("acc_z").to_numpy()[first_second]
    assert 9.5 < float(np.mean(acc_z)) < 10.1  # FLU: specific force points up on the ground
    yaw = real.streams["attitude"].column("yaw").to_numpy()
    assert np.all((yaw > -math.pi) & (yaw <= math.pi))
    pwm = real.streams["rotors"].column("pwm_1").to_numpy()
    assert 800 < float(np.median(pwm)) < 2200
    assert real.streams["rotors"].column("rpm_1").null_count == real.streams["rotors"].num_rows


def test_real_log_has_no_gps_time_so_no_clock(real: ReadResult) -> None:
    assert real.clock is None
    assert any("clock override" in w for w in real.report.warnings)
    table = real.streams["imu"]
    assert table.column("utc_ns").equals(table.column("device_ns"))
    assert real.report.clean is False and not real.report.dropped and not real.report.truncated


def test_gps_time_gives_clock_with_offset_and_drift(tmp_path: Path) -> None:
    result = ulog.read(_gps_log(tmp_path / "gps.ulg"))
    clock = result.clock
    assert clock is not None and clock.method == "gps-utc-usec"
    assert clock.d0_ns == 10_000_000_000
    assert abs(clock.offset_ns - OFFSET_US * 1000) < 2_000
    assert clock.drift_ppm == pytest.approx(DRIFT_PPM, abs=0.5)
    gnss = result.streams["gnss"]
    utc = gnss.column("utc_ns").to_numpy()
    assert abs(int(utc[0]) - UTC0_US * 1000) < 2_000
    assert gnss.column("lat")[0].as_py() == pytest.approx(47.397742)
    assert gnss.column("alt")[0].as_py() == pytest.approx(488.0)
    assert gnss.column("vel_u")[0].as_py() == pytest.approx(0.5)
    assert gnss.column("vel_e")[0].as_py() == pytest.approx(2.0)
    assert gnss.column("fix_type").to_pylist()[:4] == [0, 3, 6, 4]
    assert gnss.column("num_sv")[0].as_py() == 14
    yaw = result.streams["attitude"].column("yaw").to_numpy()
    np.testing.assert_allclose(yaw, math.pi / 2 - math.radians(30.0), atol=1e-6)
    events = result.streams["events"].to_pylist()
    assert events[0]["kind"] == "message" and events[0]["text"] == "Takeoff detected" and events[0]["code"] == 6
    params = result.streams["params"].to_pylist()
    assert params == [
        {"utc_ns": params[0]["utc_ns"], "device_ns": 10_000_000_000, "name": "MPC_XY_VEL_MAX", "value": 12.0}
    ]


def test_truncated_copy_is_reported_or_raised(tmp_path: Path) -> None:
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(REAL.read_bytes()[:2_000_003])
    result = ulog.read(cut)
    assert result.report.truncated and result.report.dropped == {"truncated message": 1}
    assert 0 < result.streams["imu"].num_rows < 17070
    with pytest.raises(TruncatedFileError, match=r"cut\.ulg at byte \d+: the file ends inside a message"):
        ulog.read(cut, strict=True)


def test_damaged_definitions_are_reported_or_raised(tmp_path: Path) -> None:
    data = bytearray(REAL.read_bytes())
    data[3000:3050] = bytes(50)
    damaged = tmp_path / "damaged.ulg"
    damaged.write_bytes(bytes(data))
    result = ulog.read(damaged)
    assert result.report.corrupt_ranges and result.report.corrupt_ranges[0][0] >= 3000
    assert result.report.dropped["damaged message"] > 0
    with pytest.raises(CorruptFileError, match=r"damaged\.ulg at byte \d+: damaged ULog messages in bytes"):
        ulog.read(damaged, strict=True)


def test_flipped_byte_in_a_header_is_resynchronised(tmp_path: Path) -> None:
    data = bytearray(_gps_log(tmp_path / "gps.ulg").read_bytes())
    start = data.index(b"D", len(data) // 2) - 2  # a data message's header: size (2 bytes), then 'D'
    data[start + 2] = 0  # message type 0 marks a corrupt header for pyulog
    flipped = tmp_path / "flipped.ulg"
    flipped.write_bytes(bytes(data))
    result = ulog.read(flipped)
    assert result.report.corrupt_ranges
    assert 90 <= result.streams["gnss"].num_rows + result.streams["attitude"].num_rows < 100


def test_not_a_ulog_file(tmp_path: Path) -> None:
    other = tmp_path / "other.ulg"
    other.write_bytes(b"this is not a log at all\n" * 4)
    with pytest.raises(FormatError, match=r"other\.ulg at byte 0: not a readable ULog file"):
        ulog.read(other)
