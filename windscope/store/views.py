"""Feature views of a warehouse: ``state``, ``features`` and ``examples`` (CLI: ``windscope views --warehouse WH``).

Each view is a Delta table ``WH/tables/<view>/`` partitioned by campaign and flight, holding committed flights only
(those in the catalog). :func:`materialise_views` rewrites all three; the commit metadata records the catalog
version and the parameters they were built from. Flights are processed one at a time and committed a few flights
per commit (the first replaces the table, the rest append; the last carries ``"final": true``), so memory is
bounded by a few flights, not by the campaign; a run is complete when its last commit lands.

``state`` (one row per interval of a UTC grid at ``rate_hz``, per flight; a flight's grid never reaches another
flight). Interval ``k`` is ``[utc_ns - T/2, utc_ns + T/2)``; the grid's phase is the reference station's sample phase,
so that 4 Hz anemometer samples fall in the middle of their interval rather than on an edge. Rules per signal:

- IMU (instance 0 of the attitude's device): each sample's specific force is rotated to ENU by the attitude
  interpolated (unwrapped) to its time, gravity removed, then averaged over the interval (``acc_*``).
- attitude: angles unwrapped over the flight, averaged over the interval, yaw wrapped back to (-pi, pi].
- GNSS (the ``position`` source with the best median horizontal accuracy): linearly interpolated to ``utc_ns``,
  only between fixes at most 1 s apart.
- rotor speeds (the source with ``rpm_*`` values, the RPM logger), every station's wind, and the simulator's truth:
  mean over the interval.

An interval without samples of a source has nulls for that source's columns and ``gap_<source>`` true.

``features``: thrust (eqs 2.7, 2.8), global drag from each thrust (eq 2.3), body drag (eq 6.5), the constant-drag
airspeed and wind (eq 4.1, S C_D = 1 m^2, rho = 1.225 kg/m^3) and, with truth, each drag estimate's error.

``examples``: windows of ``window`` consecutive gap-free state rows of one flight; the target is the reference
station's wind (the campaign's first station) at the second-to-last row T-1. Test examples are the unrotated windows
of complete test flights (``test_flights`` of campaign.toml, else chosen by :func:`choose_test_flights`). Every other
window is rotated ``rotations`` times (alpha_i = 2 pi i / k, eqs 6.6-6.10); the rotated pool is reduced over an even
``cells`` x ``cells`` grid of (drag_bx, drag_by) at T-1 keeping one random example per occupied cell (training),
and what is left is reduced again on the same grid (validation). Body drag does not change under rotation, so all
``k`` rotations of a window share a cell and a cell's pool is its windows times ``k``.

Examples are stored compactly, one row per selected (window, rotation): flight, window start, rotation, alpha,
split, cell and the rotated target. The window's rows are this flight's ``state``/``features`` rows from
``start_utc_ns`` on; :func:`load_windows` gathers and rotates them into an array.

Simulated campaigns: ``truth_dirs`` maps a campaign name to its folder (or its ``truth/`` folder); the warehouse
does not record where a campaign folder was. With it, ``state`` gets the true wind at the drone and the true drag,
and ``features`` the errors of each drag estimate.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as pads
from deltalake import CommitProperties, write_deltalake

from windscope.errors import CampaignError, WarehouseError
from windscope.physics import (
    GRAVITY,
    acceleration_from_specific_force,
    airspeed_constant_drag,
    drag_global,
    rotate_z,
    rotation_matrix,
    thrust_from_rpm,
    thrust_quasi_static,
    to_body,
    wrap_angle,
)
from windscope.schemas.views import (
    SPLITS,
    examples_schema,
    features_schema,
    state_schema,
)
from windscope.store.catalog import open_warehouse
from windscope.store.histograms import write_histograms
from windscope.store.ingest import committed_flights
from windscope.store.layout import CATALOG, PARTITION_COLUMNS, Warehouse
from windscope.store.tables import open_table

__all__ = [
    "ROTATED_PAIRS",
    "ViewsSummary",
    "choose_test_flights",
    "load_windows",
    "materialise_views",
    "reduce_grid",
]

Progress = Callable[[str], None]
Array = npt.NDArray[np.float64]

_NS = 1_000_000_000
_GNSS_MAX_GAP_NS = _NS
_ATTITUDE_MAX_GAP_NS = _NS // 2
_HOVER_SPEED = 1.0
_MIN_FLIGHTS_FOR_TEST = 4
_ROTORS = 4
_AIRBORNE_WEIGHT_FRACTION = 0.5
_FLIGHTS_PER_COMMIT = 12

# Horizontal vector pairs of the views that rotate with the global frame (eqs 6.6-6.10); yaw gains alpha.
# Station winds (wind_e_<station>, wind_n_<station>) rotate too; body-frame columns, vertical components, roll,
# pitch and rotor speeds do not.
ROTATED_PAIRS: tuple[tuple[str, str], ...] = (
    ("pos_e", "pos_n"),
    ("vel_e", "vel_n"),
    ("acc_e", "acc_n"),
    ("wind_true_e", "wind_true_n"),
    ("drag_true_e", "drag_true_n"),
    ("drag_e", "drag_n"),
    ("drag_qs_e", "drag_qs_n"),
    ("airspeed_cd_e", "airspeed_cd_n"),
    ("wind_cd_e", "wind_cd_n"),
    ("drag_err_e", "drag_err_n"),
    ("drag_qs_err_e", "drag_qs_err_n"),
)

_TRUTH_COLUMNS = {
    "wind_e": "wind_true_e",
    "wind_n": "wind_true_n",
    "wind_u": "wind_true_u",
    **{f"drag_{a}": f"drag_true_{a}" for a in ("e", "n", "u", "bx", "by", "bz")},
}
_WINDOW_SOURCES = ("imu", "attitude", "gnss", "rpm")


@dataclass(frozen=True)
class ViewsSummary:
    """What :func:`materialise_views` wrote.

    Attributes:
        warehouse: the warehouse URI.
        flights: ``campaign/flight`` of every flight in the views.
        rows: rows per view.
        splits: examples per split.
        test_flights: the test flights per campaign, and whether they were named or chosen.
        reference: the reference station (target) per campaign.
        table_versions: the Delta version of each view just written.
        windows: candidate windows, windows kept as examples, and those not kept by reason.
        drag_rmse: RMSE against the simulator's true drag over airborne rows, per estimate and axis, with the
            number of samples (simulated campaigns only).
        histograms: files written to ``histogram_dir``.
        warnings: what to know about the result.
        seconds: wall time per stage.
    """

    warehouse: str
    flights: tuple[str, ...]
    rows: dict[str, int]
    splits: dict[str, int]
    test_flights: dict[str, dict[str, Any]]
    reference: dict[str, str | None]
    table_versions: dict[str, int]
    windows: dict[str, int]
    drag_rmse: dict[str, dict[str, float]]
    histograms: tuple[str, ...]
    warnings: tuple[str, ...]
    seconds: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (``windscope views --json``)."""
        return asdict(self)


@dataclass(frozen=True)
class _Campaign:
    name: str
    stations: tuple[str, ...]
    mass: float
    thrust_constant: float
    test_flights: tuple[str, ...]
    truth: Path | None


class _Streams:
    """The stream tables opened once; one flight's rows read on demand."""

    def __init__(self, warehouse: Warehouse, names: Sequence[str]) -> None:
        self._datasets: dict[str, pads.Dataset] = {}
        for name in names:
            dt = open_table(warehouse, name)
            if dt is not None:
                self._datasets[name] = dt.to_pyarrow_dataset()

    def read(self, name: str, campaign: str, flight: str, columns: Sequence[str]) -> pl.DataFrame:
        dataset = self._datasets.get(name)
        if dataset is None:
            return pl.DataFrame(schema=dict.fromkeys(columns, pl.Float64))
        where = (pc.field("campaign") == campaign) & (pc.field("flight") == flight)
        return _frame(dataset.to_table(columns=list(columns), filter=where)).sort("utc_ns", maintain_order=True)


def _frame(table: pa.Table) -> pl.DataFrame:
    frame = pl.from_arrow(table)
    assert isinstance(frame, pl.DataFrame)  # a Table always converts to a DataFrame
    return frame


def _campaigns(
    wh: Warehouse, names: set[str], truth_dirs: Mapping[str, str | os.PathLike[str]]
) -> dict[str, _Campaign]:
    unknown = sorted(set(truth_dirs) - names)
    if unknown:
        raise WarehouseError(
            f"{wh.uri}: truth given for campaign(s) {', '.join(unknown)} that are not in the warehouse; "
            f"campaigns here: {', '.join(sorted(names)) or 'none'}"
        )
    out = {}
    for name in sorted(names):
        with wh.fs.open_input_stream(wh.path(wh.campaign_key(name))) as source:
            facts = json.loads(source.read().decode("utf-8"))
        truth = None
        if name in truth_dirs:
            folder = Path(truth_dirs[name])
            truth = (
                folder / "wind.parquet" if (folder / "wind.parquet").is_file() else folder / "truth" / "wind.parquet"
            )
            if not truth.is_file():
                raise CampaignError(
                    f"{folder}: no wind.parquet here nor in {folder / 'truth'}; give the simulated campaign's folder "
                    "(the one with campaign.toml and truth/)"
                )
        out[name] = _Campaign(
            name=name,
            stations=tuple(s["id"] for s in facts.get("stations") or ()),
            mass=float(facts["vehicle"]["mass_kg"]),
            thrust_constant=float(facts["vehicle"]["thrust_constant"]),
            test_flights=tuple(facts.get("test_flights") or ()),
            truth=truth,
        )
    return out


def _most_rows(frame: pl.DataFrame) -> str | None:
    if frame.height == 0:
        return None
    counts = frame.group_by("source").len().sort(["len", "source"], descending=[True, False])
    return str(counts["source"][0])


def _bins(utc: pl.Expr, t0: int, period: int) -> pl.Expr:
    return ((utc - t0 + period // 2) // period).alias("k")


def _interval_means(frame: pl.DataFrame, t0: int, period: int, n: int, columns: Sequence[str]) -> pl.LazyFrame:
    """Mean of each column over each grid interval that has samples (bins outside the grid are not rows)."""
    return (
        frame.lazy()
        .with_columns(_bins(pl.col("utc_ns"), t0, period))
        .filter((pl.col("k") >= 0) & (pl.col("k") < n))
        .group_by("k")
        .agg([pl.col(c).mean() for c in columns])
    )


def _interpolated(
    t: npt.NDArray[np.int64], values: Array, at: npt.NDArray[np.int64], max_gap: int
) -> tuple[Array, npt.NDArray[np.bool_]]:
    """Linear interpolation of columns of ``values`` at ``at``, only between samples at most ``max_gap`` apart."""
    if t.size == 0:
        return np.full((at.size, values.shape[1]), np.nan), np.zeros(at.size, dtype=bool)
    right = np.clip(np.searchsorted(t, at, side="left"), 1, max(t.size - 1, 1))
    left = right - 1
    inside = (at >= t[0]) & (at <= t[-1])
    valid = inside & ((t[right] - t[left]) <= max_gap) if t.size > 1 else at == t[0]
    x = (at - t[0]).astype(np.float64)
    base = (t - t[0]).astype(np.float64)
    out = np.column_stack([np.interp(x, base, values[:, j]) for j in range(values.shape[1])])
    out[~valid] = np.nan
    return out, valid


def _phase(wind: pl.DataFrame, reference: str | None, period: int) -> int:
    if reference is None:
        return 0
    stamps = wind.filter(pl.col("source") == reference)["utc_ns"].to_numpy()
    return int(np.median(stamps % period)) if stamps.size else 0


def _flight_state(
    streams: _Streams, campaign: _Campaign, flight: str, period: int, stations: Sequence[str]
) -> pl.DataFrame | None:
    """One flight's ``state`` rows, or None when it has neither attitude nor IMU samples."""
    c = campaign.name
    attitude = streams.read("attitude", c, flight, ["utc_ns", "source", "roll", "pitch", "yaw"])
    imu = streams.read("imu", c, flight, ["utc_ns", "source", "instance", "acc_x", "acc_y", "acc_z"])
    vehicle = _most_rows(attitude) or _most_rows(imu)
    if vehicle is None:
        return None
    attitude = attitude.filter(pl.col("source") == vehicle)
    imu = imu.filter((pl.col("source") == vehicle) & (pl.col("instance") == 0))
    wind = streams.read("wind_ref", c, flight, ["utc_ns", "source", "wind_e", "wind_n"])
    present = [s for s in campaign.stations if s in set(wind["source"].to_list())]
    span = [f["utc_ns"] for f in (attitude, imu) if f.height]
    start, end = min(int(s[0]) for s in span), max(int(s[-1]) for s in span)
    phase = _phase(wind, present[0] if present else None, period)
    t0 = start + (phase - start) % period
    n = (end - t0) // period + 1
    grid = pl.DataFrame({"k": np.arange(n, dtype=np.int64)}).with_columns(
        (pl.col("k") * period + t0).alias("utc_ns"), pl.lit(c).alias("campaign"), pl.lit(flight).alias("flight")
    )

    t_att = attitude["utc_ns"].to_numpy()
    angles = np.unwrap(attitude.select("roll", "pitch", "yaw").to_numpy(), axis=0)
    attitude_bins = _interval_means(
        pl.DataFrame({"utc_ns": t_att, "roll": angles[:, 0], "pitch": angles[:, 1], "yaw": angles[:, 2]}),
        t0,
        period,
        n,
        ["roll", "pitch", "yaw"],
    ).with_columns(pl.col("yaw").map_batches(lambda s: pl.Series(wrap_angle(s.to_numpy())), return_dtype=pl.Float64))

    t_imu = imu["utc_ns"].to_numpy()
    at_imu, has_attitude = _interpolated(t_att, angles, t_imu, _ATTITUDE_MAX_GAP_NS)
    acc = acceleration_from_specific_force(
        rotation_matrix(at_imu[:, 0], at_imu[:, 1], at_imu[:, 2]), imu.select("acc_x", "acc_y", "acc_z").to_numpy()
    )
    imu_bins = _interval_means(
        pl.DataFrame({"utc_ns": t_imu, "acc_e": acc[:, 0], "acc_n": acc[:, 1], "acc_u": acc[:, 2]}).filter(
            pl.Series(has_attitude)
        ),
        t0,
        period,
        n,
        ["acc_e", "acc_n", "acc_u"],
    )

    position = streams.read(
        "position", c, flight, ["utc_ns", "source", "pos_e", "pos_n", "pos_u", "vel_e", "vel_n", "vel_u", "h_acc"]
    )
    gnss_columns = ["pos_e", "pos_n", "pos_u", "vel_e", "vel_n", "vel_u"]
    if position.height:
        ranked = position.group_by("source").agg(pl.col("h_acc").median().alias("acc"), pl.len().alias("rows"))
        best = ranked.sort(["acc", "rows", "source"], descending=[False, True, False], nulls_last=True)["source"][0]
        position = position.filter(pl.col("source") == best)
    values, _ = _interpolated(
        position["utc_ns"].to_numpy(),
        position.select(gnss_columns).fill_null(np.nan).to_numpy().reshape(-1, len(gnss_columns)),
        grid["utc_ns"].to_numpy(),
        _GNSS_MAX_GAP_NS,
    )
    gnss = pl.DataFrame({name: values[:, j] for j, name in enumerate(gnss_columns)}).fill_nan(None)

    rpm_names = [f"rpm_{i}" for i in range(1, _ROTORS + 1)]
    rotors = streams.read("rotors", c, flight, ["utc_ns", "source", *rpm_names]).filter(pl.col("rpm_1").is_not_null())
    rpm_source = _most_rows(rotors)
    rpm_bins = _interval_means(rotors.filter(pl.col("source") == rpm_source), t0, period, n, rpm_names)

    frame = pl.concat([grid, gnss], how="horizontal").lazy()
    frame = frame.join(imu_bins, on="k", how="left").join(attitude_bins, on="k", how="left")
    frame = frame.join(rpm_bins, on="k", how="left")
    for station in stations:
        station_bins = _interval_means(wind.filter(pl.col("source") == station), t0, period, n, ["wind_e", "wind_n"])
        frame = frame.join(
            station_bins.rename({"wind_e": f"wind_e_{station}", "wind_n": f"wind_n_{station}"}), on="k", how="left"
        )
    truth = _truth(campaign, flight)
    if truth is not None:
        frame = frame.join(_interval_means(truth, t0, period, n, list(_TRUTH_COLUMNS.values())), on="k", how="left")
    else:
        frame = frame.with_columns([pl.lit(None, pl.Float64).alias(name) for name in _TRUTH_COLUMNS.values()])
    gaps = {
        "gap_imu": pl.col("acc_e").is_null(),
        "gap_attitude": pl.col("yaw").is_null(),
        "gap_gnss": pl.col("pos_e").is_null(),
        "gap_rpm": pl.col("rpm_1").is_null(),
        "gap_truth": pl.col("wind_true_e").is_null(),
        **{f"gap_wind_{s}": pl.col(f"wind_e_{s}").is_null() for s in stations},
    }
    return frame.with_columns(**gaps).sort("k").collect()


def _truth(campaign: _Campaign, flight: str) -> pl.DataFrame | None:
    if campaign.truth is None:
        return None
    frame = (
        pl.scan_parquet(campaign.truth)
        .filter(pl.col("flight") == flight)
        .select("utc_ns", *_TRUTH_COLUMNS)
        .rename(_TRUTH_COLUMNS)
        .sort("utc_ns")
        .collect()
    )
    return frame if frame.height else None


def _column(frame: pl.DataFrame, name: str) -> Array:
    return frame[name].cast(pl.Float64).fill_null(np.nan).to_numpy()


def _stack(frame: pl.DataFrame, names: Sequence[str]) -> Array:
    return np.column_stack([_column(frame, name) for name in names])


def _flight_features(state: pl.DataFrame, campaign: _Campaign) -> pl.DataFrame:
    """The ``features`` rows of one flight's ``state`` rows (NaN from missing inputs become nulls)."""
    R = rotation_matrix(_column(state, "roll"), _column(state, "pitch"), _column(state, "yaw"))
    acc = _stack(state, ["acc_e", "acc_n", "acc_u"])
    mass = campaign.mass
    thrust = thrust_from_rpm(_stack(state, [f"rpm_{i}" for i in range(1, _ROTORS + 1)]), campaign.thrust_constant)
    thrust_qs = thrust_quasi_static(acc[:, 2], _column(state, "roll"), _column(state, "pitch"), mass)
    drag = drag_global(R, thrust, acc, mass)
    drag_qs = drag_global(R, thrust_qs, acc, mass)
    body = to_body(R, drag)
    body_qs = to_body(R, drag_qs)
    air_e, air_n = airspeed_constant_drag(drag[:, 0], drag[:, 1])
    truth = _stack(state, [f"drag_true_{a}" for a in ("e", "n", "u", "bx", "by", "bz")])
    columns: dict[str, Any] = {
        "utc_ns": state["utc_ns"],
        "campaign": state["campaign"],
        "flight": state["flight"],
        "thrust": thrust,
        "thrust_qs": thrust_qs,
        "drag_e": drag[:, 0],
        "drag_n": drag[:, 1],
        "drag_u": drag[:, 2],
        "drag_qs_e": drag_qs[:, 0],
        "drag_qs_n": drag_qs[:, 1],
        "drag_qs_u": drag_qs[:, 2],
        "drag_bx": body[:, 0],
        "drag_by": body[:, 1],
        "drag_bz": body[:, 2],
        "drag_qs_bx": body_qs[:, 0],
        "drag_qs_by": body_qs[:, 1],
        "airspeed_cd_e": air_e,
        "airspeed_cd_n": air_n,
        "wind_cd_e": _column(state, "vel_e") - air_e,
        "wind_cd_n": _column(state, "vel_n") - air_n,
    }
    estimate = np.column_stack([drag, body])
    for j, axis in enumerate(("e", "n", "u", "bx", "by", "bz")):
        columns[f"drag_err_{axis}"] = estimate[:, j] - truth[:, j]
    for j, axis in enumerate(("e", "n", "u")):
        columns[f"drag_qs_err_{axis}"] = drag_qs[:, j] - truth[:, j]
    airborne = pl.col("thrust") >= _AIRBORNE_WEIGHT_FRACTION * mass * GRAVITY
    return pl.DataFrame(columns).fill_nan(None).with_columns(airborne.alias("airborne"))


@dataclass
class _Windows:
    """The candidate windows of one flight (after gap and target checks), for splitting and reduction."""

    campaign: str
    flight: str
    start_utc_ns: npt.NDArray[np.int64]
    target_utc_ns: npt.NDArray[np.int64]
    drag_b: Array
    target: Array
    target_true: Array
    ground_speed: float
    wind_speed: float
    candidates: int
    dropped: dict[str, int]


def _any_in_window(flags: npt.NDArray[np.bool_], window: int) -> npt.NDArray[np.bool_]:
    """For each window start, whether any of the ``window`` flags from it on is set."""
    counts = np.concatenate([[0], np.cumsum(flags.astype(np.int64))])
    return np.asarray(counts[window:] - counts[:-window] > 0)


def _flight_windows(state: pl.DataFrame, features: pl.DataFrame, reference: str | None, window: int) -> _Windows:
    n = state.height
    starts = max(n - window + 1, 0)
    remaining = np.ones(starts, dtype=bool)
    dropped: dict[str, int] = {}
    drag_b = _stack(features, ["drag_bx", "drag_by"])
    reasons: list[tuple[str, npt.NDArray[np.bool_]]] = [
        (f"gap_{source}", state[f"gap_{source}"].to_numpy()) for source in _WINDOW_SOURCES
    ]
    reasons.append(("on_ground", ~features["airborne"].fill_null(False).to_numpy()))
    reasons.append(("no_body_drag", np.asarray(~np.isfinite(drag_b).all(axis=1))))
    for reason, flags in reasons:
        hit = _any_in_window(flags, window) & remaining if starts else remaining
        if hit.any():
            dropped[f"window_{reason}"] = int(hit.sum())
        remaining &= ~hit
    target_row = np.arange(starts) + window - 2
    if reference is None:
        target = np.full((starts, 2), np.nan)
    else:
        target = _stack(state, [f"wind_e_{reference}", f"wind_n_{reference}"])[target_row]
    no_target = remaining & ~np.isfinite(target).all(axis=1)
    if no_target.any():
        dropped["window_no_reference_wind"] = int(no_target.sum())
    keep = remaining & ~no_target
    rows = target_row[keep]
    utc = state["utc_ns"].to_numpy()
    speed = np.hypot(_column(state, "vel_e"), _column(state, "vel_n"))
    wind = np.hypot(*_stack(state, [f"wind_e_{reference}", f"wind_n_{reference}"]).T) if reference else speed * np.nan
    return _Windows(
        campaign=str(state["campaign"][0]),
        flight=str(state["flight"][0]),
        start_utc_ns=utc[:starts][keep],
        target_utc_ns=utc[rows],
        drag_b=drag_b[rows],
        target=target[keep],
        target_true=_stack(state, ["wind_true_e", "wind_true_n"])[rows],
        ground_speed=float(np.nanmean(speed)) if np.isfinite(speed).any() else float("nan"),
        wind_speed=float(np.nanmean(wind)) if np.isfinite(wind).any() else float("nan"),
        candidates=starts,
        dropped=dropped,
    )


def choose_test_flights(flights: Mapping[str, tuple[float, float]]) -> tuple[str, ...]:
    """The thesis' three test flights when campaign.toml names none (sec 6.3.3).

    Hover flights are those with a mean horizontal ground speed below 1 m/s. Chosen: the hover flight with the
    lowest mean reference wind speed (hover / low wind), the hover flight with the highest (hover / high wind), and,
    among the other flights at least as fast as their median, the one with the highest mean wind (fast / high wind).
    Campaigns with fewer than four flights keep every flight for training and validation.

    Args:
        flights: flight id -> (mean ground speed m/s, mean reference wind speed m/s).

    Returns:
        The chosen flight ids (up to three, sorted).
    """
    usable = {f: v for f, v in flights.items() if np.isfinite(v).all()}
    if len(usable) < _MIN_FLIGHTS_FOR_TEST:
        return ()
    hover = sorted((v[1], f) for f, v in usable.items() if v[0] < _HOVER_SPEED)
    moving = {f: v for f, v in usable.items() if v[0] >= _HOVER_SPEED}
    chosen: set[str] = set()
    if hover:
        chosen |= {hover[0][1], hover[-1][1]}
    if moving:
        median_speed = float(np.median([v[0] for v in moving.values()]))
        fast = [(v[1], f) for f, v in moving.items() if v[0] >= median_speed]
        chosen.add(max(fast)[1])
    return tuple(sorted(chosen))


def reduce_grid(
    cells: npt.NDArray[np.int64], rotations: int, rng: np.random.Generator
) -> tuple[tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]], tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]]:
    """Two successive grid reductions of a rotated pool (sec 6.3.2): training, then validation from what is left.

    Each unrotated example ``i`` in cell ``cells[i]`` stands for ``rotations`` rotated examples in that cell. Per
    occupied cell, one of its ``m * rotations`` rotated examples is drawn uniformly for training and then one of the
    ``m * rotations - 1`` left for validation (none when nothing is left).

    Args:
        cells: the grid cell of each unrotated example.
        rotations: rotations per example (k).
        rng: the random generator (seeded by the caller).

    Returns:
        ``((train_example, train_rotation), (validation_example, validation_rotation))``, example indices into
        ``cells``, one entry per occupied cell (validation: per cell with something left).
    """
    order = np.argsort(cells, kind="stable")
    _, first, count = np.unique(cells[order], return_index=True, return_counts=True)
    pool = count * rotations
    train = rng.integers(0, pool)
    has_left = pool > 1
    second = rng.integers(0, np.maximum(pool - 1, 1))
    second = second + (second >= train)
    picks = []
    for chosen, mask in ((train, np.ones_like(has_left)), (second, has_left)):
        example = order[first[mask] + chosen[mask] // rotations]
        picks.append((example.astype(np.int64), (chosen[mask] % rotations).astype(np.int64)))
    return picks[0], picks[1]


def _grid_cells(points: Array, cells: int) -> tuple[npt.NDArray[np.int64], Array, Array]:
    """Row-major cell index of each (drag_bx, drag_by) on an even grid spanning the points, and the edges."""
    if points.size == 0:
        edges = np.linspace(0.0, 1.0, cells + 1)
        return np.zeros(0, dtype=np.int64), edges, edges
    lo, hi = points.min(axis=0), points.max(axis=0)
    width = np.where(hi > lo, hi - lo, 1.0)
    index = np.clip(((points - lo) / width * cells).astype(np.int64), 0, cells - 1)
    return (
        index[:, 0] * cells + index[:, 1],
        np.linspace(lo[0], lo[0] + width[0], cells + 1),
        np.linspace(lo[1], lo[1] + width[1], cells + 1),
    )


def _examples(
    windows: Sequence[_Windows], test: set[tuple[str, str]], *, rotations: int, cells: int, seed: int
) -> tuple[pa.Table, Array, Array, tuple[Array, Array]]:
    """The ``examples`` rows, the pool's and training set's body drag (for histograms), and the grid edges."""
    is_test = np.zeros(0, dtype=bool)
    source = np.zeros(0, dtype=np.int64)
    if windows:
        is_test = np.concatenate([np.full(w.start_utc_ns.size, (w.campaign, w.flight) in test) for w in windows])
        source = np.concatenate([np.full(w.start_utc_ns.size, i, dtype=np.int64) for i, w in enumerate(windows)])

    def cat(name: str) -> Any:
        parts = [getattr(w, name) for w in windows]
        return np.concatenate(parts) if parts else np.zeros((0, 2))

    start, target_utc, drag_b = cat("start_utc_ns"), cat("target_utc_ns"), cat("drag_b")
    target, target_true = cat("target"), cat("target_true")
    pool = np.flatnonzero(~is_test)
    cell_of_pool, edges_x, edges_y = _grid_cells(drag_b[pool], cells)
    (train_i, train_r), (val_i, val_r) = reduce_grid(cell_of_pool, rotations, np.random.default_rng(seed))
    test_rows = np.flatnonzero(is_test)
    index = np.concatenate([test_rows, pool[train_i], pool[val_i]]).astype(np.int64)
    rotation = np.concatenate([np.zeros(test_rows.size, dtype=np.int64), train_r, val_r])
    split = np.repeat(["test", "train", "validation"], [test_rows.size, train_i.size, val_i.size])
    cell = np.concatenate([np.full(test_rows.size, -1), cell_of_pool[train_i], cell_of_pool[val_i]])
    alpha = 2.0 * np.pi * rotation / rotations
    rot_e, rot_n = rotate_z(target[index, 0], target[index, 1], alpha)
    true_e, true_n = rotate_z(target_true[index, 0], target_true[index, 1], alpha)
    origin = source[index]
    table = pa.Table.from_arrays(
        [
            pa.array([windows[i].campaign for i in origin], pa.string()),
            pa.array([windows[i].flight for i in origin], pa.string()),
            pa.array(start[index], pa.int64()),
            pa.array(target_utc[index], pa.int64()),
            pa.array(rotation, pa.int16()),
            pa.array(alpha),
            pa.array(split, pa.string()),
            pa.array(cell, pa.int64(), mask=cell < 0),
            pa.array(drag_b[index, 0]),
            pa.array(drag_b[index, 1]),
            pa.array(rot_e),
            pa.array(rot_n),
            pa.array(true_e, from_pandas=True),
            pa.array(true_n, from_pandas=True),
        ],
        schema=examples_schema(),
    )
    return table, drag_b[pool], drag_b[pool[train_i]], (edges_x, edges_y)


def _write_view(
    wh: Warehouse, name: str, schema: pa.Schema, flights: Iterator[list[pa.RecordBatch]], metadata: Mapping[str, str]
) -> int:
    """Replace a view by the flights' batches; returns the table version that completes it.

    deltalake's partitioned writer keeps every open partition in memory until the commit (several MB each), so the
    flights are committed ``_FLIGHTS_PER_COMMIT`` at a time: the first commit replaces the table, the others
    append. The commit metadata says which part of how many flights each commit is.
    """
    chunk: list[pa.RecordBatch] = []
    done = 0
    part = 0

    def commit(final: bool) -> None:
        nonlocal part
        part += 1
        info = {**metadata, "windscope.views_part": json.dumps({"part": part, "flights": done, "final": final})}
        write_deltalake(
            wh.table_uri(name),
            pa.Table.from_batches(chunk, schema=schema),
            partition_by=PARTITION_COLUMNS,
            mode="overwrite" if part == 1 else "append",
            schema_mode="overwrite" if part == 1 else None,
            storage_options=wh.storage_options or None,
            commit_properties=CommitProperties(custom_metadata=info),
        )
        chunk.clear()

    pending = 0
    for batches in flights:
        chunk.extend(batches)
        done += 1
        pending += 1
        if pending == _FLIGHTS_PER_COMMIT:
            commit(final=False)
            pending = 0
    if pending or part == 0:
        commit(final=True)
    dt = open_table(wh, name)
    assert dt is not None  # just written
    return int(dt.version())


def _per_flight(table: pa.Table) -> Iterator[list[pa.RecordBatch]]:
    frame = _frame(table)
    for _, rows in frame.group_by(["campaign", "flight"], maintain_order=True):
        yield _batches(rows, table.schema)


def _batches(frame: pl.DataFrame, schema: pa.Schema) -> list[pa.RecordBatch]:
    table: pa.Table = frame.select(schema.names).to_arrow().cast(schema)
    return list(table.to_batches())


def _rmse(errors: dict[str, list[Array]]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for key, parts in errors.items():
        values = np.concatenate(parts) if parts else np.zeros(0)
        values = values[np.isfinite(values)]
        if values.size:
            estimate, axis = key.rsplit("_err_", 1)
            out.setdefault(estimate, {})[axis] = round(float(np.sqrt(np.mean(values**2))), 4)
            out[estimate]["samples"] = float(values.size)
    return out


def materialise_views(
    warehouse: str | Warehouse,
    *,
    rate_hz: float = 4.0,
    cells: int = 300,
    rotations: int = 10,
    window: int = 10,
    seed: int = 0,
    histogram_dir: str | os.PathLike[str] | None = None,
    truth_dirs: Mapping[str, str | os.PathLike[str]] | None = None,
    progress: Progress | None = None,
) -> ViewsSummary:
    """Write the ``state``, ``features`` and ``examples`` views of a warehouse's committed flights.

    Backs ``windscope views --warehouse WH [--histogram]``.

    Args:
        warehouse: the warehouse location (or a :class:`Warehouse`).
        rate_hz: the resampling rate (the anemometer rate, 4 Hz in the thesis).
        cells: cells per axis of the (drag_bx, drag_by) reduction grid.
        rotations: rotations per window (k, including the original).
        window: rows per example (n); the target is row n-1 (T-1).
        seed: seed of the reduction's random choices.
        histogram_dir: where to write the body-drag histograms (PNG and Parquet); None: none.
        truth_dirs: campaign name -> simulated campaign folder (or its truth/ folder), for the "against truth"
            columns.
        progress: called with a line of text per step.

    Returns:
        A :class:`ViewsSummary`.

    Raises:
        WarehouseError: no warehouse there, a parameter out of range, or truth for an unknown campaign.
        CampaignError: a truth folder without wind.parquet.
    """
    say = progress or (lambda _: None)
    for name, value, low in (("rate_hz", rate_hz, 0.0), ("cells", cells, 0), ("rotations", rotations, 0)):
        if not value > low:
            raise WarehouseError(f"views: {name} must be positive (got {value})")
    if window < 2:
        raise WarehouseError(f"views: window must be at least 2 rows so that T-1 exists (got {window})")
    wh = open_warehouse(warehouse)
    clock = time.perf_counter()
    seconds: dict[str, float] = {}
    flights = sorted(committed_flights(wh))
    campaigns = _campaigns(wh, {c for c, _ in flights}, truth_dirs or {})
    stations = sorted({s for c in campaigns.values() for s in c.stations})
    period = round(_NS / rate_hz)
    catalog_dt = open_table(wh, CATALOG)
    metadata = {
        "windscope.views": json.dumps(
            {
                "catalog_version": None if catalog_dt is None else int(catalog_dt.version()),
                "rate_hz": rate_hz,
                "cells": cells,
                "rotations": rotations,
                "window": window,
                "seed": seed,
                "truth": sorted(c for c, v in campaigns.items() if v.truth is not None),
            },
            sort_keys=True,
        )
    }
    warnings: list[str] = []
    streams = _Streams(wh, ["imu", "attitude", "position", "rotors", "wind_ref"])
    rows = {"state": 0, "features": 0}
    written: list[str] = []
    s_schema = state_schema(stations)

    def state_batches() -> Iterator[list[pa.RecordBatch]]:
        for c, f in flights:
            say(f"state {c}/{f}")
            state = _flight_state(streams, campaigns[c], f, period, stations)
            if state is None:
                warnings.append(f"{c}/{f}: no attitude or IMU samples; the flight has no state rows")
                continue
            rows["state"] += state.height
            written.append(f"{c}/{f}")
            yield _batches(state, s_schema)

    versions = {"state": _write_view(wh, "state", s_schema, state_batches(), metadata)}
    seconds["state"] = round(time.perf_counter() - clock, 3)
    state_dt = open_table(wh, "state")
    assert state_dt is not None  # just written
    state_dataset = state_dt.to_pyarrow_dataset()
    windows: list[_Windows] = []
    errors: dict[str, list[Array]] = {}
    f_schema = features_schema()

    def feature_batches() -> Iterator[list[pa.RecordBatch]]:
        for c, f in flights:
            where = (pc.field("campaign") == c) & (pc.field("flight") == f)
            state = _frame(state_dataset.to_table(filter=where))
            if state.height == 0:
                continue
            state = state.sort("utc_ns")
            say(f"features {c}/{f}")
            features = _flight_features(state, campaigns[c])
            rows["features"] += features.height
            airborne = features["airborne"].fill_null(False).to_numpy()
            for name in f_schema.names:
                if "_err_" in name:
                    errors.setdefault(name, []).append(_column(features, name)[airborne])
            stations_here = campaigns[c].stations
            windows.append(_flight_windows(state, features, stations_here[0] if stations_here else None, window))
            yield _batches(features, f_schema)

    versions["features"] = _write_view(wh, "features", f_schema, feature_batches(), metadata)
    seconds["features"] = round(time.perf_counter() - clock - seconds["state"], 3)

    test: set[tuple[str, str]] = set()
    test_flights: dict[str, dict[str, Any]] = {}
    for name, campaign in campaigns.items():
        mine = {w.flight: w for w in windows if w.campaign == name}
        named = [f for f in campaign.test_flights if f in mine]
        missing = sorted(set(campaign.test_flights) - set(mine))
        if missing:
            warnings.append(f"{name}: test flight(s) {', '.join(missing)} of campaign.toml have no views rows")
        if campaign.test_flights:
            chosen, how = tuple(named), "campaign.toml"
        else:
            chosen = choose_test_flights({f: (w.ground_speed, w.wind_speed) for f, w in mine.items()})
            how = "chosen: hover/low wind, hover/high wind, fast/high wind"
            if not chosen:
                warnings.append(f"{name}: fewer than {_MIN_FLIGHTS_FOR_TEST} usable flights, no test flights")
        test_flights[name] = {"flights": list(chosen), "how": how}
        test |= {(name, f) for f in chosen}
    say("examples")
    examples, pool_drag, train_drag, edges = _examples(windows, test, rotations=rotations, cells=cells, seed=seed)
    versions["examples"] = _write_view(
        wh,
        "examples",
        examples_schema(),
        _per_flight(examples),
        metadata,
    )
    seconds["examples"] = round(time.perf_counter() - clock - seconds["state"] - seconds["features"], 3)
    histograms: tuple[str, ...] = ()
    if histogram_dir is not None:
        say("histograms")
        histograms = write_histograms(Path(histogram_dir), pool_drag, rotations, train_drag, edges)
    splits = {s: int(pc.sum(pc.equal(examples["split"], s)).as_py() or 0) for s in SPLITS}
    dropped: dict[str, int] = {}
    for w in windows:
        for reason, n in w.dropped.items():
            dropped[reason] = dropped.get(reason, 0) + n
    candidates = sum(w.candidates for w in windows)
    seconds["total"] = round(time.perf_counter() - clock, 3)
    return ViewsSummary(
        warehouse=wh.uri,
        flights=tuple(written),
        rows={**rows, "examples": examples.num_rows},
        splits=splits,
        test_flights=test_flights,
        reference={name: (c.stations[0] if c.stations else None) for name, c in campaigns.items()},
        table_versions=versions,
        windows={"candidates": candidates, "kept": candidates - sum(dropped.values()), **dict(sorted(dropped.items()))},
        drag_rmse=_rmse(errors),
        histograms=histograms,
        warnings=tuple(warnings),
        seconds=seconds,
    )


def load_windows(
    warehouse: str | Warehouse, columns: Sequence[str], *, split: str, window: int = 10
) -> tuple[Array, pl.DataFrame]:
    """Gather the examples of a split into an array, each window rotated by its example's alpha.

    Args:
        warehouse: the warehouse.
        columns: ``state`` and ``features`` columns, in the order wanted on the last axis.
        split: ``train``, ``validation`` or ``test``.
        window: rows per example (as given to :func:`materialise_views`).

    Returns:
        ``(windows, examples)``: an array of shape (examples, window, columns) and the examples' rows in the same
        order. Pairs of :data:`ROTATED_PAIRS` (and station winds) are rotated by alpha, yaw gains alpha (wrapped);
        every other column is as stored.

    Raises:
        WarehouseError: no views yet, an unknown split or column.
    """
    wh = open_warehouse(warehouse)
    if split not in SPLITS:
        raise WarehouseError(f"split {split!r} unknown; choose from {', '.join(SPLITS)}")
    tables = {name: open_table(wh, name) for name in ("state", "features", "examples")}
    if any(dt is None for dt in tables.values()):
        raise WarehouseError(f"{wh.uri}: no views yet; run `windscope views --warehouse {wh.uri}` first")
    datasets = {name: dt.to_pyarrow_dataset() for name, dt in tables.items() if dt is not None}
    known = set(datasets["state"].schema.names) | set(datasets["features"].schema.names)
    unknown = [c for c in columns if c not in known]
    if unknown:
        raise WarehouseError(f"column(s) {', '.join(unknown)} are in neither state nor features")
    examples = _frame(datasets["examples"].to_table(filter=pc.field("split") == split)).sort(
        ["campaign", "flight", "start_utc_ns", "rotation"]
    )
    out = np.empty((examples.height, window, len(columns)))
    state_columns = [c for c in columns if c in datasets["state"].schema.names]
    feature_columns = [c for c in columns if c not in state_columns]
    for (c, f), group in examples.group_by(["campaign", "flight"], maintain_order=True):
        where = (pc.field("campaign") == c) & (pc.field("flight") == f)
        rows = _frame(datasets["state"].to_table(columns=["utc_ns", *state_columns], filter=where))
        extra = _frame(datasets["features"].to_table(columns=["utc_ns", *feature_columns], filter=where))
        joined = rows.join(extra, on="utc_ns", how="left").sort("utc_ns")
        values = _stack(joined, columns)
        first = np.searchsorted(joined["utc_ns"].to_numpy(), group["start_utc_ns"].to_numpy())
        where_rows = examples.with_row_index("i").filter((pl.col("campaign") == c) & (pl.col("flight") == f))["i"]
        out[where_rows.to_numpy()] = values[first[:, None] + np.arange(window)]
    alpha = examples["alpha"].to_numpy()[:, None]
    position = {name: j for j, name in enumerate(columns)}
    pairs = [*ROTATED_PAIRS, *((x, "wind_n_" + x[7:]) for x in columns if x.startswith("wind_e_"))]
    for x, y in pairs:
        if x in position and y in position:
            out[..., position[x]], out[..., position[y]] = rotate_z(out[..., position[x]], out[..., position[y]], alpha)
    if "yaw" in position:
        out[..., position["yaw"]] = wrap_angle(out[..., position["yaw"]] + alpha)
    return out, examples
