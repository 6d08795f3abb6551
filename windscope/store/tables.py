"""Delta Lake tables of a warehouse: the stream tables and the three bookkeeping tables.

Stream tables hold exactly :func:`windscope.schemas.streams.stored_schema` once read through :func:`read_table`.
Delta has no unsigned integers, so ``uint8`` columns (instance, fix_type, num_sv, status) are stored as Delta
``short`` (int16, lossless) and cast back on reading; polars and DuckDB see them as int16 with the same values.

Writes replace one (campaign, flight) partition at a time (``mode="overwrite"`` with a partition predicate), so
writing a flight again, after a crash or with new files, leaves exactly one copy of its rows.

Reads take the table's live data files from its log and read each with :mod:`pyarrow.parquet`, adding the
partition values the log holds, in the log's order (what deltalake's pyarrow dataset does): ``pyarrow.dataset``
imports pandas when it is installed, tens of MB of an ingest's peak RSS (benchmarks/RESULTS.md). That is only right for
tables without deletion vectors or column mapping, which windscope never writes; a table that has them is refused.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from urllib.parse import unquote

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.fs as pafs
import pyarrow.parquet as pq
from deltalake import CommitProperties, DeltaTable, write_deltalake
from deltalake.exceptions import TableNotFoundError

from windscope.errors import WarehouseError
from windscope.schemas import arrowcols
from windscope.schemas.book import BOOK_SCHEMAS, CATALOG, LATER_COLUMNS
from windscope.schemas.streams import stored_schema
from windscope.store.layout import PARTITION_COLUMNS, Warehouse

__all__ = [
    "BOOK_SCHEMAS",
    "VOUCHED_VERSIONS_KEY",
    "committed_versions",
    "conform",
    "delete_flights",
    "file_sha256",
    "flight_predicate",
    "logged_paths",
    "open_committed",
    "open_table",
    "partition_files",
    "partition_of",
    "read_files",
    "read_table",
    "table_schema",
    "unlogged_files",
    "write_partition",
]

_READ_CHUNK = 1 << 20
_LOG = "_delta_log"
#: Commit metadata key of a catalog commit: the version of each stream and bookkeeping table it vouches for.
VOUCHED_VERSIONS_KEY = "windscope.table_versions"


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


def open_table(warehouse: Warehouse, name: str, *, version: int | None = None) -> DeltaTable | None:
    """The Delta table at its latest version (or ``version``), or None when it was never written.

    Writers use this; readers use :func:`open_committed`, which leaves out what a write in progress added.
    """
    try:
        return DeltaTable(warehouse.table_uri(name), version=version, storage_options=warehouse.storage_options or None)
    except TableNotFoundError:
        return None
    except OSError as err:
        raise WarehouseError(f"{warehouse.table_uri(name)}: Delta table cannot be opened ({err})") from None


def committed_versions(warehouse: Warehouse) -> dict[str, int] | None:
    """The version of each stream and bookkeeping table that the latest catalog commit vouches for.

    None when the latest catalog commit names none (a warehouse written before windscope recorded them, or a
    catalog commit made by another tool): readers then read every table at its latest version.

    Raises:
        WarehouseError: the catalog commit's record of them is damaged.
    """
    catalog = open_table(warehouse, CATALOG)
    if catalog is None:
        return None
    last = next(iter(catalog.history(1)), {})
    recorded = last.get(VOUCHED_VERSIONS_KEY)
    if recorded is None:
        return None
    try:
        versions = json.loads(recorded)
        if not isinstance(versions, dict) or not all(isinstance(v, int) for v in versions.values()):
            raise ValueError("not a table -> version object")
    except (TypeError, ValueError) as err:
        raise WarehouseError(
            f"{warehouse.table_uri(CATALOG)}: version {last.get('version')}: commit metadata {VOUCHED_VERSIONS_KEY} "
            f"is damaged ({err}); `windscope check` the warehouse"
        ) from None
    return {str(k): int(v) for k, v in versions.items()}


def open_committed(warehouse: Warehouse, name: str, versions: dict[str, int] | None = None) -> DeltaTable | None:
    """A table as the latest catalog commit vouches for it (the view every reader of committed flights wants).

    A write in progress, or one killed before its catalog commit (a rewrite of a committed flight included),
    adds table versions after the one the catalog names; readers do not see them. Tables the catalog does not
    vouch for (views, predictions, or any table of a warehouse written before the catalog named versions) are
    opened at their latest version.

    Args:
        warehouse: the warehouse.
        name: a table name.
        versions: :func:`committed_versions`, when the caller already has them (None: read them).
    """
    if name == CATALOG:  # the commit point itself: always its latest version
        return open_table(warehouse, name)
    vouched = committed_versions(warehouse) if versions is None else versions
    if vouched and name in vouched:
        return open_table(warehouse, name, version=vouched[name])
    return open_table(warehouse, name)


def write_partition(
    warehouse: Warehouse,
    name: str,
    table: pa.Table,
    campaign: str,
    flight: str,
    *,
    vouches_for: dict[str, int] | None = None,
) -> None:
    """Replace one flight's partition of a table by ``table`` (one Delta commit).

    ``vouches_for`` (catalog commits) records the table versions the commit makes visible to readers
    (:func:`committed_versions`). Tables that gained columns since the first release accept them on an older
    warehouse (schema merge: older rows read back as nulls there).
    """
    properties = None
    if vouches_for is not None:
        properties = CommitProperties(custom_metadata={VOUCHED_VERSIONS_KEY: json.dumps(vouches_for, sort_keys=True)})
    write_deltalake(
        warehouse.table_uri(name),
        _physical(table.cast(table_schema(name))),
        partition_by=PARTITION_COLUMNS,
        mode="overwrite",
        predicate=flight_predicate(campaign, flight),
        storage_options=warehouse.storage_options or None,
        schema_mode="merge" if name in LATER_COLUMNS else None,
        commit_properties=properties,
    )


def delete_flights(warehouse: Warehouse, name: str, flights: Iterable[tuple[str, str]]) -> int:
    """Delete the partitions of ``flights`` from a table (one commit); returns how many had rows."""
    wanted = sorted(set(flights))
    if not wanted:
        return 0
    dt = open_table(warehouse, name)
    if dt is None:
        return 0
    present = {(f["campaign"], f["flight"]) for f in dt.partitions()}
    doomed = [pair for pair in wanted if pair in present]
    if doomed:
        dt.delete(" OR ".join(f"({flight_predicate(c, f)})" for c, f in doomed))
    return len(doomed)


def partition_files(dt: DeltaTable, campaign: str | None = None, flight: str | None = None) -> pa.Table:
    """The live data files of a table (``path``, ``size_bytes``, ``num_records``, campaign, flight).

    ``path`` is the file's path relative to the table folder as it is on disk: the Delta log percent-encodes it
    (a campaign ``a b`` lives in ``campaign=a%20b/`` and is logged as ``campaign=a%2520b/``), so it is decoded once.
    """
    actions = pa.RecordBatchReader.from_stream(dt.get_add_actions(flatten=True)).read_all()
    actions = actions.select(["path", "size_bytes", "num_records", "partition.campaign", "partition.flight"])
    actions = actions.rename_columns(["path", "size_bytes", "num_records", "campaign", "flight"])
    on_disk = arrowcols.strings(unquote(path) for path in actions["path"].to_pylist())
    actions = actions.set_column(0, "path", on_disk)
    if campaign is not None:
        in_flight = pc.and_(
            pc.equal(actions["campaign"], arrowcols.scalar(campaign, pa.string())),
            pc.equal(actions["flight"], arrowcols.scalar(flight, pa.string())),
        )
        actions = actions.filter(in_flight)
    return actions


def read_table(
    warehouse: Warehouse, name: str, *, flights: Iterable[tuple[str, str]] | None = None, version: int | None = None
) -> pa.Table:
    """A table's rows with its windscope schema, optionally only some (campaign, flight) partitions.

    Without ``version`` the table is read as the latest catalog commit vouches for it (:func:`open_committed`).

    Args:
        warehouse: the warehouse.
        name: a stream (``imu``...) or ``catalog``, ``clocks``, ``files``.
        flights: keep only these flights (None: all).
        version: a Delta table version (None: the one the latest catalog commit names).

    Returns:
        The rows, cast to :func:`table_schema`; an empty table when the table does not exist.
    """
    schema = table_schema(name)
    if version is None:
        dt = open_committed(warehouse, name)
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
        return arrowcols.empty_table(schema)
    wanted = None if flights is None else sorted(set(flights))
    if wanted is not None and not wanted:
        return arrowcols.empty_table(schema)
    return read_files(warehouse, dt, name, flights=wanted)


def _refuse_unread_features(uri: str, dt: DeltaTable) -> None:
    """Refuse a table whose rows its data files alone do not give (see the module's docstring)."""
    protocol, metadata = dt.protocol(), dt.metadata()
    features = sorted(set(protocol.reader_features or ()) & {"columnMapping", "deletionVectors"})
    if metadata.configuration.get("delta.columnMapping.mode", "none") != "none" and "columnMapping" not in features:
        features.append("columnMapping")
    if features:
        raise WarehouseError(
            f"{uri}: the Delta table uses {' and '.join(features)}, which windscope never writes and does not read; "
            "another tool changed it: read it with that tool, or ingest the raw files into a new warehouse"
        )
    if list(metadata.partition_columns) != list(PARTITION_COLUMNS):
        raise WarehouseError(
            f"{uri}: the Delta table is partitioned by {metadata.partition_columns}, not by "
            f"{list(PARTITION_COLUMNS)} as windscope writes it; another tool rewrote it: read it with that tool, or "
            "ingest the raw files into a new warehouse"
        )


def read_files(
    warehouse: Warehouse,
    dt: DeltaTable,
    name: str,
    *,
    flights: Iterable[tuple[str, str]] | None = None,
    columns: list[str] | None = None,
) -> pa.Table:
    """The rows of a table as ``dt`` (one version of it) holds them, read file by file in the log's order.

    Args:
        warehouse: the warehouse.
        dt: the table, at the version to read.
        name: the table's name (:func:`table_schema`).
        flights: keep only these flights (None: all).
        columns: only these columns, in this order (None: every column of the schema, :func:`conform`).

    Raises:
        WarehouseError: the table has deletion vectors or column mapping, or other partition columns.
    """
    _refuse_unread_features(warehouse.table_uri(name), dt)
    schema = table_schema(name)
    wanted = None if flights is None else set(flights)
    files = partition_files(dt).to_pylist()
    parts = []
    for entry in files:
        if wanted is not None and (entry["campaign"], entry["flight"]) not in wanted:
            continue
        with warehouse.fs.open_input_file(f"{warehouse.table_path(name)}/{entry['path']}") as handle:
            stored = pq.ParquetFile(handle)
            data_columns = None if columns is None else [c for c in columns if c in stored.schema_arrow.names]
            rows = stored.read(columns=data_columns)
        for column in PARTITION_COLUMNS:
            if columns is None or column in columns:
                rows = rows.append_column(column, arrowcols.repeated_strings(entry[column], rows.num_rows))
        parts.append(_conform_columns(rows, name, columns))
    if not parts:
        empty = arrowcols.empty_table(schema)
        return empty if columns is None else empty.select(columns)
    return pa.concat_tables(parts)


def _conform_columns(table: pa.Table, name: str, columns: list[str] | None) -> pa.Table:
    if columns is None:
        return conform(table, name)
    schema = table_schema(name)
    picked = pa.schema([schema.field(c) for c in columns], metadata=schema.metadata)
    return table.select(columns).cast(picked)


def conform(table: pa.Table, name: str) -> pa.Table:
    """Rows read from a table's files, with exactly its windscope schema (:func:`table_schema`).

    Columns added after a warehouse was written (:data:`windscope.schemas.book.LATER_COLUMNS`) are null there.
    """
    schema = table_schema(name)
    for column in LATER_COLUMNS.get(name, ()):
        if column not in table.schema.names:
            table = table.append_column(column, pa.nulls(table.num_rows, schema.field(column).type))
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
    """Every data file any commit of the table added, as far as its log and checkpoints still tell.

    Delta writes a checkpoint every 100 commits and may then remove log entries older than its retention; the
    checkpoints keep the live files (``add``) and the recently removed ones (``remove``), so they are read too.
    """
    log = f"{warehouse.table_path(name)}/{_LOG}"
    paths: set[str] = set()
    for info in warehouse.fs.get_file_info(pafs.FileSelector(log, allow_not_found=True)):
        if info.type != pafs.FileType.File:
            continue
        if ".checkpoint." in info.base_name and info.base_name.endswith(".parquet"):
            with warehouse.fs.open_input_file(info.path) as handle:
                checkpoint = pq.ParquetFile(handle)
                columns = [c for c in ("add", "remove") if c in checkpoint.schema_arrow.names]
                actions = checkpoint.read(columns=columns)
            for column in columns:
                paths.update(unquote(a["path"]) for a in actions[column].to_pylist() if a and a.get("path"))
            continue
        if not info.path.endswith(".json"):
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
