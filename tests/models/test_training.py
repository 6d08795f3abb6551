"""Training on the quick campaign: loss drops, runs are reproducible, folders round-trip, baselines agree with the
views' physics, learning sets built in memory exclude the validation windows."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch

from windscope.errors import WarehouseError
from windscope.models.config import ModelConfig
from windscope.models.data import learning_sets, read_flight
from windscope.models.registry import ModelNotFoundError, list_models, load_model
from windscope.models.training import train_model

QUICK = {"epochs": 2, "hidden": (16, 8)}


def test_gru_loss_drops_and_the_folder_is_complete(models_warehouse: Path, tmp_path: Path) -> None:
    model = train_model(models_warehouse, ModelConfig(kind="gru", **QUICK), out=tmp_path / "gru")
    losses = [r["train_loss"] for r in model.history]
    assert len(losses) == 2 and losses[1] < losses[0]
    assert model.history[0]["learning_rate"] == pytest.approx(1e-3)
    names = {p.name for p in (tmp_path / "gru").iterdir()}
    assert {"config.json", "weights.pt", "normaliser.json", "history.json", "splits.parquet", "MODEL_CARD.md"} <= names
    config = json.loads((tmp_path / "gru" / "config.json").read_text())
    assert config["id"] == "gru_hybrid_rpm"
    assert config["data"]["table_versions"].keys() == {"state", "features", "examples"}
    assert config["data"]["examples"]["train"] > 0
    card = (tmp_path / "gru" / "MODEL_CARD.md").read_text()
    assert "weights_only=True" in card and "drag_e" in card


@pytest.mark.parametrize("kind", ["gru", "lstm"])
def test_same_seed_same_weights_other_seed_other_weights(models_warehouse: Path, tmp_path: Path, kind: str) -> None:
    weights = []
    for i, seed in enumerate((3, 3, 4)):
        train_model(models_warehouse, ModelConfig(kind=kind, seed=seed, **QUICK), out=tmp_path / str(i))
        weights.append(torch.load(tmp_path / str(i) / "weights.pt", weights_only=True))
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    assert not all(torch.equal(weights[0][k], weights[2][k]) for k in weights[0])


@pytest.mark.parametrize("kind", ["gru", "ann", "gpr", "polynomial"])
def test_save_load_round_trip_predicts_the_same(models_warehouse: Path, tmp_path: Path, kind: str) -> None:
    scope = "drag_airspeed" if kind == "polynomial" else "hybrid"
    config = ModelConfig(kind=kind, scope=scope, active_set=200, gpr_steps=20, **QUICK)
    trained = train_model(models_warehouse, config, out=tmp_path / kind)
    loaded = load_model(tmp_path / kind)
    assert loaded.config == trained.config
    _, validation, _ = learning_sets(models_warehouse, config)
    expected = trained.predict_windows(validation.windows)
    assert np.isfinite(expected).all()
    np.testing.assert_array_equal(loaded.predict_windows(validation.windows), expected)


def test_constant_drag_baseline_is_the_views_constant_drag_wind(models_warehouse: Path, tmp_path: Path) -> None:
    model = train_model(models_warehouse, ModelConfig(kind="constant_drag", scope="drag_airspeed"), out=tmp_path / "cd")
    state, features = read_flight(models_warehouse, "quick-sim", "2022-01-28_f1")
    estimate = model.predict(state, features)
    both = estimate.join(features.select("utc_ns", "wind_cd_e", "wind_cd_n"), on="utc_ns").drop_nulls()
    assert both.height > 100
    np.testing.assert_allclose(both["wind_e"], both["wind_cd_e"], atol=1e-9)
    np.testing.assert_allclose(both["wind_n"], both["wind_cd_n"], atol=1e-9)


def test_fitted_drag_area_is_recorded_with_its_uncertainty(models_warehouse: Path, tmp_path: Path) -> None:
    config = ModelConfig(kind="constant_drag", scope="drag_airspeed", drag_area=None)
    model = train_model(models_warehouse, config, out=tmp_path / "fit")
    assert model.id == "constant_drag_fitted"
    parameters = model.extra["parameters"]
    assert parameters["fitted"] and 0.05 < parameters["drag_area"] < 5.0 and parameters["drag_area_std"] > 0


def test_rebuilt_training_sets_leave_the_validation_windows_out(models_warehouse: Path) -> None:
    base = ModelConfig(kind="gru", **QUICK)
    stored, validation, info = learning_sets(models_warehouse, base)
    assert info["training_set"] == "examples view"
    unrotated, validation_again, rebuilt = learning_sets(models_warehouse, base.with_changes(rotations=1, cells=0))
    assert rebuilt["training_set"] == "rebuilt in memory: 1 rotations, no reduction"
    assert (unrotated.examples["rotation"] == 0).all()
    np.testing.assert_array_equal(validation_again.windows, validation.windows)
    held = set(validation.examples.select("flight", "start_utc_ns").rows())
    assert not held & set(unrotated.examples.select("flight", "start_utc_ns").rows())
    assert unrotated.size > stored.size / 10  # every unrotated window outside validation, not one per cell


def test_models_are_listed_and_a_missing_folder_says_so(models_warehouse: Path, writable_warehouse: Path) -> None:
    train_model(writable_warehouse, ModelConfig(kind="polynomial", scope="drag_airspeed"))
    rows = list_models(writable_warehouse)
    assert [r["model"] for r in rows] == ["polynomial"]
    assert rows[0]["validation_rmse"] > 0 and rows[0]["test_rmse_truth"] is None
    with pytest.raises(ModelNotFoundError, match="no model here"):
        load_model(writable_warehouse / "models" / "nothing")


def test_training_without_views_says_how_to_make_them(tmp_path: Path, models_warehouse: Path) -> None:
    with pytest.raises(WarehouseError, match="no windscope warehouse here"):
        train_model(tmp_path / "empty", ModelConfig(kind="gru"))
    with pytest.raises(WarehouseError, match="--window 10"):
        train_model(models_warehouse, ModelConfig(kind="gru", window=5))


def test_whole_flight_prediction_is_null_on_the_ground_and_at_the_ends(models_warehouse: Path, tmp_path: Path) -> None:
    model = train_model(models_warehouse, ModelConfig(kind="ann", **QUICK), out=tmp_path / "ann")
    state, features = read_flight(models_warehouse, "quick-sim", "2022-01-28_f2")
    estimate = model.predict(state, features)
    assert estimate.height == state.height
    assert estimate["wind_e"][: model.window - 2].is_null().all() and estimate["wind_e"][-1] is None
    grounded = features.filter(~pl.col("airborne").fill_null(True))["utc_ns"]
    assert estimate.filter(pl.col("utc_ns").is_in(grounded.implode()))["wind_e"].is_null().all()
    assert estimate["wind_e"].is_not_null().sum() > state.height / 2


def test_ctrl_c_keeps_the_best_epoch_so_far(models_warehouse: Path, tmp_path: Path) -> None:
    def interrupt_after_two(record: object) -> None:
        if record.epoch == 2:  # type: ignore[attr-defined]
            raise KeyboardInterrupt

    config = ModelConfig(kind="ann", epochs=20, hidden=(16, 8))
    model = train_model(models_warehouse, config, out=tmp_path / "ann", on_epoch=interrupt_after_two)
    assert model.extra["interrupted"] and model.extra["epochs_run"] == 2
    best = min(r["validation_rmse"] for r in model.history)
    assert model.extra["validation_rmse"] == pytest.approx(best, rel=1e-5)
    assert json.loads((tmp_path / "ann" / "config.json").read_text())["training"]["interrupted"] is True


def test_gru_epochs_are_reported_in_order_and_the_best_one_is_kept(models_warehouse: Path, tmp_path: Path) -> None:
    # Each epoch's validation runs beside the next epoch's training: the records still come one per epoch, in order,
    # and the weights kept are those of the epoch with the lowest validation RMSE.
    seen: list[int] = []
    config = ModelConfig(kind="gru", epochs=3, hidden=(16, 8))
    model = train_model(models_warehouse, config, out=tmp_path / "gru", on_epoch=lambda r: seen.append(r.epoch))
    assert seen == [1, 2, 3] and [r["epoch"] for r in model.history] == [1, 2, 3]
    best = min(r["validation_rmse"] for r in model.history)
    assert [r["best"] for r in model.history] == [
        r["validation_rmse"] < min([math.inf] + [q["validation_rmse"] for q in model.history[:i]])
        for i, r in enumerate(model.history)
    ]
    assert model.extra["validation_rmse"] == pytest.approx(best, rel=1e-5)
