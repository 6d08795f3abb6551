"""Wind-estimate errors as the thesis reports them, and the experimental floor of a campaign.

``wind_errors`` gives the ``metrics.json`` entry of DESIGN.md: RMSE per horizontal axis, the aggregate RMSE
(root mean square over both components), NRMSE (RMSE over the RMS of the true components), the RMSE of the
wind speed, and the RMSE of the direction (wrapped to +-180 deg, only where the true speed is at least
0.5 m/s, below which a direction means little), with the number of samples.

The floor is the error the reference itself carries: the reference anemometer taken as the wind at the drone
(simulated campaigns, against the true wind there) and the disagreement of two stations about 10 m apart (the
thesis: 0.26 m/s, 73-80 % of its best model's error). A score against the station cannot show an observer better
than that; a score against the truth can.

The time-series statistics of the thesis' figures: a NaN-aware centred moving average (RMSE versus averaging
window, fig 5.20), eq 7.1's moving-window RMSE, the maximum-likelihood Weibull fit of wind speeds (fig 5.21) and a
Welch power spectrum.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import polars as pl

__all__ = [
    "DIRECTION_MIN_SPEED",
    "experimental_floor",
    "moving_average",
    "moving_window_rmse",
    "power_spectrum",
    "weibull_fit",
    "weibull_pdf",
    "wind_errors",
]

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


def moving_average(values: npt.ArrayLike, width: int) -> Array:
    """Centred moving average over ``width`` samples, ignoring NaN; NaN where fewer than half the window is finite.

    ``width`` 1 returns the values unchanged. Both signals compared are averaged the same way (thesis fig 5.20).
    """
    x = np.asarray(values, dtype=np.float64)
    if width <= 1 or x.size == 0:
        return x.copy()
    finite = np.isfinite(x)
    sums = np.concatenate([[0.0], np.cumsum(np.where(finite, x, 0.0))])
    counts = np.concatenate([[0], np.cumsum(finite)])
    half = width // 2
    lo = np.clip(np.arange(x.size) - half, 0, x.size)
    hi = np.clip(np.arange(x.size) - half + width, 0, x.size)
    n = counts[hi] - counts[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (sums[hi] - sums[lo]) / n
    return np.where(n * 2 >= width, mean, np.nan)


def moving_window_rmse(
    est_e: npt.ArrayLike, est_n: npt.ArrayLike, true_e: npt.ArrayLike, true_n: npt.ArrayLike, width: int = 800
) -> Array:
    """Eq 7.1: RMSE over the ``width`` samples from each sample on (both axes pooled, NaN skipped).

    NaN where the window holds fewer than half its samples or runs past the end.
    """
    e, n, te, tn = (np.asarray(a, dtype=np.float64) for a in (est_e, est_n, true_e, true_n))
    squared = 0.5 * ((e - te) ** 2 + (n - tn) ** 2)
    if squared.size < width:
        return np.full(squared.size, np.nan)
    finite = np.isfinite(squared)
    sums = np.concatenate([[0.0], np.cumsum(np.where(finite, squared, 0.0))])
    counts = np.concatenate([[0], np.cumsum(finite)])
    out = np.full(squared.size, np.nan)
    k = squared.size - width + 1
    n_in = counts[width:] - counts[:k]
    with np.errstate(invalid="ignore", divide="ignore"):
        out[:k] = np.where(n_in * 2 >= width, np.sqrt((sums[width:] - sums[:k]) / n_in), np.nan)
    return out


def weibull_fit(speeds: npt.ArrayLike) -> tuple[float, float] | None:
    """Maximum-likelihood Weibull shape ``k`` and scale ``lambda`` of positive wind speeds (thesis fig 5.21).

    None with fewer than 10 positive finite samples. The shape solves
    ``sum(x^k ln x) / sum(x^k) - 1/k = mean(ln x)`` (monotone in k, so bisection on a log scale converges).
    """
    x = np.asarray(speeds, dtype=np.float64)
    x = x[np.isfinite(x) & (x > 0)]
    if x.size < 10 or np.ptp(x) == 0:
        return None
    logs = np.log(x)
    mean_log = float(logs.mean())
    scaled = logs - logs.max()  # x^k / max^k keeps the powers finite for large k

    def excess(k: float) -> float:
        w = np.exp(k * scaled)
        return float(np.sum(w * logs) / np.sum(w) - 1.0 / k - mean_log)

    low, high = 1e-2, 1e2
    for _ in range(100):
        mid = np.sqrt(low * high)
        if excess(mid) > 0:
            high = mid
        else:
            low = mid
    k = float(np.sqrt(low * high))
    scale = float(np.mean(x**k) ** (1.0 / k))
    return k, scale


def weibull_pdf(speed: npt.ArrayLike, shape: float, scale: float) -> Array:
    """The Weibull probability density at ``speed`` (0 below zero)."""
    v = np.asarray(speed, dtype=np.float64)
    z = np.clip(v, 0.0, None) / scale
    with np.errstate(divide="ignore", invalid="ignore"):
        pdf = shape / scale * z ** (shape - 1.0) * np.exp(-(z**shape))
    return np.where(v > 0, pdf, 0.0)


def power_spectrum(values: npt.ArrayLike, rate_hz: float, segment: int = 256) -> tuple[Array, Array]:
    """One-sided power spectral density (units^2/Hz) by Welch's method: Hann windows of ``segment`` samples,
    half overlapping, over the finite stretches of the signal (a gap ends a stretch), each segment's mean removed.

    Returns ``(frequencies, density)``; empty arrays when no stretch is ``segment`` samples long.
    """
    x = np.asarray(values, dtype=np.float64)
    window = np.hanning(segment)
    scale = 1.0 / (rate_hz * np.sum(window**2))
    finite = np.isfinite(x)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], finite.astype(np.int8), [0]])))
    total = np.zeros(segment // 2 + 1)
    count = 0
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        for s in range(start, stop - segment + 1, segment // 2):
            chunk = x[s : s + segment]
            spectrum = np.abs(np.fft.rfft((chunk - chunk.mean()) * window)) ** 2 * scale
            spectrum[1:-1] *= 2.0  # one-sided: fold the negative frequencies
            total += spectrum
            count += 1
    if count == 0:
        return np.zeros(0), np.zeros(0)
    return np.asarray(np.fft.rfftfreq(segment, 1.0 / rate_hz), dtype=np.float64), total / count
