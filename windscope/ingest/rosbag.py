"""ROS 2 bags (rosbag2, MCAP or SQLite3 storage) and foreign MCAP recordings (Foxglove, rosbag2) into canonical streams.

What is read:

- a bag folder with its ``metadata.yaml`` (split bags: every storage file it lists, in order), a bag folder without
  one (every ``.mcap`` and ``.db3`` file in it, in natural name order), or a single storage file;
- MCAP files are read record by record from their bytes, whatever their profile (:class:`_McapScan`), so that a
  recording cut off mid-write (no summary, no footer) still gives every complete record; SQLite3 files through
  ``rosbags``' own storage reader; a bag compressed by rosbag2 itself through ``rosbags``' reader;
- message definitions embedded in the bag (``ros2msg`` or ``ros2idl``: every rosbag2 MCAP, SQLite3 bags since
  Iron) take precedence over ``rosbags``' type store of the latest ROS 2 release;
- columnar where it can be: the numbers of a CDR topic whose messages share a layout (fixed-size fields, frame ids
  of one length) are read as whole ``numpy`` columns from the stacked payloads (:class:`_CdrFields`); other CDR
  messages are decoded by ``rosbags``, protobuf by its generated classes, JSON by the standard library.

The mapping (type -> streams; :data:`DEFAULT_KINDS`), overridden per topic by ``topics`` (``campaign.toml``'s
``[topics]`` table, :class:`~windscope.schemas.manifest.TopicMapping`):

==========================================================================  ==========================================
type                                                                        streams
==========================================================================  ==========================================
``sensor_msgs/msg/Imu``, ``px4_msgs/msg/SensorCombined``                    ``imu`` (one instance per topic)
``geometry_msgs/msg/PoseStamped``, ``nav_msgs/msg/Odometry``,               ``attitude``, ``position`` (velocity from
``px4_msgs/msg/VehicleOdometry``, Foxglove ``PoseInFrame``, ``Odometry``    the odometry's twist when it has one)
``geometry_msgs/msg/TwistStamped``                                          ``position``'s velocity (nearest earlier
                                                                            pose row)
``sensor_msgs/msg/NavSatFix``, ``px4_msgs/msg/VehicleGlobalPosition``,      ``gnss``
Foxglove ``LocationFix``
``rcl_interfaces/msg/Log`` (``/rosout``), Foxglove ``Log``                  ``events`` (``kind="message"``)
``px4_msgs/msg/ActuatorMotors``, ``mavros_msgs/msg/RCOut``                  ``rotors`` (``pwm_i``)
``geometry_msgs/msg/Vector3Stamped`` (only when mapped)                     ``wind_ref``
``std_msgs/msg/Float32MultiArray``, ``Float64MultiArray`` (only when        ``rotors`` (``rpm_i``)
mapped)
==========================================================================  ==========================================

Foxglove's well-known schemas are recognised by their protobuf and JSON names (``foxglove.LocationFix``) and their
ROS 2 names (``foxglove_msgs/msg/LocationFix``); Foxglove has no IMU schema. Only one topic gives the attitude and
one the position (the first by name among those that can; a mapping picks another); ``position`` comes from a pose
only when the bag has no GNSS topic, because the warehouse derives ``position`` from GNSS in the site's frame and a
ROS local frame has another origin.

Frames: ROS types are ENU world and FLU body (REP 103), ``px4_msgs`` types NED world and FRD body; a mapping's
``frame`` (``"enu"`` or ``"ned"``) overrides that. Conversions use :mod:`windscope.physics`. Odometry twists are in
the body frame (the child frame) and rotated to ENU with the same message's orientation.

Time: ``device_ns`` is the header stamp (``header.stamp``, Foxglove's ``timestamp``) where the type has one and the
stamp is a date after 2000; otherwise (PX4 types, unstamped publishers, simulated time) the bag's receive time (the
MCAP log time, the SQLite3 ``timestamp``). The clock model says which (``method``
``"ros-header-stamp"``, ``"bag-receive-time"`` or both joined by ``+``, the topics of each in its note); both are
the recording computer's system clock, taken as UTC. A bag whose times are not dates gets no clock.

Every message is counted per topic in ``report.records``. Messages of a type without a definition (or with one that
does not parse) are not decoded but kept (the bag is archived byte for byte) and said in a warning; messages that
do not deserialise are dropped and counted per topic (strict: an error). A truncated or damaged storage file keeps
every complete record before the damage and reports the rest as a corrupt byte range (strict: an error).
"""

from __future__ import annotations

import io
import json
import mmap
import re
import sqlite3
import struct
import tarfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import lru_cache, partial
from operator import attrgetter
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import numpy.typing as npt
import pyarrow as pa

from windscope.errors import CorruptFileError, FormatError, ReaderOptionError, TruncatedFileError
from windscope.ingest.clock import ClockModel
from windscope.ingest.common import MIN_UTC_US, unreadable
from windscope.ingest.report import IngestReport, ReadResult
from windscope.ingest.tables import EventRows, drop_out_of_range, stream_table
from windscope.physics import (
    enu_flu_euler_from_ned_frd_quaternion,
    euler_from_matrix,
    matrix_from_quaternion,
    to_global,
)
from windscope.schemas.manifest import TopicMapping
from windscope.schemas.streams import MAX_ROTORS, empty_table

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = [
    "BAG_FORMAT",
    "DEFAULT_KINDS",
    "MCAP_FORMAT",
    "MCAP_MAGIC",
    "SQLITE_MAGIC",
    "TopicMapping",
    "bag_bytes",
    "is_bag_folder",
    "mcap_header",
    "read",
    "storage_files",
]

BAG_FORMAT = "rosbag2"
MCAP_FORMAT = "mcap"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
METADATA_NAME = "metadata.yaml"

# A record larger than this is damage (a storage file holds messages, never a gigabyte in one record).
_RECORD_SIZE_LIMIT = 1 << 30
# Sequences in a hostile CDR message cannot claim more elements than this (rosbags allocates them up front).
_MAX_SEQUENCE_LENGTH = 1 << 24
# What a bag's time stamps are is not written in the bag: the recording computer's system clock (NTP-disciplined
# only if it had a network), or a driver's translation of the flight controller's clock (an RTC set from a GPS fix
# runs 0-350 ms late). A prior this wide lets the physics match find either; where the match is weak, the reported
# uncertainty stays this wide rather than claiming an NTP clock's 50 ms.
_ROS_CLOCK_UNCERTAINTY_S = 0.5
_MIN_UTC_NS = MIN_UTC_US * 1000
_MAX_NS = 2**63

#: message type -> what it holds (the mapping table of the module docstring).
DEFAULT_KINDS: dict[str, str] = {
    "sensor_msgs/msg/Imu": "imu",
    "px4_msgs/msg/SensorCombined": "imu",
    "geometry_msgs/msg/PoseStamped": "pose",
    "geometry_msgs/msg/PoseWithCovarianceStamped": "pose",
    "nav_msgs/msg/Odometry": "pose",
    "px4_msgs/msg/VehicleOdometry": "pose",
    "foxglove.PoseInFrame": "pose",
    "foxglove_msgs/msg/PoseInFrame": "pose",
    "foxglove.Odometry": "pose",
    "foxglove_msgs/msg/Odometry": "pose",
    "geometry_msgs/msg/TwistStamped": "twist",
    "sensor_msgs/msg/NavSatFix": "fix",
    "px4_msgs/msg/VehicleGlobalPosition": "fix",
    "foxglove.LocationFix": "fix",
    "foxglove_msgs/msg/LocationFix": "fix",
    "rcl_interfaces/msg/Log": "log",
    "foxglove.Log": "log",
    "foxglove_msgs/msg/Log": "log",
    "px4_msgs/msg/ActuatorMotors": "motors",
    "mavros_msgs/msg/RCOut": "motors",
}
# Types decoded only when a mapping names a stream for them.
_MAPPABLE_KINDS = {
    "geometry_msgs/msg/Vector3Stamped": "vector",
    "std_msgs/msg/Float32MultiArray": "array",
    "std_msgs/msg/Float64MultiArray": "array",
}
# kind -> the streams a mapping may send it to (the first is the default); "none" keeps a topic raw only.
_KIND_STREAMS: dict[str, tuple[str, ...]] = {
    "imu": ("imu",),
    "pose": ("pose", "attitude", "position"),
    "twist": ("velocity",),
    "fix": ("gnss",),
    "log": ("events",),
    "motors": ("rotors",),
    "vector": ("wind_ref",),
    "array": ("rotors",),
}
_PX4_PREFIX = "px4_msgs/"
# The kinds whose numbers are read as columns straight from CDR bytes where the layout allows (text and
# variable-length arrays are decoded message by message).
_COLUMNAR_KINDS = frozenset({"imu", "pose", "twist", "fix", "motors", "vector"})


def _foxglove(msgtype: str) -> bool:
    """A Foxglove well-known schema (``timestamp`` instead of a header; protobuf, JSON or ROS 2 spelling)."""
    return msgtype.startswith(("foxglove.", "foxglove_msgs/"))


# rcl_interfaces/msg/Log levels (10 debug ... 50 fatal) and foxglove.Log levels (1 debug ... 5 fatal) as the
# syslog severities the events stream uses for every format (7 debug ... 2 critical).
_ROS_LEVELS = {10: 7, 20: 6, 30: 4, 40: 3, 50: 2}
_FOXGLOVE_LEVELS = {1: 7, 2: 6, 3: 4, 4: 3, 5: 2}
# sensor_msgs/NavSatStatus: -1 no fix (fix type 0), 0 unaugmented fix (3: NavSatFix does not say 2-D or 3-D),
# 1 SBAS and 2 GBAS (4: augmented); a status above 2 is not defined and read as a plain fix.
_NAVSAT_GBAS = 2
# px4_msgs VehicleOdometry frames: POSE_FRAME_NED = 1, VELOCITY_FRAME_NED = 1, VELOCITY_FRAME_BODY_FRD = 3.
_PX4_NED, _PX4_BODY_FRD = 1, 3
# PX4's default motor output range (PWM_MAIN_MIN / PWM_MAIN_MAX) for the normalised ActuatorMotors controls.
_PWM_MIN_US, _PWM_MAX_US = 1000.0, 2000.0

_Int = npt.NDArray[np.int64]
_Float = npt.NDArray[np.float64]
_T = TypeVar("_T")


# -- storage: what a bag holds, raw ---------------------------------------------------------------------------------


@dataclass
class _Topic:
    """One topic's raw messages across every storage file of the bag."""

    name: str
    msgtype: str
    encoding: str  # message encoding: "cdr", "protobuf" or "json"
    definition: tuple[str, bytes] | None  # (schema encoding, schema data) when the bag embeds one
    log_ns: list[int] = field(default_factory=list)
    payloads: list[bytes] = field(default_factory=list)


@dataclass
class _Bag:
    path: Path
    report: IngestReport
    strict: bool
    topics: dict[tuple[str, str], _Topic] = field(default_factory=dict)

    def topic(self, name: str, msgtype: str, encoding: str, definition: tuple[str, bytes] | None) -> _Topic:
        key = (name, msgtype)
        found = self.topics.get(key)
        if found is None:
            found = self.topics[key] = _Topic(name, msgtype, encoding, definition)
        elif found.definition is None and definition is not None:
            found.definition = definition
        return found


def _natural_key(path: Path) -> list[Any]:
    # bag_2.mcap before bag_10.mcap, as rosbag2 numbers its splits.
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def storage_files(folder: Path, info: Mapping[str, Any] | None = None) -> list[Path]:
    """The storage files of a bag folder, in recording order (``metadata.yaml``'s list when it has one).

    ``info`` is the bag's ``metadata.yaml`` already parsed (parsing it takes a tenth of a second).
    """
    metadata = folder / METADATA_NAME
    if info is None and metadata.is_file():
        info = _metadata(metadata)
    if info is not None:
        listed = info.get("relative_file_paths")
        if isinstance(listed, list) and all(isinstance(name, str) for name in listed):
            return [folder / Path(name).name for name in listed]
    found = [p for p in folder.iterdir() if p.is_file() and p.suffix in (".mcap", ".db3")]
    return sorted(found, key=_natural_key)


def is_bag_folder(folder: Path) -> bool:
    """True when ``folder`` is a rosbag2 bag: it has a ``metadata.yaml``, or holds nothing but storage files (hidden
    files aside) of which one at least is rosbag2's (a folder of other raw files with one bag file is not a bag)."""
    if (folder / METADATA_NAME).is_file():
        return True
    entries = [p for p in folder.iterdir() if not p.name.startswith(".")]
    if not entries or any(not p.is_file() or p.suffix not in (".mcap", ".db3") for p in entries):
        return False
    for path in entries:
        with open(path, "rb") as handle:
            head = handle.read(4096)
        if head.startswith(SQLITE_MAGIC) or (head.startswith(MCAP_MAGIC) and mcap_header(head)[0] == "ros2"):
            return True
    return False


def bag_bytes(folder: Path) -> bytes:
    """A bag folder as one raw source: an uncompressed tar of its files, byte-exact, in name order.

    Every member's time, owner and mode are fixed, so the same bag always gives the same bytes (and sha256): the
    warehouse archives a bag as one attachment and knows it again when it is ingested a second time. ``tar -xf``
    gives the folder back.
    """
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w", format=tarfile.PAX_FORMAT) as archive:
        for path in sorted(p for p in folder.rglob("*") if p.is_file()):
            info = tarfile.TarInfo(f"{folder.name}/{path.relative_to(folder).as_posix()}")
            info.size = path.stat().st_size
            info.mode = 0o644
            with open(path, "rb") as handle:
                archive.addfile(info, handle)
    return buffer.getvalue()


def mcap_header(head: bytes) -> tuple[str, str]:
    """The ``(profile, library)`` of an MCAP file's header record, from its first bytes (``("", "")`` if cut)."""
    try:
        position = len(MCAP_MAGIC)
        if head[position] != 0x01:
            return "", ""
        strings = []
        position += 9
        for _ in range(2):
            length = int.from_bytes(head[position : position + 4], "little")
            strings.append(head[position + 4 : position + 4 + length].decode("utf-8"))
            position += 4 + length
        return strings[0], strings[1]
    except (IndexError, UnicodeDecodeError):
        return "", ""


def _metadata(path: Path) -> dict[str, Any]:
    from ruamel.yaml import YAML
    from ruamel.yaml.error import YAMLError

    try:
        document = YAML(typ="safe").load(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise unreadable(path, err) from err
    except (YAMLError, UnicodeDecodeError, ValueError) as err:
        problem = f"not readable YAML: {err}".splitlines()[0]
        raise FormatError(path, problem, hint="restore the bag's metadata.yaml") from err
    info = document.get("rosbag2_bagfile_information") if isinstance(document, dict) else None
    if not isinstance(info, dict):
        raise FormatError(
            path, "no rosbag2_bagfile_information table", hint="restore the bag's metadata.yaml or delete it"
        )
    return info


def _fail(bag: _Bag, where: Path, start: int, size: int, problem: str, *, truncated: bool, whole: bool = False) -> None:
    """Damage from byte ``start`` of a storage file (``whole``: the file cannot be read at all): strict raises;
    lenient keeps every message read before it and reports the rest of the file as corrupt."""
    if bag.strict:
        error = TruncatedFileError if truncated else CorruptFileError
        hint = (
            "the file cannot be read; copy it again from the recording computer"
            if whole
            else "read without strict to keep every complete message before it"
        )
        raise error(where, problem, offset=start, hint=hint)
    bag.report.truncated |= truncated
    if size > start:
        bag.report.add_corrupt_range(start, size)
    kept = "none of its messages are read" if whole else "the messages before it are kept"
    bag.report.warnings.append(f"{where.name}: {problem} at byte {start}; {kept}")


_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQI")  # message start and end time, uncompressed size, uncompressed crc
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06


class _McapScan:
    """MCAP records read straight from the file's bytes (or a chunk's), one ``struct`` unpack per message.

    The ``mcap`` library builds a record object per message and reads field by field from a stream, which made it
    the slowest part of reading a bag; here a record is its opcode, its length and a few fixed-width fields, and a
    record whose body does not parse is skipped by its length (counted as damage) instead of ending the read.
    """

    def __init__(self, bag: _Bag, path: Path) -> None:
        self.bag = bag
        self.path = path
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, _Topic] = {}
        self.damaged = 0
        self.first_damage: tuple[int, str] | None = None

    def string(self, data: bytes | memoryview, position: int) -> tuple[str, int]:
        (length,) = _U32.unpack_from(data, position)
        end = position + 4 + length
        if end > len(data):
            raise struct.error("string beyond its record")
        return bytes(data[position + 4 : end]).decode("utf-8"), end

    def damage(self, start: int, end: int, problem: str) -> None:
        if self.bag.strict:
            raise CorruptFileError(self.path, f"damaged MCAP record ({problem})", offset=start, hint=_STRICT_HINT)
        self.damaged += 1
        self.first_damage = self.first_damage or (start, problem)
        self.bag.report.add_corrupt_range(start, end)

    def records(self, data: bytes | memoryview, start: int, end: int, file_offset: int | None) -> int | None:
        """Read the records of ``data[start:end]``; the offset of a record cut off by ``end``, else None.

        ``file_offset`` is None inside a chunk (offsets of damage are then the chunk's own, in the file).
        """
        position = start
        while position < end:
            if position + 9 > end:
                return position
            opcode, length = _RECORD_HEAD.unpack_from(data, position)
            body, record_end = position + 9, position + 9 + length
            if record_end > end:
                return position
            where = position if file_offset is None else file_offset
            try:
                if opcode == _OP_MESSAGE:
                    channel, _, log_time, _ = _MESSAGE_HEAD.unpack_from(data, body)
                    topic = self.channels.get(channel)
                    if topic is None:
                        self.bag.report.drop("message of an unknown channel")
                    else:
                        topic.log_ns.append(log_time)
                        topic.payloads.append(bytes(data[body + 22 : record_end]))
                elif opcode == _OP_CHUNK and file_offset is None:
                    self.chunk(data, body, record_end, position)
                elif opcode == _OP_SCHEMA:
                    self.schema(bytes(data[body:record_end]))
                elif opcode == _OP_CHANNEL:
                    self.channel(bytes(data[body:record_end]))
                elif opcode == _OP_HEADER:
                    _, after = self.string(data, body)  # the profile: any profile is read alike
                    library, _ = self.string(data, after)
                    if library == "windscope":
                        raise FormatError(
                            self.path,
                            "a windscope archive, not a raw recording",
                            offset=0,
                            hint="ingest the raw files it was made from (they are its attachments)",
                        )
                elif opcode == _OP_FOOTER:
                    return None
            except (struct.error, UnicodeDecodeError, ValueError) as err:
                self.damage(where, record_end if file_offset is None else where + 1, f"{type(err).__name__}: {err}")
            position = record_end
        return None

    def schema(self, record: bytes) -> None:
        (schema_id,) = _U16.unpack_from(record, 0)
        name, after = self.string(record, 2)
        encoding, after = self.string(record, after)
        (length,) = _U32.unpack_from(record, after)
        if after + 4 + length > len(record):
            raise struct.error("schema data beyond its record")
        self.schemas[schema_id] = (name, encoding, bytes(record[after + 4 : after + 4 + length]))

    def channel(self, record: bytes) -> None:
        channel_id, schema_id = struct.unpack_from("<HH", record, 0)
        topic, after = self.string(record, 4)
        encoding, _ = self.string(record, after)
        name, schema_encoding, data = self.schemas.get(schema_id, ("", "", b""))
        definition = (schema_encoding, data) if data else None
        self.channels[channel_id] = self.bag.topic(topic, name, encoding, definition)

    def chunk(self, data: bytes | memoryview, body: int, end: int, offset: int) -> None:
        _, _, size, _ = _CHUNK_HEAD.unpack_from(data, body)
        compression, after = self.string(data, body + 28)
        (length,) = _U64.unpack_from(data, after)
        if after + 8 + length > end or size > _RECORD_SIZE_LIMIT:
            raise struct.error("chunk records beyond the chunk, or a chunk larger than any recorder writes")
        # Copied out of the mapped file: no view of it may outlive the read (an error's traceback could hold one).
        compressed = bytes(data[after + 8 : after + 8 + length])
        try:
            records = _decompress(compression, compressed, size)
        except Exception as err:  # zstd and lz4 raise their own kinds: all mean a damaged chunk
            raise ValueError(f"chunk does not decompress ({type(err).__name__})") from err
        if len(records) != size:
            raise ValueError(f"chunk decompresses to {len(records)} bytes, not {size}")
        if self.records(records, 0, len(records), offset) is not None:
            raise ValueError("a record inside a chunk runs past its end")


_STRICT_HINT = "read without strict to keep every complete message"


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame  # type: ignore[import-untyped]

        # At most the declared size (plus one byte, to tell a chunk that decompresses to more): no lz4 bomb.
        decompressed: bytes = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size + 1)
        return decompressed
    raise ValueError(f"unknown chunk compression {compression!r}")


def _read_mcap(bag: _Bag, path: Path) -> None:
    size = path.stat().st_size
    scan = _McapScan(bag, path)
    with (
        open(path, "rb") as handle,
        mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as mapped,
        memoryview(mapped) as data,
    ):
        cut = scan.records(data, len(MCAP_MAGIC), size, None)
    if scan.damaged:
        start, problem = scan.first_damage or (0, "")
        bag.report.drop("damaged MCAP record", scan.damaged)
        bag.report.warnings.append(
            f"{path.name}: {scan.damaged} damaged MCAP records skipped, the first at byte {start} ({problem})"
        )
    if cut is not None:
        _fail(bag, path, cut, size, "the file ends inside a record", truncated=True)


def _read_db3(bag: _Bag, path: Path) -> None:
    import apsw
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.rosbag2 import ReaderError
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

    size = path.stat().st_size
    storage = Sqlite3Reader(path)
    try:
        storage.open()
    except (ReaderError, apsw.Error, sqlite3.Error, KeyError, ValueError) as err:
        problem = f"not a readable rosbag2 SQLite3 file ({err})".splitlines()[0]
        _fail(bag, path, 0, size, problem, truncated=False, whole=True)
        return
    try:
        topics: dict[int, _Topic] = {}
        for connection in storage.connections:
            formats = {MessageDefinitionFormat.MSG: "ros2msg", MessageDefinitionFormat.IDL: "ros2idl"}
            msgdef = connection.msgdef
            definition = (formats[msgdef.format], msgdef.data.encode()) if msgdef.format in formats else None
            topics[connection.id] = bag.topic(connection.topic, connection.msgtype, "cdr", definition)
        try:
            for connection, stamp, data in storage.messages(storage.connections):
                topic = topics[connection.id]
                topic.log_ns.append(stamp)
                topic.payloads.append(bytes(data))
        except (apsw.Error, ReaderError) as err:
            # SQLite gives no byte offset; the damage is somewhere in the pages not yet read.
            _fail(bag, path, 0, size, f"damaged SQLite3 database ({err})".splitlines()[0], truncated=False)
    finally:
        storage.close()


def _read_compressed(bag: _Bag, folder: Path) -> None:
    """A bag compressed by rosbag2 itself (whole files or every message, zstd): ``rosbags`` undoes it."""
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.rosbag2 import Reader, ReaderError

    formats = {MessageDefinitionFormat.MSG: "ros2msg", MessageDefinitionFormat.IDL: "ros2idl"}
    try:
        with Reader(folder) as reader:
            topics: dict[int, _Topic] = {}
            for connection in reader.connections:
                msgdef = connection.msgdef
                definition = (formats[msgdef.format], msgdef.data.encode()) if msgdef.format in formats else None
                topics[connection.id] = bag.topic(connection.topic, connection.msgtype, "cdr", definition)
            for connection, stamp, data in reader.messages():
                topics[connection.id].log_ns.append(stamp)
                topics[connection.id].payloads.append(bytes(data))
    except (ReaderError, OSError, ValueError, KeyError, EOFError) as err:
        _fail(bag, folder, 0, 0, f"compressed bag not readable ({err})".splitlines()[0], truncated=False, whole=True)


def _read_file(bag: _Bag, path: Path, *, split: bool) -> None:
    """One storage file; one whose content is neither format is damage in a split of a bag, not a bag on its own."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(len(SQLITE_MAGIC))
    except OSError as err:
        raise unreadable(path, err) from err
    if head.startswith(MCAP_MAGIC):
        _read_mcap(bag, path)
    elif head.startswith(SQLITE_MAGIC):
        _read_db3(bag, path)
    elif split:
        _fail(bag, path, 0, path.stat().st_size, "neither MCAP nor SQLite3 content", truncated=False, whole=True)
    else:
        raise FormatError(path, "neither MCAP nor SQLite3 content", offset=0, hint="not a ROS 2 bag or MCAP file")


def _read_storage(path: Path, report: IngestReport, strict: bool, info: Mapping[str, Any] | None = None) -> _Bag:
    """Every storage file of the bag at ``path``; ``info`` its parsed ``metadata.yaml``, if it has one."""
    bag = _Bag(path, report, strict)
    if not path.is_dir():
        _read_file(bag, path, split=False)
        return bag
    metadata = path / METADATA_NAME
    if info is None and metadata.is_file():
        info = _metadata(metadata)
    if str((info or {}).get("compression_mode") or "none").lower() != "none":
        _read_compressed(bag, path)
        return bag
    files = storage_files(path, info)
    if not files:
        raise FormatError(path, "a folder with no .mcap or .db3 storage file", hint="give the bag's folder or file")
    for storage in files:
        if not storage.is_file():
            if strict:
                raise TruncatedFileError(metadata, f"lists {storage.name}, which is missing", hint="restore the file")
            report.truncated = True
            report.warnings.append(f"{METADATA_NAME} lists {storage.name}, which is missing: its messages are lost")
            continue
        _read_file(bag, storage, split=True)
    return bag


# -- decoding -------------------------------------------------------------------------------------------------------


class _Json:
    """Attribute access to a decoded JSON object, so JSON and protobuf Foxglove messages read alike."""

    def __init__(self, data: Any) -> None:
        self._data = data if isinstance(data, dict) else {}

    def __getattr__(self, name: str) -> Any:
        if name not in self._data:
            raise AttributeError(name)
        value = self._data[name]
        return _Json(value) if isinstance(value, dict) else value


class _Decoders:
    """How to decode each topic's payloads: CDR with the bag's own definitions or ROS 2's, protobuf per schema.

    Embedded definitions come first, but a recorder may embed a wrong one (rosbag2's own SQLite3 test bags hold
    ``uint8 level`` for ``rcl_interfaces/msg/Log``): a topic whose first message the embedded definition cannot
    decode and the standard one can is decoded with the standard one, and the report says so.
    """

    def __init__(self, bag: _Bag) -> None:
        self.bag = bag
        self.standard = _standard_store()
        definitions = set()
        for topic in bag.topics.values():
            if topic.encoding == "cdr" and topic.definition is not None:
                kind, data = topic.definition
                definitions.add((topic.msgtype, kind, data))
        self.own, problems = _own_store(frozenset(definitions)) if definitions else (None, {})
        for topic in bag.topics.values():
            if topic.msgtype in problems:
                fallback = "the ROS 2 standard definition is used" if topic.msgtype in self.standard.fielddefs else ""
                bag.report.warnings.append(
                    f"{topic.name}: its {topic.msgtype} definition does not parse ({problems[topic.msgtype]}); "
                    f"{fallback or 'not decoded'}"
                )
        if "" in problems:
            bag.report.warnings.append(f"the bag's embedded definitions do not fit together ({problems['']}); not used")

    def knows(self, topic: _Topic) -> bool:
        """Whether ``topic``'s messages could be decoded (without building a decoder)."""
        if topic.encoding == "cdr":
            return any(s is not None and topic.msgtype in s.fielddefs for s in (self.own, self.standard))
        if topic.encoding == "protobuf":
            return topic.definition is not None and topic.definition[0] == "protobuf"
        return topic.encoding == "json"

    def decoder(self, topic: _Topic) -> Callable[[bytes], Any] | None:
        """A function decoding one payload of ``topic``, or None when the bag cannot say how."""
        if topic.encoding == "cdr":
            return self._cdr(topic)
        if topic.encoding == "protobuf" and topic.definition is not None and topic.definition[0] == "protobuf":
            return _protobuf_decoder(topic)
        if topic.encoding == "json":
            return lambda payload: _Json(json.loads(payload))
        return None

    def _cdr(self, topic: _Topic) -> Callable[[bytes], Any] | None:
        store = self.cdr_store(topic)
        if store is None:
            return None
        deserialize, msgtype = store.deserialize_cdr, topic.msgtype
        return lambda payload: deserialize(payload, msgtype)

    def cdr_store(self, topic: _Topic) -> Typestore | None:
        """The type store that decodes ``topic``'s CDR messages (the bag's own definitions first)."""
        from rosbags.serde import SerdeError

        msgtype = topic.msgtype
        stores = [s for s in (self.own, self.standard) if s is not None and msgtype in s.fielddefs]
        if not stores:
            return None
        for store in stores:
            try:
                if topic.payloads:
                    store.deserialize_cdr(topic.payloads[0], msgtype)
            except (SerdeError, ValueError, IndexError, KeyError):
                continue
            if store is self.standard and self.own is not None and msgtype in self.own.fielddefs:
                self.bag.report.warnings.append(
                    f"{topic.name}: the bag's embedded {msgtype} definition does not decode its messages; "
                    "the ROS 2 standard definition does and is used"
                )
            return store
        return stores[0]


@lru_cache(maxsize=1)
def _standard_store() -> Typestore:
    """ROS 2's latest message types (decoding is compiled per type on first use, so the store is kept)."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.LATEST)
    store.max_sequence_length = _MAX_SEQUENCE_LENGTH
    return store


@lru_cache(maxsize=16)
def _own_store(definitions: frozenset[tuple[str, str, bytes]]) -> tuple[Typestore | None, dict[str, str]]:
    """A type store of the latest ROS 2 types overridden by a bag's embedded definitions ``(type, encoding, text)``,
    and why any did not parse (type -> reason; ``""``: they do not fit together and no store is made).

    Compiling a store takes tens of milliseconds; bags of one vehicle embed the same definitions, so it is kept.
    """
    from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore

    embedded: dict[str, Any] = {}
    problems: dict[str, str] = {}
    for msgtype, kind, data in sorted(definitions):
        try:
            text = data.decode("utf-8")
            if kind == "ros2msg":
                embedded.update(get_types_from_msg(text, msgtype))
            elif kind in ("ros2idl", "omgidl"):
                embedded.update(_idl_types(text, get_types_from_idl))
        except (TypesysError, UnicodeDecodeError, ValueError, KeyError, IndexError, RecursionError) as err:
            problems[msgtype] = str(err).splitlines()[0] if str(err) else type(err).__name__
    if not embedded:
        return None, problems
    own = get_typestore(Stores.EMPTY)
    own.max_sequence_length = _MAX_SEQUENCE_LENGTH
    try:
        own.register({**_standard_store().fielddefs, **embedded})
    except (TypesysError, SyntaxError, ValueError, KeyError, TypeError, RecursionError) as err:
        problems[""] = str(err).splitlines()[0] if str(err) else type(err).__name__
        return None, problems
    return own, problems


def _idl_types(text: str, parse: Callable[[str], Any]) -> dict[str, Any]:
    separator = "=" * 80 + "\n"
    if not text.startswith(f"{separator}IDL: "):
        found: dict[str, Any] = parse(text)
        return found
    types: dict[str, Any] = {}
    for block in text.split(separator)[1:]:
        types.update(parse(block.split("\n", 1)[1]))
    return types


def _protobuf_decoder(topic: _Topic) -> Callable[[bytes], Any] | None:
    from google.protobuf.descriptor_pb2 import FileDescriptorSet  # type: ignore[import-untyped]
    from google.protobuf.descriptor_pool import DescriptorPool  # type: ignore[import-untyped]
    from google.protobuf.message import DecodeError  # type: ignore[import-untyped]
    from google.protobuf.message_factory import GetMessageClass  # type: ignore[import-untyped]

    assert topic.definition is not None
    try:
        files = FileDescriptorSet.FromString(topic.definition[1])
        pool = DescriptorPool()
        remaining = {f.name: f for f in files.file}

        def add(descriptor: Any) -> None:
            for dependency in descriptor.dependency:
                if dependency in remaining:
                    add(remaining.pop(dependency))
            pool.Add(descriptor)

        while remaining:
            add(remaining.popitem()[1])
        message_class = GetMessageClass(pool.FindMessageTypeByName(topic.msgtype))
    except (DecodeError, TypeError, KeyError, ValueError, RecursionError):
        return None
    parse: Callable[[bytes], Any] = message_class.FromString
    return parse


# -- fields: one way to read a topic's numbers, whether decoded message by message or a whole column at once -------

# CDR primitive types as numpy little-endian codes (ROS 2 ``char`` is an unsigned byte); their size is their alignment.
_CDR_PRIMITIVES = {
    "bool": "u1",
    "byte": "u1",
    "char": "u1",
    "int8": "i1",
    "uint8": "u1",
    "int16": "i2",
    "uint16": "u2",
    "int32": "i4",
    "uint32": "u4",
    "int64": "i8",
    "uint64": "u8",
    "float32": "f4",
    "float64": "f8",
}
_NODE_BASE, _NODE_NAME, _NODE_ARRAY = 1, 2, 3  # rosbags' Nodetype values (4, a sequence, has no fixed layout)


class _ObjectFields:
    """Numbers of decoded messages (rosbags, protobuf or JSON objects), by dotted path, one column at a time."""

    def __init__(self, messages: list[Any]) -> None:
        self.messages = messages
        self.n = len(messages)

    def scalar(self, path: str) -> _Float:
        get = attrgetter(path)
        return np.array([get(m) for m in self.messages], dtype=np.float64).reshape(self.n)

    def array(self, path: str, count: int) -> _Float:
        get = attrgetter(path)
        return np.array([list(get(m))[:count] for m in self.messages], dtype=np.float64).reshape(self.n, -1)

    def vector(self, path: str) -> _Float:
        """``(n, 3)`` of a vector (x, y, z) or of a 3-element array."""
        values = [attrgetter(path)(m) for m in self.messages]
        if values and hasattr(values[0], "x"):
            return np.array([(v.x, v.y, v.z) for v in values], dtype=np.float64).reshape(-1, 3)
        return np.array([list(v)[:3] for v in values], dtype=np.float64).reshape(-1, 3)

    def stamps(self, path: str) -> _Int:
        get = attrgetter(path)
        return np.array([_stamp_ns(get(m)) for m in self.messages], dtype=np.int64)


@dataclass(frozen=True)
class _Group:
    rows: _Int  # message indices
    matrix: npt.NDArray[np.uint8]  # one row of payload bytes per message
    layout: dict[str, tuple[int, str, int]]  # path -> (offset in the payload, numpy code, element count)


class _CdrFields:
    """Numbers of CDR messages read as whole columns from their bytes, never as message objects.

    A topic's messages of one length whose strings (frame ids) have the lengths of the first one's share its layout:
    every number sits at the same offset, so one ``numpy`` view of their stacked bytes gives a column. Built only when
    every message of the topic fits such a layout (:func:`_cdr_fields`); rosbags decodes the others.
    """

    def __init__(self, n: int, groups: list[_Group]) -> None:
        self.n = n
        self.groups = groups

    def array(self, path: str, count: int) -> _Float:
        out = np.full((self.n, count), np.nan)
        for group in self.groups:
            if path not in group.layout:
                raise AttributeError(path)
            offset, code, elements = group.layout[path]
            width = np.dtype(code).itemsize * elements
            values = group.matrix[:, offset : offset + width].copy().view(np.dtype("<" + code))
            out[group.rows, : min(count, elements)] = values[:, :count]
        return out

    def scalar(self, path: str) -> _Float:
        return self.array(path, 1)[:, 0]

    def vector(self, path: str) -> _Float:
        if self.groups and path in self.groups[0].layout:
            return self.array(path, 3)
        return np.column_stack([self.scalar(f"{path}.{axis}") for axis in "xyz"])

    def stamps(self, path: str) -> _Int:
        seconds = self.scalar(f"{path}.sec").astype(np.int64)
        return seconds * 1_000_000_000 + self.scalar(f"{path}.nanosec").astype(np.int64)


_Fields = _ObjectFields | _CdrFields


def _cdr_layout(
    fielddefs: Mapping[str, Any], msgtype: str, payload: bytes
) -> tuple[dict[str, tuple[int, str, int]], list[tuple[int, int]], int] | None:
    """Where each number of ``payload`` (one CDR message of ``msgtype``) sits, the (offset, length) of each string's
    length field, and where the message ends; None for a type holding a sequence (its layout varies) or bytes that do
    not fit the type. Offsets count from the payload's start (4-byte encapsulation header included); CDR aligns each
    primitive to its size, from the end of that header."""
    layout: dict[str, tuple[int, str, int]] = {}
    strings: list[tuple[int, int]] = []

    def walk(typename: str, position: int, prefix: str) -> int:
        fields = fielddefs[typename][1]
        if not fields:
            raise ValueError("an empty message is serialised with a placeholder byte")
        for name, node in fields:
            position = one(node, position, f"{prefix}{name}")
            if position > len(payload):
                raise ValueError("the type needs more bytes than the message has")
        return position

    def one(node: Any, position: int, path: str) -> int:
        kind, argument = node
        if kind == _NODE_BASE and argument[0] == "string":
            position += -position % 4
            length = int(_U32.unpack_from(payload, 4 + position)[0])
            strings.append((4 + position, length))
            return position + 4 + length
        if kind == _NODE_BASE:
            code = _CDR_PRIMITIVES[argument[0]]
            size = np.dtype(code).itemsize
            position += -position % size
            layout[path] = (4 + position, code, 1)
            return position + size
        if kind == _NODE_NAME:
            return walk(argument, position, f"{path}.")
        if kind == _NODE_ARRAY and argument[0][0] == _NODE_BASE and argument[0][1][0] in _CDR_PRIMITIVES:
            code = _CDR_PRIMITIVES[argument[0][1][0]]
            size = np.dtype(code).itemsize
            position += -position % size
            layout[path] = (4 + position, code, int(argument[1]))
            return position + size * int(argument[1])
        if kind == _NODE_ARRAY:
            if int(argument[1]) > len(payload):  # every element takes a byte at least
                raise ValueError("the type needs more bytes than the message has")
            for index in range(int(argument[1])):
                position = one(argument[0], position, f"{path}[{index}]")
            return position
        raise ValueError("a sequence has no fixed layout")

    try:
        end = 4 + walk(msgtype, 0, "")
    except (ValueError, KeyError, struct.error, RecursionError):
        return None
    # rosbags accepts at most 3 bytes of padding after the last field; so does this.
    if not end <= len(payload) <= end + 3:
        return None
    return layout, strings, end


def _cdr_fields(fielddefs: Mapping[str, Any], msgtype: str, payloads: list[bytes]) -> _CdrFields | None:
    """The topic's numbers as columns (:class:`_CdrFields`), or None when a message does not fit a shared layout."""
    lengths = np.fromiter(map(len, payloads), dtype=np.int64, count=len(payloads))
    groups: list[_Group] = []
    for length in np.unique(lengths):
        rows = np.flatnonzero(lengths == length)
        first = payloads[int(rows[0])]
        if first[:2] != b"\x00\x01":  # little-endian CDR (what every ROS 2 middleware on x86 and ARM writes)
            return None
        found = _cdr_layout(fielddefs, msgtype, first)
        if found is None:
            return None
        layout, strings, _ = found
        matrix = np.frombuffer(b"".join(payloads[int(i)] for i in rows), dtype=np.uint8).reshape(len(rows), -1)
        same = (matrix[:, 0] == 0) & (matrix[:, 1] == 1)
        for offset, string_length in strings:
            same &= matrix[:, offset : offset + 4].copy().view("<u4")[:, 0] == string_length
            if string_length:
                same &= matrix[:, offset + 3 + string_length] == 0  # CDR strings end with a NUL
        if not same.all():
            return None
        groups.append(_Group(rows, matrix, layout))
    return _CdrFields(len(payloads), groups)


# -- streams --------------------------------------------------------------------------------------------------------


@dataclass
class _Decoded:
    """One topic decoded: its numbers (and message objects, when it was decoded message by message), receive times,
    and which frame its numbers are in."""

    topic: _Topic
    fields: _Fields
    log_ns: _Int
    ned: bool

    @property
    def messages(self) -> list[Any]:
        """The message objects (text topics are always decoded message by message)."""
        if not isinstance(self.fields, _ObjectFields):
            raise TypeError("decoded as columns")
        return self.fields.messages

    @property
    def name(self) -> str:
        return self.topic.name


@dataclass
class _Streams:
    """The stream parts gathered from every topic, and which time each topic was put on."""

    parts: dict[str, list[tuple[_Int, dict[str, Any]]]] = field(default_factory=dict)
    events: EventRows = field(default_factory=EventRows)
    event_ns: list[int] = field(default_factory=list)
    header_topics: list[str] = field(default_factory=list)
    receive_topics: list[str] = field(default_factory=list)

    def add(self, stream: str, device_ns: _Int, columns: dict[str, Any]) -> None:
        self.parts.setdefault(stream, []).append((device_ns, columns))


def _stamp_ns(stamp: Any) -> int:
    """Nanoseconds of a ROS ``builtin_interfaces/Time`` (sec, nanosec), a protobuf ``Timestamp`` (seconds, nanos) or
    a Foxglove JSON time (sec, nsec); -1 (not a date) for one beyond int64 nanoseconds."""
    if hasattr(stamp, "nanosec"):
        ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    elif hasattr(stamp, "seconds"):
        ns = int(stamp.seconds) * 1_000_000_000 + int(stamp.nanos)
    else:
        ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nsec)
    return ns if 0 <= ns < _MAX_NS else -1


def _device_ns(decoded: _Decoded, stamps: str | None, streams: _Streams, report: IngestReport) -> _Int:
    """Each message's header stamp where it is a date; the bag's receive time where it is not (zero: an unstamped
    publisher; simulated time; damage) or where the type has no header, said in the report."""
    if stamps is None or not decoded.fields.n:
        streams.receive_topics.append(decoded.name)
        return decoded.log_ns
    header = decoded.fields.stamps(stamps)
    dated = header >= _MIN_UTC_NS
    if dated.all():
        streams.header_topics.append(decoded.name)
        return header
    if dated.any():
        streams.header_topics.append(decoded.name)
        report.warnings.append(
            f"{decoded.name}: {int(np.count_nonzero(~dated))} header stamps are not dates: "
            "those messages take the bag's receive time"
        )
        return np.where(dated, header, decoded.log_ns)
    if int(decoded.log_ns.min()) >= _MIN_UTC_NS:
        report.warnings.append(
            f"{decoded.name}: header stamps are not dates (zero or simulated time): the bag's receive time is used"
        )
    streams.receive_topics.append(decoded.name)
    return decoded.log_ns


_HEADER = "header.stamp"
_TIMESTAMP = "timestamp"  # Foxglove's well-known schemas


def _world_enu(vectors: _Float, ned: bool) -> _Float:
    # NED (north, east, down) -> ENU (east, north, up).
    return np.column_stack([vectors[:, 1], vectors[:, 0], -vectors[:, 2]]) if ned else vectors


def _body_flu(vectors: _Float, ned: bool) -> _Float:
    # FRD -> FLU: x stays, y and z change sign.
    return vectors * np.array([1.0, -1.0, -1.0]) if ned else vectors


def _imu(decoded: _Decoded, instance: int, streams: _Streams, report: IngestReport) -> None:
    fields = decoded.fields
    if decoded.topic.msgtype.startswith(_PX4_PREFIX):
        acc, gyr = fields.vector("accelerometer_m_s2"), fields.vector("gyro_rad")
        device = _device_ns(decoded, None, streams, report)
    else:
        acc, gyr = fields.vector("linear_acceleration"), fields.vector("angular_velocity")
        device = _device_ns(decoded, _HEADER, streams, report)
    acc, gyr = _body_flu(acc, decoded.ned), _body_flu(gyr, decoded.ned)
    columns: dict[str, Any] = {"instance": np.full(fields.n, instance, dtype=np.uint8)}
    for axis, k in (("x", 0), ("y", 1), ("z", 2)):
        columns[f"acc_{axis}"] = acc[:, k]
        columns[f"gyr_{axis}"] = gyr[:, k]
    streams.add("imu", device, columns)


@dataclass
class _Pose:
    device_ns: _Int
    roll: _Float
    pitch: _Float
    yaw: _Float
    position: _Float  # ENU
    velocity: _Float | None  # ENU


def _pose(decoded: _Decoded, streams: _Streams, report: IngestReport) -> _Pose:
    fields, msgtype = decoded.fields, decoded.topic.msgtype
    velocity: _Float | None = None
    if msgtype == "px4_msgs/msg/VehicleOdometry":
        device = _device_ns(decoded, None, streams, report)
        q = fields.array("q", 4)
        position = fields.vector("position")
        frames = np.column_stack([fields.scalar("pose_frame"), fields.scalar("velocity_frame")])
        speeds = fields.vector("velocity")
        if decoded.ned:
            roll, pitch, yaw = enu_flu_euler_from_ned_frd_quaternion(q)
            rotation = matrix_from_quaternion(q)  # FRD body to NED
            world = np.where(frames[:, 1:2] == _PX4_BODY_FRD, to_global(rotation, speeds), speeds)
            velocity = np.where(np.isin(frames[:, 1:2], (_PX4_NED, _PX4_BODY_FRD)), _world_enu(world, True), np.nan)
            position = np.where(frames[:, 0:1] == _PX4_NED, _world_enu(position, True), np.nan)
        else:
            roll, pitch, yaw = euler_from_matrix(matrix_from_quaternion(q))
            velocity = speeds
        return _Pose(device, roll, pitch, yaw, position, velocity)
    # nav_msgs/Odometry and PoseWithCovarianceStamped nest the pose once more (beside its covariance).
    nested = msgtype in ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseWithCovarianceStamped")
    pose = "pose.pose" if nested else "pose"
    device = _device_ns(decoded, _TIMESTAMP if _foxglove(msgtype) else _HEADER, streams, report)
    q = np.column_stack([fields.scalar(f"{pose}.orientation.{axis}") for axis in "wxyz"])
    position = fields.vector(f"{pose}.position")
    if decoded.ned:
        roll, pitch, yaw = enu_flu_euler_from_ned_frd_quaternion(q)
        rotation = matrix_from_quaternion(q)
    else:
        rotation = matrix_from_quaternion(q)
        roll, pitch, yaw = euler_from_matrix(rotation)
    if msgtype == "nav_msgs/msg/Odometry" or (_foxglove(msgtype) and msgtype.endswith("Odometry")):
        # Odometry velocities are in the body (child) frame; the pose's rotation takes them to the world.
        body = fields.vector("twist.twist.linear" if msgtype.startswith("nav_msgs/") else "linear_velocity")
        velocity = _world_enu(to_global(rotation, body), decoded.ned)
    return _Pose(device, roll, pitch, yaw, _world_enu(position, decoded.ned), velocity)


def _attitude(pose: _Pose, streams: _Streams) -> None:
    streams.add("attitude", pose.device_ns, {"roll": pose.roll, "pitch": pose.pitch, "yaw": pose.yaw})


def _position(pose: _Pose, twist: tuple[_Int, _Float] | None, streams: _Streams) -> None:
    velocity = pose.velocity
    if twist is not None:
        # Velocity of the nearest twist at or before each pose row (a twist before the first pose is not used).
        twist_ns, twist_enu = twist
        order = np.argsort(twist_ns, kind="stable")
        index = np.searchsorted(twist_ns[order], pose.device_ns, side="right") - 1
        matched = np.where(index[:, None] >= 0, twist_enu[order][np.clip(index, 0, None)], np.nan)
        velocity = matched if velocity is None else np.where(np.isnan(velocity), matched, velocity)
    columns: dict[str, Any] = {"pos_e": pose.position[:, 0], "pos_n": pose.position[:, 1], "pos_u": pose.position[:, 2]}
    if velocity is not None:
        columns.update(vel_e=velocity[:, 0], vel_n=velocity[:, 1], vel_u=velocity[:, 2])
    streams.add("position", pose.device_ns, columns)


def _twist(decoded: _Decoded, streams: _Streams, report: IngestReport) -> tuple[_Int, _Float]:
    device = _device_ns(decoded, _HEADER, streams, report)
    return device, _world_enu(decoded.fields.vector("twist.linear"), decoded.ned)


def _fix(decoded: _Decoded, instance: int, streams: _Streams, report: IngestReport) -> None:
    fields, msgtype, n = decoded.fields, decoded.topic.msgtype, decoded.fields.n
    columns: dict[str, Any] = {"instance": np.full(n, instance, dtype=np.uint8)}
    if msgtype == "px4_msgs/msg/VehicleGlobalPosition":
        device = _device_ns(decoded, None, streams, report)
        columns.update({name: fields.scalar(name) for name in ("lat", "lon", "alt")})
        columns.update(h_acc=fields.scalar("eph"), v_acc=fields.scalar("epv"))
        try:
            valid = fields.scalar("lat_lon_valid") != 0
        except AttributeError:  # before PX4 1.14 every published global position was valid
            valid = np.ones(n, dtype=bool)
        columns["fix_type"] = np.where(valid, 3, 0).astype(np.uint8)
    else:
        foxglove = _foxglove(msgtype)
        device = _device_ns(decoded, _TIMESTAMP if foxglove else _HEADER, streams, report)
        covariance = fields.array("position_covariance", 9)
        known = fields.scalar("position_covariance_type") > 0
        if foxglove:
            fix_type = np.full(n, 3, dtype=np.uint8)  # a LocationFix is a fix; it carries no status
        else:
            status = fields.scalar("status.status").astype(np.int64)
            fix_type = np.select([status < 0, status == 0, status <= _NAVSAT_GBAS], [0, 3, 4], 3).astype(np.uint8)
        columns.update(lat=fields.scalar("latitude"), lon=fields.scalar("longitude"), alt=fields.scalar("altitude"))
        columns["fix_type"] = fix_type
        # One sigma of the horizontal position (east and north variances together) and of the height.
        columns["h_acc"] = np.where(known, np.sqrt(np.abs(covariance[:, 0] + covariance[:, 4])), np.nan)
        columns["v_acc"] = np.where(known, np.sqrt(np.abs(covariance[:, 8])), np.nan)
        report.warnings.append(
            f"{decoded.name}: the altitude is taken as given (ROS and Foxglove fixes are above the WGS84 ellipsoid, "
            "not mean sea level)"
        )
    streams.add("gnss", device, columns)


def _log(decoded: _Decoded, streams: _Streams, report: IngestReport) -> None:
    foxglove = _foxglove(decoded.topic.msgtype)
    device = _device_ns(decoded, _TIMESTAMP if foxglove else "stamp", streams, report)
    levels = _FOXGLOVE_LEVELS if foxglove else _ROS_LEVELS
    for stamp, message in zip(device.tolist(), decoded.messages, strict=True):
        level = int(message.level)
        text = f"{message.name}: {message.msg if not foxglove else message.message}" if message.name else ""
        text = text or str(message.message if foxglove else message.msg)
        streams.events.add(stamp, "message", text, levels.get(level, level))
        streams.event_ns.append(stamp)


def _rotors(decoded: _Decoded, streams: _Streams, report: IngestReport) -> None:
    if decoded.topic.msgtype == "px4_msgs/msg/ActuatorMotors":
        device = _device_ns(decoded, None, streams, report)
        values = _PWM_MIN_US + (_PWM_MAX_US - _PWM_MIN_US) * decoded.fields.array("control", MAX_ROTORS)
        prefix = "pwm"
        report.warnings.append(
            f"{decoded.name}: normalised motor controls are written as pwm_i = {_PWM_MIN_US:g} + "
            f"{_PWM_MAX_US - _PWM_MIN_US:g} * control (PX4's default output range); unused motors (NaN) are null"
        )
    elif decoded.topic.msgtype == "mavros_msgs/msg/RCOut":
        # The autopilot's servo outputs in microseconds, channel i as motor i (as DataFlash's RCOU Ci).
        device = _device_ns(decoded, _HEADER, streams, report)
        values, prefix = _padded([m.channels for m in decoded.messages]), "pwm"
    else:  # std_msgs Float32MultiArray / Float64MultiArray mapped to rotor speeds (a sequence: decoded as messages)
        device = _device_ns(decoded, None, streams, report)
        values, prefix = _padded([m.data for m in decoded.messages]), "rpm"
    streams.add("rotors", device, {f"{prefix}_{i + 1}": values[:, i] for i in range(values.shape[1])})


def _padded(sequences: list[Any]) -> _Float:
    """The first :data:`MAX_ROTORS` values of each sequence as rows, NaN where a sequence is shorter."""
    width = min(max((len(values) for values in sequences), default=0), MAX_ROTORS)
    out = np.full((len(sequences), width), np.nan)
    for row, values in enumerate(sequences):
        kept = np.asarray(values, dtype=np.float64)[:MAX_ROTORS]
        out[row, : len(kept)] = kept
    return out


def _wind(decoded: _Decoded, streams: _Streams, report: IngestReport) -> None:
    device = _device_ns(decoded, _HEADER, streams, report)
    wind = _world_enu(decoded.fields.vector("vector"), decoded.ned)
    east, north = wind[:, 0], wind[:, 1]
    columns = {
        "wind_e": east,
        "wind_n": north,
        "wind_u": wind[:, 2],
        "speed": np.hypot(east, north),
        # Meteorological: where the air comes from, clockwise from true North.
        "direction": np.mod(np.degrees(np.arctan2(-east, -north)), 360.0),
        "status": np.zeros(len(east), dtype=np.uint8),
    }
    streams.add("wind_ref", device, columns)


# -- reading --------------------------------------------------------------------------------------------------------


def _kind(topic: _Topic, mapping: TopicMapping | None) -> str | None:
    """What ``topic`` holds (:data:`DEFAULT_KINDS`; a mapped topic may also be of :data:`_MAPPABLE_KINDS`), or None
    when it feeds no stream.

    Raises:
        ReaderOptionError: the mapping sends the topic to a stream its type cannot feed.
    """
    kind = DEFAULT_KINDS.get(topic.msgtype)
    if mapping is None:
        return kind
    kind = kind or _MAPPABLE_KINDS.get(topic.msgtype)
    if mapping.stream == "none":
        return None
    if kind is None or mapping.stream not in _KIND_STREAMS[kind]:
        offered = ", ".join(_KIND_STREAMS[kind]) if kind else "no stream"
        raise ReaderOptionError(
            f"topics mapping of {topic.name}: a {topic.msgtype or 'schemaless'} topic cannot be the "
            f"{mapping.stream!r} stream (it can be {offered}, or 'none')"
        )
    return kind


def _undecoded(topic: _Topic, report: IngestReport) -> None:
    report.warnings.append(
        f"{topic.name}: {len(topic.payloads)} messages of type {topic.msgtype or '(none)'} "
        f"({topic.encoding}) have no usable definition: kept in the archive, not decoded"
    )


def _decode(bag: _Bag, decoders: _Decoders, topic: _Topic) -> tuple[list[Any], list[int]] | None:
    decode = decoders.decoder(topic)
    report = bag.report
    if decode is None:
        _undecoded(topic, report)
        return None
    try:
        # Every message at once first: a clean topic (nearly all) pays no per-message bookkeeping.
        every = [decode(payload) for payload in topic.payloads]
        return every, list(range(len(every)))
    except Exception:  # the loop below finds which messages fail, and says so
        pass
    messages: list[Any] = []
    kept: list[int] = []
    for index, payload in enumerate(topic.payloads):
        try:
            messages.append(decode(payload))
        except Exception as err:  # the decoders raise many kinds (serde, struct, protobuf, json): all are damage
            if bag.strict:
                raise CorruptFileError(
                    bag.path,
                    f"message {index} of {topic.name} ({topic.msgtype}) does not deserialise ({type(err).__name__})",
                    hint="read without strict to drop it and keep the others",
                ) from err
            report.drop(f"undecodable {topic.name} message")
            continue
        kept.append(index)
    return messages, kept


def _extract(decoded: _Decoded, kind: str, report: IngestReport, run: Callable[[], _T]) -> _T | None:
    """Run a stream builder; a message missing a field its type should have drops the topic, with a count."""
    try:
        return run()
    except (AttributeError, TypeError, ValueError, IndexError, OverflowError) as err:
        report.warnings.append(f"{decoded.name}: not a usable {kind} topic ({type(err).__name__}: {err}); skipped")
        report.drop(f"{decoded.name} without usable fields", decoded.fields.n)
        return None


def _clock(streams: _Streams, stamps: list[_Int], report: IngestReport) -> ClockModel | None:
    firsts = [int(s.min()) for s in stamps if s.size]
    if not firsts:
        return None
    if min(firsts) < _MIN_UTC_NS:
        report.warnings.append(
            "the bag's times are not dates (simulated time?): utc_ns equals device_ns; "
            "set a clock override for this device in campaign.toml"
        )
        return None
    methods, notes = [], []
    if streams.header_topics:
        methods.append("ros-header-stamp")
        notes.append(f"header stamps of {', '.join(sorted(set(streams.header_topics)))}")
    if streams.receive_topics:
        methods.append("bag-receive-time")
        notes.append(f"receive time of {', '.join(sorted(set(streams.receive_topics)))}")
    return ClockModel(
        offset_ns=0,
        drift_ppm=0.0,
        d0_ns=min(firsts),
        uncertainty_s=_ROS_CLOCK_UNCERTAINTY_S,
        method="+".join(methods),
        confidence=0.8,
        note="; ".join(notes) + " (the recording computer's system clock, taken as UTC)",
    )


def read(path: str | Path, *, strict: bool = False, topics: Mapping[str, TopicMapping] | None = None) -> ReadResult:
    """Read a ROS 2 bag (folder or storage file) or a foreign MCAP recording into canonical streams.

    Args:
        path: a bag folder (with or without ``metadata.yaml``), a ``.mcap`` or ``.db3`` storage file, or any MCAP
            recording with ROS 2, protobuf or JSON messages.
        strict: raise on the first damage (a truncated or corrupt storage file, a message that does not
            deserialise) instead of keeping everything intact and reporting.
        topics: per-topic mappings overriding the defaults of :data:`DEFAULT_KINDS` (``campaign.toml``'s
            ``[topics]``): the stream a topic feeds (``"none"`` keeps it raw only) and its frame.

    Returns:
        Streams ``imu``, ``attitude``, ``position``, ``gnss``, ``rotors``, ``wind_ref`` and ``events`` (empty when no
        topic feeds them), the report (``records``: messages per topic), and the clock model of the recording
        computer (``None`` when its times are not dates).

    Raises:
        FormatError: not a bag, or its ``metadata.yaml`` is unreadable.
        CorruptFileError: strict mode, damaged bytes or a message that does not deserialise.
        TruncatedFileError: strict mode, a storage file ends inside a record or a listed split is missing.
        ReaderOptionError: a mapping sends a topic to a stream its type cannot feed.
    """
    path = Path(path)
    if not path.exists():
        raise FormatError(path, "no such file or folder", hint="check the path")
    metadata = path / METADATA_NAME
    info = _metadata(metadata) if path.is_dir() and metadata.is_file() else None
    files = storage_files(path, info) if path.is_dir() else [path]
    size = sum(p.stat().st_size for p in files if p.is_file())
    fmt = BAG_FORMAT
    if not path.is_dir():
        with open(path, "rb") as handle:
            head = handle.read(4096)
        if head.startswith(MCAP_MAGIC) and mcap_header(head)[0] != "ros2":
            fmt = MCAP_FORMAT
    report = IngestReport(path=str(path), format=fmt, size_bytes=size)
    bag = _read_storage(path, report, strict, info)
    mappings = dict(topics or {})
    for name in sorted(set(mappings) - {t.name for t in bag.topics.values()}):
        report.warnings.append(f"the topics mapping names {name}, which this bag does not hold")
    decoders = _Decoders(bag)
    streams = _Streams()
    by_kind: dict[str, list[tuple[_Decoded, TopicMapping | None]]] = {}
    for topic in sorted(bag.topics.values(), key=lambda t: (t.name, t.msgtype)):
        report.count(topic.name, len(topic.payloads))
        mapping = mappings.get(topic.name)
        kind = _kind(topic, mapping)
        if not topic.payloads or (mapping is not None and mapping.stream == "none"):
            continue
        if kind is None:
            if not decoders.knows(topic):
                _undecoded(topic, report)
            continue
        default_ned = topic.msgtype.startswith(_PX4_PREFIX)
        ned = default_ned if mapping is None or not mapping.frame else mapping.frame == "ned"
        log_ns = np.array(topic.log_ns, dtype=np.int64)
        store = decoders.cdr_store(topic) if topic.encoding == "cdr" and kind in _COLUMNAR_KINDS else None
        columns = _cdr_fields(store.fielddefs, topic.msgtype, topic.payloads) if store is not None else None
        if columns is not None:
            by_kind.setdefault(kind, []).append((_Decoded(topic, columns, log_ns, ned), mapping))
            continue
        decoded_messages = _decode(bag, decoders, topic)
        if decoded_messages is None:
            continue
        messages, kept = decoded_messages
        if messages:
            fields = _ObjectFields(messages)
            decoded = _Decoded(topic, fields, log_ns[np.array(kept, dtype=np.int64)], ned)
            by_kind.setdefault(kind, []).append((decoded, mapping))
    _build(by_kind, streams, report)
    return _tables(streams, report)


def _build(
    by_kind: dict[str, list[tuple[_Decoded, TopicMapping | None]]], streams: _Streams, report: IngestReport
) -> None:
    for instance, (decoded, _) in enumerate(by_kind.get("imu", [])):
        _extract(decoded, "imu", report, partial(_imu, decoded, instance, streams, report))
    for instance, (decoded, _) in enumerate(by_kind.get("fix", [])):
        _extract(decoded, "gnss", report, partial(_fix, decoded, instance, streams, report))
    for kind, builder in (("log", _log), ("motors", _rotors), ("array", _rotors), ("vector", _wind)):
        for decoded, _ in by_kind.get(kind, []):
            _extract(decoded, kind, report, partial(builder, decoded, streams, report))
    twists = by_kind.get("twist", [])
    twist = _extract(twists[0][0], "twist", report, partial(_twist, twists[0][0], streams, report)) if twists else None
    for decoded, _ in twists[1:]:
        report.warnings.append(f"{decoded.name}: another twist topic gives the velocity; not used")
    poses = by_kind.get("pose", [])
    attitude_topic = next((d for d, m in poses if m is None or m.stream in ("pose", "attitude")), None)
    explicit_position = next((d for d, m in poses if m is not None and m.stream in ("pose", "position")), None)
    position_topic = explicit_position or next((d for d, m in poses if m is None), None)
    if position_topic is not None and explicit_position is None and streams.parts.get("gnss"):
        report.warnings.append(
            f"{position_topic.name}: positions not used (the bag has GNSS, from which the warehouse derives position "
            "in the site's frame); map the topic to 'position' in campaign.toml to use them"
        )
        position_topic = None
    if twist is not None and position_topic is None:
        report.warnings.append("the twist topic's velocity is not used: no pose topic gives the position rows")
    for decoded in {id(d): d for d in (attitude_topic, position_topic) if d is not None}.values():
        pose = _extract(decoded, "pose", report, partial(_pose, decoded, streams, report))
        if pose is not None and decoded is attitude_topic:
            _attitude(pose, streams)
        if pose is not None and decoded is position_topic:
            _position(pose, twist, streams)
    for decoded, _ in poses:
        if decoded is not attitude_topic and decoded is not position_topic:
            report.warnings.append(f"{decoded.name}: another topic gives the attitude and position; not used")


def _tables(streams: _Streams, report: IngestReport) -> ReadResult:
    device_by_stream: dict[str, _Int] = {}
    columns_by_stream: dict[str, dict[str, Any]] = {}
    for stream, parts in streams.parts.items():
        device_by_stream[stream] = np.concatenate([device for device, _ in parts])
        names = dict.fromkeys(name for _, columns in parts for name in columns)
        merged: dict[str, Any] = {}
        for name in names:
            merged[name] = np.concatenate(
                [
                    np.asarray(columns[name]) if name in columns else np.full(len(device), np.nan)
                    for device, columns in parts
                ]
            )
        columns_by_stream[stream] = merged
    clock = _clock(streams, [*device_by_stream.values(), np.array(streams.event_ns, dtype=np.int64)], report)
    tables: dict[str, pa.Table] = {}
    for stream in ("imu", "attitude", "position", "gnss", "rotors", "wind_ref", "events"):
        if stream == "events":
            tables[stream] = streams.events.table(clock)
        elif stream in device_by_stream:
            tables[stream] = stream_table(stream, device_by_stream[stream], clock, columns_by_stream[stream])
        else:
            tables[stream] = empty_table(stream)
    return ReadResult(streams=drop_out_of_range(tables, report), report=report, clock=clock)
