"""The warehouse: layout, catalog, MCAP archive, Delta tables, the ingest pipeline, export and integrity check.

Readers of a warehouse (the views, the models, the replay, other tools) use the functions below; the write
pipeline (:mod:`windscope.store.plan`, :mod:`windscope.store.commit`) is the store's own business. ``store`` never
imports :mod:`windscope.views`.
"""

from windscope.store.catalog import campaign_facts, campaigns_facts, catalog, committed_flights, open_warehouse
from windscope.store.check import CheckResult, check
from windscope.store.export import ExportSummary, export
from windscope.store.ingest import IngestSummary, ingest, resync
from windscope.store.layout import Warehouse
from windscope.store.predictions import read_predictions, write_predictions
from windscope.store.tables import committed_versions, open_committed, open_table, read_table

__all__ = [
    "CheckResult",
    "ExportSummary",
    "IngestSummary",
    "Warehouse",
    "campaign_facts",
    "campaigns_facts",
    "catalog",
    "check",
    "committed_flights",
    "committed_versions",
    "export",
    "ingest",
    "open_committed",
    "open_table",
    "open_warehouse",
    "read_predictions",
    "read_table",
    "resync",
    "write_predictions",
]
