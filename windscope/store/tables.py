"""Delta Lake tables of a warehouse: the stream tables and the three bookkeeping tables.

Stream tables hold exactly :func:`windscope.schemas.streams.stored_schema` once read through :func:`read_table`.
Delta has no unsigned integers, so ``uint8`` columns (instance, fix_type, num_sv, status) are stored as Delta
``short`` (int16, lossless) and cast back on reading; polars and DuckDB see them as int16 with the same values.

Writes replace one (campaign, flight) partition at a time (``mode="overwrite"`` with a partition predicate), so
writing a flight again, after a crash or with new files, leaves exactly one copy of its rows.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from urllib.parse import unquote

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.fs as pafs
from deltalake import DeltaTable, write_deltalake
from deltalake.exceptions import TableNotFoundError

from windscope.errors import WarehouseError
from windscope.schemas.streams import stored_schema
from windscope.store.layout import CATALOG, CLOCKS, FILES, PARTITION_COLUMNS, Warehouse

__all__ = [
    "BOOK_SCHEMAS",
    "delete_flights",
    "file_sha256",
    "flight_predicate",
    "logged_paths",
    "open_table",
    "partition_files",
    "partition_of",
    "read_table",
    "table_schema",
    "unlogged_files",
    "write_partition",
]

_READ_CHUNK = 1 << 20
_LOG = "_delta_log"


def _string(name: str, doc: str, nullable: bool = False) -> pa.Field:
    return pa.field(name, pa.string(), nullable=nullable, metadata={"doc": doc})


def _int(name: str, doc: str, nullable: bool = False) -> pa.Field:
    return pa.field(name, pa.int64(), nullable=nullable, metadata={"doc": doc})


def _float(name: str, doc: str) -> pa.Field:
    return pa.field(name, pa.float64(), nullable=False, metadata={"doc": doc})


_CONTEXT = [_string("campaign", "campaign name"), _string("flight", "flight id")]

BOOK_SCHEMAS: dict[str, pa.Schema] = {
    CATALOG: pa.schema(
        [
            *_CONTEXT,
            _string("device", "device id (station id for anemometers)"),
            _string("sha256", "sha256 of the raw file's bytes"),
            _int("size_bytes", "raw file size"),
            _string("format", "detected format"),
            _string("path", "path relative to the campaign folder (or the ingest root for loose files)"),
            _string("report", "the reader's IngestReport as JSON"),
            _string("rows", "rows per stream read from the file, as JSON"),
            _int("start_utc_ns", "first utc_ns of the file's rows", nullable=True),
            _int("end_utc_ns", "last utc_ns of the file's rows", nullable=True),
            _string("windscope_version", "windscope version that ingested the file"),
            _string("schema_version", "windscope.schemas.streams.SCHEMA_VERSION at ingest"),
        ]
    ),
    CLOCKS: pa.schema(
        [
            *_CONTEXT,
            _string("device", "device id"),
            _int("offset_ns", "utc_ns = device_ns + offset_ns + drift_ppm * 1e-6 * (device_ns - d0_ns)"),
            _float("drift_ppm", "clock drift, parts per million"),
            _int("d0_ns", "device stamp the drift is measured from"),
            _float("uncertainty_s", "one-sigma offset uncertainty"),
            _string("method", "how the model was found"),
            _float("confidence", "0..1, how sharply the data constrained it"),
            _string("note", "what to know about the model"),
            _string("initial", "the model the file itself gave, as JSON (null: none)", nullable=True),
            _string("warnings", "the time base's warnings, JSON list"),
        ]
    ),
    FILES: pa.schema(
        [
            *_CONTEXT,
            _string("table", "stream table, clocks, or archive"),
            _string("path", "path relative to the table folder (archive: to the warehouse)"),
            _int("size_bytes", "file size at commit"),
            _string("sha256", "sha256 of the file at commit"),
        ]
    ),
}


def table_schema(name: str) -> pa.Schema:
    """The schema :func:`read_table` returns for a stream or bookkeeping table."""
    return BOOK_SCHEMAS[name] if name in BOOK_SCHEMAS else stored_schema(name)


def _physical(table: pa.Table) -> pa.Table:
    fields = [
        f.with_type(pa.int16()) if pa.types.is_unsigned_integer(f.type) and f.type.bit_width == 8 else f
        for f in table.schema
    ]
    return table.cast(pa.schema(fields, metadata=table.schema.metadata))


def flight_predicate(campaign: str, flight: str) -> str:
    """A Delta SQL predicate selecting one flight's partition."""
    return f"campaign = {_quote(campaign)} AND flight = {_quote(flight)}"


def _quote(value: str) -> str:
    return "'" + value.replace("'", "''") + "'"


def open_table(warehouse: Warehouse, name: str) -> DeltaTable | None:
    """The Delta table, or None when it was never written."""
    try:
        return DeltaTable(warehouse.table_uri(name), storage_options=warehouse.storage_options or None)
    except TableNotFoundError:
        return None
    except OSError as err:
        raise WarehouseError(f"{warehouse.table_uri(name)}: Delta table cannot be opened ({err})") from None


def write_partition(warehouse: Warehouse, name: str, table: pa.Table, campaign: str, flight: str) -> None:
    """Replace one flight's partition of a table by ``table`` (one Delta commit)."""
    write_deltalake(
        warehouse.table_uri(name),
        _physical(table.cast(table_schema(name))),
        partition_by=PARTITION_COLUMNS,
        mode="overwrite",
        predicate=flight_predicate(campaign, flight),
        storage_options=warehouse.storage_options or None,
    )


def delete_flights(warehouse: Warehouse, name: str, flights: Iterable[tuple[str, str]]) -> int:
    """Delete the partitions of ``flights`` from a table (one commit); returns how many had rows."""
    dt = open_table(warehouse, name)
    wanted = sorted(set(flights))
    if dt is None or not wanted:
        return 0
    present = {(f["campaign"], f["flight"]) for f in dt.partitions()}
    doomed = [pair for pair in wanted if pair in present]
    if doomed:
        dt.delete(" OR ".join(f"({flight_predicate(c, f)})" for c, f in doomed))
    return len(doomed)


def partition_files(dt: DeltaTable, campaign: str | None = None, flight: str | None = None) -> pa.Table:
    """The live data files of a table (``path``, ``size_bytes``, ``num_records``, campaign, flight)."""
    actions = pa.table(dt.get_add_actions(flatten=True))
    actions = actions.select(["path", "size_bytes", "num_records", "partition.campaign", "partition.flight"])
    actions = actions.rename_columns(["path", "size_bytes", "num_records", "campaign", "flight"])
    if campaign is not None:
        actions = actions.filter(pc.and_(pc.equal(actions["campaign"], campaign), pc.equal(actions["flight"], flight)))
    return actions


def read_table(
    warehouse: Warehouse, name: str, *, flights: Iterable[tuple[str, str]] | None = None, version: int | None = None
) -> pa.Table:
    """A table's rows with its windscope schema, optionally only some (campaign, flight) partitions.

    Args:
        warehouse: the warehouse.
        name: a stream (``imu``...) or ``catalog``, ``clocks``, ``files``.
        flights: keep only these flights (None: all).
        version: a Delta table version (None: the latest).

    Returns:
        The rows, cast to :func:`table_schema`; an empty table when the table does not exist.
    """
    schema = table_schema(name)
    if version is None:
        dt = open_table(warehouse, name)
    else:
        try:
            dt = DeltaTable(
                warehouse.table_uri(name), version=version, storage_options=warehouse.storage_options or None
            )
        except (TableNotFoundError, OSError, ValueError) as err:
            raise WarehouseError(
                f"{warehouse.table_uri(name)}: version {version} cannot be loaded ({err}); `windscope catalog` lists "
                "the table versions"
            ) from None
    if dt is None:
        return schema.empty_table()
    wanted = None if flights is None else sorted(set(flights))
    if wanted is not None and not wanted:
        return schema.empty_table()
    dataset = dt.to_pyarrow_dataset()
    expression = None
    if wanted is not None:
        for campaign, flight in wanted:
            term = (pc.field("campaign") == campaign) & (pc.field("flight") == flight)
            expression = term if expression is None else expression | term
    table = dataset.to_table(filter=expression)
    return table.select(schema.names).cast(schema)


def file_sha256(warehouse: Warehouse, path: str) -> tuple[str, int]:
    """sha256 and size of a file on the warehouse's file system."""
    digest = hashlib.sha256()
    size = 0
    with warehouse.fs.open_input_stream(path) as handle:
        while chunk := handle.read(_READ_CHUNK):
            digest.update(chunk)
            size += len(chunk)
    return digest.hexdigest(), size


def logged_paths(warehouse: Warehouse, name: str) -> set[str]:
    """Every data file any commit of the table ever added (commit files stay: the log is never cleaned)."""
    log = f"{warehouse.table_path(name)}/{_LOG}"
    paths = set()
    for info in warehouse.fs.get_file_info(pafs.FileSelector(log, allow_not_found=True)):
        if info.type != pafs.FileType.File or not info.path.endswith(".json"):
            continue
        with warehouse.fs.open_input_stream(info.path) as handle:
            for line in handle.read().decode("utf-8").splitlines():
                action = json.loads(line) if line.strip() else {}
                if "add" in action:
                    paths.add(unquote(action["add"]["path"]))
    return paths


def unlogged_files(warehouse: Warehouse, name: str) -> list[str]:
    """Files in a table's folder (outside its Delta log) that no commit ever added, relative to the folder.

    A Delta write puts its data files in place first and commits them last, so a write killed in between leaves
    such files (under their final name, or a ``#N`` staging name); no reader ever sees them.
    """
    root = warehouse.table_path(name)
    try:
        infos = warehouse.fs.get_file_info(pafs.FileSelector(root, recursive=True, allow_not_found=True))
    except OSError:
        return []
    present = {
        info.path[len(root) + 1 :]
        for info in infos
        if info.type == pafs.FileType.File and not info.path[len(root) + 1 :].startswith(_LOG + "/")
    }
    return sorted(present - logged_paths(warehouse, name))


def partition_of(relative: str) -> tuple[str, str] | None:
    """The (campaign, flight) of a path inside a table's ``campaign=.../flight=.../`` folders, if it is in one."""
    parts = relative.split("/")
    if len(parts) != len(PARTITION_COLUMNS) + 1:
        return None
    values = []
    for column, part in zip(PARTITION_COLUMNS, parts, strict=False):
        key, sep, value = part.partition("=")
        if key != column or not sep:
            return None
        values.append(unquote(value))
    return values[0], values[1]
