"""Uncertainty through the real pipeline on the quick campaign: calibration saved and loaded, sigma columns in
``predict``, ``predictions``, ``evaluate`` and the streaming estimator, models without a calibration, old tables."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pytest
from deltalake import write_deltalake

from windscope.models.config import ModelConfig
from windscope.models.data import read_flight
from windscope.models.evaluate import evaluate, evaluate_estimator, model_info
from windscope.models.predict import predict_flights
from windscope.models.registry import TrainedModel, load_model
from windscope.models.streaming import StreamingEstimator
from windscope.models.training import train_model
from windscope.models.uncertainty import CALIBRATION, CONDITIONERS, coverage
from windscope.schemas.predictions import predictions_schema
from windscope.store.predictions import read_predictions, write_predictions
from windscope.store.sums import SUMS

FLIGHT = "2022-01-28_f1"


@pytest.fixture(scope="module")
def polynomial(models_warehouse: Path, tmp_path_factory: pytest.TempPathFactory) -> TrainedModel:
    """The polynomial baseline trained once on the quick warehouse (read-only here)."""
    out = tmp_path_factory.mktemp("uncertainty") / "p"
    return train_model(models_warehouse, ModelConfig(kind="polynomial", scope="drag_airspeed"), out=out)


def _sigmas_follow_estimates(frame: pl.DataFrame) -> None:
    estimated = frame.filter(pl.col("wind_e").is_not_null())
    assert estimated.height > 50
    for column in ("wind_e_std", "wind_n_std"):
        assert estimated[column].null_count() == 0 and estimated[column].min() > 0, column  # type: ignore[operator]
        assert frame.filter(pl.col("wind_e").is_null())[column].null_count() == frame["wind_e"].null_count()


def test_training_saves_a_calibration_that_loads_and_gives_each_estimate_a_sigma(
    models_warehouse: Path, polynomial: TrainedModel
) -> None:
    model = polynomial
    assert model.directory is not None
    folder = model.directory
    assert model.calibration is not None and (folder / CALIBRATION).is_file()
    c = model.calibration
    assert c.fitted_at == "train" and c.against == "station" and c.examples > 20 and c.conditioner in CONDITIONERS
    assert set(c.selection) >= {"none", "ground_speed", "estimate_speed", "airspeed"}
    assert c.discrepancy.pair == "sonic_a/sonic_b" and c.discrepancy.rows > 0  # the quick campaign has two stations
    loaded = load_model(folder)
    assert loaded.calibration == c
    state, features = read_flight(models_warehouse, "quick-sim", FLIGHT)
    frame = loaded.predict(state, features)
    assert frame.columns == ["utc_ns", "wind_e", "wind_n", "wind_e_std", "wind_n_std"]
    _sigmas_follow_estimates(frame)
    assert "Uncertainty" in (folder / "MODEL_CARD.md").read_text()


def test_predictions_carry_sigmas_and_a_model_without_calibration_says_so(
    writable_warehouse: Path, tmp_path: Path
) -> None:
    folder = tmp_path / "cd"
    train_model(writable_warehouse, ModelConfig(kind="constant_drag", scope="drag_airspeed"), out=folder)
    summary = predict_flights(writable_warehouse, folder)
    assert summary.uncertainty.startswith("calibration.json (fitted at train")
    rows = pl.from_arrow(read_predictions(writable_warehouse, model="constant_drag"))
    assert isinstance(rows, pl.DataFrame) and rows.height == summary.rows
    _sigmas_follow_estimates(rows)

    # A model trained before calibrations existed: its folder has none (nor checksums, which came later).
    (folder / CALIBRATION).unlink()
    (folder / SUMS).unlink()
    old = load_model(folder)
    assert old.calibration is None
    assert old.uncertainty(np.zeros((1, old.window, len(old.columns))), np.zeros((1, 2))) is None
    state, features = read_flight(writable_warehouse, "quick-sim", FLIGHT)
    assert old.predict(state, features)["wind_e_std"].null_count() == state.height
    again = predict_flights(writable_warehouse, old)
    assert again.uncertainty.startswith("none: the model has no calibration")
    rows = pl.from_arrow(read_predictions(writable_warehouse, model="constant_drag"))
    assert isinstance(rows, pl.DataFrame) and rows["wind_e_std"].null_count() == rows.height

    # evaluate fits the calibration the training would have, from the same validation set, and keeps it.
    evaluated = evaluate(writable_warehouse, folder, report=False)
    fitted = load_model(folder).calibration
    assert fitted is not None and fitted.fitted_at == "evaluate"
    assert evaluated.metrics["uncertainty"]["calibrated"] is True
    assert evaluated.metrics["splits"]["test"]["truth"]["coverage_2sigma"] is not None
    rows = pl.from_arrow(read_predictions(writable_warehouse, model="constant_drag"))
    assert isinstance(rows, pl.DataFrame)
    _sigmas_follow_estimates(rows)


def test_coverage_in_metrics_is_recomputed_from_the_samples(models_warehouse: Path, polynomial: TrainedModel) -> None:
    model = polynomial
    evaluation = evaluate_estimator(models_warehouse, model, model_info(model.config))
    for split, samples in (("validation", evaluation.validation), ("test", evaluation.test)):
        for against in ("reference", "truth"):
            expected = coverage(samples["estimate"], samples["std"], samples[against])
            scored = evaluation.metrics["splits"][split][against]
            assert scored["coverage_2sigma"] == pytest.approx(expected["coverage_2sigma"]), (split, against)
            assert scored["n_coverage"] == expected["n_coverage"] > 0
    curves = evaluation.metrics["uncertainty"]["curves"]
    assert set(curves) == {"validation/reference", "validation/truth", "test/reference", "test/truth"}
    levels = evaluation.metrics["uncertainty"]["levels"]
    at_two_sigma = levels.index(0.9545)
    assert curves["test/truth"][at_two_sigma] == pytest.approx(
        evaluation.metrics["splits"]["test"]["truth"]["coverage_2sigma"], abs=1e-3
    )
    series = evaluation.test_series[0]
    assert series.std is not None and np.nanmin(series.std) > 0


def test_the_gpr_sigma_comes_from_its_own_variance_when_that_helps(models_warehouse: Path, tmp_path: Path) -> None:
    config = ModelConfig(kind="gpr", scope="hybrid", active_set=100, gpr_steps=10)
    model = train_model(models_warehouse, config, out=tmp_path / "gpr")
    assert model.calibration is not None
    assert {"gp_raw", "gp_std"} <= set(model.calibration.selection)
    windows = np.zeros((3, model.window, len(model.columns)))
    windows[1, :, 0] = np.nan  # a missing input: no sigma either
    own = model.estimator.predictive_std(windows)  # type: ignore[attr-defined]
    assert np.isfinite(own[[0, 2]]).all() and (own[[0, 2]] > 0).all() and np.isnan(own[1]).all()


def test_streaming_returns_the_sigma_predict_gives(models_warehouse: Path, polynomial: TrainedModel) -> None:
    model = polynomial
    state, features = read_flight(models_warehouse, "quick-sim", FLIGHT)
    batch = model.predict(state, features).select("wind_e_std", "wind_n_std").to_numpy()
    rows = state.join(features.drop("campaign", "flight"), on="utc_ns").sort("utc_ns").to_dicts()
    stream = StreamingEstimator(model)
    streamed = np.full((len(rows), 2), np.nan)
    for i, row in enumerate(rows):
        result = stream.update(row)
        if result is not None:
            streamed[i] = result.wind_e_std, result.wind_n_std
    both = np.isfinite(streamed[1:]).all(axis=1) & np.isfinite(batch[:-1]).all(axis=1)
    assert both.sum() > len(rows) / 2
    np.testing.assert_allclose(streamed[1:][both], batch[:-1][both], rtol=1e-5)  # float32 ring buffer


def test_a_predictions_table_written_before_the_sigma_columns_reads_and_takes_new_rows(
    writable_warehouse: Path,
) -> None:
    old_fields = [f for f in predictions_schema() if not f.name.endswith("_std")]
    old = pa.table(
        {
            "campaign": ["quick-sim"] * 2,
            "flight": [FLIGHT] * 2,
            "model": ["old"] * 2,
            "utc_ns": [1, 2],
            "wind_e": [1.0, 2.0],
            "wind_n": [0.0, 0.5],
            "split": ["none"] * 2,
        },
        schema=pa.schema(old_fields),
    )
    write_deltalake(str(writable_warehouse / "tables" / "predictions"), old, partition_by=["campaign", "flight"])
    read = read_predictions(writable_warehouse, model="old")
    assert read.schema.equals(predictions_schema()) and read["wind_e_std"].null_count == 2
    new = old.append_column("wind_e_std", pa.array([0.3, 0.4])).append_column("wind_n_std", pa.array([0.3, 0.4]))
    write_predictions(writable_warehouse, new.set_column(2, "model", pa.array(["new"] * 2)))
    assert read_predictions(writable_warehouse, model="new")["wind_e_std"].to_pylist() == [0.3, 0.4]
    assert read_predictions(writable_warehouse, model="old")["wind_e_std"].null_count == 2
    # A writer that gives no sigma columns at all (an older client) is still taken: the sigmas are null.
    write_predictions(writable_warehouse, old.set_column(2, "model", pa.array(["older"] * 2)))
    assert read_predictions(writable_warehouse, model="older")["wind_n_std"].null_count == 2
    assert json.dumps(read_predictions(writable_warehouse).schema.names) == json.dumps(predictions_schema().names)
