"""Warehouse MCAP archives are untrusted: records and chunks that claim more than the stated limits are refused
with one clear error, and no length field makes the reader allocate beyond the file's size."""

from __future__ import annotations

import io
import struct
from pathlib import Path

import pyarrow.fs as pafs
import pytest
from mcap.records import Attachment, Chunk
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from windscope.errors import WarehouseError
from windscope.store.archive import CHUNK_SIZE_LIMIT, RECORD_SIZE_LIMIT, read_attachments

RAW = b"\xa3\x95\x80" + bytes(range(86))


def _archive() -> bytes:
    """A small archive as ingest writes them: a zstd chunk of messages, then an attachment and its metadata."""
    buffer = io.BytesIO()
    writer = Writer(buffer, compression=CompressionType.ZSTD)
    writer.start(profile="", library="windscope-test")
    schema = writer.register_schema("raw", "jsonschema", b"{}")
    channel = writer.register_channel("/x", "json", schema)
    for stamp in range(50):
        writer.add_message(channel, stamp, b'{"v": 1}', stamp)
    writer.add_attachment(create_time=0, log_time=0, name="raw/a.bin", media_type="application/octet-stream", data=RAW)
    writer.add_metadata("attachment:raw/a.bin", {"size": str(len(RAW))})
    writer.finish()  # type: ignore[no-untyped-call]
    return buffer.getvalue()


def _offset_of(data: bytes, kind: type) -> int:
    """Where the first record of a kind starts (its opcode byte)."""
    source = io.BytesIO(data)
    records = StreamReader(source, emit_chunks=True).records
    while True:
        at = source.tell()
        if isinstance(next(records), kind):
            return at


def _read(tmp_path: Path, data: bytes) -> list[tuple[str, bytes, dict[str, str]]]:
    path = tmp_path / "flight.mcap"
    path.write_bytes(data)
    return list(read_attachments(pafs.LocalFileSystem(), str(path)))


def test_a_sound_archive_reads_back(tmp_path: Path) -> None:
    assert _read(tmp_path, _archive()) == [("raw/a.bin", RAW, {"size": str(len(RAW))})]


def test_a_chunk_claiming_more_than_the_limit_is_refused(tmp_path: Path) -> None:
    data = bytearray(_archive())
    chunk = _offset_of(bytes(data), Chunk)
    # Chunk record: opcode, length (u64), start time, end time, then the uncompressed size (u64).
    claim = CHUNK_SIZE_LIMIT + 1
    data[chunk + 25 : chunk + 33] = struct.pack("<Q", claim)
    with pytest.raises(
        WarehouseError,
        match=rf"flight\.mcap at byte {chunk}: an MCAP chunk claims {claim} bytes uncompressed, more than the limit "
        rf"of {CHUNK_SIZE_LIMIT}; the archive is damaged: re-ingest its flight",
    ):
        _read(tmp_path, bytes(data))


def test_a_record_longer_than_the_limit_is_refused(tmp_path: Path) -> None:
    data = bytearray(_archive())
    attachment = _offset_of(bytes(data), Attachment)
    claim = RECORD_SIZE_LIMIT + 1  # below mcap's own default limit of 4 GiB
    data[attachment + 1 : attachment + 9] = struct.pack("<Q", claim)
    with pytest.raises(WarehouseError, match=rf"at byte {attachment}: MCAP ATTACHMENT record has length {claim} that "):
        _read(tmp_path, bytes(data))


def test_a_length_inside_a_record_cannot_reach_past_the_file(tmp_path: Path) -> None:
    data = bytearray(_archive())
    attachment = _offset_of(bytes(data), Attachment)
    # After opcode, length, log and create time: name and media type (u32-prefixed), then the data length (u64).
    at = attachment + 25
    name_length = struct.unpack_from("<I", data, at)[0]
    at += 4 + name_length
    at += 4 + struct.unpack_from("<I", data, at)[0]
    data[at : at + 8] = struct.pack("<Q", 1 << 60)
    with pytest.raises(WarehouseError, match="archive is not a readable MCAP file"):
        _read(tmp_path, bytes(data))
