"""Flights set aside on local disk between reading and committing, so that an ingest holds one flight at a time.

A new flight's ``utc_ns`` are written with its devices' drifts pooled over the campaign, and pooling needs every
new flight's own clock estimates before the first flight is written. An ingest therefore reads each flight,
keeps its clock evidence and reports in memory (a few kilobytes), and sets its reader tables (Arrow IPC files)
and raw bytes aside in a :class:`Spill`; after pooling it takes the flights back one by one to commit them. Peak
memory is that of the largest flight, not of the campaign, and every raw file is still read and hashed once.

The tables come back memory-mapped and exactly as they were set aside (IPC keeps values, types and schema
metadata), so what is committed is bit for bit what the reader gave. The spill folder is a temporary folder on the
local disk, also when the warehouse is an object store.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path

import pyarrow as pa

from windscope.store.archive import RawFile
from windscope.store.commit import FlightData

__all__ = ["Spill", "spill_folder"]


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


@contextmanager
def spill_folder() -> Iterator[Spill]:
    """A :class:`Spill` in a temporary folder of the local disk, deleted on exit."""
    with tempfile.TemporaryDirectory(prefix="windscope-ingest-") as folder:
        yield Spill(Path(folder))
