"""Schemas as data: canonical stream schemas and the campaign manifest model."""

from windscope.schemas.manifest import Campaign, Flight, Site, Station, Vehicle, load_campaign
from windscope.schemas.streams import SCHEMA_VERSION, STREAMS, reader_schema, stored_schema

__all__ = [
    "SCHEMA_VERSION",
    "STREAMS",
    "Campaign",
    "Flight",
    "Site",
    "Station",
    "Vehicle",
    "load_campaign",
    "reader_schema",
    "stored_schema",
]
