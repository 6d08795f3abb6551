"""Committing a flight: read its raw files, put them on UTC, write every table and the archive, commit, repair.

Words used here and in :mod:`windscope.store.ingest`: *ingest* is the whole pipeline command (plan, read, pool,
commit); *reading* a flight is decoding its raw files with the format readers of :mod:`windscope.ingest` and
estimating its clocks (:func:`read_flight`, nothing written); *committing* a flight writes it
(:func:`commit_flight`).

**Commit protocol.** A flight is part of the warehouse once its ``catalog`` rows exist: they are written last, in
one Delta commit whose metadata also names the version of every stream and bookkeeping table it vouches for
(:func:`windscope.store.tables.committed_versions`). Before that commit, in order: the stream tables (one partition
overwrite each), ``clocks``, the MCAP archive, the campaign facts and ``files`` (sha256 of every data file just
written). Readers read those tables at the versions the last catalog commit names, so:

- a *new* flight killed before its catalog commit leaves uncommitted rows and files that no reader sees; the next
  ingest deletes them (:func:`repair`) and ``check`` lists them as leftovers meanwhile;
- a *committed* flight being rewritten (its pooled clock drift moved, or ``windscope sync``) gets its new version
  written beside the old one: new table versions that readers ignore until the catalog commit switches to them,
  and its archive as ``<flight>.mcap.next``, renamed over the old archive right after that commit; a marker
  (``rewrites/<campaign>/<flight>.json``) says a rewrite is in progress from its first write to its end. A kill before
  the switch leaves the old version intact, and :func:`repair` rolls the tables back to it; a kill between the
  switch and the rename leaves a ``.next`` archive whose sha256 the committed ``files`` rows already name, and
  :func:`repair` completes the rename.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.fs as pafs
from deltalake import DeltaTable

from windscope import __version__
from windscope.errors import ClockSyncError
from windscope.ingest.clock import ClockModel
from windscope.ingest.common import RawSource
from windscope.ingest.detect import read_campaign_file
from windscope.ingest.report import IngestReport
from windscope.ingest.timebase import ClockEstimate, DeviceData, pool_drifts, sync_flight
from windscope.physics import geodetic_to_enu
from windscope.schemas import arrowcols
from windscope.schemas.book import BOOK_SCHEMAS, CATALOG, CLOCKS, FILES
from windscope.schemas.campaign import FlightFacts
from windscope.schemas.streams import SCHEMA_VERSION, STREAMS, reader_schema, stored_schema
from windscope.store.archive import RawFile, read_attachments, write_archive
from windscope.store.catalog import campaign_facts
from windscope.store.layout import Warehouse
from windscope.store.plan import FlightPlan, Progress, load_raw
from windscope.store.seal import seal
from windscope.store.tables import (
    committed_versions,
    delete_flights,
    file_sha256,
    open_table,
    partition_files,
    partition_of,
    read_table,
    unlogged_files,
    write_partition,
)

__all__ = [
    "NEXT_SUFFIX",
    "PARTIAL_SUFFIX",
    "PINNED_TABLES",
    "FlightData",
    "Pooling",
    "clock_evidence",
    "clock_row",
    "commit_flight",
    "files_under",
    "interrupted_rewrites",
    "leftover_archives",
    "partial_files",
    "pending_archives",
    "pool",
    "read_flight",
    "reestimate",
    "repair",
    "rewrites_in_progress",
    "stored_flight",
    "uncommitted_flights",
]

PARTIAL_SUFFIX = ".partial"
NEXT_SUFFIX = ".next"
#: The tables a catalog commit vouches for (readers read them at the versions it names).
PINNED_TABLES = (*STREAMS, CLOCKS, FILES)
_FIX_2D = 2
_DATA_STREAMS = tuple(name for name in STREAMS if name != "position")


@dataclass
class FlightData:
    """A flight ready to commit: reader tables per device, reports, raw files, and two sets of clock estimates.

    ``own`` are the estimates this flight alone gives (the per-flight evidence the ``clocks`` table keeps);
    ``estimates`` are those its ``utc_ns`` are written with (``own`` with drifts pooled over the campaign).
    """

    plan: FlightPlan
    devices: dict[str, dict[str, pa.Table]]
    reports: dict[str, IngestReport]
    own: dict[str, ClockEstimate]
    estimates: dict[str, ClockEstimate]
    raw: dict[str, RawFile]


# -- reading a flight ------------------------------------------------------------------------------------------------


def _estimate_clocks(
    plan: FlightPlan, devices: Mapping[str, Mapping[str, pa.Table]], initial: Mapping[str, ClockModel | None]
) -> dict[str, ClockEstimate]:
    data = {d: DeviceData(streams=devices[d], clock=initial[d]) for d in devices}
    try:
        return sync_flight(data, vehicle=plan.vehicle, overrides=plan.overrides)
    except ClockSyncError as err:
        if not plan.loose:
            raise ClockSyncError(f"flight {plan.flight}: {err}") from None
    # Loose files without a time of their own keep utc_ns = device_ns (ingest warned about it).
    timed = {d: v for d, v in data.items() if v.clock is not None}
    estimates = sync_flight(timed, vehicle=plan.vehicle) if timed else {}
    for device in data:
        if device not in estimates:
            first = min((int(t["device_ns"][0].as_py()) for t in devices[device].values() if t.num_rows), default=0)
            identity = ClockModel(
                offset_ns=0,
                drift_ppm=0.0,
                d0_ns=first,
                uncertainty_s=float("inf"),
                method="none",
                confidence=0.0,
                note="no absolute time: utc_ns = device_ns",
                verdict="none",
            )
            estimates[device] = ClockEstimate(device, identity, None, ("no clock: a clock override is needed",))
    return estimates


def read_flight(plan: FlightPlan, say: Progress, warnings: list[str]) -> FlightData:
    """Read a flight: decode its raw files and estimate its clocks on its own (nothing is written).

    A file already read while planning (its bytes in ``plan.raw``, its decoding in ``plan.decoded``) is not read
    again; the others are read and hashed once here, and their bytes handed to the reader (readers that open the
    path themselves, ULog and mapped CSV, read the file a second time). ``estimates`` of the result are the flight's
    own until they are pooled.
    """
    devices: dict[str, dict[str, pa.Table]] = {}
    reports: dict[str, IngestReport] = {}
    initial: dict[str, ClockModel | None] = {}
    raw: dict[str, RawFile] = {}
    for device, path in sorted(plan.files.items()):
        say(f"{plan.label}: reading {plan.names[device]}")
        content = plan.raw.get(device) or load_raw(path)
        if device in plan.decoded:
            result = plan.decoded[device]
        else:
            site = plan.facts.site
            result = read_campaign_file(
                RawSource(path, content.data),
                north_offset_deg=plan.stations.get(device, 0.0),
                timezone=site.timezone if site is not None else "UTC",
                topics=plan.topics,
            )
        devices[device], reports[device], initial[device] = dict(result.streams), result.report, result.clock
        raw[device] = RawFile(plan.names[device], device, result.report.format, content.sha256, content.data)
        warnings.extend(f"{plan.names[device]}: {w}" for w in result.report.warnings)
    say(f"{plan.label}: aligning clocks")
    own = _estimate_clocks(plan, devices, initial)
    return FlightData(plan, devices, reports, own, dict(own), raw)


# -- the clocks table: pooled model and per-flight evidence -----------------------------------------------------------


def clock_row(campaign: str, flight: str, estimate: ClockEstimate, own: ClockEstimate) -> dict[str, Any]:
    """The ``clocks`` row of a (flight, device): the model applied (``estimate``) and the flight's own (``own``)."""
    model, alone = estimate.model, own.model
    return {
        "campaign": campaign,
        "flight": flight,
        "device": estimate.device,
        "offset_ns": model.offset_ns,
        "drift_ppm": model.drift_ppm,
        "d0_ns": model.d0_ns,
        "uncertainty_s": model.uncertainty_s,
        "method": model.method,
        "confidence": model.confidence,
        "note": model.note,
        "initial": None if estimate.initial is None else json.dumps(asdict(estimate.initial), sort_keys=True),
        "warnings": json.dumps(list(estimate.warnings)),
        "pivot_ns": model.pivot_ns,
        "drift_uncertainty_ppm": model.drift_uncertainty_ppm,
        "verdict": model.verdict,
        "flight_offset_ns": alone.offset_ns,
        "flight_drift_ppm": alone.drift_ppm,
        "flight_drift_uncertainty_ppm": alone.drift_uncertainty_ppm,
        "flight_uncertainty_s": alone.uncertainty_s,
        "flight_confidence": alone.confidence,
        "flight_note": alone.note,
        "flight_verdict": alone.verdict,
        "flight_warnings": json.dumps(list(own.warnings)),
    }


def _initial(row: Mapping[str, Any]) -> ClockModel | None:
    return None if row["initial"] is None else ClockModel(**json.loads(row["initial"]))


def clock_evidence(row: Mapping[str, Any]) -> ClockEstimate | None:
    """The flight's own estimate kept in a ``clocks`` row (None: a row written before windscope kept it)."""
    if row.get("flight_drift_ppm") is None:
        return None
    return _estimate_from_row(row, "flight_")


def _estimate_from_row(row: Mapping[str, Any], prefix: str) -> ClockEstimate:
    """A ``clocks`` row's pooled model (``prefix`` empty) or the flight's own one (``prefix`` ``flight_``)."""
    model = ClockModel(
        offset_ns=row[f"{prefix}offset_ns"],
        drift_ppm=row[f"{prefix}drift_ppm"],
        d0_ns=row["d0_ns"],
        uncertainty_s=row[f"{prefix}uncertainty_s"],
        method=row["method"],
        confidence=row[f"{prefix}confidence"],
        note=row[f"{prefix}note"],
        drift_uncertainty_ppm=row.get(f"{prefix}drift_uncertainty_ppm") or 0.0,
        pivot_ns=row.get("pivot_ns"),
        verdict=row.get(f"{prefix}verdict") or "ok",
    )
    return ClockEstimate(row["device"], model, _initial(row), tuple(json.loads(row[f"{prefix}warnings"])))


@dataclass(frozen=True)
class Pooling:
    """Drifts pooled over each campaign: the new flights' clocks, and the committed flights to rewrite.

    ``rewrites`` maps a committed (campaign, flight) whose pooled drift moved by more than its recorded
    uncertainty to ``(estimates, own)``: the models to write it with, and its own evidence (unchanged).
    ``without_evidence`` are committed flights whose ``clocks`` rows predate per-flight evidence: they neither
    vote nor move (``windscope sync`` re-estimates them).
    """

    flights: list[FlightData]
    rewrites: dict[tuple[str, str], tuple[dict[str, ClockEstimate], dict[str, ClockEstimate]]]
    without_evidence: tuple[tuple[str, str], ...]


def _moved(estimate: ClockEstimate, row: Mapping[str, Any]) -> bool:
    sigma = row.get("drift_uncertainty_ppm") or 0.0
    return bool(abs(estimate.model.drift_ppm - row["drift_ppm"]) > sigma)


def pool(pending: Sequence[FlightData], clock_rows: Iterable[Mapping[str, Any]]) -> Pooling:
    """Share each device's drift across its campaign's flights, the committed ones included, from table rows.

    A crystal's drift belongs to the device, so new flights and committed ones pool together
    (:func:`windscope.ingest.timebase.pool_drifts`). The committed flights take part through the own evidence
    their ``clocks`` rows keep: none of them is read, hashed or estimated again. ``clock_rows`` are the rows of
    the committed flights (those of ``pending`` flights are left out: they are being written anew).
    """
    fresh = {data.plan.key for data in pending}
    stored: dict[tuple[str, str], dict[str, Mapping[str, Any]]] = {}
    for row in clock_rows:
        key = (row["campaign"], row["flight"])
        if key not in fresh:
            stored.setdefault(key, {})[row["device"]] = row
    by_campaign: dict[str, dict[str, Mapping[str, ClockEstimate]]] = {}
    for data in pending:
        by_campaign.setdefault(data.plan.campaign, {})[data.plan.flight] = data.own
    evidence: dict[tuple[str, str], dict[str, ClockEstimate]] = {}
    without: list[tuple[str, str]] = []
    for key, rows in sorted(stored.items()):
        kept = {device: clock_evidence(row) for device, row in rows.items()}
        if any(e is None for e in kept.values()):
            without.append(key)
            continue
        evidence[key] = {d: e for d, e in kept.items() if e is not None}
        by_campaign.setdefault(key[0], {})[key[1]] = evidence[key]
    pooled = {campaign: pool_drifts(flights) for campaign, flights in by_campaign.items()}
    flights = [replace(data, estimates=pooled[data.plan.campaign][data.plan.flight]) for data in pending]
    rewrites = {}
    for key, own in evidence.items():
        estimates = pooled[key[0]][key[1]]
        if any(_moved(estimates[device], stored[key][device]) for device in estimates):
            rewrites[key] = (estimates, own)
    return Pooling(flights, rewrites, tuple(without))


# -- the transform ----------------------------------------------------------------------------------------------------


def _with_context(table: pa.Table, stream: str, campaign: str, flight: str, source: str) -> pa.Table:
    n = table.num_rows
    context = [arrowcols.repeated_strings(value, n) for value in (campaign, flight, source)]
    return pa.Table.from_arrays(context + list(table.columns), schema=stored_schema(stream))


def _position(gnss: pa.Table, origin: tuple[float, float, float]) -> pa.Table:
    fixed = gnss.filter(pc.greater_equal(gnss["fix_type"], arrowcols.scalar(_FIX_2D, pa.int64())))
    lat, lon, alt = (arrowcols.to_numpy(fixed[name]) for name in ("lat", "lon", "alt"))
    enu = geodetic_to_enu(lat, lon, alt, origin)
    east, north, up = (arrowcols.from_numpy(enu[:, axis]) for axis in range(3))
    columns = [fixed["utc_ns"], fixed["device_ns"], east, north, up]
    columns += [fixed[name] for name in ("vel_e", "vel_n", "vel_u", "h_acc")]
    return pa.Table.from_arrays(columns, schema=reader_schema("position"))


def _first_fix(devices: Mapping[str, Mapping[str, pa.Table]]) -> tuple[float, float, float] | None:
    best: tuple[int, tuple[float, float, float]] | None = None
    for tables in devices.values():
        gnss = tables.get("gnss")
        if gnss is None:
            continue
        fixed = gnss.filter(pc.greater_equal(gnss["fix_type"], arrowcols.scalar(_FIX_2D, pa.int64())))
        if fixed.num_rows and (best is None or fixed["utc_ns"][0].as_py() < best[0]):
            best = (
                fixed["utc_ns"][0].as_py(),
                (fixed["lat"][0].as_py(), fixed["lon"][0].as_py(), fixed["alt"][0].as_py()),
            )
    return None if best is None else best[1]


def _on_utc(table: pa.Table, model: ClockModel) -> pa.Table:
    utc = arrowcols.from_numpy(model.to_utc(arrowcols.to_numpy(table["device_ns"])), pa.int64())
    return table.set_column(0, table.schema.field("utc_ns"), utc)


def _write_json(warehouse: Warehouse, key: str, document: Mapping[str, Any]) -> None:
    path = warehouse.path(key)
    warehouse.fs.create_dir(path.rsplit("/", 1)[0], recursive=True)
    with warehouse.fs.open_output_stream(f"{path}{PARTIAL_SUFFIX}") as out:
        out.write(json.dumps(document, indent=2, sort_keys=True).encode("utf-8"))
    warehouse.fs.move(f"{path}{PARTIAL_SUFFIX}", path)


def _latest_versions(warehouse: Warehouse, known: Mapping[str, int]) -> dict[str, int]:
    """The latest version of every pinned table; ``known`` holds those just read from tables this commit wrote."""
    versions = dict(known)
    for name in PINNED_TABLES:
        if name not in versions:
            dt = open_table(warehouse, name)
            if dt is not None:
                versions[name] = int(dt.version())
    return versions


# -- committing -------------------------------------------------------------------------------------------------------


def commit_flight(
    warehouse: Warehouse, data: FlightData, warnings: list[str], *, committed: bool = False
) -> dict[str, int]:
    """Commit a flight (see the module docstring for the order of writes); returns rows per stream written.

    Args:
        warehouse: the warehouse (the caller holds its writer lock).
        data: the flight, its ``estimates`` being the clocks to write ``utc_ns`` with.
        warnings: GNSS epochs without a fix are reported here.
        committed: the flight is already in the catalog: its archive is written beside the old one and renamed
            over it only after the catalog commit.
    """
    plan = data.plan
    c, f = plan.key
    if committed:
        # Tells check and repair that data files a killed write leaves in this committed flight's folders are the
        # rewrite's, not damage.
        _write_json(warehouse, warehouse.rewrite_key(c, f), {"campaign": c, "flight": f})
    on_utc = {
        device: {s: _on_utc(t, data.estimates[device].model) for s, t in tables.items()}
        for device, tables in data.devices.items()
    }
    origin = plan.origin or _first_fix(on_utc)
    per_stream: dict[str, list[pa.Table]] = {name: [] for name in STREAMS}
    positions: dict[str, pa.Table] = {}
    for device in sorted(on_utc):
        for stream, table in on_utc[device].items():
            per_stream[stream].append(_with_context(table, stream, c, f, device))
        gnss = on_utc[device].get("gnss")
        if gnss is not None and gnss.num_rows and origin is not None:
            positions[device] = _position(gnss, origin)
            per_stream["position"].append(_with_context(positions[device], "position", c, f, device))
            no_fix = gnss.num_rows - positions[device].num_rows
            if no_fix:
                warnings.append(f"{c}/{f}/{device}: {no_fix} GNSS epochs without a fix are not position rows")
    rows: dict[str, int] = {}
    files_rows: list[dict[str, Any]] = []
    for stream, parts in per_stream.items():
        # One chunk, not one per device: the Delta writer's threads take chunks in their own order, and the data
        # files would then change from run to run.
        table = pa.concat_tables(parts).combine_chunks() if parts else arrowcols.empty_table(stored_schema(stream))
        if table.num_rows:
            write_partition(warehouse, stream, table, c, f)
            rows[stream] = table.num_rows
        else:
            delete_flights(warehouse, stream, [(c, f)])
    clock_rows = [clock_row(c, f, data.estimates[d], data.own[d]) for d in sorted(data.estimates)]
    write_partition(warehouse, CLOCKS, arrowcols.rows_table(clock_rows, BOOK_SCHEMAS[CLOCKS]), c, f)
    written: dict[str, int] = {}
    for name in (*rows, CLOCKS):
        dt = open_table(warehouse, name)
        assert dt is not None  # just written
        written[name] = int(dt.version())
        for entry in partition_files(dt, c, f).to_pylist():
            sha, size = file_sha256(warehouse, f"{warehouse.table_path(name)}/{entry['path']}")
            files_rows.append(
                {"campaign": c, "flight": f, "table": name, "path": entry["path"], "size_bytes": size, "sha256": sha}
            )
    pose_device = max(positions, key=lambda d: positions[d].num_rows, default=None)
    attitude_device = next((d for d in sorted(on_utc) if on_utc[d].get("attitude") is not None), None)
    campaign_document = plan.facts.to_dict()
    facts = {
        "campaign": c,
        "flight": f,
        "pattern": plan.pattern,
        "notes": plan.notes,
        "vehicle": json.dumps(campaign_document["vehicle"], sort_keys=True),
        "stations": json.dumps(campaign_document["stations"], sort_keys=True),
        "site_origin": json.dumps(origin),
        "windscope_version": __version__,
    }
    key = warehouse.archive_key(c, f)
    written_key = f"{key}{NEXT_SUFFIX}" if committed else key
    sha, size = write_archive(
        warehouse.fs,
        warehouse.path(written_key),
        [data.raw[d] for d in sorted(data.raw)],
        on_utc,
        position=positions[pose_device] if pose_device else arrowcols.empty_table(reader_schema("position")),
        pose_attitude=on_utc[attitude_device]["attitude"] if attitude_device else None,
        facts=facts,
        stations=frozenset(plan.stations),
    )
    files_rows.append({"campaign": c, "flight": f, "table": "archive", "path": key, "size_bytes": size, "sha256": sha})
    _write_json(warehouse, warehouse.campaign_key(c), campaign_document)
    write_partition(warehouse, FILES, arrowcols.rows_table(files_rows, BOOK_SCHEMAS[FILES]), c, f)
    # Everything but the catalog commit is sealed before it; the seal names the catalog version about to come, so
    # that check tells a commit killed before its own seal from an edit (windscope.store.seal).
    catalog_dt = open_table(warehouse, CATALOG)
    seal(
        warehouse,
        "ingest",
        tables=PINNED_TABLES,
        keys=(written_key, warehouse.campaign_key(c)),
        expects={CATALOG: 0 if catalog_dt is None else int(catalog_dt.version()) + 1},
    )
    catalog_rows = []
    for device in sorted(data.raw):
        stamps = [arrowcols.to_numpy(t["utc_ns"]) for t in on_utc[device].values() if t.num_rows]
        report = data.reports[device]
        catalog_rows.append(
            {
                "campaign": c,
                "flight": f,
                "device": device,
                "sha256": data.raw[device].sha256,
                "size_bytes": len(data.raw[device].data),
                "format": data.raw[device].format,
                "path": data.raw[device].name,
                "report": json.dumps(report.to_dict(), sort_keys=True),
                "rows": json.dumps({s: t.num_rows for s, t in sorted(on_utc[device].items())}, sort_keys=True),
                "start_utc_ns": min(int(s.min()) for s in stamps) if stamps else None,
                "end_utc_ns": max(int(s.max()) for s in stamps) if stamps else None,
                "windscope_version": __version__,
                "schema_version": SCHEMA_VERSION,
            }
        )
    catalog_table = arrowcols.rows_table(catalog_rows, BOOK_SCHEMAS[CATALOG])
    write_partition(warehouse, CATALOG, catalog_table, c, f, vouches_for=_latest_versions(warehouse, written))
    if committed:
        warehouse.fs.move(warehouse.path(written_key), warehouse.path(key))
    seal(warehouse, "ingest", tables=(CATALOG,), keys=(key, written_key) if committed else ())
    if committed:
        warehouse.fs.delete_file(warehouse.path(warehouse.rewrite_key(c, f)))
    return rows


# -- committed flights rebuilt from the warehouse ---------------------------------------------------------------------


def stored_flight(
    warehouse: Warehouse,
    campaign: str,
    flight: str,
    catalog_rows: Sequence[Mapping[str, Any]],
    clock_rows: Mapping[str, Mapping[str, Any]],
) -> tuple[FlightData, dict[str, ClockModel | None]]:
    """A committed flight rebuilt from the warehouse, to be rewritten: reader tables, reports, raw bytes.

    ``estimates`` and ``own`` of the result are those the flight was written with; the second value is each
    device's initial clock (the one its file gave), for a re-estimation.
    """
    facts = campaign_facts(warehouse, campaign)
    flight_facts = facts.flights.get(flight, FlightFacts(pattern="", notes=""))
    station_offsets = {s.id: s.north_offset_deg for s in facts.stations}
    devices: dict[str, dict[str, pa.Table]] = {row["device"]: {} for row in catalog_rows}
    for stream in _DATA_STREAMS:
        table = read_table(warehouse, stream, flights=[(campaign, flight)])
        for device, streams in devices.items():
            part = table.filter(pc.equal(table["source"], arrowcols.scalar(device, pa.string())))
            if part.num_rows:
                streams[stream] = part.drop_columns(["campaign", "flight", "source"]).cast(reader_schema(stream))
    archive = warehouse.path(warehouse.archive_key(campaign, flight))
    attachments = {name: data for name, data, _ in read_attachments(warehouse.fs, archive)}
    raw = {
        row["device"]: RawFile(row["path"], row["device"], row["format"], row["sha256"], attachments[row["path"]])
        for row in catalog_rows
    }
    reports = {}
    for row in catalog_rows:
        report = json.loads(row["report"])
        report["corrupt_ranges"] = [tuple(r) for r in report["corrupt_ranges"]]
        reports[row["device"]] = IngestReport(**report)
    site = facts.site
    plan = FlightPlan(
        campaign=campaign,
        flight=flight,
        files={},
        names={row["device"]: row["path"] for row in catalog_rows},
        stations={d: station_offsets.get(d, 0.0) for d, r in raw.items() if r.format == "gill"},
        overrides=flight_facts.clock_overrides,
        vehicle=facts.vehicle,
        origin=None if site is None else (site.lat, site.lon, site.alt),
        facts=facts,
        pattern=flight_facts.pattern,
        notes=flight_facts.notes,
        loose=not facts.from_manifest,
    )
    written = {device: _estimate_from_row(row, "") for device, row in clock_rows.items()}
    own = {d: clock_evidence(row) or written[d] for d, row in clock_rows.items()}
    initial = {d: _initial(clock_rows[d]) if d in clock_rows else None for d in devices}
    return FlightData(plan, devices, reports, own, written, raw), initial


def reestimate(data: FlightData, initial: Mapping[str, ClockModel | None]) -> FlightData:
    """A stored flight with its clocks estimated again from its tables (``windscope sync``)."""
    own = _estimate_clocks(data.plan, data.devices, initial)
    return FlightData(data.plan, data.devices, data.reports, own, dict(own), data.raw)


# -- leftovers of interrupted writes, and their repair ----------------------------------------------------------------


def files_under(fs: pafs.FileSystem, root: str) -> set[str]:
    """Files under ``root`` (relative paths)."""
    try:
        infos = fs.get_file_info(pafs.FileSelector(root, recursive=True, allow_not_found=True))
    except OSError:
        return set()
    return {info.path[len(root) + 1 :] for info in infos if info.type == pafs.FileType.File}


def _open_latest(wh: Warehouse) -> dict[str, DeltaTable]:
    tables = {name: open_table(wh, name) for name in PINNED_TABLES}
    return {name: dt for name, dt in tables.items() if dt is not None}


def uncommitted_flights(
    wh: Warehouse, committed: set[tuple[str, str]], latest: Mapping[str, DeltaTable] | None = None
) -> set[tuple[str, str]]:
    """Flights with rows (live partitions) in some stream or bookkeeping table but no catalog rows.

    ``latest``: the tables already open at their latest versions (None: open them).
    """
    leftovers: set[tuple[str, str]] = set()
    for dt in (_open_latest(wh) if latest is None else latest).values():
        leftovers |= {(p["campaign"], p["flight"]) for p in dt.partitions()} - committed
    return leftovers


def rewrites_in_progress(wh: Warehouse) -> dict[tuple[str, str], str]:
    """Committed flights whose rewrite was started and has not completed, with the key of each one's marker."""
    out = {}
    for path in sorted(files_under(wh.fs, wh.path("rewrites"))):
        if path.endswith(PARTIAL_SUFFIX):
            continue
        key = f"rewrites/{path}"
        with wh.fs.open_input_stream(wh.path(key)) as handle:
            marker = json.loads(handle.read().decode("utf-8"))
        out[(str(marker["campaign"]), str(marker["flight"]))] = key
    return out


def partial_files(wh: Warehouse) -> list[str]:
    """Temporary ``*.partial`` files of archive, campaign-facts and rewrite-marker writes that were never renamed."""
    return sorted(
        f"{folder}/{path}"
        for folder in ("archive", "campaigns", "rewrites")
        for path in files_under(wh.fs, wh.path(folder))
        if path.endswith(PARTIAL_SUFFIX)
    )


def pending_archives(wh: Warehouse) -> list[str]:
    """Keys of ``<flight>.mcap.next`` archives: new versions of committed flights not yet renamed into place."""
    return sorted(f"archive/{path}" for path in files_under(wh.fs, wh.path("archive")) if path.endswith(NEXT_SUFFIX))


def leftover_archives(wh: Warehouse, uncommitted: set[tuple[str, str]]) -> list[str]:
    """Archive keys of flights that have uncommitted rows (their ingest was killed after writing the archive)."""
    keys = (wh.archive_key(c, f) for c, f in sorted(uncommitted))
    return [key for key in keys if wh.fs.get_file_info(wh.path(key)).type == pafs.FileType.File]


def _committed_files(dt: DeltaTable, committed: set[tuple[str, str]]) -> set[tuple[str, str, str]]:
    files = partition_files(dt).to_pylist()
    return {(r["campaign"], r["flight"], r["path"]) for r in files if (r["campaign"], r["flight"]) in committed}


def interrupted_rewrites(
    wh: Warehouse, committed: set[tuple[str, str]], latest_tables: Mapping[str, DeltaTable] | None = None
) -> dict[str, int]:
    """Tables whose committed flights' files changed after the last catalog commit, with the version it names.

    Only a rewrite of a committed flight killed before its catalog commit leaves such a table: readers still
    read the version the catalog names, and :func:`repair` restores the table to it. ``latest_tables``: the
    tables already open at their latest versions (None: open them).
    """
    pins = committed_versions(wh)
    if not pins:
        return {}
    opened = _open_latest(wh) if latest_tables is None else latest_tables
    out = {}
    for name, version in pins.items():
        latest = opened.get(name)
        if latest is None or int(latest.version()) == version:
            continue
        pinned = open_table(wh, name, version=version)
        assert pinned is not None  # its log is never cleaned
        if _committed_files(latest, committed) != _committed_files(pinned, committed):
            out[name] = version
    return out


def _archive_sha(wh: Warehouse, flights: Iterable[tuple[str, str]]) -> dict[str, str]:
    files = read_table(wh, FILES, flights=flights)
    archives = files.filter(pc.equal(files["table"], arrowcols.scalar("archive", pa.string())))
    return dict(zip(archives["path"].to_pylist(), archives["sha256"].to_pylist(), strict=True))


def _renamed_unsealed(warehouse: Warehouse, rewriting: set[tuple[str, str]]) -> list[str]:
    """Archive keys of rewrites killed after renaming the archive into place and before sealing it.

    The archive is the one the committed ``files`` rows name (anything else is left for check to report).
    """
    recorded = _archive_sha(warehouse, rewriting) if rewriting else {}
    keys = []
    for campaign, flight in sorted(rewriting):
        key = warehouse.archive_key(campaign, flight)
        if warehouse.fs.get_file_info(warehouse.path(key)).type != pafs.FileType.File:
            continue
        if recorded.get(key) == file_sha256(warehouse, warehouse.path(key))[0]:
            keys += [key, f"{key}{NEXT_SUFFIX}"]
    return keys


def repair(warehouse: Warehouse, committed: set[tuple[str, str]], locked: bool) -> list[str]:
    """Undo or complete what killed writes left; returns the uncommitted flights removed (``campaign/flight``).

    Rewrites of committed flights killed before their catalog commit are rolled back (each table restored to
    the version the catalog names) and a ``.next`` archive the catalog already vouches for is renamed into
    place (one it does not is deleted). Then what killed ingests left of flights that never reached the catalog
    is deleted. Archives go first: check accepts an uncommitted archive only while its flight still has
    uncommitted rows, so a repair killed half-way leaves nothing that check would call damage. Files no commit
    references are only deleted under the writer lock: without it they may belong to another writer's commit in
    progress.
    """
    latest = _open_latest(warehouse)
    rolled_back = interrupted_rewrites(warehouse, committed, latest)
    for name, version in rolled_back.items():
        latest[name].restore(version)
    touched: list[str] = []  # archive keys moved or deleted here: the seal at the end records them
    if locked:
        pending = pending_archives(warehouse)
        recorded = _archive_sha(warehouse, committed) if pending else {}
        for key in pending:
            final = key.removesuffix(NEXT_SUFFIX)
            touched += [key, final]
            sha, _ = file_sha256(warehouse, warehouse.path(key))
            if recorded.get(final) == sha:
                warehouse.fs.move(warehouse.path(key), warehouse.path(final))
            else:
                warehouse.fs.delete_file(warehouse.path(key))
    leftovers = uncommitted_flights(warehouse, committed, None if rolled_back else latest)
    if locked:
        for key in (*leftover_archives(warehouse, leftovers), *partial_files(warehouse)):
            warehouse.fs.delete_file(warehouse.path(key))
            touched.append(key)
    for name in PINNED_TABLES:
        delete_flights(warehouse, name, leftovers)
    if locked:
        rewriting = rewrites_in_progress(warehouse)
        for name in (*PINNED_TABLES, CATALOG):
            for path in unlogged_files(warehouse, name):
                flight = partition_of(path)
                if flight is not None and (flight not in committed or flight in rewriting):
                    if flight not in committed:
                        leftovers.add(flight)
                    warehouse.fs.delete_file(f"{warehouse.table_path(name)}/{path}")
        touched += _renamed_unsealed(warehouse, set(rewriting))
        for key in rewriting.values():
            warehouse.fs.delete_file(warehouse.path(key))
    # What killed writers committed after the last seal (and the repair's own commits) is sealed now.
    seal(warehouse, "repair", tables=(*PINNED_TABLES, CATALOG), keys=touched)
    return [f"{c}/{f}" for c, f in sorted(leftovers)]
