"""GPS time to UTC, with the leap-second table.

GPS time started at 1980-01-06T00:00:00Z and does not count leap seconds; UTC = GPS - (GPS-UTC), the
difference growing by one at each leap second. pymavlink hard-codes 18 s; we look the value up by date
so logs from before 2017 come out right too.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["GPS_EPOCH_UNIX_S", "SECONDS_PER_WEEK", "gps_to_utc_ns", "gps_utc_offset_s", "utc_to_gps_ns"]

GPS_EPOCH_UNIX_S = 315_964_800
SECONDS_PER_WEEK = 604_800

# (UTC Unix time at which the new offset takes effect, GPS-UTC in seconds from then on).
_LEAPS = np.array(
    [
        (362_793_600, 1),  # 1981-07-01
        (394_329_600, 2),
        (425_865_600, 3),
        (489_024_000, 4),
        (567_993_600, 5),
        (631_152_000, 6),
        (662_688_000, 7),
        (709_948_800, 8),
        (741_484_800, 9),
        (773_020_800, 10),
        (820_454_400, 11),
        (867_715_200, 12),
        (915_148_800, 13),  # 1999-01-01
        (1_136_073_600, 14),  # 2006-01-01
        (1_230_768_000, 15),  # 2009-01-01
        (1_341_100_800, 16),  # 2012-07-01
        (1_435_708_800, 17),  # 2015-07-01
        (1_483_228_800, 18),  # 2017-01-01
    ],
    dtype=np.int64,
)


def gps_utc_offset_s(utc_unix_s: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """GPS-UTC (s) in force at the given UTC Unix times."""
    idx = np.searchsorted(_LEAPS[:, 0], np.asarray(utc_unix_s, dtype=np.int64), side="right")
    offsets = np.concatenate([[0], _LEAPS[:, 1]])
    return offsets[idx]


def gps_to_utc_ns(week: npt.ArrayLike, ms_of_week: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """UTC nanoseconds since the Unix epoch for GPS week and millisecond of week."""
    gps_unix_ms = (
        np.int64(GPS_EPOCH_UNIX_S) * 1000
        + np.asarray(week, dtype=np.int64) * (SECONDS_PER_WEEK * 1000)
        + np.asarray(ms_of_week, dtype=np.int64)
    )
    # Look the offset up at GPS time minus the current offset; near a leap second the two agree.
    leap = gps_utc_offset_s(gps_unix_ms // 1000 - 18)
    leap = gps_utc_offset_s(gps_unix_ms // 1000 - leap)
    return (gps_unix_ms - leap * 1000) * 1_000_000


def utc_to_gps_ns(utc_ns: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """GPS time (ns since the GPS epoch) for UTC nanoseconds since the Unix epoch."""
    u = np.asarray(utc_ns, dtype=np.int64)
    leap = gps_utc_offset_s(u // 1_000_000_000)
    return u + leap * 1_000_000_000 - np.int64(GPS_EPOCH_UNIX_S) * 1_000_000_000
