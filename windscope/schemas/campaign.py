"""Campaign facts: what a warehouse keeps of a campaign (``WH/campaigns/<campaign>.json``), typed.

Ingest writes one document per campaign from its ``campaign.toml`` (or, for loose files, from what it could tell);
views, export and the clock re-estimation read it back. :meth:`CampaignFacts.to_dict` gives the JSON document
exactly as the warehouse stores it (``json.dumps(..., indent=2, sort_keys=True)``), and
:meth:`CampaignFacts.from_dict` checks every key and type on the way back in.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

from windscope.errors import WarehouseError
from windscope.schemas.manifest import MANIFEST_NAME, Campaign, ClockOverride, Site, Station, Vehicle

__all__ = ["LOOSE_SOURCE", "CampaignFacts", "FlightFacts"]

LOOSE_SOURCE = "grouped by time overlap"


@dataclass(frozen=True)
class FlightFacts:
    """What the campaign says of one flight beyond its files: pattern, notes and hand-set clock models."""

    pattern: str
    notes: str
    clock_overrides: Mapping[str, ClockOverride] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The flight's entry of the campaign document."""
        return {
            "pattern": self.pattern,
            "notes": self.notes,
            "clock_overrides": {device: asdict(o) for device, o in self.clock_overrides.items()},
        }


@dataclass(frozen=True)
class CampaignFacts:
    """A campaign as the warehouse knows it: licence, site, vehicle, stations, flights, held-out test flights.

    ``site`` is None for loose files (no ``campaign.toml``): each flight's origin is then its first GNSS fix.
    ``source`` is ``campaign.toml`` or :data:`LOOSE_SOURCE`.
    """

    name: str
    licence: str
    description: str
    site: Site | None
    vehicle: Vehicle
    stations: tuple[Station, ...]
    flights: Mapping[str, FlightFacts]
    test_flights: tuple[str, ...]
    source: str

    @classmethod
    def from_campaign(cls, campaign: Campaign, name: str | None = None) -> CampaignFacts:
        """The facts of a parsed ``campaign.toml``, optionally under another campaign name."""
        return cls(
            name=name or campaign.name,
            licence=campaign.licence,
            description=campaign.description,
            site=campaign.site,
            vehicle=campaign.vehicle,
            stations=campaign.stations,
            flights={f.id: FlightFacts(f.pattern, f.notes, dict(f.clock_overrides)) for f in campaign.flights},
            test_flights=campaign.test_flights,
            source=MANIFEST_NAME,
        )

    @property
    def from_manifest(self) -> bool:
        """True when the facts come from a ``campaign.toml`` (False: loose files grouped by time)."""
        return self.source == MANIFEST_NAME

    def station(self, station_id: str) -> Station | None:
        """The station with that id, or None."""
        return next((s for s in self.stations if s.id == station_id), None)

    def to_dict(self) -> dict[str, Any]:
        """The JSON document kept in the warehouse (tuples become lists when dumped)."""
        return {
            "name": self.name,
            "licence": self.licence,
            "description": self.description,
            "site": None if self.site is None else asdict(self.site),
            "vehicle": asdict(self.vehicle),
            "stations": [asdict(s) for s in self.stations],
            "flights": {flight: facts.to_dict() for flight, facts in self.flights.items()},
            "test_flights": list(self.test_flights),
            "source": self.source,
        }

    @classmethod
    def from_dict(cls, document: Any, where: str) -> CampaignFacts:
        """Facts from a decoded campaign document, every key and type checked.

        Args:
            document: the decoded JSON.
            where: the file it came from, for the error message.

        Raises:
            WarehouseError: a key is missing or has the wrong type (the message names the file and the key).
        """
        top = _Reader(where, "", document)
        site = top.optional_table("site")
        vehicle = top.table("vehicle")
        flights = top.table("flights")
        return cls(
            name=top.string("name"),
            licence=top.string("licence"),
            description=top.string("description"),
            site=None if site is None else _site(site),
            vehicle=Vehicle(
                name=vehicle.string("name"),
                mass_kg=vehicle.number("mass_kg"),
                thrust_constant=vehicle.number("thrust_constant"),
                rotor_count=vehicle.integer("rotor_count"),
                spin=tuple(vehicle.integers("spin")),
            ),
            stations=tuple(
                Station(
                    id=s.string("id"),
                    model=s.string("model"),
                    position=(*s.numbers("position", 3),),  # type: ignore[arg-type]
                    north_offset_deg=s.number("north_offset_deg"),
                )
                for s in top.tables("stations")
            ),
            flights={flight: _flight(flights.table(flight)) for flight in flights.names()},
            test_flights=tuple(top.strings("test_flights")),
            source=top.string("source"),
        )


def _site(reader: _Reader) -> Site:
    # Documents written before campaigns declared a time zone hold none: their stamps were read as UTC.
    timezone = reader.string("timezone") if "timezone" in reader.names() else "UTC"
    return Site(lat=reader.number("lat"), lon=reader.number("lon"), alt=reader.number("alt"), timezone=timezone)


def _flight(reader: _Reader) -> FlightFacts:
    overrides = reader.table("clock_overrides")
    return FlightFacts(
        pattern=reader.string("pattern"),
        notes=reader.string("notes"),
        clock_overrides={
            device: ClockOverride(
                offset_s=entry.number("offset_s"), drift_ppm=entry.number("drift_ppm"), reason=entry.string("reason")
            )
            for device in overrides.names()
            for entry in (overrides.table(device),)
        },
    )


class _Reader:
    """Typed access to one JSON object that names the file and the full key in every error."""

    def __init__(self, where: str, prefix: str, data: Any) -> None:
        if not isinstance(data, dict):
            raise _error(where, prefix, f"must be an object, found {type(data).__name__}")
        self.where = where
        self.prefix = prefix
        self.data: dict[str, Any] = data

    def _key(self, key: str) -> str:
        if not self.prefix:
            return key
        return f"{self.prefix}{key}" if key.startswith("[") else f"{self.prefix}.{key}"

    def names(self) -> list[str]:
        return list(self.data)

    def raw(self, key: str) -> Any:
        if key not in self.data:
            raise _error(self.where, self._key(key), "is missing")
        return self.data[key]

    def string(self, key: str) -> str:
        value = self.raw(key)
        if not isinstance(value, str):
            raise _error(self.where, self._key(key), f"must be a string, found {value!r}")
        return value

    def number(self, key: str) -> float:
        value = self.raw(key)
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise _error(self.where, self._key(key), f"must be a finite number, found {value!r}")
        return float(value)

    def integer(self, key: str) -> int:
        value = self.raw(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise _error(self.where, self._key(key), f"must be an integer, found {value!r}")
        return value

    def _list(self, key: str) -> list[Any]:
        value = self.raw(key)
        if not isinstance(value, list):
            raise _error(self.where, self._key(key), f"must be a list, found {value!r}")
        return value

    def _items(self, key: str) -> _Reader:
        return _Reader(self.where, self._key(key), {f"[{i}]": v for i, v in enumerate(self._list(key))})

    def numbers(self, key: str, length: int) -> list[float]:
        items = self._items(key)
        if len(items.data) != length:
            raise _error(self.where, self._key(key), f"must list {length} numbers, found {len(items.data)}")
        return [items.number(k) for k in items.names()]

    def integers(self, key: str) -> list[int]:
        items = self._items(key)
        return [items.integer(k) for k in items.names()]

    def strings(self, key: str) -> list[str]:
        items = self._items(key)
        return [items.string(k) for k in items.names()]

    def table(self, key: str) -> _Reader:
        return _Reader(self.where, self._key(key), self.raw(key))

    def optional_table(self, key: str) -> _Reader | None:
        return None if self.raw(key) is None else self.table(key)

    def tables(self, key: str) -> list[_Reader]:
        items = self._items(key)
        return [items.table(k) for k in items.names()]


def _error(where: str, key: str, problem: str) -> WarehouseError:
    what = f"key '{key}' {problem}" if key else problem
    return WarehouseError(
        f"{where}: campaign facts damaged: {what}; re-ingest the campaign (or restore the file) to rewrite it"
    )
