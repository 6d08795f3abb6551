"""Estimated wind from the predictions table: arrows at the drone and series per model, several models compared."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
from rrd import entity_paths, load, rows, verify

from windscope.errors import WarehouseError
from windscope.replay import load_flight, model_id, models_with_predictions, replay, replay_held_out_flight
from windscope.store.catalog import open_warehouse
from windscope.store.predictions import write_predictions
from windscope.store.tables import open_table

CAMPAIGN = "quick-sim"


def _constant_drag_predictions(warehouse: str, flight: str, model: str, area_m2: float) -> pa.Table:
    """The constant-drag law's wind (eq 4.1) with drag area S C_D = ``area_m2``, from the views, as predictions rows.

    The features view holds the airspeed for S C_D = 1 m^2; the airspeed scales as 1/sqrt(S C_D).
    """
    where = (pc.field("campaign") == CAMPAIGN) & (pc.field("flight") == flight)
    wh = open_warehouse(warehouse)
    state = open_table(wh, "state").to_pyarrow_dataset().to_table(filter=where).sort_by("utc_ns")  # type: ignore[union-attr]
    features = open_table(wh, "features").to_pyarrow_dataset().to_table(filter=where).sort_by("utc_ns")  # type: ignore[union-attr]
    scale = 1 / np.sqrt(area_m2)
    wind = {
        axis: state[f"vel_{axis}"].to_numpy(zero_copy_only=False)
        - scale * features[f"airspeed_cd_{axis}"].to_numpy(zero_copy_only=False)
        for axis in ("e", "n")
    }
    keep = np.isfinite(wind["e"]) & np.isfinite(wind["n"])
    n = int(keep.sum())
    return pa.table(
        {
            "campaign": [CAMPAIGN] * n,
            "flight": [flight] * n,
            "model": [model] * n,
            "utc_ns": state["utc_ns"].to_numpy()[keep],
            "wind_e": wind["e"][keep],
            "wind_n": wind["n"][keep],
            "split": ["none"] * n,
        }
    )


@pytest.fixture(scope="module")
def predicted(quick_warehouse: str, quick_flights: list[str]) -> dict[str, pa.Table]:
    flight = quick_flights[1]
    tables = {
        "constant_drag_1m2": _constant_drag_predictions(quick_warehouse, flight, "constant_drag_1m2", 1.0),
        "constant_drag_2m2": _constant_drag_predictions(quick_warehouse, flight, "constant_drag_2m2", 2.0),
    }
    for table in tables.values():
        write_predictions(quick_warehouse, table)
    return tables


def test_two_models_are_compared_in_the_same_views(
    quick_warehouse: str, quick_flights: list[str], predicted: dict[str, pa.Table], tmp_path: Path
) -> None:
    path = tmp_path / "models.rrd"
    summary = replay(quick_warehouse, [quick_flights[1]], models=list(predicted), save=path)
    assert verify(path).returncode == 0
    store = load(path)
    paths = entity_paths(store)
    for model, table in predicted.items():
        assert {f"world/drone/wind/{model}", f"plots/wind/east/{model}", f"plots/wind/speed/{model}"} <= paths
        logged = rows(store, f"world/drone/wind/{model}")
        assert logged.num_rows == table.num_rows
        k = table.num_rows // 3
        vector = logged[f"/world/drone/wind/{model}:Arrows3D:vectors"][k].as_py()[0]
        assert vector[:2] == pytest.approx([table["wind_e"][k].as_py(), table["wind_n"][k].as_py()], abs=1e-5)
    assert not any("no --model given" in m for m in summary.missing[quick_flights[1]])
    # The larger drag area gives the smaller airspeed: the two estimates differ.
    one, two = (rows(store, f"plots/wind/east/{m}")[f"/plots/wind/east/{m}:Scalars:scalars"] for m in predicted)
    assert one.to_pylist() != two.to_pylist()


def test_a_model_without_predictions_for_the_flight_is_an_error(
    quick_warehouse: str, quick_flights: list[str], predicted: dict[str, pa.Table]
) -> None:
    with pytest.raises(
        WarehouseError, match=r"model 'constant_drag_1m2' has no predictions for flight .*windscope predict"
    ):
        load_flight(quick_warehouse, quick_flights[0], models=["constant_drag_1m2"])


def test_a_model_folder_names_its_model_by_the_id_in_config_json(tmp_path: Path) -> None:
    folder = tmp_path / "gru"
    folder.mkdir()
    with pytest.raises(WarehouseError, match=r"gru/config.json: no config.json; give a model folder"):
        model_id(folder)
    (folder / "config.json").write_text("{not json", encoding="utf-8")
    with pytest.raises(WarehouseError, match=r"config.json: cannot be read .*retrain or give another model folder"):
        model_id(folder)
    (folder / "config.json").write_text(json.dumps({"kind": "gru"}), encoding="utf-8")
    with pytest.raises(WarehouseError, match=r"config.json: no model id \(key 'id'\)"):
        model_id(folder)
    (folder / "config.json").write_text(json.dumps({"id": "gru_hybrid_rpm-1a2b", "kind": "gru"}), encoding="utf-8")
    assert model_id(folder) == "gru_hybrid_rpm-1a2b"


def test_the_demo_replays_the_held_out_flight_with_the_models_predicted_for_it(
    quick_warehouse: str, quick_flights: list[str], predicted: dict[str, pa.Table], tmp_path: Path
) -> None:
    assert models_with_predictions(quick_warehouse, CAMPAIGN, quick_flights[1]) == sorted(predicted)
    assert models_with_predictions(quick_warehouse, CAMPAIGN, quick_flights[0]) == []
    summary = replay_held_out_flight(quick_warehouse, CAMPAIGN, tmp_path)
    # The quick campaign holds out its first flight (campaign.toml's test_flights), which has no predictions here.
    assert summary.flights == (f"{CAMPAIGN}/{quick_flights[0]}",)
    assert summary.saved == str(tmp_path / f"{quick_flights[0]}.rrd") and verify(Path(summary.saved)).returncode == 0


def test_a_model_with_sigmas_gets_a_two_sigma_band(
    quick_warehouse: str, quick_flights: list[str], predicted: dict[str, pa.Table], tmp_path: Path
) -> None:
    flight = quick_flights[1]
    table = _constant_drag_predictions(quick_warehouse, flight, "constant_drag_sigma", 1.0)
    sigma = np.linspace(0.2, 0.6, table.num_rows)
    write_predictions(
        quick_warehouse, table.append_column("wind_e_std", pa.array(sigma)).append_column("wind_n_std", pa.array(sigma))
    )
    path = tmp_path / "band.rrd"
    replay(quick_warehouse, [flight], models=["constant_drag_sigma", "constant_drag_1m2"], save=path)
    assert verify(path).returncode == 0
    store = load(path)
    paths = entity_paths(store)
    assert {"plots/wind/east/constant_drag_sigma/band", "plots/wind/north/constant_drag_sigma/band"} <= paths
    assert "plots/wind/east/constant_drag_1m2/band" not in paths  # no sigmas, no band
    entity = "plots/wind/north/constant_drag_sigma/band"
    bounds = rows(store, entity)[f"/{entity}:Scalars:scalars"]
    k = table.num_rows // 2
    centre = table["wind_n"][k].as_py()
    assert bounds[k].as_py() == pytest.approx([centre - 2 * sigma[k], centre + 2 * sigma[k]], abs=1e-6)
