"""The campaign manifest, ``campaign.toml``: what was flown, with what, where, and which files hold it.

Example::

    [campaign]
    name = "thesis-sim"
    licence = "CC-BY-4.0"
    description = "..."
    test_flights = ["2021-09-12_f1"]       # optional: complete flights held out for testing

    [site]                                  # origin of the local ENU frame
    lat = 49.2606
    lon = -123.2460
    alt = 80.0                              # m above mean sea level
    timezone = "America/Vancouver"          # optional, default "UTC": the zone of time stamps written without one

    [vehicle]
    name = "quad"
    mass_kg = 3.2
    thrust_constant = 3.41e-5               # N s^2 per propeller, thrust = k * omega^2 (omega in rad/s)
    rotor_count = 4
    spin = [1, 1, -1, -1]                   # +1 counter-clockwise seen from above, -1 clockwise

    [[stations]]
    id = "sonic_a"
    model = "Gill WindSonic 60"
    position = [0.0, 0.0, 2.0]              # ENU metres from the site origin
    north_offset_deg = 0.0                  # where the instrument's North mark points, clockwise from true North

    [[flights]]
    id = "2021-09-12_f1"
    pattern = "hover"
    notes = "..."
    files = { pixhawk = "raw/2021-09-12/f1/00000012.BIN", sonic_a = "raw/2021-09-12/f1/sonic_a.txt" }
    clock_overrides = { rpm = { offset_s = 1631462401.25, drift_ppm = 0.0, reason = "hand-aligned" } }

    [topics]                                # optional: ROS 2 bag / MCAP topics that override the type's default
    "/wind/sonic" = { stream = "wind_ref", frame = "enu" }   # geometry_msgs/Vector3Stamped from an anemometer
    "/camera/pose" = { stream = "none" }                       # keep it in the archive only

Every relative path is resolved against the manifest's folder and may not leave it.
"""

from __future__ import annotations

import math
import re
import tomllib
import zoneinfo
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from windscope.errors import ManifestError

__all__ = [
    "MANIFEST_NAME",
    "TOPIC_FRAMES",
    "TOPIC_STREAMS",
    "Campaign",
    "ClockOverride",
    "Flight",
    "Site",
    "Station",
    "TopicMapping",
    "Vehicle",
    "dumps_toml",
    "load_campaign",
]

MANIFEST_NAME = "campaign.toml"
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


@dataclass(frozen=True)
class Site:
    """Origin of the campaign's local East-North-Up frame, and the zone its local clocks show.

    ``timezone`` (an IANA name such as ``"Europe/Berlin"``, default ``"UTC"``) is how the readers place a time
    stamp written without a UTC offset (a Gill logger's or a mapped CSV's).
    """

    lat: float
    lon: float
    alt: float
    timezone: str = "UTC"


@dataclass(frozen=True)
class Vehicle:
    """The multirotor's plant parameters."""

    name: str
    mass_kg: float
    thrust_constant: float
    rotor_count: int
    spin: tuple[int, ...]


@dataclass(frozen=True)
class Station:
    """A ground reference anemometer."""

    id: str
    model: str
    position: tuple[float, float, float]
    north_offset_deg: float = 0.0


#: What a ``[topics]`` entry may send a topic to: a canonical stream, ``"pose"`` (attitude and position),
#: ``"velocity"`` (the position rows' velocity) or ``"none"`` (kept in the archive, not decoded).
TOPIC_STREAMS = ("imu", "attitude", "position", "pose", "velocity", "gnss", "events", "rotors", "wind_ref", "none")
#: A topic's frame: ``"enu"`` (ENU world, FLU body: REP 103), ``"ned"`` (NED world, FRD body: PX4), ``""`` the type's.
TOPIC_FRAMES = ("", "enu", "ned")


@dataclass(frozen=True)
class TopicMapping:
    """How a ROS 2 bag's (or MCAP recording's) topic maps to a stream, overriding its type's default."""

    stream: str
    frame: str = ""


@dataclass(frozen=True)
class ClockOverride:
    """A clock model fixed by hand, replacing the estimate for one (flight, device)."""

    offset_s: float
    drift_ppm: float = 0.0
    reason: str = ""


@dataclass(frozen=True)
class Flight:
    """One flight: its raw files keyed by device id (a station's file is keyed by the station id)."""

    id: str
    pattern: str
    notes: str
    files: Mapping[str, Path]
    clock_overrides: Mapping[str, ClockOverride] = field(default_factory=dict)


@dataclass(frozen=True)
class Campaign:
    """A parsed, validated ``campaign.toml``."""

    name: str
    licence: str
    description: str
    site: Site
    vehicle: Vehicle
    stations: tuple[Station, ...]
    flights: tuple[Flight, ...]
    test_flights: tuple[str, ...]
    root: Path
    topics: Mapping[str, TopicMapping] = field(default_factory=dict)

    def flight(self, flight_id: str) -> Flight:
        for flight in self.flights:
            if flight.id == flight_id:
                return flight
        raise KeyError(flight_id)

    def station(self, station_id: str) -> Station:
        for station in self.stations:
            if station.id == station_id:
                return station
        raise KeyError(station_id)


class _Table:
    """Typed access to one TOML table that names the full key in every error."""

    def __init__(self, path: Path, prefix: str, data: Any) -> None:
        if not isinstance(data, dict):
            raise ManifestError(path, prefix, f"must be a table, found {type(data).__name__}")
        self.path = path
        self.prefix = prefix
        self.data: dict[str, Any] = data

    def _key(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def raw(self, key: str, default: Any = ...) -> Any:
        if key not in self.data:
            if default is ...:
                raise ManifestError(self.path, self._key(key), "is required but missing")
            return default
        return self.data[key]

    def string(self, key: str, default: Any = ...) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str):
            raise ManifestError(self.path, self._key(key), f"must be a string, found {value!r}")
        return value

    def identifier(self, key: str) -> str:
        value = self.string(key)
        if not _ID.match(value):
            raise ManifestError(
                self.path, self._key(key), f"{value!r} is not an id (letters, digits, '_', '-', '.'; max 64)"
            )
        return value

    def number(self, key: str, default: Any = ..., *, low: float = -math.inf, high: float = math.inf) -> float:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ManifestError(self.path, self._key(key), f"must be a finite number, found {value!r}")
        if not low <= value <= high:
            raise ManifestError(self.path, self._key(key), f"{value} is outside [{low}, {high}]")
        return float(value)

    def integer(self, key: str, *, low: int, high: int) -> int:
        value = self.raw(key)
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            raise ManifestError(self.path, self._key(key), f"must be an integer in [{low}, {high}], found {value!r}")
        return value

    def table(self, key: str, default: Any = ...) -> _Table:
        return _Table(self.path, self._key(key), self.raw(key, default))

    def tables(self, key: str) -> list[_Table]:
        value = self.raw(key, [])
        if not isinstance(value, list):
            raise ManifestError(self.path, self._key(key), "must be an array of tables ([[...]])")
        return [_Table(self.path, f"{self._key(key)}[{i}]", item) for i, item in enumerate(value)]

    def number_list(self, key: str, length: int) -> tuple[float, ...]:
        value = self.raw(key)
        if not isinstance(value, list) or len(value) != length:
            raise ManifestError(self.path, self._key(key), f"must be a list of {length} numbers, found {value!r}")
        holder = _Table(self.path, self._key(key), {str(i): v for i, v in enumerate(value)})
        return tuple(holder.number(str(i)) for i in range(length))


def _campaign_path(path: Path, root: Path, key: str, value: Any) -> Path:
    if not isinstance(value, str) or not value:
        raise ManifestError(path, key, f"must be a relative file path, found {value!r}")
    candidate = Path(value)
    if candidate.is_absolute():
        raise ManifestError(path, key, f"{value!r} is absolute; give it relative to {root}")
    resolved = (root / candidate).resolve()
    if not resolved.is_relative_to(root.resolve()):
        raise ManifestError(path, key, f"{value!r} points outside the campaign folder {root}")
    return resolved


def _parse_flight(table: _Table, root: Path, device_ids: set[str]) -> Flight:
    files_table = table.table("files")
    files: dict[str, Path] = {}
    for device, value in files_table.data.items():
        key = f"{files_table.prefix}.{device}"
        if not _ID.match(device):
            raise ManifestError(table.path, key, "device id must be letters, digits, '_', '-', '.'")
        files[device] = _campaign_path(table.path, root, key, value)
    if not files:
        raise ManifestError(table.path, files_table.prefix, "a flight needs at least one raw file")
    overrides: dict[str, ClockOverride] = {}
    override_table = table.table("clock_overrides", {})
    for device in override_table.data:
        if device not in files and device not in device_ids:
            raise ManifestError(
                table.path, f"{override_table.prefix}.{device}", "names a device with no file in this flight"
            )
        entry = override_table.table(device)
        overrides[device] = ClockOverride(
            offset_s=entry.number("offset_s"),
            drift_ppm=entry.number("drift_ppm", 0.0, low=-1e4, high=1e4),
            reason=entry.string("reason", ""),
        )
    return Flight(
        id=table.identifier("id"),
        pattern=table.string("pattern", "unknown"),
        notes=table.string("notes", ""),
        files=files,
        clock_overrides=overrides,
    )


def _parse_topics(table: _Table) -> dict[str, TopicMapping]:
    topics: dict[str, TopicMapping] = {}
    for name in table.data:
        entry = table.table(name)
        stream = entry.string("stream")
        if stream not in TOPIC_STREAMS:
            raise ManifestError(
                table.path, entry._key("stream"), f"{stream!r} is not one of {', '.join(TOPIC_STREAMS)}"
            )
        frame = entry.string("frame", "")
        if frame not in TOPIC_FRAMES:
            raise ManifestError(table.path, entry._key("frame"), f"{frame!r} must be 'enu' or 'ned' (or left out)")
        unknown = sorted(set(entry.data) - {"stream", "frame"})
        if unknown:
            raise ManifestError(table.path, entry._key(unknown[0]), "is not a topic option (stream, frame)")
        topics[name] = TopicMapping(stream=stream, frame=frame)
    return topics


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate a ``campaign.toml`` (or a folder holding one)."""
    manifest = Path(path)
    if manifest.is_dir():
        manifest = manifest / MANIFEST_NAME
    try:
        document = tomllib.loads(manifest.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ManifestError(manifest, "", "file not found; `windscope simulate DIR` writes an example") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ManifestError(manifest, "", f"is not valid TOML: {err}") from None
    root = manifest.parent
    top = _Table(manifest, "", document)
    head = top.table("campaign")
    site = top.table("site")
    vehicle = top.table("vehicle")
    rotor_count = vehicle.integer("rotor_count", low=1, high=8)
    spin_raw = vehicle.raw("spin")
    if not isinstance(spin_raw, list) or len(spin_raw) != rotor_count or any(s not in (1, -1) for s in spin_raw):
        raise ManifestError(manifest, "vehicle.spin", f"must list +1 or -1 for each of the {rotor_count} rotors")
    stations = tuple(
        Station(
            id=t.identifier("id"),
            model=t.string("model", ""),
            position=(*t.number_list("position", 3),),  # type: ignore[arg-type]
            north_offset_deg=t.number("north_offset_deg", 0.0, low=-360.0, high=360.0),
        )
        for t in top.tables("stations")
    )
    station_ids = {s.id for s in stations}
    flights = tuple(_parse_flight(t, root, station_ids) for t in top.tables("flights"))
    seen: set[str] = set()
    for i, flight in enumerate(flights):
        if flight.id in seen:
            raise ManifestError(manifest, f"flights[{i}].id", f"{flight.id!r} is used by two flights")
        seen.add(flight.id)
    test_raw = head.raw("test_flights", [])
    if not isinstance(test_raw, list) or any(f not in seen for f in test_raw):
        raise ManifestError(manifest, "campaign.test_flights", f"must list flight ids of this campaign: {test_raw!r}")
    return Campaign(
        name=head.identifier("name"),
        licence=head.string("licence", "unspecified"),
        description=head.string("description", ""),
        site=Site(
            lat=site.number("lat", low=-90.0, high=90.0),
            lon=site.number("lon", low=-180.0, high=180.0),
            alt=site.number("alt", low=-500.0, high=9000.0),
            timezone=_timezone(manifest, site.string("timezone", "UTC")),
        ),
        vehicle=Vehicle(
            name=vehicle.string("name", "multirotor"),
            mass_kg=vehicle.number("mass_kg", low=1e-3, high=1e3),
            thrust_constant=vehicle.number("thrust_constant", low=1e-9, high=1.0),
            rotor_count=rotor_count,
            spin=tuple(spin_raw),
        ),
        stations=stations,
        flights=flights,
        test_flights=tuple(test_raw),
        root=root,
        topics=_parse_topics(top.table("topics", {})),
    )


# tzdata's names that are no place's zone: the machine's own zone, and the placeholder for "not set".
_NOT_A_SITE_ZONE = frozenset({"localtime", "Factory"})


def _timezone(manifest: Path, name: str) -> str:
    if name not in zoneinfo.available_timezones() or name in _NOT_A_SITE_ZONE:
        raise ManifestError(
            manifest, "site.timezone", f"{name!r} is not an IANA time zone name (like 'Europe/Berlin' or 'UTC')"
        )
    return name


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
        return f'"{escaped}"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def dumps_toml(document: Mapping[str, Any]) -> str:
    """Write a manifest-shaped document (tables, arrays of tables, inline values) as TOML."""
    lines: list[str] = []
    for name, body in document.items():
        if isinstance(body, list):
            for item in body:
                lines.append(f"[[{name}]]")
                lines.extend(f"{k} = {_toml_value(v)}" for k, v in item.items())
                lines.append("")
        else:
            lines.append(f"[{name}]")
            lines.extend(f"{k} = {_toml_value(v)}" for k, v in body.items())
            lines.append("")
    return "\n".join(lines)
