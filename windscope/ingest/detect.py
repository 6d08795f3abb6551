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
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from windscope.errors import UnknownFormatError
from windscope.ingest.common import MAPPING_SUFFIX, MAX_UTC_US, MIN_UTC_US
from windscope.ingest.dataflash import FMT_ID, HEADER
from windscope.ingest.registry import READERS, call_reader
from windscope.ingest.report import ReadResult
from windscope.ingest.rpmlog import BANNER, RTC_START, STAMP_COLUMN
from windscope.ingest.ubx import fletcher8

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


def _is_mapping(path: Path, head: bytes) -> bool:
    try:
        config = tomllib.loads(head.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False
    return path.stat().st_size <= _HEAD_BYTES and "file" in config and "stream" in config


def detect(path: str | Path) -> str:
    """The format of a raw file, from its first bytes.

    Args:
        path: any raw log file.

    Returns:
        One of ``"dataflash"``, ``"ulog"``, ``"tlog"``, ``"ubx"``, ``"gill"``, ``"rpm"``, ``"mapped-csv"``.

    Raises:
        UnknownFormatError: no rule matches; the message shows the first bytes.
    """
    path = Path(path)
    with open(path, "rb") as handle:
        head = handle.read(_HEAD_BYTES)
    size = path.stat().st_size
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
    if _is_mapping(path, head) or path.with_name(path.name + MAPPING_SUFFIX).is_file():
        return "mapped-csv"
    shown = head[:16]
    text = shown.decode("ascii", errors="replace").encode("unicode_escape").decode()
    raise UnknownFormatError(
        path,
        f"unrecognised content; first bytes {shown.hex(' ') or '(empty file)'} ({text!r})",
        offset=0,
        hint=f"supported formats: {', '.join(FORMATS)}; for other CSVs write a {MAPPING_SUFFIX} mapping",
    )


def read_any(path: str | Path, *, strict: bool = False, **options: Any) -> ReadResult:
    """Detect the format of ``path`` and read it with its reader.

    Args:
        path: any raw log file.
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
    path: str | Path, *, strict: bool = False, north_offset_deg: float = 0.0, timezone: str = "UTC"
) -> ReadResult:
    """Read one raw file of a campaign, giving its reader the campaign facts its format needs.

    A Gill log gets its station's ``north_offset_deg`` and the campaign's ``timezone`` (for stamps without a
    UTC offset), a mapped CSV the ``timezone``; the binary formats carry their own time and frames. A station
    offset that the file's reader cannot apply is not dropped silently: the report warns.

    Args:
        path: a raw log file of the campaign.
        strict: passed to the reader.
        north_offset_deg: the station's ``north_offset_deg`` when the file is a station's log.
        timezone: the campaign's declared zone (``site.timezone`` in ``campaign.toml``).

    Returns:
        The reader's :class:`ReadResult`.
    """
    entry = READERS[detect(path)]
    facts: dict[str, Any] = {"north_offset_deg": north_offset_deg, "timezone": timezone}
    result = call_reader(
        entry, path, strict=strict, options={key: value for key, value in facts.items() if key in entry.campaign_facts}
    )
    if north_offset_deg and "north_offset_deg" not in entry.campaign_facts:
        result.report.warnings.append(
            f"the station's north_offset_deg ({north_offset_deg:g}) is not applied to a {entry.format} file: "
            "its wind is taken as given (east and north)"
        )
    return result
