"""The command line: thin wrappers, JSON output, one-line errors with a non-zero exit."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

WINDSCOPE = shutil.which("windscope", path=str(Path(sys.executable).parent))


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    assert WINDSCOPE is not None, "the windscope console script is not installed in this environment"
    return subprocess.run([WINDSCOPE, *args], check=False, capture_output=True, text=True, timeout=600)


def test_info_describes_a_raw_log(quick_campaign: Path) -> None:
    path = next((quick_campaign / "raw").rglob("*.BIN"))
    done = _run("info", str(path), "--json")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["format"] == "dataflash"
    assert summary["streams"]["imu"]["rate_hz"] == 25.0
    assert summary["utc_start"].startswith("2021-09-12T17:59")
    assert summary["records"]["IMU[0]"] == summary["streams"]["imu"]["rows"]
    human = _run("info", str(path))
    assert "dataflash" in human.stdout and "imu" in human.stdout


def test_errors_are_one_line_and_exit_1(tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.bin"
    garbage.write_bytes(b"\x00\x01not a log at all" * 10)
    done = _run("info", str(garbage))
    assert done.returncode == 1
    assert done.stderr.count("\n") == 1 and done.stderr.startswith("error:")
    assert "garbage.bin at byte 0: unrecognised content" in done.stderr
    missing = _run("catalog", "--warehouse", str(tmp_path / "nowhere"))
    assert missing.returncode == 1 and "no windscope warehouse here" in missing.stderr
    usage = _run("info")
    assert usage.returncode == 2 and "Missing argument" in usage.stderr


def test_quick_demo_runs_end_to_end(tmp_path: Path) -> None:
    done = _run("demo", "--quick", "--out", str(tmp_path / "demo"), "--json")
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["flights_ingested"] == 3 and result["check_ok"] is True
    assert result["rows"]["imu"] > 1000 and result["rows"]["wind_ref"] > 1000
    # The floor: the reference station is not the wind at the drone, nor the other station's wind.
    assert 0.05 < result["floor"]["truth"]["rmse"] < 1.5 and result["floor"]["truth"]["n"] > 300
    assert 0.05 < result["floor"]["stations"]["rmse"] < 1.5
    # The observers: DESIGN.md's demo contract, each model's metrics.json on the held-out test flight.
    assert {"warehouse", "report", "replay", "models", "floor"} <= set(result)
    assert set(result["models"]) == {"gru_hybrid_rpm", "constant_drag", "polynomial"}
    for name, metrics in result["models"].items():
        assert metrics["model"] == name and {"validation", "test"} <= set(metrics["splits"])
        assert 0.05 < metrics["splits"]["test"]["truth"]["rmse"] < 3.0, name
    report = Path(result["report"])
    assert report.is_file() and "gru_hybrid_rpm" in report.read_text(encoding="utf-8")
    assert Path(result["replay"]).is_file() and result["replay"].endswith(".rrd")  # the held-out flight's replay
    # Run again, for people: nothing is ingested twice, and the comparison table is printed.
    again = _run("demo", "--quick", "--out", str(tmp_path / "demo"))
    assert again.returncode == 0 and "(3 already stored)" in again.stdout, again.stderr
    assert "gru_hybrid_rpm" in again.stdout and "vs truth" in again.stdout and "floor" in again.stdout


def test_every_command_prints_for_people_without_a_traceback(quick_campaign: Path, tmp_path: Path) -> None:
    warehouse = str(tmp_path / "wh")
    commands = [
        ("ingest", str(quick_campaign), "--warehouse", warehouse),
        ("ingest", str(quick_campaign), "--warehouse", warehouse),
        ("catalog", "--warehouse", warehouse),
        ("check", "--warehouse", warehouse),
        ("sync", str(quick_campaign)),
        ("sync", "--warehouse", warehouse),
        ("views", "--warehouse", warehouse, "--truth", str(quick_campaign), "--histogram", str(tmp_path / "h")),
        ("replay", "--warehouse", warehouse, "--flight", "2021-09-12_f1", "--save", str(tmp_path / "f.rrd")),
        ("export", "--warehouse", warehouse, "--out", str(tmp_path / "ds"), "--format", "parquet,csv"),
    ]
    for command in commands:
        done = _run(*command)
        assert done.returncode == 0, f"{command}: {done.stderr}"
        assert "Traceback" not in done.stdout + done.stderr and done.stdout.strip(), command
    assert "skipped 3 already stored" in _run(*commands[1]).stdout
    assert (tmp_path / "h" / "drag_body_histogram.png").is_file()
