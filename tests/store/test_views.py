"""Feature views of the quick campaign: resampling rules, gap flags, drag against truth, windows, reduction, splits."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest

from windscope.errors import CampaignError, WarehouseError
from windscope.schemas.views import examples_schema, features_schema, state_schema
from windscope.store.export import export
from windscope.store.ingest import IngestSummary
from windscope.store.views import ViewsSummary, choose_test_flights, load_windows, materialise_views, reduce_grid

PERIOD = 250_000_000
WINDOW = 10
ROTATIONS = 10


@pytest.fixture(scope="module")
def views(
    quick_warehouse: tuple[Path, IngestSummary], quick_campaign: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, ViewsSummary]:
    root = tmp_path_factory.mktemp("views") / "warehouse"
    shutil.copytree(quick_warehouse[0], root)
    summary = materialise_views(
        str(root), cells=40, histogram_dir=root.parent / "hist", truth_dirs={"quick-sim": quick_campaign}
    )
    return root, summary


def _read(root: Path, view: str) -> pl.DataFrame:
    return pl.read_delta(str(root / "tables" / view))


def test_views_have_the_contract_columns_and_one_row_per_interval(views: tuple[Path, ViewsSummary]) -> None:
    root, summary = views
    state, features = _read(root, "state"), _read(root, "features")
    assert state.columns == state_schema(["sonic_a", "sonic_b"]).names
    assert features.columns == features_schema().names
    assert summary.rows["state"] == state.height == features.height > 0
    assert len(summary.flights) == 3
    for (flight,), rows in state.group_by(["flight"]):
        steps = np.diff(rows.sort("utc_ns")["utc_ns"].to_numpy())
        assert (steps == PERIOD).all(), flight
    roll, pitch, yaw = (state[c].drop_nulls().to_numpy() for c in ("roll", "pitch", "yaw"))
    assert np.abs(yaw).max() <= np.pi and np.abs(roll).max() < 1.0 and np.abs(pitch).max() < 1.0


def test_gap_flags_say_exactly_where_a_source_had_no_samples(
    views: tuple[Path, ViewsSummary], quick_warehouse: tuple[Path, IngestSummary]
) -> None:
    state = _read(views[0], "state")
    for flag, column in (
        ("gap_rpm", "rpm_1"),
        ("gap_imu", "acc_e"),
        ("gap_gnss", "pos_e"),
        ("gap_truth", "wind_true_e"),
    ):
        assert (state[flag] == state[column].is_null()).all(), flag
    assert (state["gap_wind_sonic_b"] == state["wind_e_sonic_b"].is_null()).all()
    # Station B stands only from 2022 on: on the 2021 flight its columns are null and flagged, not filled.
    first_day = state.filter(pl.col("flight").str.starts_with("2021-"))
    assert first_day.height and first_day["gap_wind_sonic_b"].all()
    rpm = pl.read_delta(str(quick_warehouse[0] / "tables" / "rotors")).filter(pl.col("source") == "rpm")
    for (flight,), rows in state.group_by(["flight"]):
        stamps = np.sort(rpm.filter(pl.col("flight") == flight)["utc_ns"].to_numpy())
        centre = rows["utc_ns"].to_numpy()
        inside = np.searchsorted(stamps, centre + PERIOD // 2) - np.searchsorted(stamps, centre - PERIOD // 2)
        np.testing.assert_array_equal(inside == 0, rows["gap_rpm"].to_numpy())


def test_rotor_drag_matches_the_simulated_aerodynamic_force(views: tuple[Path, ViewsSummary]) -> None:
    rmse = views[1].drag_rmse
    # Noise floor of the simulated sensors (IMU 0.15 m/s^2 white at 25 Hz, attitude 0.15 deg) is about 0.2 N.
    assert rmse["drag"]["e"] < 0.45 and rmse["drag"]["n"] < 0.45
    assert rmse["drag"]["bx"] < 0.45 and rmse["drag"]["by"] < 0.45
    state = _read(views[0], "state")
    spread = float(np.nanstd(state["drag_true_e"].to_numpy()))
    assert spread > 3 * rmse["drag"]["e"]


def test_windows_never_cross_flights_or_gaps(views: tuple[Path, ViewsSummary]) -> None:
    root, _ = views
    state, examples = _read(root, "state"), _read(root, "examples")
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


def test_reduction_keeps_at_most_one_example_per_cell_and_splits_hold_out_whole_flights(
    views: tuple[Path, ViewsSummary],
) -> None:
    root, summary = views
    examples = _read(root, "examples")
    train, validation, test = (examples.filter(pl.col("split") == s) for s in ("train", "validation", "test"))
    assert train.height and validation.height and test.height
    assert train["cell"].n_unique() == train.height and validation["cell"].n_unique() == validation.height
    assert set(test["flight"]) == {"2021-09-12_f1"} == set(summary.test_flights["quick-sim"]["flights"])
    assert (test["rotation"] == 0).all() and test["cell"].is_null().all()
    assert "2021-09-12_f1" not in set(train["flight"]) | set(validation["flight"])
    assert set(train["rotation"]) <= set(range(ROTATIONS))
    twice = train.join(validation, on=["flight", "start_utc_ns", "rotation"])
    assert twice.height == 0
    assert summary.splits == {"train": train.height, "validation": validation.height, "test": test.height}
    assert summary.windows["kept"] == summary.windows["candidates"] - sum(
        n for reason, n in summary.windows.items() if reason.startswith("window_")
    )


def test_rotated_windows_rotate_global_vectors_and_keep_body_drag(views: tuple[Path, ViewsSummary]) -> None:
    root, _ = views
    columns = ["vel_e", "vel_n", "drag_e", "drag_n", "drag_bx", "drag_by", "yaw", "rpm_1", "wind_e_sonic_a"]
    windows, examples = load_windows(str(root), [*columns, "wind_n_sonic_a"], split="train")
    assert windows.shape == (examples.height, WINDOW, len(columns) + 1)
    target_row = windows[:, WINDOW - 2]
    np.testing.assert_allclose(target_row[:, 4], examples["drag_bx"].to_numpy(), atol=1e-12)
    np.testing.assert_allclose(target_row[:, 8], examples["target_e"].to_numpy(), atol=1e-12)
    np.testing.assert_allclose(target_row[:, 9], examples["target_n"].to_numpy(), atol=1e-12)
    features = _read(root, "features").join(_read(root, "state"), on=["campaign", "flight", "utc_ns"])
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


def test_histograms_show_before_and_after(views: tuple[Path, ViewsSummary]) -> None:
    summary = views[1]
    png, parquet = (Path(p) for p in summary.histograms)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = pl.from_arrow(pq.read_table(parquet))
    assert isinstance(table, pl.DataFrame)
    totals = dict(table.group_by("stage").agg(pl.col("count").sum()).iter_rows())
    assert totals["after"] == summary.splits["train"]
    assert totals["before"] == (summary.windows["kept"] - summary.splits["test"]) * ROTATIONS


def test_same_seed_same_examples_and_a_new_table_version(views: tuple[Path, ViewsSummary], tmp_path: Path) -> None:
    root = tmp_path / "wh"
    shutil.copytree(views[0], root)
    again = materialise_views(str(root), cells=40, seed=0)
    assert again.table_versions["examples"] == views[1].table_versions["examples"] + 1
    keys = ["flight", "start_utc_ns", "rotation", "split"]
    first = _read(views[0], "examples").select(keys).sort(keys)
    assert first.equals(_read(root, "examples").select(keys).sort(keys))
    assert again.drag_rmse == {}
    other = materialise_views(str(root), cells=40, seed=1)
    assert not first.equals(_read(root, "examples").select(keys).sort(keys))
    assert other.splits["test"] == views[1].splits["test"]


def test_export_carries_the_views_and_the_splits(views: tuple[Path, ViewsSummary], tmp_path: Path) -> None:
    summary = export(views[0], tmp_path / "out")
    assert summary.rows["examples"] == views[1].rows["examples"]
    splits = json.loads((tmp_path / "out" / "splits.json").read_text())
    assert splits["test"]["flights"] == ["quick-sim/2021-09-12_f1"]
    schema = json.loads((tmp_path / "out" / "schema.json").read_text())
    units = {f["name"]: f["unit"] for f in schema["views"]["features"]["fields"]}
    assert units["drag_bx"] == "N"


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


def test_view_errors_say_what_to_do(
    views: tuple[Path, ViewsSummary], quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    root = views[0]
    with pytest.raises(WarehouseError, match="no views yet; run `windscope views --warehouse"):
        load_windows(str(quick_warehouse[0]), ["vel_e"], split="train")
    with pytest.raises(WarehouseError, match="window must be at least 2 rows"):
        materialise_views(str(root), window=1)
    with pytest.raises(WarehouseError, match=r"rate_hz must be positive \(got 0"):
        materialise_views(str(root), rate_hz=0)
    with pytest.raises(WarehouseError, match=r"truth given for campaign\(s\) nope .*campaigns here: quick-sim"):
        materialise_views(str(root), truth_dirs={"nope": tmp_path})
    with pytest.raises(CampaignError, match=r"no wind\.parquet here nor in"):
        materialise_views(str(root), truth_dirs={"quick-sim": tmp_path})
    with pytest.raises(WarehouseError, match="no windscope warehouse here"):
        materialise_views(str(tmp_path / "none"))
    with pytest.raises(WarehouseError, match="split 'holdout' unknown; choose from train"):
        load_windows(str(root), ["vel_e"], split="holdout")
    with pytest.raises(WarehouseError, match=r"column\(s\) speed are in neither state nor features"):
        load_windows(str(root), ["speed"], split="train")
