"""Clock models: how a device's own time stamps map to UTC.

For a device stamp ``d`` (seconds on the device clock) and ``d0`` the device's first stamp in the
flight, ``utc = d + offset_s + drift_ppm * 1e-6 * (d - d0)``. This is the convention of the
simulator's ``truth/clocks.json`` and of ``windscope sync --json``. Arithmetic on stamps is done in
integer nanoseconds so that a 1.6e9 s offset loses no precision.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["VERDICTS", "ClockModel"]


#: The verdicts a clock estimate can carry (``ClockModel.verdict``), in the order of trust.
VERDICTS = ("ok", "prior", "weak", "ambiguous", "rejected-drift", "none")


@dataclass(frozen=True, kw_only=True)
class ClockModel:
    """``utc_ns = device_ns + offset_ns + drift_ppm * 1e-6 * (device_ns - d0_ns)``.

    ``method`` says how it was found (``"gps-week-ms"``, ``"gnss-epoch"``, ``"logger-stamp"``,
    ``"rtc-start"``, ``"imu-vs-gnss-velocity"``, ``"thrust-vs-specific-force"``, ``"manual"``);
    ``uncertainty_s`` is a one-sigma estimate of the offset error; ``confidence`` in [0, 1] says how
    sharply the data constrained it (1 for a device with its own absolute time). Where the drift was
    estimated, ``drift_uncertainty_ppm`` is its one-sigma error and ``pivot_ns`` the device time at which the
    offset is best known (mid-flight), so a better drift can later be applied without moving that point.

    ``verdict`` says how far the model can be trusted (one of :data:`VERDICTS`):

    - ``"ok"``: the device's own absolute time, or a physics match whose cost curve had one sharp minimum
      inside the prior; the uncertainty is honest;
    - ``"prior"``: no usable physics match; the device's own clock (RTC start, logger stamps) is kept with
      its own uncertainty;
    - ``"weak"``: the physics match was too flat to sharpen the prior; the prior was kept and a warning given;
    - ``"ambiguous"``: the cost curve had rival minima of similar depth inside the prior; the prior was kept
      and a warning given;
    - ``"rejected-drift"``: the offset is fine but the measured drift was outside the physical bound of a
      crystal (±200 ppm); the pooled or prior drift was kept and a warning given;
    - ``"none"``: no absolute time at all (``utc_ns = device_ns``).
    """

    offset_ns: int
    drift_ppm: float
    d0_ns: int
    uncertainty_s: float
    method: str
    confidence: float = 1.0
    note: str = ""
    drift_uncertainty_ppm: float = 0.0
    pivot_ns: int | None = None
    verdict: str = "ok"

    @property
    def offset_s(self) -> float:
        return self.offset_ns / 1e9

    def to_utc(self, device_ns: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
        """Map device stamps (ns) to UTC (ns)."""
        d = np.asarray(device_ns, dtype=np.int64)
        elapsed = (d - self.d0_ns).astype(np.float64)
        correction = np.rint(elapsed * (self.drift_ppm * 1e-6)).astype(np.int64)
        return d + np.int64(self.offset_ns) + correction

    def to_device(self, utc_ns: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
        """The inverse of :meth:`to_utc` (to well under a nanosecond for |drift| < 1000 ppm)."""
        u = np.asarray(utc_ns, dtype=np.int64)
        elapsed = (u - self.offset_ns - self.d0_ns).astype(np.float64) / (1.0 + self.drift_ppm * 1e-6)
        return self.d0_ns + np.rint(elapsed).astype(np.int64)

    def shifted(self, delta_ns: int, **changes: Any) -> ClockModel:
        """This model with its offset moved by ``delta_ns`` and any other field replaced."""
        return replace(self, offset_ns=self.offset_ns + int(delta_ns), **changes)

    def to_dict(self) -> dict[str, Any]:
        """The ``windscope sync --json`` shape, plus the fields needed to rebuild the model."""
        out = asdict(self)
        out["offset_s"] = self.offset_s
        return out
