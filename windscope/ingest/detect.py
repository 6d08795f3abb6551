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

import importlib
import inspect
import re
import tomllib
from pathlib import Path
from typing import Any

from windscope.errors import UnknownFormatError
from windscope.ingest.mapped import MAPPING_SUFFIX
from windscope.ingest.report import ReadResult

__all__ = ["FORMATS", "READER_MODULES", "detect", "read_any"]

READER_MODULES = {
    "dataflash": "dataflash",
    "ulog": "ulog",
    "tlog": "tlog",
    "ubx": "ubx",
    "gill": "gill",
    "rpm": "rpmlog",
    "mapped-csv": "mapped",
}
FORMATS = tuple(READER_MODULES)

_HEAD_BYTES = 4096
_MIN_STAMP_US = 946_684_800_000_000
_MAX_STAMP_US = 4_102_444_800_000_000
_GILL_LINE = re.compile(rb"\x02[^\x02\x03\r\n]*\x03[0-9A-Fa-f]{2}|(?:^|[\s,;])Q,[+\-\d]|\$IIMWV,", re.MULTILINE)
_RPM_MARKERS = (b"# windscope rotor-speed logger", b"rtc_start")
_RPM_HEADER = re.compile(rb"^millis,rpm_1", re.MULTILINE)


def _tlog_record_end(head: bytes, pos: int) -> int | None:
    if pos + 10 > len(head):
        return None
    stamp = int.from_bytes(head[pos : pos + 8], "big")
    if not _MIN_STAMP_US <= stamp < _MAX_STAMP_US:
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
            ck_a = ck_b = 0
            for byte in head[start + 2 : end - 2]:
                ck_a = (ck_a + byte) & 0xFF
                ck_b = (ck_b + ck_a) & 0xFF
            if head[end - 2] == ck_a and head[end - 1] == ck_b:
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
    if head.startswith(b"\xa3\x95\x80"):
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
        **options: reader options (e.g. ``north_offset_deg`` for Gill); those the chosen reader does
            not accept are ignored, so one set of options can be passed for a whole campaign.

    Returns:
        The reader's :class:`ReadResult`.
    """
    module = importlib.import_module(f"windscope.ingest.{READER_MODULES[detect(path)]}")
    reader = module.read
    accepted = inspect.signature(reader).parameters
    kwargs = {key: value for key, value in options.items() if key in accepted}
    result: ReadResult = reader(path, strict=strict, **kwargs)
    return result
