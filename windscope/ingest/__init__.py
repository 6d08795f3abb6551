"""Readers of every raw format, format detection and the campaign time base.

The front door is :func:`read_any` (or :func:`read_campaign_file` for a file of a campaign): it detects the format
by content and calls the format's reader from :data:`READERS`, which imports a reader module only when a file of
its format is read (pymavlink, pyulog and polars are slow to import).
"""

from __future__ import annotations

from windscope.ingest.clock import ClockModel
from windscope.ingest.detect import FORMATS, detect, read_any, read_campaign_file
from windscope.ingest.registry import READERS, ReaderEntry
from windscope.ingest.report import IngestReport, ReadResult
from windscope.ingest.summary import summarize
from windscope.ingest.timebase import ClockEstimate, DeviceData, pool_drifts, sync_campaign, sync_flight

__all__ = [
    "FORMATS",
    "READERS",
    "ClockEstimate",
    "ClockModel",
    "DeviceData",
    "IngestReport",
    "ReadResult",
    "ReaderEntry",
    "detect",
    "pool_drifts",
    "read_any",
    "read_campaign_file",
    "summarize",
    "sync_campaign",
    "sync_flight",
]
