"""Stream schemas carry units, frames and the schema version as metadata."""

from __future__ import annotations

import pyarrow as pa

from windscope.schemas.streams import CONTEXT_FIELDS, SCHEMA_VERSION, STREAMS, empty_table, reader_schema, stored_schema

EXPECTED = {"imu", "attitude", "gnss", "position", "rotors", "wind_ref", "events", "params"}


def test_every_stream_of_the_design_exists_with_time_columns_first() -> None:
    assert set(STREAMS) == EXPECTED
    for name in STREAMS:
        schema = reader_schema(name)
        assert schema.names[:2] == ["utc_ns", "device_ns"]
        assert schema.field("utc_ns").type == pa.int64()
        assert schema.metadata[b"windscope.schema_version"] == SCHEMA_VERSION.encode()


def test_stored_schema_prefixes_the_context_columns() -> None:
    for name in STREAMS:
        stored = stored_schema(name)
        assert stored.names[: len(CONTEXT_FIELDS)] == ["campaign", "flight", "source"]
        assert stored.names[len(CONTEXT_FIELDS) :] == reader_schema(name).names


def test_physical_fields_have_units_and_frames() -> None:
    imu = reader_schema("imu")
    assert imu.field("acc_z").metadata == {
        b"unit": b"m/s^2",
        b"frame": b"FLU body",
        b"doc": imu.field("acc_z").metadata[b"doc"],
    }
    assert reader_schema("attitude").field("yaw").metadata[b"unit"] == b"rad"
    assert reader_schema("wind_ref").field("wind_e").metadata[b"frame"] == b"ENU"
    for name in STREAMS:
        for field in reader_schema(name):
            if field.type == pa.float64():
                assert field.metadata[b"doc"], f"{name}.{field.name} has no description"


def test_empty_tables_have_the_schema() -> None:
    assert empty_table("rotors").schema == reader_schema("rotors")
    assert empty_table("rotors").num_rows == 0
