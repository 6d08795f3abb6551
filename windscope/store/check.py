"""Integrity check of a warehouse: every recorded file re-hashed, and nothing missing, orphaned or altered.

Delta does not checksum its data files, so ingest records the sha256 of every data file it commits (and of each
flight's archive) in the ``files`` table. ``check`` re-hashes them all, re-hashes every attachment of every archive
against the catalog's sha256 of that raw file, and lists:

- *missing*: a file the Delta log (or the catalog) refers to is gone;
- *altered*: its bytes no longer have the recorded sha256;
- *unrecorded*: a live data file with no recorded checksum;
- *uncommitted*: rows of a flight that never reached the catalog (a crashed ingest; the next ingest removes them);
- *orphaned*: a file in a table or archive folder that no Delta commit and no catalog flight accounts for.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Any
from urllib.parse import unquote

import pyarrow.fs as pafs

from windscope.errors import WarehouseError
from windscope.schemas.streams import STREAMS
from windscope.store.archive import read_attachments
from windscope.store.catalog import open_warehouse
from windscope.store.layout import CATALOG, CLOCKS, FILES, Warehouse
from windscope.store.tables import file_sha256, open_table, partition_files, read_table

__all__ = ["CheckResult", "check"]

_LOG = "_delta_log"


@dataclass(frozen=True)
class CheckResult:
    """The outcome of :func:`check`: ``ok`` when ``problems`` is empty; ``files`` counts files hashed."""

    ok: bool
    problems: tuple[str, ...]
    files: int

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (``windscope check --json``)."""
        return {"ok": self.ok, "problems": list(self.problems), "files": self.files}


def _listing(fs: pafs.FileSystem, root: str) -> set[str]:
    """Files under ``root`` (relative paths), outside the Delta log and without temporary files."""
    try:
        infos = fs.get_file_info(pafs.FileSelector(root, recursive=True, allow_not_found=True))
    except OSError:
        return set()
    out = set()
    for info in infos:
        if info.type == pafs.FileType.File:
            relative = info.path[len(root) + 1 :]
            if not relative.startswith(_LOG + "/"):
                out.add(relative)
    return out


def _logged_paths(wh: Warehouse, name: str) -> set[str]:
    """Every data file any commit of the table ever added (commit files stay; we never clean the log)."""
    log = f"{wh.table_path(name)}/{_LOG}"
    paths = set()
    for info in wh.fs.get_file_info(pafs.FileSelector(log, allow_not_found=True)):
        if info.type != pafs.FileType.File or not info.path.endswith(".json"):
            continue
        with wh.fs.open_input_stream(info.path) as handle:
            for line in handle.read().decode("utf-8").splitlines():
                action = json.loads(line) if line.strip() else {}
                if "add" in action:
                    paths.add(unquote(action["add"]["path"]))
    return paths


def _check_table(
    wh: Warehouse, name: str, recorded: dict[tuple[str, str], str], committed: set[tuple[str, str]], problems: list[str]
) -> int:
    dt = open_table(wh, name)
    if dt is None:
        return 0
    hashed = 0
    uncommitted: set[tuple[str, str]] = set()
    for entry in partition_files(dt).to_pylist():
        where = f"{wh.table_path(name)}/{entry['path']}"
        flight = (entry["campaign"], entry["flight"])
        if flight not in committed:
            uncommitted.add(flight)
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
    problems.extend(
        f"uncommitted: table {name} holds rows of {c}/{f}, which never reached the catalog (an interrupted "
        "ingest); the next `windscope ingest` into this warehouse removes them"
        for c, f in sorted(uncommitted)
    )
    logged = _logged_paths(wh, name)
    problems.extend(
        f"orphaned: {wh.table_path(name)}/{path} is in no commit of table {name}; delete it"
        for path in sorted(_listing(wh.fs, wh.table_path(name)) - logged)
    )
    return hashed


def _check_archives(
    wh: Warehouse, recorded: dict[tuple[str, str], str], catalog_rows: list[dict[str, Any]], problems: list[str]
) -> int:
    hashed = 0
    raw_sha = {(r["campaign"], r["flight"], r["path"]): r["sha256"] for r in catalog_rows}
    flights = sorted({(r["campaign"], r["flight"]) for r in catalog_rows})
    expected_keys = {wh.archive_key(c, f) for c, f in flights}
    for campaign, flight in flights:
        key = wh.archive_key(campaign, flight)
        where = wh.path(key)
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
    archive_root = wh.path("archive")
    problems.extend(
        f"orphaned: {archive_root}/{path} belongs to no flight in the catalog; delete it"
        for path in sorted(_listing(wh.fs, archive_root) - {k.removeprefix("archive/") for k in expected_keys})
    )
    return hashed


def check(warehouse: str | Warehouse, storage_options: dict[str, str] | None = None) -> CheckResult:
    """Verify every table data file and archive attachment (CLI: ``windscope check --warehouse WH``).

    The CLI exits 1 and lists the problems when there are any.


    Returns:
        A :class:`CheckResult` listing every problem found (empty when the warehouse is intact).

    Raises:
        WarehouseError: no warehouse at that location.
    """
    wh = open_warehouse(warehouse, storage_options)
    catalog_rows = read_table(wh, CATALOG).to_pylist()
    committed = {(r["campaign"], r["flight"]) for r in catalog_rows}
    recorded = {(r["table"], r["path"]): r["sha256"] for r in read_table(wh, FILES).to_pylist()}
    problems: list[str] = []
    hashed = sum(_check_table(wh, name, recorded, committed, problems) for name in (*STREAMS, CLOCKS))
    hashed += _check_archives(wh, recorded, catalog_rows, problems)
    return CheckResult(ok=not problems, problems=tuple(problems), files=hashed)
