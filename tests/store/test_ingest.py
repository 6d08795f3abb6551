"""Ingest: tables, idempotency, crash repair, locking, loose files, resync."""

from __future__ import annotations

import fcntl
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from windscope.errors import WarehouseError
from windscope.schemas.streams import stored_schema
from windscope.store.catalog import catalog, committed_flights
from windscope.store.check import check
from windscope.store.ingest import IngestSummary, ingest, resync
from windscope.store.layout import Warehouse
from windscope.store.tables import open_table, read_table, write_partition


def _versions(root: Path) -> dict[str, int]:
    wh = Warehouse.at(root)
    names = ["catalog", "clocks", "files", "imu", "gnss", "position", "wind_ref"]
    return {n: open_table(wh, n).version() for n in names if open_table(wh, n) is not None}  # type: ignore[union-attr]


def test_ingest_writes_every_stream_with_its_stored_schema(quick_warehouse: tuple[Path, IngestSummary]) -> None:
    root, summary = quick_warehouse
    assert len(summary.flights_ingested) == 3
    assert summary.files_ingested == 14
    wh = Warehouse.at(root)
    for stream in ("imu", "attitude", "gnss", "position", "rotors", "wind_ref", "events", "params"):
        table = read_table(wh, stream)
        assert table.schema.equals(stored_schema(stream), check_metadata=True)
        assert table.num_rows == summary.rows[stream]
        assert set(table["flight"].to_pylist()) == {f.split("/")[1] for f in summary.flights_ingested}


def test_position_rows_are_fixes_only_and_no_fix_epochs_are_counted(
    quick_warehouse: tuple[Path, IngestSummary],
) -> None:
    root, summary = quick_warehouse
    wh = Warehouse.at(root)
    gnss, position = read_table(wh, "gnss"), read_table(wh, "position")
    fixes = int(np.sum(gnss["fix_type"].to_numpy() >= 2))
    assert position.num_rows == fixes < gnss.num_rows
    counted = sum(int(w.split(": ")[1].split()[0]) for w in summary.warnings if "without a fix" in w)
    assert counted == gnss.num_rows - fixes


def test_second_ingest_is_a_no_op(quick_campaign: Path, quick_warehouse: tuple[Path, IngestSummary]) -> None:
    root, _ = quick_warehouse
    before = _versions(root)
    again = ingest([quick_campaign], str(root))
    assert again.flights_ingested == ()
    assert again.files_skipped == 14
    assert _versions(root) == before


def test_interrupted_flight_is_flagged_by_check_and_removed_by_next_ingest(
    quick_campaign: Path, quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    root = Path(shutil.copytree(quick_warehouse[0], tmp_path / "wh"))
    wh = Warehouse.at(root)
    imu = read_table(wh, "imu", flights=[("quick-sim", "2021-09-12_f1")])
    crashed = imu.set_column(1, stored_schema("imu").field("flight"), pa.array(["crashed"] * imu.num_rows))
    write_partition(wh, "imu", crashed, "quick-sim", "crashed")
    result = check(root)
    assert result.ok, result.problems  # a leftover of an uncommitted flight is not damage
    assert any("uncommitted: table imu holds rows of quick-sim/crashed" in p for p in result.leftovers)
    assert ("quick-sim", "crashed") not in committed_flights(wh)
    summary = ingest([quick_campaign], str(root))
    assert summary.repaired == ("quick-sim/crashed",)
    assert check(root).ok
    assert check(root).leftovers == ()


def test_a_second_writer_is_refused_while_the_lock_is_held(quick_campaign: Path, tmp_path: Path) -> None:
    root = tmp_path / "wh"
    root.mkdir()
    fd = os.open(root / ".windscope.lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        os.write(fd, b"4242")
        busy = r"locked by another windscope writer \(pid 4242\), still after waiting 0.2 s"
        with pytest.raises(WarehouseError, match=busy):
            ingest([quick_campaign], str(root), lock_wait_s=0.2)
    finally:
        os.close(fd)


def test_missing_source_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(WarehouseError, match="no such file or folder to ingest"):
        ingest([tmp_path / "nothing"], str(tmp_path / "wh"))


def test_loose_real_files_are_grouped_by_time_and_warned_about(real_data: Path, tmp_path: Path) -> None:
    files = [real_data / "arducopter-3.3-log171.bin", real_data / "ublox-mixed.ubx"]
    summary = ingest(files, f"file://{tmp_path / 'wh'}", campaign="real")
    assert any("no campaign.toml" in w and "grouped" in w for w in summary.warnings)
    assert summary.files_ingested == 2
    listing = catalog(tmp_path / "wh")
    flights = listing["campaigns"]["real"]["flights"]
    assert sum(len(f["devices"]) for f in flights.values()) == 2
    assert check(str(tmp_path / "wh")).ok
    assert ingest(files, str(tmp_path / "wh"), campaign="real").files_skipped == 2


def test_resync_rewrites_utc_from_device_ns_and_then_settles(
    quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    root = Path(shutil.copytree(quick_warehouse[0], tmp_path / "wh"))
    wh = Warehouse.at(root)
    device_before = read_table(wh, "imu").sort_by([("flight", "ascending"), ("device_ns", "ascending")])
    estimates = resync(str(root))
    assert set(estimates) == {"2021-09-12_f1", "2022-01-28_f1", "2022-01-28_f2"}
    after = read_table(wh, "imu").sort_by([("flight", "ascending"), ("device_ns", "ascending")])
    assert after["device_ns"].equals(device_before["device_ns"])
    clocks = {(r["flight"], r["device"]): r for r in read_table(wh, "clocks").to_pylist()}
    flight = after.filter(pa.compute.equal(after["flight"], "2022-01-28_f1"))
    model = clocks[("2022-01-28_f1", "pixhawk")]
    elapsed = (flight["device_ns"].to_numpy() - model["d0_ns"]).astype(np.float64)
    correction = np.rint(elapsed * model["drift_ppm"] * 1e-6).astype(np.int64)
    expected = flight["device_ns"].to_numpy() + model["offset_ns"] + correction
    np.testing.assert_array_equal(flight["utc_ns"].to_numpy(), expected)
    settled = _versions(root)
    resync(str(root))
    assert _versions(root) == settled
    assert check(root).ok


def test_attachment_names_are_made_safe() -> None:
    from windscope.store.layout import attachment_name

    assert attachment_name("raw/2021-09-12/f1/00000008.BIN") == "raw/2021-09-12/f1/00000008.BIN"
    assert attachment_name("../../etc/passwd") == "%2E%2E/%2E%2E/etc/passwd"
    assert attachment_name("/abs/./x\\y") == "abs/x%5Cy"
    assert attachment_name("bad\nname\x1b[31m.txt") == "bad%0Aname%1B%5B31m.txt"
    assert attachment_name("") == "unnamed"
