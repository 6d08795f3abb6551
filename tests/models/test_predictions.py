"""The predictions table: one model's rows of one flight replaced as a whole, splits, another campaign."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pytest

from windscope.errors import WarehouseError
from windscope.models.config import ModelConfig
from windscope.models.predict import predict_flights
from windscope.models.training import train_model
from windscope.schemas.predictions import predictions_schema
from windscope.store.predictions import read_predictions, write_predictions


def test_predicting_again_replaces_one_models_rows_of_one_flight(writable_warehouse: Path, tmp_path: Path) -> None:
    wh = writable_warehouse
    cd = train_model(wh, ModelConfig(kind="constant_drag", scope="drag_airspeed"), out=tmp_path / "cd")
    poly = train_model(wh, ModelConfig(kind="polynomial", scope="drag_airspeed"), out=tmp_path / "poly")
    first = predict_flights(wh, cd)
    predict_flights(wh, poly)
    assert first.rows == read_predictions(wh, model="constant_drag").num_rows > 0
    flight = "2022-01-28_f1"
    before = read_predictions(wh, "quick-sim", flight, "constant_drag")
    again = predict_flights(wh, cd, flights=[flight])
    assert again.flights == [f"quick-sim/{flight}"]
    after = read_predictions(wh, "quick-sim", flight, "constant_drag")
    assert after.equals(before)  # the same rows once, not twice
    assert read_predictions(wh, model="constant_drag").num_rows == first.rows
    assert read_predictions(wh, model="polynomial").num_rows > 0  # the other model's rows untouched
    assert read_predictions(wh).schema.equals(predictions_schema())


def test_splits_follow_what_the_model_learned_from(writable_warehouse: Path, tmp_path: Path) -> None:
    model = train_model(writable_warehouse, ModelConfig(kind="polynomial", scope="drag_airspeed"), out=tmp_path / "p")
    summary = predict_flights(writable_warehouse, model)
    assert set(summary.splits) == {"train", "validation", "test"}
    rows = read_predictions(writable_warehouse, model="polynomial")
    test_flights = {t.split("/")[1] for t in model.data["test_flights"]}
    is_test = pc.is_in(rows["flight"], pa.array(sorted(test_flights)))
    assert pc.all(pc.equal(rows.filter(is_test)["split"], "test")).as_py()
    validation = model.splits().filter(model.splits()["split"] == "validation")
    assert summary.splits["validation"] <= validation.height


def test_write_refuses_unknown_splits_and_missing_columns(writable_warehouse: Path) -> None:
    good = predictions_schema().empty_table()
    with pytest.raises(WarehouseError, match="column"):
        write_predictions(writable_warehouse, good.drop_columns(["split"]))
    bad = pa.table(
        {
            "campaign": ["quick-sim"],
            "flight": ["x"],
            "model": ["m"],
            "utc_ns": [1],
            "wind_e": [0.0],
            "wind_n": [0.0],
            "split": ["holdout"],
        }
    )
    with pytest.raises(WarehouseError, match="split"):
        write_predictions(writable_warehouse, bad)


def test_unknown_flights_and_campaigns_are_named(writable_warehouse: Path, tmp_path: Path) -> None:
    model = train_model(writable_warehouse, ModelConfig(kind="polynomial", scope="drag_airspeed"), out=tmp_path / "p")
    with pytest.raises(WarehouseError, match="flight\\(s\\) nope have no views"):
        predict_flights(writable_warehouse, model, flights=["nope"])
    with pytest.raises(WarehouseError, match="no views of campaign 'other'"):
        predict_flights(writable_warehouse, model, campaign="other")
