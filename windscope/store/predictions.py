"""The ``predictions`` Delta table: wind estimates of trained observers, per model and flight (DESIGN.md).

``WH/tables/predictions/`` is partitioned by campaign and flight like every table. :func:`write_predictions`
replaces one model's rows of one flight as a whole, in one Delta commit (an overwrite whose predicate selects that
flight's partition and that model), so predicting a flight again never leaves two copies nor touches the other
models' rows. Writers hold the warehouse's writer lock.
"""

from __future__ import annotations

import pyarrow as pa
import pyarrow.compute as pc
from deltalake import write_deltalake

from windscope.errors import WarehouseError
from windscope.schemas.predictions import PREDICTION_SPLITS, predictions_schema
from windscope.store.catalog import open_warehouse
from windscope.store.layout import PARTITION_COLUMNS, Warehouse
from windscope.store.lock import writer_lock
from windscope.store.seal import seal
from windscope.store.tables import flight_predicate, open_table

__all__ = ["PREDICTIONS", "read_predictions", "write_predictions"]

PREDICTIONS = "predictions"


def _quoted(value: str) -> str:
    return "'" + value.replace("'", "''") + "'"


def write_predictions(warehouse: str | Warehouse, table: pa.Table) -> int:
    """Replace the rows of every (model, campaign, flight) present in ``table`` by ``table``'s rows.

    Args:
        warehouse: the warehouse.
        table: rows with the columns of :func:`~windscope.schemas.predictions.predictions_schema`.

    Returns:
        The table's Delta version after the last commit (one commit per model and flight).

    Raises:
        WarehouseError: no warehouse there, a column missing, or a split outside train/validation/test/none.
    """
    wh = open_warehouse(warehouse)
    schema = predictions_schema()
    missing = [f.name for f in schema if f.name not in table.column_names and not f.nullable]
    if missing:
        raise WarehouseError(f"predictions: column(s) {', '.join(missing)} missing; give {', '.join(schema.names)}")
    rows = _in_schema(table, schema)  # an optional column (the sigmas) a writer did not give: null
    bad = set(pc.unique(rows["split"]).to_pylist()) - set(PREDICTION_SPLITS)
    if bad:
        raise WarehouseError(
            f"predictions: split(s) {', '.join(map(str, sorted(bad, key=str)))} unknown; "
            f"use {', '.join(PREDICTION_SPLITS)}"
        )
    keys = pc.unique(pc.binary_join_element_wise(rows["model"], rows["campaign"], rows["flight"], "\x1f")).to_pylist()
    with writer_lock(wh):
        for key in sorted(keys):
            model, campaign, flight = key.split("\x1f")
            mask = pc.and_(
                pc.equal(rows["model"], model),
                pc.and_(pc.equal(rows["campaign"], campaign), pc.equal(rows["flight"], flight)),
            )
            part = rows.filter(mask).sort_by("utc_ns")
            if open_table(wh, PREDICTIONS) is None:
                write_deltalake(
                    wh.table_uri(PREDICTIONS),
                    part,
                    partition_by=PARTITION_COLUMNS,
                    mode="append",
                    storage_options=wh.storage_options or None,
                )
                continue
            write_deltalake(
                wh.table_uri(PREDICTIONS),
                part,
                partition_by=PARTITION_COLUMNS,
                mode="overwrite",
                predicate=f"{flight_predicate(campaign, flight)} AND model = {_quoted(model)}",
                # A table written before the sigma columns existed gains them (older rows read them as null).
                schema_mode="merge",
                storage_options=wh.storage_options or None,
            )
        seal(wh, "predict", tables=(PREDICTIONS,))
    dt = open_table(wh, PREDICTIONS)
    return -1 if dt is None else int(dt.version())


def read_predictions(
    warehouse: str | Warehouse, campaign: str | None = None, flight: str | None = None, model: str | None = None
) -> pa.Table:
    """Rows of the ``predictions`` table, optionally of one campaign, flight and model, sorted by model and time.

    Returns:
        A table with :func:`~windscope.schemas.predictions.predictions_schema`; empty when nothing was predicted.
    """
    wh = open_warehouse(warehouse)
    schema = predictions_schema()
    dt = open_table(wh, PREDICTIONS)
    if dt is None:
        return schema.empty_table()
    where = None
    for column, value in (("campaign", campaign), ("flight", flight), ("model", model)):
        if value is not None:
            term = pc.field(column) == value
            where = term if where is None else where & term
    dataset = dt.to_pyarrow_dataset()
    table = dataset.to_table(columns=[n for n in schema.names if n in dataset.schema.names], filter=where)
    # A column added to the schema after this table was written reads as null.
    return _in_schema(table, schema).sort_by(
        [("model", "ascending"), ("campaign", "ascending"), ("flight", "ascending"), ("utc_ns", "ascending")]
    )


def _in_schema(table: pa.Table, schema: pa.Schema) -> pa.Table:
    """``table``'s columns in ``schema``'s order and types, a column of the schema it lacks as nulls."""
    for f in schema:
        if f.name not in table.column_names:
            table = table.append_column(f.name, pa.nulls(table.num_rows, f.type))
    return table.select(schema.names).cast(schema)
