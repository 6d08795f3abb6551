"""u-blox UBX reader: NAV-PVT epochs to the ``gnss`` stream, with NMEA and damage accounted for.

A UBX frame is ``B5 62 <class> <id> <length:u16 LE> <payload> CK_A CK_B`` where the 8-bit Fletcher checksum
runs over class, id, length and payload. The reader scans the whole byte buffer with numpy: every ``B5 62``
pair is a candidate, its length gives its end, and all candidates' checksums are verified at once from
running sums. Frames that pass and do not overlap an earlier accepted frame are kept. The bytes between
frames are NMEA sentences (receivers that log both protocols interleave them; they are counted in
``report.records`` by sentence id and as dropped ``"nmea"``, since they hold nothing the ``gnss`` stream
takes from NAV-PVT) or damage, reported as corrupt byte ranges.

Time: the receiver's clock is GNSS time, so ``device_ns`` is the epoch's UTC from NAV-PVT's UTC fields
(year..sec plus the signed ``nano`` remainder) and the clock model is the identity (method ``"gnss-epoch"``,
uncertainty the median ``tAcc``). Epochs whose validDate or validTime bit is clear cannot be placed in time
and are dropped as ``"no valid UTC"``.

Fix type: canonical 0 no fix, 1 dead reckoning, 2 2-D, 3 3-D, 4 DGNSS (diffSoln), 5 RTK float and 6 RTK
fixed (carrSoln); fixType 4 (GNSS + dead reckoning) counts as 3-D, 5 (time only) as no fix, and an epoch
without gnssFixOk as no fix.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pyarrow as pa
from pyubx2 import UBX_MSGIDS

from windscope.errors import CorruptFileError, TruncatedFileError
from windscope.ingest.clock import ClockModel
from windscope.ingest.common import HEX_DIGITS, RawSource, read_source
from windscope.ingest.report import IngestReport, ReadResult
from windscope.ingest.tables import drop_out_of_range, stream_table

__all__ = ["NAV_PVT_PAYLOAD_DTYPE", "fletcher8", "read"]

NAV_PVT_PAYLOAD_DTYPE = np.dtype(
    [
        ("iTOW", "<u4"),
        ("year", "<u2"),
        ("month", "u1"),
        ("day", "u1"),
        ("hour", "u1"),
        ("min", "u1"),
        ("sec", "u1"),
        ("valid", "u1"),
        ("tAcc", "<u4"),
        ("nano", "<i4"),
        ("fixType", "u1"),
        ("flags", "u1"),
        ("flags2", "u1"),
        ("numSV", "u1"),
        ("lon", "<i4"),
        ("lat", "<i4"),
        ("height", "<i4"),
        ("hMSL", "<i4"),
        ("hAcc", "<u4"),
        ("vAcc", "<u4"),
        ("velN", "<i4"),
        ("velE", "<i4"),
        ("velD", "<i4"),
        ("gSpeed", "<i4"),
        ("headMot", "<i4"),
        ("sAcc", "<u4"),
        ("headAcc", "<u4"),
        ("pDOP", "<u2"),
        ("flags3", "<u2"),
        ("reserved0", "<u4"),
        ("headVeh", "<i4"),
        ("magDec", "<i2"),
        ("magAcc", "<u2"),
    ]
)

_SYNC_1, _SYNC_2 = 0xB5, 0x62
_HEADER, _CHECKSUM = 6, 2
_NAV_PVT = (0x01, 0x07)
_VALID_DATE, _VALID_TIME = 0x01, 0x02
_STRICT_HINT = "read without strict=True to skip the damaged bytes and keep every intact record"
_Int = npt.NDArray[np.int64]


def fletcher8(rows: npt.NDArray[np.uint8]) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]:
    """UBX 8-bit Fletcher checksum of each row of ``rows`` (the class, id, length and payload bytes).

    ``CK_A = sum(b) mod 256`` and ``CK_B = sum((N - k) * b_k) mod 256``: the interface description's
    running sums written in closed form so that they vectorise.
    """
    width = rows.shape[1]
    data = rows.astype(np.int64)
    weights = np.arange(width, 0, -1, dtype=np.int64)
    return (data.sum(axis=1) & 0xFF).astype(np.uint8), ((data @ weights) & 0xFF).astype(np.uint8)


def read(path: str | Path | RawSource, *, strict: bool = False) -> ReadResult:
    """Read a u-blox UBX log (optionally mixed with NMEA) into the ``gnss`` stream.

    Args:
        path: the ``.ubx`` file, or a :class:`~windscope.ingest.common.RawSource` holding its bytes.
        strict: raise on the first damaged or truncated byte instead of skipping and reporting it.

    Returns:
        ``ReadResult`` with ``{"gnss": table}``, the report and the identity GNSS clock model (``None``
        when the file holds no NAV-PVT epoch with a valid UTC).

    Raises:
        FormatError: the file cannot be read.
        CorruptFileError: (strict) a frame fails its checksum or bytes are neither UBX nor NMEA.
        TruncatedFileError: (strict) the file ends inside a frame or sentence.
    """
    path, data = read_source(path)
    buf = np.frombuffer(data, dtype=np.uint8)
    report = IngestReport(path=str(path), format="ubx", size_bytes=len(data))

    scan = _scan_frames(buf)
    starts, ends = _accept_non_overlapping(scan.starts[scan.good], scan.ends[scan.good])
    nmea = _scan_nmea(buf, starts, ends)
    _account_damage(path, buf, scan=scan, starts=starts, ends=ends, nmea=nmea, report=report, strict=strict)

    classes, ids = buf[starts + 2].astype(np.int64), buf[starts + 3].astype(np.int64)
    keys, counts = np.unique(classes << 8 | ids, return_counts=True)
    for key, count in zip(keys.tolist(), counts.tolist(), strict=True):
        name = UBX_MSGIDS.get(bytes([key >> 8, key & 0xFF]), f"UBX-{key >> 8:02X}-{key & 0xFF:02X}")
        report.count(name, count)
    ids_text, id_counts = np.unique(nmea.ids, return_counts=True)
    for sentence_id, count in zip(ids_text.tolist(), id_counts.tolist(), strict=True):
        report.count(sentence_id, count)
    if nmea.ids.size:
        report.drop("nmea", int(nmea.ids.size))

    is_pvt = (classes == _NAV_PVT[0]) & (ids == _NAV_PVT[1])
    lengths = ends - starts - _HEADER - _CHECKSUM
    wrong_length = is_pvt & (lengths != NAV_PVT_PAYLOAD_DTYPE.itemsize)
    if wrong_length.any():
        report.drop("NAV-PVT length", int(wrong_length.sum()))
    pvt_starts = starts[is_pvt & ~wrong_length]
    offsets = pvt_starts[:, None] + _HEADER + np.arange(NAV_PVT_PAYLOAD_DTYPE.itemsize)
    pvt = np.ascontiguousarray(buf[offsets]).view(NAV_PVT_PAYLOAD_DTYPE).reshape(-1)
    table, clock = _gnss_table(pvt, report)
    return ReadResult(streams=drop_out_of_range({"gnss": table}, report), report=report, clock=clock)


@dataclass(frozen=True)
class _Scan:
    """Every complete ``B5 62`` candidate: where it starts and ends and whether its checksum holds."""

    starts: _Int
    ends: _Int
    good: npt.NDArray[np.bool_]
    overhanging: _Int


_FRAME_BLOCK = 1 << 17  # candidates per block of the checksum pass: bounds its temporaries on hostile files


def _scan_frames(buf: npt.NDArray[np.uint8]) -> _Scan:
    size = buf.size
    candidates = np.flatnonzero((buf[:-1] == _SYNC_1) & (buf[1:] == _SYNC_2))
    candidates = candidates[: np.searchsorted(candidates, size - _HEADER, side="right")]  # sorted: a view
    # The little-endian length at +4, gathered with the offsets shifted in place: a hostile file can put a
    # candidate every second byte, so no temporary copy of the offsets is made.
    candidates += 4
    length_low = buf[candidates]
    candidates += 1
    ends = buf[candidates].astype(np.int64)
    candidates -= 5
    ends <<= 8
    ends |= length_low
    ends += candidates
    ends += _HEADER + _CHECKSUM
    del length_low
    fits = ends <= size
    overhanging = candidates[~fits]
    starts = candidates[fits]
    del candidates  # before the second copy, so that at most three offset arrays are alive
    ends = ends[fits]
    del fits
    # Checksums of all candidates from running sums. Only the values mod 256 matter, and wrapping uint8
    # arithmetic keeps them exactly, so the running sums cost one byte per file byte.
    sum_b = np.zeros(size + 1, dtype=np.uint8)
    np.cumsum(buf, dtype=np.uint8, out=sum_b[1:])
    weighted = np.resize(np.arange(256, dtype=np.uint8), size)
    weighted *= buf
    sum_ib = np.zeros(size + 1, dtype=np.uint8)
    np.cumsum(weighted, dtype=np.uint8, out=sum_ib[1:])
    del weighted
    good = np.zeros(starts.size, dtype=bool)
    for first in range(0, starts.size, _FRAME_BLOCK):
        block = slice(first, first + _FRAME_BLOCK)
        lo, hi = starts[block] + 2, ends[block] - _CHECKSUM
        ck_a = (sum_b[hi].astype(np.int64) - sum_b[lo]) & 0xFF
        # CK_B = sum over i in [lo, hi) of (hi - i) * b_i = hi * CK_A - sum(i * b_i), mod 256.
        ck_b = (hi * ck_a - (sum_ib[hi].astype(np.int64) - sum_ib[lo])) & 0xFF
        good[block] = (ck_a == buf[hi]) & (ck_b == buf[hi + 1])
    return _Scan(starts, ends, good, overhanging)


def _accept_non_overlapping(starts: _Int, ends: _Int) -> tuple[_Int, _Int]:
    """Keep, in file order, each checksum-valid frame that does not start inside an accepted one."""
    if starts.size < 2:
        return starts, ends
    reach = np.maximum.accumulate(ends)
    if np.all(starts[1:] >= reach[:-1]):
        return starts, ends
    # A valid-looking frame inside another frame's payload is rare (a 1 in 65536 checksum collision after
    # a sync pair); only then walk the valid frames one by one.
    keep = np.zeros(starts.size, dtype=bool)
    accepted_end = -1
    for k, (start, end) in enumerate(zip(starts.tolist(), ends.tolist(), strict=True)):
        if start >= accepted_end:
            keep[k] = True
            accepted_end = end
    return starts[keep], ends[keep]


@dataclass(frozen=True)
class _Nmea:
    """NMEA-shaped sentences between frames: spans of the valid ones, their ids, starts of the bad ones."""

    starts: _Int
    ends: _Int
    ids: npt.NDArray[np.str_]
    bad_starts: _Int


def _scan_nmea(buf: npt.NDArray[np.uint8], frame_starts: _Int, frame_ends: _Int) -> _Nmea:
    """Find ``$IDxxx,...*HH\\r\\n`` sentences outside the accepted frames, checksums verified vectorised."""
    size = buf.size
    in_frame = np.zeros(size + 1, dtype=np.int8)
    in_frame[frame_starts] += 1
    in_frame[frame_ends] -= 1
    outside = np.cumsum(in_frame[:size], dtype=np.int8) == 0
    dollars = np.flatnonzero((buf == ord("$")) & outside).astype(np.int64)
    newlines = np.flatnonzero((buf == ord("\n")) & outside).astype(np.int64)
    empty = np.zeros(0, dtype=np.int64)
    nxt = np.searchsorted(newlines, dollars)
    dollars = dollars[nxt < newlines.size]
    if dollars.size == 0:
        return _Nmea(empty, empty, np.zeros(0, dtype="<U5"), empty)
    line_end = newlines[nxt[nxt < newlines.size]]  # index of '\n'
    star = line_end - 4
    # A sentence needs a five-character id, '*HH\r' before its newline and only printable bytes inside.
    shaped = star >= dollars + 6
    star_c, line_c = np.clip(star, 0, size - 1), np.clip(line_end, 0, size - 1)
    shaped &= (buf[star_c] == ord("*")) & (buf[line_c - 1] == ord("\r"))
    # Running count of non-printable bytes, in 32 bits where the file allows (one entry per file byte).
    printable = (buf >= 0x20) & (buf <= 0x7E) & outside
    bad_bytes = np.zeros(size + 1, dtype=np.int32 if size < 2**31 else np.int64)
    np.cumsum(~printable, dtype=bad_bytes.dtype, out=bad_bytes[1:])
    del printable
    shaped &= bad_bytes[line_end - 1] == bad_bytes[dollars]
    next_dollar = np.concatenate([dollars[1:], [size]])
    shaped &= next_dollar > line_end
    dollars, star, line_end = dollars[shaped], star[shaped], line_end[shaped]
    stated = HEX_DIGITS[buf[star + 1]] * 16 + HEX_DIGITS[buf[star + 2]]
    # XOR of the bytes strictly between '$' and '*' (reduceat over [start, end) pairs, every other result).
    bounds = np.stack([dollars + 1, star], axis=1).reshape(-1)
    computed = np.bitwise_xor.reduceat(buf, bounds)[::2].astype(np.int64) if bounds.size else empty
    ok = (stated >= 0) & (computed == stated)
    good_starts = dollars[ok]
    id_bytes = buf[good_starts[:, None] + 1 + np.arange(5)]
    ids = np.ascontiguousarray(id_bytes).view("S5").reshape(-1).astype("<U5")
    return _Nmea(good_starts, line_end[ok] + 1, ids, dollars[~ok])


def _account_damage(
    path: Path,
    buf: npt.NDArray[np.uint8],
    *,
    scan: _Scan,
    starts: _Int,
    ends: _Int,
    nmea: _Nmea,
    report: IngestReport,
    strict: bool,
) -> None:
    """Report the bytes that are neither accepted frames nor valid NMEA: corrupt ranges or a truncated tail."""
    size = buf.size
    known_starts = np.concatenate([starts, nmea.starts])
    known_ends = np.concatenate([ends, nmea.ends])
    order = np.argsort(known_starts, kind="stable")
    known_starts, known_ends = known_starts[order], known_ends[order]
    gap_starts = np.concatenate([[0], known_ends])
    gap_ends = np.concatenate([known_starts, [size]])
    has_gap = gap_ends > gap_starts
    gap_starts, gap_ends = gap_starts[has_gap], gap_ends[has_gap]
    if gap_starts.size == 0:
        return

    tail_truncated = gap_ends[-1] == size and _looks_truncated(buf, int(gap_starts[-1]))
    corrupt_starts = gap_starts[:-1] if tail_truncated else gap_starts
    corrupt_ends = gap_ends[:-1] if tail_truncated else gap_ends

    bad_frames = scan.starts[~scan.good]
    failing = _inside(bad_frames, corrupt_starts, corrupt_ends)
    overhanging = _inside(scan.overhanging, corrupt_starts, corrupt_ends)
    bad_nmea = _inside(nmea.bad_starts, corrupt_starts, corrupt_ends)

    if strict and corrupt_starts.size:
        first = int(corrupt_starts[0])
        if first in set(bad_frames.tolist()):
            problem = "UBX frame fails its checksum"
        elif first in set(nmea.bad_starts.tolist()):
            problem = "NMEA sentence fails its checksum"
        elif first in set(scan.overhanging.tolist()):
            problem = "UBX frame length runs past the end of the file"
        else:
            span = int(corrupt_ends[0]) - first
            problem = f"{span} bytes that are neither a UBX frame nor an NMEA sentence"
        raise CorruptFileError(path, problem, offset=first, hint=_STRICT_HINT)
    if tail_truncated:
        tail = int(gap_starts[-1])
        if strict:
            what = "UBX frame" if buf[tail] == _SYNC_1 else "NMEA sentence"
            raise TruncatedFileError(
                path,
                f"the file ends inside a {what} ({size - tail} bytes of it)",
                offset=tail,
                hint="the log was cut off; read without strict=True to keep every complete record",
            )
        report.truncated = True
        report.drop("truncated")

    for start, end in zip(corrupt_starts.tolist(), corrupt_ends.tolist(), strict=True):
        report.add_corrupt_range(start, end)
    if failing:
        report.drop("checksum", failing)
    if overhanging:
        report.drop("bad length", overhanging)
    if bad_nmea:
        report.drop("nmea checksum", bad_nmea)


def _inside(points: _Int, starts: _Int, ends: _Int) -> int:
    """How many of ``points`` fall inside one of the sorted, disjoint ranges ``[starts, ends)``."""
    if points.size == 0 or starts.size == 0:
        return 0
    total = 0
    for first in range(0, points.size, _FRAME_BLOCK):  # in blocks: a hostile file can fail millions of frames
        block = points[first : first + _FRAME_BLOCK]
        k = np.searchsorted(starts, block, side="right") - 1
        total += int(np.count_nonzero((k >= 0) & (block < ends[np.clip(k, 0, None)])))
    return total


def _looks_truncated(buf: npt.NDArray[np.uint8], tail: int) -> bool:
    """Whether the bytes from ``tail`` to the end are the beginning of a frame or sentence cut off."""
    rest = buf[tail:]
    if rest[0] == ord("$"):
        return not np.any(rest == ord("\n"))
    if rest[0] != _SYNC_1 or (rest.size > 1 and rest[1] != _SYNC_2):
        return False
    if rest.size < _HEADER:
        return True
    length = int(rest[4]) | int(rest[5]) << 8
    return _HEADER + length + _CHECKSUM > rest.size


def _gnss_table(pvt: npt.NDArray[np.void], report: IngestReport) -> tuple[pa.Table, ClockModel | None]:
    valid_bits = (pvt["valid"] & (_VALID_DATE | _VALID_TIME)) == (_VALID_DATE | _VALID_TIME)
    month, day = pvt["month"].astype(np.int64), pvt["day"].astype(np.int64)
    hour, minute, second = (pvt[f].astype(np.int64) for f in ("hour", "min", "sec"))
    in_range = (month >= 1) & (month <= 12) & (day >= 1) & (day <= 31) & (hour < 24) & (minute < 60) & (second <= 60)
    valid = valid_bits & in_range
    if not valid.all():
        report.drop("no valid UTC", int((~valid).sum()))
    pvt = pvt[valid]
    months = (pvt["year"].astype(np.int64) - 1970) * 12 + month[valid] - 1
    days = months.astype("datetime64[M]").astype("datetime64[D]").astype(np.int64) + day[valid] - 1
    seconds = days * 86_400 + hour[valid] * 3600 + minute[valid] * 60 + second[valid]
    device_ns = seconds * 1_000_000_000 + pvt["nano"].astype(np.int64)
    order = np.argsort(device_ns, kind="stable")
    pvt, device_ns = pvt[order], device_ns[order]

    clock: ClockModel | None = None
    if device_ns.size:
        clock = ClockModel(
            offset_ns=0,
            drift_ppm=0.0,
            d0_ns=int(device_ns[0]),
            uncertainty_s=float(np.median(pvt["tAcc"])) * 1e-9,
            method="gnss-epoch",
            confidence=1.0,
            note="receiver clock is GNSS time; device_ns is the NAV-PVT UTC epoch",
        )
    else:
        report.warnings.append(
            "no NAV-PVT epoch with a valid UTC: the file has no time of its own; "
            "set a clock override for this device in campaign.toml"
        )

    flags = pvt["flags"].astype(np.int64)
    fix = pvt["fixType"].astype(np.int64)
    canonical = np.select([fix == 1, fix == 2, (fix == 3) | (fix == 4)], [1, 2, 3], default=0)
    positioned = canonical >= 2
    canonical = np.where(positioned & ((flags >> 1) & 1 == 1), 4, canonical)
    carrier = (flags >> 6) & 3
    canonical = np.where(positioned & (carrier == 1), 5, canonical)
    canonical = np.where(positioned & (carrier == 2), 6, canonical)
    canonical = np.where(flags & 1 == 1, canonical, 0)

    # Dividing by the power of ten (not multiplying by its inverse) gives the double nearest the decimal value
    # the receiver means, the same value pyubx2 reports.
    columns = {
        "instance": np.zeros(device_ns.size, dtype=np.uint8),
        "lat": pvt["lat"] / 1e7,
        "lon": pvt["lon"] / 1e7,
        "alt": pvt["hMSL"] / 1e3,
        "vel_e": pvt["velE"] / 1e3,
        "vel_n": pvt["velN"] / 1e3,
        "vel_u": -(pvt["velD"] / 1e3),
        "h_acc": pvt["hAcc"] / 1e3,
        "v_acc": pvt["vAcc"] / 1e3,
        "s_acc": pvt["sAcc"] / 1e3,
        "fix_type": canonical.astype(np.uint8),
        "num_sv": pvt["numSV"],
    }
    return stream_table("gnss", device_ns, clock, columns), clock
