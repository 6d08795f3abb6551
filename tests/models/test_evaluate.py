"""Evaluation on the quick campaign: the metrics.json contract, scores recomputed from the views and the predictions
table by another path, the floors, truth from a campaign folder, and truth files that break the contract."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest

from windscope.errors import CampaignError
from windscope.models.config import ModelConfig
from windscope.models.evaluate import EvaluateSummary, evaluate, evaluate_estimator, model_info
from windscope.models.metrics import experimental_floor, wind_errors
from windscope.models.registry import load_model
from windscope.models.training import train_model
from windscope.models.uncertainty import coverage
from windscope.store.predictions import read_predictions

ERROR_FIELDS = {"rmse_e", "rmse_n", "rmse", "nrmse", "rmse_speed", "rmse_dir_deg", "n"}
# The uncertainty's extension of each entry (DESIGN.md: extend, don't rename); truth also scores the variant of
# sigma with the station-to-drone discrepancy removed.
COVERAGE_FIELDS = {"coverage_1sigma", "coverage_2sigma", "std_mean", "z_rms", "n_coverage"}
REMOVED_FIELDS = {"coverage_1sigma_discrepancy_removed", "coverage_2sigma_discrepancy_removed"}
TEST_FLIGHT = "2021-09-12_f1"  # quick_config's test flight


@pytest.fixture(scope="module")
def evaluated(models_warehouse: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, EvaluateSummary]:
    """A copy of the quick warehouse with the constant-drag baseline trained and evaluated."""
    root = tmp_path_factory.mktemp("evaluate")
    warehouse = root / "warehouse"
    shutil.copytree(models_warehouse, warehouse)
    model = train_model(warehouse, ModelConfig(kind="constant_drag", scope="drag_airspeed"), out=root / "cd")
    assert model.directory is not None
    return warehouse, evaluate(warehouse, model.directory, report=False)


def _views(warehouse: Path, name: str) -> pl.DataFrame:
    return pl.read_delta(str(warehouse / "tables" / name))


def test_metrics_file_follows_the_contract(evaluated: tuple[Path, EvaluateSummary]) -> None:
    _, summary = evaluated
    metrics = json.loads(Path(summary.metrics_file).read_text())
    assert metrics == json.loads(json.dumps(summary.metrics))
    assert (metrics["model"], metrics["scope"], metrics["rpm"]) == ("constant_drag", "drag_airspeed", True)
    assert set(metrics["splits"]) == {"validation", "test", f"test/{TEST_FLIGHT}"}
    for split, by_against in metrics["splits"].items():
        assert set(by_against) == {"reference", "truth"}, split
        for against, errors in by_against.items():
            extra = REMOVED_FIELDS if against == "truth" else set()
            assert set(errors) == ERROR_FIELDS | COVERAGE_FIELDS | extra and errors["n"] > 50
            assert 0.05 < errors["rmse"] < 3.0
            assert errors["n_coverage"] == 2 * errors["n"]  # both axes of every sample have a sigma
            assert 0.0 < errors["coverage_1sigma"] <= errors["coverage_2sigma"] <= 1.0
    assert metrics["truth"] == "views" and metrics["reference"] == {"quick-sim": "sonic_a"}


def test_test_scores_equal_the_predictions_table_against_the_state_view(
    evaluated: tuple[Path, EvaluateSummary],
) -> None:
    # Another path to the same number: the rows evaluate wrote to `predictions`, joined with the state view at the
    # test examples' target rows.
    warehouse, summary = evaluated
    rows = pl.from_arrow(read_predictions(warehouse, model="constant_drag"))
    assert isinstance(rows, pl.DataFrame)
    assert set(rows["flight"].unique()) == {TEST_FLIGHT, "2022-01-28_f1", "2022-01-28_f2"}
    assert set(rows.filter(pl.col("flight") == TEST_FLIGHT)["split"].unique()) == {"test"}
    targets = _views(warehouse, "examples").filter(pl.col("split") == "test").select("flight", "target_utc_ns")
    joined = (
        targets.join(rows, left_on=["flight", "target_utc_ns"], right_on=["flight", "utc_ns"], how="left")
        .join(_views(warehouse, "state"), left_on=["flight", "target_utc_ns"], right_on=["flight", "utc_ns"])
        .fill_null(np.nan)
    )
    for against, (e, n) in {
        "reference": ("wind_e_sonic_a", "wind_n_sonic_a"),
        "truth": ("wind_true_e", "wind_true_n"),
    }.items():
        expected = wind_errors(joined["wind_e"], joined["wind_n"], joined[e], joined[n])
        got = {k: v for k, v in summary.metrics["splits"]["test"][against].items() if k in ERROR_FIELDS}
        assert got == pytest.approx(expected, rel=1e-9), against
        # ... and the coverage from the table's sigmas.
        sigma = np.column_stack([joined["wind_e_std"], joined["wind_n_std"]])
        estimate = np.column_stack([joined["wind_e"], joined["wind_n"]])
        covered = coverage(estimate, sigma, np.column_stack([joined[e], joined[n]]))
        assert summary.metrics["splits"]["test"][against]["coverage_2sigma"] == pytest.approx(
            covered["coverage_2sigma"]
        )


def test_validation_score_equals_trainings_own(evaluated: tuple[Path, EvaluateSummary]) -> None:
    # Training scored the same rotated validation windows against the same station target with its own code.
    _, summary = evaluated
    model = load_model(summary.model_dir)
    assert summary.metrics["splits"]["validation"]["reference"]["rmse"] == pytest.approx(
        model.extra["validation_rmse"], rel=1e-9
    )


def test_floors_are_the_stations_on_the_same_samples(evaluated: tuple[Path, EvaluateSummary]) -> None:
    warehouse, summary = evaluated
    floor = summary.metrics["floor"]
    state = _views(warehouse, "state")
    targets = _views(warehouse, "examples").filter(pl.col("split") == "test").select("flight", "target_utc_ns")
    at = targets.join(state, left_on=["flight", "target_utc_ns"], right_on=["flight", "utc_ns"]).fill_null(np.nan)
    station = wind_errors(at["wind_e_sonic_a"], at["wind_n_sonic_a"], at["wind_true_e"], at["wind_true_n"])
    assert floor["test"]["station:sonic_a"]["truth"] == pytest.approx(station, rel=1e-9)
    assert floor["best_station"] == "sonic_a"  # the test flight is of 2021, before sonic_b was installed
    assert set(floor["test"]) == {"station:sonic_a", "convection"}
    assert floor["test"]["convection"]["truth"]["n"] > 50
    # The two stations over every airborne row where both report: the floor `windscope demo` prints.
    airborne = _views(warehouse, "features").select("flight", "utc_ns", "airborne")
    flying = state.join(airborne, on=["flight", "utc_ns"]).filter(pl.col("airborne"))
    expected = experimental_floor(flying, "sonic_a", "sonic_b")["stations"]
    assert floor["stations"]["sonic_a/sonic_b"] == pytest.approx(expected, rel=1e-9)
    windows = summary.metrics["averaging"]["window_s"]
    assert windows[0] == 1 and windows[-1] == 300
    for name in ("model/reference", "model/truth", "station/truth", "stations sonic_a/sonic_b"):
        curve = summary.metrics["averaging"]["curves"][name]
        assert len(curve) == len(windows) and curve[0] is not None
    # Averaging removes uncorrelated gusts: two stations 10 m apart agree better over a minute than over a second.
    pair = summary.metrics["averaging"]["curves"]["stations sonic_a/sonic_b"]
    assert pair[windows.index(60)] < pair[0]


def test_truth_from_a_campaign_folder_equals_the_views_truth(
    evaluated: tuple[Path, EvaluateSummary], quick_campaign: Path
) -> None:
    warehouse, summary = evaluated
    model = load_model(summary.model_dir)
    from_folder = evaluate_estimator(warehouse, model, model_info(model.config), truth_dir=quick_campaign)
    assert from_folder.metrics["truth"] == "truth_dir"
    for split in ("validation", "test"):
        assert from_folder.metrics["splits"][split]["truth"] == pytest.approx(
            summary.metrics["splits"][split]["truth"], rel=1e-9
        )


def _truth_without(campaign: Path, tmp_path: Path, column: str) -> Path:
    folder = tmp_path / "other-campaign"
    (folder / "truth").mkdir(parents=True)
    pl.read_parquet(campaign / "truth" / "wind.parquet").drop(column).write_parquet(folder / "truth" / "wind.parquet")
    return folder


@pytest.mark.parametrize("column", ["wind_n", "utc_ns"])
def test_a_truth_file_lacking_a_column_is_named(
    evaluated: tuple[Path, EvaluateSummary], quick_campaign: Path, tmp_path: Path, column: str
) -> None:
    warehouse, summary = evaluated
    model = load_model(summary.model_dir)
    folder = _truth_without(quick_campaign, tmp_path, column)
    with pytest.raises(CampaignError, match=re.escape(f"wind.parquet: truth file lacks column '{column}'")):
        evaluate_estimator(warehouse, model, model_info(model.config), truth_dir=folder)
    with pytest.raises(CampaignError, match=re.escape("no truth/wind.parquet")):
        evaluate_estimator(warehouse, model, model_info(model.config), truth_dir=tmp_path / "nowhere")


def test_a_real_campaign_without_truth_is_scored_against_the_station(
    evaluated: tuple[Path, EvaluateSummary], tmp_path: Path
) -> None:
    # Views materialised without the simulator's truth: no "truth" entries, no truth curves, no station floors.
    from windscope.views import materialise_views

    warehouse, summary = evaluated
    copy = tmp_path / "warehouse"
    shutil.copytree(warehouse, copy)
    materialise_views(str(copy), cells=40)  # the models conftest's grid for the quick campaign
    model = load_model(summary.model_dir)
    metrics: dict[str, Any] = evaluate_estimator(copy, model, model_info(model.config)).metrics
    assert metrics["truth"] == "none"
    assert all(set(v) == {"reference"} for v in metrics["splits"].values())
    assert "model/truth" not in metrics["averaging"]["curves"]
    assert metrics["floor"]["best_station"] is None and "stations" in metrics["floor"]


def test_the_command_names_the_missing_truth_column_in_one_line(
    evaluated: tuple[Path, EvaluateSummary], quick_campaign: Path, tmp_path: Path
) -> None:
    warehouse, summary = evaluated
    windscope = Path(sys.executable).parent / "windscope"
    folder = _truth_without(quick_campaign, tmp_path, "wind_e")
    done = subprocess.run(
        [
            str(windscope),
            "evaluate",
            "--warehouse",
            str(warehouse),
            "--model",
            summary.model_dir,
            "--truth",
            str(folder),
        ],
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
    )
    assert done.returncode == 1 and done.stderr.count("\n") == 1, done.stderr
    assert "truth file lacks column 'wind_e'" in done.stderr and "Traceback" not in done.stderr


def test_evaluate_predicts_each_test_flight_once_and_writes_what_predict_writes(
    writable_warehouse: Path, tmp_path: Path
) -> None:
    from windscope.models.predict import predict_flights

    model = train_model(writable_warehouse, ModelConfig(kind="polynomial", scope="drag_airspeed"), out=tmp_path / "p")
    assert model.directory is not None
    lines: list[str] = []
    evaluate(writable_warehouse, model.directory, report=False, progress=lines.append)
    assert f"predicting quick-sim/{TEST_FLIGHT}" not in lines  # its estimate came from the evaluation
    assert "predicting quick-sim/2022-01-28_f1" in lines
    written = pl.from_arrow(read_predictions(writable_warehouse, "quick-sim", TEST_FLIGHT, "polynomial"))
    predict_flights(writable_warehouse, model.directory, flights=[TEST_FLIGHT])
    again = pl.from_arrow(read_predictions(writable_warehouse, "quick-sim", TEST_FLIGHT, "polynomial"))
    assert isinstance(written, pl.DataFrame) and isinstance(again, pl.DataFrame) and written.height > 100
    assert written.sort("utc_ns").equals(again.sort("utc_ns"))
