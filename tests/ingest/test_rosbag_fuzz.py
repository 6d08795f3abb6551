"""Damaged ROS 2 bags (the robustness suite's rules, tests/robustness/test_fuzz.py): a storage file cut at any offset,
bytes flipped, garbage inserted. Only a WindscopeError naming the file may escape, strict mode agrees with lenient
mode whenever it does not raise, and for MCAP every row read from the bytes before the damage is still there.

The reference for "the bytes before the damage" is the file cut at the damage offset. SQLite3 has no such prefix
property: a database cut anywhere loses its last pages, where SQLite keeps the tables' roots, so a cut file is
unreadable as a whole (the reader says so in one line); for it only the first two rules are checked.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from read_rows import rows
from rosbag_support import Flight, write_bag

from windscope.errors import WindscopeError
from windscope.ingest.report import ReadResult
from windscope.ingest.rosbag import read

DEFAULT_CASES = 25  # per damage kind and storage: 150 cases in `make test`
SLOW_CASES = 300
TOPICS = {"/imu", "/fix", "/rosout", "/odom"}


class Subject:
    """One storage file of a small bag, and a scratch copy that each case overwrites."""

    def __init__(self, storage: str, folder: Path) -> None:
        bag = write_bag(folder / "bag", storage=storage, flight=Flight(n=6), only=TOPICS)
        (self.pristine,) = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
        self.data = self.pristine.read_bytes()
        self.storage = storage
        self.path = folder / f"damaged{self.pristine.suffix}"

    def outcome(self, data: bytes, *, strict: bool = False) -> ReadResult | WindscopeError:
        self.path.write_bytes(data)
        try:
            return read(self.path, strict=strict)
        except WindscopeError as err:
            assert str(self.path) in str(err), f"the error does not name the file: {err}"
            assert "\n" not in str(err)
            return err


@pytest.fixture(scope="module", params=["mcap", "sqlite3"])
def subject(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Subject:
    return Subject(request.param, tmp_path_factory.mktemp(f"fuzz-{request.param}"))


def check(subject: Subject, damaged: bytes, intact_prefix: int) -> None:
    lenient = subject.outcome(damaged)
    strict = subject.outcome(damaged, strict=True)
    if isinstance(lenient, ReadResult) and isinstance(strict, ReadResult):
        assert rows(strict) == rows(lenient)
    if isinstance(strict, ReadResult):
        assert not isinstance(lenient, WindscopeError), "lenient mode raised where strict mode read the file"
    if subject.storage != "mcap":
        return
    prefix = subject.outcome(subject.data[:intact_prefix])
    if isinstance(prefix, ReadResult):
        assert isinstance(lenient, ReadResult), "a damaged file lost what its intact prefix gives"
        missing = rows(prefix) - rows(lenient)
        assert not missing, f"rows before the damage were lost: {list(missing)[:3]}"


_FUZZ = settings(
    max_examples=DEFAULT_CASES,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.data_too_large],
)


@_FUZZ
@given(data=st.data())
def test_a_cut_bag(subject: Subject, data: st.DataObject) -> None:
    cut = data.draw(st.integers(0, len(subject.data)))
    check(subject, subject.data[:cut], cut)


@_FUZZ
@given(data=st.data())
def test_flipped_bytes(subject: Subject, data: st.DataObject) -> None:
    damaged = bytearray(subject.data)
    offsets = data.draw(st.lists(st.integers(0, len(damaged) - 1), min_size=1, max_size=4))
    for offset in offsets:
        damaged[offset] ^= data.draw(st.integers(1, 255))
    check(subject, bytes(damaged), min(offsets))


@_FUZZ
@given(data=st.data())
def test_garbage_inserted(subject: Subject, data: st.DataObject) -> None:
    offset = data.draw(st.integers(0, len(subject.data)))
    garbage = data.draw(st.binary(min_size=1, max_size=64))
    check(subject, subject.data[:offset] + garbage + subject.data[offset:], offset)


@pytest.mark.slow
@settings(_FUZZ, max_examples=SLOW_CASES)
@given(data=st.data())
def test_many_damages_slow(subject: Subject, data: st.DataObject) -> None:
    damaged = bytearray(subject.data)
    kind = data.draw(st.sampled_from(["cut", "flip", "insert"]))
    offset = data.draw(st.integers(0, len(damaged) - 1))
    if kind == "cut":
        check(subject, bytes(damaged[:offset]), offset)
    elif kind == "flip":
        damaged[offset] ^= data.draw(st.integers(1, 255))
        check(subject, bytes(damaged), offset)
    else:
        garbage = data.draw(st.binary(min_size=1, max_size=256))
        check(subject, bytes(damaged[:offset]) + garbage + bytes(damaged[offset:]), offset)
