"""The ``state`` view of one flight: every stream resampled onto one UTC grid at the anemometer rate.

One row per interval of a UTC grid at ``rate_hz`` (a flight's grid never reaches another flight). Interval ``k`` is
``[utc_ns - T/2, utc_ns + T/2)``; the grid's phase is the reference station's sample phase, so that 4 Hz anemometer
samples fall in the middle of their interval rather than on an edge. Rules per signal:

- IMU (instance 0 of the attitude's device): each sample's specific force is rotated to ENU by the attitude
  interpolated (unwrapped) to its time, gravity removed, then averaged over the interval (``acc_*``).
- attitude: angles unwrapped over the flight, averaged over the interval, yaw wrapped back to (-pi, pi].
- GNSS (the ``position`` source with the best median horizontal accuracy): linearly interpolated to ``utc_ns``,
  only between fixes at most 1 s apart.
- rotor speeds (the source with ``rpm_*`` values, the RPM logger), every station's wind, and the simulator's truth:
  mean over the interval.

An interval without samples of a source has nulls for that source's columns and ``gap_<source>`` true. Means are
Kahan sums in sample order (:func:`interval_sums`, the sum polars' in-memory group-by takes), so the same samples
give the same bits on every run and thread count.

:func:`flight_state` works on in-memory frames (no warehouse), so the materialiser, the streaming estimator and the
replay all resample the same way.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
import polars as pl
import pyarrow as pa

from windscope.errors import CampaignError
from windscope.physics import acceleration_from_specific_force, rotation_matrix, wrap_angle
from windscope.schemas.views import state_schema
from windscope.views._frames import Array, as_frame

BoolArray = npt.NDArray[np.bool_]

__all__ = [
    "STATE_STREAMS",
    "TRUTH_COLUMNS",
    "flight_state",
    "grid_period_ns",
    "interval_sums",
    "position_source",
    "read_truth",
]

_NS = 1_000_000_000
_GNSS_MAX_GAP_NS = _NS
_ATTITUDE_MAX_GAP_NS = _NS // 2
_ROTORS = 4
_RPM = tuple(f"rpm_{i}" for i in range(1, _ROTORS + 1))
_GNSS = ("pos_e", "pos_n", "pos_u", "vel_e", "vel_n", "vel_u")

# The stream tables (canonical names, windscope.schemas.streams) and the columns of each that the state is made of.
STATE_STREAMS: dict[str, tuple[str, ...]] = {
    "attitude": ("utc_ns", "source", "roll", "pitch", "yaw"),
    "imu": ("utc_ns", "source", "instance", "acc_x", "acc_y", "acc_z"),
    "wind_ref": ("utc_ns", "source", "wind_e", "wind_n"),
    "position": ("utc_ns", "source", *_GNSS, "h_acc"),
    "rotors": ("utc_ns", "source", *_RPM),
}

# Simulator truth (truth/wind.parquet) column -> state column.
TRUTH_COLUMNS: dict[str, str] = {
    "wind_e": "wind_true_e",
    "wind_n": "wind_true_n",
    "wind_u": "wind_true_u",
    **{f"drag_{a}": f"drag_true_{a}" for a in ("e", "n", "u", "bx", "by", "bz")},
}


def grid_period_ns(rate_hz: float) -> int:
    """The state grid's step in nanoseconds at ``rate_hz``."""
    return round(_NS / rate_hz)


def read_truth(path: Path, flight: str) -> pl.DataFrame | None:
    """One flight's rows of the simulator's ``truth/wind.parquet`` (the columns :func:`flight_state` takes), or None.

    Raises:
        CampaignError: the file is not a readable Parquet file, or lacks a column the views need.
    """
    scan = pl.scan_parquet(path)
    try:
        present = set(scan.collect_schema().names())
    except (OSError, pl.exceptions.PolarsError) as err:
        raise CampaignError(f"{path}: the truth file cannot be read ({err}); simulate the campaign again") from None
    missing = [name for name in ("flight", "utc_ns", *TRUTH_COLUMNS) if name not in present]
    if missing:
        raise CampaignError(
            f"{path}: the truth file lacks column(s) {', '.join(missing)}; give the folder of a campaign simulated by "
            "this windscope version, or leave out --truth"
        )
    frame = scan.filter(pl.col("flight") == flight).select("utc_ns", *TRUTH_COLUMNS).collect()
    return frame if frame.height else None


def position_source(position: pl.DataFrame) -> str | None:
    """The ``position`` source the state takes GNSS from: best median ``h_acc``, then most rows, then by name.

    Args:
        position: rows of the ``position`` stream (at least ``source`` and ``h_acc``) of one flight.

    Returns:
        The source, or None without rows.
    """
    if position.height == 0:
        return None
    ranked = position.group_by("source").agg(pl.col("h_acc").median().alias("acc"), pl.len().alias("rows"))
    best = ranked.sort(["acc", "rows", "source"], descending=[False, True, False], nulls_last=True)["source"][0]
    return str(best)


def _stream(streams: Mapping[str, pl.DataFrame], name: str) -> pl.DataFrame:
    columns = STATE_STREAMS[name]
    frame = streams.get(name)
    if frame is None:
        return pl.DataFrame(schema=dict.fromkeys(columns, pl.Float64))
    return frame.select(columns).sort("utc_ns", maintain_order=True)


def _most_rows(frame: pl.DataFrame) -> str | None:
    if frame.height == 0:
        return None
    counts = frame.group_by("source").len().sort(["len", "source"], descending=[True, False])
    return str(counts["source"][0])


def interval_sums(
    interval: npt.NDArray[np.int64], values: Array, valid: BoolArray, n: int
) -> tuple[Array, npt.NDArray[np.int64]]:
    """Kahan-compensated sums of each column's valid values per interval, adding each interval's values in row order.

    The order is fixed by the rows alone, so the same samples give the same bits on any thread count. It is also
    the sum polars' in-memory group-by takes for a mean (Kahan in row order from -0.0; equal to the bit in
    ``tests/views/test_state.py`` for 100 or more groups; with a few dozen groups polars takes another path), so
    the default campaign's state is byte for byte the one the views computed with polars' group-by on its
    in-memory engine before they moved to numpy (``benchmarks/compare_exports.py``).

    Args:
        interval: the interval of each row, in ``[0, n)``.
        values: shape (rows, columns).
        valid: shape (rows, columns): which values count (the others are skipped, as polars skips nulls).
        n: the number of intervals.

    Returns:
        ``(sums, counts)``, each of shape (n, columns).
    """
    if interval.size > 1 and not (interval[1:] >= interval[:-1]).all():
        order = np.argsort(interval, kind="stable")  # keeps row order within an interval
        interval, values, valid = interval[order], values[order], valid[order]
    columns = values.shape[1]
    if valid.all():
        counts = np.repeat(np.bincount(interval, minlength=n)[:, None], columns, axis=1)
        return _kahan_in_rounds(interval, values, n), counts
    sums = np.empty((n, columns))
    counts = np.empty((n, columns), dtype=np.int64)
    for j in range(columns):  # each column skips its own invalid rows
        rows = valid[:, j]
        sums[:, j] = _kahan_in_rounds(interval[rows], values[rows, j : j + 1], n)[:, 0]
        counts[:, j] = np.bincount(interval[rows], minlength=n)
    return sums, counts


def _kahan_in_rounds(interval: npt.NDArray[np.int64], values: Array, n: int) -> Array:
    """Kahan sums per interval of ``values`` (rows sorted by ``interval``, all counted), from -0.0.

    Round ``r`` adds the ``r``-th row of every interval that has more than ``r`` rows, all at once. Intervals are
    ranked by their number of rows, largest first, so those still adding in round ``r`` are a leading slice of the
    running sums, and the rows are laid out round by round, so each round reads one contiguous block.
    """
    rows, columns = values.shape
    if rows == 0:
        return np.full((n, columns), -0.0)  # the additive identity: a sum of -0.0 samples stays -0.0
    first = np.concatenate([[0], np.flatnonzero(interval[1:] != interval[:-1]) + 1])
    size = np.diff(np.append(first, rows))
    largest = int(size.max())
    if largest == 1:  # one row per interval (the 4 Hz streams): -0.0 + x is x, bit for bit
        sums = np.full((n, columns), -0.0)
        sums[interval] = values
        return sums
    # Largest first, ties in interval order; a small key sorts by radix.
    key = (largest - size).astype(np.int16 if largest < 2**15 else np.int64)
    by_size = np.argsort(key, kind="stable")
    slot = np.empty(first.size, dtype=np.int64)
    slot[by_size] = np.arange(first.size)
    still = np.searchsorted(-size[by_size], -np.arange(largest), side="left")  # intervals with more than r rows
    start = np.concatenate([[0], np.cumsum(still)])
    rank = np.arange(rows) - np.repeat(first, size)
    position = np.empty(rows, dtype=np.int64)
    position[start[rank] + np.repeat(slot, size)] = np.arange(rows)
    laid_out = np.take(values, position, axis=0)
    total = np.full((first.size + 1, columns), -0.0)  # the last row stays -0.0: the sum of an empty interval
    carry = np.zeros_like(total)
    y, t = np.empty_like(total), np.empty_like(total)
    for r, m in enumerate(still):
        s, c, y_r, t_r = total[:m], carry[:m], y[:m], t[:m]
        np.subtract(laid_out[start[r] : start[r] + m], c, out=y_r)
        np.add(s, y_r, out=t_r)
        np.subtract(t_r, s, out=c)
        np.subtract(c, y_r, out=c)
        s[...] = t_r
    row_of = np.full(n, first.size, dtype=np.int64)
    row_of[interval[first]] = slot
    return np.take(total, row_of, axis=0)


class _Grid:
    """A flight's grid: ``n`` intervals of ``period`` ns centred on ``t0 + k * period``; columns built on it."""

    def __init__(self, t0: int, period: int, n: int) -> None:
        self.t0, self.period, self.n = t0, period, n
        self.columns: dict[str, pa.Array] = {}

    def add_means(self, names: Sequence[str], utc: npt.NDArray[np.int64], values: Array, null: BoolArray) -> None:
        """Each column's mean over each interval, null where the interval has no non-null sample.

        The sums are Kahan-compensated and add each interval's samples in row order (:func:`interval_sums`), so
        the same samples always give the same bits, whatever the thread count.
        """
        k = (utc - self.t0 + self.period // 2) // self.period
        inside = (k >= 0) & (k < self.n)
        sums, counts = interval_sums(k[inside], values[inside], ~null[inside], self.n)
        for j, name in enumerate(names):
            self.columns[name] = pa.array(sums[:, j] / np.maximum(counts[:, j], 1), mask=counts[:, j] == 0)

    def add_frame_means(self, frame: pl.DataFrame, names: Sequence[str], renamed: Sequence[str] | None = None) -> None:
        """:meth:`add_means` of columns of a polars frame (nulls skipped, NaN kept), optionally renamed."""
        self.add_means(
            renamed or names,
            frame["utc_ns"].cast(pl.Int64).to_numpy(),  # an absent stream's empty frame is all Float64
            frame.select(names).fill_null(np.nan).to_numpy().reshape(-1, len(names)),
            frame.select(pl.col(names).is_null()).to_numpy().reshape(-1, len(names)),
        )

    def null(self, name: str) -> BoolArray:
        """Where a column built on the grid is null."""
        return np.asarray(self.columns[name].is_null().to_numpy(zero_copy_only=False), dtype=bool)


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


def flight_state(
    streams: Mapping[str, pl.DataFrame],
    *,
    campaign: str,
    flight: str,
    stations: Sequence[str],
    station_columns: Sequence[str] | None = None,
    rate_hz: float = 4.0,
    truth: pl.DataFrame | None = None,
) -> pl.DataFrame | None:
    """One flight's ``state`` rows from its stream frames in memory (no warehouse needed).

    Args:
        streams: stream name -> this flight's rows of that stream, with at least the columns of
            :data:`STATE_STREAMS` (in any row order; a missing stream counts as no samples).
        campaign: campaign name (the ``campaign`` column).
        flight: flight id (the ``flight`` column).
        stations: the campaign's anemometer stations in campaign order; the first one present in ``wind_ref`` sets
            the grid's phase.
        station_columns: the stations that get ``wind_*_<station>`` and ``gap_wind_<station>`` columns, in this
            order (the materialiser passes every station of the warehouse); default: ``sorted(stations)``.
        rate_hz: the grid rate (the anemometer rate, 4 Hz in the thesis).
        truth: this flight's rows of the simulator's ``truth/wind.parquet`` (``utc_ns`` and the keys of
            :data:`TRUTH_COLUMNS`, see :func:`read_truth`); None: the truth columns are null.

    Returns:
        The rows, sorted by ``utc_ns``, with the columns of :func:`windscope.schemas.views.state_schema` for
        ``station_columns`` in its order; None when the flight has neither attitude nor IMU samples.
    """
    period = grid_period_ns(rate_hz)
    columns_for = sorted(stations) if station_columns is None else list(station_columns)
    attitude = _stream(streams, "attitude")
    imu = _stream(streams, "imu")
    vehicle = _most_rows(attitude) or _most_rows(imu)
    if vehicle is None:
        return None
    attitude = attitude.filter(pl.col("source") == vehicle)
    imu = imu.filter((pl.col("source") == vehicle) & (pl.col("instance") == 0))
    wind = _stream(streams, "wind_ref")
    present = [s for s in stations if s in set(wind["source"].to_list())]
    span = [f["utc_ns"] for f in (attitude, imu) if f.height]
    start, end = min(int(s[0]) for s in span), max(int(s[-1]) for s in span)
    phase = _phase(wind, present[0] if present else None, period)
    t0 = start + (phase - start) % period
    n = (end - t0) // period + 1
    grid = _Grid(t0, period, n)
    utc = t0 + period * np.arange(n, dtype=np.int64)

    t_att = attitude["utc_ns"].to_numpy()
    angles = np.unwrap(attitude.select("roll", "pitch", "yaw").to_numpy(), axis=0)
    grid.add_means(["roll", "pitch", "yaw"], t_att, angles, np.zeros(angles.shape, dtype=bool))
    yaw = grid.columns["yaw"]
    grid.columns["yaw"] = pa.array(wrap_angle(yaw.to_numpy(zero_copy_only=False)), mask=grid.null("yaw"))

    t_imu = imu["utc_ns"].to_numpy()
    at_imu, has_attitude = _interpolated(t_att, angles, t_imu, _ATTITUDE_MAX_GAP_NS)
    acc = acceleration_from_specific_force(
        rotation_matrix(at_imu[:, 0], at_imu[:, 1], at_imu[:, 2]), imu.select("acc_x", "acc_y", "acc_z").to_numpy()
    )
    grid.add_means(
        ["acc_e", "acc_n", "acc_u"], t_imu[has_attitude], acc[has_attitude], np.zeros(acc[has_attitude].shape, bool)
    )

    position = _stream(streams, "position")
    if position.height:
        position = position.filter(pl.col("source") == position_source(position))
    values, _ = _interpolated(
        position["utc_ns"].to_numpy(),
        position.select(_GNSS).fill_null(np.nan).to_numpy().reshape(-1, len(_GNSS)),
        utc,
        _GNSS_MAX_GAP_NS,
    )
    for j, name in enumerate(_GNSS):
        grid.columns[name] = pa.array(values[:, j], mask=np.isnan(values[:, j]))

    rotors = _stream(streams, "rotors").filter(pl.col("rpm_1").is_not_null())
    rpm_source = _most_rows(rotors)
    grid.add_frame_means(rotors if rpm_source is None else rotors.filter(pl.col("source") == rpm_source), _RPM)
    for station in columns_for:
        grid.add_frame_means(
            wind.filter(pl.col("source") == station), ["wind_e", "wind_n"], [f"wind_e_{station}", f"wind_n_{station}"]
        )
    if truth is not None and truth.height:
        grid.add_frame_means(truth.sort("utc_ns"), list(TRUTH_COLUMNS), list(TRUTH_COLUMNS.values()))
    else:
        grid.columns.update({name: pa.nulls(n, pa.float64()) for name in TRUTH_COLUMNS.values()})
    gaps = {
        "gap_imu": "acc_e",
        "gap_attitude": "yaw",
        "gap_gnss": "pos_e",
        "gap_rpm": "rpm_1",
        "gap_truth": "wind_true_e",
        **{f"gap_wind_{s}": f"wind_e_{s}" for s in columns_for},
    }
    grid.columns.update({flag: pa.array(grid.null(name)) for flag, name in gaps.items()})
    grid.columns.update(
        utc_ns=pa.array(utc), campaign=pa.array([campaign] * n, pa.string()), flight=pa.array([flight] * n, pa.string())
    )
    return as_frame(pa.table(grid.columns)).select(state_schema(columns_for).names)
