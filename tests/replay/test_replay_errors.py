"""Replay errors: one line each, what, where and what to do."""

from __future__ import annotations

from pathlib import Path

import pytest

from windscope.errors import WarehouseError
from windscope.replay import load_flight, replay, write_campaign
from windscope.store.ingest import ingest


def test_an_unknown_flight_lists_the_flights_there(quick_warehouse: str, quick_flights: list[str]) -> None:
    with pytest.raises(WarehouseError, match=rf"no flight 'nope'; flights here include .*{quick_flights[0]}.*catalog"):
        load_flight(quick_warehouse, "nope")
    with pytest.raises(WarehouseError, match=r"no flight .* in campaign 'other'"):
        load_flight(quick_warehouse, quick_flights[0], campaign="other")


def test_a_flight_without_views_asks_for_them(quick_campaign: Path, quick_flights: list[str], tmp_path: Path) -> None:
    warehouse = str(tmp_path / "wh")
    ingest([quick_campaign], warehouse)
    with pytest.raises(WarehouseError, match=r"has no views yet; run `windscope views --warehouse .*` first"):
        load_flight(warehouse, quick_flights[0])


def test_a_replay_needs_exactly_one_destination(quick_warehouse: str, quick_flights: list[str], tmp_path: Path) -> None:
    with pytest.raises(WarehouseError, match=r"give exactly one of --save FILE.rrd, --spawn or --serve-web"):
        replay(quick_warehouse, [quick_flights[0]])
    with pytest.raises(WarehouseError, match=r"give exactly one of"):
        replay(quick_warehouse, [quick_flights[0]], save=tmp_path / "a.rrd", spawn=True)
    with pytest.raises(WarehouseError, match=r"no flight to replay; give --flight ID"):
        replay(quick_warehouse, [], save=tmp_path / "a.rrd")


def test_an_unknown_campaign_lists_the_campaigns(quick_warehouse: str, tmp_path: Path) -> None:
    with pytest.raises(WarehouseError, match=r"no campaign 'nope' here; campaigns: quick-sim"):
        write_campaign(quick_warehouse, "nope", tmp_path / "out")
