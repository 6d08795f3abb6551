"""Reading a saved replay back with rerun's own chunk reader (rerun 0.41: ``rerun.chunk.RrdReader``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pyarrow as pa
from rerun.chunk import ChunkStore, RrdReader

RERUN = str(Path(sys.executable).with_name("rerun"))


def load(path: Path) -> ChunkStore:
    """Every chunk of the file's recording."""
    return RrdReader(path).stream().collect()


def entity_paths(store: ChunkStore) -> set[str]:
    """The entity paths holding data (rerun's own ``/__properties`` left out)."""
    return {c.entity_path.lstrip("/") for c in store.stream()} - {"__properties"}


def rows(store: ChunkStore, entity: str, timeline: str | None = "utc") -> pa.Table:
    """The entity's rows on one timeline (None: its static rows), sorted by time."""
    table = store.reader(index=timeline, contents=f"/{entity}").to_arrow_table()
    return table if timeline is None else table.sort_by(timeline)


def verify(path: Path) -> subprocess.CompletedProcess[str]:
    """``rerun rrd verify FILE``."""
    return subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120, check=False)
