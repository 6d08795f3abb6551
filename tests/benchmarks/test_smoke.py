"""Each benchmark script starts and ends on tiny input; the runner records a run. No timing is asserted."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from windscope.models.inference import available_cores

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


def _run(script: str, *args: str | Path) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(
        [sys.executable, str(BENCHMARKS / script), *map(str, args)], capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return done


def _figures(path: Path) -> dict[str, dict[str, object]]:
    document = json.loads(path.read_text(encoding="utf-8"))
    assert document["details"]
    return {figure["name"]: figure for figure in document["figures"]}


def test_dataflash_judges_the_real_log_even_with_quick(tmp_path: Path, real_data: Path) -> None:
    _run("bench_dataflash.py", "--quick", "--repeats", "1", "--json", tmp_path / "f.json")
    figures = _figures(tmp_path / "f.json")
    speedup = figures["DataFlash decode, real ArduCopter 3.3 log: speedup vs pymavlink"]
    assert speedup["target"] == ">= 50 x"
    assert speedup["verdict"] == "met" or str(speedup["verdict"]).startswith("missed by ")


def test_simulate_quick_is_not_judged_against_the_full_target(tmp_path: Path) -> None:
    _run("bench_simulate.py", "--quick", "--json", tmp_path / "f.json")
    figures = _figures(tmp_path / "f.json")
    wall = figures["simulate the quick campaign (`windscope simulate DIR --seed 1 --quick`)"]
    assert wall["target"] == "< 120 s"
    assert wall["verdict"] == "not judged (--quick input)"
    assert figures["simulate the quick campaign: peak RSS"]["value"] > 0  # type: ignore[operator]


def test_ingest_on_an_existing_campaign(tmp_path: Path, quick_campaign: Path) -> None:
    _run("bench_ingest.py", "--quick", "--campaign", quick_campaign, "--json", tmp_path / "f.json")
    figures = _figures(tmp_path / "f.json")
    first = figures[f"ingest + sync of the campaign {quick_campaign}, first ingest"]
    assert first["verdict"] == "not judged (--quick input)"
    assert "no-op, 14 files skipped" in json.loads((tmp_path / "f.json").read_text())["details"]


def test_ingest_memory_on_an_existing_campaign(tmp_path: Path, quick_campaign: Path) -> None:
    _run("bench_ingest_memory.py", "--quick", "--campaign", quick_campaign, "--json", tmp_path / "f.json")
    figures = _figures(tmp_path / "f.json")
    # Both environments are measured: this venv (pandas is a dev extra) and one without it.
    for where in ("dev (pandas installed)", "runtime (no pandas)"):
        peak = figures[f"after (this tree), {where}: ingest of the campaign {quick_campaign}, peak RSS of the process"]
        assert peak["target"] == "<= 250 MB"
        assert peak["verdict"] == "not judged (--quick input)"
        assert figures[f"after (this tree), {where}: did the ingest import pandas? (1 yes, 0 no)"]["value"] == 0
    assert figures["reading the raw files: CPU, bytes / path"]["value"] > 0  # type: ignore[operator]


def test_mcap_rewrites_archives_byte_identical(tmp_path: Path, quick_campaign: Path) -> None:
    _run(
        "bench_mcap.py",
        "--quick",
        "--rows",
        "2000",
        "--repeats",
        "1",
        "--campaign",
        quick_campaign,
        "--json",
        tmp_path / "f.json",
    )
    details = json.loads((tmp_path / "f.json").read_text())["details"]
    assert "byte-identical to the ingested ones: True" in details
    assert "decoded values equal on every 997th row: True" in details


def test_a_standalone_script_appends_a_dated_section(tmp_path: Path) -> None:
    results = tmp_path / "RESULTS.md"
    results.write_text("# kept\n", encoding="utf-8")
    _run("bench_dataflash.py", "--quick", "--repeats", "1", "--results", results)
    text = results.read_text(encoding="utf-8")
    assert text.startswith("# kept\n")
    assert "## DataFlash decode" in text
    assert "Load average (1/5/15 min) at start:" in text
    assert "cores" in text


def test_runner_lists_unbuilt_stages_with_targets_and_no_number(tmp_path: Path) -> None:
    # Every stage has its script now; a benchmarks folder without bench_models.py shows how a missing one is listed.
    folder = tmp_path / "benchmarks"
    folder.mkdir()
    for name in ("run.py", "common.py"):
        shutil.copy(BENCHMARKS / name, folder / name)
    results = tmp_path / "RESULTS.md"
    done = subprocess.run(
        [sys.executable, str(folder / "run.py"), "--quick", "--only", "models", "--results", str(results)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    text = results.read_text(encoding="utf-8")
    assert "## Benchmark run " in text
    assert (
        "| GRU training, 50 epochs, rotated+reduced examples | - | compare: thesis 324 s (MATLAB, cluster) | "
        "not measured: bench_models.py not in benchmarks/ yet | - |"
    ) in text


def test_replay_bench_times_the_replay_beside_bare_send_columns(tmp_path: Path) -> None:
    _run("bench_replay.py", "--quick", "--json", tmp_path / "f.json")
    figures = _figures(tmp_path / "f.json")
    replay = figures["replay of a 1-minute flight, warehouse to .rrd"]
    bare = figures["bare send_columns of comparable columns (1-minute flight)"]
    ratio = figures["replay over bare send_columns (1-minute flight)"]
    assert replay["verdict"] == "not judged (--quick input)" and replay["target"] == "< 1.5 s"
    assert ratio["value"] == pytest.approx(replay["value"] / bare["value"])


def test_runner_rejects_an_unknown_script(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, str(BENCHMARKS / "run.py"), "--only", "nonesuch", "--results", str(tmp_path / "R.md")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 2
    assert "no benchmarks/bench_nonesuch.py" in done.stderr
    assert not (tmp_path / "R.md").exists()


@pytest.mark.parametrize("script", sorted(p.name for p in BENCHMARKS.glob("bench_*.py")))
def test_every_script_starts(script: str) -> None:
    assert "usage:" in _run(script, "--help").stdout


def test_rosbag_compares_both_readers_on_both_storages(tmp_path: Path) -> None:
    _run("bench_rosbag.py", "--quick", "--minutes", "0.2", "--repeats", "1", "--json", tmp_path / "f.json")
    figures = _figures(tmp_path / "f.json")
    for storage in ("mcap", "sqlite3"):
        ratio = next(f for name, f in figures.items() if f"({storage}," in name and "over rosbags" in name)
        assert ratio["target"] == ">= 0.5 x" and ratio["verdict"] == "not judged (--quick input)"
        assert ratio["value"] > 0  # type: ignore[operator]


def test_recurrent_floor_names_both_networks_and_is_not_judged_on_quick(tmp_path: Path) -> None:
    _run("bench_recurrent_floor.py", "--quick", "--json", tmp_path / "f.json")
    figures = _figures(tmp_path / "f.json")
    cores = available_cores()
    for cell in ("GRU", "LSTM"):
        floor = figures[f"{cell} floor on {cores} cores: (cheapest products + gate arithmetic) / cores"]
        assert floor["target"] == "<= 1.3 µs"
        assert floor["verdict"] == "not judged (--quick input)"
        assert floor["value"] > 0  # type: ignore[operator]
