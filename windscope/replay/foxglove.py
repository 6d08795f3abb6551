"""The replay as an MCAP file for Foxglove (and rerun's ``rerun mcap convert``): the same flight, well-known schemas.

Channels (log time = ``utc_ns``; frame ``site_enu`` is the campaign's local ENU frame, ``drone`` the body):

- ``/drone/pose`` (``foxglove.PoseInFrame``) and ``/tf`` (``foxglove.FrameTransform`` site_enu -> drone) at each
  position fix, the attitude interpolated to it;
- ``/gnss`` (``foxglove.LocationFix``), the map track;
- ``/wind/<source>/arrow`` and ``/stations/<id>/wind/arrow`` (``foxglove.SceneUpdate``): one arrow per sample at
  the drone (a model or ``truth``) or at the station, as long as the wind speed in metres, pointing where the air
  moves;
- plots as typed messages of package ``windscope.replay`` (built at run time, every field a double but ``utc_ns``):
  ``/wind/<source>`` and ``/stations/<id>/wind`` (``Wind``: wind_e, wind_n, speed, direction_from), ``/drag``
  (``Drag``: global e, n, u and body bx, by, bz), ``/attitude`` (``Attitude``, degrees), ``/rotors`` (``Rotors``:
  rotor_1..8, the unit in the channel's metadata), ``/ground_speed`` (``GroundSpeed``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from windscope.replay.data import FlightData, Series, wind_direction_from
from windscope.replay.log import quaternions_xyzw, source_colours

__all__ = ["MCAP_MESSAGES", "McapSummary", "replay_message_class", "write_mcap"]

SITE_FRAME = "site_enu"
DRONE_FRAME = "drone"
_PACKAGE = "windscope.replay"
_ROTOR_FIELDS = 8
_HEAD_M = 0.3
_TRACK_COLOUR = (0.93, 0.94, 0.95, 1.0)

# message -> its double fields after utc_ns (field numbers 2...).
MCAP_MESSAGES: dict[str, tuple[str, ...]] = {
    "Wind": ("wind_e", "wind_n", "speed", "direction_from"),
    "Drag": ("e", "n", "u", "bx", "by", "bz"),
    "Attitude": ("roll_deg", "pitch_deg", "yaw_deg"),
    "Rotors": tuple(f"rotor_{i}" for i in range(1, _ROTOR_FIELDS + 1)),
    "GroundSpeed": ("vel_e", "vel_n", "speed"),
}

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class McapSummary:
    """What the export wrote."""

    path: str
    channels: dict[str, int]

    @property
    def messages(self) -> int:
        """Messages over every channel."""
        return sum(self.channels.values())


@cache
def _pool() -> Any:
    from google.protobuf import descriptor_pb2, descriptor_pool  # type: ignore[import-untyped]

    proto = descriptor_pb2.FileDescriptorProto(name="windscope_replay.proto", package=_PACKAGE, syntax="proto3")
    for name, fields in MCAP_MESSAGES.items():
        message = proto.message_type.add(name=name)
        message.field.add(
            name="utc_ns",
            number=1,
            type=descriptor_pb2.FieldDescriptorProto.TYPE_SFIXED64,
            label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL,
        )
        for number, field_name in enumerate(fields, start=2):
            message.field.add(
                name=field_name,
                number=number,
                type=descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
                label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL,
            )
    pool = descriptor_pool.DescriptorPool()
    pool.Add(proto)
    return pool


def replay_message_class(name: str) -> Any:
    """The protobuf class of ``windscope.replay.<name>`` (a key of :data:`MCAP_MESSAGES`)."""
    from google.protobuf import message_factory

    return message_factory.GetMessageClass(_pool().FindMessageTypeByName(f"{_PACKAGE}.{name}"))


def _quaternions_wxyz(roll: Array, pitch: Array, yaw: Array) -> Array:
    return quaternions_xyzw(roll, pitch, yaw)[:, [3, 0, 1, 2]]


class _Channels:
    """Messages of every channel, written in one log-time-ordered pass at the end."""

    def __init__(self, writer: Any) -> None:
        self.writer = writer
        self.schemas: dict[str, int] = {}
        self.times: list[npt.NDArray[np.int64]] = []
        self.channel_ids: list[npt.NDArray[np.int64]] = []
        self.payloads: list[bytes] = []
        self.counts: dict[str, int] = {}

    def add(self, topic: str, cls: Any, times: npt.NDArray[np.int64], payloads: Sequence[bytes], **meta: str) -> None:
        from mcap_protobuf.schema import register_schema

        if not payloads:
            return
        name = cls.DESCRIPTOR.full_name
        if name not in self.schemas:
            self.schemas[name] = register_schema(self.writer, cls)
        channel = self.writer.register_channel(topic, "protobuf", self.schemas[name], dict(meta))
        self.times.append(np.asarray(times, dtype=np.int64))
        self.channel_ids.append(np.full(len(payloads), channel, dtype=np.int64))
        self.payloads.extend(payloads)
        self.counts[topic] = len(payloads)

    def write(self) -> None:
        if not self.times:
            return
        times, channels = np.concatenate(self.times), np.concatenate(self.channel_ids)
        for i in np.argsort(times, kind="stable").tolist():
            stamp = int(times[i])
            self.writer.add_message(int(channels[i]), log_time=stamp, data=self.payloads[i], publish_time=stamp)


def _stamp(message: Any, utc_ns: int) -> None:
    message.timestamp.seconds, message.timestamp.nanos = divmod(utc_ns, 1_000_000_000)


def _typed(name: str, series: Series, columns: Array) -> list[bytes]:
    cls = replay_message_class(name)
    fields = MCAP_MESSAGES[name]
    out = []
    for stamp, row in zip(series.utc_ns.tolist(), columns.tolist(), strict=True):
        message = cls(utc_ns=stamp)
        for field_name, value in zip(fields, row, strict=False):
            setattr(message, field_name, value)
        out.append(message.SerializeToString())
    return out


def _wind_columns(wind: Series) -> Array:
    e, n = wind.values[:, 0], wind.values[:, 1]
    return np.column_stack([e, n, np.hypot(e, n), wind_direction_from(e, n)])


def _arrows(source: str, wind: Series, origins: Array, colour: tuple[float, float, float]) -> list[bytes]:
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    e, n = wind.values[:, 0], wind.values[:, 1]
    speed, heading = np.hypot(e, n), np.arctan2(n, e)
    out = []
    for i, stamp in enumerate(wind.utc_ns.tolist()):
        if not (np.isfinite(speed[i]) and np.isfinite(origins[i]).all()):
            continue
        update = SceneUpdate()
        entity = update.entities.add(frame_id=SITE_FRAME, id=source)
        _stamp(entity, stamp)
        arrow = entity.arrows.add(
            shaft_length=max(float(speed[i]) - _HEAD_M, 0.0), shaft_diameter=0.1, head_length=_HEAD_M, head_diameter=0.3
        )
        arrow.pose.position.x, arrow.pose.position.y, arrow.pose.position.z = origins[i].tolist()
        arrow.pose.orientation.z, arrow.pose.orientation.w = np.sin(heading[i] / 2), np.cos(heading[i] / 2)
        arrow.color.r, arrow.color.g, arrow.color.b, arrow.color.a = (*colour, 1.0)
        out.append(update.SerializeToString())
    return out


def _at(series: Series, times: npt.NDArray[np.int64]) -> Array:
    """``series`` linearly interpolated to ``times`` (NaN outside its span)."""
    if len(series) == 0:
        return np.full((len(times), series.values.shape[1]), np.nan)
    t, x = series.utc_ns.astype(np.float64), times.astype(np.float64)
    return np.column_stack([np.interp(x, t, series.values[:, j], left=np.nan, right=np.nan) for j in range(3)])


def _pose_messages(data: FlightData) -> tuple[list[bytes], list[bytes]]:
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

    times = data.position.utc_ns
    if len(data.attitude):
        unwrapped = Series(data.attitude.utc_ns, np.unwrap(data.attitude.values, axis=0), data.attitude.names)
        angles = np.nan_to_num(_at(unwrapped, times))
    else:
        angles = np.zeros((len(times), 3))
    quaternion = _quaternions_wxyz(angles[:, 0], angles[:, 1], angles[:, 2])
    poses, transforms = [], []
    for i, stamp in enumerate(times.tolist()):
        (e, n, u), (w, x, y, z) = data.position.values[i].tolist(), quaternion[i].tolist()
        pose = PoseInFrame(frame_id=SITE_FRAME)
        _stamp(pose, stamp)
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = e, n, u
        pose.pose.orientation.w, pose.pose.orientation.x, pose.pose.orientation.y, pose.pose.orientation.z = w, x, y, z
        poses.append(pose.SerializeToString())
        transform = FrameTransform(parent_frame_id=SITE_FRAME, child_frame_id=DRONE_FRAME)
        _stamp(transform, stamp)
        transform.translation.x, transform.translation.y, transform.translation.z = e, n, u
        transform.rotation.w, transform.rotation.x, transform.rotation.y, transform.rotation.z = w, x, y, z
        transforms.append(transform.SerializeToString())
    return poses, transforms


def _location_fixes(data: FlightData) -> list[bytes]:
    from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix

    out = []
    for stamp, (lat, lon) in zip(data.track.utc_ns.tolist(), data.track.values.tolist(), strict=True):
        fix = LocationFix(frame_id="gnss", latitude=lat, longitude=lon)
        # rerun's converter turns each fix into a coloured map point and rejects a fix without a colour.
        fix.color.r, fix.color.g, fix.color.b, fix.color.a = _TRACK_COLOUR
        _stamp(fix, stamp)
        out.append(fix.SerializeToString())
    return out


def write_mcap(data: FlightData, path: str | Path) -> McapSummary:
    """Write one flight's replay as an MCAP file (written whole beside ``path``, then moved into place)."""
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.writer import CompressionType, Writer

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_name(target.name + ".partial")
    with partial.open("wb") as handle:
        writer = Writer(handle, compression=CompressionType.ZSTD)
        writer.start(profile="", library="windscope")
        channels = _Channels(writer)
        if len(data.position):
            poses, transforms = _pose_messages(data)
            channels.add("/drone/pose", PoseInFrame, data.position.utc_ns, poses, frame=SITE_FRAME)
            channels.add("/tf", FrameTransform, data.position.utc_ns, transforms, frame=SITE_FRAME)
        channels.add("/gnss", LocationFix, data.track.utc_ns, _location_fixes(data))
        sources = [(f"/stations/{s.id}/wind", s.id, s.wind) for s in data.stations if len(s.wind)]
        sources += [(f"/wind/{source}", source, wind) for source, wind in data.winds_at_drone.items()]
        station_at = {s.id: np.asarray(s.position, dtype=np.float64) for s in data.stations}
        colours = source_colours(data)
        for topic, source, wind in sources:
            channels.add(topic, replay_message_class("Wind"), wind.utc_ns, _typed("Wind", wind, _wind_columns(wind)))
            if source in station_at:
                origins = np.broadcast_to(station_at[source], (len(wind), 3))
            else:
                origins = _at(data.position, wind.utc_ns)
            keep = np.isfinite(np.hypot(wind.values[:, 0], wind.values[:, 1])) & np.isfinite(origins).all(axis=1)
            arrows = _arrows(source, wind, origins, tuple(c / 255 for c in colours[source]))  # type: ignore[arg-type]
            channels.add(f"{topic}/arrow", SceneUpdate, wind.utc_ns[keep], arrows, frame=SITE_FRAME)
        drag = np.column_stack([data.drag_global.values, data.drag_body.values])
        channels.add(
            "/drag", replay_message_class("Drag"), data.drag_global.utc_ns, _typed("Drag", data.drag_global, drag)
        )
        attitude = np.rad2deg(data.attitude.values)
        channels.add(
            "/attitude",
            replay_message_class("Attitude"),
            data.attitude.utc_ns,
            _typed("Attitude", data.attitude, attitude),
        )
        unit = "rev/min" if data.rotors.names[0].startswith("rpm") else "us"
        channels.add(
            "/rotors",
            replay_message_class("Rotors"),
            data.rotors.utc_ns,
            _typed("Rotors", data.rotors, data.rotors.values),
            unit=unit,
            columns=",".join(data.rotors.names),
        )
        ground = np.column_stack([data.ground_speed.values, np.hypot(*data.ground_speed.values.T)])
        channels.add(
            "/ground_speed",
            replay_message_class("GroundSpeed"),
            data.ground_speed.utc_ns,
            _typed("GroundSpeed", data.ground_speed, ground),
        )
        channels.write()
        writer.add_metadata("windscope", {"campaign": data.campaign, "flight": data.flight, "frame": SITE_FRAME})
        writer.finish()  # type: ignore[no-untyped-call]
        handle.flush()
        os.fsync(handle.fileno())
    partial.replace(target)
    return McapSummary(str(target), dict(channels.counts))
