"""Writer of our rotor-speed logger's CSV (the format is defined in :mod:`windscope.ingest.rpmlog`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from windscope.atomic import atomic_write_bytes
from windscope.errors import SimulationError
from windscope.ingest.rpmlog import BANNER, RTC_START, STAMP_COLUMN
from windscope.schemas.streams import MAX_ROTORS

__all__ = ["write_rpm_log"]


def write_rpm_log(
    path: Path,
    rtc_start_s: int,
    millis: npt.ArrayLike,
    edge_counts: npt.ArrayLike,
    *,
    window_ms: int = 250,
    pulses_per_rev: int = 21,
) -> None:
    """Write a rotor-speed log as the Arduino logger does.

    Args:
        path: output file, written atomically.
        rtc_start_s: the RTC's time at power-on, whole seconds since the Unix epoch (UTC).
        millis: ``millis()`` at the end of each counting window.
        edge_counts: hall-sensor edges per window, shape ``(n, rotors)``.
        window_ms: counting window length (ms).
        pulses_per_rev: sensor edges per rotor revolution.

    Raises:
        SimulationError: shapes disagree, counts are negative or there are more rotors than the schema holds.
    """
    stamps = np.asarray(millis, dtype=np.int64)
    counts = np.asarray(edge_counts, dtype=np.int64)
    if counts.ndim != 2 or counts.shape[0] != stamps.shape[0]:
        raise SimulationError(
            f"write_rpm_log: edge_counts has shape {counts.shape}, expected ({stamps.shape[0]}, rotors)"
        )
    if counts.shape[1] > MAX_ROTORS:
        raise SimulationError(f"write_rpm_log: {counts.shape[1]} rotors, the rotors stream holds {MAX_ROTORS}")
    if np.any(counts < 0):
        raise SimulationError("write_rpm_log: edge counts cannot be negative")
    if window_ms <= 0 or pulses_per_rev <= 0:
        raise SimulationError("write_rpm_log: window_ms and pulses_per_rev must be positive")
    # rpm = edges * 60 / (pulses_per_rev * window_s), written with 2 decimals, built in hundredths so that
    # the text is exact and the formatting vectorises.
    hundredths = np.rint(counts * (60.0 * 100.0 * 1000.0 / (pulses_per_rev * window_ms))).astype(np.int64)
    rows = stamps.astype(str)
    if rows.size:  # np.strings.zfill reduces over its input and fails on an empty one
        rpm_text = np.strings.add(
            np.strings.add((hundredths // 100).astype(str), "."), np.strings.zfill((hundredths % 100).astype(str), 2)
        )
        for rotor in range(counts.shape[1]):
            rows = np.strings.add(np.strings.add(rows, ","), rpm_text[:, rotor])
    start = np.datetime_as_string(np.datetime64(int(rtc_start_s), "s")).replace("T", " ")
    header = [
        BANNER,
        f"# {RTC_START}: {start}",
        f"# window_ms: {window_ms}",
        f"# pulses_per_rev: {pulses_per_rev}",
        ",".join([STAMP_COLUMN, *(f"rpm_{i + 1}" for i in range(counts.shape[1]))]),
    ]
    text = "\n".join(header + rows.tolist()) + "\n"
    atomic_write_bytes(Path(path), text.encode("ascii"))
