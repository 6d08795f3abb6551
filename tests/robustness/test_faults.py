"""Sensor faults are data: counted per reason, excluded from the streams, never silently kept or lost."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from logs import dataflash_log, ubx_log
from pymavlink import mavutil

from windscope.errors import ManifestError
from windscope.ingest import dataflash, gill, mapped, ubx
from windscope.sim.dataflash_writer import DataFlashWriter

PLANE = Path(__file__).resolve().parents[1] / "data" / "real" / "arduplane-truncated-64k.BIN"


def test_gill_faults_match_the_simulator_truth(quick_campaign: Path) -> None:
    faults = json.loads((quick_campaign / "truth" / "faults.json").read_text())
    assert faults
    for relative, truth in faults.items():
        result = gill.read(quick_campaign / relative)
        dropped = result.report.dropped
        assert dropped.get("checksum", 0) == len(truth["bad_checksum_lines"])
        status_drops = {k.removeprefix("status "): v for k, v in dropped.items() if k.startswith("status ")}
        # A line with both a bad checksum and a fault status counts once, as a checksum failure.
        for code, count in status_drops.items():
            assert count <= truth["status_lines"][code]
        assert sum(status_drops.values()) >= sum(truth["status_lines"].values()) - len(truth["bad_checksum_lines"])
        table = result.streams["wind_ref"]
        assert table.num_rows == truth["lines"] - sum(dropped.values())
        assert set(table.column("status").to_pylist()) <= {0}


def test_epochs_without_fix_stay_in_gnss(tmp_path: Path) -> None:
    table = ubx.read(ubx_log(tmp_path)).streams["gnss"]
    assert table.column("fix_type").to_pylist() == [0, 0, 3, 3, 3, 3, 3, 3]


def test_out_of_range_values_are_dropped_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "bad.bin"
    t = np.arange(4, dtype=np.uint64) * 20_000 + 100_000
    with DataFlashWriter(path) as log:
        log.add_messages("IMU", {"TimeUS": t, "AccX": [0.0, np.nan, np.inf, 0.0], "AccZ": np.full(4, -9.81)})
        log.add_messages("GPS", {"TimeUS": t, "Status": np.full(4, 3), "Lat": [47.0, 95.0, 47.0, -91.0]})
        log.add_messages("ESC", {"TimeUS": t, "RPM": [4000.0, -10.0, 4000.0, 4000.0]})
    result = dataflash.read(path)
    assert result.report.dropped == {"acc_x not finite": 2, "lat out of range": 2, "rpm_1 out of range": 1}
    assert result.streams["imu"].num_rows == 2 and result.streams["gnss"].num_rows == 2
    assert result.streams["rotors"].column("rpm_1").to_pylist() == [4000.0, 4000.0, 4000.0]


def test_out_of_order_records_are_kept_and_sorted(tmp_path: Path) -> None:
    path = tmp_path / "backwards.bin"
    with DataFlashWriter(path) as log:
        log.add_messages("ATT", {"TimeUS": np.array([300, 100, 200], dtype=np.uint64), "Roll": [3.0, 1.0, 2.0]})
    table = dataflash.read(path).streams["attitude"]
    assert table.column("device_ns").to_pylist() == [100_000, 200_000, 300_000]
    assert np.degrees(table.column("roll").to_numpy()).round(6).tolist() == [1.0, 2.0, 3.0]


def test_real_truncated_log_keeps_every_complete_record() -> None:
    tables, report = dataflash.read_messages_with_report(PLANE)
    assert report.truncated and report.dropped == {"truncated record": 1}
    log = mavutil.mavlink_connection(str(PLANE))
    count = 0
    while log.recv_match() is not None:
        count += 1
    assert sum(table.num_rows for table in tables.values()) == count


def test_damaged_fmt_skips_its_records_with_a_warning(tmp_path: Path) -> None:
    path = dataflash_log(tmp_path)
    data = bytearray(path.read_bytes())
    at = data.find(b"GPS\x00")
    labels = data.find(b"Status", at)
    data[labels : labels + 6] = b"Stxtus"
    path.write_bytes(bytes(data))
    result = dataflash.read(path)
    assert result.report.dropped == {"GPS[0] without usable fields": 6}
    assert "gnss" not in result.streams and result.clock is None


def test_mapping_cannot_reach_outside_its_folder_through_a_symlink(tmp_path: Path) -> None:
    outside = tmp_path / "outside.csv"
    outside.write_text("timestamp,u,v,ws\n2024-05-01T12:00:00,1,1,1\n")
    folder = tmp_path / "station"
    folder.mkdir()
    os.symlink(outside, folder / "station.csv")
    (folder / "station.toml").write_text('file = "station.csv"\nstream = "wind_ref"\n[time]\ncolumn = "timestamp"\n')
    with pytest.raises(ManifestError, match="is outside the mapping file's folder"):
        mapped.read(folder / "station.toml")
    (folder / "dots.toml").write_text('file = "../outside.csv"\nstream = "wind_ref"\n[time]\ncolumn = "timestamp"\n')
    with pytest.raises(ManifestError, match=r"'\.\./outside\.csv' is outside"):
        mapped.read(folder / "dots.toml")
