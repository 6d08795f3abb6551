"""What a reader returns: canonical stream tables, the device's own clock model, and an ingest report."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, NamedTuple

import pyarrow as pa

from windscope.ingest.clock import ClockModel

__all__ = ["MAX_CORRUPT_RANGES", "IngestReport", "ReadResult"]

MAX_CORRUPT_RANGES = 100


@dataclass
class IngestReport:
    """What a reader did with one file: what it read, what it dropped and why, where the damage was.

    ``records`` counts records (messages, lines) read per record type; ``dropped`` counts records or
    lines not turned into rows, per reason (``"checksum"``, ``"status 01"``, ``"nmea"``...);
    ``corrupt_ranges`` lists ``(start, end)`` byte ranges skipped while resynchronising, in file order: ranges that
    touch or overlap are merged, and only the first :data:`MAX_CORRUPT_RANGES` are kept, so that a hostile file
    cannot make the report (which the catalog stores) grow with it; ``corrupt_ranges_omitted`` counts the rest and
    ``corrupt_bytes`` counts the bytes of all of them. Readers add ranges with :meth:`add_corrupt_range`.
    """

    path: str
    format: str
    size_bytes: int
    records: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    corrupt_ranges: list[tuple[int, int]] = field(default_factory=list)
    truncated: bool = False
    warnings: list[str] = field(default_factory=list)
    corrupt_ranges_omitted: int = 0
    corrupt_bytes: int = 0
    _last_corrupt_end: int = field(default=-1, repr=False, compare=False)

    def add_corrupt_range(self, start: int, end: int) -> None:
        """Note the bytes ``start`` to ``end`` as skipped (ranges arrive in file order)."""
        touches = start <= self._last_corrupt_end
        self.corrupt_bytes += max(end - max(start, self._last_corrupt_end), 0)
        if touches and not self.corrupt_ranges_omitted:
            first, last = self.corrupt_ranges[-1]
            self.corrupt_ranges[-1] = (first, max(last, end))
        elif not touches and len(self.corrupt_ranges) < MAX_CORRUPT_RANGES:
            self.corrupt_ranges.append((start, end))
        elif not touches:
            self.corrupt_ranges_omitted += 1
        self._last_corrupt_end = max(self._last_corrupt_end, end)

    def count(self, record: str, n: int = 1) -> None:
        self.records[record] = self.records.get(record, 0) + n

    def drop(self, reason: str, n: int = 1) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + n

    @property
    def clean(self) -> bool:
        return not (
            self.dropped or self.corrupt_ranges or self.corrupt_ranges_omitted or self.truncated or self.warnings
        )

    def to_dict(self) -> dict[str, Any]:
        document = asdict(self)
        del document["_last_corrupt_end"]
        return document


class ReadResult(NamedTuple):
    """A reader's answer: stream name -> table (``reader_schema(stream)``), the report, the clock model.

    ``clock`` maps the device clock to UTC from the file's own time information (GPS week and ms,
    the logger's stamps, an RTC start time); ``None`` when the file has none. The time base refines it.
    """

    streams: dict[str, pa.Table]
    report: IngestReport
    clock: ClockModel | None
