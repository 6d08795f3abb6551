"""The commit protocol: per-flight clock evidence, pooling from table rows, crash-atomic rewrites, schema version."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pyarrow as pa
import pytest
from deltalake import DeltaTable

from windscope.errors import WarehouseError
from windscope.ingest.clock import ClockModel
from windscope.ingest.timebase import ClockEstimate
from windscope.schemas.book import BOOK_SCHEMAS, CATALOG, CLOCKS, LATER_COLUMNS
from windscope.schemas.streams import SCHEMA_VERSION
from windscope.store.catalog import committed_flights, open_warehouse, schema_incompatibility
from windscope.store.check import check
from windscope.store.commit import NEXT_SUFFIX, clock_evidence, clock_row, pool
from windscope.store.ingest import IngestSummary, ingest
from windscope.store.layout import Warehouse
from windscope.store.seal import seal
from windscope.store.tables import (
    committed_versions,
    open_table,
    read_table,
    write_partition,
)

_FLIGHT = ("quick-sim", "2021-09-12_f1")


def _copy(quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path) -> Path:
    return Path(shutil.copytree(quick_warehouse[0], tmp_path / "wh"))


def _sorted_rows(wh: Warehouse, name: str) -> list[str]:
    return sorted(json.dumps(r, sort_keys=True, default=str) for r in read_table(wh, name).to_pylist())


def _estimate(device: str, drift: float, sigma: float, offset_ns: int = 10**18) -> ClockEstimate:
    model = ClockModel(
        offset_ns=offset_ns,
        drift_ppm=drift,
        d0_ns=0,
        uncertainty_s=0.002,
        method="thrust-vs-specific-force",
        confidence=0.9,
        note="fit",
        drift_uncertainty_ppm=sigma,
        pivot_ns=150 * 10**9,
    )
    return ClockEstimate(device, model, None, ())


def test_clock_rows_keep_each_flights_own_evidence(quick_warehouse: tuple[Path, IngestSummary]) -> None:
    rows = read_table(Warehouse.at(quick_warehouse[0]), CLOCKS).to_pylist()
    assert rows and all(row["flight_drift_ppm"] is not None and row["verdict"] for row in rows)
    for row in rows:
        own = clock_evidence(row)
        assert own is not None and own.device == row["device"]
        assert clock_row(row["campaign"], row["flight"], own, own)["flight_offset_ns"] == row["flight_offset_ns"]


def test_pooling_is_computed_from_rows_and_moves_only_flights_beyond_their_uncertainty() -> None:
    committed = []
    for flight, drift in (("f1", -30.0), ("f2", -31.0)):
        own = _estimate("rpm", drift, 1.0)
        committed.append(clock_row("c", flight, own, own))
    # Alone, f1 and f2 said -30 and -31 ppm (+-1); a third flight at -40 +- 0.5 pools them to about -37.6 ppm.
    from windscope.store.commit import FlightData
    from windscope.store.plan import FlightPlan

    plan = FlightPlan("c", "f3", {}, {}, {}, {}, None, None, None)  # type: ignore[arg-type]
    new = FlightData(plan, {}, {}, {"rpm": _estimate("rpm", -40.0, 0.5)}, {}, {})
    result = pool([new], committed)
    pooled = result.flights[0].estimates["rpm"].model.drift_ppm
    assert -40.0 < pooled < -31.0
    assert sorted(result.rewrites) == [("c", "f1"), ("c", "f2")]
    estimates, own = result.rewrites[("c", "f1")]
    assert estimates["rpm"].model.drift_ppm == pytest.approx(pooled)
    assert own["rpm"].model.drift_ppm == -30.0  # the flight's own evidence is kept as it was
    # A flight that agrees with the pool within its uncertainty is left alone.
    close = FlightData(plan, {}, {}, {"rpm": _estimate("rpm", -30.6, 1.0)}, {}, {})
    assert pool([close], committed).rewrites == {}


def test_rows_without_evidence_neither_vote_nor_move() -> None:
    own = _estimate("rpm", -30.0, 1.0)
    old = {k: v for k, v in clock_row("c", "f1", own, own).items() if k not in LATER_COLUMNS[CLOCKS]}
    old |= dict.fromkeys(LATER_COLUMNS[CLOCKS])
    assert clock_evidence(old) is None
    result = pool([], [old])
    assert result.without_evidence == (("c", "f1"),) and result.rewrites == {}


def test_every_catalog_commit_vouches_for_the_table_versions(quick_warehouse: tuple[Path, IngestSummary]) -> None:
    wh = Warehouse.at(quick_warehouse[0])
    versions = committed_versions(wh)
    assert versions is not None
    for name, version in versions.items():
        dt = open_table(wh, name)
        assert dt is not None and int(dt.version()) == version


def test_a_rewrite_killed_before_its_catalog_commit_is_invisible_and_rolled_back(
    quick_campaign: Path, quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    root = _copy(quick_warehouse, tmp_path)
    wh = Warehouse.at(root)
    before = {name: _sorted_rows(wh, name) for name in ("imu", CLOCKS)}
    # What a rewrite killed after its first table leaves: a new version of a committed flight's imu rows.
    imu = read_table(wh, "imu", flights=[_FLIGHT])
    shifted = imu.set_column(3, imu.schema.field("utc_ns"), pa.compute.add(imu["utc_ns"], 1_000_000))
    write_partition(wh, "imu", shifted, *_FLIGHT)
    assert {name: _sorted_rows(wh, name) for name in ("imu", CLOCKS)} == before  # readers see the old version
    result = check(root)
    assert result.ok, result.problems
    assert any(leftover.startswith("interrupted rewrite: table imu") for leftover in result.leftovers)
    ingest([quick_campaign], str(root))
    after = check(root)
    assert after.ok and after.leftovers == (), after
    latest = DeltaTable(wh.table_uri("imu")).to_pyarrow_dataset().to_table()
    assert sorted(latest["utc_ns"].to_pylist()) == sorted(read_table(wh, "imu")["utc_ns"].to_pylist())


def test_a_rewritten_archive_is_renamed_into_place_only_once_the_catalog_vouches_for_it(
    quick_campaign: Path, quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    root = _copy(quick_warehouse, tmp_path)
    wh = Warehouse.at(root)
    archive = Path(wh.path(wh.archive_key(*_FLIGHT)))
    original = archive.read_bytes()
    # Killed between the catalog commit and the rename: the committed archive waits beside the old one.
    Path(f"{archive}{NEXT_SUFFIX}").write_bytes(original)
    archive.write_bytes(original[:-1] + bytes([original[-1] ^ 1]))
    # Both versions are sealed, as the old version's ingest and the rewrite's seal before its catalog commit do.
    seal(wh, "ingest", keys=(wh.archive_key(*_FLIGHT), f"{wh.archive_key(*_FLIGHT)}{NEXT_SUFFIX}"))
    result = check(root)
    assert result.ok, result.problems
    assert any("not yet renamed into place" in leftover for leftover in result.leftovers)
    ingest([quick_campaign], str(root))
    assert archive.read_bytes() == original and not Path(f"{archive}{NEXT_SUFFIX}").exists()
    # Killed before the catalog commit: the new archive is not the committed one, and is deleted.
    Path(f"{archive}{NEXT_SUFFIX}").write_bytes(b"\x89MCAP0\r\nnot committed")
    result = check(root)
    assert result.ok and any("was being written by an interrupted ingest" in x for x in result.leftovers)
    ingest([quick_campaign], str(root))
    assert check(root).ok and check(root).leftovers == ()
    assert archive.read_bytes() == original and not Path(f"{archive}{NEXT_SUFFIX}").exists()


def test_a_changed_raw_file_rewrites_its_committed_flight_beside_the_old_version(
    quick_campaign: Path, quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    campaign = Path(shutil.copytree(quick_campaign, tmp_path / "campaign"))
    root = _copy(quick_warehouse, tmp_path)
    log = next((campaign / "raw").rglob("*.BIN"))
    log.write_bytes(log.read_bytes()[: int(log.stat().st_size * 0.9)])
    summary = ingest([campaign], str(root))
    assert len(summary.flights_ingested) == 1
    assert not list(root.rglob(f"*{NEXT_SUFFIX}"))
    result = check(root)
    assert result.ok and result.leftovers == (), result
    fresh = tmp_path / "fresh"
    ingest([campaign], str(fresh))
    for name in ("imu", "gnss", CLOCKS):
        assert _sorted_rows(Warehouse.at(root), name) == _sorted_rows(Warehouse.at(fresh), name)


def _catalog_with_version(root: Path, version: str) -> None:
    wh = Warehouse.at(root)
    rows = read_table(wh, CATALOG, flights=[_FLIGHT])
    rows = rows.set_column(
        rows.schema.get_field_index("schema_version"),
        BOOK_SCHEMAS[CATALOG].field("schema_version"),
        pa.array([version] * rows.num_rows),
    )
    write_partition(wh, CATALOG, rows, *_FLIGHT)


@pytest.mark.parametrize(
    ("recorded", "message"),
    [
        ("2.0.0", r"written with schema version 2\.0\.0, this windscope reads schema 1\.0\.0; re-ingest"),
        ("1.9.0", r"written with schema version 1\.9\.0, newer than this windscope's schema 1\.0\.0; upgrade"),
        ("one", r"schema version 'one' is not a version this windscope \(schema 1\.0\.0\) knows"),
    ],
)
def test_a_warehouse_of_another_schema_version_is_refused_naming_both(
    quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path, recorded: str, message: str
) -> None:
    assert SCHEMA_VERSION == "1.0.0"  # the messages below name it
    root = _copy(quick_warehouse, tmp_path)
    _catalog_with_version(root, recorded)
    with pytest.raises(WarehouseError, match=message):
        open_warehouse(str(root))
    with pytest.raises(WarehouseError, match=message):
        ingest([], str(root))


def test_older_minor_versions_open() -> None:
    assert schema_incompatibility(SCHEMA_VERSION) is None
    assert schema_incompatibility("1.0.9") is None


def test_a_clocks_table_written_before_per_flight_evidence_reads_back_with_nulls(
    quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    from deltalake import write_deltalake

    wh = Warehouse.at(tmp_path / "old")
    rows = read_table(Warehouse.at(quick_warehouse[0]), CLOCKS)
    old = rows.drop_columns(list(LATER_COLUMNS[CLOCKS]))
    write_deltalake(wh.table_uri(CLOCKS), old, partition_by=["campaign", "flight"])
    back = read_table(wh, CLOCKS)
    assert back.schema.equals(BOOK_SCHEMAS[CLOCKS])
    assert all(back[column].null_count == back.num_rows for column in LATER_COLUMNS[CLOCKS])
    # A new write into that older table adds the columns (schema merge) and keeps the old rows.
    fresh: dict[str, Any] = rows.slice(0, 1).to_pylist()[0] | {"flight": "new"}
    write_partition(wh, CLOCKS, pa.Table.from_pylist([fresh], schema=BOOK_SCHEMAS[CLOCKS]), "quick-sim", "new")
    assert read_table(wh, CLOCKS).num_rows == rows.num_rows + 1


def test_a_new_flight_is_committed_without_reading_the_committed_ones(
    quick_campaign: Path, quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    import tomllib

    from windscope.schemas.manifest import MANIFEST_NAME, dumps_toml
    from windscope.sim.campaign import simulate_campaign
    from windscope.sim.config import quick_config

    other = tmp_path / "other"
    simulate_campaign(other, quick_config(seed=2))
    campaign = Path(shutil.copytree(quick_campaign, tmp_path / "campaign"))
    document = tomllib.loads((campaign / MANIFEST_NAME).read_text(encoding="utf-8"))
    extra = tomllib.loads((other / MANIFEST_NAME).read_text(encoding="utf-8"))["flights"][0] | {"id": "new_f1"}
    for device, relative in extra["files"].items():
        (campaign / "new" / relative).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(other / relative, campaign / "new" / relative)
        extra["files"][device] = f"new/{relative}"
    document["flights"].append(extra)
    (campaign / MANIFEST_NAME).write_text(dumps_toml(document), encoding="utf-8")
    root = _copy(quick_warehouse, tmp_path)
    wh = Warehouse.at(root)
    # Without their archives (the raw bytes) and stream rows the committed flights could not be read again at all.
    for campaign_name, flight in sorted(committed_flights(wh)):
        Path(wh.path(wh.archive_key(campaign_name, flight))).unlink()
    for part in (root / "tables" / "imu").rglob("*.parquet"):
        part.write_bytes(b"gone")
    summary = ingest([campaign], str(root))
    assert summary.flights_ingested == ("quick-sim/new_f1",)
    assert summary.files_skipped == 14
    assert read_table(wh, CLOCKS, flights=[("quick-sim", "new_f1")]).num_rows == len(extra["files"])


def test_a_data_file_a_killed_rewrite_left_is_a_leftover_only_while_its_marker_says_so(
    quick_campaign: Path, quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    root = _copy(quick_warehouse, tmp_path)
    wh = Warehouse.at(root)
    partition = root / "tables" / "gnss" / f"campaign={_FLIGHT[0]}" / f"flight={_FLIGHT[1]}"
    stray = partition / "part-staged.parquet"
    stray.write_bytes(next(partition.glob("*.parquet")).read_bytes())
    assert not check(root).ok  # without a rewrite in progress, a file no commit added is damage
    marker = Path(wh.path(wh.rewrite_key(*_FLIGHT)))
    marker.parent.mkdir(parents=True)
    marker.write_text(json.dumps({"campaign": _FLIGHT[0], "flight": _FLIGHT[1]}))
    result = check(root)
    assert result.ok, result.problems
    assert any("part-staged.parquet is a data file of the rewrite" in leftover for leftover in result.leftovers)
    ingest([quick_campaign], str(root))
    assert not stray.exists() and not marker.exists()
    after = check(root)
    assert after.ok and after.leftovers == (), after
