"""Integrity check of a warehouse: every byte of every file verified, and nothing missing, orphaned or altered.

Two passes:

1. **Seals** (:mod:`windscope.store.seal`). Every writer seals the files it adds; ``check`` replays the chain of
   seals and re-hashes every file of the warehouse against it: tables (catalog and ``files`` included), views,
   ``predictions``, Delta logs and checkpoints, campaign facts and archives. Any byte changed in any of them, in a
   seal, or a seal removed from the chain is found; the problems are sorted by path, so the first names the first
   file that differs.
2. **Meaning.** The Delta logs, the catalog and the archives must agree: every data file the committed table
   versions use exists, every attachment of an archive has its catalog sha256 and every catalog file is attached,
   no file in a table or archive folder is unaccounted for. Damage that makes a file unreadable is reported as one
   problem line, never as a traceback.

**Problems** (``ok`` is False, the CLI exits 1): *altered* (bytes differ from the seal), *missing* (a sealed file,
or one a committed Delta version uses, is gone), *unsealed* (a file no seal covers that no interrupted write
explains), *orphaned* (a file no commit, flight or interrupted write accounts for), *unreadable*, and a damaged
seal chain.

**Leftovers** (what a killed ingest leaves of flights that never reached the catalog: ``ok`` stays True, they are
listed in ``leftovers``, and the next ``windscope ingest`` deletes them, or seals what it committed):

- *uncommitted* rows: partitions of a flight that is not in the catalog (the catalog rows are the commit point),
  and Delta log entries written after the table version the last catalog commit vouches for;
- data files no commit added, inside the ``campaign=/flight=`` folder of a flight not in the catalog (a Delta write
  killed before its commit), in any table including ``catalog`` and ``files``;
- ``*.partial`` files under ``archive/`` and ``campaigns/`` (an archive or campaign-facts write killed before its
  rename), and the archive and campaign facts of flights and campaigns that are not in the catalog;
- *unsealed commit*: the catalog commit of a flight killed before the seal that follows it (the seal before it
  names that catalog version);
- a warehouse holding only the lock file and such leftovers, with no catalog yet (its first ingest was killed);
- *interrupted rewrite*: a committed flight's new version written beside the old one and killed before the
  catalog commit that switches to it (table versions after the one the catalog vouches for, which readers and
  check keep using, and a ``<flight>.mcap.next`` archive), or killed between that commit and the archive's rename
  or its seal (the ``.next`` archive is then the one verified); data files a killed write left in the folders of a
  flight whose rewrite marker (``rewrites/<campaign>/<flight>.json``) is present. The next ingest rolls the first
  back and completes the second (see :mod:`windscope.store.commit`).

3. **Model folders** (local warehouses). Each folder of ``WH/models`` carries its own ``SHA256SUMS``
   (:mod:`windscope.store.sums`, written by ``windscope train`` and rewritten by ``windscope evaluate``): every file
   in it is re-hashed against that list, so a changed, truncated, missing or added file is a problem naming it.
   Model folders are outside the seal chain on purpose: they are copied elsewhere and deleted on their own. A
   folder without ``SHA256SUMS`` (written before model folders had one) is listed as *unverified*, not a problem.
   The hidden siblings a killed model write leaves (its staging copy, or the old version renamed aside) are
   leftovers, unless the model itself is gone: then the old version is the model, and a problem says so.

The rule follows from the write order (data before commit, every table before the catalog, seals after what they
cover, temporary names before renames): a kill can add files and unsealed commits, never remove or change a sealed
file, so anything a reader of committed flights would see and that does not verify is a problem.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar
from urllib.parse import unquote

import pyarrow as pa
import pyarrow.fs as pafs
from deltalake.exceptions import DeltaError

from windscope.errors import WarehouseError
from windscope.schemas.streams import STREAMS
from windscope.store.archive import read_attachments
from windscope.store.catalog import open_warehouse
from windscope.store.commit import (
    NEXT_SUFFIX,
    PINNED_TABLES,
    files_under,
    interrupted_rewrites,
    leftover_archives,
    partial_files,
    pending_archives,
    rewrites_in_progress,
    uncommitted_flights,
)
from windscope.store.layout import CATALOG, CLOCKS, FILES, Warehouse
from windscope.store.seal import SEALS, SealChain, delta_log_version, is_transient, read_chain, sha256_of
from windscope.store.sums import SUMS, verify_sums
from windscope.store.tables import (
    committed_versions,
    file_sha256,
    logged_paths,
    open_committed,
    open_table,
    partition_files,
    partition_of,
    read_table,
    unlogged_files,
)

__all__ = ["CheckResult", "check", "check_models"]

_T = TypeVar("_T")
#: What damaged table, log, archive or JSON bytes raise from the libraries that read them.
_DAMAGE = (OSError, ValueError, KeyError, TypeError, IndexError, pa.ArrowException, DeltaError, WarehouseError)
_LAST_CHECKPOINT = "/_delta_log/_last_checkpoint"
_RESTORE = "restore it from a backup, or ingest the raw files into a new warehouse"
#: The warehouse's folder of model folders (windscope.models.registry.MODELS_DIR; the store cannot import models).
_MODELS = "models"


@dataclass(frozen=True)
class CheckResult:
    """The outcome of :func:`check`: ``ok`` when ``problems`` is empty; ``files`` counts files hashed.

    ``leftovers`` lists what interrupted ingests left of uncommitted flights (see the module docstring): harmless,
    and removed by the next ingest. ``seal`` is the sha256 of the last seal: keep a copy elsewhere to notice a
    warehouse whose seals were all rewritten. ``models`` names the model folders (``models/<id>``) whose every file
    matched their ``SHA256SUMS``; ``unverified_models`` those without one (``files`` counts neither).
    """

    ok: bool
    problems: tuple[str, ...]
    files: int
    leftovers: tuple[str, ...] = field(default=())
    seal: str | None = None
    models: tuple[str, ...] = field(default=())
    unverified_models: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (``windscope check --json``)."""
        return {
            "ok": self.ok,
            "problems": list(self.problems),
            "files": self.files,
            "leftovers": list(self.leftovers),
            "seal": self.seal,
            "models": {"verified": list(self.models), "unverified": list(self.unverified_models)},
        }


def _is_damage(err: BaseException) -> bool:
    # deltalake reports some malformed logs as a Rust panic, raised as pyo3's PanicException (a BaseException).
    return isinstance(err, _DAMAGE) or type(err).__name__ == "PanicException"


def _guarded(what: str, step: Callable[[], _T], problems: list[str], default: _T) -> _T:
    """Run one step of the check; damage that makes it fail is one problem line, not a traceback."""
    try:
        return step()
    except BaseException as err:
        if not _is_damage(err):
            raise
        detail = str(err).splitlines()[0] if str(err) else ""
        problems.append(
            f"unreadable: {what} ({type(err).__name__}: {detail}); restore the damaged file from a backup, or "
            "ingest the raw files into a new warehouse"
        )
        return default


# -- pass 1: every file against the seals ----------------------------------------------------------------------------


@dataclass(frozen=True)
class _Context:
    """What tells an interrupted write from damage: committed flights, vouched versions, the last seal's plan."""

    committed: set[tuple[str, str]]
    vouched: dict[str, int] | None
    has_catalog: bool
    tables: dict[str, str]  # table folder (relative to the warehouse) -> table name


def _context(wh: Warehouse) -> _Context | None:
    """None when the catalog's log cannot be read: then nothing unsealed can be called a leftover."""
    tables = {wh.table_path(n)[len(wh.root) + 1 :]: n for n in (*PINNED_TABLES, CATALOG)}
    try:
        catalog = open_table(wh, CATALOG)
        committed = set() if catalog is None else {(p["campaign"], p["flight"]) for p in catalog.partitions()}
        return _Context(committed, committed_versions(wh), catalog is not None, tables)
    except BaseException as err:
        if not _is_damage(err):
            raise
        return None


def _all_files(wh: Warehouse) -> list[str]:
    infos = wh.fs.get_file_info(pafs.FileSelector(wh.root, recursive=True, allow_not_found=True))
    keys = (info.path[len(wh.root) + 1 :] for info in infos if info.type == pafs.FileType.File)
    return sorted(k for k in keys if not is_transient(k) and not k.startswith(f"{SEALS}/"))


def _table_folder(key: str, folders: set[str]) -> str | None:
    for folder in folders:
        if key.startswith(f"{folder}/"):
            return folder
    return None


def _tail_adds(wh: Warehouse, unsealed_logs: dict[str, tuple[str, int]]) -> dict[str, tuple[str, int]]:
    """Data files the unsealed log entries add, with the (table folder, version) that adds each."""
    adds: dict[str, tuple[str, int]] = {}
    for key, (folder, version) in unsealed_logs.items():
        if not key.endswith(".json"):
            continue
        try:
            with wh.fs.open_input_stream(wh.path(key)) as handle:
                lines = handle.read().decode("utf-8").splitlines()
            for line in lines:
                action = json.loads(line) if line.strip() else {}
                if isinstance(action, dict) and isinstance(action.get("add"), dict):
                    adds[f"{folder}/{unquote(str(action['add']['path']))}"] = (folder, version)
        except (OSError, ValueError, KeyError):
            continue  # an unreadable unsealed entry is reported as unsealed itself
    return adds


def _unsealed_log(key: str, folder: str, version: int, chain: SealChain, ctx: _Context | None) -> str | None:
    """The leftover line of an unsealed Delta log entry an interrupted write explains (None: it is a problem)."""
    if ctx is None or folder not in ctx.tables:
        return None
    name = ctx.tables[folder]
    if name == CATALOG:
        if chain.expects.get(CATALOG) == version:
            return (
                f"unsealed commit: {key} is the catalog commit of an ingest killed before its seal; the next "
                "`windscope ingest` into this warehouse seals it"
            )
        return None
    # With no catalog yet, no table version is visible to readers: a first ingest was killed.
    if not ctx.has_catalog or (ctx.vouched is not None and version > ctx.vouched.get(name, -1)):
        return (
            f"uncommitted: {key} was written to table {name} after the version the last catalog commit vouches "
            "for (an interrupted ingest; readers do not see it); the next `windscope ingest` into this warehouse "
            "undoes and seals it"
        )
    return None


def _facts_campaign(key: str) -> str | None:
    """The campaign whose facts file ``key`` is (``campaigns/<campaign>.json``), else None."""
    folder, _, name = key.partition("/")
    return name.removesuffix(".json") if folder == "campaigns" and name.endswith(".json") and "/" not in name else None


def _sealed_campaigns(ctx: _Context | None) -> set[str]:
    return set() if ctx is None else {c for c, _ in ctx.committed}


def _unsealed(
    wh: Warehouse, key: str, adds: dict[str, tuple[str, int]], explained: set[tuple[str, int]], ctx: _Context | None
) -> str | None:
    """The problem line of an unsealed file that is not a Delta log entry, or None when an interrupted write
    explains it (the leftover is then listed by the log entry that adds it, or by the passes over unlogged files,
    archives and campaign facts)."""
    where = wh.path(key)
    if key in adds:
        return None if adds[key] in explained else f"unsealed: {where} is added by an unsealed Delta commit; {_RESTORE}"
    folder = _table_folder(key, set(ctx.tables) if ctx is not None else set())
    if folder is not None and ctx is not None and not key.startswith(f"{folder}/_delta_log/"):
        # Data files no commit added are reported by the pass over unlogged files; one a sealed commit adds was
        # there when that commit was sealed, so it would be sealed too: it was put there since.
        try:
            logged = key[len(folder) + 1 :] in logged_paths(wh, ctx.tables[folder])
        except (OSError, ValueError, KeyError, TypeError, pa.ArrowException):
            logged = True
        return (
            f"unsealed: {where} is a data file its sealed Delta commit was sealed without; {_RESTORE}"
            if logged
            else None
        )
    parts = key.split("/")
    if parts[0] == "archive" and len(parts) == 3 and ctx is not None:
        flight = (parts[1], parts[2].removesuffix(NEXT_SUFFIX).removesuffix(".mcap"))
        if flight not in ctx.committed or key.endswith(NEXT_SUFFIX):
            return None  # an interrupted ingest's archive: the archive pass lists it
    if _facts_campaign(key) not in (None, *_sealed_campaigns(ctx)):
        return None  # facts of a campaign with no committed flight: listed as a leftover below
    return f"unsealed: {where} is in no seal (not written by windscope, or written after the last seal); delete it"


def _checkpoint_of(wh: Warehouse, key: str) -> tuple[str, int] | None:
    """(table folder, version) that a ``_last_checkpoint`` file names (None: unreadable)."""
    try:
        with wh.fs.open_input_stream(wh.path(key)) as handle:
            version = json.loads(handle.read().decode("utf-8"))["version"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return (key.rsplit("/_delta_log/", 1)[0], version) if isinstance(version, int) else None


def _missing_is_expected(key: str, chain: SealChain, ctx: _Context | None) -> bool:
    """A sealed file that may be gone: a log entry a sealed checkpoint replaced, an uncommitted flight's archive."""
    log = delta_log_version(key)
    if log is not None and key.endswith(".json"):
        folder, version = log
        checkpoints = (delta_log_version(k) for k in chain.files if ".checkpoint." in k)
        return any(c is not None and c[0] == folder and c[1] >= version for c in checkpoints)
    parts = key.split("/")
    if parts[0] == "archive" and len(parts) == 3 and ctx is not None:
        flight = (parts[1], parts[2].removesuffix(NEXT_SUFFIX).removesuffix(".mcap"))
        return key.endswith(NEXT_SUFFIX) or flight not in ctx.committed
    return False


def _verify_seals(
    wh: Warehouse, chain: SealChain, ctx: _Context | None, legacy: bool, problems: list[str], leftovers: list[str]
) -> int:
    """Re-hash every file against the seals; returns how many files were hashed."""
    found: list[str] = []
    present = _all_files(wh)
    on_disk = set(present)
    unsealed_logs = {}
    for key in present:
        if key not in chain.files and not key.endswith(_LAST_CHECKPOINT):
            log = delta_log_version(key)
            if log is not None:
                unsealed_logs[key] = log
    adds = _tail_adds(wh, unsealed_logs)
    explained: set[tuple[str, int]] = set()
    for key, (folder, version) in sorted(unsealed_logs.items()):
        line = _unsealed_log(wh.path(key), folder, version, chain, ctx)
        if line is None:
            found.append(f"unsealed: {wh.path(key)} is a Delta commit no seal covers (an edit); {_RESTORE}")
        else:
            leftovers.append(line)
            explained.add((folder, version))
    hashed = 0
    for key in present:
        where = wh.path(key)
        expected = chain.files.get(key)
        if key in unsealed_logs:
            continue
        if expected is None:
            if key.endswith(_LAST_CHECKPOINT):
                line = None if _checkpoint_of(wh, key) in explained else f"unsealed: {where} is in no seal; {_RESTORE}"
            else:
                line = _unsealed(wh, key, adds, explained, ctx)
            if line is not None:
                found.append(line)
            continue
        try:
            sha = sha256_of(wh.fs, where)
        except OSError as err:
            found.append(f"unreadable: {where} ({err}); {_RESTORE}")
            continue
        hashed += 1
        if sha == expected:
            continue
        next_key = f"{key}{NEXT_SUFFIX}"
        if key.endswith(_LAST_CHECKPOINT) and _checkpoint_of(wh, key) in explained:
            continue  # a checkpoint an unsealed (interrupted) commit wrote: listed with that commit
        if key.endswith(".mcap") and chain.files.get(next_key) == sha and next_key not in on_disk:
            leftovers.append(
                f"interrupted rewrite: {where} is the committed rewrite of its flight, renamed into place but not "
                "sealed yet; the next `windscope ingest` into this warehouse seals it"
            )
            continue
        kind = "archive " if key.startswith("archive/") else ""
        found.append(
            f"altered: {kind}{where} sha256 {sha[:12]}... differs from the sealed {expected[:12]}...; " + _RESTORE
        )
    for key in sorted(set(chain.files) - on_disk):
        if not _missing_is_expected(key, chain, ctx):
            found.append(f"missing: {wh.path(key)} is sealed but gone; {_RESTORE}")
    for key in present:
        if key not in chain.files and _facts_campaign(key) not in (None, *_sealed_campaigns(ctx)):
            leftovers.append(
                f"uncommitted: {wh.path(key)} holds the facts of a campaign with no committed flight (an "
                "interrupted ingest); the next `windscope ingest` of that campaign seals it"
            )
    if legacy and not chain.seals and chain.damage is None:
        problems.append(
            f"unsealed: {wh.uri} has no seals (written before windscope sealed its files), so its files cannot be "
            "verified; ingest the raw files into a new warehouse"
        )
        return hashed
    if chain.damage is not None:  # the cause of every unsealed file after it: named first
        problems.append(f"altered: {chain.damage}; the files it and later seals cover are not vouched for: {_RESTORE}")
    problems.extend(sorted(found, key=lambda line: line.split(": ", 1)[1]))
    return hashed


# -- pass 2: the meaning of the tables and archives -------------------------------------------------------------------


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
) -> None:
    """The files the committed version of a table uses exist and were recorded at commit (seals hash them)."""
    latest = open_table(wh, name)
    if latest is None:
        return
    uncommitted = {(p["campaign"], p["flight"]) for p in latest.partitions()} - committed
    # Committed flights are verified as readers see them: at the version the last catalog commit vouches for.
    dt = open_committed(wh, name, versions)
    for entry in partition_files(dt).to_pylist() if dt is not None else []:
        where = f"{wh.table_path(name)}/{entry['path']}"
        flight = (entry["campaign"], entry["flight"])
        if flight not in committed:
            continue
        if wh.fs.get_file_info(where).type != pafs.FileType.File:
            problems.append(f"missing: {where} (referenced by the Delta log of {name}); {_RESTORE}")
        elif (name, entry["path"]) not in recorded:
            problems.append(f"unrecorded: {where} has no recorded sha256; {_RESTORE}")
    leftovers.extend(
        f"uncommitted: table {name} holds rows of {c}/{f}, which never reached the catalog (an interrupted "
        "ingest); the next `windscope ingest` into this warehouse removes them"
        for c, f in sorted(uncommitted)
    )


def _check_archives(
    wh: Warehouse,
    recorded: dict[tuple[str, str], str],
    catalog_rows: list[dict[str, Any]],
    problems: list[str],
    leftovers: list[str],
) -> int:
    """Every catalog file is attached to its flight's archive with its catalog sha256, and nothing else is."""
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
        if wh.fs.get_file_info(where).type != pafs.FileType.File:
            problems.append(f"missing: archive {where} of flight {campaign}/{flight}; {_RESTORE}")
            continue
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


def _meaning(wh: Warehouse, first_ingest_killed: bool, problems: list[str], leftovers: list[str]) -> int:
    """Pass 2 (see the module docstring); each step that damage makes fail is one ``unreadable`` problem."""
    if not first_ingest_killed and _guarded(wh.table_uri(CATALOG), lambda: open_warehouse(wh), problems, None) is None:
        return 0
    catalog_rows = _guarded(f"table {CATALOG}", lambda: read_table(wh, CATALOG).to_pylist(), problems, None)
    files_rows = _guarded(f"table {FILES}", lambda: read_table(wh, FILES).to_pylist(), problems, None)
    if catalog_rows is None or files_rows is None:
        return 0
    committed = {(r["campaign"], r["flight"]) for r in catalog_rows}
    recorded = {(r["table"], r["path"]): r["sha256"] for r in files_rows}
    versions = _guarded(f"the last commit of {CATALOG}", lambda: committed_versions(wh), problems, None)
    no_rewrites: dict[str, int] = {}
    rewrites = _guarded(
        "the tables' latest versions", lambda: interrupted_rewrites(wh, committed), problems, no_rewrites
    )
    leftovers.extend(
        f"interrupted rewrite: table {name} changed committed flights after the last catalog commit (version "
        f"{version} is the committed one, and what readers see); the next `windscope ingest` restores it"
        for name, version in sorted(rewrites.items())
    )
    for name in (*STREAMS, CLOCKS):
        _guarded(
            f"table {name}",
            lambda name=name: _check_table(wh, name, recorded, committed, problems, leftovers, versions),  # type: ignore[misc]
            problems,
            None,
        )
    no_markers: dict[tuple[str, str], str] = {}
    rewriting = _guarded("the rewrite markers", lambda: rewrites_in_progress(wh), problems, no_markers)
    leftovers.extend(
        f"interrupted rewrite: {wh.path(key)} marks a rewrite of {c}/{f} that did not complete; the next "
        "`windscope ingest` into this warehouse completes or undoes it"
        for (c, f), key in sorted(rewriting.items())
    )
    for name in (*STREAMS, CLOCKS, FILES, CATALOG):
        _guarded(
            f"the Delta log of {name}",
            lambda name=name: _unlogged(wh, name, committed, set(rewriting), problems, leftovers),  # type: ignore[misc]
            problems,
            None,
        )
    archives = lambda: _check_archives(wh, recorded, catalog_rows, problems, leftovers)  # noqa: E731
    return _guarded("the archives", archives, problems, 0)


# -- pass 3: model folders against their own SHA256SUMS --------------------------------------------------------------


@dataclass
class _ModelFolders:
    verified: list[str] = field(default_factory=list)
    unverified: list[str] = field(default_factory=list)


def _check_models(wh: Warehouse, problems: list[str], leftovers: list[str]) -> _ModelFolders:
    """Verify every model folder of a local warehouse (see the module docstring)."""
    found = _ModelFolders()
    root = f"{wh.root}/{_MODELS}"
    if not wh.is_local or not os.path.isdir(root):
        return found
    try:
        entries = sorted(os.scandir(root), key=lambda e: e.name)
    except OSError as err:
        problems.append(f"unreadable: {_MODELS}/ ({type(err).__name__}: {err}); restore it from a backup")
        return found
    names = {e.name for e in entries}
    for entry in entries:
        where = f"{_MODELS}/{entry.name}"
        if entry.name.startswith("."):
            if entry.is_dir(follow_symlinks=False):
                _model_leftover(entry.name, where, names, problems, leftovers)
            continue
        if not entry.is_dir(follow_symlinks=False):
            continue  # the comparison matrix's tables (comparison.md, comparison.json) live beside the folders
        folder_problems = verify_sums(Path(entry.path))
        if folder_problems is None:
            found.unverified.append(where)
        elif not folder_problems:
            found.verified.append(where)
        for problem in folder_problems or ():
            problems.append(
                f"model: {where}/{problem.path} {problem.what}; restore the model folder from a backup or train "
                f"the model again (`sha256sum -c {SUMS}` in {where} lists every difference)"
            )
    return found


def _model_leftover(name: str, where: str, names: set[str], problems: list[str], leftovers: list[str]) -> None:
    """A hidden sibling of model folders: ``.<id>.old-*`` (an old version renamed aside) or ``.<id>.*`` (staging)."""
    model, marker, _ = name[1:].rpartition(".old-")
    if marker and model not in names:
        problems.append(
            f"model: {_MODELS}/{model} is missing and {where} is its previous version, renamed aside by a model "
            f"write killed before it completed; rename {where} to {_MODELS}/{model}"
        )
        return
    leftovers.append(f"{where}: the copy an interrupted model write (train or evaluate) left; delete it")


def check_models(warehouse: str | Warehouse, storage_options: dict[str, str] | None = None) -> CheckResult:
    """The model folders' pass of :func:`check` alone (``files`` is 0: the warehouse's own files are not hashed)."""
    wh = warehouse if isinstance(warehouse, Warehouse) else Warehouse.at(warehouse, storage_options)
    problems: list[str] = []
    leftovers: list[str] = []
    models = _check_models(wh, problems, leftovers)
    return CheckResult(
        ok=not problems,
        problems=tuple(problems),
        files=0,
        leftovers=tuple(leftovers),
        models=tuple(models.verified),
        unverified_models=tuple(models.unverified),
    )


def check(warehouse: str | Warehouse, storage_options: dict[str, str] | None = None) -> CheckResult:
    """Verify every file of a warehouse against its seals, and its tables against its archives.

    CLI: ``windscope check --warehouse WH``; it exits 1 and lists the problems when there are any; leftovers of
    interrupted ingests do not fail it. No damage makes this raise: damaged files are problems.

    Returns:
        A :class:`CheckResult` listing every problem found (empty when the warehouse is intact).

    Raises:
        WarehouseError: no warehouse at that location (a folder holding the lock file of a first ingest that was
            killed before any flight reached the catalog is a warehouse: it passes, with leftovers).
    """
    wh = warehouse if isinstance(warehouse, Warehouse) else Warehouse.at(warehouse, storage_options)
    chain = read_chain(wh)
    has_catalog = wh.fs.get_file_info(f"{wh.table_path(CATALOG)}/_delta_log").type == pafs.FileType.Directory
    sealed = bool(chain.seals) or chain.damage is not None
    first_ingest_killed = wh.is_local and os.path.isfile(wh.lock_path) and not has_catalog
    if not (has_catalog or sealed or first_ingest_killed):
        open_warehouse(wh)  # raises the error that says how to make one
    problems: list[str] = []
    leftovers: list[str] = []
    if first_ingest_killed:
        leftovers.append(f"{wh.uri}: no flight committed yet (the first ingest into it was interrupted)")
    ctx = _context(wh)
    # A catalog whose commits are all sealed-before-commit leftovers is a first ingest killed early, not a warehouse
    # written before seals.
    legacy = has_catalog and ctx is not None and bool(ctx.committed) and not sealed
    hashed = _verify_seals(wh, chain, ctx, legacy, problems, leftovers)
    hashed += _meaning(wh, first_ingest_killed, problems, leftovers)
    models = _check_models(wh, problems, leftovers)
    return CheckResult(
        ok=not problems,
        problems=tuple(problems),
        files=hashed,
        leftovers=tuple(leftovers),
        seal=chain.head,
        models=tuple(models.verified),
        unverified_models=tuple(models.unverified),
    )
