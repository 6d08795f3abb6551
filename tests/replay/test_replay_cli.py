"""`windscope replay` on the command line: JSON, the .rrd and the MCAP written, one-line errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

from rrd import verify

WINDSCOPE = shutil.which("windscope", path=str(Path(sys.executable).parent))


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    assert WINDSCOPE is not None, "the windscope console script is not installed in this environment"
    return subprocess.run([WINDSCOPE, *args], check=False, capture_output=True, text=True, timeout=600)


def test_replay_saves_the_rrd_and_the_mcap(quick_warehouse: str, quick_flights: list[str], tmp_path: Path) -> None:
    rrd, mcap = tmp_path / "f.rrd", tmp_path / "f.mcap"
    done = _run("replay", "--warehouse", quick_warehouse, "--flight", quick_flights[0], "--save", str(rrd))
    assert done.returncode == 0, done.stderr
    assert f"open it: rerun {rrd}" in done.stdout and "missing" in done.stdout
    done = _run(
        "replay", "--warehouse", quick_warehouse, "--flights", *quick_flights[1:3], "--save", str(rrd), "--json"
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["flights"] == [f"quick-sim/{f}" for f in quick_flights[1:3]] and result["saved"] == str(rrd)
    assert result["rows"] > 1000 and result["mcap"] is None
    assert verify(rrd).returncode == 0
    done = _run("replay", "--warehouse", quick_warehouse, "--flight", quick_flights[0], "--mcap", str(mcap), "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["mcap"]["channels"]["/wind/truth"] > 100 and mcap.is_file()


def test_replay_errors_are_one_line(quick_warehouse: str, quick_flights: list[str], tmp_path: Path) -> None:
    for args, message in (
        (("--flight", "nope", "--save", str(tmp_path / "a.rrd")), "no flight 'nope'"),
        (("--flight", quick_flights[0]), "give --save FILE.rrd, --spawn, --serve-web or --mcap FILE"),
        (("--save", str(tmp_path / "a.rrd")), "give the flight to replay with --flight ID"),
        (("--serve",), "give the campaign to browse with --campaign C"),
        (("--flights", *quick_flights[:2], "--mcap", str(tmp_path / "a.mcap")), "exports one flight"),
        (("--flight", quick_flights[0], "--model", str(tmp_path), "--save", "a.rrd"), "no config.json"),
    ):
        done = _run("replay", "--warehouse", quick_warehouse, *args)
        assert done.returncode == 1, (args, done.stderr)
        assert done.stderr.startswith("error:") and message in done.stderr, (args, done.stderr)
        assert "Traceback" not in done.stderr
