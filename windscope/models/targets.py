"""Training targets: what the observer is taught the wind at the drone is (``--target``).

- ``station``: the reference station's wind, as the thesis (the same row T-1, no correction).
- ``convection`` (eq 5.10): the reference station's wind shifted in time by the drone's along-wind distance from
  the station. Gusts travel with the mean wind ``U`` (Taylor's frozen turbulence), so with ``d = (p_A - p_D) . U/|U|``
  the horizontal distance the air still has to travel from the drone to the station, the wind at the drone at ``t``
  is the station's at ``t + d/|U|`` (upwind drone: later station readings; downwind: earlier). ``U`` is the
  station's wind averaged over :data:`MEAN_WIND_S`; the shift is limited to +-:data:`MAX_SHIFT_S` and not applied
  below :data:`MIN_MEAN_SPEED` (calm air carries no gust anywhere). The thesis prints eq 5.10 per axis
  (``dt_E = (p_DE - p_AE)/V_AwE``), which divides by near-zero components; the along-wind form is the same model
  without that singularity.
- ``stations-weighted`` (chapter 8's recommendation): every station that reports at that row, weighted by the
  inverse of its horizontal distance to the drone (at least :data:`MIN_DISTANCE_M`).

Station positions are the campaign's (``CampaignFacts.stations``, ENU metres from the site origin, like ``pos_*``).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import polars as pl

from windscope.errors import WindscopeError
from windscope.schemas.campaign import CampaignFacts

__all__ = ["MAX_SHIFT_S", "MEAN_WIND_S", "MIN_DISTANCE_M", "MIN_MEAN_SPEED", "TargetError", "target_series"]

Array = npt.NDArray[np.float64]
MEAN_WIND_S = 60.0
MAX_SHIFT_S = 30.0
MIN_MEAN_SPEED = 0.5
MIN_DISTANCE_M = 1.0
_NS = 1e9


class TargetError(WindscopeError):
    """A training target cannot be built (no such station, no station position, no station data)."""


def _station_wind(state: pl.DataFrame, station: str) -> Array:
    names = [f"wind_e_{station}", f"wind_n_{station}"]
    if any(n not in state.columns for n in names):
        raise TargetError(
            f"station {station!r} has no columns in the state view ({', '.join(names)}); "
            "give --reference one of the campaign's stations"
        )
    return np.column_stack([state[n].cast(pl.Float64).fill_null(np.nan).to_numpy() for n in names])


def _position(facts: CampaignFacts, station: str) -> Array:
    found = facts.station(station)
    if found is None:
        raise TargetError(
            f"campaign {facts.name}: no station {station!r}; stations: {', '.join(s.id for s in facts.stations)}"
        )
    return np.asarray(found.position[:2], dtype=np.float64)


def _moving_mean(values: Array, rows: int) -> Array:
    """Centred moving mean over ``rows`` rows, ignoring NaN (NaN where the whole span is NaN)."""
    ok = np.isfinite(values)
    filled = np.where(ok, values, 0.0)
    kernel = np.ones(max(rows, 1))
    total = np.apply_along_axis(lambda c: np.convolve(c, kernel, mode="same"), 0, filled)
    count = np.apply_along_axis(lambda c: np.convolve(c, kernel, mode="same"), 0, ok.astype(np.float64))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan)


def _convected(state: pl.DataFrame, facts: CampaignFacts, station: str) -> Array:
    utc = state["utc_ns"].to_numpy().astype(np.float64) / _NS
    wind = _station_wind(state, station)
    period = float(np.median(np.diff(utc))) if utc.size > 1 else 0.25
    mean = _moving_mean(wind, round(MEAN_WIND_S / period))
    speed = np.hypot(mean[:, 0], mean[:, 1])
    drone = np.column_stack([state[c].cast(pl.Float64).fill_null(np.nan).to_numpy() for c in ("pos_e", "pos_n")])
    ahead = _position(facts, station) - drone
    with np.errstate(invalid="ignore", divide="ignore"):
        along = (ahead * mean).sum(axis=1) / speed
        shift = np.clip(along / speed, -MAX_SHIFT_S, MAX_SHIFT_S)
    shift = np.where(speed >= MIN_MEAN_SPEED, shift, 0.0)
    at = utc + shift
    ok = np.isfinite(wind).all(axis=1)
    out = np.full_like(wind, np.nan)
    if ok.sum() < 2:
        return out
    for j in range(2):
        out[:, j] = np.interp(at, utc[ok], wind[ok, j], left=np.nan, right=np.nan)
    out[~np.isfinite(at)] = np.nan
    return out


def _weighted(state: pl.DataFrame, facts: CampaignFacts) -> Array:
    drone = np.column_stack([state[c].cast(pl.Float64).fill_null(np.nan).to_numpy() for c in ("pos_e", "pos_n")])
    total = np.zeros((state.height, 2))
    weight = np.zeros(state.height)
    for station in facts.stations:
        if f"wind_e_{station.id}" not in state.columns:
            continue
        wind = _station_wind(state, station.id)
        distance = np.maximum(np.hypot(*(drone - np.asarray(station.position[:2])).T), MIN_DISTANCE_M)
        w = np.where(np.isfinite(wind).all(axis=1) & np.isfinite(distance), 1.0 / distance, 0.0)
        total += np.nan_to_num(wind) * w[:, None]
        weight += w
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(weight[:, None] > 0, total / weight[:, None], np.nan)


def target_series(state: pl.DataFrame, facts: CampaignFacts, target: str, reference: str) -> Array:
    """The target wind (east, north) at every row of one flight's ``state`` (time-sorted), NaN where unknown.

    Args:
        state: one flight's ``state`` rows sorted by ``utc_ns``.
        facts: the campaign's facts (station positions).
        target: ``station``, ``convection`` or ``stations-weighted``.
        reference: the reference station id (``station`` and ``convection``).
    """
    if target == "station":
        return _station_wind(state, reference)
    if target == "convection":
        return _convected(state, facts, reference)
    if target == "stations-weighted":
        return _weighted(state, facts)
    raise TargetError(f"target {target!r} unknown; choose station, convection or stations-weighted")
