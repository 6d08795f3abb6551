"""Examples: windows that never cross gaps or flights, grid reduction, splits, rotation, and windows from frames."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from views_support import PERIOD, ROTATIONS, WINDOW, Views

from windscope.errors import WarehouseError
from windscope.schemas.views import examples_schema
from windscope.views import (
    choose_test_flights,
    grid_cells,
    load_windows,
    read_flight_views,
    reduce_grid,
    rotate_windows,
    windows_from_frames,
)

TEST_FLIGHT = "2021-09-12_f1"


def _frames(views: Views, flight: str) -> tuple[pl.DataFrame, pl.DataFrame]:
    state, features = read_flight_views(str(views.root), "quick-sim", flight)
    assert state.height == features.height > 0
    assert (state["flight"] == flight).all() and state["utc_ns"].is_sorted()
    return state, features


def test_windows_never_cross_flights_or_gaps(views: Views) -> None:
    state, examples = views.read("state"), views.read("examples")
    assert examples.columns == examples_schema().names
    starts = examples.select("flight", "start_utc_ns", "target_utc_ns").unique()
    assert (starts["target_utc_ns"] - starts["start_utc_ns"] == (WINDOW - 2) * PERIOD).all()
    window_rows = (
        starts.join(state.select("flight", "utc_ns", "gap_imu", "gap_rpm"), on="flight")
        .filter(
            (pl.col("utc_ns") >= pl.col("start_utc_ns"))
            & (pl.col("utc_ns") <= pl.col("start_utc_ns") + (WINDOW - 1) * PERIOD)
        )
        .group_by("flight", "start_utc_ns")
        .agg(pl.len(), pl.col("gap_imu").any(), pl.col("gap_rpm").any())
    )
    assert window_rows.height == starts.height
    assert (window_rows["len"] == WINDOW).all()
    assert not window_rows["gap_imu"].any() and not window_rows["gap_rpm"].any()


def test_reduction_keeps_at_most_one_example_per_cell_and_splits_hold_out_whole_flights(views: Views) -> None:
    summary = views.summary
    examples = views.read("examples")
    train, validation, test = (examples.filter(pl.col("split") == s) for s in ("train", "validation", "test"))
    assert train.height and validation.height and test.height
    assert train["cell"].n_unique() == train.height and validation["cell"].n_unique() == validation.height
    assert set(test["flight"]) == {TEST_FLIGHT} == set(summary.test_flights["quick-sim"]["flights"])
    assert (test["rotation"] == 0).all() and test["cell"].is_null().all()
    assert TEST_FLIGHT not in set(train["flight"]) | set(validation["flight"])
    assert set(train["rotation"]) <= set(range(ROTATIONS))
    twice = train.join(validation, on=["flight", "start_utc_ns", "rotation"])
    assert twice.height == 0
    assert summary.splits == {"train": train.height, "validation": validation.height, "test": test.height}
    assert summary.windows["kept"] == summary.windows["candidates"] - sum(
        n for reason, n in summary.windows.items() if reason.startswith("window_")
    )


def test_rotated_windows_rotate_global_vectors_and_keep_body_drag(views: Views) -> None:
    columns = ["vel_e", "vel_n", "drag_e", "drag_n", "drag_bx", "drag_by", "yaw", "rpm_1", "wind_e_sonic_a"]
    windows, examples = load_windows(str(views.root), [*columns, "wind_n_sonic_a"], split="train")
    assert windows.shape == (examples.height, WINDOW, len(columns) + 1)
    target_row = windows[:, WINDOW - 2]
    np.testing.assert_allclose(target_row[:, 4], examples["drag_bx"].to_numpy(), atol=1e-12)
    np.testing.assert_allclose(target_row[:, 8], examples["target_e"].to_numpy(), atol=1e-12)
    np.testing.assert_allclose(target_row[:, 9], examples["target_n"].to_numpy(), atol=1e-12)
    features = views.read("features").join(views.read("state"), on=["campaign", "flight", "utc_ns"])
    original = examples.join(
        features, left_on=["flight", "target_utc_ns"], right_on=["flight", "utc_ns"], maintain_order="left"
    )
    np.testing.assert_allclose(
        np.hypot(target_row[:, 0], target_row[:, 1]), np.hypot(original["vel_e"], original["vel_n"]), atol=1e-9
    )
    np.testing.assert_allclose(
        np.hypot(target_row[:, 2], target_row[:, 3]), np.hypot(original["drag_e"], original["drag_n"]), atol=1e-9
    )
    np.testing.assert_allclose(target_row[:, 7], original["rpm_1"].to_numpy())
    rotated = examples["rotation"].to_numpy() > 0
    assert rotated.any()
    assert not np.allclose(target_row[rotated, 0], original["vel_e"].to_numpy()[rotated])


def test_rotate_windows_by_a_quarter_turn_maps_east_to_north() -> None:
    columns = ["vel_e", "vel_n", "drag_bx", "yaw", "wind_e_s1", "wind_n_s1"]
    windows = np.array([[[1.0, 0.0, 0.5, 3.0, 0.0, 2.0]]])
    turned = rotate_windows(windows, columns, np.array([np.pi / 2]))
    np.testing.assert_allclose(turned[0, 0], [0.0, 1.0, 0.5, 3.0 + np.pi / 2 - 2 * np.pi, -2.0, 0.0], atol=1e-12)
    assert windows[0, 0, 0] == 1.0  # a copy unless in_place
    assert rotate_windows(windows, columns, np.array([0.1]), in_place=True) is windows


def test_windows_from_frames_are_the_stored_test_windows(views: Views) -> None:
    columns = ["vel_e", "acc_u", "drag_bx", "drag_by", "wind_e_sonic_a"]
    stored, stored_rows = load_windows(str(views.root), columns, split="test")
    state, features = _frames(views, TEST_FLIGHT)
    # Test examples are every window of the test flight that has a target, unrotated: the same rules exactly.
    windows, rows = windows_from_frames(state, features, columns, WINDOW, reference="sonic_a")
    assert rows["start_utc_ns"].to_list() == stored_rows["start_utc_ns"].to_list()
    assert rows["target_utc_ns"].to_list() == stored_rows["target_utc_ns"].to_list()
    assert set(rows["flight"]) == {TEST_FLIGHT}
    np.testing.assert_array_equal(windows, stored)
    # Without a reference every gap-free airborne window is there, the ones with a target among them.
    everything, all_rows = windows_from_frames(state.sample(fraction=1.0, shuffle=True, seed=3), features, columns)
    assert set(rows["start_utc_ns"]) <= set(all_rows["start_utc_ns"]) and everything.shape[0] >= windows.shape[0]
    assert (np.diff(all_rows["start_utc_ns"].to_numpy()) > 0).all()


def test_windows_from_frames_never_span_a_hole_in_the_grid(views: Views) -> None:
    state, features = _frames(views, TEST_FLIGHT)
    _, rows = windows_from_frames(state, features, ["vel_e"], WINDOW)
    hole = int(rows["start_utc_ns"][rows.height // 2]) + 3 * PERIOD
    _, holed = windows_from_frames(state.filter(pl.col("utc_ns") != hole), features, ["vel_e"], WINDOW)
    start = holed["start_utc_ns"].to_numpy()
    spans_hole = (start <= hole) & (start + (WINDOW - 1) * PERIOD >= hole)
    assert holed.height > 0 and not spans_hole.any()
    assert holed.height == rows.height - int(
        ((rows["start_utc_ns"] <= hole) & (rows["start_utc_ns"] + (WINDOW - 1) * PERIOD >= hole)).sum()
    )


def test_windows_from_frames_errors(views: Views) -> None:
    state, features = views.read("state"), views.read("features")
    with pytest.raises(ValueError, match="one flight at a time; the state holds 3 flights"):
        windows_from_frames(state, features, ["vel_e"])
    one, one_features = _frames(views, TEST_FLIGHT)
    with pytest.raises(ValueError, match=r"column\(s\) speed are in neither state nor features"):
        windows_from_frames(one, one_features, ["speed"])
    with pytest.raises(ValueError, match="window must be at least 2 rows"):
        windows_from_frames(one, one_features, ["vel_e"], 1)


def test_reduce_grid_draws_one_per_cell_and_never_the_same_twice() -> None:
    cells = np.array([3, 3, 3, 7, 9, 9], dtype=np.int64)
    (train, train_rot), (val, val_rot) = reduce_grid(cells, 1, np.random.default_rng(0))
    assert sorted(cells[train]) == [3, 7, 9]
    # Cell 7 has one unrotated example: with k = 1 nothing is left for validation there.
    assert sorted(cells[val]) == [3, 9]
    assert not set(zip(train.tolist(), train_rot.tolist(), strict=True)) & set(
        zip(val.tolist(), val_rot.tolist(), strict=True)
    )
    (_, _), (val_k, _) = reduce_grid(cells, 10, np.random.default_rng(0))
    assert sorted(cells[val_k]) == [3, 7, 9]


def test_choose_test_flights_follows_the_thesis_rule() -> None:
    flights = {
        "calm_hover": (0.1, 0.8),
        "windy_hover": (0.2, 5.0),
        "mid_hover": (0.1, 2.0),
        "slow_circle": (1.5, 6.0),
        "fast_square": (4.0, 4.5),
        "fast_calm": (4.5, 0.5),
    }
    assert choose_test_flights(flights) == ("calm_hover", "fast_square", "windy_hover")
    assert choose_test_flights({"a": (0.1, 1.0), "b": (3.0, 2.0)}) == ()


def test_load_windows_errors_say_what_to_do(views: Views) -> None:
    with pytest.raises(WarehouseError, match="no views yet; run `windscope views --warehouse"):
        load_windows(str(views.ingested), ["vel_e"], split="train")
    with pytest.raises(WarehouseError, match="no views yet; run `windscope views --warehouse"):
        read_flight_views(str(views.ingested), "quick-sim", TEST_FLIGHT)
    with pytest.raises(WarehouseError, match="split 'holdout' unknown; choose from train"):
        load_windows(str(views.root), ["vel_e"], split="holdout")
    with pytest.raises(WarehouseError, match=r"column\(s\) speed are in neither state nor features"):
        load_windows(str(views.root), ["speed"], split="train")


def test_grid_cells_span_the_points_row_major() -> None:
    points = np.array([[0.0, 0.0], [1.0, 1.0], [0.99, 0.0], [0.0, 0.5]])
    cell, edges_x, edges_y = grid_cells(points, 4)
    assert cell.tolist() == [0, 15, 12, 2]
    np.testing.assert_allclose(edges_x, [0.0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(edges_y, edges_x)
    flat, _, flat_y = grid_cells(np.array([[2.0, 3.0], [5.0, 3.0]]), 2)
    assert flat.tolist() == [0, 2] and flat_y[-1] - flat_y[0] == 1.0
