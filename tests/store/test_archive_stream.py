"""The archive is written as a stream into its file: what write_archive returns is the file's own sha256 and size."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import pyarrow.fs as pafs

from windscope.schemas.manifest import MANIFEST_NAME
from windscope.schemas.streams import reader_schema
from windscope.store.archive import RawFile, read_attachments, write_archive
from windscope.store.commit import read_flight
from windscope.store.plan import manifest_plans


def test_the_streamed_archive_is_hashed_as_written_and_keeps_every_raw_byte(
    quick_campaign: Path, tmp_path: Path
) -> None:
    data = read_flight(manifest_plans(quick_campaign / MANIFEST_NAME, None)[0], lambda _message: None, [])
    # A raw file of several MiB, larger than the writer's 1 MiB chunks, beside the flight's own.
    big = os.urandom(5 << 20)
    raw = [*data.raw.values(), RawFile("extra/big.bin", "extra", "dataflash", hashlib.sha256(big).hexdigest(), big)]
    path = tmp_path / "archive" / "flight.mcap"
    sha, size = write_archive(
        pafs.LocalFileSystem(),
        str(path),
        raw,
        data.devices,
        position=reader_schema("position").empty_table(),
        pose_attitude=None,
        facts={"campaign": "c", "flight": "f"},
        stations=frozenset(data.plan.stations),
    )
    written = path.read_bytes()
    assert (sha, size) == (hashlib.sha256(written).hexdigest(), len(written))
    assert sorted(p.name for p in path.parent.iterdir()) == ["flight.mcap"]  # the .partial was moved into place
    back = {name: content for name, content, _ in read_attachments(pafs.LocalFileSystem(), str(path))}
    assert back == {r.name: r.data for r in raw}
