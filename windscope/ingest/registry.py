"""The readers, one entry per raw format, each typed by the Protocol of its signature and imported when first used.

Every reader is ``read(path, *, strict=False, **its own options) -> ReadResult``. Five take no option at all
(:class:`BytesReader`); the Gill reader takes the station's ``north_offset_deg``, an unstamped log's ``rate_hz``
and the campaign's ``timezone`` (:class:`GillReader`); the mapped CSV reader takes the ``timezone``
(:class:`MappedReader`); the ROS 2 bag and MCAP reader takes the campaign's per-topic ``topics`` mapping
(:class:`RosbagReader`). Each entry names its options, so :func:`windscope.ingest.detect.read_any` can refuse one
the reader does not take, and the campaign facts its format needs, so
:func:`windscope.ingest.detect.read_campaign_file` passes each reader just those. A reader module is imported only
when a file of its format is read (pymavlink, pyulog and polars are slow to load).

**Bytes or path.** Every reader of one file (``takes_bytes``: DataFlash, ULog, tlog, UBX, Gill, RPM log, mapped
CSV) also takes a :class:`~windscope.ingest.common.RawSource`, so an ingest that has read and hashed a file hands
its bytes on instead of the reader reading the file again (pyulog seeks in the bytes; the mapped CSV reader still
reads its small mapping file beside the CSV). The ROS 2 bag reader opens its folder itself: :func:`call_reader`
gives it the source's path, and an ingest reads a bag's files twice (once into the archived tar, once to decode).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, cast

from windscope.errors import ReaderOptionError
from windscope.ingest.common import RawSource
from windscope.ingest.report import ReadResult
from windscope.schemas.manifest import TopicMapping

__all__ = [
    "READERS",
    "BytesReader",
    "GillReader",
    "MappedReader",
    "ReaderEntry",
    "RosbagReader",
    "call_reader",
]


class BytesReader(Protocol):
    """The DataFlash, ULog, tlog, UBX and rotor-speed readers: no options; a path or a file already read."""

    def __call__(self, path: str | Path | RawSource, *, strict: bool = False) -> ReadResult: ...


class GillReader(Protocol):
    """The Gill anemometer reader (:func:`windscope.ingest.gill.read`)."""

    def __call__(
        self,
        path: str | Path | RawSource,
        *,
        strict: bool = False,
        north_offset_deg: float = 0.0,
        rate_hz: float | None = None,
        timezone: str = "UTC",
    ) -> ReadResult: ...


class MappedReader(Protocol):
    """The mapped CSV reader (:func:`windscope.ingest.mapped.read`)."""

    def __call__(self, path: str | Path | RawSource, *, strict: bool = False, timezone: str = "UTC") -> ReadResult: ...


class RosbagReader(Protocol):
    """The ROS 2 bag and foreign MCAP reader (:func:`windscope.ingest.rosbag.read`); a bag may be a folder."""

    def __call__(
        self, path: str | Path, *, strict: bool = False, topics: Mapping[str, TopicMapping] | None = None
    ) -> ReadResult: ...


AnyReader = BytesReader | GillReader | MappedReader | RosbagReader


@dataclass(frozen=True)
class ReaderEntry:
    """One format's reader.

    Attributes:
        format: the name :func:`~windscope.ingest.detect.detect` returns.
        load: imports the reader module and returns its ``read``.
        options: the keyword options ``read`` takes besides ``strict``.
        campaign_facts: the options that are facts of the campaign (``north_offset_deg`` of a station,
            the campaign's ``timezone``), which :func:`read_campaign_file` passes when reading a campaign.
        takes_bytes: ``read`` also takes a :class:`~windscope.ingest.common.RawSource` (:class:`BytesReader`,
            :class:`GillReader`); otherwise it is given the source's path and opens the file itself.
    """

    format: str
    load: Callable[[], AnyReader]
    options: frozenset[str] = frozenset()
    campaign_facts: frozenset[str] = frozenset()
    takes_bytes: bool = False


def _dataflash() -> BytesReader:
    from windscope.ingest import dataflash

    return dataflash.read


def _ulog() -> BytesReader:
    from windscope.ingest import ulog

    return ulog.read


def _tlog() -> BytesReader:
    from windscope.ingest import tlog

    return tlog.read


def _ubx() -> BytesReader:
    from windscope.ingest import ubx

    return ubx.read


def _gill() -> GillReader:
    from windscope.ingest import gill

    return gill.read


def _rpm() -> BytesReader:
    from windscope.ingest import rpmlog

    return rpmlog.read


def _mapped() -> MappedReader:
    from windscope.ingest import mapped

    return mapped.read


def _rosbag() -> RosbagReader:
    from windscope.ingest import rosbag

    return rosbag.read


#: format -> reader, in the order :func:`~windscope.ingest.detect.detect` lists them.
READERS: dict[str, ReaderEntry] = {
    entry.format: entry
    for entry in (
        ReaderEntry("dataflash", _dataflash, takes_bytes=True),
        ReaderEntry("ulog", _ulog, takes_bytes=True),
        ReaderEntry("tlog", _tlog, takes_bytes=True),
        ReaderEntry("ubx", _ubx, takes_bytes=True),
        ReaderEntry(
            "gill",
            _gill,
            options=frozenset({"north_offset_deg", "rate_hz", "timezone"}),
            campaign_facts=frozenset({"north_offset_deg", "timezone"}),
            takes_bytes=True,
        ),
        ReaderEntry("rpm", _rpm, takes_bytes=True),
        ReaderEntry(
            "mapped-csv",
            _mapped,
            options=frozenset({"timezone"}),
            campaign_facts=frozenset({"timezone"}),
            takes_bytes=True,
        ),
        ReaderEntry("rosbag2", _rosbag, options=frozenset({"topics"}), campaign_facts=frozenset({"topics"})),
        ReaderEntry("mcap", _rosbag, options=frozenset({"topics"}), campaign_facts=frozenset({"topics"})),
    )
}


def call_reader(
    entry: ReaderEntry, path: str | Path | RawSource, *, strict: bool, options: dict[str, Any]
) -> ReadResult:
    """Read ``path`` with ``entry``'s reader and ``options``, refusing an option that reader does not take.

    A :class:`~windscope.ingest.common.RawSource` is handed on whole to a reader that ``takes_bytes``, and as its
    path to one that opens the file itself.

    Raises:
        ReaderOptionError: an option the reader does not take, named with the reader and its options.
    """
    unknown = sorted(set(options) - entry.options)
    if unknown:
        takes = ", ".join(sorted(entry.options)) or "no option besides strict"
        raise ReaderOptionError(
            f"{path}: the {entry.format} reader takes no option {', '.join(repr(name) for name in unknown)} "
            f"(it takes {takes})"
        )
    reader = entry.load()
    if entry.takes_bytes:
        # The entries marked takes_bytes load a BytesReader or a GillReader (the table above pairs them).
        return cast("BytesReader | GillReader | MappedReader", reader)(path, strict=strict, **options)
    return reader(path.path if isinstance(path, RawSource) else path, strict=strict, **options)
