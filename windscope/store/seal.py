"""Seals: a hash chain over every file a writer adds to a warehouse, so that ``check`` can verify every byte.

Delta Lake does not checksum its data files or its log, and nothing else in a warehouse carries a checksum, so each
writer ends its work with a *seal*: ``WH/seals/<sequence>.json``, listing the sha256 of every file it added or
replaced (``null`` for a file it removed) and the sha256 of the previous seal. The seal file ends with a line
``sha256 <hex>`` over everything before it, so a change to any byte of the last seal is seen too, and a change to an
earlier seal breaks the link the next one holds. Replaying the chain gives the sha256 every file must have now.

What a writer seals (:func:`seal`):

- for each Delta table it wrote: every log entry and checkpoint added since the last seal, every data file those
  log entries add, and ``_last_checkpoint`` when it changed; log entries a checkpoint made redundant and that
  Delta's log clean-up removed are recorded as removed. A write killed before its seal leaves such a tail of log
  entries; the next writer of that table seals it (``check`` lists it meanwhile);
- the other files it names (``keys``): archives, campaign facts; a named file that is gone is recorded as removed.

Not sealed, because they are transient and never read as data: the writer lock, rewrite markers
(``rewrites/``), ``*.partial`` files and Delta's temporary commit files. Not sealed either, because they are
portable (copied elsewhere and loaded without the warehouse, deleted on their own): model folders
(``models/<id>/``). Each carries its own ``SHA256SUMS`` (:mod:`windscope.store.sums`), which ``load_model`` and
``check`` verify; the comparison tables beside them (``models/comparison.*``) are covered by neither.

The chain detects damage and edits made by anyone who does not also rewrite the seals. Someone who can write the
whole warehouse can rewrite the chain too: compare :attr:`SealChain.head` (printed by ``windscope check``) with a
copy kept elsewhere to detect that.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import unquote

import pyarrow.fs as pafs

from windscope.errors import WarehouseError
from windscope.store.layout import Warehouse

__all__ = [
    "SEALS",
    "Seal",
    "SealChain",
    "delta_log_version",
    "is_transient",
    "read_chain",
    "seal",
    "sha256_of",
]

SEALS = "seals"
_FORMAT = "windscope-seal/1"
_TRAILER = b"\nsha256 "
_DIGITS = 8
_LOG = "_delta_log"
_LAST_CHECKPOINT = "_last_checkpoint"
_READ_CHUNK = 1 << 20
_HEX = frozenset("0123456789abcdef")
_ATTEMPTS = 5  # seals tried on top of other writers' before giving up
#: The chain each warehouse had after this process's last seal: the next seal reads only later seals.
_written: dict[str, SealChain] = {}


@dataclass(frozen=True)
class Seal:
    """One seal: what one writer added (``files``: key -> sha256, None for a removed file).

    ``expects`` names table versions the writer is about to commit right after this seal (a flight's catalog
    commit): a log entry of exactly that version with no seal yet is the commit of a writer killed before its
    next seal, not an edit. ``sha256`` is the seal file's own hash (the next seal's ``previous``).
    """

    sequence: int
    previous: str | None
    writer: str
    files: Mapping[str, str | None]
    expects: Mapping[str, int]
    sha256: str


@dataclass(frozen=True)
class SealChain:
    """The seals of a warehouse replayed: the sha256 every sealed file must have now.

    ``files`` maps each sealed key (a path relative to the warehouse) to its sha256 (keys a later seal recorded as
    removed are not in it). ``damage`` is the first problem with the chain itself (None: intact); the seals after a
    damaged one are not used. ``head`` is the sha256 of the last intact seal.
    """

    seals: tuple[Seal, ...] = ()
    files: Mapping[str, str] = field(default_factory=dict)
    head: str | None = None
    damage: str | None = None

    @property
    def expects(self) -> Mapping[str, int]:
        """What the last seal said its writer was about to commit (see :class:`Seal`)."""
        return self.seals[-1].expects if self.seals else {}


def is_transient(key: str) -> bool:
    """A file no seal covers: the writer lock, rewrite markers, partial writes, Delta's temporary commit files."""
    name = key.rsplit("/", 1)[-1]
    return (
        key == ".windscope.lock"
        or key.startswith(("rewrites/", "models/"))
        or name.endswith((".partial", ".tmp"))
        or (f"/{_LOG}/" in f"/{key}" and name.startswith((".", "_commit_")))
    )


def delta_log_version(key: str) -> tuple[str, int] | None:
    """(table folder, version) of a Delta log entry or checkpoint key (``.../_delta_log/000...N.json``), else None."""
    folder, sep, name = key.rpartition(f"/{_LOG}/")
    if not sep or "/" in name:
        return None
    number = name.split(".", 1)[0]
    if len(number) != 20 or not number.isdigit():
        return None
    return folder, int(number)


def sha256_of(fs: pafs.FileSystem, path: str) -> str:
    """The sha256 of a file (read in chunks)."""
    digest = hashlib.sha256()
    with fs.open_input_stream(path) as handle:
        while chunk := handle.read(_READ_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def _seal_key(sequence: int) -> str:
    return f"{SEALS}/{sequence:0{_DIGITS}d}.json"


def _parse(key: str, data: bytes, sequence: int, previous: str | None) -> Seal:
    """A seal file's content checked against its own trailer and its place in the chain (ValueError: damaged)."""
    body, sep, trailer = data.rpartition(_TRAILER)
    expected = trailer.removesuffix(b"\n").decode("ascii")
    if not sep or len(expected) != 64 or not set(expected) <= _HEX or hashlib.sha256(body).hexdigest() != expected:
        raise ValueError("its content does not match its own sha256 line")
    document = json.loads(body.decode("utf-8"))
    if not isinstance(document, dict) or document.get("format") != _FORMAT:
        raise ValueError(f"not a {_FORMAT} document")
    if document.get("sequence") != sequence:
        raise ValueError(f"it says it is seal {document.get('sequence')!r}, its name says {sequence}")
    if document.get("previous") != previous:
        raise ValueError("it does not name the sha256 of the seal before it (a seal was replaced or removed)")
    files, expects = document.get("files"), document.get("expects")
    if not isinstance(files, dict) or not all(v is None or isinstance(v, str) for v in files.values()):
        raise ValueError("its file list is not a key -> sha256 object")
    if not isinstance(expects, dict) or not all(isinstance(v, int) for v in expects.values()):
        raise ValueError("its expected versions are not a table -> version object")
    return Seal(sequence, previous, str(document.get("writer")), files, expects, hashlib.sha256(data).hexdigest())


def _listing(wh: Warehouse, folder: str) -> list[str]:
    """Keys of the files directly in ``folder`` (relative to the warehouse), sorted."""
    root = wh.path(folder)
    infos = wh.fs.get_file_info(pafs.FileSelector(root, allow_not_found=True))
    return sorted(f"{folder}/{info.base_name}" for info in infos if info.type == pafs.FileType.File)


def read_chain(wh: Warehouse, known: SealChain | None = None) -> SealChain:
    """Replay the warehouse's seals; never raises: a damaged or missing seal ends the chain with ``damage`` said.

    ``known``: a chain this process already read or wrote of the same warehouse; its seals are taken as they are
    and only later ones are read (writers use it; ``check`` reads every seal).
    """
    try:
        keys = [k for k in _listing(wh, SEALS) if not is_transient(k)]
    except OSError as err:
        return SealChain(damage=f"{wh.path(SEALS)}: the seals cannot be listed ({err})")
    start = known if known is not None and known.damage is None and _still_there(wh, known, keys) else SealChain()
    seals = list(start.seals)
    files = dict(start.files)
    previous = start.head
    damage = None
    for sequence, key in enumerate(keys[len(seals) :], start=len(seals) + 1):
        if key != _seal_key(sequence):
            damage = f"{wh.path(key)}: seal {sequence} is missing (the seals jump to {key.rsplit('/', 1)[-1]})"
            break
        try:
            with wh.fs.open_input_stream(wh.path(key)) as handle:
                entry = _parse(key, handle.read(), sequence, previous)
        except (OSError, ValueError) as err:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
            damage = f"{wh.path(key)}: seal {sequence} is damaged ({err})"
            break
        seals.append(entry)
        previous = entry.sha256
        _replay(entry, files)
    return SealChain(tuple(seals), files, previous, damage)


def _still_there(wh: Warehouse, known: SealChain, keys: list[str]) -> bool:
    """The seals of ``known`` are the first seals of the warehouse (its last one unchanged, byte for byte)."""
    if not known.seals or len(known.seals) > len(keys) or keys[len(known.seals) - 1] != _seal_key(len(known.seals)):
        return False
    try:
        return sha256_of(wh.fs, wh.path(keys[len(known.seals) - 1])) == known.head
    except OSError:
        return False


def _replay(entry: Seal, files: dict[str, str]) -> None:
    """Apply one seal to the replayed state."""
    for name, sha in entry.files.items():
        if sha is None:
            files.pop(name, None)
        else:
            files[name] = sha


def _log_adds(data: bytes) -> list[str]:
    """Data file paths a Delta log entry adds (relative to its table)."""
    adds = []
    for line in data.decode("utf-8").splitlines():
        action = json.loads(line) if line.strip() else {}
        if isinstance(action, dict) and isinstance(action.get("add"), dict):
            adds.append(unquote(str(action["add"]["path"])))
    return adds


def _table_tail(wh: Warehouse, folder: str, chain: SealChain, out: dict[str, str | None]) -> None:
    """What a Delta table gained since the last seal: log entries, checkpoints, the data files they add."""
    log = f"{folder}/{_LOG}"
    present = [k for k in _listing(wh, log) if not is_transient(k)]
    for key in present:
        sealed = chain.files.get(key)
        if key.endswith(f"/{_LAST_CHECKPOINT}"):
            sha = sha256_of(wh.fs, wh.path(key))
            if sha != sealed:
                out[key] = sha
            continue
        if sealed is not None:
            continue
        with wh.fs.open_input_stream(wh.path(key)) as handle:
            data = handle.read()
        out[key] = hashlib.sha256(data).hexdigest()
        if key.endswith(".json"):
            for added in _log_adds(data):
                data_key = f"{folder}/{added}"
                if data_key not in chain.files and wh.fs.get_file_info(wh.path(data_key)).type == pafs.FileType.File:
                    out[data_key] = sha256_of(wh.fs, wh.path(data_key))
    # Delta removes log entries older than its retention once a checkpoint covers them.
    gone = {k for k in chain.files if k.startswith(f"{log}/")} - set(present)
    out.update(dict.fromkeys(sorted(gone)))


def _write_seal(wh: Warehouse, entry: dict[str, Any]) -> str | None:
    """Write a seal under its sequence number, never over another; its sha256, or None when the number is taken."""
    body = json.dumps(entry, indent=1, sort_keys=True).encode("utf-8")
    data = body + _TRAILER + hashlib.sha256(body).hexdigest().encode("ascii") + b"\n"
    key = _seal_key(int(entry["sequence"]))
    wh.fs.create_dir(wh.path(SEALS), recursive=True)
    staging = wh.path(f"{key}.partial")
    with wh.fs.open_output_stream(staging) as out:
        out.write(data)
    if wh.is_local:
        # A hard link fails when the name exists: two writers racing for one sequence number cannot both win.
        try:
            os.link(staging, wh.path(key))
        except FileExistsError:
            return None
        finally:
            os.unlink(staging)
    else:  # object stores have no exclusive create; there the writers' own locking must keep them apart
        wh.fs.move(staging, wh.path(key))
    return hashlib.sha256(data).hexdigest()


def seal(
    wh: Warehouse,
    writer: str,
    *,
    tables: Iterable[str] = (),
    keys: Iterable[str] = (),
    expects: Mapping[str, int] | None = None,
) -> Seal | None:
    """Seal what a writer added: the tails of the Delta tables it wrote and the other files it names.

    Call it after the writes it covers, holding the warehouse's writer lock where there is one.

    Args:
        wh: the warehouse.
        writer: who seals (``ingest``, ``views``, ``predict``...), kept in the seal for the record.
        tables: names of the Delta tables written (as :meth:`Warehouse.table_uri` takes them).
        keys: other files written, replaced or removed (paths relative to the warehouse).
        expects: table versions about to be committed right after this seal (see :class:`Seal`).

    Returns:
        The new seal, or None when nothing changed since the last one.

    Raises:
        WarehouseError: the chain is damaged (nothing can be sealed onto it), or other writers kept taking the next
            sequence number.
    """
    tables, keys = tuple(tables), tuple(keys)
    for _attempt in range(_ATTEMPTS):
        chain = read_chain(wh, _written.get(wh.uri))
        if chain.damage is not None:
            raise WarehouseError(f"{chain.damage}; `windscope check` the warehouse before writing to it")
        files = _added(wh, chain, tables, keys)
        if not files and not expects:
            return None
        sequence = len(chain.seals) + 1
        entry = {
            "format": _FORMAT,
            "sequence": sequence,
            "previous": chain.head,
            "writer": writer,
            "files": dict(sorted(files.items())),
            "expects": dict(expects or {}),
        }
        sha = _write_seal(wh, entry)
        if sha is None:
            continue  # another writer took this sequence number: seal on top of its seal
        written = Seal(sequence, chain.head, writer, files, dict(expects or {}), sha)
        _written[wh.uri] = _appended(chain, written)
        return written
    raise WarehouseError(
        f"{wh.path(SEALS)}: other writers kept sealing the warehouse at the same time; run the command again"
    )


def _appended(chain: SealChain, entry: Seal) -> SealChain:
    files = dict(chain.files)
    _replay(entry, files)
    return SealChain((*chain.seals, entry), files, entry.sha256, None)


def _added(wh: Warehouse, chain: SealChain, tables: Iterable[str], keys: Iterable[str]) -> dict[str, str | None]:
    """What changed since ``chain``: the tables' tails and the named files (None: removed)."""
    files: dict[str, str | None] = {}
    try:
        for name in tables:
            folder = wh.table_path(name)[len(wh.root) + 1 :]
            _table_tail(wh, folder, chain, files)
        for key in keys:
            if wh.fs.get_file_info(wh.path(key)).type == pafs.FileType.File:
                sha = sha256_of(wh.fs, wh.path(key))
                if chain.files.get(key) != sha:
                    files[key] = sha
            elif key in chain.files:
                files[key] = None
    except (OSError, ValueError) as err:
        raise WarehouseError(f"{wh.uri}: a file to seal cannot be read ({err}); `windscope check` it") from None
    return files
