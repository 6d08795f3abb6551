"""The learning set: windows of state rows, rotations, grid reduction and splits (thesis sec 6.3).

A window is ``window`` consecutive, equally spaced ``state`` rows of one flight; it is a candidate when none of its
rows has a gap of IMU, attitude, GNSS or rotor speeds, the drone is airborne on every row and every row has body
drag. A window never crosses a flight boundary. The target is the reference station's wind (the campaign's first
station) at the second-to-last row T-1; a window without it is no example.

Test examples are the unrotated windows of complete test flights (``test_flights`` of campaign.toml, else chosen by
:func:`choose_test_flights`). Every other window is rotated ``rotations`` times (alpha_i = 2 pi i / k, eqs
6.6-6.10); the rotated pool is reduced over an even ``cells`` x ``cells`` grid of (drag_bx, drag_by) at T-1
keeping one random example per occupied cell (training), and what is left is reduced again on the same grid
(validation). Body drag does not change under rotation, so all ``k`` rotations of a window share a cell and a
cell's pool is its windows times ``k``.

Examples are stored compactly, one row per selected (window, rotation): flight, window start, rotation, alpha,
split, cell and the rotated target. The window's rows are this flight's ``state``/``features`` rows from
``start_utc_ns`` on; :func:`load_windows` gathers and rotates them into an array. :func:`windows_from_frames` cuts
the same windows from one flight's frames in memory, without a warehouse.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as pads

from windscope.errors import WarehouseError
from windscope.physics import rotate_z, wrap_angle
from windscope.schemas.views import SPLITS, examples_schema
from windscope.store.catalog import open_warehouse
from windscope.store.layout import Warehouse
from windscope.store.tables import open_table
from windscope.views._frames import Array, as_frame, column, stack

__all__ = [
    "ROTATED_PAIRS",
    "WINDOW_SOURCES",
    "Examples",
    "FlightWindows",
    "HeldOutFlights",
    "build_examples",
    "choose_test_flights",
    "flight_windows",
    "grid_cells",
    "load_windows",
    "read_flight_views",
    "reduce_grid",
    "rotate_windows",
    "split_test_flights",
    "windows_from_frames",
]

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

# The state's gap flags (gap_<source>) that keep a window from being an example.
WINDOW_SOURCES = ("imu", "attitude", "gnss", "rpm")

_HOVER_SPEED = 1.0
_MIN_FLIGHTS_FOR_TEST = 4
_KEYS = ("campaign", "flight")


@dataclass(frozen=True)
class FlightWindows:
    """The example windows of one flight (after the gap and target rules), for splitting and reduction.

    Attributes:
        campaign: campaign name.
        flight: flight id.
        start_utc_ns: utc_ns of each window's first row.
        target_utc_ns: utc_ns of each window's target row T-1.
        drag_b: body drag (drag_bx, drag_by) at T-1, shape (windows, 2).
        target: the reference station's wind (east, north) at T-1, shape (windows, 2).
        target_true: the simulator's true wind at T-1 (NaN without truth), shape (windows, 2).
        ground_speed: the flight's mean horizontal ground speed (m/s), NaN without GNSS.
        wind_speed: the flight's mean reference wind speed (m/s), NaN without a reference station.
        candidates: window starts before the rules (every start with ``window`` rows left).
        dropped: windows not kept, by ``window_<reason>`` (each window counted for its first reason).
    """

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


@dataclass(frozen=True)
class _Rules:
    """Which window starts of one flight pass the rules, and the reference wind at each start's T-1."""

    keep: npt.NDArray[np.bool_]
    dropped: dict[str, int]
    target: Array
    target_row: npt.NDArray[np.int64]
    drag_b: Array


def _window_rules(state: pl.DataFrame, features: pl.DataFrame, reference: str | None, window: int) -> _Rules:
    """Apply the window rules to one flight's rows (``state`` and ``features`` aligned row by row)."""
    n = state.height
    starts = max(n - window + 1, 0)
    remaining = np.ones(starts, dtype=bool)
    dropped: dict[str, int] = {}
    drag_b = stack(features, ["drag_bx", "drag_by"])
    # The grid of one flight has no holes; frames assembled elsewhere may, and a window must not span one.
    steps = np.diff(state["utc_ns"].to_numpy())
    reasons: list[tuple[str, npt.NDArray[np.bool_], int]] = [
        ("time_jump", steps != (steps.min() if steps.size else 0), window - 1)
    ]
    reasons += [(f"gap_{source}", state[f"gap_{source}"].to_numpy(), window) for source in WINDOW_SOURCES]
    reasons.append(("on_ground", ~features["airborne"].fill_null(False).to_numpy(), window))
    reasons.append(("no_body_drag", np.asarray(~np.isfinite(drag_b).all(axis=1)), window))
    for reason, flags, span in reasons:
        hit = _any_in_window(flags, span) & remaining if starts else remaining
        if hit.any():
            dropped[f"window_{reason}"] = int(hit.sum())
        remaining &= ~hit
    target_row = np.arange(starts) + window - 2
    if reference is None:
        target = np.full((starts, 2), np.nan)
    else:
        target = stack(state, [f"wind_e_{reference}", f"wind_n_{reference}"])[target_row]
        no_target = remaining & ~np.isfinite(target).all(axis=1)
        if no_target.any():
            dropped["window_no_reference_wind"] = int(no_target.sum())
        remaining &= ~no_target
    return _Rules(keep=remaining, dropped=dropped, target=target, target_row=target_row, drag_b=drag_b)


def flight_windows(state: pl.DataFrame, features: pl.DataFrame, reference: str | None, window: int) -> FlightWindows:
    """The example windows of one flight, from its ``state`` and ``features`` rows (aligned row by row, sorted).

    Without a ``reference`` station no window has a target, so the flight gives no examples.
    """
    rules = _window_rules(state, features, reference, window)
    keep, dropped = rules.keep, dict(rules.dropped)
    if reference is None and keep.any():
        dropped["window_no_reference_wind"] = int(keep.sum())
        keep = np.zeros_like(keep)
    starts = keep.size
    rows = rules.target_row[keep]
    utc = state["utc_ns"].to_numpy()
    speed = np.hypot(column(state, "vel_e"), column(state, "vel_n"))
    wind = np.hypot(*stack(state, [f"wind_e_{reference}", f"wind_n_{reference}"]).T) if reference else speed * np.nan
    return FlightWindows(
        campaign=str(state["campaign"][0]),
        flight=str(state["flight"][0]),
        start_utc_ns=utc[:starts][keep],
        target_utc_ns=utc[rows],
        drag_b=rules.drag_b[rows],
        target=rules.target[keep],
        target_true=stack(state, ["wind_true_e", "wind_true_n"])[rows],
        ground_speed=float(np.nanmean(speed)) if np.isfinite(speed).any() else float("nan"),
        wind_speed=float(np.nanmean(wind)) if np.isfinite(wind).any() else float("nan"),
        candidates=starts,
        dropped=dropped,
    )


def windows_from_frames(
    state: pl.DataFrame,
    features: pl.DataFrame,
    columns: Sequence[str],
    window: int = 10,
    *,
    reference: str | None = None,
) -> tuple[Array, pl.DataFrame]:
    """Every example window of one flight, cut from its frames in memory (no warehouse, no rotation).

    The rules are those of the stored examples: no window crosses a gap of IMU, attitude, GNSS or rotor speeds, a
    row on the ground, a row without body drag, a hole in the time grid or a flight boundary. The stored examples
    also need the reference station's wind at T-1; pass ``reference`` to apply that rule too (for training), leave
    it None to get every window an estimator can be run on.

    Args:
        state: one flight's ``state`` rows (e.g. from :func:`windscope.views.state.flight_state`), any row order.
        features: the same flight's ``features`` rows (e.g. from :func:`windscope.views.features.flight_features`),
            matched to ``state`` by ``utc_ns``.
        columns: ``state`` and ``features`` columns, in the order wanted on the last axis.
        window: rows per window (n); the target row T-1 is row n-2 of the window.
        reference: the station whose wind at T-1 a window must have; None: no such rule.

    Returns:
        ``(windows, rows)``: a float64 array of shape (windows, window, len(columns)), nulls as NaN, in time order,
        and a frame with one row per window: ``campaign``, ``flight``, ``start_utc_ns`` (first row) and
        ``target_utc_ns`` (the T-1 row).

    Raises:
        ValueError: rows of more than one flight, ``window`` below 2, or a column in neither frame.
    """
    if window < 2:
        raise ValueError(f"window must be at least 2 rows so that T-1 exists (got {window})")
    flights = state.select(*_KEYS).unique()
    if flights.height > 1:
        raise ValueError(f"windows of one flight at a time; the state holds {flights.height} flights")
    known = set(state.columns) | set(features.columns)
    unknown = [c for c in columns if c not in known]
    if unknown:
        raise ValueError(f"column(s) {', '.join(unknown)} are in neither state nor features")
    joined = state.sort("utc_ns").join(features.drop(*_KEYS, strict=False), on="utc_ns", how="left", suffix="_f")
    rules = _window_rules(joined, joined, reference, window)
    first = np.flatnonzero(rules.keep)
    values = stack(joined, columns) if joined.height else np.zeros((0, len(columns)))
    out = values[first[:, None] + np.arange(window)] if first.size else np.zeros((0, window, len(columns)))
    utc = joined["utc_ns"].to_numpy()
    campaign, flight = (str(flights[k][0]) if flights.height else "" for k in _KEYS)
    rows = pl.DataFrame(
        {
            "campaign": [campaign] * first.size,
            "flight": [flight] * first.size,
            "start_utc_ns": utc[first],
            "target_utc_ns": utc[first + window - 2],
        },
        schema={"campaign": pl.String, "flight": pl.String, "start_utc_ns": pl.Int64, "target_utc_ns": pl.Int64},
    )
    return out, rows


def rotate_windows(windows: Array, columns: Sequence[str], alpha: Array, *, in_place: bool = False) -> Array:
    """Windows seen in a global frame rotated by ``alpha`` about z (eqs 6.6-6.10).

    Pairs of :data:`ROTATED_PAIRS` and station winds (``wind_e_<s>``, ``wind_n_<s>``) present in ``columns`` rotate;
    yaw gains alpha (wrapped to (-pi, pi]); every other column (body frame, vertical, roll, pitch, rotor speeds) is
    unchanged.

    Args:
        windows: shape (windows, rows, len(columns)).
        columns: the names of the last axis.
        alpha: one angle per window (rad), shape (windows,).
        in_place: rotate ``windows`` itself instead of a copy.

    Returns:
        The rotated windows (``windows`` itself when ``in_place``).
    """
    out = windows if in_place else windows.copy()
    angle = np.asarray(alpha, dtype=np.float64)[:, None]
    position = {name: j for j, name in enumerate(columns)}
    pairs = [*ROTATED_PAIRS, *((x, "wind_n_" + x[7:]) for x in columns if x.startswith("wind_e_"))]
    for x, y in pairs:
        if x in position and y in position:
            out[..., position[x]], out[..., position[y]] = rotate_z(out[..., position[x]], out[..., position[y]], angle)
    if "yaw" in position:
        out[..., position["yaw"]] = wrap_angle(out[..., position["yaw"]] + angle)
    return out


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


@dataclass(frozen=True)
class HeldOutFlights:
    """A campaign's test flights, how they were found, and what to know about them."""

    flights: tuple[str, ...]
    how: str
    warnings: tuple[str, ...]


def split_test_flights(campaign: str, named: Sequence[str], windows: Sequence[FlightWindows]) -> HeldOutFlights:
    """The test flights of one campaign: those campaign.toml names, else :func:`choose_test_flights`.

    Args:
        campaign: the campaign name.
        named: ``test_flights`` of its campaign facts (may be empty).
        windows: the example windows of the warehouse's flights (other campaigns' are ignored).
    """
    mine = {w.flight: w for w in windows if w.campaign == campaign}
    warnings = []
    missing = sorted(set(named) - set(mine))
    if missing:
        warnings.append(f"{campaign}: test flight(s) {', '.join(missing)} of campaign.toml have no views rows")
    if named:
        return HeldOutFlights(tuple(f for f in named if f in mine), "campaign.toml", tuple(warnings))
    chosen = choose_test_flights({f: (w.ground_speed, w.wind_speed) for f, w in mine.items()})
    if not chosen:
        warnings.append(f"{campaign}: fewer than {_MIN_FLIGHTS_FOR_TEST} usable flights, no test flights")
    return HeldOutFlights(chosen, "chosen: hover/low wind, hover/high wind, fast/high wind", tuple(warnings))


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


def grid_cells(points: Array, cells: int) -> tuple[npt.NDArray[np.int64], Array, Array]:
    """The reduction grid: each point's cell on an even ``cells`` x ``cells`` grid spanning the points.

    Args:
        points: (drag_bx, drag_by) per unrotated window, shape (n, 2).
        cells: cells per axis.

    Returns:
        ``(cell, edges_x, edges_y)``: the row-major cell index of each point (what :func:`reduce_grid` takes) and
        the grid's edges along each axis (``cells + 1`` each; a flat axis spans 1).
    """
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


@dataclass(frozen=True)
class Examples:
    """The ``examples`` rows and what the body-drag histograms are drawn from.

    Attributes:
        table: the rows, in :func:`windscope.schemas.views.examples_schema` (test, then training, then validation).
        pool_drag: (drag_bx, drag_by) of every unrotated non-test window, shape (n, 2).
        train_drag: (drag_bx, drag_by) of every training example.
        grid_edges: the reduction grid's edges in drag_bx and in drag_by.
    """

    table: pa.Table
    pool_drag: Array
    train_drag: Array
    grid_edges: tuple[Array, Array]


def build_examples(
    windows: Sequence[FlightWindows], test: set[tuple[str, str]], *, rotations: int, cells: int, seed: int
) -> Examples:
    """Split, rotate and reduce the windows of every flight into the ``examples`` rows.

    Args:
        windows: the example windows of each flight (:func:`flight_windows`).
        test: the (campaign, flight) pairs held out for testing (their windows stay unrotated).
        rotations: rotations per window (k, including the original).
        cells: cells per axis of the (drag_bx, drag_by) reduction grid.
        seed: seed of the reduction's random choices.
    """
    is_test = np.zeros(0, dtype=bool)
    source = np.zeros(0, dtype=np.int64)
    if windows:
        is_test = np.concatenate([np.full(w.start_utc_ns.size, (w.campaign, w.flight) in test) for w in windows])
        source = np.concatenate([np.full(w.start_utc_ns.size, i, dtype=np.int64) for i, w in enumerate(windows)])

    def cat(name: str) -> Array:
        parts = [getattr(w, name) for w in windows]
        return np.concatenate(parts) if parts else np.zeros((0, 2))

    start, target_utc, drag_b = cat("start_utc_ns"), cat("target_utc_ns"), cat("drag_b")
    target, target_true = cat("target"), cat("target_true")
    pool = np.flatnonzero(~is_test)
    cell_of_pool, edges_x, edges_y = grid_cells(drag_b[pool], cells)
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
    return Examples(
        table=table, pool_drag=drag_b[pool], train_drag=drag_b[pool[train_i]], grid_edges=(edges_x, edges_y)
    )


def _view_datasets(wh: Warehouse, names: Sequence[str]) -> dict[str, pads.Dataset]:
    tables = {name: open_table(wh, name) for name in names}
    if any(dt is None for dt in tables.values()):
        raise WarehouseError(f"{wh.uri}: no views yet; run `windscope views --warehouse {wh.uri}` first")
    return {name: dt.to_pyarrow_dataset() for name, dt in tables.items() if dt is not None}


def read_flight_views(warehouse: str | Warehouse, campaign: str, flight: str) -> tuple[pl.DataFrame, pl.DataFrame]:
    """One flight's stored ``state`` and ``features`` rows, each sorted by ``utc_ns`` (no rows: empty frames).

    What :func:`windows_from_frames` takes, read from a warehouse.

    Raises:
        WarehouseError: no warehouse there, or no views yet.
    """
    datasets = _view_datasets(open_warehouse(warehouse), ("state", "features"))
    where = (pc.field("campaign") == campaign) & (pc.field("flight") == flight)
    state, features = (as_frame(datasets[name].to_table(filter=where)).sort("utc_ns") for name in ("state", "features"))
    return state, features


def load_windows(
    warehouse: str | Warehouse, columns: Sequence[str], *, split: str, window: int = 10
) -> tuple[Array, pl.DataFrame]:
    """Gather the examples of a split into an array, each window rotated by its example's alpha.

    Args:
        warehouse: the warehouse.
        columns: ``state`` and ``features`` columns, in the order wanted on the last axis.
        split: ``train``, ``validation`` or ``test``.
        window: rows per example (as given to :func:`windscope.views.materialise.materialise_views`).

    Returns:
        ``(windows, examples)``: an array of shape (examples, window, columns) and the examples' rows in the same
        order (sorted by campaign, flight, start_utc_ns, rotation), rotated as :func:`rotate_windows` does.

    Raises:
        WarehouseError: no views yet, an unknown split or column.
    """
    wh = open_warehouse(warehouse)
    if split not in SPLITS:
        raise WarehouseError(f"split {split!r} unknown; choose from {', '.join(SPLITS)}")
    datasets = _view_datasets(wh, ("state", "features", "examples"))
    known = set(datasets["state"].schema.names) | set(datasets["features"].schema.names)
    unknown = [c for c in columns if c not in known]
    if unknown:
        raise WarehouseError(f"column(s) {', '.join(unknown)} are in neither state nor features")
    examples = as_frame(datasets["examples"].to_table(filter=pc.field("split") == split)).sort(
        ["campaign", "flight", "start_utc_ns", "rotation"]
    )
    out = np.empty((examples.height, window, len(columns)))
    state_columns = [c for c in columns if c in datasets["state"].schema.names]
    feature_columns = [c for c in columns if c not in state_columns]
    for (c, f), group in examples.group_by(["campaign", "flight"], maintain_order=True):
        where = (pc.field("campaign") == c) & (pc.field("flight") == f)
        rows = as_frame(datasets["state"].to_table(columns=["utc_ns", *state_columns], filter=where))
        extra = as_frame(datasets["features"].to_table(columns=["utc_ns", *feature_columns], filter=where))
        joined = rows.join(extra, on="utc_ns", how="left").sort("utc_ns")
        values = stack(joined, columns)
        first = np.searchsorted(joined["utc_ns"].to_numpy(), group["start_utc_ns"].to_numpy())
        where_rows = examples.with_row_index("i").filter((pl.col("campaign") == c) & (pl.col("flight") == f))["i"]
        out[where_rows.to_numpy()] = values[first[:, None] + np.arange(window)]
    return rotate_windows(out, columns, examples["alpha"].to_numpy(), in_place=True), examples
