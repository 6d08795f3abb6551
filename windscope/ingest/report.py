"""What a reader returns: canonical stream tables, the device's own clock model, and an ingest report."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, NamedTuple

import pyarrow as pa

from windscope.ingest.clock import ClockModel

__all__ = ["IngestReport", "ReadResult"]


@dataclass
class IngestReport:
    """What a reader did with one file: what it read, what it dropped and why, where the damage was.

    ``records`` counts records (messages, lines) read per record type; ``dropped`` counts records or
    lines not turned into rows, per reason (``"checksum"``, ``"status 01"``, ``"nmea"``...);
    ``corrupt_ranges`` lists ``(start, end)`` byte ranges skipped while resynchronising.
    """

    path: str
    format: str
    size_bytes: int
    records: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    corrupt_ranges: list[tuple[int, int]] = field(default_factory=list)
    truncated: bool = False
    warnings: list[str] = field(default_factory=list)

    def count(self, record: str, n: int = 1) -> None:
        self.records[record] = self.records.get(record, 0) + n

    def drop(self, reason: str, n: int = 1) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + n

    @property
    def clean(self) -> bool:
        return not (self.dropped or self.corrupt_ranges or self.truncated or self.warnings)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class ReadResult(NamedTuple):
    """A reader's answer: stream name -> table (``reader_schema(stream)``), the report, the clock model.

    ``clock`` maps the device clock to UTC from the file's own time information (GPS week and ms,
    the logger's stamps, an RTC start time); ``None`` when the file has none. The time base refines it.
    """

    streams: dict[str, pa.Table]
    report: IngestReport
    clock: ClockModel | None
