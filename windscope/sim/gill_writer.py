"""Gill WindSonic (2-axis) and WindMaster (3-axis) ASCII writers for the campaign simulator.

Each line is what the logging computer writes: its UTC stamp (ISO 8601, milliseconds, ``Z``), one space,
then the instrument's sentence ``<STX>body<ETX>HH`` and CR LF, where ``HH`` is the XOR of the body bytes
(strictly between STX and ETX) in upper-case hex. Layouts, at 0.01 m/s resolution:

- WindSonic polar ``Q,DDD,SSS.SS,M,SS,`` (direction empty where it is NaN: below the speed threshold),
- WindSonic UV ``Q,+UUU.UU,+VVV.VV,M,SS,``,
- WindMaster UVW ``Q,+UUU.UU,+VVV.VV,+WWW.WW,M,+CCC.CC,+TTT.TT,SS,``,
- WindMaster polar ``Q,DDD,MMM.MM,+WWW.WW,M,+CCC.CC,+TTT.TT,SS,``.

The framing and the checksum rule are the reader's (:mod:`windscope.ingest.gill`), imported from it.

Sign convention (fixed by this project, the same in :mod:`windscope.ingest.gill`): U is the air velocity
toward the instrument's North mark, V toward its West; a polar direction D is where the wind comes from, so
in the instrument frame ``east = -S sin D = -V`` and ``north = -S cos D = U``.

All strings are built with numpy's vectorised string functions; nothing loops over lines in Python.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
import pyarrow as pa

from windscope.atomic import atomic_write_bytes
from windscope.errors import SimulationError
from windscope.ingest.gill import ETX, STX, sentence_checksums

__all__ = ["checksum_hex", "write_windmaster", "write_windsonic"]

_HEX = np.array([f"{value:02X}" for value in range(256)])


def write_windsonic(
    path: Path,
    stamps_ns: npt.ArrayLike,
    speed: npt.ArrayLike,
    direction_deg: npt.ArrayLike,
    status: npt.ArrayLike,
    *,
    mode: Literal["polar", "uv"] = "polar",
    unit_id: str = "Q",
    bad_checksum: npt.ArrayLike | None = None,
    stamp_prefix: bool = True,
) -> None:
    """Write a WindSonic log in polar or UV mode.

    Args:
        path: output file, written atomically.
        stamps_ns: the logging computer's UTC stamps, int ns (written to the millisecond).
        speed: horizontal wind speed (m/s).
        direction_deg: direction the wind comes from relative to the North mark (deg); NaN leaves the
            polar field empty, as the instrument does below its speed threshold (UV mode then writes 0, 0).
        status: status codes, integers (two decimal digits) or two-character strings, written as given.
        mode: ``"polar"`` (the instrument's default) or ``"uv"``.
        unit_id: the instrument's unit identifier letter.
        bad_checksum: lines whose checksum is written wrong (a deliberate transmission error).
        stamp_prefix: write the logging computer's stamp before each sentence.

    Raises:
        SimulationError: arrays of different lengths, a value too wide for its field, or an unknown mode.
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    n = stamps.shape[0]
    spd = _column("speed", speed, n)
    direction = _column("direction_deg", direction_deg, n)
    if mode == "polar":
        fields = [_direction_text(direction), _fixed("speed", spd, 3, signed=False)]
    elif mode == "uv":
        blown = np.radians(np.nan_to_num(direction))
        calm = np.isnan(direction)
        u = np.where(calm, 0.0, -spd * np.cos(blown))
        v = np.where(calm, 0.0, spd * np.sin(blown))
        fields = [_fixed("U", u, 3, signed=True), _fixed("V", v, 3, signed=True)]
    else:
        raise SimulationError(f"write_windsonic: mode must be 'polar' or 'uv', got {mode!r}")
    body_fields = [np.full(n, unit_id), *fields, np.full(n, "M"), _status_text(status, n)]
    _write_lines(Path(path), stamps, body_fields, bad_checksum, stamp_prefix)


# The positional signature is the simulator's contract (one array per instrument field).
def write_windmaster(
    path: Path,
    stamps_ns: npt.ArrayLike,
    u: npt.ArrayLike,
    v: npt.ArrayLike,
    w: npt.ArrayLike,
    speed_of_sound: npt.ArrayLike,
    sonic_temperature: npt.ArrayLike,
    status: npt.ArrayLike,
    *,
    mode: Literal["uvw", "polar"] = "uvw",
    unit_id: str = "Q",
    bad_checksum: npt.ArrayLike | None = None,
    stamp_prefix: bool = True,
) -> None:
    """Write a WindMaster log in UVW (mode 1) or polar (mode 2) form.

    Args:
        path: output file, written atomically.
        stamps_ns: the logging computer's UTC stamps, int ns (written to the millisecond).
        u: air velocity toward the instrument's North mark (m/s).
        v: air velocity toward the instrument's West (m/s).
        w: vertical air velocity, up (m/s).
        speed_of_sound: speed of sound (m/s).
        sonic_temperature: sonic temperature (degC).
        status: status codes, integers (two decimal digits) or two-character strings, written as given.
        mode: ``"uvw"`` or ``"polar"`` (direction empty where the horizontal speed rounds to zero).
        unit_id: the instrument's unit identifier letter.
        bad_checksum: lines whose checksum is written wrong (a deliberate transmission error).
        stamp_prefix: write the logging computer's stamp before each sentence.

    Raises:
        SimulationError: arrays of different lengths, a value too wide for its field, or an unknown mode.
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    n = stamps.shape[0]
    u_, v_, w_ = _column("u", u, n), _column("v", v, n), _column("w", w, n)
    if mode == "uvw":
        horizontal = [_fixed("u", u_, 3, signed=True), _fixed("v", v_, 3, signed=True)]
    elif mode == "polar":
        magnitude = np.hypot(u_, v_)
        direction = np.degrees(np.arctan2(v_, -u_)) % 360.0
        direction = np.where(np.rint(magnitude * 100) == 0, np.nan, direction)
        horizontal = [_direction_text(direction), _fixed("magnitude", magnitude, 3, signed=False)]
    else:
        raise SimulationError(f"write_windmaster: mode must be 'uvw' or 'polar', got {mode!r}")
    body_fields = [
        np.full(n, unit_id),
        *horizontal,
        _fixed("w", w_, 3, signed=True),
        np.full(n, "M"),
        _fixed("speed_of_sound", _column("speed_of_sound", speed_of_sound, n), 3, signed=True),
        _fixed("sonic_temperature", _column("sonic_temperature", sonic_temperature, n), 3, signed=True),
        _status_text(status, n),
    ]
    _write_lines(Path(path), stamps, body_fields, bad_checksum, stamp_prefix)


def checksum_hex(bodies: npt.NDArray[np.str_]) -> npt.NDArray[np.str_]:
    """The two-hex-digit XOR checksum of each sentence body (the text strictly between STX and ETX)."""
    return _HEX[_xor(bodies)]


def _xor(bodies: npt.NDArray[np.str_]) -> npt.NDArray[np.intp]:
    if np.any(np.strings.str_len(bodies) == 0):
        raise SimulationError("gill writer: empty sentence body")
    return sentence_checksums(pa.array(bodies, type=pa.large_string())).astype(np.intp)


def _column(name: str, values: npt.ArrayLike, n: int) -> npt.NDArray[np.float64]:
    array = np.asarray(values, dtype=np.float64)
    if array.shape != (n,):
        raise SimulationError(f"gill writer: '{name}' has shape {array.shape}, expected ({n},) like stamps_ns")
    return array


def _fixed(name: str, values: npt.NDArray[np.float64], int_digits: int, *, signed: bool) -> npt.NDArray[np.str_]:
    """``[+-]III.FF`` at 0.01 resolution, zero-padded to ``int_digits`` integer digits."""
    hundredths = np.rint(values * 100)
    limit = 10 ** (int_digits + 2)
    bad = ~np.isfinite(hundredths) | (np.abs(hundredths) >= limit)
    if not signed:
        bad |= hundredths < 0
    if np.any(bad):
        first = int(np.flatnonzero(bad)[0])
        raise SimulationError(
            f"gill writer: '{name}' value {float(values[first])!r} at line {first + 1} does not fit the field "
            f"({'+' if signed else ''}{'9' * int_digits}.99 at most)"
        )
    magnitude = np.abs(hundredths).astype(np.int64)
    whole = np.strings.zfill((magnitude // 100).astype(str), int_digits)
    text = np.strings.add(np.strings.add(whole, "."), np.strings.zfill((magnitude % 100).astype(str), 2))
    if signed:
        text = np.strings.add(np.where(hundredths < 0, "-", "+"), text)
    return text


def _direction_text(direction: npt.NDArray[np.float64]) -> npt.NDArray[np.str_]:
    calm = np.isnan(direction)
    degrees = np.rint(np.nan_to_num(direction)).astype(np.int64) % 360
    return np.where(calm, "", np.strings.zfill(degrees.astype(str), 3))


def _status_text(status: npt.ArrayLike, n: int) -> npt.NDArray[np.str_]:
    codes = np.asarray(status)
    if codes.shape != (n,):
        raise SimulationError(f"gill writer: 'status' has shape {codes.shape}, expected ({n},) like stamps_ns")
    text = codes.astype(str) if codes.dtype.kind in "US" else np.strings.zfill(codes.astype(np.int64).astype(str), 2)
    if np.any(np.strings.str_len(text) != 2):
        raise SimulationError("gill writer: every status must be two characters (00 OK, 01 ... fault codes)")
    return text


def _write_lines(
    path: Path,
    stamps: npt.NDArray[np.int64],
    body_fields: list[npt.NDArray[np.str_]],
    bad_checksum: npt.ArrayLike | None,
    stamp_prefix: bool,
) -> None:
    n = stamps.shape[0]
    body = body_fields[0]
    for field in body_fields[1:]:
        body = np.strings.add(np.strings.add(body, ","), field)
    body = np.strings.add(body, ",")
    checksum = _xor(body) if n else np.zeros(0, dtype=np.intp)
    if bad_checksum is not None:
        wrong = np.asarray(bad_checksum, dtype=bool)
        if wrong.shape != (n,):
            raise SimulationError(f"gill writer: 'bad_checksum' has shape {wrong.shape}, expected ({n},)")
        # Any other value is a transmission error; inverting the low bit keeps it a valid hex pair.
        checksum = np.where(wrong, checksum ^ 0x01, checksum)
    line = np.strings.add(np.strings.add(np.strings.add(STX, body), ETX), _HEX[checksum])
    if stamp_prefix:
        millis = (stamps + 500_000) // 1_000_000
        iso = np.datetime_as_string(millis.astype("datetime64[ms]"), unit="ms")
        line = np.strings.add(np.strings.add(iso, "Z "), line)
    text = "\r\n".join(line.tolist()) + ("\r\n" if n else "")
    atomic_write_bytes(path, text.encode("ascii"))
