"""Wind-estimate errors as the thesis reports them, and the experimental floor of a campaign.

``wind_errors`` gives the ``metrics.json`` entry of DESIGN.md: RMSE per horizontal axis, the aggregate RMSE
(root mean square over both components), NRMSE (RMSE over the RMS of the true components), the RMSE of the
wind speed, and the RMSE of the direction (wrapped to +-180 deg, only where the true speed is at least
0.5 m/s, below which a direction means little), with the number of samples.

The floor is what no observer trained against a ground station can beat: the reference anemometer taken as
the wind at the drone (simulated campaigns, against the true wind there) and the disagreement of two stations
about 10 m apart (the thesis: 0.26 m/s, 73-80 % of its best model's error).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import polars as pl

__all__ = ["DIRECTION_MIN_SPEED", "experimental_floor", "wind_errors"]

DIRECTION_MIN_SPEED = 0.5

Array = npt.NDArray[np.float64]


def wind_errors(
    est_e: npt.ArrayLike, est_n: npt.ArrayLike, true_e: npt.ArrayLike, true_n: npt.ArrayLike
) -> dict[str, Any]:
    """Errors of estimated horizontal wind against a reference, over the samples where both are finite."""
    e, n, te, tn = (np.asarray(a, dtype=np.float64) for a in (est_e, est_n, true_e, true_n))
    valid = np.isfinite(e) & np.isfinite(n) & np.isfinite(te) & np.isfinite(tn)
    e, n, te, tn = e[valid], n[valid], te[valid], tn[valid]
    if not len(e):
        return {
            "rmse_e": None,
            "rmse_n": None,
            "rmse": None,
            "nrmse": None,
            "rmse_speed": None,
            "rmse_dir_deg": None,
            "n": 0,
        }
    rmse_e = float(np.sqrt(np.mean((e - te) ** 2)))
    rmse_n = float(np.sqrt(np.mean((n - tn) ** 2)))
    rmse = float(np.sqrt(0.5 * (rmse_e**2 + rmse_n**2)))
    signal = float(np.sqrt(0.5 * np.mean(te**2 + tn**2)))
    true_speed = np.hypot(te, tn)
    windy = true_speed >= DIRECTION_MIN_SPEED
    # Directions the wind comes from; the error wraps at +-180 deg.
    direction_error = np.rad2deg(np.arctan2(-e, -n) - np.arctan2(-te, -tn))
    direction_error = (direction_error + 180.0) % 360.0 - 180.0
    return {
        "rmse_e": rmse_e,
        "rmse_n": rmse_n,
        "rmse": rmse,
        "nrmse": rmse / signal if signal > 0 else None,
        "rmse_speed": float(np.sqrt(np.mean((np.hypot(e, n) - true_speed) ** 2))),
        "rmse_dir_deg": float(np.sqrt(np.mean(direction_error[windy] ** 2))) if windy.any() else None,
        "n": int(len(e)),
    }


def experimental_floor(state: pl.DataFrame, reference: str, other: str | None = None) -> dict[str, dict[str, Any]]:
    """The floor from a ``state`` view: ``truth`` (reference station vs the true wind at the drone, when the
    view has it) and ``stations`` (reference vs the other station, where both report)."""
    floor: dict[str, dict[str, Any]] = {}
    ref_e, ref_n = f"wind_e_{reference}", f"wind_n_{reference}"
    if "wind_true_e" in state.columns:
        floor["truth"] = wind_errors(state[ref_e], state[ref_n], state["wind_true_e"], state["wind_true_n"])
    if other is not None and f"wind_e_{other}" in state.columns:
        floor["stations"] = wind_errors(state[ref_e], state[ref_n], state[f"wind_e_{other}"], state[f"wind_n_{other}"])
    return floor
