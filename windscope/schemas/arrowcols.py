"""Arrow arrays, scalars and tables built from numpy and Python values by their buffers.

pyarrow imports pandas, when it is installed, the first time it is handed anything that is not already Arrow
(``pa.array``, ``pa.scalar``, a Python value given to a compute function, ``Table.from_pylist``,
``Schema.empty_table``...) and on any ``to_numpy``, to see whether it was handed pandas objects: 34-39 MB of peak
RSS for an ingest that never uses pandas (benchmarks/RESULTS.md, issue 12). Everything the ingest builds goes through
here instead, and hands pyarrow buffers: fixed-width values zero-copy (the Arrow buffer keeps the ndarray alive),
booleans and validity as little-endian bitmaps, strings as offsets and UTF-8 bytes. The values are those
``pa.array`` gives; types that are not fixed-width numbers, booleans or strings are refused rather than guessed.

It lives in ``schemas``, the lowest layer that builds Arrow data: its MCAP encoder uses it, and every layer above.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa

__all__ = [
    "EMPTY_STRING",
    "FALSE",
    "TRUE",
    "column",
    "empty_table",
    "from_numpy",
    "repeated_strings",
    "rows_table",
    "scalar",
    "strings",
    "to_numpy",
]

_INT32_MAX = (1 << 31) - 1


def _bitmap(bits: npt.NDArray[np.bool_]) -> pa.Buffer:
    return pa.py_buffer(np.packbits(bits, bitorder="little"))


def from_numpy(
    values: npt.NDArray[Any],
    type: pa.DataType | None = None,
    *,
    null: npt.NDArray[np.bool_] | None = None,
    nan_is_null: bool = False,
) -> pa.Array:
    """An Arrow array of a one-dimensional numeric or boolean ndarray, as ``pa.array(values, type, mask=null,
    from_pandas=nan_is_null)`` gives it.

    Args:
        values: booleans, integers or floats, any byte order and strides (copied only when not native and
            contiguous).
        type: the Arrow type; the values are cast to it as ``pa.array`` does (safely). None: the dtype's own type.
        null: True where the value is null.
        nan_is_null: NaN is null (float values).

    Raises:
        TypeError: ``values`` is not of a numeric or boolean dtype, or not one-dimensional.
    """
    if values.ndim != 1 or values.dtype.kind not in "biuf":
        raise TypeError(f"from_numpy takes one-dimensional numbers or booleans, not {values.dtype} {values.shape}")
    native = np.ascontiguousarray(values, dtype=values.dtype.newbyteorder("="))
    valid = None if null is None else ~np.asarray(null, dtype=bool)
    if nan_is_null and native.dtype.kind == "f":
        not_nan = ~np.isnan(native)
        valid = not_nan if valid is None else valid & not_nan
    null_count = 0 if valid is None else len(native) - int(np.count_nonzero(valid))
    validity = _bitmap(valid) if valid is not None and null_count else None
    data = _bitmap(native) if native.dtype.kind == "b" else pa.py_buffer(native)
    own_type = pa.bool_() if native.dtype.kind == "b" else pa.from_numpy_dtype(native.dtype)
    array = pa.Array.from_buffers(own_type, len(native), [validity, data], null_count=null_count)
    return array if type is None or type.equals(own_type) else array.cast(type)


def column(
    values: pa.Array | pa.ChunkedArray | npt.NDArray[Any] | Sequence[Any],
    type: pa.DataType,
    *,
    nan_is_null: bool = False,
) -> pa.Array:
    """An array of ``type`` from Arrow values (cast), an ndarray (:func:`from_numpy`) or a sequence of Python
    values (booleans, numbers, strings, None: null), as ``pa.array(values, type, from_pandas=nan_is_null)`` gives it.
    """
    if isinstance(values, pa.ChunkedArray):
        values = values.combine_chunks()
    if isinstance(values, pa.Array):
        return values.cast(type)
    if isinstance(values, np.ndarray) and values.dtype.kind in "biuf":
        return from_numpy(values, type, nan_is_null=nan_is_null)
    items = values.tolist() if isinstance(values, np.ndarray) else list(values)
    if nan_is_null:
        items = [None if isinstance(v, float) and math.isnan(v) else v for v in items]
    return _column(items, type)


def to_numpy(values: pa.Array | pa.ChunkedArray) -> npt.NDArray[Any]:
    """An ndarray of an Arrow array, as ``values.to_numpy(zero_copy_only=False)`` gives it (which imports pandas).

    Numbers without nulls are a read-only view of the Arrow buffer (of one chunk; chunks are concatenated);
    with nulls they are floats, NaN where null. Booleans are unpacked (an object array with None where null);
    strings are an object array of str and None.

    Raises:
        TypeError: not a numeric, boolean or string array.
    """
    if isinstance(values, pa.ChunkedArray):
        chunks = [to_numpy(chunk) for chunk in values.chunks]
        if not chunks:
            return to_numpy(pa.nulls(0, values.type))
        return chunks[0] if len(chunks) == 1 else np.concatenate(chunks)
    kind = values.type
    count, start = len(values), values.offset
    if pa.types.is_string(kind) or pa.types.is_large_string(kind):
        return np.array(values.to_pylist(), dtype=object)
    if pa.types.is_boolean(kind):
        data: npt.NDArray[Any] = _unpacked(values.buffers()[1], start, count)
    elif pa.types.is_integer(kind) or pa.types.is_floating(kind):
        dtype = np.dtype(kind.to_pandas_dtype())  # the numpy twin of a fixed-width type
        buffer = values.buffers()[1]
        if buffer is None or count == 0:
            data = np.zeros(0, dtype=dtype)
        else:
            data = np.frombuffer(buffer, dtype=dtype, count=count, offset=start * dtype.itemsize)
    else:
        raise TypeError(f"to_numpy takes numeric, boolean or string arrays, not {kind}")
    if not values.null_count:
        return data
    null = ~_unpacked(values.buffers()[0], start, count)
    if data.dtype.kind == "b":
        with_nulls: npt.NDArray[Any] = data.astype(object)
        with_nulls[null] = None
    else:
        with_nulls = data.astype(np.float64 if data.dtype.kind in "iu" else data.dtype)
        with_nulls[null] = np.nan
    return with_nulls


def _unpacked(bitmap: pa.Buffer, start: int, count: int) -> npt.NDArray[np.bool_]:
    bits = np.unpackbits(np.frombuffer(bitmap, dtype=np.uint8), bitorder="little", count=start + count)
    return bits[start:].astype(bool)


def strings(values: Iterable[str | None]) -> pa.Array:
    """An Arrow ``string`` array of Python strings (None: null), as ``pa.array(values, pa.string())`` gives it."""
    items = list(values)
    if not all(s is None or isinstance(s, str) for s in items):
        raise TypeError("strings takes Python strings (or None) only")
    encoded = [b"" if s is None else s.encode("utf-8") for s in items]
    lengths = np.fromiter((len(b) for b in encoded), dtype=np.int64, count=len(encoded))
    offsets = np.zeros(len(encoded) + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    if offsets[-1] > _INT32_MAX:
        raise ValueError(f"{offsets[-1]} bytes of text do not fit one Arrow string array (at most {_INT32_MAX})")
    valid = np.fromiter((s is not None for s in items), dtype=bool, count=len(items))
    null_count = len(items) - int(np.count_nonzero(valid))
    buffers = [
        _bitmap(valid) if null_count else None,
        pa.py_buffer(offsets.astype(np.int32)),
        pa.py_buffer(b"".join(encoded)),
    ]
    return pa.Array.from_buffers(pa.string(), len(items), buffers, null_count=null_count)


def repeated_strings(value: str, count: int) -> pa.Array:
    """An Arrow ``string`` array holding ``value`` ``count`` times."""
    encoded = value.encode("utf-8")
    if len(encoded) * count > _INT32_MAX:
        raise ValueError(f"{count} copies of a {len(encoded)}-byte string do not fit one Arrow string array")
    offsets = np.arange(count + 1, dtype=np.int32) * np.int32(len(encoded))
    return pa.Array.from_buffers(pa.string(), count, [None, pa.py_buffer(offsets), pa.py_buffer(encoded * count)])


def scalar(value: bool | int | float | str | None, type: pa.DataType) -> pa.Scalar:
    """An Arrow scalar of ``type`` holding a Python value, for compute functions (which would convert it
    through ``pa.scalar``)."""
    return _column([value], type)[0]


def _column(values: Sequence[Any], type: pa.DataType) -> pa.Array:
    """An array of ``type`` from Python values (None: null), for the types bookkeeping rows hold."""
    null = np.fromiter((v is None for v in values), dtype=bool, count=len(values))
    if pa.types.is_string(type) or pa.types.is_large_string(type):
        return strings(values).cast(type)
    if pa.types.is_null(type):
        return pa.nulls(len(values))
    if pa.types.is_boolean(type):
        numbers: npt.NDArray[Any] = np.array([bool(v) if v is not None else False for v in values], dtype=bool)
    elif pa.types.is_integer(type):
        numbers = np.array([operator.index(v) if v is not None else 0 for v in values], dtype=np.int64)
    elif pa.types.is_floating(type):
        numbers = np.array([float(v) if v is not None else 0.0 for v in values], dtype=np.float64)
    else:
        raise TypeError(f"no conversion of Python values to Arrow {type} here: only booleans, numbers and strings")
    return from_numpy(numbers, type, null=null if null.any() else None)


def rows_table(rows: Sequence[Mapping[str, Any]], schema: pa.Schema) -> pa.Table:
    """A table of ``schema`` from rows of Python values, as ``pa.Table.from_pylist(rows, schema=schema)`` gives it
    (a key a row lacks is null); booleans, numbers and strings only."""
    return pa.Table.from_arrays([_column([row.get(f.name) for row in rows], f.type) for f in schema], schema=schema)


def empty_table(schema: pa.Schema) -> pa.Table:
    """A table of ``schema`` without rows, as ``schema.empty_table()`` gives it."""
    return pa.Table.from_arrays([pa.nulls(0, f.type) for f in schema], schema=schema)


#: The scalars compute functions are most often given (``fill_null``, comparisons with the empty string).
TRUE = scalar(True, pa.bool_())
FALSE = scalar(False, pa.bool_())
EMPTY_STRING = scalar("", pa.string())
