"""Integrity check of a warehouse: every recorded file re-hashed, and nothing missing, orphaned or altered.

Delta does not checksum its data files, so ingest records the sha256 of every data file it commits (and of each
flight's archive) in the ``files`` table. ``check`` re-hashes them all (at the table versions the last catalog
commit vouches for, which is what readers read), re-hashes every attachment of every archive
against the catalog's sha256 of that raw file, and sorts what it finds into two lists.

**Problems** (damage to committed data: ``ok`` is False, the CLI exits 1):

- *missing*: a file the Delta log (or the catalog) refers to is gone;
- *altered*: its bytes no longer have the recorded sha256;
- *unrecorded*: a live data file of a committed flight with no recorded checksum;
- *orphaned*: a file in a table or archive folder that no Delta commit, no catalog flight and no interrupted
  write accounts for (something put there by hand, or a write of a committed flight that was interrupted).

**Leftovers** (what a killed ingest leaves of flights that never reached the catalog: ``ok`` stays True, they are
listed in ``leftovers``, and the next ``windscope ingest`` deletes them before it writes anything):

- *uncommitted* rows: partitions of a flight that is not in the catalog (the catalog rows are the commit point);
- data files no commit added, inside the ``campaign=/flight=`` folder of a flight not in the catalog (a Delta write
  killed before its commit), in any table including ``catalog`` and ``files``;
- ``*.partial`` files under ``archive/`` and ``campaigns/`` (an archive or campaign-facts write killed before its
  rename);
- the archive of a flight that is not in the catalog but has uncommitted rows (ingest writes the archive after the
  tables and before the catalog);
- a warehouse holding only the lock file and such leftovers, with no catalog yet (its first ingest was killed);
- *interrupted rewrite*: a committed flight's new version written beside the old one and killed before the
  catalog commit that switches to it (table versions after the one the catalog vouches for, which readers and
  check keep using, and a ``<flight>.mcap.next`` archive), or killed between that commit and the archive's rename
  (the ``.next`` archive is then the one verified); data files a killed write left in the folders of a flight whose
  rewrite marker (``rewrites/<campaign>/<flight>.json``) is present. The next ingest rolls the first back and
  completes the second (see :mod:`windscope.store.commit`).

The rule follows from the write order (data before commit, every table before the catalog, temporary names before
renames): a kill can add files and uncommitted rows, never remove or change a committed file, so anything a
reader of committed flights would see and that does not verify is a problem.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from typing import Any

from windscope.errors import WarehouseError
from windscope.schemas.streams import STREAMS
from windscope.store.archive import read_attachments
from windscope.store.catalog import open_warehouse
from windscope.store.commit import (
    NEXT_SUFFIX,
    files_under,
    interrupted_rewrites,
    leftover_archives,
    partial_files,
    pending_archives,
    rewrites_in_progress,
    uncommitted_flights,
)
from windscope.store.layout import CATALOG, CLOCKS, FILES, Warehouse
from windscope.store.tables import (
    committed_versions,
    file_sha256,
    open_committed,
    open_table,
    partition_files,
    partition_of,
    read_table,
    unlogged_files,
)

__all__ = ["CheckResult", "check"]


@dataclass(frozen=True)
class CheckResult:
    """The outcome of :func:`check`: ``ok`` when ``problems`` is empty; ``files`` counts files hashed.

    ``leftovers`` lists what interrupted ingests left of uncommitted flights (see the module docstring): harmless,
    and removed by the next ingest.
    """

    ok: bool
    problems: tuple[str, ...]
    files: int
    leftovers: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (``windscope check --json``)."""
        return {"ok": self.ok, "problems": list(self.problems), "files": self.files, "leftovers": list(self.leftovers)}


def _unlogged(
    wh: Warehouse,
    name: str,
    committed: set[tuple[str, str]],
    rewriting: set[tuple[str, str]],
    problems: list[str],
    leftovers: list[str],
) -> None:
    for path in unlogged_files(wh, name):
        flight = partition_of(path)
        where = f"{wh.table_path(name)}/{path}"
        if flight is not None and flight not in committed:
            leftovers.append(
                f"uncommitted: {where} is a data file of {flight[0]}/{flight[1]} from a write killed before its "
                "commit; the next `windscope ingest` into this warehouse removes it"
            )
        elif flight is not None and flight in rewriting:
            leftovers.append(
                f"interrupted rewrite: {where} is a data file of the rewrite of {flight[0]}/{flight[1]} killed "
                "before its commit; the next `windscope ingest` into this warehouse removes it"
            )
        else:
            problems.append(f"orphaned: {where} is in no commit of table {name}; delete it")


def _check_table(
    wh: Warehouse,
    name: str,
    recorded: dict[tuple[str, str], str],
    committed: set[tuple[str, str]],
    problems: list[str],
    leftovers: list[str],
    versions: dict[str, int] | None,
) -> int:
    latest = open_table(wh, name)
    if latest is None:
        return 0
    uncommitted = {(p["campaign"], p["flight"]) for p in latest.partitions()} - committed
    # Committed flights are verified as readers see them: at the version the last catalog commit vouches for.
    dt = open_committed(wh, name, versions)
    hashed = 0
    for entry in partition_files(dt).to_pylist() if dt is not None else []:
        where = f"{wh.table_path(name)}/{entry['path']}"
        flight = (entry["campaign"], entry["flight"])
        if flight not in committed:
            continue
        expected = recorded.get((name, entry["path"]))
        try:
            sha, _ = file_sha256(wh, where)
        except (FileNotFoundError, OSError):
            problems.append(f"missing: {where} (referenced by the Delta log of {name}); re-ingest flight {flight[1]}")
            continue
        hashed += 1
        if expected is None:
            problems.append(f"unrecorded: {where} has no recorded sha256; re-ingest flight {flight[1]}")
        elif sha != expected:
            problems.append(f"altered: {where} sha256 {sha[:12]}... differs from the recorded {expected[:12]}...")
    leftovers.extend(
        f"uncommitted: table {name} holds rows of {c}/{f}, which never reached the catalog (an interrupted "
        "ingest); the next `windscope ingest` into this warehouse removes them"
        for c, f in sorted(uncommitted)
    )
    return hashed


def _check_archives(
    wh: Warehouse,
    recorded: dict[tuple[str, str], str],
    catalog_rows: list[dict[str, Any]],
    problems: list[str],
    leftovers: list[str],
) -> int:
    hashed = 0
    raw_sha = {(r["campaign"], r["flight"], r["path"]): r["sha256"] for r in catalog_rows}
    flights = sorted({(r["campaign"], r["flight"]) for r in catalog_rows})
    expected_keys = {wh.archive_key(c, f) for c, f in flights}
    pending = set(pending_archives(wh))
    renames: set[str] = set()
    for campaign, flight in flights:
        key = wh.archive_key(campaign, flight)
        where = wh.path(key)
        if f"{key}{NEXT_SUFFIX}" in pending:
            # A rewrite killed after its catalog commit and before its rename: the catalog vouches for the new one.
            sha, _ = file_sha256(wh, wh.path(f"{key}{NEXT_SUFFIX}"))
            if recorded.get(("archive", key)) == sha:
                renames.add(f"{key}{NEXT_SUFFIX}")
                where = wh.path(f"{key}{NEXT_SUFFIX}")
        try:
            sha, _ = file_sha256(wh, where)
        except (FileNotFoundError, OSError):
            problems.append(f"missing: archive {where} of flight {campaign}/{flight}; re-ingest the flight")
            continue
        hashed += 1
        if recorded.get(("archive", key)) not in (None, sha):
            problems.append(f"altered: archive {where} sha256 {sha[:12]}... differs from the recorded one")
        wanted = {p: s for (c, f, p), s in raw_sha.items() if (c, f) == (campaign, flight)}
        try:
            attachments = list(read_attachments(wh.fs, where))
        except WarehouseError as err:
            problems.append(f"altered: {err}")
            continue
        for name, data, _metadata in attachments:
            hashed += 1
            actual = hashlib.sha256(data).hexdigest()
            if name not in wanted:
                problems.append(f"orphaned: attachment {name!r} of {where} is not in the catalog")
            elif actual != wanted.pop(name):
                problems.append(f"altered: attachment {name!r} of {where} no longer has its catalog sha256")
        problems.extend(f"missing: raw file {name!r} is not attached to {where}" for name in sorted(wanted))
    interrupted = set(leftover_archives(wh, uncommitted_flights(wh, set(flights)))) | set(partial_files(wh))
    interrupted |= pending - renames
    leftovers.extend(
        f"uncommitted: {wh.path(key)} was being written by an interrupted ingest; the next `windscope ingest` into "
        "this warehouse removes it"
        for key in sorted(interrupted)
    )
    leftovers.extend(
        f"interrupted rewrite: {wh.path(key)} is the committed archive of its flight, not yet renamed into place; "
        "the next `windscope ingest` into this warehouse renames it"
        for key in sorted(renames)
    )
    interrupted |= renames
    archive_root = wh.path("archive")
    accounted = {k.removeprefix("archive/") for k in expected_keys | interrupted}
    problems.extend(
        f"orphaned: {archive_root}/{path} belongs to no flight in the catalog; delete it"
        for path in sorted(files_under(wh.fs, archive_root) - accounted)
    )
    return hashed


def check(warehouse: str | Warehouse, storage_options: dict[str, str] | None = None) -> CheckResult:
    """Verify every table data file and archive attachment (CLI: ``windscope check --warehouse WH``).

    The CLI exits 1 and lists the problems when there are any; leftovers of interrupted ingests do not fail it.

    Returns:
        A :class:`CheckResult` listing every problem found (empty when the warehouse is intact).

    Raises:
        WarehouseError: no warehouse at that location (a folder holding the lock file of a first ingest that was
            killed before any flight reached the catalog is a warehouse: it passes, with leftovers).
    """
    wh = warehouse if isinstance(warehouse, Warehouse) else Warehouse.at(warehouse, storage_options)
    first_ingest_killed = wh.is_local and os.path.isfile(wh.lock_path) and open_table(wh, CATALOG) is None
    if not first_ingest_killed:
        open_warehouse(wh)
    catalog_rows = read_table(wh, CATALOG).to_pylist()
    committed = {(r["campaign"], r["flight"]) for r in catalog_rows}
    recorded = {(r["table"], r["path"]): r["sha256"] for r in read_table(wh, FILES).to_pylist()}
    problems: list[str] = []
    leftovers: list[str] = []
    if first_ingest_killed:
        leftovers.append(f"{wh.uri}: no flight committed yet (the first ingest into it was interrupted)")
    versions = committed_versions(wh)
    leftovers.extend(
        f"interrupted rewrite: table {name} changed committed flights after the last catalog commit (version "
        f"{version} is the committed one, and what readers see); the next `windscope ingest` restores it"
        for name, version in sorted(interrupted_rewrites(wh, committed).items())
    )
    hashed = sum(
        _check_table(wh, name, recorded, committed, problems, leftovers, versions) for name in (*STREAMS, CLOCKS)
    )
    rewriting = rewrites_in_progress(wh)
    leftovers.extend(
        f"interrupted rewrite: {wh.path(key)} marks a rewrite of {c}/{f} that did not complete; the next "
        "`windscope ingest` into this warehouse completes or undoes it"
        for (c, f), key in sorted(rewriting.items())
    )
    for name in (*STREAMS, CLOCKS, FILES, CATALOG):
        _unlogged(wh, name, committed, set(rewriting), problems, leftovers)
    hashed += _check_archives(wh, recorded, catalog_rows, problems, leftovers)
    return CheckResult(ok=not problems, problems=tuple(problems), files=hashed, leftovers=tuple(leftovers))
