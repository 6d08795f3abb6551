"""What a warehouse holds: campaigns, flights, devices, durations, rows, clock models and ingest warnings."""

from __future__ import annotations

import json
from typing import Any

import pyarrow.compute as pc

from windscope.errors import WarehouseError
from windscope.schemas.campaign import CampaignFacts
from windscope.schemas.streams import SCHEMA_VERSION, STREAMS
from windscope.store.layout import CATALOG, CLOCKS, FILES, Warehouse
from windscope.store.tables import open_table, read_files, read_table

__all__ = [
    "campaign_facts",
    "campaigns_facts",
    "catalog",
    "committed_flights",
    "open_warehouse",
    "schema_incompatibility",
    "table_versions",
]

_NS = 1e9


def open_warehouse(warehouse: str | Warehouse, storage_options: dict[str, str] | None = None) -> Warehouse:
    """A warehouse that exists (has a catalog table) and that this windscope can read.

    Raises:
        WarehouseError: there is no catalog table at that location, or its catalog rows record a schema version
            this windscope cannot read (the message names both versions; see :func:`schema_incompatibility`).
    """
    wh = warehouse if isinstance(warehouse, Warehouse) else Warehouse.at(warehouse, storage_options)
    dt = open_table(wh, CATALOG)
    if dt is None:
        raise WarehouseError(
            f"{wh.uri}: no windscope warehouse here (no catalog table); create one with "
            f"`windscope ingest CAMPAIGN_DIR --warehouse {wh.uri}`"
        )
    recorded = pc.unique(read_files(wh, dt, CATALOG, columns=["schema_version"])["schema_version"])
    for version in sorted(str(v) for v in recorded.to_pylist()):
        problem = schema_incompatibility(version)
        if problem:
            raise WarehouseError(f"{wh.table_uri(CATALOG)}: {problem}")
    return wh


def _version_tuple(version: str) -> tuple[int, ...] | None:
    try:
        return tuple(int(part) for part in version.split("."))
    except ValueError:
        return None


def schema_incompatibility(recorded: str) -> str | None:
    """Why this windscope cannot read a warehouse written with schema version ``recorded`` (None: it can).

    The version is :data:`windscope.schemas.streams.SCHEMA_VERSION`, which every catalog row records. A
    warehouse of the same major version and an equal or older minor one is readable (later minor versions only
    add nullable columns); another major version, or a newer minor one, is not.
    """
    mine, theirs = _version_tuple(SCHEMA_VERSION), _version_tuple(recorded)
    assert mine is not None
    if theirs is None or len(theirs) < 2:
        return f"schema version {recorded!r} is not a version this windscope (schema {SCHEMA_VERSION}) knows"
    if theirs[0] != mine[0]:
        return (
            f"written with schema version {recorded}, this windscope reads schema {SCHEMA_VERSION}; re-ingest "
            "the raw files into a new warehouse, or use a windscope release of that schema"
        )
    if theirs[:2] > mine[:2]:
        return (
            f"written with schema version {recorded}, newer than this windscope's schema {SCHEMA_VERSION}; "
            "upgrade windscope to read it"
        )
    return None


def campaign_facts(
    warehouse: str | Warehouse, campaign: str, storage_options: dict[str, str] | None = None
) -> CampaignFacts:
    """The facts ingest kept of one campaign (``WH/campaigns/<campaign>.json``), typed and checked.

    Raises:
        WarehouseError: no warehouse there, no facts for that campaign, or a damaged facts file (the message names
            the file and the key).
    """
    wh = warehouse if isinstance(warehouse, Warehouse) else open_warehouse(warehouse, storage_options)
    where = wh.path(wh.campaign_key(campaign))
    try:
        with wh.fs.open_input_stream(where) as source:
            text = source.read().decode("utf-8")
    except FileNotFoundError:
        raise WarehouseError(
            f"{where}: no campaign facts for campaign {campaign!r}; re-ingest the campaign to write them"
        ) from None
    except (OSError, UnicodeDecodeError) as err:
        raise WarehouseError(f"{where}: campaign facts cannot be read ({err}); re-ingest the campaign") from None
    try:
        document = json.loads(text)
    except json.JSONDecodeError as err:
        raise WarehouseError(f"{where}: campaign facts are not JSON ({err}); re-ingest the campaign") from None
    return CampaignFacts.from_dict(document, where)


def campaigns_facts(
    warehouse: str | Warehouse, storage_options: dict[str, str] | None = None
) -> dict[str, CampaignFacts]:
    """The facts of every campaign that has a flight in the catalog, by campaign name (sorted)."""
    wh = open_warehouse(warehouse, storage_options)
    dt = open_table(wh, CATALOG)
    assert dt is not None  # open_warehouse checked
    names = sorted({p["campaign"] for p in dt.partitions()})
    return {name: campaign_facts(wh, name) for name in names}


def committed_flights(warehouse: Warehouse) -> set[tuple[str, str]]:
    """The (campaign, flight) pairs whose catalog rows exist: the flights that are part of the warehouse."""
    dt = open_table(warehouse, CATALOG)
    if dt is None:
        return set()
    return {(p["campaign"], p["flight"]) for p in dt.partitions()}


def table_versions(wh: Warehouse, names: list[str]) -> dict[str, int]:
    """Current Delta version of each existing table among ``names``."""
    versions = {}
    for name in names:
        dt = open_table(wh, name)
        if dt is not None:
            versions[name] = int(dt.version())
    return versions


def catalog(warehouse: str | Warehouse, storage_options: dict[str, str] | None = None) -> dict[str, Any]:
    """The warehouse's contents as a JSON-able dict (CLI: ``windscope catalog --warehouse WH [--json]``).

    Returns:
        ``{"warehouse", "campaigns": {name: {"flights": {id: {"start_utc_ns", "end_utc_ns", "duration_s",
        "devices": {device: {"format", "path", "sha256", "size_bytes", "rows", "dropped", "warnings",
        "clock"}}, "rows": {stream: n}}}}}, "table_versions": {...}}``.

    Raises:
        WarehouseError: no warehouse at that location.
    """
    wh = open_warehouse(warehouse, storage_options)
    files = read_table(wh, CATALOG).sort_by(
        [("campaign", "ascending"), ("flight", "ascending"), ("device", "ascending")]
    )
    clocks = {(r["campaign"], r["flight"], r["device"]): r for r in read_table(wh, CLOCKS).to_pylist()}
    campaigns: dict[str, Any] = {}
    for row in files.to_pylist():
        flights = campaigns.setdefault(row["campaign"], {"flights": {}})["flights"]
        flight = flights.setdefault(
            row["flight"], {"start_utc_ns": None, "end_utc_ns": None, "devices": {}, "rows": {}}
        )
        report = json.loads(row["report"])
        rows = json.loads(row["rows"])
        clock = clocks.get((row["campaign"], row["flight"], row["device"]))
        flight["devices"][row["device"]] = {
            "format": row["format"],
            "path": row["path"],
            "sha256": row["sha256"],
            "size_bytes": row["size_bytes"],
            "rows": rows,
            "dropped": report["dropped"],
            "warnings": report["warnings"] + (json.loads(clock["warnings"]) if clock else []),
            "clock": None
            if clock is None
            else {
                "offset_s": clock["offset_ns"] / _NS,
                "drift_ppm": clock["drift_ppm"],
                "uncertainty_s": clock["uncertainty_s"],
                "method": clock["method"],
                "confidence": clock["confidence"],
            },
        }
        for stream, n in rows.items():
            flight["rows"][stream] = flight["rows"].get(stream, 0) + n
        for key, pick in (("start_utc_ns", min), ("end_utc_ns", max)):
            value = row[key]
            if value is not None:
                flight[key] = value if flight[key] is None else pick(flight[key], value)
    for campaign in campaigns.values():
        for flight in campaign["flights"].values():
            start, end = flight["start_utc_ns"], flight["end_utc_ns"]
            flight["duration_s"] = None if start is None else round((end - start) / _NS, 3)
    return {
        "warehouse": wh.uri,
        "campaigns": campaigns,
        "table_versions": table_versions(wh, [CATALOG, CLOCKS, FILES, *STREAMS]),
    }
