"""The lossless MCAP archive of a flight: raw files as attachments, decoded channels on the UTC time base.

One file per flight (``WH/archive/<campaign>/<flight>.mcap``):

- every raw file of the flight as an attachment named by its path relative to the campaign folder, byte-exact,
  with a metadata record ``attachment:<name>`` giving its sha256, size, device and format;
- a metadata record ``windscope`` with campaign, flight, vehicle and station facts;
- channels, log time = ``utc_ns``: ``/<device>/gnss`` as ``foxglove.LocationFix`` (epochs with a fix),
  ``/drone/pose`` as ``foxglove.PoseInFrame`` and ``/tf`` as ``foxglove.FrameTransform`` (frame ``site_enu`` to
  ``drone``, the campaign's local ENU frame), and windscope's own schemas (``windscope_mcap.proto``):
  ``/<device>/imu`` (``windscope.Imu``), ``/<device>/rotors`` (``windscope.Rotors``) and
  ``/stations/<station>/wind`` (``windscope.StationWind``).

Messages of all channels are written in log-time order, so players stream the file front to back. The file is
written as a stream (hashed as it goes): only the writer's current chunk and one raw file at a time are in
memory beyond the flight's tables.
"""

from __future__ import annotations

import hashlib
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import IO, cast

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.fs as pafs
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from mcap.exceptions import McapError, RecordLengthLimitExceeded
from mcap.records import Attachment, Chunk, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from windscope.errors import WarehouseError
from windscope.schemas import arrowcols
from windscope.schemas.mcap import encode_rows, message_class

__all__ = ["CHUNK_SIZE_LIMIT", "RECORD_SIZE_LIMIT", "SITE_FRAME", "RawFile", "read_attachments", "write_archive"]

# Bounds on reading an archive, which SECURITY.md treats as untrusted: a record holds at most one raw file, and
# the writer's chunks hold about 1 MiB of messages (one large message may exceed that, never by this much).
RECORD_SIZE_LIMIT = 1 << 31
CHUNK_SIZE_LIMIT = 1 << 26

SITE_FRAME = "site_enu"
DRONE_FRAME = "drone"
_OWN_CHANNELS = {"imu": "Imu", "rotors": "Rotors", "wind_ref": "StationWind"}


@dataclass(frozen=True)
class RawFile:
    """One raw file of a flight as the archive keeps it."""

    name: str
    device: str
    format: str
    sha256: str
    data: bytes


class _Messages:
    """Messages of every channel gathered as columns, then written in one time-ordered pass."""

    def __init__(self) -> None:
        self.times: list[npt.NDArray[np.int64]] = []
        self.payloads: list[list[bytes]] = []
        self.channels: list[int] = []

    def add(self, channel: int, times: npt.NDArray[np.int64], payloads: list[bytes]) -> None:
        self.times.append(np.asarray(times, dtype=np.int64))
        self.payloads.append(payloads)
        self.channels.append(channel)

    def write(self, writer: Writer) -> None:
        if not self.times:
            return
        times = np.concatenate(self.times)
        which = np.concatenate([np.full(len(t), i, dtype=np.int64) for i, t in enumerate(self.times)])
        row = np.concatenate([np.arange(len(t), dtype=np.int64) for t in self.times])
        order = np.argsort(times, kind="stable")
        sequence = [0] * len(self.channels)
        for stream_index, row_index, stamp in zip(
            which[order].tolist(), row[order].tolist(), times[order].tolist(), strict=True
        ):
            sequence[stream_index] += 1
            writer.add_message(
                self.channels[stream_index],
                max(stamp, 0),
                self.payloads[stream_index][row_index],
                max(stamp, 0),
                sequence[stream_index],
            )


def _rows(buffer: npt.NDArray[np.uint8]) -> list[bytes]:
    flat = buffer.tobytes()
    size = buffer.shape[1] if buffer.ndim == 2 else 0
    return [flat[i : i + size] for i in range(0, len(flat), size)] if size else []


def _quaternions(
    roll: npt.NDArray[np.float64], pitch: npt.NDArray[np.float64], yaw: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        (
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ),
        axis=-1,
    )


def _timestamp(message: LocationFix | PoseInFrame | FrameTransform, stamp: int) -> None:
    message.timestamp.seconds, message.timestamp.nanos = divmod(stamp, 1_000_000_000)


def _location_fixes(gnss: pa.Table, frame: str) -> tuple[npt.NDArray[np.int64], list[bytes]]:
    fixed = gnss.filter(pa.compute.greater_equal(gnss["fix_type"], arrowcols.scalar(2, pa.int64())))
    times = arrowcols.to_numpy(fixed["utc_ns"])
    lat, lon, alt = (arrowcols.to_numpy(fixed[name]) for name in ("lat", "lon", "alt"))
    h_acc = arrowcols.to_numpy(fixed["h_acc"])
    v_acc = arrowcols.to_numpy(fixed["v_acc"])
    payloads = []
    for i, stamp in enumerate(times.tolist()):
        message = LocationFix(frame_id=frame, latitude=lat[i], longitude=lon[i], altitude=alt[i])
        _timestamp(message, stamp)
        if np.isfinite(h_acc[i]) and np.isfinite(v_acc[i]):
            h, v = float(h_acc[i]) ** 2, float(v_acc[i]) ** 2
            message.position_covariance.extend([h, 0.0, 0.0, 0.0, h, 0.0, 0.0, 0.0, v])
            message.position_covariance_type = LocationFix.DIAGONAL_KNOWN
        payloads.append(message.SerializeToString())
    return times, payloads


def _poses(position: pa.Table, attitude: pa.Table) -> tuple[npt.NDArray[np.int64], list[bytes], list[bytes]]:
    """Pose and transform at each position epoch, attitude interpolated to it (yaw unwrapped first)."""
    times = arrowcols.to_numpy(position["utc_ns"])
    enu = np.stack([arrowcols.to_numpy(position[name]) for name in ("pos_e", "pos_n", "pos_u")], axis=-1)
    att_t = arrowcols.to_numpy(attitude["utc_ns"]).astype(np.float64)
    angles = [
        np.interp(times.astype(np.float64), att_t, arrowcols.to_numpy(attitude[name])) for name in ("roll", "pitch")
    ]
    yaw = np.interp(times.astype(np.float64), att_t, np.unwrap(arrowcols.to_numpy(attitude["yaw"])))
    quaternion = _quaternions(angles[0], angles[1], yaw)
    poses, transforms = [], []
    for i, stamp in enumerate(times.tolist()):
        (e, n, u), (w, x, y, z) = enu[i].tolist(), quaternion[i].tolist()
        pose = PoseInFrame(frame_id=SITE_FRAME)
        _timestamp(pose, stamp)
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = e, n, u
        pose.pose.orientation.w, pose.pose.orientation.x = w, x
        pose.pose.orientation.y, pose.pose.orientation.z = y, z
        poses.append(pose.SerializeToString())
        transform = FrameTransform(parent_frame_id=SITE_FRAME, child_frame_id=DRONE_FRAME)
        _timestamp(transform, stamp)
        transform.translation.x, transform.translation.y, transform.translation.z = e, n, u
        transform.rotation.w, transform.rotation.x, transform.rotation.y, transform.rotation.z = w, x, y, z
        transforms.append(transform.SerializeToString())
    return times, poses, transforms


class _HashingSink:
    """An output stream that hashes and counts what is written through it (what the MCAP writer needs of a file)."""

    def __init__(self, out: pa.NativeFile) -> None:
        self._out = out
        self._sha256 = hashlib.sha256()
        self.size = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        self._out.write(data)
        self._sha256.update(data)
        self.size += len(data)
        return len(data)

    def tell(self) -> int:
        return self.size

    def hexdigest(self) -> str:
        return self._sha256.hexdigest()


def _encode_archive(
    sink: _HashingSink,
    raw_files: list[RawFile],
    streams: Mapping[str, Mapping[str, pa.Table]],
    position: pa.Table,
    pose_attitude: pa.Table | None,
    facts: Mapping[str, str],
    stations: frozenset[str],
) -> None:
    # The writer only calls write() and tell() on its output (typed as IO[Any] there).
    writer = Writer(cast("IO[bytes]", sink), compression=CompressionType.ZSTD)
    writer.start(profile="", library="windscope")
    schema_ids: dict[str, int] = {}

    def channel(topic: str, cls: type, metadata: dict[str, str]) -> int:
        name = cls.DESCRIPTOR.full_name  # type: ignore[attr-defined]
        if name not in schema_ids:
            schema_ids[name] = register_schema(writer, cls)
        return int(writer.register_channel(topic, "protobuf", schema_ids[name], metadata))

    messages = _Messages()
    for device in sorted(streams):
        tables = streams[device]
        for stream, own in _OWN_CHANNELS.items():
            table = tables.get(stream)
            if table is None or table.num_rows == 0:
                continue
            topic = f"/stations/{device}/wind" if device in stations and stream == "wind_ref" else f"/{device}/{stream}"
            channel_id = channel(topic, message_class(own), {"device": device, "stream": stream})
            encoded, _ = encode_rows(own, table)
            messages.add(channel_id, arrowcols.to_numpy(table["utc_ns"]), _rows(encoded))
        gnss = tables.get("gnss")
        if gnss is not None and gnss.num_rows:
            times, payloads = _location_fixes(gnss, f"{device}_gnss")
            if payloads:
                messages.add(channel(f"/{device}/gnss", LocationFix, {"device": device}), times, payloads)
    if position.num_rows and pose_attitude is not None and pose_attitude.num_rows:
        times, poses, transforms = _poses(position, pose_attitude)
        messages.add(channel("/drone/pose", PoseInFrame, {"frame": SITE_FRAME}), times, poses)
        messages.add(channel("/tf", FrameTransform, {"frame": SITE_FRAME}), times, transforms)
    messages.write(writer)
    stamp = int(position["utc_ns"][0].as_py()) if position.num_rows else 0
    for raw in raw_files:
        writer.add_attachment(
            create_time=0, log_time=max(stamp, 0), name=raw.name, media_type="application/octet-stream", data=raw.data
        )
        writer.add_metadata(
            f"attachment:{raw.name}",
            {"sha256": raw.sha256, "size": str(len(raw.data)), "device": raw.device, "format": raw.format},
        )
    writer.add_metadata("windscope", dict(facts))
    writer.finish()  # type: ignore[no-untyped-call]


def write_archive(
    fs: pafs.FileSystem,
    path: str,
    raw_files: list[RawFile],
    streams: Mapping[str, Mapping[str, pa.Table]],
    *,
    position: pa.Table,
    pose_attitude: pa.Table | None,
    facts: Mapping[str, str],
    stations: frozenset[str],
) -> tuple[str, int]:
    """Write a flight's MCAP archive atomically, as a stream into a temporary file moved into place.

    Args:
        fs: file system of the warehouse.
        path: the archive's path on ``fs``.
        raw_files: the flight's raw files, byte-exact.
        streams: device -> stream -> table with ``utc_ns`` on the warehouse time base.
        position: the flight's ``position`` rows (for the pose channels).
        pose_attitude: the ``attitude`` rows of the device the pose's orientation comes from.
        facts: campaign, flight, vehicle and station facts for the ``windscope`` metadata record.
        stations: device ids that are ground stations.

    Returns:
        ``(sha256, size)`` of the written file.
    """
    folder = path.rsplit("/", 1)[0]
    fs.create_dir(folder, recursive=True)
    partial = f"{path}.partial"
    with fs.open_output_stream(partial) as out:
        sink = _HashingSink(out)
        _encode_archive(sink, raw_files, streams, position, pose_attitude, facts, stations)
    fs.move(partial, path)
    return sink.hexdigest(), sink.size


class _ClampedFile:
    """A file whose reads never ask for more than is left of it, whatever length a damaged record claims, so a
    length field cannot make the reader allocate beyond the file's size."""

    def __init__(self, handle: pa.NativeFile) -> None:
        self._handle = handle
        self._size = handle.size()

    def read(self, n: int = -1) -> bytes:
        left = self._size - self._handle.tell()
        return bytes(self._handle.read(left if n < 0 else min(n, left)))

    def tell(self) -> int:
        return int(self._handle.tell())


def read_attachments(
    fs: pafs.FileSystem,
    path: str,
    *,
    record_size_limit: int = RECORD_SIZE_LIMIT,
    chunk_size_limit: int = CHUNK_SIZE_LIMIT,
) -> Iterator[tuple[str, bytes, dict[str, str]]]:
    """Every attachment of an archive: ``(name, data, metadata)``, metadata from its ``attachment:`` record.

    The file is read front to back as an untrusted stream: no record may claim more than ``record_size_limit``
    bytes, no chunk more than ``chunk_size_limit`` bytes once decompressed, and no read goes past the end of the
    file. Chunks (the decoded channels) are never decompressed here: attachments and metadata sit outside them.

    Raises:
        WarehouseError: the file is not a readable MCAP, or a record or chunk claims more than its limit.
    """
    records: dict[str, dict[str, str]] = {}
    attachments: list[tuple[str, bytes]] = []
    at = 0
    try:
        with fs.open_input_file(path) as handle:
            source = _ClampedFile(handle)
            # StreamReader only calls read(n) on what it is given (a file-like object, typed as IO[bytes] there).
            reader = StreamReader(cast("IO[bytes]", source), emit_chunks=True, record_size_limit=record_size_limit)
            stream = reader.records
            while True:
                at = source.tell()
                record = next(stream, None)
                if record is None:
                    break
                if isinstance(record, Chunk) and record.uncompressed_size > chunk_size_limit:
                    raise WarehouseError(
                        f"{path} at byte {at}: an MCAP chunk claims {record.uncompressed_size} bytes uncompressed, "
                        f"more than the limit of {chunk_size_limit}; the archive is damaged: re-ingest its flight"
                    )
                if isinstance(record, Metadata) and record.name.startswith("attachment:"):
                    records[record.name.removeprefix("attachment:")] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    attachments.append((record.name, bytes(record.data)))
    except RecordLengthLimitExceeded as err:
        raise WarehouseError(f"{path} at byte {at}: MCAP {err}; the archive is damaged: re-ingest its flight") from None
    except (OSError, ValueError, EOFError, KeyError, struct.error, McapError) as err:
        raise WarehouseError(f"{path}: archive is not a readable MCAP file ({err}); re-ingest its flight") from None
    for name, data in attachments:
        yield name, data, records.get(name, {})
