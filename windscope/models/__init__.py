"""Wind observers: configs, GRU/LSTM/ANN/GPR and physics baselines, training, registry, predictions, streaming.

The public API (torch is imported only when a model is built, trained or loaded)::

    from windscope.models import ModelConfig, train_model, load_model, list_models, predict_flights
    model = train_model(warehouse, ModelConfig(kind="gru", scope="hybrid"))   # writes WAREHOUSE/models/<id>/
    model = load_model(model_dir)
    wind = model.predict(state, features)          # one flight -> utc_ns, wind_e, wind_n
    wind_en = model.predict_windows(windows)       # (n, window, len(model.columns)) -> (n, 2)
    summary = predict_flights(warehouse, model_dir, campaign=None, flights=None)  # -> `predictions` table
    estimator = StreamingEstimator(model)          # one state sample at a time
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__all__ = [
    "IdentifyResult",
    "ModelConfig",
    "PredictSummary",
    "StreamingEstimator",
    "TrainedModel",
    "identify",
    "list_models",
    "load_model",
    "predict_flights",
    "train_model",
]

_WHERE = {
    "ModelConfig": "windscope.models.config",
    "TrainedModel": "windscope.models.registry",
    "load_model": "windscope.models.registry",
    "list_models": "windscope.models.registry",
    "train_model": "windscope.models.training",
    "predict_flights": "windscope.models.predict",
    "PredictSummary": "windscope.models.predict",
    "StreamingEstimator": "windscope.models.streaming",
    "identify": "windscope.models.identification",
    "IdentifyResult": "windscope.models.identification",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'windscope.models' has no attribute {name!r}")
