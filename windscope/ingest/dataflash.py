"""ArduPilot DataFlash (``.bin``) logs: an exact, columnar decoder and the canonical streams.

:func:`read_messages` returns one Arrow table per message type keyed like pymavlink's ``DFReader`` (the name, or
``NAME[i]`` when FMTU marks an instance field with ``#``), with pymavlink's values: c/C/e/E divided by 100, L by
1e7, nothing else; strings decoded as pymavlink does (UTF-8, else ISO-8859-1, cut at the first NUL).

How records are found, without decoding message by message:

1. Every ``A3 95`` pair is a header candidate (one vectorised scan). FMT candidates (id 128) are parsed and
   validated; as in pymavlink, which indexes every FMT before streaming, all of them are known from the start.
2. Each candidate of a known id points at its successor ``offset + Length``. The record chain from the start
   of the file follows those pointers; long stretches where the successor is simply the next candidate are
   taken at once, so Python only steps at the rare false candidates inside payloads and at damage.
3. Where a successor is missing the bytes are corrupt: like pymavlink, reading resumes at the first header of
   a known id at or after the expected position. A record running past the end of the file ends the read.
4. Each type's records are gathered through a sliding-window view and reinterpreted with one packed
   structured dtype, giving whole columns.
"""

from __future__ import annotations

import array
import itertools
import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa

from windscope.errors import CorruptFileError, TruncatedFileError
from windscope.ingest.clock import ClockModel
from windscope.ingest.common import MAX_DEVICE_US, RawSource, read_source
from windscope.ingest.gpstime import SECONDS_PER_WEEK, gps_to_utc_ns
from windscope.ingest.report import IngestReport, ReadResult
from windscope.ingest.tables import drop_out_of_range, stream_table
from windscope.physics import enu_flu_euler_from_ned_frd
from windscope.schemas import arrowcols
from windscope.schemas.streams import MAX_ROTORS, reader_schema

__all__ = [
    "COPTER_MODE_NAMES",
    "FMT_FORMAT",
    "FMT_ID",
    "FMT_LABELS",
    "FMT_LENGTH",
    "FORMAT_CHARS",
    "HEADER",
    "FormatChar",
    "read",
    "read_messages",
    "read_messages_with_report",
]

HEADER = b"\xa3\x95"
FMT_ID = 128
FMT_LENGTH = 89
FMT_FORMAT = "BBnNZ"
FMT_LABELS = ("Type", "Length", "Name", "Format", "Columns")
_SCAN_BLOCK = 1 << 20  # bytes per block of the header scan: bounds its temporaries on hostile files
_CHAIN_BLOCK = 1 << 17  # candidates per block of the record-chain arrays, for the same reason


@dataclass(frozen=True)
class FormatChar:
    """What one DataFlash format character stores: ``count`` little-endian ``element`` values, and the divisor
    pymavlink applies to them (``None``: the raw value is the value)."""

    element: str
    count: int = 1
    divisor: float | None = None

    @property
    def dtype(self) -> np.dtype[Any]:
        """The numpy type of the whole field (a sub-array for ``count`` > 1)."""
        return np.dtype((self.element, (self.count,))) if self.count > 1 else np.dtype(self.element)


# pymavlink divides by 1/mult rather than multiplying by mult; the quotient must be bit-identical to its own.
_DIV_100 = 1 / 0.01
_DIV_1E7 = 1 / 1.0e-7

#: Every format character (AP_Logger LogStructure.h, plus pymavlink's ``g``): shared with the simulator's writer.
FORMAT_CHARS: dict[str, FormatChar] = {
    "a": FormatChar("<i2", count=32),
    "b": FormatChar("i1"),
    "B": FormatChar("u1"),
    "g": FormatChar("<f2"),
    "h": FormatChar("<i2"),
    "H": FormatChar("<u2"),
    "i": FormatChar("<i4"),
    "I": FormatChar("<u4"),
    "f": FormatChar("<f4"),
    "d": FormatChar("<f8"),
    "n": FormatChar("S4"),
    "N": FormatChar("S16"),
    "Z": FormatChar("S64"),
    "c": FormatChar("<i2", divisor=_DIV_100),
    "C": FormatChar("<u2", divisor=_DIV_100),
    "e": FormatChar("<i4", divisor=_DIV_100),
    "E": FormatChar("<u4", divisor=_DIV_100),
    "L": FormatChar("<i4", divisor=_DIV_1E7),
    "M": FormatChar("i1"),
    "q": FormatChar("<i8"),
    "Q": FormatChar("<u8"),
}

COPTER_MODE_NAMES: dict[int, str] = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    11: "DRIFT",
    13: "SPORT",
    14: "FLIP",
    15: "AUTOTUNE",
    16: "POSHOLD",
    17: "BRAKE",
    18: "THROW",
    19: "AVOID_ADSB",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
    22: "FLOWHOLD",
    23: "FOLLOW",
    24: "ZIGZAG",
    25: "SYSTEMID",
    26: "AUTOROTATE",
    27: "AUTO_RTL",
    28: "TURTLE",
}


@dataclass(frozen=True)
class _Format:
    type_id: int
    name: str
    format: str
    columns: tuple[str, ...]
    length: int

    @property
    def record_dtype(self) -> np.dtype[np.void]:
        fields = [("_hdr", "S3"), *((f"f{i}", FORMAT_CHARS[c].dtype) for i, c in enumerate(self.format))]
        return np.dtype(fields)


_FMT_FORMAT = _Format(FMT_ID, "FMT", FMT_FORMAT, FMT_LABELS, FMT_LENGTH)


def _text(raw: bytes) -> str:
    """pymavlink's string rule: UTF-8, else ISO-8859-1, then cut at the first NUL."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("ISO-8859-1")
    nul = text.find("\0")
    return text if nul < 0 else text[:nul]


def _struct_size(format: str) -> int | None:
    if any(c not in FORMAT_CHARS for c in format):
        return None
    return sum(FORMAT_CHARS[c].dtype.itemsize for c in format)


_Offsets = npt.NDArray[np.signedinteger[Any]]


@dataclass
class _Scan:
    """Record offsets and ids in file order, plus what was skipped."""

    offsets: _Offsets
    ids: npt.NDArray[np.uint8]
    formats: dict[int, _Format]


def _header_candidates(buf: npt.NDArray[np.uint8], dtype: type[np.signedinteger[Any]]) -> _Offsets:
    """Offsets of every A3 95 pair with a third byte after it, scanned in blocks to bound temporaries.

    Two passes (count, then fill) give the result its exact size at once: a hostile file can make every second
    byte a candidate, and gathering blocks then concatenating them would hold the offsets twice.
    """
    n = len(buf)
    starts = range(0, max(n - 2, 0), _SCAN_BLOCK)

    def block(lo: int) -> npt.NDArray[np.intp]:
        first = np.flatnonzero(buf[lo : min(lo + _SCAN_BLOCK, n - 2)] == HEADER[0]) + lo
        pairs: npt.NDArray[np.intp] = first[buf[first + 1] == HEADER[1]]
        return pairs

    found = np.empty(sum(len(block(lo)) for lo in starts), dtype=dtype)
    at = 0
    for lo in starts:
        offsets = block(lo)
        found[at : at + len(offsets)] = offsets
        at += len(offsets)
    return found


def _formats_from_candidates(
    path: Path, data: bytes, candidates: _Offsets, ids: npt.NDArray[np.uint8], report: IngestReport
) -> dict[int, _Format]:
    formats = {FMT_ID: _FMT_FORMAT}
    seen: dict[int, _Format] = {}
    for offset in candidates[ids == FMT_ID].tolist():
        body = data[offset + 3 : offset + FMT_LENGTH]
        if len(body) < FMT_LENGTH - 3:
            continue
        type_id, length, name, format, labels = struct.unpack("<BB4s16s64s", body)
        fmt_text, name_text = _text(format), _text(name)
        size = _struct_size(fmt_text)
        if size is None or size + 3 != length:
            # Candidates inside payloads rarely look like FMT; a real FMT with a bad length is reported.
            if size is not None:
                report.warnings.append(
                    f"{path} at byte {offset}: FMT for {name_text!r} (id {type_id}) says {length} bytes but its "
                    f"format {fmt_text!r} packs to {size + 3}; its records are skipped"
                )
            continue
        labels_text = _text(labels)
        fmt = _Format(type_id, name_text, fmt_text, tuple(labels_text.split(",")) if labels_text else (), length)
        previous = seen.get(type_id)
        if previous is not None and previous != fmt:
            report.warnings.append(
                f"{path} at byte {offset}: message id {type_id} redefined from {previous.name} "
                f"{previous.format!r} to {fmt.name} {fmt.format!r}; all its records use the last definition"
            )
        seen[type_id] = fmt
    formats.update(seen)
    return formats


def _keep_known(
    candidates: _Offsets, ids: npt.NDArray[np.uint8], known_id: npt.NDArray[np.bool_]
) -> tuple[_Offsets, npt.NDArray[np.uint8]]:
    """The candidates of known ids, compacted block by block to the front of the same arrays (views of them), so
    that the offsets are never held twice."""
    kept = 0
    for lo in range(0, len(candidates), _CHAIN_BLOCK):
        hi = min(lo + _CHAIN_BLOCK, len(candidates))
        keep = known_id[ids[lo:hi]]
        block_offsets, block_ids = candidates[lo:hi][keep], ids[lo:hi][keep]
        candidates[kept : kept + len(block_offsets)] = block_offsets  # kept <= lo: nothing unread is overwritten
        ids[kept : kept + len(block_ids)] = block_ids
        kept += len(block_offsets)
    return candidates[:kept], ids[:kept]


def _search(sorted_offsets: _Offsets, value: int) -> int:
    """Where ``value`` goes in ``sorted_offsets``; the value is given the array's own type, since a Python int
    would make numpy convert the whole 32-bit array on every call."""
    return int(sorted_offsets.searchsorted(sorted_offsets.dtype.type(value)))


def _scan(path: Path, data: bytes, strict: bool, report: IngestReport) -> _Scan:
    buf = np.frombuffer(data, dtype=np.uint8)
    n = len(buf)
    # Offsets fit in 32 bits below 2 GiB: half the memory of the arrays below, which a hostile file can make hold
    # one entry for every second byte.
    dtype: type[np.signedinteger[Any]] = np.int32 if n < 2**31 - 512 else np.int64
    candidates = _header_candidates(buf, dtype)
    candidates += 2
    cand_ids = buf[candidates]
    candidates -= 2
    formats = _formats_from_candidates(path, data, candidates, cand_ids, report)
    lengths = np.zeros(256, dtype=dtype)
    for type_id, fmt in formats.items():
        lengths[type_id] = fmt.length
    starts, ids = _keep_known(candidates, cand_ids, lengths > 0)
    # Free what is no longer needed as soon as possible, work in blocks, and keep the chain breaks and segments as
    # numpy or compact arrays, never as lists of Python ints.
    del candidates, cand_ids
    count = len(starts)
    broken = np.ones(count, dtype=bool)
    for lo in range(0, count, _CHAIN_BLOCK):
        hi = min(lo + _CHAIN_BLOCK, count)
        ends = starts[lo:hi] + lengths[ids[lo:hi]]
        successor = np.searchsorted(starts, ends)
        linked = (successor < count) & (starts[np.minimum(successor, count - 1)] == ends)
        # Chain breaks: candidates whose successor is not simply the next candidate.
        broken[lo:hi] = ~linked | (successor != np.arange(lo + 1, hi + 1))
    breaks = np.empty(int(np.count_nonzero(broken)), dtype=dtype)
    at = 0
    for lo in range(0, count, _CHAIN_BLOCK):
        found = np.flatnonzero(broken[lo : lo + _CHAIN_BLOCK]) + lo
        breaks[at : at + len(found)] = found
        at += len(found)
    del broken

    typecode = "i" if dtype is np.int32 else "q"  # C int is 32 bits on every platform numpy supports
    segment_first, segment_last = array.array(typecode), array.array(typecode)
    position = 0
    k = 0
    while True:
        if k >= count:
            _tail(path, data, position, strict, report)
            break
        if int(starts[k]) > position:
            _corrupt(path, position, int(starts[k]), strict, report)
        last = int(breaks[_search(breaks, k)])
        end = int(starts[last]) + int(lengths[ids[last]])
        if end > n:
            if last > k:
                segment_first.append(k)
                segment_last.append(last - 1)
            report.truncated = True
            report.drop("truncated record")
            if strict:
                raise TruncatedFileError(
                    path,
                    f"the file ends inside a {formats[int(ids[last])].name} record ({end - n} bytes missing)",
                    offset=int(starts[last]),
                    hint="read leniently to keep every complete record",
                )
            break
        segment_first.append(k)
        segment_last.append(last)
        # Linked or not, reading resumes at the first known header at or after the record's end.
        position = end
        k = _search(starts, position)
    del breaks
    # Segments are disjoint and in order, so the running sum of +1 at each first and -1 after each last is 0 or 1.
    on_chain = np.zeros(count + 1, dtype=np.int8)
    if segment_first:
        np.add.at(on_chain, np.frombuffer(segment_first, dtype=np.dtype(typecode)), 1)
        np.add.at(on_chain, np.frombuffer(segment_last, dtype=np.dtype(typecode)) + 1, -1)
    del segment_first, segment_last
    mask = np.cumsum(on_chain[:-1], dtype=np.int8) > 0
    return _Scan(starts[mask], ids[mask], formats)


def _corrupt(path: Path, start: int, end: int, strict: bool, report: IngestReport) -> None:
    if strict:
        raise CorruptFileError(
            path,
            f"{end - start} bytes that are not DataFlash records (no header of a known message id)",
            offset=start,
            hint="read leniently to skip them and keep every intact record",
        )
    report.add_corrupt_range(start, end)
    report.drop("corrupt range")


def _tail(path: Path, data: bytes, position: int, strict: bool, report: IngestReport) -> None:
    rest = data[position:]
    if not rest:
        return
    if len(rest) < 3 and rest == HEADER[: len(rest)]:
        report.truncated = True
        report.drop("truncated record")
        if strict:
            raise TruncatedFileError(
                path,
                f"the file ends inside a record header ({len(rest)} of 3 bytes)",
                offset=position,
                hint="read leniently to keep every complete record",
            )
        return
    _corrupt(path, position, len(data), strict, report)


def _column(fmt: _Format, index: int, raw: npt.NDArray[Any]) -> pa.Array:
    char = fmt.format[index]
    divisor = FORMAT_CHARS[char].divisor
    if char in "nNZ":
        if fmt.name == "FILE" and char == "Z":
            # pymavlink gives FILE's data as the raw bytes of the whole field, trailing NULs included (a file's bytes
            # may end in zeros; Length says how many count). numpy's S64 would strip them, so take the buffer.
            whole = np.ascontiguousarray(raw).tobytes()
            size = raw.dtype.itemsize
            fixed = pa.FixedSizeBinaryArray.from_buffers(pa.binary(size), len(raw), [None, pa.py_buffer(whole)])
            return fixed.cast(pa.binary())
        unique, inverse = np.unique(raw, return_inverse=True)
        texts = arrowcols.strings(_text(b) for b in unique.tolist())
        return texts.take(arrowcols.from_numpy(inverse.reshape(-1).astype(np.int64)))
    if char == "a":
        flat = np.ascontiguousarray(raw).reshape(-1)
        return pa.FixedSizeListArray.from_arrays(arrowcols.from_numpy(flat), 32)
    if divisor is not None:
        return arrowcols.from_numpy(raw.astype(np.float64) / divisor)
    if char == "g":
        return arrowcols.from_numpy(raw.astype(np.float32))
    return arrowcols.from_numpy(raw)


def _instance_fields(fmtu_tables: list[pa.Table], formats: dict[int, _Format]) -> dict[int, int]:
    """Format id -> index of its instance field, from FMTU UnitIds '#' (pymavlink never clears one)."""
    result: dict[int, int] = {}
    for table in fmtu_tables:
        if "FmtType" not in table.column_names or "UnitIds" not in table.column_names:
            continue
        for type_id, unit_ids in zip(
            table.column("FmtType").to_pylist(), table.column("UnitIds").to_pylist(), strict=True
        ):
            index = unit_ids.find("#")
            target = formats.get(int(type_id))
            if index >= 0 and target is not None and index < len(target.columns):
                result[int(type_id)] = index
    return result


_GATHER_BLOCK = 1 << 17


def _field_arrays(buf: npt.NDArray[np.uint8], fmt: _Format, offsets: _Offsets, indices: list[int]) -> list[Any]:
    """The given fields of the records at ``offsets``, gathered in blocks so only a block of records is copied."""
    record = fmt.record_dtype
    field_dtypes = [record.fields[f"f{i}"][0] for i in indices]  # type: ignore[index]
    outputs = [np.empty((len(offsets), *d.shape), dtype=d.base) for d in field_dtypes]
    windows = np.lib.stride_tricks.sliding_window_view(buf, fmt.length)
    for lo in range(0, len(offsets), _GATHER_BLOCK):
        rows = windows[offsets[lo : lo + _GATHER_BLOCK]].view(record).reshape(-1)
        for i, out in zip(indices, outputs, strict=True):
            out[lo : lo + len(rows)] = rows[f"f{i}"]
    return outputs


def _type_table(buf: npt.NDArray[np.uint8], fmt: _Format, offsets: _Offsets) -> pa.Table:
    # pymavlink's to_dict: each label once, in first-seen order, valued from the label's last field.
    last_index = {label: i for i, label in enumerate(fmt.columns[: len(fmt.format)])}
    indices = list(last_index.values())
    fields = _field_arrays(buf, fmt, offsets, indices)
    arrays = [_column(fmt, i, values) for i, values in zip(indices, fields, strict=True)]
    return pa.Table.from_arrays(arrays, names=list(last_index))


def _keyed_tables(
    buf: npt.NDArray[np.uint8], fmt: _Format, offsets: _Offsets, instance_index: int | None
) -> list[tuple[str, pa.Table]]:
    """``NAME`` -> table, or ``NAME[i]`` -> table per instance value (split before decoding, so no copies)."""
    if instance_index is None:
        return [(fmt.name, _type_table(buf, fmt, offsets))]
    raw = _field_arrays(buf, fmt, offsets, [instance_index])[0]
    unique, inverse = np.unique(raw, return_inverse=True)
    # The key shows the value as pymavlink does: str() of the decoded (scaled or text) value.
    shown = _column(fmt, instance_index, unique).to_pylist()
    inverse = inverse.reshape(-1)
    return [(f"{fmt.name}[{value}]", _type_table(buf, fmt, offsets[inverse == j])) for j, value in enumerate(shown)]


def read_messages_with_report(
    path: str | Path | RawSource, *, strict: bool = False
) -> tuple[dict[str, pa.Table], IngestReport]:
    """Decode every message of a DataFlash log to columns, with what was read and skipped.

    Args:
        path: the ``.bin`` file, or a :class:`~windscope.ingest.common.RawSource` holding its bytes.
        strict: raise on the first damaged or missing byte instead of skipping and reporting it.

    Returns:
        Tables keyed like pymavlink (``"GPS"``, ``"IMU[0]"``), rows in file order, and the report
        (``records`` per key, ``corrupt_ranges``, ``truncated``, ``dropped`` by reason).

    Raises:
        FormatError: the file cannot be read.
        CorruptFileError: strict, bytes between records that are no record of a known id.
        TruncatedFileError: strict, the file ends inside a record.
    """
    path, data = read_source(path)
    report = IngestReport(path=str(path), format="dataflash", size_bytes=len(data))
    scan = _scan(path, data, strict, report)
    buf = np.frombuffer(data, dtype=np.uint8)
    order = np.argsort(scan.ids, kind="stable")
    sorted_ids = scan.ids[order]
    present = np.flatnonzero(np.diff(sorted_ids, prepend=-1) != 0).tolist()
    offsets_by_id = {
        int(sorted_ids[lo]): scan.offsets[order[lo:hi]] for lo, hi in itertools.pairwise([*present, len(order)])
    }
    del order, sorted_ids, scan.offsets
    fmtu = [
        _type_table(buf, scan.formats[t], offsets)
        for t, offsets in offsets_by_id.items()
        if scan.formats[t].name == "FMTU"
    ]
    instance_of = _instance_fields(fmtu, scan.formats)
    tables: dict[str, pa.Table] = {}
    for type_id, offsets in offsets_by_id.items():
        fmt = scan.formats[type_id]
        for key, part in _keyed_tables(buf, fmt, offsets, instance_of.get(type_id)):
            if key not in tables:
                tables[key] = part
            elif tables[key].schema == part.schema:
                tables[key] = pa.concat_tables([tables[key], part])
            else:
                report.warnings.append(
                    f"{path}: two message ids are named {key} with different formats; kept the first only"
                )
                report.drop(f"duplicate name {key}", part.num_rows)
    for key, table in tables.items():
        report.count(key, table.num_rows)
    return tables, report


def read_messages(path: str | Path | RawSource, *, strict: bool = False) -> dict[str, pa.Table]:
    """Decode every message of a DataFlash log to one Arrow table per pymavlink message key.

    Args:
        path: the ``.bin`` file, or a :class:`~windscope.ingest.common.RawSource` holding its bytes.
        strict: raise on the first damaged or missing byte instead of skipping it.

    Returns:
        Message key (``"ATT"``, ``"IMU[1]"``) -> table of the format's labels with pymavlink's values.

    Raises:
        FormatError: the file cannot be read.
        CorruptFileError: strict, bytes between records that are no record of a known id.
        TruncatedFileError: strict, the file ends inside a record.
    """
    return read_messages_with_report(path, strict=strict)[0]


_STREAM_NOTE = (
    "GPS rows are logged after their fix epoch by the receiver's latency (tens to ~200 ms); this model does not "
    "correct it (the time base does)"
)
# Below this span of GPS rows the receiver's latency jitter swamps any drift; fit the offset only.
_MIN_DRIFT_SPAN_NS = 60e9
_MAX_GPS_WEEK = 10_000
_MS_PER_WEEK = SECONDS_PER_WEEK * 1000
_OLD_STYLE_INSTANCE = re.compile(r"^(?P<name>[A-Z]+?)(?P<number>[2-9])?(\[(?P<instance>\d+)\])?$")


# The fields each stream builder reads, by message; a damaged FMT can rename or retype them.
_NEEDED: dict[str, tuple[str, ...]] = {
    "IMU": ("AccX", "AccY", "AccZ", "GyrX", "GyrY", "GyrZ"),
    "ATT": ("Roll", "Pitch", "Yaw"),
    "GPS": ("Status", "Lat", "Lng", "Alt", "Spd", "GCrs", "VZ"),
    "GPA": (),
    "ESC": ("RPM",),
    "RCOU": (),
    "MODE": (),
    "MSG": ("Message",),
    "EV": ("Id",),
    "ERR": ("Subsys", "ECode"),
    "PARM": ("Name", "Value"),
}
_TEXT_FIELDS = {"Message", "Name"}


def _usable(tables: dict[str, pa.Table], report: IngestReport) -> dict[str, pa.Table]:
    """The message tables the stream builders can read: the ones whose fields have the expected names and kinds.

    A stream message missing a field (or holding text where a number belongs, or the reverse) can only come from a
    damaged or foreign FMT; its rows are counted as dropped and a warning names it.
    """
    usable: dict[str, pa.Table] = {}
    for key, table in tables.items():
        match = _OLD_STYLE_INSTANCE.match(key)
        name = match["name"] if match else key
        needed = _NEEDED.get(name, ())
        if name == "MODE":
            needed = ("ModeNum",) if "ModeNum" in table.column_names else ("Mode",)
        wrong = [
            column
            for column in needed
            if column not in table.column_names
            or not (
                pa.types.is_string(table.schema.field(column).type)
                if column in _TEXT_FIELDS
                else pa.types.is_integer(table.schema.field(column).type)
                or pa.types.is_floating(table.schema.field(column).type)
            )
        ]
        times = [c for c in ("TimeUS", "TimeMS") if c in table.column_names]
        if any(not pa.types.is_integer(table.schema.field(c).type) for c in times):
            wrong += times
        if wrong:
            if table.num_rows:
                report.warnings.append(
                    f"{report.path}: {key} records lack numeric or text fields {wrong} (damaged FMT?); "
                    "not used in streams"
                )
                report.drop(f"{key} without usable fields", table.num_rows)
            continue
        if "TimeUS" in times:
            # Beyond this a boot time in ns overflows int64: only damaged bytes give such a TimeUS.
            stamps = arrowcols.to_numpy(table.column("TimeUS"))
            in_range = (stamps >= 0) & (stamps <= MAX_DEVICE_US)
            if not in_range.all():
                report.drop(f"{key} TimeUS out of range", int(np.count_nonzero(~in_range)))
                usable[key] = table.filter(arrowcols.from_numpy(in_range))
                continue
        usable[key] = table
    return usable


def _instances(tables: dict[str, pa.Table], name: str) -> list[tuple[int, pa.Table]]:
    """Tables of one message as (instance, table): ``NAME[i]``, or old-style ``NAME``, ``NAME2``, ``NAME3``."""
    found = []
    for key, table in tables.items():
        match = _OLD_STYLE_INSTANCE.match(key)
        if match is None or match["name"] != name or table.num_rows == 0:
            continue
        if match["instance"] is not None:
            instance = int(match["instance"])
        else:
            instance = int(match["number"]) - 1 if match["number"] else 0
        found.append((instance, table))
    return sorted(found, key=lambda item: item[0])


def _f64(table: pa.Table, column: str) -> npt.NDArray[np.float64]:
    return np.asarray(arrowcols.to_numpy(table.column(column)), dtype=np.float64)


def _device_ns(table: pa.Table, boot_ms_column: str = "TimeMS", untimed_ns: int = 0) -> npt.NDArray[np.int64]:
    """The logging time of each row in ns: TimeUS (ArduPilot >= 3.3 style) or boot milliseconds (older logs)."""
    if "TimeUS" in table.column_names:
        return np.asarray(arrowcols.to_numpy(table.column("TimeUS")), dtype=np.int64) * 1000
    if boot_ms_column in table.column_names:
        return np.asarray(arrowcols.to_numpy(table.column(boot_ms_column)), dtype=np.int64) * 1_000_000
    return np.full(table.num_rows, untimed_ns, dtype=np.int64)


def _gps_columns(table: pa.Table) -> tuple[npt.NDArray[np.int64], str, str]:
    """(device_ns, week column, ms-of-week column) for new (GWk/GMS) and old (Week/TimeMS/T) GPS rows."""
    if "GWk" in table.column_names:
        return _device_ns(table), "GWk", "GMS"
    return _device_ns(table, "T"), "Week", "TimeMS"


def _fit_clock(tables: dict[str, pa.Table], d0_ns: int) -> ClockModel | None:
    device: list[npt.NDArray[np.int64]] = []
    utc: list[npt.NDArray[np.int64]] = []
    for _, table in _instances(tables, "GPS"):
        device_ns, week, ms = _gps_columns(table)
        if week not in table.column_names or ms not in table.column_names:
            continue
        weeks = arrowcols.to_numpy(table.column(week)).astype(np.int64)
        ms_of_week = arrowcols.to_numpy(table.column(ms))
        # Week numbers beyond _MAX_GPS_WEEK (year 2172) and ms beyond a week are damage, not time.
        good = (weeks > 0) & (weeks <= _MAX_GPS_WEEK) & (ms_of_week >= 0) & (ms_of_week < _MS_PER_WEEK)
        good &= arrowcols.to_numpy(table.column("Status")) >= 3
        if good.any():
            device.append(device_ns[good])
            utc.append(gps_to_utc_ns(weeks[good], ms_of_week[good]))
    if not device:
        return None
    d = np.concatenate(device)
    lag = np.concatenate(utc) - d
    base = int(np.median(lag))
    # Fit in float around integer anchors so the 1.6e18 ns magnitudes lose no precision.
    x = (d - d0_ns).astype(np.float64)
    y = (lag - base).astype(np.float64)
    if np.ptp(x) >= _MIN_DRIFT_SPAN_NS:
        slope, intercept = np.polyfit(x, y, 1)
    else:
        slope, intercept = 0.0, float(np.mean(y))
    return ClockModel(
        offset_ns=base + round(float(intercept)),
        drift_ppm=float(slope) * 1e6,
        d0_ns=d0_ns,
        uncertainty_s=0.2,
        method="gps-week-ms",
        note=_STREAM_NOTE,
    )


def _stream(stream: str, columns: dict[str, Any], clock: ClockModel | None) -> pa.Table:
    return stream_table(stream, columns["device_ns"], clock, columns)


def _concat(parts: list[dict[str, Any]], stream: str) -> dict[str, Any]:
    """Column-wise concatenation of per-instance column dicts (absent columns become nulls)."""
    names = reader_schema(stream).names
    out: dict[str, Any] = {}
    for name in names:
        if name == "utc_ns":
            continue
        pieces = []
        for part in parts:
            count = len(part["device_ns"])
            value = part.get(name)
            field_type = reader_schema(stream).field(name).type
            pieces.append(pa.nulls(count, field_type) if value is None else arrowcols.column(value, field_type))
        out[name] = pa.concat_arrays(pieces) if pieces else pa.nulls(0, reader_schema(stream).field(name).type)
    if not parts:
        out["device_ns"] = np.zeros(0, dtype=np.int64)
    else:
        out["device_ns"] = np.concatenate([np.asarray(p["device_ns"], dtype=np.int64) for p in parts])
    return out


def _imu(tables: dict[str, pa.Table]) -> list[dict[str, Any]]:
    parts = []
    for instance, table in _instances(tables, "IMU"):
        temperature = next((c for c in ("T", "Temp") if c in table.column_names), None)
        parts.append(
            {
                "device_ns": _device_ns(table),
                "instance": np.full(table.num_rows, instance, dtype=np.uint8),
                # FRD body to FLU: x stays, y and z change sign.
                "acc_x": _f64(table, "AccX"),
                "acc_y": -_f64(table, "AccY"),
                "acc_z": -_f64(table, "AccZ"),
                "gyr_x": _f64(table, "GyrX"),
                "gyr_y": -_f64(table, "GyrY"),
                "gyr_z": -_f64(table, "GyrZ"),
                "temperature": _f64(table, temperature) if temperature else None,
            }
        )
    return parts


def _attitude(tables: dict[str, pa.Table]) -> list[dict[str, Any]]:
    table = tables.get("ATT")
    if table is None:
        return []
    roll, pitch, yaw = enu_flu_euler_from_ned_frd(
        np.radians(_f64(table, "Roll")), np.radians(_f64(table, "Pitch")), np.radians(_f64(table, "Yaw"))
    )
    return [{"device_ns": _device_ns(table), "roll": roll, "pitch": pitch, "yaw": yaw}]


def _gnss(tables: dict[str, pa.Table]) -> list[dict[str, Any]]:
    accuracy = dict(_instances(tables, "GPA"))
    parts = []
    for instance, table in _instances(tables, "GPS"):
        device_ns, _, _ = _gps_columns(table)
        speed, course = _f64(table, "Spd"), np.radians(_f64(table, "GCrs"))
        status = arrowcols.to_numpy(table.column("Status")).astype(np.uint8)
        part: dict[str, Any] = {
            "device_ns": device_ns,
            "instance": np.full(table.num_rows, instance, dtype=np.uint8),
            "lat": _f64(table, "Lat"),
            "lon": _f64(table, "Lng"),
            "alt": _f64(table, "Alt"),
            "vel_e": speed * np.sin(course),
            "vel_n": speed * np.cos(course),
            "vel_u": -_f64(table, "VZ"),
            # ArduPilot 0 (no GPS) and 1 (no fix) both mean no fix; 2.. are the canonical codes already.
            "fix_type": np.where(status <= 1, 0, status).astype(np.uint8),
            "num_sv": (
                arrowcols.to_numpy(table.column("NSats")).astype(np.uint8) if "NSats" in table.column_names else None
            ),
        }
        gpa = accuracy.get(instance)
        if gpa is not None and "TimeUS" in gpa.column_names and "TimeUS" in table.column_names:
            gps_time = arrowcols.to_numpy(table.column("TimeUS"))
            gpa_time = arrowcols.to_numpy(gpa.column("TimeUS"))
            where = np.clip(np.searchsorted(gpa_time, gps_time), 0, len(gpa_time) - 1)
            matched = gpa_time[where] == gps_time
            for ours, theirs in (("h_acc", "HAcc"), ("v_acc", "VAcc"), ("s_acc", "SAcc")):
                if theirs in gpa.column_names:
                    values = _f64(gpa, theirs)[where]
                    part[ours] = arrowcols.from_numpy(values, null=~matched)
        parts.append(part)
    return parts


def _rotors(tables: dict[str, pa.Table]) -> list[dict[str, Any]]:
    parts = []
    rcou = tables.get("RCOU")
    if rcou is not None:
        prefix = "C" if "C1" in rcou.column_names else "Ch"
        part: dict[str, Any] = {"device_ns": _device_ns(rcou)}
        for i in range(1, MAX_ROTORS + 1):
            if f"{prefix}{i}" in rcou.column_names:
                part[f"pwm_{i}"] = _f64(rcou, f"{prefix}{i}")
        parts.append(part)
    for instance, esc in _instances(tables, "ESC"):
        if instance < MAX_ROTORS and "RPM" in esc.column_names:
            parts.append({"device_ns": _device_ns(esc), f"rpm_{instance + 1}": _f64(esc, "RPM")})
    return parts


def _events(tables: dict[str, pa.Table], d0_ns: int) -> list[dict[str, Any]]:
    """Mode changes, text messages, events and errors; old logs' untimed rows take the file's first time."""
    parts = []
    mode = tables.get("MODE")
    if mode is not None:
        number = mode.column("ModeNum" if "ModeNum" in mode.column_names else "Mode")
        codes = arrowcols.to_numpy(number).astype(np.int64)
        names = [COPTER_MODE_NAMES.get(code, str(code)) for code in codes.tolist()]
        parts.append(
            {
                "device_ns": _device_ns(mode, untimed_ns=d0_ns),
                "kind": ["mode"] * len(names),
                "text": names,
                "code": codes,
            }
        )
    msg = tables.get("MSG")
    if msg is not None:
        parts.append(
            {
                "device_ns": _device_ns(msg, untimed_ns=d0_ns),
                "kind": ["message"] * msg.num_rows,
                "text": msg.column("Message"),
            }
        )
    ev = tables.get("EV")
    if ev is not None:
        ids = arrowcols.to_numpy(ev.column("Id")).astype(np.int64)
        texts = [f"event {i}" for i in ids.tolist()]
        parts.append(
            {"device_ns": _device_ns(ev, untimed_ns=d0_ns), "kind": ["event"] * len(texts), "text": texts, "code": ids}
        )
    err = tables.get("ERR")
    if err is not None:
        subsys = arrowcols.to_numpy(err.column("Subsys")).astype(np.int64)
        ecode = arrowcols.to_numpy(err.column("ECode")).astype(np.int64)
        texts = [f"error subsystem {s} code {e}" for s, e in zip(subsys.tolist(), ecode.tolist(), strict=True)]
        parts.append(
            {
                "device_ns": _device_ns(err, untimed_ns=d0_ns),
                "kind": ["error"] * len(texts),
                "text": texts,
                "code": subsys * 256 + ecode,
            }
        )
    return parts


def _params(tables: dict[str, pa.Table], d0_ns: int) -> list[dict[str, Any]]:
    parm = tables.get("PARM")
    if parm is None:
        return []
    device_ns = _device_ns(parm, untimed_ns=d0_ns)
    return [{"device_ns": device_ns, "name": parm.column("Name"), "value": _f64(parm, "Value")}]


_FORMAT_RECORDS = frozenset({"FMT", "UNIT", "MULT", "FMTU"})


def _first_device_ns(tables: dict[str, pa.Table]) -> int:
    """The first logging time of data in the file (old-style GPS TimeMS is GPS time, so GPS rows use their own
    rule; the format-describing UNIT, MULT and FMTU records carry no time of the data and are left out)."""
    gps_keys = {id(table) for _, table in _instances(tables, "GPS")}
    firsts = []
    for name, table in tables.items():
        if not table.num_rows or name in _FORMAT_RECORDS:
            continue
        if id(table) in gps_keys:
            firsts.append(int(_gps_columns(table)[0].min()))
        elif "TimeUS" in table.column_names or "TimeMS" in table.column_names:
            firsts.append(int(_device_ns(table).min()))
    return min(firsts) if firsts else 0


def read(path: str | Path | RawSource, *, strict: bool = False) -> ReadResult:
    """Read a DataFlash log into the canonical streams with its GPS clock model.

    Streams: ``imu``, ``attitude``, ``gnss``, ``rotors``, ``events``, ``params`` (each only when the log has
    their messages), converted to ENU/FLU and SI units; ``device_ns`` is TimeUS x 1000 (boot milliseconds
    x 1e6 in old logs). The clock is a least-squares fit of GPS time (rows with GWk > 0 and a 3-D fix)
    against the logging time.

    Args:
        path: the ``.bin`` file, or a :class:`~windscope.ingest.common.RawSource` holding its bytes.
        strict: raise on the first damaged or missing byte instead of skipping it.

    Returns:
        ``ReadResult(streams, report, clock)``; ``clock`` is None when no GPS row has a week number.

    Raises:
        FormatError: the file cannot be read.
        CorruptFileError: strict, bytes between records that are no record of a known id.
        TruncatedFileError: strict, the file ends inside a record.
    """
    all_tables, report = read_messages_with_report(path, strict=strict)
    tables = _usable(all_tables, report)
    d0_ns = _first_device_ns(tables)
    clock = _fit_clock(tables, d0_ns)
    if clock is None:
        report.warnings.append(
            f"{path}: no GPS row with a week number and a 3-D fix, so the log has no absolute time; "
            "utc_ns equals device_ns and a clock override in campaign.toml is needed"
        )
    builders = {
        "imu": _imu(tables),
        "attitude": _attitude(tables),
        "gnss": _gnss(tables),
        "rotors": _rotors(tables),
        "events": _events(tables, d0_ns),
        "params": _params(tables, d0_ns),
    }
    streams = {stream: _stream(stream, _concat(parts, stream), clock) for stream, parts in builders.items() if parts}
    return ReadResult(drop_out_of_range(streams, report), report, clock)
