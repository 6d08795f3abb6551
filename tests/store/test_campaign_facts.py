"""Campaign facts: typed, written byte for byte as before, every damaged key named."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from windscope.errors import WarehouseError
from windscope.schemas.campaign import CampaignFacts
from windscope.schemas.manifest import load_campaign
from windscope.store.catalog import campaign_facts, campaigns_facts
from windscope.store.ingest import IngestSummary
from windscope.store.layout import Warehouse


def _stored_text(root: Path, name: str) -> str:
    wh = Warehouse.at(root)
    return Path(wh.path(wh.campaign_key(name))).read_text(encoding="utf-8")


def test_facts_read_back_and_dump_to_the_stored_bytes(quick_warehouse: tuple[Path, IngestSummary]) -> None:
    root, _ = quick_warehouse
    facts = campaigns_facts(str(root))
    assert list(facts) == ["quick-sim"]
    text = _stored_text(root, "quick-sim")
    assert json.dumps(facts["quick-sim"].to_dict(), indent=2, sort_keys=True) == text
    assert CampaignFacts.from_dict(json.loads(text), "x") == facts["quick-sim"]


def test_facts_from_a_manifest_match_what_ingest_stored(
    quick_campaign: Path, quick_warehouse: tuple[Path, IngestSummary]
) -> None:
    root, _ = quick_warehouse
    from_manifest = CampaignFacts.from_campaign(load_campaign(quick_campaign))
    assert from_manifest.from_manifest
    assert campaign_facts(str(root), "quick-sim") == from_manifest
    assert from_manifest.vehicle.mass_kg > 0
    assert from_manifest.station(from_manifest.stations[0].id) == from_manifest.stations[0]


def _damaged(document: dict[str, Any], path: list[str | int], value: Any) -> dict[str, Any]:
    copy = json.loads(json.dumps(document))
    holder = copy
    for key in path[:-1]:
        holder = holder[key]
    if value is ...:
        del holder[path[-1]]
    else:
        holder[path[-1]] = value
    return copy  # type: ignore[no-any-return]


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        (["vehicle", "mass_kg"], ..., r"key 'vehicle\.mass_kg' is missing"),
        (["vehicle", "mass_kg"], "heavy", r"key 'vehicle\.mass_kg' must be a finite number, found 'heavy'"),
        (["vehicle", "rotor_count"], 4.5, r"key 'vehicle\.rotor_count' must be an integer"),
        (["stations", 0, "position"], [0.0, 1.0], r"key 'stations\[0\]\.position' must list 3 numbers, found 2"),
        (["test_flights"], "f1", r"key 'test_flights' must be a list"),
        (["site"], [], r"key 'site' must be an object"),
        (["name"], ..., r"key 'name' is missing"),
    ],
)
def test_a_damaged_key_is_named_with_its_file(
    quick_warehouse: tuple[Path, IngestSummary], path: list[str | int], value: Any, message: str
) -> None:
    root, _ = quick_warehouse
    document = json.loads(_stored_text(root, "quick-sim"))
    with pytest.raises(WarehouseError, match=rf"^where\.json: campaign facts damaged: {message}.*re-ingest"):
        CampaignFacts.from_dict(_damaged(document, path, value), "where.json")


def test_a_missing_or_unreadable_facts_file_is_one_line(
    quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    root = tmp_path / "wh"
    shutil.copytree(quick_warehouse[0], root)
    facts = root / "campaigns" / "quick-sim.json"
    facts.write_text("{not json", encoding="utf-8")
    with pytest.raises(WarehouseError, match=r"quick-sim\.json: campaign facts are not JSON"):
        campaign_facts(str(root), "quick-sim")
    facts.unlink()
    with pytest.raises(WarehouseError, match=r"no campaign facts for campaign 'quick-sim'; re-ingest"):
        campaign_facts(str(root), "quick-sim")
