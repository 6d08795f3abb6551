"""Materialising: reproducible to the bit, one table version per run, commits in parts, export, errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from deltalake import DeltaTable
from views_support import CELLS, Views

from windscope.errors import CampaignError, WarehouseError
from windscope.store.export import export
from windscope.views import materialise, materialise_views

KEYS = ["flight", "start_utc_ns", "rotation", "split"]


def test_same_seed_same_views_to_the_bit_and_a_new_table_version(views: Views, tmp_path: Path) -> None:
    root = tmp_path / "wh"
    shutil.copytree(views.root, root)
    again = materialise_views(str(root), cells=CELLS, seed=0, truth_dirs={"quick-sim": views.campaign})
    assert again.table_versions["examples"] == views.summary.table_versions["examples"] + 1
    for view, order in (("state", ["flight", "utc_ns"]), ("features", ["flight", "utc_ns"]), ("examples", KEYS)):
        first = views.read(view).sort(order)
        assert first.equals(Views(root, views.ingested, again, views.campaign).read(view).sort(order)), view
    assert again.drag_rmse == views.summary.drag_rmse
    other = materialise_views(str(root), cells=CELLS, seed=1)
    assert other.drag_rmse == {}
    reseeded = Views(root, views.ingested, other, views.campaign).read("examples").select(KEYS).sort(KEYS)
    assert not views.read("examples").select(KEYS).sort(KEYS).equals(reseeded)
    assert other.splits["test"] == views.summary.splits["test"]


def _parts(root: Path, view: str, since: int) -> list[dict[str, object]]:
    history = DeltaTable(str(root / "tables" / view)).history()
    mine = sorted((h for h in history if int(h["version"]) >= since), key=lambda h: int(h["version"]))
    return [json.loads(h["windscope.views_part"]) for h in mine]


def test_flights_are_committed_in_parts_and_the_last_part_is_final(
    views: Views, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = tmp_path / "wh"
    shutil.copytree(views.ingested, root)
    # Three flights, two per commit: a full part, then the final one with the third flight.
    monkeypatch.setattr(materialise, "_FLIGHTS_PER_COMMIT", 2)
    summary = materialise_views(str(root), cells=CELLS)
    for view in ("state", "features"):
        assert _parts(root, view, 0) == [
            {"part": 1, "flights": 2, "final": False},
            {"part": 2, "flights": 3, "final": True},
        ]
    # Exactly full parts: the last one is still marked final, with no empty commit after it.
    monkeypatch.setattr(materialise, "_FLIGHTS_PER_COMMIT", 3)
    again = materialise_views(str(root), cells=CELLS)
    assert again.table_versions["state"] == summary.table_versions["state"] + 1
    assert _parts(root, "state", again.table_versions["state"]) == [{"part": 1, "flights": 3, "final": True}]


def test_export_carries_the_views_and_the_splits(views: Views, tmp_path: Path) -> None:
    summary = export(views.root, tmp_path / "out")
    assert summary.rows["examples"] == views.summary.rows["examples"]
    splits = json.loads((tmp_path / "out" / "splits.json").read_text())
    assert splits["test"]["flights"] == ["quick-sim/2021-09-12_f1"]
    schema = json.loads((tmp_path / "out" / "schema.json").read_text())
    units = {f["name"]: f["unit"] for f in schema["views"]["features"]["fields"]}
    assert units["drag_bx"] == "N"


def test_view_errors_say_what_to_do(views: Views, tmp_path: Path) -> None:
    root = views.ingested
    with pytest.raises(WarehouseError, match="window must be at least 2 rows"):
        materialise_views(str(root), window=1)
    with pytest.raises(WarehouseError, match=r"rate_hz must be positive \(got 0"):
        materialise_views(str(root), rate_hz=0)
    with pytest.raises(WarehouseError, match=r"truth given for campaign\(s\) nope .*campaigns here: quick-sim"):
        materialise_views(str(root), truth_dirs={"nope": tmp_path})
    with pytest.raises(CampaignError, match=r"no wind\.parquet here nor in"):
        materialise_views(str(root), truth_dirs={"quick-sim": tmp_path})
    with pytest.raises(WarehouseError, match="no windscope warehouse here"):
        materialise_views(str(tmp_path / "none"))
    assert not (root / "tables" / "state").exists()
