"""Facts and small helpers that several readers share, each written once.

- :func:`read_source` opens every reader that takes the whole file at once: the bytes, or a
  :class:`~windscope.errors.FormatError` naming the file (:func:`unreadable` builds that error for readers
  that stream the file themselves). Those readers also take a :class:`RawSource`, a file whose bytes were
  already read (an ingest reads and hashes each raw file once and hands its bytes on), and then read nothing.
- :data:`FIX_TYPE_TO_CANONICAL`: MAVLink ``GPS_FIX_TYPE`` (tlog, PX4) to the canonical ``fix_type``.
- Time stamp bounds: :data:`MIN_UTC_US` and :data:`MAX_UTC_US` bracket the stamps a logging computer can
  write (2000-01-01 to 2100-01-01), :data:`MAX_DEVICE_US` is the largest microsecond stamp that still fits int64
  nanoseconds; beyond them only damaged bytes produce a "time".
- Text logs: :func:`line_blocks` (the lines as Arrow strings, a block at a time), :func:`line_at`,
  :func:`ends_with_newline`, :func:`last_line_cut`, :func:`string_buffers`;
  checksums: :data:`HEX_DIGITS`, :func:`xor_of`.
- :data:`MAPPING_SUFFIX`: how a CSV's mapping file is named (``<csv name>.mapping.toml``), which both the mapped
  CSV reader and format detection look for.
- :data:`Progress`, the callback long operations report progress through.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pyarrow as pa

from windscope.errors import FormatError, TruncatedFileError

__all__ = [
    "BLOCK_BYTES",
    "BLOCK_LINES",
    "FIX_TYPE_TO_CANONICAL",
    "HEX_DIGITS",
    "MAPPING_SUFFIX",
    "MAX_DEVICE_US",
    "MAX_UTC_US",
    "MIN_UTC_US",
    "NOT_ASCII",
    "LineBlock",
    "Progress",
    "RawSource",
    "Source",
    "block_end",
    "ends_with_newline",
    "last_line_cut",
    "line_at",
    "line_blocks",
    "read_source",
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


@dataclass(frozen=True)
class RawSource:
    """A raw file already read: its path (named in messages and reports) and its bytes.

    Shown as its path, so a reader's message names the file whichever form it was given.
    """

    path: Path
    data: bytes

    def __str__(self) -> str:
        return str(self.path)


#: What a reader that takes the whole file at once reads: a path, or a file already read.
Source = str | Path | RawSource


def read_source(path: Source) -> tuple[Path, bytes]:
    """The path as a :class:`~pathlib.Path` and the file's bytes (a :class:`RawSource`'s own, without reading).

    Raises:
        FormatError: the file cannot be read.
    """
    if isinstance(path, RawSource):
        return path.path, path.data
    source = Path(path)
    try:
        return source, source.read_bytes()
    except OSError as err:
        raise unreadable(source, err) from err


@dataclass(frozen=True)
class LineBlock:
    """A run of whole lines of a text log, as Arrow strings over a copy of their bytes (no Python string per line).

    ``text[k]`` is line ``first_line + k`` (1-based) without its newline; a trailing CR stays on its line (the line
    patterns allow it). Bytes outside ASCII are read as :data:`NOT_ASCII` (the text logs are ASCII, so such a byte
    fails the parse of its own line and never stops the decode); ``starts[k]`` is the byte offset of the line in
    the file, for messages (:func:`line_at` gives the line as it stands).
    """

    first_line: int
    starts: npt.NDArray[np.int64]
    text: pa.LargeStringArray


#: What a byte outside ASCII reads as in a :class:`LineBlock`: ASCII's own SUB(stitute) character.
NOT_ASCII = 0x1A
#: About how many bytes of lines a :class:`LineBlock` holds (a single longer line is a block of its own), and at
#: most how many lines: per-line arrays cost the same for a line of 2 bytes as for one of 80.
BLOCK_BYTES = 1 << 20
BLOCK_LINES = 1 << 15
_NEWLINE = ord("\n")


def block_end(data: bytes, start: int, block_bytes: int = BLOCK_BYTES, block_lines: int = BLOCK_LINES) -> int:
    """Where a block of whole lines that begins at byte ``start`` ends (exclusive): after about ``block_bytes``
    bytes or ``block_lines`` lines, whichever comes first, or at the end of the file."""
    newline = data.find(b"\n", min(start + block_bytes, len(data)) - 1)
    end = len(data) if newline < 0 else newline + 1
    if end - start > block_lines:
        chunk = np.frombuffer(data, dtype=np.uint8, count=end - start, offset=start)
        newlines = np.flatnonzero(chunk == _NEWLINE)
        if len(newlines) > block_lines:
            end = start + int(newlines[block_lines - 1]) + 1
    return end


def line_blocks(data: bytes, block_bytes: int = BLOCK_BYTES, block_lines: int = BLOCK_LINES) -> Iterator[LineBlock]:
    """The lines of a text log in blocks of about ``block_bytes``, at most ``block_lines`` lines (see
    :func:`block_end`), in file order.

    A reader that keeps per block only what it needs holds about one block's worth of per-line arrays at a time,
    whatever the number of lines. A last line without its newline is a line (see :func:`ends_with_newline`); an
    empty file has none.
    """
    buffer = np.frombuffer(data, dtype=np.uint8)
    start, first_line = 0, 1
    while start < len(data):
        end = block_end(data, start, block_bytes, block_lines)
        chunk = buffer[start:end]
        newlines = np.flatnonzero(chunk == _NEWLINE)
        ends = newlines if end < len(data) or data[-1] == _NEWLINE else np.append(newlines, len(chunk))
        count = len(ends)
        starts = np.empty(count, dtype=np.int64)
        starts[0], starts[1:] = 0, ends[:-1] + 1
        # Without its newlines, line k of the chunk starts k bytes earlier.
        offsets = np.empty(count + 1, dtype=np.int64)
        offsets[:-1] = starts - np.arange(count)
        offsets[-1] = ends[-1] - (count - 1)
        text = chunk[chunk != _NEWLINE]
        text[text >= 0x80] = NOT_ASCII
        array = pa.LargeStringArray.from_buffers(count, pa.py_buffer(offsets), pa.py_buffer(text))
        yield LineBlock(first_line, starts + start, array)
        start, first_line = end, first_line + count


def ends_with_newline(data: bytes) -> bool:
    """Whether the last line of a text log ended with its newline (an empty file has no cut line)."""
    return not data or data[-1] == _NEWLINE


def line_at(data: bytes, start: int) -> str:
    """The line that starts at byte ``start``, as it stands (latin-1 maps every byte to one character)."""
    end = data.find(b"\n", start)
    return data[start : len(data) if end < 0 else end].decode("latin-1")


def last_line_cut(path: Path, line: int) -> TruncatedFileError:
    """The strict readers' error for a text log whose last line has no newline (it may have lost characters)."""
    return TruncatedFileError(
        path, "the last line is cut off", line=line, hint="read without strict=True to keep the complete lines"
    )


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
