"""System identification (sec 3.4): the thrust constant from a hover, and S C_D of the constant-drag law.

Thrust constant ``k``: in a steady hover the vertical drag is close to zero, so eq 2.3's vertical row
``D_u = R_33 k sum(omega_i^2) - m g - m a_u`` gives ``k = mean(m (g + a_u)) / mean(R_33 sum(omega_i^2))`` over the
hover's airborne rows (the thesis made the mean vertical drag zero, fig 3.8). By default the hover flight with the
least reference wind is used (wind makes vertical forces: translational lift, tilt), as the thesis used a low,
calm hover; ``flights`` picks others.

S C_D: the least-squares drag area of ``|V_a| = sqrt(2 |D| / (rho S C_D))`` with ``V_a = p_dot - V_w`` from the
reference station and the horizontal rotor-thrust drag of the ``features`` view, over the airborne rows of every
flight with a station (see :func:`windscope.models.baselines.fit_drag_area`).

Uncertainties: rows 0.25 s apart are strongly correlated, so the one-sigma uncertainty of each figure is a
delete-one-group jackknife over groups of consecutive :data:`BLOCK_S` blocks, not the formal least-squares error.
It is statistical only: wind still lifts a hovering rotor a little (translational lift), which biases ``k`` upward
by about 0.3 % at 3 m/s of wind in the simulator; hence the calmest hover.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import polars as pl

from windscope.errors import WarehouseError
from windscope.models.baselines import fit_drag_area
from windscope.models.data import flights_with_views, read_flight
from windscope.physics import GRAVITY, RPM_TO_RAD_S, rotation_matrix
from windscope.store.catalog import campaign_facts

__all__ = ["BLOCK_S", "Estimate", "IdentifyResult", "identify"]

Array = npt.NDArray[np.float64]
BLOCK_S = 10.0
_HOVER_SPEED = 1.0
_MIN_BLOCKS = 3
_JACKKNIFE_GROUPS = 20
_ROTORS = ("rpm_1", "rpm_2", "rpm_3", "rpm_4")


@dataclass(frozen=True)
class Estimate:
    """An identified parameter.

    Attributes:
        value: the estimate.
        std: its one-sigma uncertainty (block spread / sqrt(blocks)).
        blocks: the number of jackknife groups of blocks it was measured over.
        rows: the rows used.
        campaign_value: the value ``campaign.toml`` gives (None when it gives none).
        flights: the flights used.
    """

    value: float
    std: float
    blocks: int
    rows: int
    campaign_value: float | None
    flights: tuple[str, ...]

    @property
    def sigmas_from_campaign(self) -> float | None:
        """How many uncertainties the estimate lies from the campaign's value."""
        if self.campaign_value is None or not self.std > 0:
            return None
        return (self.value - self.campaign_value) / self.std


@dataclass(frozen=True)
class IdentifyResult:
    """What :func:`identify` found (``windscope identify --json``)."""

    campaign: str
    thrust_constant: Estimate | None
    drag_area: Estimate | None
    warnings: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        """JSON-able, with the distance to the campaign's values in sigmas."""
        out: dict[str, Any] = {"campaign": self.campaign, "warnings": list(self.warnings)}
        for name in ("thrust_constant", "drag_area"):
            value = getattr(self, name)
            out[name] = None if value is None else {**asdict(value), "sigmas_from_campaign": value.sigmas_from_campaign}
        return out


def _column(frame: pl.DataFrame, name: str) -> Array:
    return frame[name].cast(pl.Float64).fill_null(np.nan).to_numpy()


def _blocks(utc: npt.NDArray[np.int64], block_s: float) -> npt.NDArray[np.int64]:
    return np.asarray((utc - utc.min()) // int(block_s * 1e9), dtype=np.int64) if utc.size else utc


def _jackknife(estimate: Callable[[npt.NDArray[np.bool_]], float], block: npt.NDArray[np.int64]) -> tuple[float, int]:
    """Delete-one-group jackknife standard error of ``estimate`` over up to :data:`_JACKKNIFE_GROUPS` groups of
    consecutive blocks (rows within a block are correlated; blocks far apart are nearly independent)."""
    blocks = np.unique(block)
    groups = min(blocks.size, _JACKKNIFE_GROUPS)
    if groups < 2:
        return float("nan"), int(groups)
    group_of = np.searchsorted(blocks, block) * groups // blocks.size
    values = np.array([estimate(group_of != g) for g in range(groups)])
    return float(math.sqrt((groups - 1) / groups * np.sum((values - values.mean()) ** 2))), int(groups)


def _thrust_rows(state: pl.DataFrame, features: pl.DataFrame, mass: float) -> tuple[Array, Array, Array]:
    """Per airborne, slow row: x = R_33 sum(omega^2), y = m (g + a_u), and the row's utc_ns."""
    frame = state.join(features.select("utc_ns", "airborne"), on="utc_ns", how="left")
    R = rotation_matrix(_column(frame, "roll"), _column(frame, "pitch"), _column(frame, "yaw"))
    omega = np.column_stack([_column(frame, c) for c in _ROTORS]) * RPM_TO_RAD_S
    x = R[:, 2, 2] * np.sum(omega**2, axis=1)
    # The vertical acceleration from the GNSS velocity, not the IMU: an accelerometer bias of 0.05 m/s^2 (typical,
    # constant over a flight) is 0.5 % of g and would be 0.5 % of k; GNSS velocity has no such bias, and over a
    # hover its derivative averages to zero.
    utc_s = frame["utc_ns"].to_numpy().astype(np.float64) / 1e9
    vel_u = _column(frame, "vel_u")
    acc_u = np.gradient(vel_u, utc_s) if frame.height > 1 else np.full(frame.height, np.nan)
    y = mass * (GRAVITY + acc_u)
    speed = np.hypot(_column(frame, "vel_e"), _column(frame, "vel_n"))
    keep = frame["airborne"].fill_null(False).to_numpy() & (speed < _HOVER_SPEED) & np.isfinite(x) & np.isfinite(y)
    return x[keep], y[keep], frame["utc_ns"].to_numpy()[keep].astype(np.float64)


def identify(
    warehouse: str | os.PathLike[str],
    *,
    campaign: str | None = None,
    flights: Sequence[str] | None = None,
    block_s: float = BLOCK_S,
    progress: Callable[[str], None] | None = None,
) -> IdentifyResult:
    """Identify the thrust constant and S C_D of one campaign from its views.

    Args:
        warehouse: the warehouse (with views).
        campaign: the campaign (None: the only one in the warehouse).
        flights: the hover flight(s) for ``k`` (None: the calmest hover flight); S C_D uses every flight with a
            reference station either way.
        block_s: block length for the uncertainties.
        progress: called with a line per step.

    Raises:
        WarehouseError: no views, several campaigns and none named, or no hover rows.
    """
    say = progress or (lambda _text: None)
    where = os.fspath(warehouse)
    available = flights_with_views(where)
    campaigns = sorted({c for c, _ in available})
    if campaign is None:
        if len(campaigns) != 1:
            raise WarehouseError(f"{where}: campaigns {', '.join(campaigns)}; name one with --campaign")
        campaign = campaigns[0]
    facts = campaign_facts(where, campaign)
    mine = [f for c, f in available if c == campaign]
    if not mine:
        raise WarehouseError(
            f"{where}: no views of campaign {campaign!r}; campaigns with views: {', '.join(campaigns)}"
        )
    reference = facts.stations[0].id if facts.stations else None
    warnings: list[str] = []
    frames: dict[str, tuple[pl.DataFrame, pl.DataFrame]] = {}
    for f in mine:
        say(f"reading {campaign}/{f}")
        frames[f] = read_flight(where, campaign, f)

    def calm(f: str) -> float:
        state = frames[f][0]
        if reference is None or f"wind_e_{reference}" not in state.columns:
            return math.inf
        speed = np.hypot(_column(state, f"wind_e_{reference}"), _column(state, f"wind_n_{reference}"))
        return float(np.nanmean(speed)) if np.isfinite(speed).any() else math.inf

    if flights:
        unknown = sorted(set(flights) - set(mine))
        if unknown:
            raise WarehouseError(f"{where}: flight(s) {', '.join(unknown)} have no views in campaign {campaign}")
        hover = list(flights)
    else:
        hovers = [f for f in mine if f in facts.flights and facts.flights[f].pattern == "hover"]
        if not hovers:
            hovers = [
                f
                for f in mine
                if float(np.nanmean(np.hypot(*(_column(frames[f][0], c) for c in ("vel_e", "vel_n"))))) < _HOVER_SPEED
            ]
        hover = [min(hovers, key=calm)] if hovers else []
    thrust = None
    x_all: list[Array] = []
    y_all: list[Array] = []
    t_all: list[Array] = []
    for f in hover:
        x, y, t = _thrust_rows(*frames[f], facts.vehicle.mass_kg)
        x_all.append(x)
        y_all.append(y)
        t_all.append(t + 1e15 * len(t_all))  # flights never share a block
    if hover and sum(x.size for x in x_all):
        x, y, t = np.concatenate(x_all), np.concatenate(y_all), np.concatenate(t_all)
        block = _blocks(t.astype(np.int64), block_s)
        std, groups = _jackknife(lambda m: float(np.mean(y[m]) / np.mean(x[m])), block)
        if groups < _MIN_BLOCKS:
            warnings.append(f"thrust constant from only {groups} blocks of {block_s:g} s; fly a longer hover")
        thrust = Estimate(
            value=float(np.mean(y) / np.mean(x)),
            std=std,
            blocks=groups,
            rows=int(x.size),
            campaign_value=facts.vehicle.thrust_constant,
            flights=tuple(hover),
        )
    else:
        warnings.append("no airborne hover rows with rotor speeds; the thrust constant was not identified")

    drag = None
    if reference is None:
        warnings.append(f"campaign {campaign} has no anemometer station; S C_D was not identified")
    else:
        parts: dict[str, list[Array]] = {k: [] for k in ("d_e", "d_n", "a_e", "a_n", "t")}
        used = []
        for i, f in enumerate(mine):
            state, features = frames[f]
            if f"wind_e_{reference}" not in state.columns:
                continue
            joined = state.join(features.drop("campaign", "flight"), on="utc_ns", how="left")
            ok = joined["airborne"].fill_null(False).to_numpy()
            values = {
                "d_e": _column(joined, "drag_e"),
                "d_n": _column(joined, "drag_n"),
                "a_e": _column(joined, "vel_e") - _column(joined, f"wind_e_{reference}"),
                "a_n": _column(joined, "vel_n") - _column(joined, f"wind_n_{reference}"),
            }
            ok &= np.all([np.isfinite(v) for v in values.values()], axis=0)
            if ok.sum() == 0:
                continue
            used.append(f)
            for k, v in values.items():
                parts[k].append(v[ok])
            parts["t"].append(joined["utc_ns"].to_numpy()[ok].astype(np.float64) + 1e15 * i)
        if used:
            d_e, d_n, a_e, a_n, t = (np.concatenate(parts[k]) for k in ("d_e", "d_n", "a_e", "a_n", "t"))
            area, _ = fit_drag_area(d_e, d_n, a_e, a_n)
            block = _blocks(t.astype(np.int64), block_s)
            std, groups = _jackknife(lambda m: fit_drag_area(d_e[m], d_n[m], a_e[m], a_n[m])[0], block)
            drag = Estimate(
                value=area,
                std=std,
                blocks=groups,
                rows=int(d_e.size),
                campaign_value=None,
                flights=tuple(used),
            )
        else:
            warnings.append(f"no airborne rows with station {reference}'s wind; S C_D was not identified")
    return IdentifyResult(campaign=campaign, thrust_constant=thrust, drag_area=drag, warnings=tuple(warnings))
