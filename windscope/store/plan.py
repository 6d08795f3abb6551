"""What to ingest: the flights a set of sources holds, from a ``campaign.toml`` or from loose files.

A plan names a flight's raw files per device and everything the rest of the pipeline needs to know about them
(station offsets, clock overrides, vehicle, site origin, the campaign facts the warehouse keeps). Nothing here
writes to a warehouse. Each raw file is read from disk and hashed once per ingest (:func:`load_raw`); its bytes
travel with the plan to the archive, and for loose files the decoded result too (they had to be decoded to be
grouped by time).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from windscope.errors import ManifestError, UnknownFormatError, WarehouseError
from windscope.ingest.common import Progress, RawSource
from windscope.ingest.detect import read_any
from windscope.ingest.mapped_source import bundle_bytes, data_file, mapping_for
from windscope.ingest.report import ReadResult
from windscope.ingest.rosbag import bag_bytes, is_bag_folder
from windscope.schemas import arrowcols
from windscope.schemas.campaign import LOOSE_SOURCE, CampaignFacts
from windscope.schemas.manifest import MANIFEST_NAME, ClockOverride, TopicMapping, Vehicle, load_campaign
from windscope.store.layout import attachment_name

__all__ = [
    "LOOSE_CAMPAIGN",
    "FlightPlan",
    "Progress",
    "RawBytes",
    "Sources",
    "collect_sources",
    "load_raw",
    "loose_flight_id",
    "loose_plans",
    "manifest_plans",
]

LOOSE_CAMPAIGN = "loose"
_LOOSE_VEHICLE = Vehicle(
    name="unknown (no campaign.toml)", mass_kg=1.0, thrust_constant=1e-5, rotor_count=4, spin=(1, 1, -1, -1)
)


@dataclass(frozen=True)
class RawBytes:
    """A raw file's bytes and their sha256, read once."""

    sha256: str
    data: bytes


def load_raw(path: Path) -> RawBytes:
    """Read a raw file once and hash it.

    A ROS 2 bag folder is one tar of its files (:func:`bag_bytes`), and a mapped CSV one tar of its mapping and its
    CSV (:func:`~windscope.ingest.mapped_source.bundle_bytes`), whichever of the two ``path`` is.
    """
    if path.is_dir():
        data = bag_bytes(path)
    elif (mapping := mapping_for(path)) is not None:
        data = bundle_bytes(mapping)
    else:
        data = path.read_bytes()
    return RawBytes(hashlib.sha256(data).hexdigest(), data)


@dataclass
class FlightPlan:
    """One flight to ingest: its raw files per device and what is known of them.

    ``facts`` are the campaign's facts the warehouse keeps; ``raw`` and ``decoded`` hold what was already read of
    a file (loose files are read while planning), so that nothing is read twice. ``loose`` flights come from files
    without a ``campaign.toml``: a device with no time of its own then keeps ``utc_ns = device_ns``.
    """

    campaign: str
    flight: str
    files: dict[str, Path]
    names: dict[str, str]
    stations: dict[str, float]
    overrides: Mapping[str, ClockOverride]
    vehicle: Vehicle
    origin: tuple[float, float, float] | None
    facts: CampaignFacts
    pattern: str = ""
    notes: str = ""
    loose: bool = False
    raw: dict[str, RawBytes] = field(default_factory=dict)
    decoded: dict[str, ReadResult] = field(default_factory=dict)
    topics: Mapping[str, TopicMapping] = field(default_factory=dict)

    @property
    def key(self) -> tuple[str, str]:
        """(campaign, flight)."""
        return self.campaign, self.flight

    @property
    def label(self) -> str:
        """``campaign/flight``, as progress messages and warnings name it."""
        return f"{self.campaign}/{self.flight}"


@dataclass(frozen=True)
class Sources:
    """Ingest sources sorted out: manifests, loose files, and the folder loose names are relative to."""

    manifests: tuple[Path, ...]
    loose: tuple[Path, ...]
    root: Path | None


def collect_sources(sources: Sequence[Path]) -> Sources:
    """Sort ingest sources into manifests (a folder with ``campaign.toml``, or the file) and loose files.

    Raises:
        WarehouseError: a source does not exist.
    """
    manifests: list[Path] = []
    loose: list[Path] = []
    for source in sources:
        if source.is_dir() and (source / MANIFEST_NAME).is_file():
            manifests.append(source / MANIFEST_NAME)
        elif source.is_file() and source.name == MANIFEST_NAME:
            manifests.append(source)
        elif source.is_dir() and is_bag_folder(source):
            loose.append(source)
        elif source.is_dir():
            loose.extend(_loose_sources(source))
        elif source.is_file():
            loose.append(source)
        else:
            raise WarehouseError(f"{source}: no such file or folder to ingest")
    root = sources[0] if len(sources) == 1 and sources[0].is_dir() else None
    return Sources(tuple(manifests), _mapped_pairs_once(loose), root)


def _mapped_pairs_once(paths: Sequence[Path]) -> tuple[Path, ...]:
    """The loose sources with each mapped CSV once, as its mapping file, whichever of its files were given.

    A CSV with a sibling mapping and that mapping are one source (read both, and every row would come twice); so
    are a mapping and the CSV its ``file`` names.
    """
    sources: dict[Path, Path] = {}
    named: set[Path] = set()
    for path in paths:
        mapping = None if path.is_dir() else mapping_for(path)
        if mapping is None:
            sources.setdefault(path.resolve(), path)
            continue
        sources.setdefault(mapping.resolve(), mapping)
        with contextlib.suppress(ManifestError):  # a broken mapping is the reader's to report, with its key
            named.add(data_file(mapping))
    return tuple(path for key, path in sources.items() if key not in named)


def _loose_sources(folder: Path) -> list[Path]:
    """The raw files under ``folder``; a ROS 2 bag folder among them is one source (its files are not loose)."""
    bags = [d for d in sorted(folder.rglob("*")) if d.is_dir() and is_bag_folder(d)]
    files = [
        p
        for p in sorted(folder.rglob("*"))
        if p.is_file() and not p.name.startswith(".") and not any(p.is_relative_to(bag) for bag in bags)
    ]
    return sorted([*(b for b in bags if not any(b != o and b.is_relative_to(o) for o in bags)), *files])


def manifest_plans(manifest: Path, campaign_name: str | None) -> list[FlightPlan]:
    """One plan per flight of a ``campaign.toml``, under ``campaign_name`` when given."""
    campaign = load_campaign(manifest)
    facts = CampaignFacts.from_campaign(campaign, campaign_name)
    site = campaign.site
    stations = {s.id: s.north_offset_deg for s in campaign.stations}
    return [
        FlightPlan(
            campaign=facts.name,
            flight=flight.id,
            files=dict(flight.files),
            names={
                d: attachment_name(p.relative_to(campaign.root.resolve()).as_posix()) for d, p in flight.files.items()
            },
            stations={d: stations[d] for d in flight.files if d in stations},
            overrides=flight.clock_overrides,
            vehicle=campaign.vehicle,
            origin=(site.lat, site.lon, site.alt),
            facts=facts,
            pattern=flight.pattern,
            notes=flight.notes,
            topics=campaign.topics,
        )
        for flight in campaign.flights
    ]


def _span(result: ReadResult) -> tuple[int, int] | None:
    if result.clock is None:
        return None
    stamps = [arrowcols.to_numpy(t["device_ns"]) for t in result.streams.values() if t.num_rows]
    if not stamps:
        return None
    ends = result.clock.to_utc(np.array([min(int(s[0]) for s in stamps), max(int(s[-1]) for s in stamps)]))
    return int(ends[0]), int(ends[1])


@dataclass(frozen=True)
class _Loose:
    path: Path
    raw: RawBytes
    result: ReadResult
    span: tuple[int, int] | None


def _groups(entries: list[_Loose], warnings: list[str]) -> list[list[_Loose]]:
    """Files whose UTC spans overlap form one flight; a file without absolute time is a flight by itself."""
    timed = sorted((e for e in entries if e.span is not None), key=lambda e: e.span[0])  # type: ignore[index]
    groups: list[list[_Loose]] = []
    group_end = -1
    for entry in timed:
        assert entry.span is not None
        start, end = entry.span
        if groups and start <= group_end:
            groups[-1].append(entry)
            group_end = max(group_end, end)
        else:
            groups.append([entry])
            group_end = end
    for entry in entries:
        if entry.span is None:
            groups.append([entry])
            warnings.append(
                f"{attachment_name(entry.path.name)} has no absolute time of its own: it is a flight by itself with "
                "utc_ns = device_ns; "
                "put it in a campaign.toml with a clock override to align it"
            )
    return groups


_UNSAFE_IN_FLIGHT_ID = re.compile(r"[^A-Za-z0-9._-]+")
_FLIGHT_ID_STEM = 48  # characters of the file name kept in a flight id
_CONTENT_ADDRESS = 12  # hex digits of the sha256 that make it unique


def loose_flight_id(path: Path, sha256: str) -> str:
    """The flight id of a loose file without absolute time: its name made safe, then its content address.

    Only ``A-Z a-z 0-9 . _ -`` are kept of the name (runs of anything else, spaces, ``=``, ``%``, non-ASCII and
    control characters included, become one ``_``), so ``2014-10-18 20-04-24.bin`` gives
    ``2014-10-18_20-04-24-<sha256[:12]>``. The content address keeps ids unique when names sanitise alike or
    when another ingest brings a different file of the same name (it would otherwise replace that flight).
    """
    stem = _UNSAFE_IN_FLIGHT_ID.sub("_", path.stem).strip("._-")[:_FLIGHT_ID_STEM] or "log"
    return f"{stem}-{sha256[:_CONTENT_ADDRESS]}"


def _common_folder(paths: Sequence[Path]) -> Path | None:
    if not paths:
        return None
    return Path(os.path.commonpath([p.absolute().parent for p in paths]))


def loose_plans(
    files: Sequence[Path], root: Path | None, campaign: str, known: set[str], warnings: list[str], say: Progress
) -> tuple[list[FlightPlan], int]:
    """Group loose files (no ``campaign.toml``) into flights by overlapping UTC spans.

    Files whose sha256 is in ``known`` are skipped (their count is returned with the plans); the others are read,
    hashed and decoded here, once.
    """
    entries: list[_Loose] = []
    skipped = 0
    for path in files:
        raw = load_raw(path)
        if raw.sha256 in known:
            skipped += 1
            continue
        say(f"reading {attachment_name(path.name)}")
        try:
            result = read_any(RawSource(path, raw.data))
        except UnknownFormatError as err:
            warnings.append(f"not ingested: {err}")
            continue
        entries.append(_Loose(path, raw, result, _span(result)))
    facts = CampaignFacts(
        name=campaign,
        licence="unspecified",
        description=f"loose files, no {MANIFEST_NAME}",
        site=None,
        vehicle=_LOOSE_VEHICLE,
        stations=(),
        flights={},
        test_flights=(),
        source=LOOSE_SOURCE,
    )
    plans = []
    used_ids: set[str] = set()
    # Names are paths relative to the folder ingested, or to the folder all the loose files given share, so two
    # files of one name in different folders keep different names.
    names_root = root.absolute() if root is not None else _common_folder([e.path for e in entries])
    for group in _groups(entries, warnings):
        first = group[0]
        if first.span is not None:
            flight = datetime.fromtimestamp(first.span[0] / 1e9, UTC).strftime("%Y-%m-%d_%H%M%S")
        else:
            flight = loose_flight_id(first.path, first.raw.sha256)
        while flight in used_ids:
            flight += "_b"
        used_ids.add(flight)
        plan = FlightPlan(
            campaign=campaign,
            flight=flight,
            files={},
            names={},
            stations={},
            overrides={},
            vehicle=_LOOSE_VEHICLE,
            origin=None,
            facts=facts,
            pattern="unknown",
            notes="grouped by time overlap",
            loose=True,
        )
        for entry in group:
            base = entry.result.report.format.replace("-", "_")
            device, suffix = base, 2
            while device in plan.files:
                device, suffix = f"{base}_{suffix}", suffix + 1
            plan.files[device], plan.raw[device], plan.decoded[device] = entry.path, entry.raw, entry.result
            inside = names_root is not None and entry.path.absolute().is_relative_to(names_root)
            relative = entry.path.absolute().relative_to(names_root).as_posix() if names_root and inside else None
            plan.names[device] = attachment_name(relative or entry.path.name)
            if entry.result.report.format == "gill":
                plan.stations[device] = 0.0
        plans.append(plan)
    if plans:
        warnings.append(
            f"no {MANIFEST_NAME}: {sum(len(p.files) for p in plans)} files grouped into {len(plans)} flights by time "
            f"overlap in campaign {campaign!r}; device ids are format names, station north offsets 0 and the position "
            "origin is each flight's first GNSS fix; write a campaign.toml to set them"
        )
    return plans, skipped
