"""Facts and small helpers that several readers share, each written once.

- :func:`read_source` opens every reader that takes the whole file at once: the bytes, or a
  :class:`~windscope.errors.FormatError` naming the file (:func:`unreadable` builds that error for readers
  that stream the file themselves).
- :data:`FIX_TYPE_TO_CANONICAL`: MAVLink ``GPS_FIX_TYPE`` (tlog, PX4) to the canonical ``fix_type``.
- Time stamp bounds: :data:`MIN_UTC_US` and :data:`MAX_UTC_US` bracket the stamps a logging computer can
  write (2000-01-01 to 2100-01-01), :data:`MAX_DEVICE_US` is the largest microsecond stamp that still fits int64
  nanoseconds; beyond them only damaged bytes produce a "time".
- Text logs: :func:`split_lines`, :func:`drop_by_reason`, :func:`last_line_cut`, :func:`string_buffers`;
  checksums: :data:`HEX_DIGITS`, :func:`xor_of`.
- :data:`MAPPING_SUFFIX`: how a CSV's mapping file is named (``<csv name>.mapping.toml``), which both the mapped
  CSV reader and format detection look for.
- :data:`Progress`, the callback long operations report progress through.
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pyarrow as pa

from windscope.errors import FormatError, TruncatedFileError
from windscope.ingest.report import IngestReport

__all__ = [
    "FIX_TYPE_TO_CANONICAL",
    "HEX_DIGITS",
    "MAPPING_SUFFIX",
    "MAX_DEVICE_US",
    "MAX_UTC_US",
    "MIN_UTC_US",
    "Progress",
    "drop_by_reason",
    "last_line_cut",
    "read_source",
    "split_lines",
    "string_buffers",
    "unreadable",
    "xor_of",
]

#: A progress callback: called with one human-readable line per step.
Progress = Callable[[str], None]

MAPPING_SUFFIX = ".mapping.toml"

# MAVLink GPS_FIX_TYPE: 0 no GPS, 1 no fix, 2 2D, 3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed, 7 static (a 3-D fix
# held fixed), 8 PPP (a corrected solution, closest to DGNSS). Index with the clipped fix type.
FIX_TYPE_TO_CANONICAL = np.array([0, 0, 2, 3, 4, 5, 6, 3, 4], dtype=np.uint8)

MIN_UTC_US = 946_684_800_000_000  # 2000-01-01T00:00:00Z
MAX_UTC_US = 4_102_444_800_000_000  # 2100-01-01T00:00:00Z
MAX_DEVICE_US = int(np.iinfo(np.int64).max // 1000)

# Value of each byte as a hexadecimal digit (either case), -256 for any other byte: a two-digit value built as
# 16 * high + low is negative whenever either byte is not a digit.
HEX_DIGITS = np.full(256, -256, dtype=np.int64)
for _value, _digit in enumerate("0123456789ABCDEF"):
    HEX_DIGITS[ord(_digit)] = HEX_DIGITS[ord(_digit.lower())] = _value


def unreadable(path: Path, err: OSError) -> FormatError:
    """The error for a raw file the operating system will not give us (missing, a folder, no permission)."""
    return FormatError(path, f"cannot read the file: {err.strerror or err}", hint="check the path")


def read_source(path: str | Path) -> tuple[Path, bytes]:
    """The path as a :class:`~pathlib.Path` and the file's bytes.

    Raises:
        FormatError: the file cannot be read.
    """
    source = Path(path)
    try:
        return source, source.read_bytes()
    except OSError as err:
        raise unreadable(source, err) from err


def split_lines(data: bytes) -> tuple[list[str], bool]:
    """The lines of a text log and whether its last line ended with a newline.

    latin-1 maps every byte to one character, so damaged bytes never stop the decode; they fail the parse of
    their own line. A trailing CR stays on its line (the line patterns allow it).
    """
    lines = data.decode("latin-1").split("\n")
    ends_with_newline = lines[-1] == ""
    if ends_with_newline:
        lines.pop()
    return lines, ends_with_newline


def last_line_cut(path: Path, line: int) -> TruncatedFileError:
    """The strict readers' error for a text log whose last line has no newline (it may have lost characters)."""
    return TruncatedFileError(
        path, "the last line is cut off", line=line, hint="read without strict=True to keep the complete lines"
    )


def drop_by_reason(report: IngestReport, reasons: npt.NDArray[np.object_]) -> None:
    """Count the lines dropped for each reason (``""`` keeps a line) in ``report.dropped``."""
    # Counted from the object array itself: a fixed-width unicode copy would take 4 bytes per character of the
    # longest reason for every dropped line, and a hostile file can drop every line.
    for reason, count in sorted(collections.Counter(reasons[reasons != ""].tolist()).items()):
        report.drop(str(reason), count)


def string_buffers(strings: pa.Array) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.int64]]:
    """The bytes and the (n + 1) offsets into them of a string array, without building Python strings.

    Null entries are empty.
    """
    large = strings.cast(pa.large_string())
    _, offsets_buffer, data_buffer = large.buffers()
    offsets = np.frombuffer(offsets_buffer, dtype=np.int64)[large.offset : large.offset + len(large) + 1]
    data = np.frombuffer(data_buffer, dtype=np.uint8) if data_buffer is not None else np.zeros(0, dtype=np.uint8)
    return data[offsets[0] : offsets[-1]], offsets - offsets[0]


def xor_of(data: npt.NDArray[np.uint8], offsets: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """XOR of the bytes of each segment ``data[offsets[k]:offsets[k + 1]]``, the NMEA and Gill checksum rule.

    Empty segments give -1, which no checksum can match.
    """
    result = np.full(len(offsets) - 1, -1, dtype=np.int64)
    nonempty = offsets[1:] > offsets[:-1]
    if np.any(nonempty):
        # A trailing zero keeps every start a valid index (empty segments at the end start at len(data)) and
        # leaves each XOR unchanged.
        padded = np.concatenate([data, np.zeros(1, dtype=np.uint8)])
        reduced = np.bitwise_xor.reduceat(padded, offsets[:-1])
        result[nonempty] = reduced[nonempty]
    return result
