"""Flights set aside on local disk between reading and committing, so that an ingest holds one flight at a time.

A new flight's ``utc_ns`` are written with its devices' drifts pooled over the campaign, and pooling needs every
new flight's own clock estimates before the first flight is written. An ingest therefore reads each flight,
keeps its clock evidence and reports in memory (a few kilobytes), and sets its reader tables (Arrow IPC files)
and raw bytes aside in a :class:`Spill`; after pooling it takes the flights back one by one to commit them. Peak
memory is that of the largest flight, not of the campaign, and every raw file is still read and hashed once.

The tables come back memory-mapped and exactly as they were set aside (IPC keeps values, types and schema
metadata), so what is committed is bit for bit what the reader gave. The spill folder is a temporary folder on the
local disk (``tempfile.gettempdir()``, so ``TMPDIR`` moves it), also when the warehouse is an object store.

**Folders of killed ingests.** A SIGKILLed or OOM-killed ingest cannot delete its folder, which holds a copy of the
flights it was reading. So each folder is named ``windscope-ingest-<pid>-<random>`` (the pid says whose it is, for
a person looking at the temporary folder) and holds ``owner.lock``, on which its ingest keeps an exclusive
``flock`` for the folder's whole life. The kernel drops that lock when the process ends, however it ends, and a
reused pid does not inherit it, so the lock is what tells a dead owner from a live one: every :func:`spill_folder`
first removes the folders whose lock it can take, and never one whose lock is held (another ingest, running). The
lock file is created and locked while the folder still has a hidden staging name
(``.windscope-ingest-new-<pid>-<random>``) and only then is the folder renamed to its swept name, so no sweep can see
a folder whose lock is not yet held; a process killed in that instant leaves an empty staging folder, removed once
its pid is gone. Folders of older windscope versions (``windscope-ingest-<random>``, no lock) carry no owner and are
left alone.
"""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path

import pyarrow as pa

from windscope.store.archive import RawFile
from windscope.store.commit import FlightData

__all__ = ["OWNER_LOCK", "PREFIX", "Spill", "remove_stale_spill_folders", "spill_folder"]


@dataclass(frozen=True)
class _SetAside:
    """Where one flight's tables and raw files are, and the raw files' facts (all but their bytes)."""

    tables: dict[str, dict[str, Path]]
    raw: dict[str, tuple[RawFile, Path]]


class Spill:
    """Flights set aside in a folder: :meth:`put` writes one out, :meth:`take` brings it back."""

    def __init__(self, folder: Path) -> None:
        self._folder = folder
        self._flights: dict[tuple[str, str], _SetAside] = {}

    def put(self, data: FlightData) -> FlightData:
        """Write a flight's reader tables and raw bytes to the folder; returns the flight without them.

        The result keeps the plan, reports and clock estimates (what pooling needs); its ``devices`` and ``raw``
        are empty until :meth:`take`.
        """
        folder = self._folder / str(len(self._flights))
        folder.mkdir()
        tables: dict[str, dict[str, Path]] = {}
        raw: dict[str, tuple[RawFile, Path]] = {}
        # Files are named by position: device and stream names come from a manifest and need not be file names.
        for i, (device, streams) in enumerate(sorted(data.devices.items())):
            tables[device] = {}
            for j, (stream, table) in enumerate(sorted(streams.items())):
                path = folder / f"{i}-{j}.arrow"
                with pa.OSFile(str(path), "wb") as sink, pa.ipc.new_file(sink, table.schema) as writer:
                    writer.write_table(table)
                tables[device][stream] = path
        for i, (device, raw_file) in enumerate(sorted(data.raw.items())):
            path = folder / f"raw-{i}"
            path.write_bytes(raw_file.data)
            raw[device] = (replace(raw_file, data=b""), path)
        self._flights[data.plan.key] = _SetAside(tables, raw)
        return replace(data, devices={}, raw={})

    def take(self, data: FlightData) -> FlightData:
        """The flight :meth:`put` set aside, with ``data``'s clock estimates (pooled since), whole again."""
        aside = self._flights.pop(data.plan.key)
        devices = {
            device: {stream: pa.ipc.open_file(pa.memory_map(str(path))).read_all() for stream, path in streams.items()}
            for device, streams in aside.tables.items()
        }
        raw = {device: replace(facts, data=path.read_bytes()) for device, (facts, path) in aside.raw.items()}
        return replace(data, devices=devices, raw=raw)


PREFIX = "windscope-ingest-"
#: The name a folder has until its owner holds its lock (see the module docstring).
_STAGING_PREFIX = f".{PREFIX}new-"
OWNER_LOCK = "owner.lock"


@contextmanager
def spill_folder() -> Iterator[Spill]:
    """A :class:`Spill` in a new folder of the local temporary folder, deleted on exit; folders that killed
    ingests left there are removed first (see the module docstring)."""
    root = Path(tempfile.gettempdir())
    remove_stale_spill_folders(root)
    staging = Path(tempfile.mkdtemp(prefix=f"{_STAGING_PREFIX}{os.getpid()}-", dir=root))
    lock = os.open(staging / OWNER_LOCK, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
    folder = staging
    try:
        fcntl.flock(lock, fcntl.LOCK_EX)  # a new file: nobody else holds it, this does not wait
        named = root / staging.name.replace(_STAGING_PREFIX, PREFIX, 1)
        staging.rename(named)
        folder = named
        yield Spill(folder)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
        os.close(lock)


def remove_stale_spill_folders(root: Path) -> list[Path]:
    """Delete the spill folders under ``root`` whose ingest is no longer running; returns them."""
    removed = []
    for folder in sorted(root.glob(f"{PREFIX}*")) + sorted(root.glob(f"{_STAGING_PREFIX}*")):
        if folder.is_dir() and not folder.is_symlink() and _owner_is_gone(folder):
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


def _owner_is_gone(folder: Path) -> bool:
    """True when no live process holds ``folder``'s lock (a staging folder: when its pid is not running either)."""
    try:
        lock = os.open(folder / OWNER_LOCK, os.O_RDONLY | os.O_CLOEXEC | os.O_NOFOLLOW)
    except FileNotFoundError:
        # No lock file: an older windscope's folder (no owner to ask), or a staging folder killed before it made one.
        return folder.name.startswith(_STAGING_PREFIX) and not _pid_running(folder.name)
    except OSError:
        return False  # another user's folder, or not ours to judge
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    finally:
        os.close(lock)  # closing drops the lock taken just above, if any
    return not folder.name.startswith(_STAGING_PREFIX) or not _pid_running(folder.name)


def _pid_running(name: str) -> bool:
    """Whether the pid a staging folder's name starts with is a running process (unknown: assume it is)."""
    pid = name.removeprefix(_STAGING_PREFIX).split("-", 1)[0]
    if not pid.isdigit():
        return True
    try:
        os.kill(int(pid), 0)
    except OSError as err:
        return err.errno != errno.ESRCH
    return True
