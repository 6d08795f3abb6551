"""Which reader a raw file needs, decided by its content (never its name), and a front door to them all.

Rules, checked in this order on the first few KiB:

- ``ulog``: the ULog magic ``ULog 01 12 35``.
- ``dataflash``: ``A3 95 80``, the header of the first FMT record.
- ``tlog``: an 8-byte big-endian microsecond stamp of a date in 2000-2100 followed by a MAVLink packet
  marker (``FE`` or ``FD``), and the packet's length leading to another such record (or the file's end).
- ``ubx``: a ``B5 62`` frame whose Fletcher checksum is right (NMEA text may come first).
- ``rpm``: the windscope rotor-speed logger's CSV (its ``#`` banner, ``rtc_start`` or a ``millis,rpm_1`` header).
- ``gill``: Gill anemometer lines: ``STX ... ETX`` with two hex digits, ``Q,`` sentences, or ``$IIMWV``.
- ``mapped-csv``: a TOML mapping file (with ``file`` and ``stream`` keys), or a file with a sibling
  ``<name>.mapping.toml``.
- ``rosbag2``: a ROS 2 bag: a folder with a ``metadata.yaml`` or rosbag2 storage files, an MCAP file of profile
  ``ros2``, or an SQLite3 file with rosbag2's ``topics`` and ``messages`` tables.
- ``mcap``: any other MCAP recording (Foxglove, protobuf or JSON channels), except windscope's own archives and
  exports (header library ``windscope``), which are not raw logs.

A folder is a raw log only when it is a bag; these rules are checked before the others.
"""

from __future__ import annotations

import re
import sqlite3
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from windscope.errors import UnknownFormatError
from windscope.ingest.common import MAPPING_SUFFIX, MAX_UTC_US, MIN_UTC_US, RawSource
from windscope.ingest.dataflash import FMT_ID, HEADER
from windscope.ingest.mapped_source import is_bundle, is_mapping_text
from windscope.ingest.registry import READERS, call_reader
from windscope.ingest.report import ReadResult
from windscope.ingest.rosbag import BAG_FORMAT, MCAP_FORMAT, MCAP_MAGIC, SQLITE_MAGIC, is_bag_folder, mcap_header
from windscope.ingest.rpmlog import BANNER, RTC_START, STAMP_COLUMN
from windscope.ingest.ubx import fletcher8
from windscope.schemas.manifest import TopicMapping

__all__ = ["FORMATS", "detect", "read_any", "read_campaign_file"]

FORMATS = tuple(READERS)

_HEAD_BYTES = 4096
_GILL_LINE = re.compile(rb"\x02[^\x02\x03\r\n]*\x03[0-9A-Fa-f]{2}|(?:^|[\s,;])Q,[+\-\d]|\$IIMWV,", re.MULTILINE)
_RPM_MARKERS = (BANNER.encode(), RTC_START.encode())
_RPM_HEADER = re.compile(rf"^{STAMP_COLUMN},rpm_1".encode(), re.MULTILINE)


def _tlog_record_end(head: bytes, pos: int) -> int | None:
    if pos + 10 > len(head):
        return None
    stamp = int.from_bytes(head[pos : pos + 8], "big")
    if not MIN_UTC_US <= stamp < MAX_UTC_US:
        return None
    marker, length = head[pos + 8], head[pos + 9]
    if marker == 0xFE:
        return pos + 8 + 6 + length + 2
    if marker == 0xFD:
        signed = pos + 10 < len(head) and head[pos + 10] & 0x01
        return pos + 8 + 10 + length + 2 + (13 if signed else 0)
    return None


def _is_tlog(head: bytes, size: int) -> bool:
    end = _tlog_record_end(head, 0)
    if end is None:
        return False
    if end >= size:
        return end == size
    if end + 10 > len(head):
        return True  # the second record lies beyond what was read: one well-formed record is the evidence
    return _tlog_record_end(head, end) is not None


def _has_ubx_frame(head: bytes) -> bool:
    start = head.find(b"\xb5\x62")
    while start >= 0 and start + 8 <= len(head):
        length = int.from_bytes(head[start + 4 : start + 6], "little")
        end = start + 6 + length + 2
        if end <= len(head):
            ck_a, ck_b = fletcher8(np.frombuffer(head[start + 2 : end - 2], dtype=np.uint8)[None, :])
            if head[end - 2] == ck_a[0] and head[end - 1] == ck_b[0]:
                return True
        start = head.find(b"\xb5\x62", start + 2)
    return False


def _folder_format(folder: Path) -> str:
    if is_bag_folder(folder):
        return BAG_FORMAT
    raise UnknownFormatError(
        folder,
        "a folder, not a raw log (no metadata.yaml and no rosbag2 storage file in it)",
        hint="give the raw files, or the folder of a ROS 2 bag",
    )


def _storage_format(path: Path, head: bytes) -> str:
    """``rosbag2`` or ``mcap`` for MCAP and SQLite3 content, refusing windscope's own MCAP and other databases."""
    if head.startswith(MCAP_MAGIC):
        profile, library = mcap_header(head)
        if library == "windscope":
            raise UnknownFormatError(
                path,
                "a windscope archive or export (MCAP written by windscope), not a raw log",
                offset=0,
                hint="ingest the raw files it holds as attachments, or open it in Foxglove or rerun",
            )
        return BAG_FORMAT if profile == "ros2" else MCAP_FORMAT
    try:
        with sqlite3.connect(f"file:{path}?immutable=1", uri=True) as database:
            tables = {row[0] for row in database.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    except sqlite3.Error:
        tables = set()
    if {"topics", "messages"} <= tables:
        return BAG_FORMAT
    raise UnknownFormatError(
        path, "an SQLite database without rosbag2's topics and messages tables", offset=0, hint="not a ROS 2 bag"
    )


def detect(path: str | Path | RawSource) -> str:
    """The format of a raw file, from its first bytes.

    Args:
        path: any raw log file, or a :class:`~windscope.ingest.common.RawSource` (its bytes are looked at, not
            the file; only a sibling mapping file is looked for beside its path).

    Returns:
        One of ``"dataflash"``, ``"ulog"``, ``"tlog"``, ``"ubx"``, ``"gill"``, ``"rpm"``, ``"mapped-csv"``,
        ``"rosbag2"``, ``"mcap"``.

    Raises:
        UnknownFormatError: no rule matches; the message shows the first bytes.
    """
    folder = path.path if isinstance(path, RawSource) else Path(path)
    if folder.is_dir():
        return _folder_format(folder)
    if isinstance(path, RawSource):
        if is_bundle(path.data):
            return "mapped-csv"
        head, size, path = path.data[:_HEAD_BYTES], len(path.data), path.path
    else:
        path = Path(path)
        with open(path, "rb") as handle:
            head = handle.read(_HEAD_BYTES)
        size = path.stat().st_size
    if head.startswith((MCAP_MAGIC, SQLITE_MAGIC)):
        return _storage_format(path, head)
    if head.startswith(b"ULog\x01\x12\x35"):
        return "ulog"
    if head.startswith(HEADER + bytes([FMT_ID])):
        return "dataflash"
    if _is_tlog(head, size):
        return "tlog"
    if _has_ubx_frame(head):
        return "ubx"
    if any(marker in head for marker in _RPM_MARKERS) or _RPM_HEADER.search(head):
        return "rpm"
    if _GILL_LINE.search(head):
        return "gill"
    if is_mapping_text(head, size) or path.with_name(path.name + MAPPING_SUFFIX).is_file():
        return "mapped-csv"
    shown = head[:16]
    text = shown.decode("ascii", errors="replace").encode("unicode_escape").decode()
    raise UnknownFormatError(
        path,
        f"unrecognised content; first bytes {shown.hex(' ') or '(empty file)'} ({text!r})",
        offset=0,
        hint=f"supported formats: {', '.join(FORMATS)}; for other CSVs write a {MAPPING_SUFFIX} mapping",
    )


def read_any(path: str | Path | RawSource, *, strict: bool = False, **options: Any) -> ReadResult:
    """Detect the format of ``path`` and read it with its reader.

    Args:
        path: any raw log file, or a :class:`~windscope.ingest.common.RawSource` holding its bytes (readers that
            take bytes then read nothing from disk).
        strict: passed to the reader: raise on the first damage.
        **options: options of the chosen reader (``north_offset_deg``, ``rate_hz`` or ``timezone`` for Gill,
            ``timezone`` for a mapped CSV; :data:`~windscope.ingest.registry.READERS` lists them).

    Returns:
        The reader's :class:`ReadResult`.

    Raises:
        ReaderOptionError: an option the chosen reader does not take (named, with the reader).
        UnknownFormatError: no reader recognises the content.
    """
    return call_reader(READERS[detect(path)], path, strict=strict, options=options)


def read_campaign_file(
    path: str | Path | RawSource,
    *,
    strict: bool = False,
    north_offset_deg: float = 0.0,
    timezone: str = "UTC",
    topics: Mapping[str, TopicMapping] | None = None,
) -> ReadResult:
    """Read one raw file of a campaign, giving its reader the campaign facts its format needs.

    A Gill log gets its station's ``north_offset_deg`` and the campaign's ``timezone`` (for stamps without a
    UTC offset), a mapped CSV the ``timezone``, a ROS 2 bag or MCAP recording the campaign's ``topics`` mapping; the
    other binary formats carry their own time and frames. A station
    offset that the file's reader cannot apply is not dropped silently: the report warns.

    Args:
        path: a raw log file of the campaign, or a :class:`~windscope.ingest.common.RawSource` holding its bytes.
        strict: passed to the reader.
        north_offset_deg: the station's ``north_offset_deg`` when the file is a station's log.
        timezone: the campaign's declared zone (``site.timezone`` in ``campaign.toml``).
        topics: the campaign's per-topic mapping (``[topics]`` in ``campaign.toml``) for bags and MCAP recordings.

    Returns:
        The reader's :class:`ReadResult`.
    """
    entry = READERS[detect(path)]
    facts: dict[str, Any] = {"north_offset_deg": north_offset_deg, "timezone": timezone, "topics": topics}
    result = call_reader(
        entry, path, strict=strict, options={key: value for key, value in facts.items() if key in entry.campaign_facts}
    )
    if north_offset_deg and "north_offset_deg" not in entry.campaign_facts:
        result.report.warnings.append(
            f"the station's north_offset_deg ({north_offset_deg:g}) is not applied to a {entry.format} file: "
            "its wind is taken as given (east and north)"
        )
    return result
