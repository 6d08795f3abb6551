"""The streaming estimator and the TorchScript export agree with the batch model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from windscope.models.config import ModelConfig
from windscope.models.data import read_flight
from windscope.models.streaming import StreamingError, StreamingEstimator, export_torchscript
from windscope.models.training import train_model
from windscope.store.catalog import campaign_facts

FLIGHT = "2022-01-28_f1"


@pytest.fixture(scope="module")
def gru(models_warehouse: Path, tmp_path_factory: pytest.TempPathFactory) -> object:
    out = tmp_path_factory.mktemp("gru") / "gru"
    return train_model(models_warehouse, ModelConfig(kind="gru", epochs=1, hidden=(16, 8)), out=out)


def _stream(estimator: StreamingEstimator, rows: list[dict[str, float]]) -> np.ndarray:
    out = np.full((len(rows), 2), np.nan)
    for i, row in enumerate(rows):
        result = estimator.update(row)
        if result is not None:
            out[i] = result.wind_e, result.wind_n
    return out


def test_streaming_matches_the_batch_model_one_sample_later(gru: object, models_warehouse: Path) -> None:
    state, features = read_flight(models_warehouse, "quick-sim", FLIGHT)
    batch = gru.predict(state, features).select("wind_e", "wind_n").to_numpy()  # type: ignore[attr-defined]
    rows = state.join(features.drop("campaign", "flight"), on="utc_ns").sort("utc_ns").to_dicts()
    streamed = _stream(StreamingEstimator(gru), rows)  # type: ignore[arg-type]
    # The estimate returned with sample r+1 is the batch estimate of row r (T-1).
    both = np.isfinite(streamed[1:]).all(axis=1) & np.isfinite(batch[:-1]).all(axis=1)
    assert both.sum() > len(rows) / 2
    np.testing.assert_allclose(streamed[1:][both], batch[:-1][both], atol=1e-5)


def test_raw_state_samples_give_the_same_estimates(gru: object, models_warehouse: Path) -> None:
    state, features = read_flight(models_warehouse, "quick-sim", FLIGHT)
    facts = campaign_facts(str(models_warehouse), "quick-sim")
    rows = state.join(features.drop("campaign", "flight"), on="utc_ns").sort("utc_ns").to_dicts()
    drag = ("drag_e", "drag_n", "drag_u")
    raw_rows = [{k: v for k, v in row.items() if k not in drag} for row in rows]
    vehicle = StreamingEstimator(
        gru,  # type: ignore[arg-type]
        mass_kg=facts.vehicle.mass_kg,
        thrust_constant=facts.vehicle.thrust_constant,
    )
    from_raw = _stream(vehicle, raw_rows)
    from_views = _stream(StreamingEstimator(gru), rows)  # type: ignore[arg-type]
    both = np.isfinite(from_raw).all(axis=1) & np.isfinite(from_views).all(axis=1)
    assert both.sum() > len(rows) / 2
    np.testing.assert_allclose(from_raw[both], from_views[both], atol=1e-4)
    with pytest.raises(StreamingError, match="sample lacks 'drag_e'"):
        StreamingEstimator(gru).update(raw_rows[0])  # type: ignore[arg-type]


def test_torchscript_export_matches_predict_windows(gru: object, models_warehouse: Path, tmp_path: Path) -> None:
    from windscope.views import load_windows

    path = export_torchscript(gru, tmp_path / "gru.pt")  # type: ignore[arg-type]
    module = torch.jit.load(str(path))
    windows, _ = load_windows(str(models_warehouse), list(gru.columns), split="validation")  # type: ignore[attr-defined]
    with torch.inference_mode():
        scripted = module(torch.from_numpy(windows.astype(np.float32))).double().numpy()
    np.testing.assert_allclose(scripted, gru.predict_windows(windows), atol=1e-5)  # type: ignore[attr-defined]


def test_only_networks_export(models_warehouse: Path, tmp_path: Path) -> None:
    poly = train_model(models_warehouse, ModelConfig(kind="polynomial", scope="drag_airspeed"), out=tmp_path / "p")
    with pytest.raises(StreamingError, match="only gru, lstm and ann export"):
        export_torchscript(poly, tmp_path / "poly.pt")
    # ... but every model streams.
    state, features = read_flight(models_warehouse, "quick-sim", FLIGHT)
    rows = state.join(features.drop("campaign", "flight"), on="utc_ns").sort("utc_ns").to_dicts()
    assert np.isfinite(_stream(StreamingEstimator(poly), rows)).any()
