"""Ingest, the pipeline command: raw files in, committed flights out (CLI: ``windscope ingest``, ``windscope sync``).

*Ingest* here is the whole command, and only orchestrates its steps, each in its own module:

1. **plan** (:mod:`windscope.store.plan`): which flights the sources hold, from ``campaign.toml`` or loose files;
2. **read** (:func:`windscope.store.commit.read_flight`): decode each new flight's raw files with the format
   readers of the :mod:`windscope.ingest` package and estimate its clocks on its own, then set its tables and raw
   bytes aside on local disk (:class:`windscope.store.spill.Spill`), keeping only its clock evidence in memory;
3. **pool** (:func:`windscope.store.commit.pool`): share each device's drift over its campaign, with the
   committed flights taking part through their ``clocks`` rows only;
4. **commit** (:func:`windscope.store.commit.commit_flight`): take each flight back and write it, making it
   visible in one catalog commit; a committed flight whose pooled drift moved by more than its uncertainty is
   rewritten the same crash-atomic way.

Ingest streams: one flight at a time is in memory, so its peak memory is bounded by the largest flight, not by the
campaign. The order of the writes, and so what a killed ingest leaves, is that of an ingest that held every flight.

Anything a killed writer left is repaired first (:func:`windscope.store.commit.repair`).

While an ingest or a resync runs, pyarrow allocates from the C library's malloc (:func:`_memory_returned`), glibc's
malloc maps blocks of 1 MiB and more on their own (and keeps doing so after it), and the jemalloc of deltalake and
polars hands freed pages back at once (:data:`windscope.JEMALLOC_CONF`): the allocators' defaults keep what every
flight freed resident, which added tens of MB to the peak (benchmarks/RESULTS.md).
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import pyarrow as pa

from windscope.ingest.clock import ClockModel
from windscope.schemas.book import CATALOG, CLOCKS
from windscope.store.catalog import committed_flights, open_warehouse
from windscope.store.commit import (
    FlightData,
    clock_row,
    commit_flight,
    pool,
    read_flight,
    reestimate,
    repair,
    stored_flight,
)
from windscope.store.layout import Warehouse
from windscope.store.lock import DEFAULT_WAIT_S, writer_lock
from windscope.store.plan import (
    LOOSE_CAMPAIGN,
    FlightPlan,
    Progress,
    collect_sources,
    load_raw,
    loose_plans,
    manifest_plans,
)
from windscope.store.spill import spill_folder
from windscope.store.tables import open_table, read_table

__all__ = ["IngestSummary", "ingest", "resync"]

#: Arrow's own setting of its default allocator; when the user sets it, ingest leaves the allocator alone.
_ARROW_POOL_VARIABLE = "ARROW_DEFAULT_MEMORY_POOL"
#: glibc's own setting of the size from which malloc maps a block by itself; when the user sets it, ingest keeps it.
_MMAP_THRESHOLD_VARIABLE = "MALLOC_MMAP_THRESHOLD_"
_M_MMAP_THRESHOLD = -3  # mallopt's parameter number for it (glibc's malloc.h)
#: Blocks from this size on are mapped on their own, and so given back to the system as soon as they are freed.
_MMAP_THRESHOLD_BYTES = 1 << 20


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


def _large_blocks_mapped() -> None:
    """glibc's malloc maps every block of :data:`_MMAP_THRESHOLD_BYTES` or more on its own from now on.

    By default glibc raises that threshold to the size of each mapped block that is freed (up to 32 MiB), so from
    the first flight on every column buffer and raw file came from the heap, where the holes they left kept freed
    pages resident: the default campaign's peak RSS crept up by about 6 MB over its commits (benchmarks/RESULTS.md,
    issue 12 item 7). A fixed threshold turns that adjustment off for the rest of the process (glibc has no way to
    turn it on again); blocks under 1 MiB are served as before. Other C libraries are left alone.
    """
    if os.environ.get(_MMAP_THRESHOLD_VARIABLE) is not None:
        return
    try:
        os.confstr("CS_GNU_LIBC_VERSION")  # raises on a C library other than glibc
        mallopt = ctypes.CDLL(None).mallopt
    except (ValueError, OSError, AttributeError):
        return
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_BYTES)


@contextmanager
def _memory_returned() -> Iterator[None]:
    """pyarrow's allocations go to the C library's malloc while the block runs, then to its previous pool again.

    pyarrow's default pool (mimalloc) keeps the pages an ingest frees flight after flight; glibc's malloc gives
    large blocks back as they are freed (:func:`_large_blocks_mapped`). Buffers allocated before keep their own
    pool, so switching is safe; the values written do not depend on the allocator.
    """
    _large_blocks_mapped()
    if os.environ.get(_ARROW_POOL_VARIABLE):
        yield
        return
    previous = pa.default_memory_pool()
    pa.set_memory_pool(pa.system_memory_pool())
    try:
        yield
    finally:
        pa.set_memory_pool(previous)


def _stored(
    wh: Warehouse, flights: list[tuple[str, str]], say: Progress
) -> Iterator[tuple[FlightData, dict[str, ClockModel | None]]]:
    """Committed flights rebuilt from the warehouse as they were written, each with its devices' initial clocks.

    One at a time: each flight is loaded when the caller asks for the next.
    """
    catalog_rows = read_table(wh, CATALOG, flights=flights).to_pylist()
    clock_rows = read_table(wh, CLOCKS, flights=flights).to_pylist()
    for campaign, flight in flights:
        say(f"{campaign}/{flight}: loading the committed flight")
        rows = [r for r in catalog_rows if (r["campaign"], r["flight"]) == (campaign, flight)]
        clocks = {r["device"]: r for r in clock_rows if (r["campaign"], r["flight"]) == (campaign, flight)}
        yield stored_flight(wh, campaign, flight, rows, clocks)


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
    :func:`windscope.ingest.timebase.sync_flight`, its drifts pooled over its campaign, and both the flight's own
    estimate and the pooled model are recorded in the ``clocks`` table. Committed flights are never read again,
    except one whose pooled drift moves by more than its uncertainty: it is rewritten, crash-atomically.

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
        WarehouseError: a source is missing, the warehouse was written with an incompatible schema version, or
            another process still holds the warehouse's lock after ``lock_wait_s``.
        ClockSyncError: a device of a flight can be put on UTC neither by its own time nor an override.
    """
    say = progress or (lambda _message: None)
    wh = Warehouse.at(warehouse, storage_options)
    sources_found = collect_sources([Path(s) for s in sources])
    warnings: list[str] = []
    with _memory_returned(), writer_lock(wh, wait_s=lock_wait_s, on_wait=say) as locked, spill_folder() as spill:
        if not locked:
            warnings.append("object-store warehouse: no writer lock; do not run two ingests into it at once")
        if open_table(wh, CATALOG) is not None:
            open_warehouse(wh)  # refuses a warehouse of another schema version before anything is written
        committed = committed_flights(wh)
        repaired = repair(wh, committed, locked)
        known = set(read_table(wh, CATALOG)["sha256"].to_pylist())
        plans: list[FlightPlan] = []
        skipped_files = 0
        for manifest in sources_found.manifests:
            plans.extend(manifest_plans(manifest, campaign))
        if sources_found.loose:
            found, skipped = loose_plans(
                sources_found.loose, sources_found.root, campaign or LOOSE_CAMPAIGN, known, warnings, say
            )
            plans.extend(found)
            skipped_files += skipped
        ingested, skipped_flights = [], []
        pending: list[FlightData] = []
        rows: dict[str, int] = {}
        files_ingested = 0
        for plan in plans:
            if not plan.loose:
                plan.raw = {device: load_raw(path) for device, path in plan.files.items()}
                if all(raw.sha256 in known for raw in plan.raw.values()):
                    say(f"{plan.label}: already in the warehouse")
                    skipped_flights.append(plan.label)
                    skipped_files += len(plan.raw)
                    plan.raw = {}
                    continue
            data = read_flight(plan, say, warnings)
            files_ingested += len(plan.files)
            known |= {raw.sha256 for raw in data.raw.values()}
            plan.raw, plan.decoded = {}, {}  # the flight holds them now, until it is set aside
            pending.append(spill.put(data))
            del data  # before the next flight is read
        pooling = pool(pending, read_table(wh, CLOCKS, flights=sorted(committed)).to_pylist())
        warnings.extend(
            f"{c}/{f}: its clocks rows predate per-flight clock evidence, so its drifts are not pooled with the new "
            "flights; run `windscope sync` once to record it"
            for c, f in pooling.without_evidence
            if any(data.plan.campaign == c for data in pending)
        )
        # Rewrites first: killed after them, the next ingest pools the same flights again and finds them settled.
        for data, _ in _stored(wh, sorted(pooling.rewrites), say):
            estimates, own = pooling.rewrites[data.plan.key]
            say(f"{data.plan.label}: rewriting utc_ns (drifts pooled with this run's flights)")
            warnings.append(f"{data.plan.label}: clock drifts re-pooled with the new flights; utc_ns rewritten")
            commit_flight(wh, replace(data, estimates=estimates, own=own), [], committed=True)
            del data  # before the next flight is loaded
        for pooled in pooling.flights:
            for estimate in pooled.estimates.values():
                warnings.extend(f"{pooled.plan.label}/{estimate.device}: {w}" for w in estimate.warnings)
            say(f"{pooled.plan.label}: writing")
            data = spill.take(pooled)
            for stream, n in commit_flight(wh, data, warnings, committed=data.plan.key in committed).items():
                rows[stream] = rows.get(stream, 0) + n
            del data  # before the next flight is taken back
            ingested.append(pooled.plan.label)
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


def resync(
    warehouse: str,
    *,
    progress: Progress | None = None,
    storage_options: dict[str, str] | None = None,
    lock_wait_s: float = DEFAULT_WAIT_S,
) -> dict[str, dict[str, dict[str, Any]]]:
    """Re-estimate every committed flight's clocks from the stored tables (CLI: ``windscope sync --warehouse WH``).

    Flights whose ``clocks`` rows change get them replaced and the ``utc_ns`` of their stream tables (and their
    archive channels) rewritten from ``device_ns``, which is never altered, crash-atomically as in
    :func:`ingest`; flights whose rows are unchanged are not written, so a resync of a synchronised warehouse adds
    no Delta versions. Flights are loaded one at a time and set aside until their drifts are pooled, as in
    :func:`ingest`.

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
    with _memory_returned(), writer_lock(wh, wait_s=lock_wait_s, on_wait=say) as locked, spill_folder() as spill:
        committed = committed_flights(wh)
        repair(wh, committed, locked)
        written = {}
        fresh = []
        for data, initial in _stored(wh, sorted(committed), say):
            written[data.plan.key] = {d: clock_row(*data.plan.key, e, data.own[d]) for d, e in data.estimates.items()}
            say(f"{data.plan.label}: aligning clocks")
            fresh.append(spill.put(reestimate(data, initial)))
            del data  # before the next flight is loaded
        for pooled in pool(fresh, []).flights:
            out[pooled.plan.flight] = {d: e.to_dict() for d, e in sorted(pooled.estimates.items())}
            rows = {d: clock_row(*pooled.plan.key, e, pooled.own[d]) for d, e in pooled.estimates.items()}
            if rows != written[pooled.plan.key]:
                say(f"{pooled.plan.label}: rewriting utc_ns")
                commit_flight(wh, spill.take(pooled), [], committed=True)
    return out
