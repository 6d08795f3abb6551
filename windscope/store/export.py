"""A self-describing dataset folder for another team, reproducible byte for byte.

Layout of ``OUT``::

    data/<stream>.parquet        one file per stream, rows sorted by campaign, flight, source, utc_ns, device_ns
    data/<stream>.csv            when "csv" is among the formats
    archive/<campaign>/<flight>.mcap   copies of the flight archives, when "mcap" is among the formats
    schema.json                  fields, types, units, frames and meaning of every exported column
    datacard.md                  campaign, vehicle, stations, time base (clock models and methods), licence
    manifest.json                every file's sha256 and rows, the warehouse table versions used, windscope version
    data/<view>.parquet          the feature views (state, features, examples) when they exist and no streams are chosen
    splits.json                  examples and flights per split, when the examples view is exported

No wall-clock time is written anywhere and Parquet writer settings are fixed, so exporting the same warehouse
version twice gives identical bytes.

``OUT`` is never deleted blindly: an export refuses a folder that is not empty unless it holds an earlier export
(its ``manifest.json`` lists every file there) and ``overwrite`` is given, and it refuses the file-system root, the
home folder, and any folder equal to or inside a warehouse or a campaign folder. The dataset is written into a
hidden sibling folder and swapped into place with one rename, so a killed export leaves the earlier one intact.
"""

from __future__ import annotations

import ctypes
import errno
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
from deltalake import DeltaTable

from windscope import __version__
from windscope.atomic import atomic_write_text
from windscope.errors import WarehouseError
from windscope.schemas.campaign import CampaignFacts
from windscope.schemas.streams import SCHEMA_VERSION, STREAMS
from windscope.schemas.views import SPLITS, VIEWS, examples_schema, features_schema, state_schema
from windscope.store.catalog import campaign_facts, open_warehouse
from windscope.store.layout import CATALOG, CLOCKS, Warehouse
from windscope.store.tables import conform, open_committed, open_table, table_schema

__all__ = ["FORMATS", "ExportSummary", "export"]

FORMATS = ("parquet", "csv", "mcap")
_SORT = ["campaign", "flight", "source", "utc_ns", "device_ns"]


@dataclass(frozen=True)
class ExportSummary:
    """What :func:`export` wrote: the folder, its files, rows per stream and the table versions used."""

    out: str
    files: tuple[str, ...]
    rows: dict[str, int]
    table_versions: dict[str, int]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (``windscope export --json``)."""
        return asdict(self)


def _table_at(wh: Warehouse, name: str, as_of_ms: int | None) -> DeltaTable | None:
    """A table as it was when the chosen catalog version was committed (None: as the latest one vouches for it)."""
    if as_of_ms is None:
        return open_committed(wh, name)
    dt = open_table(wh, name)
    if dt is None:
        return dt
    for entry in sorted(dt.history(), key=lambda e: -int(e["version"])):
        if int(entry["timestamp"]) <= as_of_ms:
            dt.load_as_version(int(entry["version"]))
            return dt
    return None


_KEY_SEPARATOR = "\x1f"  # cannot occur in campaign or flight ids


def _flight_keys(table: pa.Table) -> pa.ChunkedArray:
    return pc.binary_join_element_wise(table["campaign"], table["flight"], _KEY_SEPARATOR)


def _of_flights(table: pa.Table, flights: set[tuple[str, str]]) -> pa.Table:
    """The rows of the chosen (campaign, flight) pairs, as one column operation."""
    wanted = pa.array(sorted(f"{c}{_KEY_SEPARATOR}{f}" for c, f in flights), type=pa.string())
    return table.filter(pc.is_in(_flight_keys(table), value_set=wanted))


def _rows(dt: DeltaTable, name: str, flights: set[tuple[str, str]]) -> pa.Table:
    schema = table_schema(name)
    table = _of_flights(conform(dt.to_pyarrow_dataset().to_table(), name), flights)
    return table.sort_by([(key, "ascending") for key in _SORT if key in schema.names])


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _fields(schema: pa.Schema) -> list[dict[str, Any]]:
    return [
        {
            "name": f.name,
            "type": str(f.type),
            "nullable": f.nullable,
            **{k.decode(): v.decode() for k, v in sorted((f.metadata or {}).items())},
        }
        for f in schema
    ]


def _schema_document(streams: Sequence[str], views: Mapping[str, pa.Schema]) -> dict[str, Any]:
    out: dict[str, Any] = {"schema_version": SCHEMA_VERSION, "streams": {}}
    for stream in streams:
        schema = table_schema(stream)
        meta = {k.decode(): v.decode() for k, v in (schema.metadata or {}).items()}
        out["streams"][stream] = {"doc": meta.get("doc", ""), "fields": _fields(schema)}
    if views:
        out["views"] = {view: {"fields": _fields(schema)} for view, schema in sorted(views.items())}
    return out


def _view_rows(dt: DeltaTable, view: str, flights: set[tuple[str, str]]) -> pa.Table:
    """A view's rows of the chosen flights in a fixed order, with the view's schema (units in field metadata)."""
    table = dt.to_pyarrow_dataset().to_table()
    stations = [name.removeprefix("wind_e_") for name in table.schema.names if name.startswith("wind_e_")]
    schema = {"state": state_schema(stations), "features": features_schema(), "examples": examples_schema()}[view]
    table = _of_flights(table.select(schema.names).cast(schema), flights)
    keys = (
        ["campaign", "flight", "start_utc_ns", "rotation"] if view == "examples" else ["campaign", "flight", "utc_ns"]
    )
    return table.sort_by([(key, "ascending") for key in keys])


def _datacard(
    facts: Mapping[str, CampaignFacts], clocks: pa.Table, flights: list[tuple[str, str]], rows: dict[str, int]
) -> str:
    lines = ["# Dataset card", ""]
    for name, fact in sorted(facts.items()):
        lines += [f"## Campaign {name}", "", fact.description, "", f"- Licence: {fact.licence}"]
        if fact.site is not None:
            site = fact.site
            lines.append(f"- Site origin (local ENU frame): lat {site.lat}, lon {site.lon}, alt {site.alt} m")
        vehicle = fact.vehicle
        lines.append(
            f"- Vehicle: {vehicle.name}, {vehicle.mass_kg} kg, "
            f"{vehicle.rotor_count} rotors, thrust constant {vehicle.thrust_constant}"
        )
        for station in fact.stations:
            lines.append(
                f"- Station {station.id}: {station.model} at ENU {list(station.position)} m, "
                f"north offset {station.north_offset_deg} deg"
            )
        lines.append("")
    lines += ["## Flights", ""]
    lines += [f"- {c}/{f}" for c, f in flights]
    lines += [
        "",
        "## Time base",
        "",
        "`utc_ns` is UTC nanoseconds; `device_ns` the device's own clock as logged. For each (flight, device),",
        "utc_ns = device_ns + offset + drift_ppm * 1e-6 * (device_ns - d0). The models and how they were found:",
        "",
        "| campaign | flight | device | offset_s | drift_ppm | uncertainty_s | method |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in clocks.sort_by(
        [("campaign", "ascending"), ("flight", "ascending"), ("device", "ascending")]
    ).to_pylist():
        lines.append(
            f"| {row['campaign']} | {row['flight']} | {row['device']} | {row['offset_ns'] / 1e9:.9f} | "
            f"{row['drift_ppm']:.3f} | {row['uncertainty_s']:.3g} | {row['method']} |"
        )
    lines += [
        "",
        "## Processing",
        "",
        f"Decoded by windscope {__version__} (schema {SCHEMA_VERSION}) from the raw logs, which are kept byte-exact",
        "in the MCAP archives. Frames: ENU global, FLU body; SI units (see schema.json). `position` rows come from",
        "GNSS epochs with a 2-D fix or better, in metres from the site origin. Rows per stream:",
        "",
    ]
    lines += [f"- {stream}: {n}" for stream, n in sorted(rows.items())]
    return "\n".join(lines) + "\n"


_MANIFEST = "manifest.json"
_STAGING_MARK = ".export-"  # hidden sibling folders: ".<out name>.export-<pid>-<random>"


def _is_warehouse(folder: Path) -> bool:
    return (folder / CATALOG / "_delta_log").is_dir()


def _earlier_export_files(out: Path) -> set[str] | None:
    """The files an earlier export's manifest lists (its own name included), or None when there is no such
    manifest or it is not a windscope export manifest."""
    try:
        manifest = json.loads((out / _MANIFEST).read_text(encoding="utf-8"))
        listed = {str(entry["path"]) for entry in manifest["files"]}
        manifest["windscope_version"]
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
        return None
    return listed | {_MANIFEST}


def _refuse_precious_output(out: Path, wh: Warehouse) -> None:
    """Raise when ``out`` is the root or home folder, a file, or equal to or inside a warehouse or campaign folder."""
    resolved = out.resolve()
    if resolved == Path(resolved.anchor):
        raise WarehouseError(f"{out}: refusing to export to the file-system root; choose a new or empty folder")
    if resolved == Path.home().resolve():
        raise WarehouseError(
            f"{out}: refusing to export to the home folder; choose a new or empty folder such as {resolved}/dataset"
        )
    warehouse_root = Path(wh.root).resolve() if wh.is_local else None
    for folder in (resolved, *resolved.parents):
        if folder == warehouse_root or _is_warehouse(folder):
            raise WarehouseError(
                f"{out}: refusing to export into the warehouse at {folder} (it would replace warehouse files); "
                "choose an --out folder outside it"
            )
        if (folder / "campaign.toml").is_file():
            raise WarehouseError(
                f"{out}: refusing to export into the campaign folder {folder} (it has campaign.toml); "
                "choose an --out folder outside it"
            )
    if warehouse_root is not None and warehouse_root.is_relative_to(resolved):
        raise WarehouseError(
            f"{out}: refusing to export to a folder that holds the warehouse {warehouse_root}; choose another --out"
        )
    if resolved.exists() and not resolved.is_dir():
        raise WarehouseError(f"{out}: is a file, not a folder; choose a new or empty folder for the export")


def _refuse_foreign_content(out: Path, overwrite: bool) -> None:
    """Raise unless ``out`` is missing, empty, or holds exactly an earlier export and ``overwrite`` is on."""
    resolved = out.resolve()
    if not resolved.exists():
        return
    present = {p.relative_to(resolved).as_posix() for p in resolved.rglob("*") if not p.is_dir()}
    if not present:
        return
    earlier = _earlier_export_files(resolved)
    if earlier is None:
        raise WarehouseError(
            f"{out}: the folder is not empty and holds no windscope export ({_MANIFEST}); choose a new or empty folder"
        )
    foreign = sorted(present - earlier)
    if foreign:
        raise WarehouseError(
            f"{out}: holds {len(foreign)} file(s) that are not part of the earlier export (first: {foreign[0]}); "
            "move them away or choose another folder"
        )
    if not overwrite:
        raise WarehouseError(f"{out}: holds an earlier windscope export; pass --overwrite to replace it")


def _remove_dead_staging(out: Path) -> None:
    """Remove the staging folders of earlier exports to ``out`` that were killed (their process is gone)."""
    for folder in out.parent.glob(f".{out.name}{_STAGING_MARK}*"):
        pid_text = folder.name.removeprefix(f".{out.name}{_STAGING_MARK}").split("-", 1)[0]
        if not pid_text.isdigit() or not folder.is_dir():
            continue
        try:
            os.kill(int(pid_text), 0)
        except ProcessLookupError:
            if folder.name.endswith("-replaced") and not out.exists():
                os.rename(folder, out)  # killed between the two renames: the earlier export comes back
            else:
                shutil.rmtree(folder, ignore_errors=True)
        except PermissionError:
            continue  # another user's live process


def _exchange(staging: Path, out: Path) -> bool:
    """Swap two folders in one step (Linux ``renameat2(RENAME_EXCHANGE)``); False where that is unavailable."""
    renameat2 = getattr(ctypes.CDLL(None, use_errno=True), "renameat2", None)
    if renameat2 is None:
        return False
    at_cwd, rename_exchange = -100, 2
    if renameat2(at_cwd, os.fsencode(staging), at_cwd, os.fsencode(out), rename_exchange) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP):
        return False
    raise OSError(code, os.strerror(code), str(out))


def _move_into_place(staging: Path, out: Path) -> None:
    """Make the finished ``staging`` folder ``out``; an earlier export there is replaced and then removed."""
    os.chmod(staging, 0o777 & ~_umask())
    if not out.exists():
        os.rename(staging, out)
        return
    if _exchange(staging, out):
        shutil.rmtree(staging)  # now the earlier export
        return
    # Without an atomic exchange, the earlier export is renamed aside first: killed between the two renames, it is
    # still whole in the hidden ".<name>.export-..." folder.
    aside = staging.with_name(f"{staging.name}-replaced")
    os.rename(out, aside)
    os.rename(staging, out)
    shutil.rmtree(aside)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def export(
    warehouse: str | Warehouse,
    out: Path,
    *,
    flights: Sequence[str] | None = None,
    streams: Sequence[str] | None = None,
    version: int | None = None,
    formats: Sequence[str] = ("parquet",),
    storage_options: dict[str, str] | None = None,
    overwrite: bool = False,
) -> ExportSummary:
    """Write a versioned dataset folder (CLI: ``windscope export --warehouse WH --out DIR [--flights ...]``).

    ``--format parquet,csv,mcap`` chooses the formats.


    Args:
        warehouse: the warehouse.
        out: dataset folder to (re)create.
        flights: flight ids (or ``campaign/flight``) to export; None: every committed flight.
        streams: streams to export; None: all that have rows.
        version: a catalog table version: export the flights and tables as they were then (None: latest).
        formats: any of ``parquet``, ``csv``, ``mcap``.
        storage_options: deltalake storage options for object stores.
        overwrite: replace an earlier export in ``out`` (CLI ``--overwrite``); a folder holding anything else is
            always refused.

    Returns:
        An :class:`ExportSummary`.

    Raises:
        WarehouseError: no warehouse, an unknown flight, stream or format, a version that does not exist, or an
            output folder that the export must not replace (see the module docstring).
    """
    wh = open_warehouse(warehouse, storage_options)
    unknown = sorted(set(formats) - set(FORMATS))
    if unknown:
        raise WarehouseError(f"export format(s) {', '.join(unknown)} unknown; choose from {', '.join(FORMATS)}")
    bad_streams = sorted(set(streams or ()) - set(STREAMS))
    if bad_streams:
        raise WarehouseError(f"stream(s) {', '.join(bad_streams)} unknown; choose from {', '.join(STREAMS)}")
    catalog_dt = open_table(wh, CATALOG)
    assert catalog_dt is not None  # open_warehouse checked
    if version is not None:
        try:
            catalog_dt.load_as_version(version)
        except Exception as err:
            raise WarehouseError(
                f"{wh.table_uri(CATALOG)}: catalog version {version} does not exist ({err}); "
                "`windscope catalog` shows the current version"
            ) from None
    as_of_ms = None
    if version is not None:
        as_of_ms = next(int(e["timestamp"]) for e in catalog_dt.history() if int(e["version"]) == version)
    committed = {(p["campaign"], p["flight"]) for p in catalog_dt.partitions()}
    if flights is None:
        chosen = committed
    else:
        chosen = {pair for pair in committed if pair[1] in flights or f"{pair[0]}/{pair[1]}" in flights}
        missing = sorted(set(flights) - {f for _, f in chosen} - {f"{c}/{f}" for c, f in chosen})
        if missing:
            raise WarehouseError(
                f"{wh.uri}: flight(s) {', '.join(missing)} not in the catalog; `windscope catalog` lists them"
            )
    target = Path(out).expanduser().resolve()  # a symlinked --out: the folder it points to is what is replaced
    _refuse_precious_output(target, wh)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        _remove_dead_staging(target)
        _refuse_foreign_content(target, overwrite)
        staging = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}{_STAGING_MARK}{os.getpid()}-"))
    except OSError as err:
        raise WarehouseError(
            f"{target}: cannot write an export here ({err.strerror or err}); choose a writable --out folder"
        ) from None
    try:
        summary = _write_dataset(wh, staging, catalog_dt, chosen, streams, as_of_ms, formats)
        _move_into_place(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return ExportSummary(out=str(target), files=summary.files, rows=summary.rows, table_versions=summary.table_versions)


def _write_dataset(
    wh: Warehouse,
    out: Path,
    catalog_dt: DeltaTable,
    chosen: set[tuple[str, str]],
    streams: Sequence[str] | None,
    as_of_ms: int | None,
    formats: Sequence[str],
) -> ExportSummary:
    """Write every file of the dataset into the (empty) folder ``out``."""
    (out / "data").mkdir()
    versions = {CATALOG: int(catalog_dt.version())}
    written: dict[str, int] = {}
    wanted_streams = list(streams) if streams else list(STREAMS)
    for stream in wanted_streams:
        dt = _table_at(wh, stream, as_of_ms)
        if dt is None:
            continue
        table = _rows(dt, stream, chosen)
        if streams is None and table.num_rows == 0:
            continue
        versions[stream] = int(dt.version())
        written[stream] = table.num_rows
        if "parquet" in formats:
            pq.write_table(
                table,
                out / "data" / f"{stream}.parquet",
                compression="zstd",
                compression_level=3,
                row_group_size=1 << 20,
                version="2.6",
                write_statistics=True,
            )
        if "csv" in formats:
            pacsv.write_csv(table, out / "data" / f"{stream}.csv")
    view_schemas: dict[str, pa.Schema] = {}
    splits: dict[str, dict[str, Any]] = {}
    for view in VIEWS if streams is None else ():
        view_dt = _table_at(wh, view, as_of_ms)
        if view_dt is None:
            continue
        table = _view_rows(view_dt, view, chosen)
        versions[view], written[view], view_schemas[view] = int(view_dt.version()), table.num_rows, table.schema
        if "parquet" in formats:
            pq.write_table(table, out / "data" / f"{view}.parquet", compression="zstd", version="2.6")
        if "csv" in formats:
            pacsv.write_csv(table, out / "data" / f"{view}.csv")
        if view == "examples":
            for split in SPLITS:
                rows = table.filter(pc.equal(table["split"], split))
                names = pc.unique(_flight_keys(rows)).to_pylist()
                flights_of_split = sorted(str(k).replace(_KEY_SEPARATOR, "/") for k in names)
                splits[split] = {"examples": rows.num_rows, "flights": flights_of_split}
    if splits:
        atomic_write_text(out / "splits.json", json.dumps(splits, indent=2, sort_keys=True) + "\n")
    clocks_dt = _table_at(wh, CLOCKS, as_of_ms)
    clocks = _rows(clocks_dt, CLOCKS, chosen) if clocks_dt is not None else table_schema(CLOCKS).empty_table()
    if clocks_dt is not None:
        versions[CLOCKS] = int(clocks_dt.version())
    if "mcap" in formats:
        for campaign, flight in sorted(chosen):
            target = out / "archive" / campaign / f"{flight}.mcap"
            target.parent.mkdir(parents=True, exist_ok=True)
            source_path = wh.path(wh.archive_key(campaign, flight))
            with wh.fs.open_input_stream(source_path) as source, target.open("wb") as sink:
                shutil.copyfileobj(source, sink, 1 << 20)
    facts = {campaign: campaign_facts(wh, campaign) for campaign in sorted({c for c, _ in chosen})}
    document = _schema_document(sorted(set(written) - set(view_schemas)), view_schemas)
    atomic_write_text(out / "schema.json", json.dumps(document, indent=2) + "\n")
    atomic_write_text(out / "datacard.md", _datacard(facts, clocks, sorted(chosen), written))
    entries: list[dict[str, Any]] = []
    for path in sorted(p for p in out.rglob("*") if p.is_file()):
        relative = path.relative_to(out).as_posix()
        stream = path.stem if relative.startswith("data/") else ""
        entries.append(
            {
                "path": relative,
                "sha256": _sha256(path),
                "size_bytes": path.stat().st_size,
                "rows": written.get(stream) if stream else None,
            }
        )
    manifest = {
        "windscope_version": __version__,
        "schema_version": SCHEMA_VERSION,
        "flights": [f"{c}/{f}" for c, f in sorted(chosen)],
        "table_versions": dict(sorted(versions.items())),
        "files": entries,
    }
    atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=2) + "\n")
    return ExportSummary(
        out=str(out),
        files=(*(str(e["path"]) for e in entries), "manifest.json"),
        rows=written,
        table_versions=dict(sorted(versions.items())),
    )
