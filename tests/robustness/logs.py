"""Small, valid logs of every raw format, built with our own writers, and the reader of each.

Each builder writes one log into a folder and returns its path; they are kept to a few hundred bytes to a
few KiB so that a property test can cut, flip and splice them hundreds of times in seconds.
"""

from __future__ import annotations

import math
import struct
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from windscope.ingest import dataflash, gill, mapped, rpmlog, tlog, ubx, ulog
from windscope.ingest.report import ReadResult
from windscope.sim.dataflash_writer import DataFlashWriter
from windscope.sim.gill_writer import write_windmaster, write_windsonic
from windscope.sim.rpm_writer import write_rpm_log
from windscope.sim.ubx_writer import write_nav_pvt

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "ingest"))
from test_ulog import ATT_FIELDS, GPS_FIELDS, ULogWriter

UTC0_NS = 1_717_000_000_000_000_000  # 2024-05-29


def dataflash_log(folder: Path, rows: int = 6) -> Path:
    """A Copter log with parameters, a message, modes, two IMUs, attitude, GPS, outputs and ESC rpm."""
    path = folder / "small.bin"
    t = np.arange(rows, dtype=np.uint64) * 20_000 + 100_000
    with DataFlashWriter(path) as log:
        log.add_messages("PARM", {"TimeUS": np.array([50]), "Name": ["MOT_PWM_MIN"], "Value": np.array([1000.0])})
        log.add_messages("MSG", {"TimeUS": np.array([60]), "Message": ["ArduCopter V4.3.7 (windscope-sim)"]})
        log.add_messages("MODE", {"TimeUS": np.array([70]), "Mode": np.array([5]), "ModeNum": np.array([5])})
        for instance in range(2):
            log.add_messages(
                "IMU",
                {"TimeUS": t + instance, "I": np.full(rows, instance), "AccZ": np.full(rows, -9.81), "T": t * 0 + 40},
            )
        log.add_messages("ATT", {"TimeUS": t + 3, "Roll": np.full(rows, 1.5), "Yaw": np.full(rows, 90.0)})
        log.add_messages(
            "GPS",
            {
                "TimeUS": t + 5,
                "Status": np.full(rows, 3),
                "GMS": 345_600_000 + np.arange(rows) * 20,
                "GWk": np.full(rows, 2316),
                "NSats": np.full(rows, 14),
                "Lat": np.full(rows, 47.3977420),
                "Lng": np.full(rows, 8.5455940),
                "Alt": np.full(rows, 488.0),
                "Spd": np.full(rows, 2.0),
            },
        )
        log.add_messages("RCOU", {"TimeUS": t + 7, **{f"C{i}": np.full(rows, 1500) for i in range(1, 5)}})
        log.add_messages("ESC", {"TimeUS": t + 9, "Instance": np.zeros(rows), "RPM": np.full(rows, 4000.0)})
    return path


def ubx_log(folder: Path, epochs: int = 8) -> Path:
    """NAV-PVT epochs at 5 Hz, the first two without a fix, with a GGA sentence after every third."""
    path = folder / "small.ubx"
    n = np.arange(epochs)
    write_nav_pvt(
        path,
        UTC0_NS + n * 200_000_000,
        lat_deg=47.397742 + n * 1e-6,
        lon_deg=np.full(epochs, 8.545594),
        height_m=np.full(epochs, 540.0),
        hmsl_m=np.full(epochs, 488.0),
        vel_n=np.full(epochs, 1.0),
        vel_e=np.full(epochs, 2.0),
        vel_d=np.full(epochs, -0.5),
        h_acc_m=np.full(epochs, 0.9),
        v_acc_m=np.full(epochs, 1.5),
        s_acc_mps=np.full(epochs, 0.3),
        fix_type=np.where(n < 2, 0, 3),
        carr_soln=np.zeros(epochs, dtype=int),
        num_sv=np.full(epochs, 14),
        nmea_every=3,
    )
    return path


def gill_log(folder: Path, lines: int = 12) -> Path:
    """A stamped WindSonic polar log with one bad checksum, one axis fault and one calm line."""
    path = folder / "small.gill"
    n = np.arange(lines)
    direction = np.where(n == 4, np.nan, 229.0)
    status = np.where(n == 7, 1, 0)
    write_windsonic(path, UTC0_NS + n * 250_000_000, np.full(lines, 2.74), direction, status, bad_checksum=n == 9)
    return path


def windmaster_log(folder: Path, lines: int = 10) -> Path:
    """A stamped WindMaster UVW log with one status-10 line."""
    path = folder / "small.wm"
    n = np.arange(lines)
    write_windmaster(
        path,
        UTC0_NS + n * 50_000_000,
        np.full(lines, 1.25),
        np.full(lines, -0.5),
        np.full(lines, 0.1),
        np.full(lines, 340.0),
        np.full(lines, 15.0),
        np.where(n == 3, 10, 0),
    )
    return path


def rpm_log(folder: Path, rows: int = 12) -> Path:
    """The Arduino rotor-speed logger's CSV, four rotors, 4 Hz."""
    path = folder / "small.rpm.csv"
    counts = (np.arange(rows * 4).reshape(rows, 4) * 7) % 1800
    write_rpm_log(path, 1_717_000_000, 250 * np.arange(1, rows + 1) + 3, counts)
    return path


def tlog_log(folder: Path, cycles: int = 4) -> Path:
    """A MAVLink 2 telemetry log: heartbeat, attitude, IMU, GPS and servo outputs per 10 Hz cycle."""
    path = folder / "small.tlog"
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = bytearray()
    t0_us = UTC0_NS // 1000

    def add(stamp_us: int, message: mavlink.MAVLink_message) -> None:
        out.extend(struct.pack(">Q", stamp_us) + message.pack(mav))

    add(t0_us, mavlink.MAVLink_param_value_message(b"ANGLE_MAX", 4500.0, mavlink.MAV_PARAM_TYPE_REAL32, 1, 0))
    for k in range(cycles):
        t = t0_us + k * 100_000
        add(t, mavlink.MAVLink_heartbeat_message(2, 3, 1, 5, 4, 3))
        add(t + 1000, mavlink.MAVLink_attitude_message(k * 100, 0.1, 0.2, math.radians(30.0), 0.0, 0.0, 0.0))
        add(t + 2000, mavlink.MAVLink_scaled_imu_message(k * 100, 10, 20, -1000, 1, 2, 3, 0, 0, 0, 2550))
        add(
            t + 3000,
            mavlink.MAVLink_gps_raw_int_message(
                k * 100_000, 3, 473_977_420, 85_455_940, 488_000, 80, 120, 500, 9000, 14, 0, 900, 1500, 300, 0
            ),
        )
        add(t + 4000, mavlink.MAVLink_servo_output_raw_message(k * 100_000, 0, 1100, 1200, 1300, 1400, 0, 0, 0, 0))
    path.write_bytes(bytes(out))
    return path


def ulog_log(folder: Path, rows: int = 6) -> Path:
    """A PX4 log with GPS and attitude topics, a parameter, sync markers and a text message."""
    path = folder / "small.ulg"
    writer = ULogWriter(start_us=10_000_000)
    writer.topic("vehicle_gps_position", GPS_FIELDS)
    writer.topic("vehicle_attitude", ATT_FIELDS)
    writer.parameter("MPC_XY_VEL_MAX", 12.0)
    for k in range(rows):
        t_us = 10_000_000 + k * 200_000
        utc_us = UTC0_NS // 1000 + t_us
        writer.row(
            "vehicle_gps_position",
            [t_us, utc_us, 473_977_420, 85_455_940, 488_000, 0.8, 1.2, 0.3, 1.0, 2.0, -0.5, 3, 14],
        )
        writer.row("vehicle_attitude", [t_us, 1.0, 0.0, 0.0, 0.0])
        if k % 2 == 1:
            writer.sync()
    writer.text(11_000_000, 6, "Takeoff detected")
    path.write_bytes(writer.bytes())
    return path


MAPPING = """file = "station.csv"
stream = "wind_ref"
[time]
column = "timestamp"
format = "iso8601"
[columns]
wind_e = { column = "u", unit = "m/s" }
wind_n = { column = "v", unit = "m/s" }
speed = { column = "ws", unit = "m/s" }
status = { value = 0 }
"""


def mapped_log(folder: Path, rows: int = 8) -> Path:
    """A foreign anemometer CSV (the damaged file) with its TOML mapping beside it."""
    lines = ["timestamp,u,v,ws"]
    lines += [f"2024-05-01T12:00:{k:02d}.000,1.0,{k * 0.5:.1f},2.0" for k in range(rows)]
    path = folder / "station.csv"
    path.write_text("\n".join(lines) + "\n")
    (folder / "station.toml").write_text(MAPPING)
    return path


def read_mapped(path: Path, *, strict: bool = False) -> ReadResult:
    return mapped.read(path.with_name("station.toml"), strict=strict)


@dataclass(frozen=True)
class Format:
    """A raw format under test: how to build a small log and how to read it."""

    name: str
    build: Callable[[Path], Path]
    read: Callable[..., ReadResult]
    text: bool = False
    definitions_end: Callable[[bytes], int] = lambda data: 0


def _ulog_definitions_end(data: bytes) -> int:
    """Where pyulog's definitions pass ends: after the header of the first subscription, which it reads there."""
    return data.find(b"A\x00\x00\x00vehicle_gps_position") + 1


FORMATS = {
    f.name: f
    for f in (
        Format("dataflash", dataflash_log, dataflash.read),
        Format("ubx", ubx_log, ubx.read),
        Format("gill", gill_log, gill.read, text=True),
        Format("windmaster", windmaster_log, gill.read, text=True),
        Format("rpm", rpm_log, rpmlog.read, text=True),
        Format("tlog", tlog_log, tlog.read),
        Format("ulog", ulog_log, ulog.read, definitions_end=_ulog_definitions_end),
        Format("mapped", mapped_log, read_mapped, text=True),
    )
}
