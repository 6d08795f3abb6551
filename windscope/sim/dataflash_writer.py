"""A vectorised ArduPilot DataFlash (``.bin``) writer for the simulator.

The simulator hands over whole columns per message type, in pymavlink's units (after its format scaling);
:class:`DataFlashWriter` applies the inverse scaling, packs each type's records at once through a packed
little-endian numpy structured dtype, and on :meth:`DataFlashWriter.finalize` writes a log laid out like a
real one: FMT records, UNIT, MULT, FMTU, the PARM rows, then every data record merged in stable TimeUS order.
The file appears atomically (windscope.atomic).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt

from windscope.atomic import atomic_write_bytes
from windscope.errors import SimulationError
from windscope.ingest.dataflash import FMT_FORMAT, FMT_ID, FMT_LABELS, FORMAT_CHARS, HEADER

__all__ = ["COPTER_FORMATS", "MULTIPLIERS", "UNITS", "DataFlashWriter", "MessageFormat"]

# ArduPilot's unit and multiplier letters (AP_Logger/LogStructure.h), as written to UNIT and MULT.
UNITS: dict[str, str] = {
    "-": "",
    "#": "instance",
    "A": "A",
    "d": "deg",
    "D": "deglatitude",
    "E": "rad/s",
    "h": "degheading",
    "i": "A.s",
    "m": "m",
    "n": "m/s",
    "o": "m/s/s",
    "O": "degC",
    "P": "Pa",
    "q": "rpm",
    "s": "s",
    "S": "satellites",
    "U": "deglongitude",
    "v": "V",
    "Y": "us",
    "z": "Hz",
    "%": "%",
}
MULTIPLIERS: dict[str, float] = {
    "-": 0.0,
    "?": 1.0,
    "0": 1.0,
    "B": 1e-2,
    "C": 1e-3,
    "F": 1e-6,
    "G": 1e-7,
}


@dataclass(frozen=True)
class MessageFormat:
    """One DataFlash message format: what its FMT and FMTU records say.

    ``format`` has one ArduPilot format character per field, ``labels`` one name per field, ``units`` and
    ``mults`` one UNIT/MULT letter per field (``#`` in ``units`` marks the instance field).
    """

    type_id: int
    name: str
    format: str
    labels: tuple[str, ...]
    units: str = ""
    mults: str = ""

    def __post_init__(self) -> None:
        bad = [c for c in self.format if c not in FORMAT_CHARS]
        if bad:
            raise SimulationError(f"message format {self.name}: unknown format characters {bad!r}")
        if len(self.labels) != len(self.format):
            raise SimulationError(
                f"message format {self.name}: {len(self.format)} format characters but {len(self.labels)} labels"
            )
        for what, letters in (("units", self.units), ("mults", self.mults)):
            if letters and len(letters) != len(self.format):
                raise SimulationError(f"message format {self.name}: {what} must have one letter per field")
        if not 0 <= self.type_id <= 255 or len(self.name) > 4:
            raise SimulationError(f"message format {self.name}: type id 0..255 and names of up to 4 characters")
        if self.length > 255:
            raise SimulationError(f"message format {self.name}: record of {self.length} bytes exceeds 255")

    @property
    def length(self) -> int:
        """The whole record length, header included, as FMT's Length field states it."""
        return 3 + sum(FORMAT_CHARS[c].dtype.itemsize for c in self.format)


def _fmt(type_id: int, name: str, format: str, labels: str, units_mults: tuple[str, str]) -> MessageFormat:
    return MessageFormat(type_id, name, format, tuple(labels.split(",")), *units_mults)


_RCOU_LABELS = ",".join(["TimeUS", *(f"C{i}" for i in range(1, 15))])

# Field lists as in ArduCopter 4.x LogStructure.h; type ids are this writer's own (ids are per log).
COPTER_FORMATS: dict[str, MessageFormat] = {
    f.name: f
    for f in (
        _fmt(FMT_ID, "FMT", FMT_FORMAT, ",".join(FMT_LABELS), ("-b---", "-----")),
        _fmt(177, "UNIT", "QbZ", "TimeUS,Id,Label", ("s--", "F--")),
        _fmt(178, "MULT", "Qbd", "TimeUS,Id,Mult", ("s--", "F--")),
        _fmt(179, "FMTU", "QBNN", "TimeUS,FmtType,UnitIds,MultIds", ("s---", "F---")),
        _fmt(64, "PARM", "QNf", "TimeUS,Name,Value", ("s--", "F--")),
        _fmt(91, "MSG", "QZ", "TimeUS,Message", ("s-", "F-")),
        _fmt(92, "MODE", "QMBB", "TimeUS,Mode,ModeNum,Rsn", ("s---", "F---")),
        _fmt(
            65,
            "IMU",
            "QBffffffIIfBBHH",
            "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz",
            ("s#EEEooo--O--zz", "F-000000-----00"),
        ),
        _fmt(
            66,
            "ATT",
            "QccccCCCCB",
            "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF",
            ("sddddhhdh-", "FBBBBBBBB-"),
        ),
        _fmt(
            67,
            "GPS",
            "QBBIHBcLLeffffB",
            "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U",
            ("s#-s-S-DUmnhnh-", "F--C--BGGB000--"),
        ),
        _fmt(
            68,
            "GPA",
            "QBCCCCfBIHfHH",
            "TimeUS,I,VDop,HAcc,VAcc,SAcc,YAcc,VV,SMS,Delta,Und,RTCMFU,RTCMFD",
            ("s#-mmnd-ssm--", "F-BBBB0-CCB--"),
        ),
        _fmt(
            69,
            "BARO",
            "QBffcfIffB",
            "TimeUS,I,Alt,Press,Temp,CRt,SMS,Offset,GndTemp,Health",
            ("s#mPOnsmO-", "F-00B0C?0-"),
        ),
        _fmt(70, "RCOU", "Q" + "H" * 14, _RCOU_LABELS, ("s" + "Y" * 14, "F" + "-" * 14)),
        _fmt(
            71,
            "ESC",
            "QBffffcfcf",
            "TimeUS,Instance,RPM,RawRPM,Volt,Curr,Temp,CTot,MotTemp,Err",
            ("s#qqvAOiO%", "F-00--BCB-"),
        ),
    )
}

_HEADER_NAMES = ("FMT", "UNIT", "MULT", "FMTU")


Columns = Mapping[str, "npt.ArrayLike | Sequence[str]"]


def _records(fmt: MessageFormat, columns: Columns, count: int) -> np.ndarray[Any, np.dtype[np.void]]:
    """Whole records (header and payload) of one type, packed at once; absent labels stay zero."""
    fields: list[tuple[Any, ...]] = [("_h1", "u1"), ("_h2", "u1"), ("_id", "u1")]
    for label, char in zip(fmt.labels, fmt.format, strict=True):
        fields.append((label, FORMAT_CHARS[char].dtype))
    records = np.zeros(count, dtype=np.dtype(fields))
    records["_h1"], records["_h2"], records["_id"] = HEADER[0], HEADER[1], fmt.type_id
    for label, char in zip(fmt.labels, fmt.format, strict=True):
        if label in columns:
            records[label] = _encode_column(fmt.name, label, char, columns[label], count)
    return records


class DataFlashWriter:
    """Collects columns per message type and writes one DataFlash log atomically on :meth:`finalize`.

    Use as a context manager: a clean exit finalizes, an exception leaves nothing behind.

    Args:
        path: the ``.bin`` file to create (replaced if it exists).
        formats: message formats by name; :data:`COPTER_FORMATS` unless given.
    """

    def __init__(self, path: str | Path, formats: Mapping[str, MessageFormat] | None = None) -> None:
        self.path = Path(path)
        self.formats: dict[str, MessageFormat] = dict(formats if formats is not None else COPTER_FORMATS)
        self._chunks: dict[str, list[np.ndarray[Any, np.dtype[np.void]]]] = {}
        self._finalized = False

    def __enter__(self) -> DataFlashWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if exc_type is None and not self._finalized:
            self.finalize()
        else:
            self._chunks.clear()

    def add_messages(self, name: str, columns: Columns) -> None:
        """Append records of one message type, one value per record in each column.

        Args:
            name: a message name of :attr:`formats` (``"IMU"``, ``"GPS"``, ...).
            columns: label -> values in pymavlink's units; char fields as lists of str. Missing labels are
                written as zeros; every given column must have the same length.

        Raises:
            SimulationError: unknown message or label, columns of different lengths, a value that does not
                fit its field after scaling, or a string longer than its field.
        """
        if self._finalized:
            raise SimulationError(f"{self.path}: add_messages({name!r}) after finalize()")
        fmt = self.formats.get(name)
        if fmt is None or name in _HEADER_NAMES:
            raise SimulationError(f"{self.path}: cannot add messages of type {name!r}; known: {sorted(self.formats)}")
        unknown = sorted(set(columns) - set(fmt.labels))
        if unknown:
            raise SimulationError(f"{self.path}: message {name} has no fields {unknown}; fields: {list(fmt.labels)}")
        lengths = {label: len(values) for label, values in columns.items()}  # type: ignore[arg-type]
        if len(set(lengths.values())) > 1:
            raise SimulationError(f"{self.path}: message {name} columns have different lengths {lengths}")
        count = next(iter(lengths.values()), 0)
        self._chunks.setdefault(name, []).append(_records(fmt, columns, count))

    def finalize(self) -> None:
        """Write the log: FMT, UNIT, MULT, FMTU, PARM, then all data records in stable TimeUS order.

        Raises:
            SimulationError: when called twice.
        """
        if self._finalized:
            raise SimulationError(f"{self.path}: finalize() called twice")
        self._finalized = True
        used = [name for name in self.formats if name in self._chunks]
        header_names = [n for n in _HEADER_NAMES if n in self.formats]
        blocks: list[bytes] = [self._header_block(used, header_names)]
        if "PARM" in self._chunks:
            blocks.append(np.concatenate(self._chunks.pop("PARM")).tobytes())
        blocks.append(self._merged_data())
        try:
            atomic_write_bytes(self.path, b"".join(blocks))
        finally:
            self._chunks.clear()

    def _header_block(self, used: list[str], header_names: list[str]) -> bytes:
        described = [self.formats[n] for n in dict.fromkeys([*header_names, *used])]
        fmt_rows: Columns = {
            "Type": np.array([f.type_id for f in described]),
            "Length": np.array([f.length for f in described]),
            "Name": [f.name for f in described],
            "Format": [f.format for f in described],
            "Columns": [",".join(f.labels) for f in described],
        }
        parts = [self._pack("FMT", fmt_rows)]
        unit_letters = sorted({c for f in described for c in f.units} & set(UNITS))
        mult_letters = sorted({c for f in described for c in f.mults} & set(MULTIPLIERS))
        # Header records carry TimeUS 0: pymavlink reads FMTU's first field as the format id while streaming,
        # and no format here uses id 0.
        if "UNIT" in self.formats:
            parts.append(
                self._pack(
                    "UNIT",
                    {"Id": np.array([ord(c) for c in unit_letters]), "Label": [UNITS[c] for c in unit_letters]},
                )
            )
        if "MULT" in self.formats:
            parts.append(
                self._pack(
                    "MULT",
                    {
                        "Id": np.array([ord(c) for c in mult_letters]),
                        "Mult": np.array([MULTIPLIERS[c] for c in mult_letters]),
                    },
                )
            )
        if "FMTU" in self.formats:
            with_units = [f for f in described if f.units and f.name not in _HEADER_NAMES]
            parts.append(
                self._pack(
                    "FMTU",
                    {
                        "FmtType": np.array([f.type_id for f in with_units]),
                        "UnitIds": [f.units for f in with_units],
                        "MultIds": [f.mults or "-" * len(f.format) for f in with_units],
                    },
                )
            )
        return b"".join(parts)

    def _pack(self, name: str, columns: Columns) -> bytes:
        count = len(next(iter(columns.values())))  # type: ignore[arg-type]
        return _records(self.formats[name], columns, count).tobytes()

    def _merged_data(self) -> bytes:
        per_type = [np.concatenate(chunks) for chunks in self._chunks.values()]
        per_type = [records for records in per_type if len(records)]
        if not per_type:
            return b""
        times = np.concatenate(
            [r["TimeUS"] if "TimeUS" in (r.dtype.names or ()) else np.zeros(len(r), np.uint64) for r in per_type]
        )
        lengths = np.concatenate([np.full(len(r), r.dtype.itemsize, dtype=np.int64) for r in per_type])
        order = np.argsort(times, kind="stable")
        starts_in_order = np.zeros(len(order), dtype=np.int64)
        np.cumsum(lengths[order][:-1], out=starts_in_order[1:])
        starts = np.empty_like(starts_in_order)
        starts[order] = starts_in_order
        out = np.empty(int(lengths.sum()), dtype=np.uint8)
        first = 0
        chunk_records = 1 << 16
        for records in per_type:
            rows = records.view(np.uint8).reshape(len(records), records.dtype.itemsize)
            columns = np.arange(records.dtype.itemsize, dtype=np.int64)
            type_starts = starts[first : first + len(records)]
            for lo in range(0, len(records), chunk_records):
                hi = lo + chunk_records
                out[type_starts[lo:hi, None] + columns] = rows[lo:hi]
            first += len(records)
        return out.tobytes()


def _encode_column(
    message: str, label: str, char: str, values: npt.ArrayLike | Sequence[str], count: int
) -> npt.NDArray[Any]:
    spec = FORMAT_CHARS[char]
    target, divisor, elements = np.dtype(spec.element), spec.divisor, spec.count
    if target.kind == "S":
        encoded = []
        for text in values:  # type: ignore[union-attr]
            raw = str(text).encode("utf-8")
            if len(raw) > target.itemsize:
                raise SimulationError(
                    f"message {message} field {label}: {text!r} is longer than {target.itemsize} bytes"
                )
            encoded.append(raw)
        return np.array(encoded, dtype=target)
    array = np.asarray(values, dtype=np.float64 if target.kind == "f" or divisor else None)
    expected_shape = (count, elements) if elements > 1 else (count,)
    if array.shape != expected_shape:
        raise SimulationError(f"message {message} field {label}: expected shape {expected_shape}, got {array.shape}")
    if target.kind == "f":
        return array.astype(target)
    if divisor is not None:
        array = np.rint(array * divisor)
    elif array.dtype.kind == "f":
        array = np.rint(array)
    info = np.iinfo(target)
    as_float = array.astype(np.float64)
    bad = ~np.isfinite(as_float) | (as_float < info.min) | (as_float > info.max)
    if bad.any():
        value = np.asarray(values)[np.flatnonzero(bad.reshape(count, -1).any(axis=1))[0]].tolist()
        raise SimulationError(
            f"message {message} field {label}: value {value!r} does not fit format '{char}' "
            f"({info.min}..{info.max} after scaling)"
        )
    return array.astype(target)
