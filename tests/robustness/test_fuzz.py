"""Damaged copies of small logs of every format: cut at any offset, bytes flipped, garbage inserted, a stretch
duplicated. Whatever the damage, only a WindscopeError (naming the file) may escape, strict mode agrees with
lenient mode whenever it does not raise, and every row decoded from the bytes before the damage is still there.

The reference for "the bytes before the damage" is the same log cut at the damage offset: records entirely
before it are intact, so every row read from that prefix must be in the damaged file's rows too. In text
formats a line is intact only with its newline, so the prefix ends at the last newline before the damage.
One documented exception: damage inside a ULog's definitions section makes pyulog give up on the whole file
(CorruptFileError in both modes); see SECURITY.md.
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from logs import FORMATS, Format
from read_rows import Rows, rows

from windscope.errors import WindscopeError
from windscope.ingest.report import ReadResult

DEFAULT_CASES = 75  # per damage kind: 4 kinds, 300 cases per format in `make test`
SLOW_CASES = 300  # per damage kind: 1,200 cases per format with `-m slow`


class Subject:
    """One format's pristine log and a scratch copy of it that each case overwrites."""

    def __init__(self, fmt: Format, folder: Path) -> None:
        folder.mkdir()
        self.fmt = fmt
        self.folder = folder
        self.path = fmt.build(folder)
        self.data = self.path.read_bytes()

    def read(self, data: bytes, *, strict: bool = False) -> ReadResult:
        self.path.write_bytes(data)
        return self.fmt.read(self.path, strict=strict)

    def outcome(self, data: bytes, *, strict: bool = False) -> ReadResult | WindscopeError:
        try:
            return self.read(data, strict=strict)
        except WindscopeError as err:
            assert str(self.folder) in str(err), f"the error does not name the file: {err}"
            return err


@pytest.fixture(scope="module", params=sorted(FORMATS))
def subject(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Subject:
    return Subject(FORMATS[request.param], tmp_path_factory.mktemp("fuzz") / request.param)


def check(subject: Subject, damaged: bytes, intact_prefix: int) -> None:
    lenient = subject.outcome(damaged)
    strict = subject.outcome(damaged, strict=True)
    if isinstance(lenient, ReadResult) and isinstance(strict, ReadResult):
        assert rows(strict) == rows(lenient)
    if isinstance(strict, ReadResult):
        assert not isinstance(lenient, WindscopeError), "lenient mode raised where strict mode read the file"
    if subject.fmt.text:
        intact_prefix = subject.data.rfind(b"\n", 0, intact_prefix) + 1
    before = subject.outcome(subject.data[:intact_prefix])
    if isinstance(before, WindscopeError):
        return
    expected = rows(before)
    if isinstance(lenient, WindscopeError) and intact_prefix <= subject.fmt.definitions_end(subject.data):
        return
    if isinstance(lenient, WindscopeError):
        assert not expected, f"lenient read raised {lenient} and lost {sum(expected.values())} intact rows"
        return
    lost = expected - rows(lenient)
    assert not lost, f"rows before byte {intact_prefix} lost: {list(lost)[:3]}"


def truncation(data: bytes) -> st.SearchStrategy[tuple[bytes, int]]:
    return st.integers(0, len(data)).map(lambda cut: (data[:cut], cut))


def flips(data: bytes) -> st.SearchStrategy[tuple[bytes, int]]:
    def apply(changes: list[tuple[int, int]]) -> tuple[bytes, int]:
        out = bytearray(data)
        for offset, value in changes:
            out[offset] = value
        return bytes(out), min(offset for offset, _ in changes)

    return st.lists(st.tuples(st.integers(0, len(data) - 1), st.integers(0, 255)), min_size=1, max_size=4).map(apply)


def garbage(data: bytes) -> st.SearchStrategy[tuple[bytes, int]]:
    return st.tuples(st.integers(0, len(data)), st.binary(min_size=1, max_size=64)).map(
        lambda case: (data[: case[0]] + case[1] + data[case[0] :], case[0])
    )


def duplicate(data: bytes) -> st.SearchStrategy[tuple[bytes, int]]:
    """A stretch of the file written twice in a row, as a logger retrying a block does."""

    def apply(bounds: tuple[int, int]) -> tuple[bytes, int]:
        start, end = sorted(bounds)
        return data[:end] + data[start:end] + data[end:], end

    return st.tuples(st.integers(0, len(data)), st.integers(0, len(data))).map(apply)


DAMAGE: dict[str, Callable[[bytes], st.SearchStrategy[tuple[bytes, int]]]] = {
    "truncation": truncation,
    "flips": flips,
    "garbage": garbage,
    "duplicate": duplicate,
}


def run(subject: Subject, kind: str, cases: int) -> None:
    @settings(max_examples=cases)
    @given(st.data())
    def case(data: st.DataObject) -> None:
        damaged, intact_prefix = data.draw(DAMAGE[kind](subject.data))
        check(subject, damaged, intact_prefix)

    case()


@pytest.mark.parametrize("kind", sorted(DAMAGE))
def test_damage(subject: Subject, kind: str) -> None:
    run(subject, kind, DEFAULT_CASES)


@pytest.mark.slow
@pytest.mark.parametrize("kind", sorted(DAMAGE))
def test_damage_slow(subject: Subject, kind: str) -> None:
    run(subject, kind, SLOW_CASES)


def test_every_cut_of_every_log(subject: Subject) -> None:
    """Exhaustive truncation: each cut keeps every row of every shorter cut."""
    step = max(1, len(subject.data) // 400)
    previous: Rows = collections.Counter()
    for cut in [*range(0, len(subject.data), step), len(subject.data)]:
        outcome = subject.outcome(subject.data[:cut])
        current = rows(outcome) if isinstance(outcome, ReadResult) else collections.Counter()
        assert not previous - current, f"cut at {cut} lost rows that a shorter cut kept"
        previous = current
    assert previous == rows(subject.read(subject.data))
