"""u-blox UBX NAV-PVT writer for the campaign simulator.

Each epoch becomes one NAV-PVT frame (class 0x01, id 0x07, 92-byte payload): ``B5 62 01 07 5C 00``, the
payload, then the 8-bit Fletcher checksum ``CK_A CK_B`` over class, id, length and payload. The whole file
is one numpy structured array of complete frames; the checksum is computed for all frames at once.

As real receivers do, the UTC fields (year..sec) hold the epoch rounded to the nearest second and
``nano`` (signed, -5e8..5e8) the remainder, so ``UTC = year..sec + nano``; ``iTOW`` is the GPS time of week
of the epoch in milliseconds. ``nmea_every=N`` appends a ``$GNGGA`` sentence after every Nth frame, as
receivers configured to output both protocols do.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from windscope.atomic import atomic_write_bytes
from windscope.errors import SimulationError
from windscope.ingest.common import xor_of
from windscope.ingest.gpstime import SECONDS_PER_WEEK, utc_to_gps_ns
from windscope.ingest.ubx import NAV_PVT_PAYLOAD_DTYPE, fletcher8

__all__ = ["NAV_PVT_FRAME_DTYPE", "write_nav_pvt"]

NAV_PVT_FRAME_DTYPE = np.dtype(
    [
        ("sync", "u1", (2,)),
        ("msg_class", "u1"),
        ("msg_id", "u1"),
        ("length", "<u2"),
        ("payload", NAV_PVT_PAYLOAD_DTYPE),
        ("ck_a", "u1"),
        ("ck_b", "u1"),
    ]
)

_VALID_DATE, _VALID_TIME, _FULLY_RESOLVED = 0x01, 0x02, 0x04
_GNSS_FIX_OK, _DIFF_SOLN = 0x01, 0x02
# confirmedAvai, confirmedDate, confirmedTime: receivers with a fix report the date and time as confirmed.
_CONFIRMED = 0xE0
_DEFAULT_T_ACC_NS = 25.0
_DEFAULT_P_DOP = 1.4
_NS_PER_S = 1_000_000_000


def write_nav_pvt(
    path: Path,
    utc_ns: npt.ArrayLike,
    *,
    lat_deg: npt.ArrayLike,
    lon_deg: npt.ArrayLike,
    height_m: npt.ArrayLike,
    hmsl_m: npt.ArrayLike,
    vel_n: npt.ArrayLike,
    vel_e: npt.ArrayLike,
    vel_d: npt.ArrayLike,
    h_acc_m: npt.ArrayLike,
    v_acc_m: npt.ArrayLike,
    s_acc_mps: npt.ArrayLike,
    fix_type: npt.ArrayLike,
    carr_soln: npt.ArrayLike,
    num_sv: npt.ArrayLike,
    t_acc_ns: npt.ArrayLike | None = None,
    p_dop: npt.ArrayLike | None = None,
    nmea_every: int = 0,
    diff_soln: npt.ArrayLike | None = None,
    valid_utc: npt.ArrayLike | None = None,
) -> None:
    """Write a UBX log of NAV-PVT epochs, optionally interleaved with ``$GNGGA`` sentences.

    Args:
        path: output file, written atomically (temporary file, then rename).
        utc_ns: epoch times, int64 ns since the Unix epoch (UTC).
        lat_deg: latitude (deg).
        lon_deg: longitude (deg).
        height_m: height above the ellipsoid (m).
        hmsl_m: height above mean sea level (m).
        vel_n: NED velocity north (m/s).
        vel_e: NED velocity east (m/s).
        vel_d: NED velocity down (m/s).
        h_acc_m: horizontal accuracy estimate (m).
        v_acc_m: vertical accuracy estimate (m).
        s_acc_mps: speed accuracy estimate (m/s).
        fix_type: UBX fixType (0 none, 1 dead reckoning, 2 2-D, 3 3-D, 4 GNSS+DR, 5 time only).
        carr_soln: carrier-phase solution (0 none, 1 RTK float, 2 RTK fixed).
        num_sv: satellites used.
        t_acc_ns: time accuracy estimate (ns); 25 ns when not given.
        p_dop: position DOP; 1.4 when not given.
        nmea_every: write a ``$GNGGA`` sentence after every Nth epoch (0: none).
        diff_soln: differential corrections applied; defaults to ``carr_soln > 0`` (RTK implies corrections).
        valid_utc: epochs whose date and time are valid; all when not given. Invalid epochs get
            validDate, validTime and fullyResolved cleared, as a receiver before its first fix does.

    Raises:
        SimulationError: arrays of different lengths, or a value outside its field's range (names the field).
    """
    times = np.asarray(utc_ns, dtype=np.int64)
    n = times.shape[0]
    columns = {
        "lat_deg": lat_deg,
        "lon_deg": lon_deg,
        "height_m": height_m,
        "hmsl_m": hmsl_m,
        "vel_n": vel_n,
        "vel_e": vel_e,
        "vel_d": vel_d,
        "h_acc_m": h_acc_m,
        "v_acc_m": v_acc_m,
        "s_acc_mps": s_acc_mps,
        "fix_type": fix_type,
        "carr_soln": carr_soln,
        "num_sv": num_sv,
        "t_acc_ns": np.full(n, _DEFAULT_T_ACC_NS) if t_acc_ns is None else t_acc_ns,
        "p_dop": np.full(n, _DEFAULT_P_DOP) if p_dop is None else p_dop,
        "diff_soln": np.asarray(carr_soln) > 0 if diff_soln is None else diff_soln,
        "valid_utc": np.ones(n, dtype=bool) if valid_utc is None else valid_utc,
    }
    values = {name: np.asarray(v, dtype=np.float64) for name, v in columns.items()}
    for name, v in values.items():
        if v.shape != (n,):
            raise SimulationError(f"write_nav_pvt: '{name}' has shape {v.shape}, expected ({n},) like utc_ns")
    if nmea_every < 0:
        raise SimulationError(f"write_nav_pvt: nmea_every must be >= 0, got {nmea_every}")

    frames = np.zeros(n, dtype=NAV_PVT_FRAME_DTYPE)
    frames["sync"] = (0xB5, 0x62)
    frames["msg_class"] = 0x01
    frames["msg_id"] = 0x07
    frames["length"] = NAV_PVT_PAYLOAD_DTYPE.itemsize
    _fill_payload(frames["payload"], times, values)
    raw = frames.view(np.uint8).reshape(n, NAV_PVT_FRAME_DTYPE.itemsize)
    ck_a, ck_b = fletcher8(raw[:, 2:-2])
    frames["ck_a"] = ck_a
    frames["ck_b"] = ck_b

    data = _interleave_gga(frames, times, values, nmea_every) if nmea_every and n else frames.tobytes()
    atomic_write_bytes(Path(path), data)


def _fill_payload(
    payload: npt.NDArray[np.void], times: npt.NDArray[np.int64], v: dict[str, npt.NDArray[np.float64]]
) -> None:
    gps_ns = utc_to_gps_ns(times)
    week_ms = SECONDS_PER_WEEK * 1000
    seconds = (times + _NS_PER_S // 2) // _NS_PER_S
    nano = times - seconds * _NS_PER_S
    year, month, day = _civil_from_days(seconds // 86_400)
    second_of_day = seconds % 86_400
    valid = v["valid_utc"] != 0
    fix = v["fix_type"]
    gspeed = np.hypot(v["vel_n"], v["vel_e"])
    head_mot = np.degrees(np.arctan2(v["vel_e"], v["vel_n"])) % 360.0
    # Heading from velocity is only as good as speed accuracy over speed; receivers cap it at 180 deg.
    head_acc = np.minimum(np.degrees(v["s_acc_mps"] / np.maximum(gspeed, 1e-3)), 180.0)
    flags = (
        np.where((fix >= 2) & (fix <= 4), _GNSS_FIX_OK, 0)
        | np.where(v["diff_soln"] != 0, _DIFF_SOLN, 0)
        | (v["carr_soln"].astype(np.int64) << 6)
    )
    fields: dict[str, tuple[str, npt.NDArray[np.float64] | npt.NDArray[np.int64]]] = {
        "iTOW": ("utc_ns", ((gps_ns + 500_000) // 1_000_000) % week_ms),
        "year": ("utc_ns", year),
        "month": ("utc_ns", month),
        "day": ("utc_ns", day),
        "hour": ("utc_ns", second_of_day // 3600),
        "min": ("utc_ns", second_of_day // 60 % 60),
        "sec": ("utc_ns", second_of_day % 60),
        "valid": ("valid_utc", np.where(valid, _VALID_DATE | _VALID_TIME | _FULLY_RESOLVED, 0)),
        "tAcc": ("t_acc_ns", v["t_acc_ns"]),
        "nano": ("utc_ns", nano),
        "fixType": ("fix_type", fix),
        "flags": ("carr_soln", flags),
        "flags2": ("valid_utc", np.where(valid, _CONFIRMED, 0)),
        "numSV": ("num_sv", v["num_sv"]),
        "lon": ("lon_deg", v["lon_deg"] * 1e7),
        "lat": ("lat_deg", v["lat_deg"] * 1e7),
        "height": ("height_m", v["height_m"] * 1e3),
        "hMSL": ("hmsl_m", v["hmsl_m"] * 1e3),
        "hAcc": ("h_acc_m", v["h_acc_m"] * 1e3),
        "vAcc": ("v_acc_m", v["v_acc_m"] * 1e3),
        "velN": ("vel_n", v["vel_n"] * 1e3),
        "velE": ("vel_e", v["vel_e"] * 1e3),
        "velD": ("vel_d", v["vel_d"] * 1e3),
        "gSpeed": ("vel_n", gspeed * 1e3),
        "headMot": ("vel_e", head_mot * 1e5),
        "sAcc": ("s_acc_mps", v["s_acc_mps"] * 1e3),
        "headAcc": ("s_acc_mps", head_acc * 1e5),
        "pDOP": ("p_dop", v["p_dop"] * 100),
    }
    for field, (source, value) in fields.items():
        payload[field] = _checked(field, source, value, payload.dtype[field])
    if np.any((fix < 0) | (fix > 5)):
        raise SimulationError("write_nav_pvt: 'fix_type' must be a UBX fixType 0..5")
    if np.any((v["carr_soln"] < 0) | (v["carr_soln"] > 2)):
        raise SimulationError("write_nav_pvt: 'carr_soln' must be 0 (none), 1 (float) or 2 (fixed)")


def _checked(
    field: str, source: str, value: npt.NDArray[np.float64] | npt.NDArray[np.int64], dtype: np.dtype[np.integer[Any]]
) -> npt.NDArray[np.int64]:
    rounded = np.rint(value)
    info = np.iinfo(dtype)
    bad = ~np.isfinite(rounded) | (rounded < info.min) | (rounded > info.max)
    if np.any(bad):
        first = int(np.flatnonzero(bad)[0])
        raise SimulationError(
            f"write_nav_pvt: NAV-PVT field '{field}' (from '{source}') is out of range at epoch {first}: "
            f"{float(value[first])!r} does not fit {dtype.name} [{info.min}, {info.max}]"
        )
    return rounded.astype(np.int64)


def _civil_from_days(days: npt.NDArray[np.int64]) -> tuple[npt.NDArray[np.int64], ...]:
    """Gregorian (year, month, day) from days since 1970-01-01."""
    dates = days.astype("datetime64[D]")
    months = dates.astype("datetime64[M]")
    year = dates.astype("datetime64[Y]").astype(np.int64) + 1970
    month = months.astype(np.int64) % 12 + 1
    day = (dates - months.astype("datetime64[D]")).astype(np.int64) + 1
    return year, month, day


def _interleave_gga(
    frames: npt.NDArray[np.void],
    times: npt.NDArray[np.int64],
    v: dict[str, npt.NDArray[np.float64]],
    every: int,
) -> bytes:
    after = np.arange(every - 1, times.shape[0], every)
    sentences = _gga_sentences(times[after], {name: col[after] for name, col in v.items()})
    frame_bytes = frames.tobytes()
    size = NAV_PVT_FRAME_DTYPE.itemsize
    cuts = np.concatenate([[0], (after + 1) * size, [len(frame_bytes)]])
    parts: list[bytes] = []
    for k, sentence in enumerate(sentences):
        parts.append(frame_bytes[cuts[k] : cuts[k + 1]])
        parts.append(sentence)
    parts.append(frame_bytes[cuts[-2] : cuts[-1]])
    return b"".join(parts)


def _gga_sentences(times: npt.NDArray[np.int64], v: dict[str, npt.NDArray[np.float64]]) -> list[bytes]:
    """``$GNGGA`` sentences for the given epochs (one per epoch; only every Nth epoch, so not a hot path)."""
    centis = (times + 5_000_000) // 10_000_000 % 8_640_000
    quality = np.select(
        [v["fix_type"] < 2, v["carr_soln"] == 2, v["carr_soln"] == 1, v["diff_soln"] != 0, v["fix_type"] == 1],
        [0, 4, 5, 2, 6],
        default=1,
    )
    bodies = []
    for k in range(times.shape[0]):
        c = int(centis[k])
        hhmmss = f"{c // 360_000:02d}{c // 6000 % 60:02d}{c // 100 % 60:02d}.{c % 100:02d}"
        lat, lon = float(v["lat_deg"][k]), float(v["lon_deg"][k])
        lat_txt = f"{_nmea_angle(lat, 2)},{'N' if lat >= 0 else 'S'}"
        lon_txt = f"{_nmea_angle(lon, 3)},{'E' if lon >= 0 else 'W'}"
        separation = float(v["height_m"][k] - v["hmsl_m"][k])
        bodies.append(
            f"GNGGA,{hhmmss},{lat_txt},{lon_txt},{int(quality[k])},{int(v['num_sv'][k]):02d},"
            f"{float(v['p_dop'][k]):.2f},{float(v['hmsl_m'][k]):.1f},M,{separation:.1f},M,,"
        )
    # The NMEA checksum: the XOR of the bytes between '$' and '*', the rule the readers check.
    offsets = np.cumsum([0, *(len(body) for body in bodies)])
    checksums = xor_of(np.frombuffer("".join(bodies).encode("ascii"), dtype=np.uint8), offsets)
    return [f"${body}*{checksum:02X}\r\n".encode("ascii") for body, checksum in zip(bodies, checksums, strict=True)]


def _nmea_angle(degrees: float, degree_digits: int) -> str:
    """``dddmm.mmmmm`` from decimal degrees, rounded in minutes so that 59.999995' carries into the degrees."""
    minutes_e5 = round(abs(degrees) * 60 * 100_000)
    whole, rest = divmod(minutes_e5, 60 * 100_000)
    return f"{whole:0{degree_digits}d}{rest // 100_000:02d}.{rest % 100_000:05d}"
