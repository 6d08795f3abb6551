"""Campaigns for testing the time base on vehicles, sensors and patterns it was not tuned to.

:func:`matrix_config` builds one small campaign: a vehicle preset, a sensor preset and one flight per pattern
(periodic ones whose time matches have several peaks, and a steady hover with almost no signal), each with
its own wind. ``tests/ingest/test_clock_matrix.py`` and ``benchmarks/bench_clocks.py`` fly them over many seeds.
"""

from __future__ import annotations

from dataclasses import replace

from windscope.sim.config import SENSOR_PRESETS, VEHICLE_PRESETS, FlightSpec, SimConfig, quick_config

__all__ = ["MATRIX_PATTERNS", "matrix_config"]

MATRIX_PATTERNS = ("hover", "circle", "square", "figure8", "steady")
_WINDS = ((2.0, 270.0), (4.0, 90.0), (1.0, 225.0), (3.0, 135.0), (5.5, 240.0))


def matrix_config(
    seed: int,
    vehicle: str,
    sensors: str = "thesis",
    *,
    minutes: float = 5.0,
    patterns: tuple[str, ...] = MATRIX_PATTERNS,
) -> SimConfig:
    """One campaign: ``vehicle`` and ``sensors`` presets, one flight of ``minutes`` per pattern, on one day."""
    flights = tuple(
        FlightSpec(
            id=f"2024-05-14_f{i + 1}",
            date="2024-05-14",
            start_utc=f"{10 + i:02d}:00:00",
            pattern=pattern,
            airborne_s=minutes * 60.0,
            wind_speed=_WINDS[i % len(_WINDS)][0],
            wind_from_deg=_WINDS[i % len(_WINDS)][1],
            speed_mps=3.0,
            radius_m=6.0,
            notes=f"{pattern} by the {vehicle} vehicle, {sensors} sensors",
        )
        for i, pattern in enumerate(patterns)
    )
    return replace(
        quick_config(seed),
        campaign=f"matrix-{vehicle}-{sensors}",
        vehicle=VEHICLE_PRESETS[vehicle],
        rates=SENSOR_PRESETS[sensors],
        flights=flights,
        test_flights=(flights[0].id,),
    )
