"""The ingest pipeline: raw files -> clock models -> Delta tables, MCAP archive, catalog (one flight at a time).

A flight becomes visible in one commit. Order of writes for a flight: stream tables (one partition overwrite
each), ``clocks``, the MCAP archive, the campaign facts, ``files`` (sha256 of every data file just written), and
last the flight's ``catalog`` rows: the commit point. Readers, views, ``catalog``, ``check`` and ``export`` only
consider flights present in the catalog. Anything a crash left of a flight that never reached its catalog rows is
deleted at the start of the next ingest (and reported by ``check`` until then).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from windscope import __version__
from windscope.errors import ClockSyncError, UnknownFormatError, WarehouseError
from windscope.ingest.clock import ClockModel
from windscope.ingest.detect import read_any
from windscope.ingest.report import IngestReport, ReadResult
from windscope.ingest.timebase import ClockEstimate, DeviceData, pool_drifts, sync_flight
from windscope.physics import geodetic_to_enu
from windscope.schemas.campaign import LOOSE_SOURCE, CampaignFacts, FlightFacts
from windscope.schemas.manifest import MANIFEST_NAME, ClockOverride, Vehicle, load_campaign
from windscope.schemas.streams import SCHEMA_VERSION, STREAMS, reader_schema, stored_schema
from windscope.store.archive import RawFile, read_attachments, write_archive
from windscope.store.catalog import campaign_facts, open_warehouse
from windscope.store.check import leftover_archives, partial_files, uncommitted_flights
from windscope.store.layout import CATALOG, CLOCKS, FILES, Warehouse, attachment_name
from windscope.store.lock import DEFAULT_WAIT_S, writer_lock
from windscope.store.tables import (
    BOOK_SCHEMAS,
    delete_flights,
    file_sha256,
    open_table,
    partition_files,
    partition_of,
    read_table,
    unlogged_files,
    write_partition,
)

__all__ = ["IngestSummary", "committed_flights", "ingest", "resync"]

Progress = Callable[[str], None]
LOOSE_CAMPAIGN = "loose"
_FIX_2D = 2
_DATA_STREAMS = tuple(name for name in STREAMS if name != "position")


@dataclass(frozen=True)
class IngestSummary:
    """What an ingest did: flights written and skipped, files, rows per stream, and warnings."""

    warehouse: str
    flights_ingested: tuple[str, ...]
    flights_skipped: tuple[str, ...]
    files_ingested: int
    files_skipped: int
    rows: dict[str, int]
    repaired: tuple[str, ...]
    warnings: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (``windscope ingest --json``)."""
        return asdict(self)


@dataclass
class _FlightPlan:
    """Everything needed to ingest one flight; ``facts`` are the campaign's facts kept in the warehouse."""

    campaign: str
    flight: str
    files: dict[str, Path]
    names: dict[str, str]
    stations: dict[str, float]
    overrides: Mapping[str, ClockOverride]
    vehicle: Vehicle
    origin: tuple[float, float, float] | None
    facts: CampaignFacts
    pattern: str = ""
    notes: str = ""
    cached: dict[str, ReadResult] = field(default_factory=dict)


def committed_flights(warehouse: Warehouse) -> set[tuple[str, str]]:
    """The (campaign, flight) pairs whose catalog rows exist: the flights that are part of the warehouse."""
    dt = open_table(warehouse, CATALOG)
    if dt is None:
        return set()
    return {(p["campaign"], p["flight"]) for p in dt.partitions()}


def _sha256(path: Path) -> tuple[str, bytes]:
    data = path.read_bytes()
    return hashlib.sha256(data).hexdigest(), data


def _plans_from_manifest(manifest: Path, campaign_name: str | None) -> list[_FlightPlan]:
    campaign = load_campaign(manifest)
    name = campaign_name or campaign.name
    facts = CampaignFacts.from_campaign(campaign, name)
    site = campaign.site
    stations = {s.id: s.north_offset_deg for s in campaign.stations}
    return [
        _FlightPlan(
            campaign=name,
            flight=flight.id,
            files=dict(flight.files),
            names={
                d: attachment_name(p.relative_to(campaign.root.resolve()).as_posix()) for d, p in flight.files.items()
            },
            stations={d: stations[d] for d in flight.files if d in stations},
            overrides=flight.clock_overrides,
            vehicle=campaign.vehicle,
            origin=(site.lat, site.lon, site.alt),
            facts=facts,
            pattern=flight.pattern,
            notes=flight.notes,
        )
        for flight in campaign.flights
    ]


def _span(result: ReadResult) -> tuple[int, int] | None:
    if result.clock is None:
        return None
    stamps = [t["device_ns"].to_numpy() for t in result.streams.values() if t.num_rows]
    if not stamps:
        return None
    ends = result.clock.to_utc(np.array([min(int(s[0]) for s in stamps), max(int(s[-1]) for s in stamps)]))
    return int(ends[0]), int(ends[1])


def _loose_plans(
    files: list[Path], root: Path | None, campaign: str, known: set[str], warnings: list[str], say: Progress
) -> tuple[list[_FlightPlan], int]:
    """Group loose files (no campaign.toml) into flights by overlapping UTC spans."""
    vehicle = Vehicle(
        name="unknown (no campaign.toml)", mass_kg=1.0, thrust_constant=1e-5, rotor_count=4, spin=(1, 1, -1, -1)
    )
    entries: list[tuple[Path, ReadResult, tuple[int, int] | None, str]] = []
    skipped = 0
    for path in files:
        sha, _ = _sha256(path)
        if sha in known:
            skipped += 1
            continue
        say(f"reading {path.name}")
        try:
            result = read_any(path)
        except UnknownFormatError as err:
            warnings.append(f"not ingested: {err}")
            continue
        entries.append((path, result, _span(result), sha))
    timed = sorted((e for e in entries if e[2] is not None), key=lambda e: e[2][0])  # type: ignore[index]
    groups: list[list[tuple[Path, ReadResult, tuple[int, int] | None, str]]] = []
    group_end = -1
    for entry in timed:
        start, end = entry[2]  # type: ignore[misc]
        if groups and start <= group_end:
            groups[-1].append(entry)
            group_end = max(group_end, end)
        else:
            groups.append([entry])
            group_end = end
    for entry in entries:
        if entry[2] is None:
            groups.append([entry])
            warnings.append(
                f"{entry[0].name} has no absolute time of its own: it is a flight by itself with utc_ns = device_ns; "
                "put it in a campaign.toml with a clock override to align it"
            )
    facts = CampaignFacts(
        name=campaign,
        licence="unspecified",
        description=f"loose files, no {MANIFEST_NAME}",
        site=None,
        vehicle=vehicle,
        stations=(),
        flights={},
        test_flights=(),
        source=LOOSE_SOURCE,
    )
    plans = []
    used_ids: set[str] = set()
    for group in groups:
        first = group[0]
        start = first[2][0] if first[2] else 0
        flight = datetime.fromtimestamp(start / 1e9, UTC).strftime("%Y-%m-%d_%H%M%S") if first[2] else first[0].stem
        while flight in used_ids:
            flight += "_b"
        used_ids.add(flight)
        devices: dict[str, Path] = {}
        cached: dict[str, ReadResult] = {}
        names: dict[str, str] = {}
        for path, result, _, _ in group:
            device = result.report.format.replace("-", "_")
            suffix = 2
            while device in devices:
                device = f"{result.report.format.replace('-', '_')}_{suffix}"
                suffix += 1
            devices[device], cached[device] = path, result
            names[device] = attachment_name(
                path.relative_to(root).as_posix() if root and path.is_relative_to(root) else path.name
            )
        plans.append(
            _FlightPlan(
                campaign=campaign,
                flight=flight,
                files=devices,
                names=names,
                stations={d: 0.0 for d, r in cached.items() if r.report.format == "gill"},
                overrides={},
                vehicle=vehicle,
                origin=None,
                facts=facts,
                pattern="unknown",
                notes="grouped by time overlap",
                cached=cached,
            )
        )
    if plans:
        warnings.append(
            f"no {MANIFEST_NAME}: {sum(len(p.files) for p in plans)} files grouped into {len(plans)} flights by time "
            f"overlap in campaign {campaign!r}; device ids are format names, station north offsets 0 and the position "
            "origin is each flight's first GNSS fix; write a campaign.toml to set them"
        )
    return plans, skipped


def _with_context(table: pa.Table, stream: str, campaign: str, flight: str, source: str) -> pa.Table:
    n = table.num_rows
    context = [pa.array([value] * n, pa.string()) for value in (campaign, flight, source)]
    return pa.Table.from_arrays(context + list(table.columns), schema=stored_schema(stream))


def _position(gnss: pa.Table, origin: tuple[float, float, float]) -> pa.Table:
    fixed = gnss.filter(pc.greater_equal(gnss["fix_type"], _FIX_2D))
    enu = geodetic_to_enu(fixed["lat"].to_numpy(), fixed["lon"].to_numpy(), fixed["alt"].to_numpy(), origin)
    columns = [fixed["utc_ns"], fixed["device_ns"], pa.array(enu[:, 0]), pa.array(enu[:, 1]), pa.array(enu[:, 2])]
    columns += [fixed[name] for name in ("vel_e", "vel_n", "vel_u", "h_acc")]
    return pa.Table.from_arrays(columns, schema=reader_schema("position"))


def _first_fix(devices: Mapping[str, Mapping[str, pa.Table]]) -> tuple[float, float, float] | None:
    best: tuple[int, tuple[float, float, float]] | None = None
    for tables in devices.values():
        gnss = tables.get("gnss")
        if gnss is None:
            continue
        fixed = gnss.filter(pc.greater_equal(gnss["fix_type"], _FIX_2D))
        if fixed.num_rows and (best is None or fixed["utc_ns"][0].as_py() < best[0]):
            best = (
                fixed["utc_ns"][0].as_py(),
                (fixed["lat"][0].as_py(), fixed["lon"][0].as_py(), fixed["alt"][0].as_py()),
            )
    return None if best is None else best[1]


def _on_utc(table: pa.Table, model: ClockModel) -> pa.Table:
    utc = pa.array(model.to_utc(table["device_ns"].to_numpy()), pa.int64())
    return table.set_column(0, table.schema.field("utc_ns"), utc)


def _clock_row(campaign: str, flight: str, estimate: ClockEstimate) -> dict[str, Any]:
    model = estimate.model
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
    }


def _write_json(warehouse: Warehouse, key: str, document: Mapping[str, Any]) -> None:
    path = warehouse.path(key)
    warehouse.fs.create_dir(path.rsplit("/", 1)[0], recursive=True)
    with warehouse.fs.open_output_stream(f"{path}.partial") as out:
        out.write(json.dumps(document, indent=2, sort_keys=True).encode("utf-8"))
    warehouse.fs.move(f"{path}.partial", path)


@dataclass
class _FlightData:
    """A flight ready to commit: reader tables per device, reports, clock estimates, raw files."""

    plan: _FlightPlan
    devices: dict[str, dict[str, pa.Table]]
    reports: dict[str, IngestReport]
    estimates: dict[str, ClockEstimate]
    raw: dict[str, RawFile]


def _commit_flight(warehouse: Warehouse, data: _FlightData, warnings: list[str]) -> dict[str, int]:
    plan = data.plan
    c, f = plan.campaign, plan.flight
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
        table = pa.concat_tables(parts) if parts else stored_schema(stream).empty_table()
        if table.num_rows:
            write_partition(warehouse, stream, table, c, f)
            rows[stream] = table.num_rows
        else:
            delete_flights(warehouse, stream, [(c, f)])
    clock_rows = [_clock_row(c, f, data.estimates[d]) for d in sorted(data.estimates)]
    write_partition(warehouse, CLOCKS, pa.Table.from_pylist(clock_rows, schema=BOOK_SCHEMAS[CLOCKS]), c, f)
    for name in (*rows, CLOCKS):
        dt = open_table(warehouse, name)
        assert dt is not None  # just written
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
    sha, size = write_archive(
        warehouse.fs,
        warehouse.path(key),
        [data.raw[d] for d in sorted(data.raw)],
        on_utc,
        position=positions[pose_device] if pose_device else reader_schema("position").empty_table(),
        pose_attitude=on_utc[attitude_device]["attitude"] if attitude_device else None,
        facts=facts,
        stations=frozenset(plan.stations),
    )
    files_rows.append({"campaign": c, "flight": f, "table": "archive", "path": key, "size_bytes": size, "sha256": sha})
    _write_json(warehouse, warehouse.campaign_key(c), campaign_document)
    write_partition(warehouse, FILES, pa.Table.from_pylist(files_rows, schema=BOOK_SCHEMAS[FILES]), c, f)
    catalog_rows = []
    for device in sorted(data.raw):
        stamps = [t["utc_ns"].to_numpy() for t in on_utc[device].values() if t.num_rows]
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
    write_partition(warehouse, CATALOG, pa.Table.from_pylist(catalog_rows, schema=BOOK_SCHEMAS[CATALOG]), c, f)
    return rows


def _sync(
    plan: _FlightPlan, devices: dict[str, dict[str, pa.Table]], initial: Mapping[str, ClockModel | None], loose: bool
) -> dict[str, ClockEstimate]:
    data = {d: DeviceData(streams=devices[d], clock=initial[d]) for d in devices}
    try:
        return sync_flight(data, vehicle=plan.vehicle, overrides=plan.overrides)
    except ClockSyncError as err:
        if not loose:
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


def _read_flight(
    warehouse: Warehouse, plan: _FlightPlan, loose: bool, say: Progress, warnings: list[str]
) -> _FlightData:
    """Read a flight's raw files and estimate its clocks (nothing is written yet)."""
    devices: dict[str, dict[str, pa.Table]] = {}
    reports: dict[str, IngestReport] = {}
    initial: dict[str, ClockModel | None] = {}
    raw: dict[str, RawFile] = {}
    for device, path in sorted(plan.files.items()):
        say(f"{plan.campaign}/{plan.flight}: reading {plan.names[device]}")
        sha, data = _sha256(path)
        if device in plan.cached:
            result = plan.cached[device]
        elif device in plan.stations:
            result = read_any(path, north_offset_deg=plan.stations[device])
        else:
            result = read_any(path)
        devices[device], reports[device], initial[device] = dict(result.streams), result.report, result.clock
        raw[device] = RawFile(plan.names[device], device, result.report.format, sha, data)
        warnings.extend(f"{plan.names[device]}: {w}" for w in result.report.warnings)
    say(f"{plan.campaign}/{plan.flight}: aligning clocks")
    estimates = _sync(plan, devices, initial, loose)
    return _FlightData(plan, devices, reports, estimates, raw)


def _pooled(flights: list[_FlightData]) -> list[_FlightData]:
    """The flights with each matched device's drift shared across the flights of its campaign."""
    by_campaign: dict[str, list[_FlightData]] = {}
    for data in flights:
        by_campaign.setdefault(data.plan.campaign, []).append(data)
    out: list[_FlightData] = []
    for group in by_campaign.values():
        pooled = pool_drifts({d.plan.flight: d.estimates for d in group})
        out.extend(replace(d, estimates=pooled[d.plan.flight]) for d in group)
    return out


def _repair(warehouse: Warehouse, committed: set[tuple[str, str]], locked: bool) -> list[str]:
    """Delete what killed ingests left of flights that never reached the catalog (see :mod:`windscope.store.check`).

    Archives go first: check accepts an uncommitted archive only while its flight still has uncommitted rows, so
    a repair killed half-way leaves nothing that check would call damage. Files no commit references are only
    deleted under the writer lock: without it they may belong to another writer's commit in progress.
    """
    leftovers = uncommitted_flights(warehouse, committed)
    if locked:
        for key in (*leftover_archives(warehouse, leftovers), *partial_files(warehouse)):
            warehouse.fs.delete_file(warehouse.path(key))
    for name in (*STREAMS, CLOCKS, FILES):
        delete_flights(warehouse, name, leftovers)
    if locked:
        for name in (*STREAMS, CLOCKS, FILES, CATALOG):
            for path in unlogged_files(warehouse, name):
                flight = partition_of(path)
                if flight is not None and flight not in committed:
                    leftovers.add(flight)
                    warehouse.fs.delete_file(f"{warehouse.table_path(name)}/{path}")
    return [f"{c}/{f}" for c, f in sorted(leftovers)]


def _collect(sources: Sequence[Path]) -> tuple[list[Path], list[Path], Path | None]:
    manifests: list[Path] = []
    loose: list[Path] = []
    for source in sources:
        if source.is_dir() and (source / MANIFEST_NAME).is_file():
            manifests.append(source / MANIFEST_NAME)
        elif source.is_file() and source.name == MANIFEST_NAME:
            manifests.append(source)
        elif source.is_dir():
            loose.extend(p for p in sorted(source.rglob("*")) if p.is_file() and not p.name.startswith("."))
        elif source.is_file():
            loose.append(source)
        else:
            raise WarehouseError(f"{source}: no such file or folder to ingest")
    root = sources[0] if len(sources) == 1 and sources[0].is_dir() else None
    return manifests, loose, root


def ingest(
    sources: list[Path],
    warehouse: str,
    *,
    campaign: str | None = None,
    progress: Progress | None = None,
    storage_options: dict[str, str] | None = None,
    lock_wait_s: float = DEFAULT_WAIT_S,
) -> IngestSummary:
    """Archive and normalise raw files into a warehouse; idempotent (CLI: ``windscope ingest SOURCES --warehouse WH``).

    A folder holding ``campaign.toml`` is ingested flight by flight as the manifest says; other files are grouped
    into flights by overlapping time spans (the summary warns). A raw file whose sha256 is in the catalog is
    skipped; a flight with any new file is written again whole. Each flight's clocks are aligned with
    :func:`windscope.ingest.timebase.sync_flight` and recorded in the ``clocks`` table.

    Args:
        sources: campaign folders, loose files, or folders of loose files.
        warehouse: local path or URL of the warehouse (created when missing).
        campaign: campaign name (overrides campaign.toml's; default ``loose`` for loose files).
        progress: called with a short message per file and step.
        storage_options: deltalake storage options for object stores.
        lock_wait_s: how long to wait for another writer to release the warehouse's lock; a second ingest started
            meanwhile then skips the flights the first one committed.

    Returns:
        An :class:`IngestSummary`.

    Raises:
        WarehouseError: a source is missing, or another process still holds the warehouse's lock after
            ``lock_wait_s``.
        ClockSyncError: a device of a flight can be put on UTC neither by its own time nor an override.
    """
    say = progress or (lambda _message: None)
    wh = Warehouse.at(warehouse, storage_options)
    manifests, loose_files, root = _collect([Path(s) for s in sources])
    warnings: list[str] = []
    with writer_lock(wh, wait_s=lock_wait_s, on_wait=say) as locked:
        if not locked:
            warnings.append("object-store warehouse: no writer lock; do not run two ingests into it at once")
        committed = committed_flights(wh)
        repaired = _repair(wh, committed, locked)
        catalog = read_table(wh, CATALOG)
        known = set(catalog["sha256"].to_pylist())
        plans: list[tuple[_FlightPlan, bool]] = []
        skipped_files = 0
        for manifest in manifests:
            plans.extend((p, False) for p in _plans_from_manifest(manifest, campaign))
        if loose_files:
            loose_plans, skipped = _loose_plans(loose_files, root, campaign or LOOSE_CAMPAIGN, known, warnings, say)
            plans.extend((p, True) for p in loose_plans)
            skipped_files += skipped
        ingested, skipped_flights = [], []
        pending: list[_FlightData] = []
        rows: dict[str, int] = {}
        files_ingested = 0
        for plan, is_loose in plans:
            hashes = {d: _sha256(p)[0] for d, p in plan.files.items()}
            if not is_loose and all(h in known for h in hashes.values()):
                say(f"{plan.campaign}/{plan.flight}: already in the warehouse")
                skipped_flights.append(f"{plan.campaign}/{plan.flight}")
                skipped_files += len(hashes)
                continue
            pending.append(_read_flight(wh, plan, is_loose, say, warnings))
            files_ingested += len(hashes)
            known |= set(hashes.values())
        # Clock drifts are device properties: share them across the campaign's flights, the committed ones too, so
        # that a campaign ingested in several runs (or resumed after a crash) gets the clocks of a single run.
        campaigns = {data.plan.campaign for data in pending}
        rewriting = {(data.plan.campaign, data.plan.flight) for data in pending}
        neighbours = sorted(cf for cf in committed - rewriting if cf[0] in campaigns)
        stored, stored_rows = _load_stored(wh, neighbours, say)
        for data in _pooled(pending + stored):
            key = (data.plan.campaign, data.plan.flight)
            if key in stored_rows:
                if not _unchanged(data, stored_rows):
                    say(f"{key[0]}/{key[1]}: rewriting utc_ns (drifts pooled with this run's flights)")
                    warnings.append(f"{key[0]}/{key[1]}: clock drifts re-pooled with the new flights; utc_ns rewritten")
                    _commit_flight(wh, data, [])
                continue
            for estimate in data.estimates.values():
                warnings.extend(
                    f"{data.plan.campaign}/{data.plan.flight}/{estimate.device}: {w}" for w in estimate.warnings
                )
            say(f"{data.plan.campaign}/{data.plan.flight}: writing")
            for stream, n in _commit_flight(wh, data, warnings).items():
                rows[stream] = rows.get(stream, 0) + n
            ingested.append(f"{data.plan.campaign}/{data.plan.flight}")
    return IngestSummary(
        warehouse=wh.uri,
        flights_ingested=tuple(ingested),
        flights_skipped=tuple(skipped_flights),
        files_ingested=files_ingested,
        files_skipped=skipped_files,
        rows=dict(sorted(rows.items())),
        repaired=tuple(repaired),
        warnings=tuple(warnings),
    )


def _stored_flight(
    wh: Warehouse, campaign: str, flight: str, catalog_rows: list[dict[str, Any]], clock_rows: dict[str, dict[str, Any]]
) -> _FlightData:
    """A committed flight rebuilt from the warehouse: reader tables, reports, raw bytes from the archive."""
    facts = campaign_facts(wh, campaign)
    flight_facts = facts.flights.get(flight, FlightFacts(pattern="", notes=""))
    station_offsets = {s.id: s.north_offset_deg for s in facts.stations}
    devices: dict[str, dict[str, pa.Table]] = {row["device"]: {} for row in catalog_rows}
    for stream in _DATA_STREAMS:
        table = read_table(wh, stream, flights=[(campaign, flight)])
        for device, streams in devices.items():
            part = table.filter(pc.equal(table["source"], device))
            if part.num_rows:
                streams[stream] = part.drop_columns(["campaign", "flight", "source"]).cast(reader_schema(stream))
    attachments = {}
    for name, data, _ in read_attachments(wh.fs, wh.path(wh.archive_key(campaign, flight))):
        attachments[name] = data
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
    plan = _FlightPlan(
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
    )
    initial = {
        d: None if clock_rows.get(d, {}).get("initial") is None else ClockModel(**json.loads(clock_rows[d]["initial"]))
        for d in devices
    }
    loose = not facts.from_manifest
    estimates = _sync(plan, devices, initial, loose)
    return _FlightData(plan, devices, reports, estimates, raw)


def _load_stored(
    wh: Warehouse, flights: Sequence[tuple[str, str]], say: Progress
) -> tuple[list[_FlightData], dict[tuple[str, str], dict[str, dict[str, Any]]]]:
    """Committed flights rebuilt from the warehouse, with the ``clocks`` rows they were written with."""
    catalog_rows = read_table(wh, CATALOG, flights=flights).to_pylist()
    clocks = read_table(wh, CLOCKS, flights=flights).to_pylist()
    loaded: list[_FlightData] = []
    stored_rows: dict[tuple[str, str], dict[str, dict[str, Any]]] = {}
    for campaign, flight in sorted(flights):
        say(f"{campaign}/{flight}: aligning clocks")
        rows = [r for r in catalog_rows if (r["campaign"], r["flight"]) == (campaign, flight)]
        stored = {r["device"]: r for r in clocks if (r["campaign"], r["flight"]) == (campaign, flight)}
        stored_rows[(campaign, flight)] = stored
        loaded.append(_stored_flight(wh, campaign, flight, rows, stored))
    return loaded, stored_rows


def _unchanged(data: _FlightData, stored_rows: Mapping[tuple[str, str], Mapping[str, dict[str, Any]]]) -> bool:
    campaign, flight = data.plan.campaign, data.plan.flight
    fresh = {d: _clock_row(campaign, flight, e) for d, e in data.estimates.items()}
    return fresh == stored_rows[(campaign, flight)]


def resync(
    warehouse: str,
    *,
    progress: Progress | None = None,
    storage_options: dict[str, str] | None = None,
    lock_wait_s: float = DEFAULT_WAIT_S,
) -> dict[str, dict[str, dict[str, Any]]]:
    """Re-estimate every committed flight's clocks from the stored tables (CLI: ``windscope sync --warehouse WH``).

    Flights whose clock models change get their ``clocks`` rows replaced and the ``utc_ns`` of their stream
    tables (and their archive channels) rewritten from ``device_ns``, which is never altered; flights whose
    models are unchanged are not written, so a resync of a synchronised warehouse adds no Delta versions.

    Args:
        warehouse: local path or URL of the warehouse.
        progress: called with a short message per flight and step.
        storage_options: deltalake storage options for object stores.
        lock_wait_s: how long to wait for another writer to release the warehouse's lock.

    Returns:
        ``{flight: {device: ClockEstimate.to_dict()}}`` (the ``windscope sync --json`` shape).

    Raises:
        WarehouseError: no warehouse there, or another writer still holds its lock after ``lock_wait_s``.
    """

    say = progress or (lambda _message: None)
    wh = open_warehouse(warehouse, storage_options)
    out: dict[str, dict[str, dict[str, Any]]] = {}
    with writer_lock(wh, wait_s=lock_wait_s, on_wait=say):
        flights, stored_rows = _load_stored(wh, sorted(committed_flights(wh)), say)
        for data in _pooled(flights):
            campaign, flight = data.plan.campaign, data.plan.flight
            out[flight] = {d: e.to_dict() for d, e in sorted(data.estimates.items())}
            if not _unchanged(data, stored_rows):
                say(f"{campaign}/{flight}: rewriting utc_ns")
                _commit_flight(wh, data, [])
    return out
