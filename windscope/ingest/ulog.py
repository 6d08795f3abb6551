"""PX4 ULog reader (``.ulg``), on top of pyulog.

pyulog parses the file into one numpy array per topic field; this module maps the topics we use onto
the canonical streams and converts PX4's NED/FRD frames to ENU/FLU:

- ``imu`` from ``sensor_combined`` (one row per sample; FRD -> FLU: y and z change sign),
- ``attitude`` from ``vehicle_attitude.q`` (the FRD-to-NED quaternion, converted to the ENU/FLU Euler
  angles of :mod:`windscope.schemas.streams`),
- ``gnss`` from ``vehicle_gps_position`` (or ``sensor_gps`` in newer PX4), every instance,
- ``rotors`` from ``actuator_outputs`` instance 0 (``output[0..7]`` -> ``pwm_1..pwm_8``),
- ``events`` from logged text messages (``kind="message"``, ``code`` = syslog level 0-7) and from
  ``vehicle_status`` ``nav_state`` and ``arming_state`` changes (``"mode"`` and ``"arm"``),
- ``params`` from the initial parameters (stamped with the file's start time) and every later change.

``device_ns`` is the topic ``timestamp`` (microseconds since boot) times 1000. The clock comes from the
GPS topic's ``time_utc_usec`` against its ``timestamp`` (least squares; method ``"gps-utc-usec"``).

pyulog never raises on damage inside the data section: it flags ``file_corruption``, skips what it
cannot parse and resynchronises, and stops quietly at a cut-off message. To say *where*, the file is
read through a small tracking reader: every time pyulog marks the file corrupt, the byte range of the
message being parsed is recorded, and a short final read means the file was truncated.
"""

from __future__ import annotations

import contextlib
import errno
import io
import struct
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
from pyulog import ULog
from pyulog.exceptions import ULogException

from windscope.errors import CorruptFileError, FormatError, TruncatedFileError
from windscope.ingest.clock import ClockModel
from windscope.ingest.common import FIX_TYPE_TO_CANONICAL, MAX_DEVICE_US, RawSource, unreadable
from windscope.ingest.report import IngestReport, ReadResult
from windscope.ingest.tables import EventRows, drop_out_of_range, stream_table
from windscope.physics import enu_flu_euler_from_ned_frd_quaternion
from windscope.schemas.streams import MAX_ROTORS, empty_table

__all__ = ["read"]

FORMAT = "ulog"

# PX4 ``vehicle_status.nav_state`` names (stable since PX4 1.6; later additions get their number only).
_NAV_STATES = {
    0: "MANUAL",
    1: "ALTCTL",
    2: "POSCTL",
    3: "AUTO_MISSION",
    4: "AUTO_LOITER",
    5: "AUTO_RTL",
    8: "AUTO_LANDENGFAIL",
    9: "AUTO_LANDGPSFAIL",
    10: "ACRO",
    12: "DESCEND",
    13: "TERMINATION",
    14: "OFFBOARD",
    15: "STAB",
    17: "AUTO_TAKEOFF",
    18: "AUTO_LAND",
    19: "AUTO_FOLLOW_TARGET",
    20: "AUTO_PRECLAND",
    21: "ORBIT",
}
_ARMING_STATES = {0: "INIT", 1: "STANDBY", 2: "ARMED", 3: "STANDBY_ERROR", 4: "SHUTDOWN", 5: "IN_AIR_RESTORE"}

_GPS_TOPICS = ("vehicle_gps_position", "sensor_gps")
_SIMPLE_GPS_FIELDS = {"eph": "h_acc", "epv": "v_acc", "s_variance_m_s": "s_acc"}


class _TrackingReader(io.BufferedReader):
    """A file reader that remembers the position of the last message header and whether the last read was short."""

    def __init__(self, raw: io.RawIOBase) -> None:
        super().__init__(raw, buffer_size=1 << 16)
        self.header_start = 0
        self.last_read_short: tuple[int, int] | None = None

    def read(self, size: int | None = -1, /) -> bytes:
        start = self.tell()
        data = super().read(size)
        if size == 3:
            # pyulog reads every message header as exactly three bytes.
            self.header_start = start
        wanted = -1 if size is None else size
        self.last_read_short = (start, len(data)) if 0 <= len(data) < wanted else None
        return data


class _TrackedULog(ULog):  # type: ignore[misc]
    """pyulog's parser, recording the byte range of the message being parsed whenever it flags corruption."""

    def __init__(self, handle: _TrackingReader) -> None:
        self._tracker = handle
        self.damage: list[tuple[int, int]] = []
        self.damage_count = 0
        self.topics: list[_Topic] = []
        super().__init__(handle)

    @property
    def _file_corrupt(self) -> bool:
        return bool(self.__dict__.get("_corrupt_flag", False))

    @_file_corrupt.setter
    def _file_corrupt(self, value: bool) -> None:
        if value and "_file_handle" in self.__dict__:
            self.damage_count += 1
            start, end = self._tracker.header_start, self._tracker.tell()
            if self.damage and self.damage[-1][0] <= start <= self.damage[-1][1]:
                # Damage flagged message after message merges at once: a hostile file can flag millions of them.
                self.damage[-1] = (self.damage[-1][0], max(self.damage[-1][1], end))
            else:
                self.damage.append((start, end))
        self.__dict__["_corrupt_flag"] = value


def _merge_ranges(ranges: list[tuple[int, int]]) -> list[tuple[int, int]]:
    merged: list[tuple[int, int]] = []
    for start, end in sorted(ranges):
        if merged and start <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], end))
        else:
            merged.append((start, max(start + 1, end)))
    return merged


def _open(source: Path | RawSource) -> io.RawIOBase:
    # A RawSource's bytes were read (and hashed) by the ingest already: pyulog seeks in them instead of the file.
    if isinstance(source, RawSource):
        return _BytesRaw(source.data)
    return open(source, "rb", buffering=0)


class _BytesRaw(io.RawIOBase):
    """Bytes in memory as the unbuffered, seekable raw stream :class:`_TrackingReader` buffers.

    Not :class:`io.BytesIO`: it clamps a seek before the start to 0, where a file raises ``EINVAL``, which
    :func:`_parse` reports as damage.
    """

    def __init__(self, data: bytes) -> None:
        self._data = memoryview(data)
        self._position = 0

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        chunk = self._data[self._position : self._position + len(buffer)]
        buffer[: len(chunk)] = chunk
        self._position += len(chunk)
        return len(chunk)

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._position, io.SEEK_END: len(self._data)}[whence]
        if base + offset < 0:
            raise OSError(errno.EINVAL, "Invalid argument")
        self._position = base + offset
        return self._position

    def tell(self) -> int:
        return self._position


def _parse(source: Path | RawSource, report: IngestReport) -> _TrackedULog:
    path = source.path if isinstance(source, RawSource) else source
    pyulog_output = io.StringIO()
    try:
        with (
            _open(source) as raw,
            _TrackingReader(raw) as handle,
            contextlib.redirect_stdout(pyulog_output),
        ):
            ulog = _TrackedULog(handle)
            last_short_read = handle.last_read_short
    except ULogException as err:
        raise FormatError(
            path, f"not a readable ULog file: {err}", offset=0, hint="check that this is a PX4 .ulg log"
        ) from err
    except OSError as err:
        if err.errno != errno.EINVAL:
            raise unreadable(path, err) from err
        # pyulog seeks back over a message it rejected; a damaged length can put that before the file's start.
        raise CorruptFileError(
            path,
            f"pyulog could not parse the file ({err.strerror}: a message length points outside the file)",
            hint="the message definitions are damaged; re-download or re-export the log from the vehicle",
        ) from err
    except (ValueError, IndexError, KeyError, OverflowError, TypeError, struct.error, MemoryError) as err:
        raise CorruptFileError(
            path,
            f"pyulog could not parse the file ({type(err).__name__}: {err})",
            hint="the message definitions are damaged; re-download or re-export the log from the vehicle",
        ) from err
    report.warnings.extend(
        f"pyulog: {line}" for line in dict.fromkeys(pyulog_output.getvalue().splitlines()) if line.strip()
    )
    # A clean file ends with an empty header read at its very end; any other short read ends inside a message.
    if last_short_read is not None and not (
        last_short_read == (report.size_bytes, 0) and ulog._tracker.header_start == report.size_bytes
    ):
        report.truncated = True
        report.drop("truncated message")
        report.warnings.append(f"file ends inside a message starting at byte {ulog._tracker.header_start}")
    return ulog


def _device_ns(data: dict[str, npt.NDArray[Any]]) -> npt.NDArray[np.int64]:
    stamps: npt.NDArray[np.int64] = data["timestamp"].astype(np.int64) * 1000
    return stamps


# The fields each mapped topic must have; a damaged format definition can rename or drop them.
_NEEDED_FIELDS: dict[str, tuple[str, ...]] = {
    "sensor_combined": (*(f"accelerometer_m_s2[{i}]" for i in range(3)), *(f"gyro_rad[{i}]" for i in range(3))),
    "vehicle_attitude": tuple(f"q[{i}]" for i in range(4)),
    "vehicle_gps_position": ("fix_type",),
    "sensor_gps": ("fix_type",),
}
_GPS_POSITION_FIELDS = (("latitude_deg", "longitude_deg", "altitude_msl_m"), ("lat", "lon", "alt"))


def _usable_topics(data_list: list[Any], report: IngestReport) -> list[Any]:
    """The topics the stream builders can read; the rows of the others are counted as dropped, with a warning."""
    usable = []
    for topic in data_list:
        fields = topic.data
        needed = ("timestamp", *_NEEDED_FIELDS.get(topic.name, ()))
        missing = [name for name in needed if name not in fields]
        if topic.name in _GPS_TOPICS and not any(all(f in fields for f in group) for group in _GPS_POSITION_FIELDS):
            missing.append("lat/lon/alt")
        if missing:
            rows = max((len(column) for column in fields.values()), default=0)
            report.warnings.append(f"topic {topic.name} lacks fields {missing} (damaged format definition?); skipped")
            report.drop(f"{topic.name} without usable fields", rows)
            continue
        usable.append(topic)
    return usable


class _Topic:
    """One topic instance with the rows whose timestamp cannot be a nanosecond stamp removed."""

    def __init__(self, name: str, multi_id: int, data: dict[str, npt.NDArray[Any]], report: IngestReport) -> None:
        valid = data["timestamp"] <= MAX_DEVICE_US
        bad = int(np.count_nonzero(~valid))
        if bad:
            report.drop(f"timestamp out of range in {name}", bad)
            data = {key: column[valid] for key, column in data.items()}
        self.name = name
        self.multi_id = multi_id
        self.data = data


def _topics(ulog: _TrackedULog, name: str) -> list[_Topic]:
    return [t for t in ulog.topics if t.name == name]


def _gps_topics(ulog: _TrackedULog) -> list[_Topic]:
    for name in _GPS_TOPICS:
        found = _topics(ulog, name)
        if found:
            return found
    return []


def _gnss_columns(data: dict[str, npt.NDArray[Any]], instance: int) -> dict[str, Any]:
    n = len(data["timestamp"])
    if "latitude_deg" in data:  # sensor_gps since PX4 1.14: degrees and metres as doubles
        lat = data["latitude_deg"].astype(np.float64)
        lon = data["longitude_deg"].astype(np.float64)
        alt = data["altitude_msl_m"].astype(np.float64)
    else:  # older vehicle_gps_position: 1e-7 degrees and millimetres as integers
        lat = data["lat"].astype(np.float64) * 1e-7
        lon = data["lon"].astype(np.float64) * 1e-7
        alt = data["alt"].astype(np.float64) * 1e-3
    fix = data["fix_type"].astype(np.int64)
    fix_type = FIX_TYPE_TO_CANONICAL[np.clip(fix, 0, len(FIX_TYPE_TO_CANONICAL) - 1)]
    columns: dict[str, Any] = {
        "instance": np.full(n, instance, dtype=np.uint8),
        "lat": lat,
        "lon": lon,
        "alt": alt,
        "vel_e": data["vel_e_m_s"].astype(np.float64) if "vel_e_m_s" in data else None,
        "vel_n": data["vel_n_m_s"].astype(np.float64) if "vel_n_m_s" in data else None,
        "vel_u": -data["vel_d_m_s"].astype(np.float64) if "vel_d_m_s" in data else None,
        "fix_type": fix_type,
        "num_sv": data["satellites_used"].astype(np.uint8) if "satellites_used" in data else None,
    }
    for source, target in _SIMPLE_GPS_FIELDS.items():
        columns[target] = data[source].astype(np.float64) if source in data else None
    return columns


def _concat(parts: list[dict[str, Any]], n_rows: list[int]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in parts[0]:
        if all(p[key] is None for p in parts):
            out[key] = None
        else:
            out[key] = np.concatenate(
                [p[key] if p[key] is not None else np.full(n, np.nan) for p, n in zip(parts, n_rows, strict=True)]
            )
    return out


def _fit_gps_clock(ulog: _TrackedULog, report: IngestReport) -> ClockModel | None:
    device: list[npt.NDArray[np.int64]] = []
    utc: list[npt.NDArray[np.int64]] = []
    for topic in _gps_topics(ulog):
        if "time_utc_usec" not in topic.data:
            continue
        stamp_us = topic.data["time_utc_usec"].astype(np.int64)
        # Before the receiver knows the time it reports 0; anything before 2000-01-01 is not a real date.
        valid = stamp_us > 946_684_800_000_000
        device.append(_device_ns(topic.data)[valid])
        utc.append(stamp_us[valid] * 1000)
    d = np.concatenate(device) if device else np.empty(0, np.int64)
    if d.size == 0:
        report.warnings.append(
            "no GPS time (time_utc_usec) in this log: utc_ns equals the boot-time device_ns; "
            "set a clock override for this device in campaign.toml"
        )
        return None
    u = np.concatenate(utc)
    d0 = _start_ns(ulog, report)
    difference = u - d
    reference = int(np.median(difference))
    y = (difference - reference).astype(np.float64)
    elapsed = (d - d0).astype(np.float64)
    if d.size >= 3 and np.ptp(elapsed) > 1e9:
        slope, intercept = np.polyfit(elapsed, y, 1)
        drift_ppm = float(slope) * 1e6
    else:
        drift_ppm, intercept = 0.0, float(np.mean(y))
    residuals = y - (intercept + drift_ppm * 1e-6 * elapsed)
    dof = max(d.size - 2, 1)
    uncertainty_s = max(float(np.sqrt(np.sum(residuals**2) / dof)) / 1e9, 1e-3)
    return ClockModel(
        offset_ns=reference + round(float(intercept)),
        drift_ppm=drift_ppm,
        d0_ns=d0,
        uncertainty_s=uncertainty_s,
        method="gps-utc-usec",
        confidence=1.0,
        note=f"fit to {d.size} GPS epochs; GPS messages are logged after the fix epoch, which biases the offset",
    )


def _events(ulog: _TrackedULog, clock: ClockModel | None, report: IngestReport) -> pa.Table:
    events = EventRows()
    tagged = [m for messages in ulog.logged_messages_tagged.values() for m in messages]
    for message in [*ulog.logged_messages, *tagged]:
        if message.timestamp > MAX_DEVICE_US:
            report.drop("timestamp out of range in logged message")
            continue
        level = int(message.log_level)
        # ULog levels are the ASCII digits '0' (emergency) to '7' (debug), as in syslog.
        code = level - 48 if 48 <= level <= 55 else level
        events.add(int(message.timestamp) * 1000, "message", str(message.message), code)
    for status in _topics(ulog, "vehicle_status")[:1]:
        device_ns = _device_ns(status.data)
        for field, kind, names in (("nav_state", "mode", _NAV_STATES), ("arming_state", "arm", _ARMING_STATES)):
            if field not in status.data:
                continue
            values = status.data[field].astype(np.int64)
            changed = np.flatnonzero(np.concatenate([[True], values[1:] != values[:-1]]))
            for i in changed:
                value = int(values[i])
                events.add(int(device_ns[i]), kind, names.get(value, f"{field} {value}"), value)
    return events.table(clock)


def _start_ns(ulog: _TrackedULog, report: IngestReport) -> int:
    """The header's start time in ns; 0, with a warning, when the header's stamp is damaged beyond int64 ns."""
    start_us = int(ulog.start_timestamp)
    if 0 <= start_us <= MAX_DEVICE_US:
        return start_us * 1000
    warning = f"the header's start time {start_us} us is out of range (damaged header); parameters are stamped 0"
    if warning not in report.warnings:
        report.warnings.append(warning)
    return 0


def _params(ulog: _TrackedULog, clock: ClockModel | None, report: IngestReport) -> pa.Table:
    start_ns = _start_ns(ulog, report)
    names: list[str] = []
    values: list[float] = []
    for name, value in ulog.initial_parameters.items():
        if not isinstance(value, int | float):
            # A damaged type byte makes pyulog hand back raw bytes instead of a number.
            report.drop("parameter value not a number")
            continue
        names.append(str(name))
        values.append(float(value))
    stamps = [start_ns] * len(names)
    for timestamp, name, value in ulog.changed_parameters:
        if timestamp > MAX_DEVICE_US:
            report.drop("timestamp out of range in parameter change")
            continue
        if not isinstance(value, int | float):
            report.drop("parameter value not a number")
            continue
        stamps.append(int(timestamp) * 1000)
        names.append(str(name))
        values.append(float(value))
    return stream_table(
        "params", np.array(stamps, dtype=np.int64), clock, {"name": names, "value": np.array(values, np.float64)}
    )


def _imu(ulog: _TrackedULog, clock: ClockModel | None) -> pa.Table:
    parts, device, counts = [], [], []
    for topic in _topics(ulog, "sensor_combined"):
        data = topic.data
        n = len(data["timestamp"])
        acc = [data[f"accelerometer_m_s2[{i}]"].astype(np.float64) for i in range(3)]
        gyr = [data[f"gyro_rad[{i}]"].astype(np.float64) for i in range(3)]
        parts.append(
            {
                "instance": np.full(n, topic.multi_id, dtype=np.uint8),
                "acc_x": acc[0],
                "acc_y": -acc[1],
                "acc_z": -acc[2],
                "gyr_x": gyr[0],
                "gyr_y": -gyr[1],
                "gyr_z": -gyr[2],
            }
        )
        device.append(_device_ns(data))
        counts.append(n)
    if not parts:
        return empty_table("imu")
    return stream_table("imu", np.concatenate(device), clock, _concat(parts, counts))


def _attitude(ulog: _TrackedULog, clock: ClockModel | None) -> pa.Table:
    topics = _topics(ulog, "vehicle_attitude")[:1]
    if not topics:
        return empty_table("attitude")
    data = topics[0].data
    q = np.column_stack([data[f"q[{i}]"].astype(np.float64) for i in range(4)])
    roll, pitch, yaw = enu_flu_euler_from_ned_frd_quaternion(q)
    return stream_table("attitude", _device_ns(data), clock, {"roll": roll, "pitch": pitch, "yaw": yaw})


def _gnss(ulog: _TrackedULog, clock: ClockModel | None) -> pa.Table:
    topics = _gps_topics(ulog)
    if not topics:
        return empty_table("gnss")
    parts = [_gnss_columns(t.data, t.multi_id) for t in topics]
    counts = [len(t.data["timestamp"]) for t in topics]
    device = np.concatenate([_device_ns(t.data) for t in topics])
    return stream_table("gnss", device, clock, _concat(parts, counts))


def _rotors(ulog: _TrackedULog, clock: ClockModel | None) -> pa.Table:
    topics = [t for t in _topics(ulog, "actuator_outputs") if t.multi_id == 0]
    if not topics:
        return empty_table("rotors")
    data = topics[0].data
    columns = {
        f"pwm_{i + 1}": data[f"output[{i}]"].astype(np.float64) for i in range(MAX_ROTORS) if f"output[{i}]" in data
    }
    return stream_table("rotors", _device_ns(data), clock, columns)


def read(path: str | Path | RawSource, *, strict: bool = False) -> ReadResult:
    """Read a PX4 ULog file into canonical streams.

    Args:
        path: the ``.ulg`` file, or a :class:`~windscope.ingest.common.RawSource` of its bytes already read.
        strict: raise on the first damage instead of keeping every intact message and reporting.

    Returns:
        Streams ``imu``, ``attitude``, ``gnss``, ``rotors``, ``events`` and ``params``, the ingest
        report (``records`` holds the row count of every topic, mapped or not), and the GPS clock
        model, or ``None`` when the log has no GPS time.

    Raises:
        FormatError: the file is not a ULog file or its definitions cannot be parsed.
        CorruptFileError: strict mode, pyulog found damaged messages.
        TruncatedFileError: strict mode, the file ends inside a message.
    """
    source: Path | RawSource = path if isinstance(path, RawSource) else Path(path)
    path = source.path if isinstance(source, RawSource) else source
    try:
        size = len(source.data) if isinstance(source, RawSource) else path.stat().st_size
    except OSError as err:
        raise unreadable(path, err) from err
    report = IngestReport(path=str(path), format=FORMAT, size_bytes=size)
    ulog = _parse(source, report)
    damage = _merge_ranges(ulog.damage)
    if ulog.file_corruption and not damage:
        damage = [(0, report.size_bytes)]
    if strict and damage:
        start, end = damage[0]
        raise CorruptFileError(
            path,
            f"damaged ULog messages in bytes {start}-{end}",
            offset=start,
            hint="read without strict to keep the intact messages",
        )
    if strict and report.truncated:
        raise TruncatedFileError(
            path,
            "the file ends inside a message",
            offset=ulog._tracker.header_start,
            hint="the log was cut off; read without strict to keep every complete message",
        )
    for start, end in damage:
        report.add_corrupt_range(start, end)
    if damage:
        report.drop("damaged message", ulog.damage_count)
    usable = _usable_topics(ulog.data_list, report)
    for topic in usable:
        key = topic.name if topic.multi_id == 0 else f"{topic.name}[{topic.multi_id}]"
        report.count(key, len(topic.data["timestamp"]))
    ulog.topics = [_Topic(t.name, t.multi_id, t.data, report) for t in usable]
    report.count("logged_message", len(ulog.logged_messages))
    report.count("parameter", len(ulog.initial_parameters) + len(ulog.changed_parameters))

    clock = _fit_gps_clock(ulog, report)
    streams = {
        "imu": _imu(ulog, clock),
        "attitude": _attitude(ulog, clock),
        "gnss": _gnss(ulog, clock),
        "rotors": _rotors(ulog, clock),
        "events": _events(ulog, clock, report),
        "params": _params(ulog, clock, report),
    }
    return ReadResult(streams=drop_out_of_range(streams, report), report=report, clock=clock)
