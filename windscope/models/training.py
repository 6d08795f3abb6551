"""Training one observer from a warehouse's views into a model folder (CLI: ``windscope train``).

The learning sets come from :func:`windscope.models.data.learning_sets`: training and validation examples of the
examples view, targets from the reference station (never the simulator's truth). Drag->airspeed models learn the
airspeed ``p_dot - V_w`` at T-1 and give the wind back through the triangle.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import polars as pl

from windscope.models.config import BASELINE_KINDS, NETWORK_KINDS, TRIANGLE, ModelConfig
from windscope.models.data import LearningSet, learning_sets
from windscope.models.metrics import wind_errors
from windscope.models.registry import Estimator, TrainedModel, models_dir

__all__ = ["fit", "train_model"]

Array = npt.NDArray[np.float64]


def _outputs(config: ModelConfig, learning: LearningSet) -> Array:
    """What the estimator learns: the wind, or for drag->airspeed the airspeed p_dot - V_w at T-1."""
    if config.scope != "drag_airspeed":
        return learning.wind
    at = learning.windows[:, config.window - 2, :]
    velocity = np.column_stack([at[:, config.columns.index(c)] for c in TRIANGLE])
    return velocity - learning.wind


def fit(
    config: ModelConfig,
    train: LearningSet,
    validation: LearningSet,
    on_epoch: Callable[[Any], None] | None = None,
) -> tuple[Estimator, list[dict[str, Any]], bool]:
    """Fit the config's estimator on in-memory learning sets; returns it, the history and whether interrupted."""
    outputs = _outputs(config, train)
    if config.kind in NETWORK_KINDS:
        from windscope.models.networks import fit_network

        net, records, interrupted = fit_network(
            config, train.windows, outputs, validation.windows, _outputs(config, validation), on_epoch
        )
        return net, [r.to_dict() for r in records], interrupted
    if config.kind == "gpr":
        from windscope.models.gpr import fit_gpr

        return fit_gpr(config, train.windows, outputs), [], False
    assert config.kind in BASELINE_KINDS  # ModelConfig checked the kind
    from windscope.models.baselines import fit_baseline

    return fit_baseline(config, train.windows, outputs), [], False


def _splits(train: LearningSet, validation: LearningSet, test_flights: list[str]) -> pl.DataFrame:
    parts = [
        s.examples.select("campaign", "flight", "target_utc_ns").unique().with_columns(pl.lit(name).alias("split"))
        for name, s in (("train", train), ("validation", validation))
    ]
    tests = pl.DataFrame(
        {
            "campaign": [t.split("/", 1)[0] for t in test_flights],
            "flight": [t.split("/", 1)[1] for t in test_flights],
            "target_utc_ns": pl.Series([None] * len(test_flights), dtype=pl.Int64),
            "split": ["test"] * len(test_flights),
        },
        schema={"campaign": pl.String, "flight": pl.String, "target_utc_ns": pl.Int64, "split": pl.String},
    )
    return pl.concat([*parts, tests])


def train_model(
    warehouse: str | os.PathLike[str],
    config: ModelConfig,
    *,
    out: str | os.PathLike[str] | None = None,
    on_epoch: Callable[[Any], None] | None = None,
    on_stage: Callable[[str], None] | None = None,
    sets: tuple[LearningSet, LearningSet, dict[str, Any]] | None = None,
) -> TrainedModel:
    """Train ``config`` on a warehouse's views and write the model folder.

    Args:
        warehouse: the warehouse (with views).
        config: what to train.
        out: the model folder (None: ``WAREHOUSE/models/<id>``).
        on_epoch: called with each :class:`~windscope.models.networks.EpochRecord` (networks only).
        on_stage: called with a short text when a stage starts (loading, training, saving).
        sets: the config's learning sets when the caller already has them (:func:`learning_sets` of the same
            warehouse and config), to skip reading them again.

    Returns:
        The trained model, saved (its ``directory`` set). Ctrl-C during training keeps the best epoch so far and
        records ``"interrupted": true``.

    Raises:
        WarehouseError: no views, or no usable examples.
    """
    say = on_stage or (lambda _text: None)
    started = time.perf_counter()
    say("loading examples")
    train, validation, data = sets if sets is not None else learning_sets(os.fspath(warehouse), config)
    loaded = time.perf_counter()
    say(f"training {config.id} on {train.size:,} examples")
    estimator, history, interrupted = fit(config, train, validation, on_epoch)
    trained = time.perf_counter()
    model = TrainedModel(config, estimator, data, history)
    val = wind_errors(*model.predict_windows(validation.windows).T, *validation.wind.T) if validation.size else None
    model.extra = {
        "interrupted": interrupted,
        "epochs_run": len(history),
        "validation_rmse": None if val is None else val["rmse"],
        "validation": val,
        "seconds": {"load": round(loaded - started, 3), "fit": round(trained - loaded, 3)},
        "parameters": getattr(estimator, "parameters", None),
    }
    say("calibrating the uncertainty")
    from windscope.models.uncertainty import calibrate_model

    model.calibration = calibrate_model(
        model, validation.windows, validation.wind, validation.examples, os.fspath(warehouse)
    )
    say("saving")
    folder = Path(out) if out is not None else models_dir(warehouse) / config.id
    model.save(folder, _splits(train, validation, data["test_flights"]))
    return model
