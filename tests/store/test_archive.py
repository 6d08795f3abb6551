"""MCAP archive: byte-exact attachments, decodable channels, rerun check and convert; the .proto agrees."""

from __future__ import annotations

import hashlib
import re
import subprocess
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from windscope.errors import WarehouseError
from windscope.schemas import mcap as schemas
from windscope.store.archive import read_attachments
from windscope.store.ingest import IngestSummary
from windscope.store.layout import Warehouse
from windscope.store.tables import read_table

RERUN = Path(__file__).resolve().parents[2] / ".venv" / "bin" / "rerun"
PROTO = Path(schemas.__file__).with_name(schemas.PROTO_FILE)


def _archive(root: Path) -> Path:
    return root / "archive" / "quick-sim" / "2022-01-28_f1.mcap"


def test_attachments_are_the_raw_files_byte_for_byte(
    quick_campaign: Path, quick_warehouse: tuple[Path, IngestSummary]
) -> None:
    wh = Warehouse.at(quick_warehouse[0])
    attachments = list(read_attachments(wh.fs, str(_archive(quick_warehouse[0]))))
    assert len(attachments) == 5
    for name, data, metadata in attachments:
        original = (quick_campaign / name).read_bytes()
        assert data == original
        assert metadata["sha256"] == hashlib.sha256(original).hexdigest()


def test_channels_decode_to_the_table_values(quick_warehouse: tuple[Path, IngestSummary]) -> None:
    root = quick_warehouse[0]
    with open(_archive(root), "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages(topics=["/stations/sonic_b/wind", "/rover/gnss"]))
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    wind = read_table(Warehouse.at(root), "wind_ref", flights=[("quick-sim", "2022-01-28_f1")])
    wind = wind.filter(pa.compute.equal(wind["source"], "sonic_b"))
    messages = [m for _, channel, _, m in decoded if channel.topic == "/stations/sonic_b/wind"]
    assert len(messages) == wind.num_rows
    np.testing.assert_array_equal([m.wind_e for m in messages], wind["wind_e"].to_numpy())
    np.testing.assert_array_equal([m.utc_ns for m in messages], wind["utc_ns"].to_numpy())
    assert any(channel.topic == "/rover/gnss" and type(m).__name__ == "LocationFix" for _, channel, _, m in decoded)
    assert metadata["windscope"]["campaign"] == "quick-sim"


def test_rerun_checks_and_converts_the_archive(quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path) -> None:
    archive = _archive(quick_warehouse[0])
    subprocess.run([RERUN, "analytics", "disable"], capture_output=True, check=False)
    checked = subprocess.run([RERUN, "mcap", "check", archive], capture_output=True, text=True, check=False)
    assert checked.returncode == 0, checked.stdout + checked.stderr
    rrd = tmp_path / "f1.rrd"
    subprocess.run([RERUN, "mcap", "convert", archive, "-o", rrd], capture_output=True, check=True)
    printed = subprocess.run([RERUN, "rrd", "print", rrd], capture_output=True, text=True, check=True).stdout
    assert re.search(r"/rover/gnss - data columns: \[.*GeoPoints:positions", printed)
    assert re.search(r"/drone/pose - data columns: \[.*InstancePoses3D:translations", printed)
    assert re.search(r"/tf - data columns: \[.*Transform3D:translation", printed)


def test_proto_text_and_runtime_descriptors_agree() -> None:
    text = PROTO.read_text()
    declared: dict[str, list[tuple[str, str, int]]] = {}
    for name, body in re.findall(r"message (\w+) \{(.*?)\}", text, re.S):
        declared[name] = [(kind, field, int(n)) for kind, field, n in re.findall(r"(\w+) (\w+) = (\d+);", body)]
    assert set(declared) == set(schemas.MESSAGES)
    for name in schemas.MESSAGES:
        descriptor = schemas.message_class(name).DESCRIPTOR
        runtime = [(schemas.MESSAGES[name][f.number - 1][1], f.name, f.number) for f in descriptor.fields]
        assert runtime == declared[name]
    assert re.search(r"^package windscope;", text, re.M)


def test_columnar_encoding_matches_the_protobuf_library() -> None:
    cls = schemas.message_class("Imu")
    table = pa.table(
        {
            "utc_ns": [1_600_000_000_000_000_000, -5],
            "device_ns": [0, 7],
            "instance": [1, 0],
            "acc_x": [1.5, 0.0],
            "acc_y": [-2.0, 3.0],
            "acc_z": [9.81, 0.0],
            "gyr_x": [0.1, 0.0],
            "gyr_y": [0.0, 0.2],
            "gyr_z": [0.3, 0.0],
            "temperature": [None, 21.0],
        }
    )
    encoded, size = schemas.encode_rows("Imu", table)
    first = cls.FromString(encoded[0].tobytes())
    assert first.utc_ns == 1_600_000_000_000_000_000 and first.acc_z == 9.81 and np.isnan(first.temperature)
    second = cls(utc_ns=-5, device_ns=7, acc_y=3.0, gyr_y=0.2, temperature=21.0)
    assert cls.FromString(encoded[1].tobytes()) == second
    assert size == len(encoded[1].tobytes())


def test_unreadable_archive_is_a_warehouse_error(tmp_path: Path) -> None:
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"not an mcap file at all")
    wh = Warehouse.at(tmp_path)
    with pytest.raises(WarehouseError, match=r"archive is not a readable MCAP file.*re-ingest its flight"):
        list(read_attachments(wh.fs, str(broken)))
