"""Running a trained observer on ingested flights into the ``predictions`` table (CLI: ``windscope predict``).

Any flight with views can be predicted, also of a campaign the model never saw and that has no anemometer: the
observer needs only the drone's state. Each row's ``split`` says what it was to the model: on flights it learned
from, ``train`` or ``validation`` for rows that were the T-1 target of such examples (training wins when a row was
both, through different rotations) and ``train`` for the other rows of those flights (the pool the training set was
drawn from); ``test`` on its test flights; ``none`` on every other flight.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import polars as pl

from windscope.errors import WarehouseError
from windscope.models.data import flights_with_views, read_flight
from windscope.models.registry import TrainedModel, load_model

__all__ = ["PredictSummary", "predict_flights", "prediction_frame"]


@dataclass(frozen=True)
class PredictSummary:
    """What :func:`predict_flights` wrote (``windscope predict --json``).

    Attributes:
        model: the model id.
        flights: ``campaign/flight`` of every flight predicted.
        rows: rows written (estimates, nulls left out).
        splits: rows per split.
        uncertainty: where the rows' one-sigma comes from (the calibration), or why they have none.
        table_version: the ``predictions`` table's Delta version after the write.
    """

    model: str
    flights: list[str]
    rows: int
    splits: dict[str, int]
    table_version: int
    uncertainty: str = ""

    def to_dict(self) -> dict[str, Any]:
        """JSON-able."""
        return asdict(self)


def _select(
    available: Sequence[tuple[str, str]], campaign: str | None, flights: Sequence[str] | None, where: str
) -> list[tuple[str, str]]:
    chosen = [(c, f) for c, f in available if campaign is None or c == campaign]
    if campaign is not None and not chosen:
        names = sorted({c for c, _ in available})
        raise WarehouseError(f"{where}: no views of campaign {campaign!r}; campaigns with views: {', '.join(names)}")
    if flights:
        wanted = set(flights)
        picked = [(c, f) for c, f in chosen if f in wanted or f"{c}/{f}" in wanted]
        unknown = sorted(wanted - {f for _, f in picked} - {f"{c}/{f}" for c, f in picked})
        if unknown:
            raise WarehouseError(
                f"{where}: flight(s) {', '.join(unknown)} have no views; `windscope catalog --warehouse {where}` "
                "lists the flights"
            )
        chosen = picked
    return chosen


def prediction_frame(model: TrainedModel, campaign: str, flight: str, estimate: pl.DataFrame) -> pl.DataFrame:
    """One flight's estimates as ``predictions`` rows (nulls dropped, ``split`` assigned, the one-sigma
    ``wind_e_std, wind_n_std`` null where the model has no calibration)."""
    learned = {tuple(t.split("/", 1)) for t in model.data.get("learning_flights", [])}
    tested = {tuple(t.split("/", 1)) for t in model.data.get("test_flights", [])}
    rows = estimate.drop_nulls(["wind_e", "wind_n"]).with_columns(
        pl.lit(campaign).alias("campaign"), pl.lit(flight).alias("flight"), pl.lit(model.id).alias("model")
    )
    if (campaign, flight) in tested:
        split = pl.lit("test")
    elif (campaign, flight) in learned:
        marks = (
            model.splits()
            .filter((pl.col("campaign") == campaign) & (pl.col("flight") == flight) & (pl.col("split") != "test"))
            .group_by("target_utc_ns")
            .agg((pl.col("split") == "train").any().alias("is_train"))
        )
        rows = rows.join(marks, left_on="utc_ns", right_on="target_utc_ns", how="left")
        split = (
            pl.when(pl.col("is_train").is_null() | pl.col("is_train"))
            .then(pl.lit("train"))
            .otherwise(pl.lit("validation"))
        )
    else:
        split = pl.lit("none")
    sigmas = [
        (pl.col(c) if c in rows.columns else pl.lit(None)).cast(pl.Float64).alias(c)
        for c in ("wind_e_std", "wind_n_std")
    ]
    return rows.with_columns(split.alias("split"), *sigmas).select(
        "campaign", "flight", "model", "utc_ns", "wind_e", "wind_n", "split", "wind_e_std", "wind_n_std"
    )


def predict_flights(
    warehouse: str | os.PathLike[str],
    model_dir: str | os.PathLike[str] | TrainedModel,
    campaign: str | None = None,
    flights: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = None,
    known: Mapping[tuple[str, str], pl.DataFrame] | None = None,
) -> PredictSummary:
    """Estimate the wind of flights with a trained model and write them to the ``predictions`` table.

    One model's rows of one flight are replaced as a whole (see :mod:`windscope.store.predictions`).

    Args:
        warehouse: the warehouse (with views).
        model_dir: a model folder, or a loaded model.
        campaign: only this campaign's flights (None: every campaign).
        flights: only these flights (``flight`` or ``campaign/flight``; None: all).
        progress: called with a line per flight.
        known: estimates this model already made (``utc_ns, wind_e, wind_n`` and their sigmas per state row, as
            :meth:`TrainedModel.predict` returns them), by ``(campaign, flight)``: written as they are instead of
            predicting those flights again (``evaluate`` passes its test flights).

    Raises:
        WarehouseError: no views, or an unknown campaign or flight.
        ModelNotFoundError: no model at ``model_dir``.
    """
    from windscope.store.predictions import write_predictions

    model = model_dir if isinstance(model_dir, TrainedModel) else load_model(model_dir)
    say = progress or (lambda _text: None)
    where = os.fspath(warehouse)
    chosen = _select(flights_with_views(where), campaign, flights, where)
    frames = []
    made = known or {}
    for c, f in chosen:
        estimate = made.get((c, f))
        if estimate is None:
            say(f"predicting {c}/{f}")
            state, features = read_flight(where, c, f)
            estimate = model.predict(state, features)
        frames.append(prediction_frame(model, c, f, estimate))
    table = pl.concat(frames) if frames else None
    version = -1
    splits: dict[str, int] = {}
    if table is not None and table.height:
        say("writing predictions")
        version = write_predictions(where, table.to_arrow())
        splits = {str(k): int(v) for k, v in table.group_by("split").len().rows()}
    return PredictSummary(
        model=model.id,
        flights=[f"{c}/{f}" for c, f in chosen],
        rows=0 if table is None else table.height,
        splits=dict(sorted(splits.items())),
        table_version=version,
        uncertainty=_uncertainty_note(model),
    )


def _uncertainty_note(model: TrainedModel) -> str:
    c = model.calibration
    if c is None:
        return (
            "none: the model has no calibration (trained before calibrations); wind_e_std/wind_n_std are null until "
            "`windscope evaluate` fits one"
        )
    return (
        f"calibration.json (fitted at {c.fitted_at}, conditioner {c.conditioner}, discrepancy {c.discrepancy.method})"
    )
