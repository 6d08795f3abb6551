"""How far estimated clock models are from the simulator's truth: errors, coverage and honesty, per clock.

Used by the time base's tests and by ``benchmarks/bench_clocks.py``; it reads ``truth/clocks.json`` and the
airborne flags of ``truth/wind.parquet`` of a simulated campaign folder.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq

from windscope.ingest.timebase import DRIFT_LIMIT_PPM, ClockEstimate

__all__ = ["ClockCheck", "check_clocks"]


@dataclass(frozen=True)
class ClockCheck:
    """One (flight, device) clock against the truth."""

    flight: str
    device: str
    method: str
    verdict: str
    offset_error_s: float
    drift_error_ppm: float
    uncertainty_s: float
    drift_ppm: float
    warned: bool  # a warning or a verdict other than "ok" came with the estimate
    airborne_s: float

    @property
    def covered(self) -> bool:
        """The true offset lies within the reported 2 sigma."""
        return abs(self.offset_error_s) <= 2.0 * self.uncertainty_s + 1e-9

    @property
    def impossible_drift(self) -> bool:
        """The applied drift is outside what a crystal can do."""
        return abs(self.drift_ppm) > DRIFT_LIMIT_PPM


def check_clocks(root: str | Path, estimates: Mapping[str, Mapping[str, ClockEstimate]]) -> list[ClockCheck]:
    """Every estimated clock of a simulated campaign against ``truth/clocks.json``."""
    folder = Path(root)
    truth = json.loads((folder / "truth" / "clocks.json").read_text(encoding="utf-8"))
    flags = pq.read_table(folder / "truth" / "wind.parquet", columns=["flight", "utc_ns", "airborne"])
    out = []
    for flight, devices in estimates.items():
        rows = flags.filter(pc.equal(flags.column("flight"), flight))
        stamps = rows.column("utc_ns").to_numpy()
        step_s = float(np.median(np.diff(stamps))) / 1e9 if len(stamps) > 1 else 0.0
        airborne_s = float(np.sum(rows.column("airborne").to_numpy(zero_copy_only=False))) * step_s
        for device, estimate in devices.items():
            true = truth[flight][device]
            model = estimate.model
            out.append(
                ClockCheck(
                    flight=flight,
                    device=device,
                    method=model.method,
                    verdict=model.verdict,
                    offset_error_s=model.offset_s - float(true["offset_s"]),
                    drift_error_ppm=model.drift_ppm - float(true["drift_ppm"]),
                    uncertainty_s=model.uncertainty_s,
                    drift_ppm=model.drift_ppm,
                    warned=bool(estimate.warnings) or model.verdict != "ok",
                    airborne_s=airborne_s,
                )
            )
    return out
