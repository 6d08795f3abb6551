"""windscope's own MCAP channel schemas (protobuf), built at run time, and a columnar encoder for them.

``windscope_mcap.proto`` beside this module is the documented source; there is no protoc here, so
:data:`MESSAGES` states the same fields as data and :func:`message_class` builds the descriptors with
``descriptor_pb2`` and ``message_factory`` (a test checks the two agree). Every field is fixed width (``sfixed64``
or ``double``), which lets :func:`encode_rows` encode whole Arrow columns with numpy, with the exact bytes the
protobuf library would produce for the same values (nulls are written as NaN).
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory  # type: ignore[import-untyped]

from windscope.schemas import arrowcols

__all__ = ["MESSAGES", "PACKAGE", "PROTO_FILE", "encode_rows", "message_class"]

PACKAGE = "windscope"
PROTO_FILE = "windscope_mcap.proto"

_ROTOR_FIELDS = tuple(f"rpm_{i}" for i in range(1, 9)) + tuple(f"pwm_{i}" for i in range(1, 9))

# message name -> ((field name, "sfixed64" | "double"), ...) in field-number order, numbers from 1.
MESSAGES: dict[str, tuple[tuple[str, str], ...]] = {
    "Imu": (
        ("utc_ns", "sfixed64"),
        ("device_ns", "sfixed64"),
        ("instance", "sfixed64"),
        *((name, "double") for name in ("acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z", "temperature")),
    ),
    "Rotors": (("utc_ns", "sfixed64"), ("device_ns", "sfixed64"), *((name, "double") for name in _ROTOR_FIELDS)),
    "StationWind": (
        ("utc_ns", "sfixed64"),
        ("device_ns", "sfixed64"),
        *((name, "double") for name in ("wind_e", "wind_n", "wind_u", "speed", "direction")),
        ("status", "sfixed64"),
        ("speed_of_sound", "double"),
        ("sonic_temperature", "double"),
    ),
}

_PROTO_TYPES = {
    "sfixed64": descriptor_pb2.FieldDescriptorProto.TYPE_SFIXED64,
    "double": descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
}
_WIRE_FIXED64 = 1


def _file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    proto = descriptor_pb2.FileDescriptorProto(name=PROTO_FILE, package=PACKAGE, syntax="proto3")
    for name, fields in MESSAGES.items():
        message = proto.message_type.add(name=name)
        for number, (field_name, kind) in enumerate(fields, start=1):
            message.field.add(
                name=field_name,
                number=number,
                type=_PROTO_TYPES[kind],
                label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL,
            )
    return proto


@cache
def _pool() -> descriptor_pool.DescriptorPool:
    pool = descriptor_pool.DescriptorPool()
    pool.Add(_file_descriptor())
    return pool


def message_class(name: str) -> Any:
    """The generated protobuf class of ``windscope.<name>`` (``Imu``, ``Rotors``, ``StationWind``)."""
    descriptor = _pool().FindMessageTypeByName(f"{PACKAGE}.{name}")
    return message_factory.GetMessageClass(descriptor)


def _tag(number: int) -> bytes:
    value = (number << 3) | _WIRE_FIXED64
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def encode_rows(name: str, table: pa.Table) -> tuple[npt.NDArray[np.uint8], int]:
    """Encode every row of ``table`` as one ``windscope.<name>`` message, all at once.

    Args:
        name: a key of :data:`MESSAGES`.
        table: holds a column for each field of the message (extra columns are ignored).

    Returns:
        ``(buffer, size)``: a ``(rows, size)`` uint8 array whose row ``i`` is the serialised message of row ``i``.
        Every field is written, including zeros, which the protobuf parser reads back to the same values.
    """
    fields = MESSAGES[name]
    tags = [_tag(number) for number in range(1, len(fields) + 1)]
    size = sum(len(tag) + 8 for tag in tags)
    out = np.empty((table.num_rows, size), dtype=np.uint8)
    at = 0
    for (field_name, kind), tag in zip(fields, tags, strict=True):
        out[:, at : at + len(tag)] = np.frombuffer(tag, dtype=np.uint8)
        at += len(tag)
        column = table.column(field_name)
        if kind == "double":
            values = arrowcols.to_numpy(column.cast(pa.float64())).astype("<f8", copy=False)
        else:
            zero = arrowcols.scalar(0, pa.int64())
            values = arrowcols.to_numpy(column.cast(pa.int64()).fill_null(zero)).astype("<i8", copy=False)
        out[:, at : at + 8] = np.ascontiguousarray(values).view(np.uint8).reshape(-1, 8)
        at += 8
    return out, size
