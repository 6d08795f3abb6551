"""Arrow data built from buffers equals what pyarrow's own conversions give (which import pandas, here installed)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from windscope.schemas import arrowcols

_DTYPES = [np.int8, np.uint8, np.int16, np.int32, np.int64, np.uint64, np.float16, np.float32, np.float64, np.bool_]


def _samples(dtype: type) -> list[np.ndarray]:
    values = (np.random.default_rng(1).random(37) * 100).astype(dtype)
    swapped = values.astype(values.dtype.newbyteorder(">" if values.dtype.byteorder != ">" else "<"))
    return [values, values[::3], swapped, np.zeros(0, dtype)]


def _same(a: pa.Array, b: pa.Array) -> bool:
    return a.type == b.type and a.to_pylist() == b.to_pylist()


@pytest.mark.parametrize("dtype", _DTYPES)
def test_from_numpy_and_back_as_pyarrow_converts(dtype: type) -> None:
    for values in _samples(dtype):
        native = values.astype(values.dtype.newbyteorder("="))  # pyarrow refuses byte-swapped arrays
        for null in (None, np.arange(len(values)) % 3 == 0):
            ours = arrowcols.from_numpy(values, null=null)
            assert _same(ours, pa.array(native, mask=null))
            for piece in (ours, ours.slice(3), ours.slice(5, 7), pa.chunked_array([ours, ours.slice(2)])):
                expected = piece.to_numpy(zero_copy_only=False)
                got = arrowcols.to_numpy(piece)
                assert got.dtype == expected.dtype
                assert np.array_equal(got, expected, equal_nan=got.dtype.kind == "f")


def test_a_view_of_the_ndarray_stays_valid_after_the_ndarray_is_dropped() -> None:
    values = np.arange(1000, dtype=np.float64)
    array = arrowcols.from_numpy(values[::2])  # a copy (strided)
    zero_copy = arrowcols.from_numpy(values)
    del values
    assert array.to_pylist()[:3] == [0.0, 2.0, 4.0]
    assert zero_copy[999].as_py() == 999.0


def test_types_nan_and_casts_follow_pa_array() -> None:
    floats = np.array([1.0, np.nan, 3.0])
    for kind in (pa.float32(), pa.float64()):
        assert _same(arrowcols.from_numpy(floats, kind, nan_is_null=True), pa.array(floats, kind, from_pandas=True))
        assert arrowcols.from_numpy(floats, kind).null_count == 0
    assert _same(arrowcols.from_numpy(np.array([1, 2]), pa.uint8()), pa.array(np.array([1, 2]), pa.uint8()))
    with pytest.raises(pa.ArrowInvalid):
        arrowcols.from_numpy(np.array([1, 300]), pa.uint8())
    with pytest.raises(TypeError, match="one-dimensional numbers or booleans"):
        arrowcols.from_numpy(np.array(["a"]))


def test_strings_rows_and_empty_tables_follow_pyarrow() -> None:
    texts = ["a", None, "ééé", "", "xyz"]
    assert _same(arrowcols.strings(texts), pa.array(texts, pa.string()))
    assert _same(arrowcols.repeated_strings("ab", 4), pa.array(["ab"] * 4, pa.string()))
    assert list(arrowcols.to_numpy(arrowcols.strings(texts).slice(1))) == texts[1:]
    with pytest.raises(TypeError, match="Python strings"):
        arrowcols.strings([b"bytes"])  # type: ignore[list-item]
    schema = pa.schema(
        [
            pa.field("a", pa.string()),
            pa.field("b", pa.int64()),
            pa.field("c", pa.float64()),
            pa.field("d", pa.uint8()),
            pa.field("e", pa.bool_()),
        ],
        metadata={"k": "v"},
    )
    rows = [{"a": "x", "b": 1, "c": None, "d": 3, "e": True}, {"a": None, "b": None, "c": 2.5, "e": False}]
    ours, theirs = arrowcols.rows_table(rows, schema), pa.Table.from_pylist(rows, schema=schema)
    assert ours.equals(theirs) and ours.schema.equals(schema, check_metadata=True)
    empty = arrowcols.empty_table(schema)
    assert empty.equals(schema.empty_table()) and empty.schema.equals(schema, check_metadata=True)


def test_columns_and_scalars_follow_pa_array_and_pa_scalar() -> None:
    assert _same(arrowcols.column(np.array(["a", "b"]), pa.string()), pa.array(np.array(["a", "b"]), pa.string()))
    assert _same(arrowcols.column(["a", None], pa.large_string()), pa.array(["a", None], pa.large_string()))
    chunked = pa.chunked_array([pa.array([1.5], pa.float32()), pa.array([2.5], pa.float32())])
    assert _same(arrowcols.column(chunked, pa.float32()), pa.array([1.5, 2.5], pa.float32()))
    assert arrowcols.scalar(3.0, pa.float64()).equals(pa.scalar(3.0))
    assert arrowcols.scalar("x", pa.string()).equals(pa.scalar("x"))
    assert arrowcols.TRUE.equals(pa.scalar(True)) and arrowcols.EMPTY_STRING.equals(pa.scalar(""))
