"""The warehouse's bookkeeping tables: ``catalog``, ``clocks`` and ``files``, declared like the streams.

- ``catalog``: one row per raw file of a committed flight; a flight is part of the warehouse once its rows are here.
- ``clocks``: one row per (flight, device): the clock model the flight's ``utc_ns`` were written with (pooled over
  the campaign where the drift is a device property) and, next to it, the flight's own evidence (``flight_*``
  columns: the model this flight alone gave, before pooling). Pooling a device's drift over a campaign is a
  computation over these rows alone: no committed flight is read again for it.
- ``files``: the sha256 of every data file and archive a commit wrote, for ``windscope check``.

Columns added after the first release are nullable, so rows written by an earlier windscope read back with nulls
there (see :data:`LATER_COLUMNS`).
"""

from __future__ import annotations

import pyarrow as pa

from windscope.schemas.streams import FieldSpec

__all__ = ["BOOK_SCHEMAS", "CATALOG", "CLOCKS", "FILES", "LATER_COLUMNS", "book_schema"]

CATALOG = "catalog"
CLOCKS = "clocks"
FILES = "files"


def _string(name: str, doc: str, nullable: bool = False) -> FieldSpec:
    return FieldSpec(name, pa.string(), doc=doc, nullable=nullable)


def _int(name: str, doc: str, unit: str = "", nullable: bool = False) -> FieldSpec:
    return FieldSpec(name, pa.int64(), unit, doc=doc, nullable=nullable)


def _float(name: str, doc: str, unit: str = "", nullable: bool = False) -> FieldSpec:
    return FieldSpec(name, pa.float64(), unit, doc=doc, nullable=nullable)


_CONTEXT = (_string("campaign", "campaign name"), _string("flight", "flight id"))

_FLIGHT_EVIDENCE = (
    _int("pivot_ns", "device stamp at which the offset is best known (mid-flight); pooling keeps its UTC", "ns", True),
    _float("drift_uncertainty_ppm", "one-sigma error of drift_ppm", "ppm", True),
    _string("verdict", "how far the model can be trusted (windscope.ingest.clock.VERDICTS)", True),
    _int("flight_offset_ns", "this flight's own offset, before pooling", "ns", True),
    _float("flight_drift_ppm", "this flight's own drift estimate, before pooling", "ppm", True),
    _float("flight_drift_uncertainty_ppm", "one-sigma error of flight_drift_ppm (0: not estimated)", "ppm", True),
    _float("flight_uncertainty_s", "one-sigma offset uncertainty of this flight's own model", "s", True),
    _float("flight_confidence", "confidence of this flight's own model", nullable=True),
    _string("flight_note", "note of this flight's own model", True),
    _string("flight_verdict", "verdict of this flight's own model", True),
    _string("flight_warnings", "the time base's warnings for this flight alone, JSON list", True),
)

_SPECS: dict[str, tuple[FieldSpec, ...]] = {
    CATALOG: (
        *_CONTEXT,
        _string("device", "device id (station id for anemometers)"),
        _string("sha256", "sha256 of the raw file's bytes"),
        _int("size_bytes", "raw file size", "bytes"),
        _string("format", "detected format"),
        _string("path", "path relative to the campaign folder (or the ingest root for loose files)"),
        _string("report", "the reader's IngestReport as JSON"),
        _string("rows", "rows per stream read from the file, as JSON"),
        _int("start_utc_ns", "first utc_ns of the file's rows", "ns", nullable=True),
        _int("end_utc_ns", "last utc_ns of the file's rows", "ns", nullable=True),
        _string("windscope_version", "windscope version that ingested the file"),
        _string("schema_version", "windscope.schemas.streams.SCHEMA_VERSION at ingest"),
    ),
    CLOCKS: (
        *_CONTEXT,
        _string("device", "device id"),
        _int("offset_ns", "utc_ns = device_ns + offset_ns + drift_ppm * 1e-6 * (device_ns - d0_ns)", "ns"),
        _float("drift_ppm", "clock drift, parts per million", "ppm"),
        _int("d0_ns", "device stamp the drift is measured from", "ns"),
        _float("uncertainty_s", "one-sigma offset uncertainty", "s"),
        _string("method", "how the model was found"),
        _float("confidence", "0..1, how sharply the data constrained it"),
        _string("note", "what to know about the model"),
        _string("initial", "the model the file itself gave, as JSON (null: none)", nullable=True),
        _string("warnings", "the time base's warnings, JSON list"),
        *_FLIGHT_EVIDENCE,
    ),
    FILES: (
        *_CONTEXT,
        _string("table", "stream table, clocks, or archive"),
        _string("path", "path relative to the table folder (archive: to the warehouse)"),
        _int("size_bytes", "file size at commit", "bytes"),
        _string("sha256", "sha256 of the file at commit"),
    ),
}

#: Columns that rows written by windscope 0.x before per-flight clock evidence lack (read back as nulls).
LATER_COLUMNS: dict[str, tuple[str, ...]] = {CLOCKS: tuple(f.name for f in _FLIGHT_EVIDENCE)}


def book_schema(name: str) -> pa.Schema:
    """The Arrow schema of a bookkeeping table (``catalog``, ``clocks`` or ``files``)."""
    return pa.schema([f.arrow() for f in _SPECS[name]], metadata={"windscope.table": name})


BOOK_SCHEMAS: dict[str, pa.Schema] = {name: book_schema(name) for name in _SPECS}
