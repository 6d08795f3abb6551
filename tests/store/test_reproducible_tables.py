"""The same raw files give the same table bytes: an ingest run twice writes identical Parquet data files."""

from __future__ import annotations

import hashlib
from pathlib import Path

from windscope.schemas.streams import STREAMS
from windscope.store.ingest import ingest


def _data_files(root: Path) -> dict[tuple[str, str], str]:
    """sha256 of every stream table's data file, by (table, partition folder); Delta names files at random."""
    out: dict[tuple[str, str], str] = {}
    for stream in STREAMS:
        for path in sorted((root / "tables" / stream).rglob("*.parquet")):
            partition = path.parent.relative_to(root / "tables" / stream).as_posix()
            assert (stream, partition) not in out, "one data file per flight partition"
            out[stream, partition] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def test_stream_tables_are_byte_identical_run_to_run(quick_campaign: Path, tmp_path: Path) -> None:
    # Tables with several devices (two GNSS receivers, two anemometers, rotor speeds from two loggers) are where
    # the order used to change: the writer's threads took each device's block in their own order.
    first, second = tmp_path / "first", tmp_path / "second"
    ingest([quick_campaign], str(first))
    ingest([quick_campaign], str(second))
    files = _data_files(first)
    assert {stream for stream, _ in files} >= {"gnss", "wind_ref", "rotors", "position", "imu"}
    assert files == _data_files(second)
