"""Schema of the ``predictions`` table: every observer's wind estimates, on the ``state`` grid (DESIGN.md).

One row per (model, flight, state row) with an estimate. Wind is the velocity the air moves toward, m/s, ENU, as in
every other windscope table. ``split`` says what the row was to the model: ``train``, ``validation`` or ``test``
for flights of the campaign it learned from, ``none`` for any other flight. ``wind_e_std, wind_n_std`` are the
estimate's one-sigma uncertainty (windscope.models.uncertainty), null for models without a calibration and in rows
written before the columns existed.
"""

from __future__ import annotations

import pyarrow as pa

from windscope.schemas.streams import SCHEMA_VERSION, FieldSpec

__all__ = ["PREDICTION_FIELDS", "PREDICTION_SPLITS", "predictions_schema"]

PREDICTION_SPLITS = ("train", "validation", "test", "none")

PREDICTION_FIELDS = (
    FieldSpec("campaign", pa.string(), doc="campaign name"),
    FieldSpec("flight", pa.string(), doc="flight id"),
    FieldSpec("model", pa.string(), doc="the model folder's id"),
    FieldSpec("utc_ns", pa.int64(), "ns", "UTC", "the estimate's time: a state row (T-1 of its window)"),
    FieldSpec("wind_e", pa.float64(), "m/s", "ENU", "estimated wind toward east"),
    FieldSpec("wind_n", pa.float64(), "m/s", "ENU", "estimated wind toward north"),
    FieldSpec("split", pa.string(), doc="train | validation | test | none (flights outside the learning set)"),
    # Added after the first release (DESIGN.md: extend, don't rename): tables written before lack them.
    FieldSpec(
        "wind_e_std", pa.float64(), "m/s", "ENU", "one-sigma of wind_e (null: the model has no calibration)", True
    ),
    FieldSpec(
        "wind_n_std", pa.float64(), "m/s", "ENU", "one-sigma of wind_n (null: the model has no calibration)", True
    ),
)


def predictions_schema() -> pa.Schema:
    """The ``predictions`` table's schema."""
    metadata = {
        "windscope.table": "predictions",
        "windscope.schema_version": SCHEMA_VERSION,
        "doc": "Wind estimates of trained observers per flight.",
    }
    return pa.schema([f.arrow() for f in PREDICTION_FIELDS], metadata=metadata)
