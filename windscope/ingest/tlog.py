"""MAVLink telemetry log reader (``.tlog``), decoding packets with pymavlink.

A tlog is what a ground station records from the radio link: for each packet, an 8-byte big-endian
Unix time in microseconds (the ground station's clock at reception), then the MAVLink packet (v1
``0xFE`` or v2 ``0xFD``). Mapped messages:

- ``attitude``: ATTITUDE (NED/FRD Euler -> ENU/FLU: roll kept, pitch negated, yaw = pi/2 - yaw),
- ``imu``: SCALED_IMU/SCALED_IMU2/SCALED_IMU3 (mG, mrad/s, cdegC; instances 0-2) and HIGHRES_IMU
  (SI already), FRD -> FLU. RAW_IMU is counted but not mapped: its units are raw sensor counts whose
  scale depends on the sensor and its configured range, which the tlog does not carry.
- ``gnss``: GPS_RAW_INT and GPS2_RAW (instance 1): lat/lon 1e-7 deg, alt mm MSL, horizontal velocity from
  ground speed and course over ground (no vertical velocity in these messages), accuracies from the
  v2 extension fields h_acc/v_acc/vel_acc when reported.
- ``rotors``: SERVO_OUTPUT_RAW port 0, servo1..8 -> pwm_1..8.
- ``events``: autopilot HEARTBEAT custom_mode changes ("mode"), arming flag changes ("arm"), STATUSTEXT
  ("message", code = severity).
- ``params``: PARAM_VALUE.

``device_ns`` is the ground-station stamp in ns. The clock is the identity (method ``"logger-stamp"``)
with an uncertainty of 0.5 s and confidence 0.3: the ground station's clock is not disciplined and
packets arrive after radio latency. Packets failing their CRC are dropped as ``"crc"``; messages
unknown to the ardupilotmega dialect are counted in ``records`` as ``"UNKNOWN_<id>"``; bytes that do not
frame as stamp + packet are skipped up to the next record that does, and reported as a corrupt range.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from windscope.errors import CorruptFileError, FormatError, TruncatedFileError
from windscope.ingest.clock import ClockModel
from windscope.ingest.common import FIX_TYPE_TO_CANONICAL, MAX_UTC_US, MIN_UTC_US, RawSource, read_source
from windscope.ingest.report import IngestReport, ReadResult
from windscope.ingest.tables import EventRows, drop_out_of_range, stream_table
from windscope.physics import GRAVITY, enu_flu_euler_from_ned_frd
from windscope.schemas.streams import MAX_ROTORS, empty_table

__all__ = ["read"]

FORMAT = "tlog"

_V1, _V2 = 0xFE, 0xFD
_IMU_INSTANCE = {"SCALED_IMU": 0, "SCALED_IMU2": 1, "SCALED_IMU3": 2}
_GPS_INSTANCE = {"GPS_RAW_INT": 0, "GPS2_RAW": 1}
_UINT16_UNKNOWN = 65535


def _packet_length(data: bytes, start: int) -> int | None:
    """Length of the MAVLink packet at ``start`` from its header, or None when it is not a packet start."""
    magic = data[start]
    if magic == _V1:
        return 6 + data[start + 1] + 2
    if magic == _V2:
        signed = data[start + 2] & mavlink.MAVLINK_IFLAG_SIGNED if start + 2 < len(data) else 0
        return 10 + data[start + 1] + 2 + (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if signed else 0)
    return None


class _Scanner:
    """Walks records, decoding with pymavlink and resynchronising on damage."""

    def __init__(self, path: Path, data: bytes, report: IngestReport, strict: bool) -> None:
        self.path = path
        self.data = data
        self.report = report
        self.strict = strict
        self.parser = mavlink.MAVLink(None)
        self.messages: dict[str, list[tuple[int, Any]]] = defaultdict(list)
        raw = np.frombuffer(data, dtype=np.uint8)
        starts = np.flatnonzero((raw == _V1) | (raw == _V2)) - 8
        starts = starts[starts >= 0]
        stamps = np.empty(0, dtype=np.int64)
        if starts.size:
            stamps = raw[starts[:, None] + np.arange(8)].copy().view(">u8").ravel().astype(np.int64)
        # Candidate record starts for resynchronising: a plausible stamp right before a packet marker (stamps
        # outside the bounds are not times, so the bytes are not a record start).
        self.candidates = starts[(stamps >= MIN_UTC_US) & (stamps < MAX_UTC_US)]

    def _stamp(self, pos: int) -> int | None:
        if pos + 9 > len(self.data):
            return None
        stamp = int.from_bytes(self.data[pos : pos + 8], "big")
        return stamp if MIN_UTC_US <= stamp < MAX_UTC_US else None

    def _decode(self, pos: int) -> tuple[str, Any, int]:
        """("ok" | "unknown" | "crc" | "bad" | "truncated", message, end) for the record at ``pos``."""
        if self._stamp(pos) is None:
            return "bad", None, pos
        if pos + 10 > len(self.data) and self.data[pos + 8] in (_V1, _V2):
            # The file ends between the packet marker and its length byte.
            return "truncated", None, pos
        length = _packet_length(self.data, pos + 8)
        if length is None:
            return "bad", None, pos
        end = pos + 8 + length
        if end > len(self.data):
            return "truncated", None, pos
        try:
            message = self.parser.decode(bytearray(self.data[pos + 8 : end]))
        except mavlink.MAVError:
            return "crc", None, end
        # Messages outside the dialect cannot have their CRC checked (their CRC extra is unknown).
        return ("unknown" if isinstance(message, mavlink.MAVLink_unknown) else "ok"), message, end

    def _is_record(self, pos: int) -> bool:
        return pos == len(self.data) or self._decode(pos)[0] in {"ok", "unknown", "truncated"}

    def _resync(self, pos: int) -> int:
        index = int(np.searchsorted(self.candidates, pos, side="right"))
        for candidate in self.candidates[index:]:
            if self._decode(int(candidate))[0] == "ok":
                return int(candidate)
        return len(self.data)

    def run(self) -> None:
        pos, n = 0, len(self.data)
        while pos < n:
            status, message, end = self._decode(pos)
            if status == "unknown":
                self.report.count(message.get_type())
                pos = end
                continue
            if status == "ok":
                name = message.get_type()
                self.report.count(name)
                self.messages[name].append((int.from_bytes(self.data[pos : pos + 8], "big") * 1000, message))
                pos = end
                continue
            if status == "truncated":
                if self.strict:
                    raise TruncatedFileError(
                        self.path, "the file ends inside a packet", offset=pos, hint="the log was cut off"
                    )
                self.report.truncated = True
                self.report.drop("truncated packet")
                return
            if status == "crc" and self._is_record(end):
                if self.strict:
                    raise CorruptFileError(
                        self.path,
                        "MAVLink packet with a bad CRC",
                        offset=pos + 8,
                        hint="read without strict to skip it",
                    )
                self.report.drop("crc")
                pos = end
                continue
            if self.strict:
                raise CorruptFileError(
                    self.path,
                    "bytes that are not a time stamp followed by a MAVLink packet",
                    offset=pos,
                    hint="read without strict to skip to the next intact record",
                )
            resume = self._resync(pos)
            self.report.add_corrupt_range(pos, resume)
            self.report.drop("unframed bytes")
            pos = resume


def _arrays(rows: list[tuple[int, Any]], fields: list[str]) -> tuple[npt.NDArray[np.int64], dict[str, Any]]:
    device = np.array([stamp for stamp, _ in rows], dtype=np.int64)
    values = {f: np.array([getattr(m, f, np.nan) for _, m in rows], dtype=np.float64) for f in fields}
    return device, values


def _attitude(messages: dict[str, list[tuple[int, Any]]], clock: ClockModel) -> pa.Table:
    rows = messages.get("ATTITUDE", [])
    if not rows:
        return empty_table("attitude")
    device, v = _arrays(rows, ["roll", "pitch", "yaw"])
    roll, pitch, yaw = enu_flu_euler_from_ned_frd(v["roll"], v["pitch"], v["yaw"])
    return stream_table("attitude", device, clock, {"roll": roll, "pitch": pitch, "yaw": yaw})


def _imu(messages: dict[str, list[tuple[int, Any]]], clock: ClockModel) -> pa.Table:
    devices, parts = [], []
    axes = ["xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "temperature"]
    for name, instance in _IMU_INSTANCE.items():
        rows = messages.get(name, [])
        if not rows:
            continue
        device, v = _arrays(rows, axes)
        acc = [v[a] * (GRAVITY / 1000.0) for a in axes[:3]]
        gyr = [v[a] / 1000.0 for a in axes[3:6]]
        # SCALED_IMU reports 0 cdegC when the sensor has no thermometer (a real 0 degC is sent as 1).
        temperature = np.where(v["temperature"] == 0, np.nan, v["temperature"] / 100.0)
        parts.append((instance, acc, gyr, temperature))
        devices.append(device)
    rows = messages.get("HIGHRES_IMU", [])
    if rows:
        device, v = _arrays(rows, ["xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "temperature", "id"])
        instance = int(np.nan_to_num(v["id"][0])) if len(v["id"]) else 0
        acc = [v["xacc"], v["yacc"], v["zacc"]]
        gyr = [v["xgyro"], v["ygyro"], v["zgyro"]]
        parts.append((instance, acc, gyr, v["temperature"]))
        devices.append(device)
    if not parts:
        return empty_table("imu")
    columns = {
        "instance": np.concatenate([np.full(len(p[3]), p[0]) for p in parts]),
        "acc_x": np.concatenate([p[1][0] for p in parts]),
        "acc_y": -np.concatenate([p[1][1] for p in parts]),
        "acc_z": -np.concatenate([p[1][2] for p in parts]),
        "gyr_x": np.concatenate([p[2][0] for p in parts]),
        "gyr_y": -np.concatenate([p[2][1] for p in parts]),
        "gyr_z": -np.concatenate([p[2][2] for p in parts]),
        "temperature": np.concatenate([p[3] for p in parts]),
    }
    return stream_table("imu", np.concatenate(devices), clock, columns)


def _gnss(messages: dict[str, list[tuple[int, Any]]], clock: ClockModel) -> pa.Table:
    devices, parts = [], []
    fields = ["lat", "lon", "alt", "vel", "cog", "fix_type", "satellites_visible", "h_acc", "v_acc", "vel_acc"]
    for name, instance in _GPS_INSTANCE.items():
        rows = messages.get(name, [])
        if not rows:
            continue
        device, v = _arrays(rows, fields)
        known = (v["vel"] != _UINT16_UNKNOWN) & (v["cog"] != _UINT16_UNKNOWN)
        speed = np.where(known, v["vel"] / 100.0, np.nan)
        course = np.radians(v["cog"] / 100.0)
        fix = np.clip(np.nan_to_num(v["fix_type"]).astype(np.int64), 0, len(FIX_TYPE_TO_CANONICAL) - 1)

        def accuracy(values: npt.NDArray[np.float64], scale: float) -> npt.NDArray[np.float64]:
            # Zero means "not reported" in these extension fields.
            result: npt.NDArray[np.float64] = np.where(values > 0, values * scale, np.nan)
            return result

        parts.append(
            {
                "instance": np.full(len(device), instance),
                "lat": v["lat"] * 1e-7,
                "lon": v["lon"] * 1e-7,
                "alt": v["alt"] / 1000.0,
                "vel_e": speed * np.sin(course),
                "vel_n": speed * np.cos(course),
                "vel_u": np.full(len(device), np.nan),
                "h_acc": accuracy(v["h_acc"], 1e-3),
                "v_acc": accuracy(v["v_acc"], 1e-3),
                "s_acc": accuracy(v["vel_acc"], 1e-3),
                "fix_type": FIX_TYPE_TO_CANONICAL[fix],
                "num_sv": np.where(v["satellites_visible"] == 255, np.nan, v["satellites_visible"]),
            }
        )
        devices.append(device)
    if not parts:
        return empty_table("gnss")
    columns = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    return stream_table("gnss", np.concatenate(devices), clock, columns)


def _rotors(messages: dict[str, list[tuple[int, Any]]], clock: ClockModel, report: IngestReport) -> pa.Table:
    rows = messages.get("SERVO_OUTPUT_RAW", [])
    main = [(stamp, m) for stamp, m in rows if getattr(m, "port", 0) == 0]
    if len(main) < len(rows):
        report.drop("SERVO_OUTPUT_RAW port > 0 (servos 9-16)", len(rows) - len(main))
    if not main:
        return empty_table("rotors")
    device, v = _arrays(main, [f"servo{i}_raw" for i in range(1, MAX_ROTORS + 1)])
    return stream_table("rotors", device, clock, {f"pwm_{i}": v[f"servo{i}_raw"] for i in range(1, MAX_ROTORS + 1)})


def _events(messages: dict[str, list[tuple[int, Any]]], clock: ClockModel) -> pa.Table:
    events = EventRows()
    last: dict[int, tuple[int, bool]] = {}
    for stamp, m in messages.get("HEARTBEAT", []):
        # Ground stations and companions send heartbeats too; only autopilots have flight modes.
        if m.type == mavlink.MAV_TYPE_GCS or m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            continue
        system = m.get_srcSystem()
        armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        previous = last.get(system)
        if previous is None or previous[0] != m.custom_mode:
            events.add(stamp, "mode", str(mavutil.mode_string_v10(m)), int(m.custom_mode))
        if previous is None or previous[1] != armed:
            events.add(stamp, "arm", "ARMED" if armed else "DISARMED", int(armed))
        last[system] = (int(m.custom_mode), armed)
    for stamp, m in messages.get("STATUSTEXT", []):
        events.add(stamp, "message", str(m.text), int(m.severity))
    return events.table(clock)


def _params(messages: dict[str, list[tuple[int, Any]]], clock: ClockModel) -> pa.Table:
    rows = messages.get("PARAM_VALUE", [])
    device = np.array([stamp for stamp, _ in rows], dtype=np.int64)
    names = [str(m.param_id) for _, m in rows]
    values = np.array([float(m.param_value) for _, m in rows], dtype=np.float64)
    return stream_table("params", device, clock, {"name": names, "value": values})


def _note_vehicle_time(messages: dict[str, list[tuple[int, Any]]], report: IngestReport) -> None:
    rows = [(stamp, m.time_unix_usec) for stamp, m in messages.get("SYSTEM_TIME", []) if m.time_unix_usec > 0]
    if rows:
        difference_s = np.median([stamp / 1e9 - unix_us / 1e6 for stamp, unix_us in rows])
        report.warnings.append(
            f"SYSTEM_TIME: the ground station's stamps are {difference_s:+.3f} s from the vehicle's UTC "
            f"(median of {len(rows)}; includes radio latency)"
        )


def read(path: str | Path | RawSource, *, strict: bool = False) -> ReadResult:
    """Read a MAVLink telemetry log into canonical streams.

    Args:
        path: the ``.tlog`` file, or a :class:`~windscope.ingest.common.RawSource` holding its bytes.
        strict: raise on the first bad CRC, unframed byte or cut-off packet.

    Returns:
        Streams ``attitude``, ``imu``, ``gnss``, ``rotors``, ``events``, ``params``; the report; the
        ground station's clock as an identity model (method ``"logger-stamp"``).

    Raises:
        FormatError: the file holds no MAVLink record at all.
        CorruptFileError: strict mode, a bad CRC or bytes that are not a record.
        TruncatedFileError: strict mode, the file ends inside a packet.
    """
    path, data = read_source(path)
    report = IngestReport(path=str(path), format=FORMAT, size_bytes=len(data))
    scanner = _Scanner(path, data, report, strict)
    scanner.run()
    messages = scanner.messages
    if not messages:
        raise FormatError(
            path,
            "no MAVLink packet with a ground-station time stamp found",
            offset=0,
            hint="a .tlog holds 8-byte big-endian microsecond stamps each followed by a MAVLink packet",
        )
    if "RAW_IMU" in messages:
        report.warnings.append("RAW_IMU is in raw sensor counts with no scale in the log: not mapped to imu")
    _note_vehicle_time(messages, report)
    first = min(rows[0][0] for rows in messages.values())
    clock = ClockModel(
        offset_ns=0,
        drift_ppm=0.0,
        d0_ns=first,
        uncertainty_s=0.5,
        method="logger-stamp",
        confidence=0.3,
        note="ground-station reception time: not a disciplined clock, and packets arrive after radio latency",
    )
    streams = {
        "attitude": _attitude(messages, clock),
        "imu": _imu(messages, clock),
        "gnss": _gnss(messages, clock),
        "rotors": _rotors(messages, clock, report),
        "events": _events(messages, clock),
        "params": _params(messages, clock),
    }
    return ReadResult(streams=drop_out_of_range(streams, report), report=report, clock=clock)
