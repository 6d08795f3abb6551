"""Spill folders of killed ingests: the next ingest removes them, and never a running ingest's.

The ingests run in child processes whose temporary folder (``TMPDIR``) is the test's own, so that what they leave
is seen here and nothing reaches the machine's /tmp.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from windscope.store.check import check
from windscope.store.ingest import ingest
from windscope.store.spill import OWNER_LOCK, PREFIX, spill_folder

_INGEST = "import sys; from windscope.store.ingest import ingest; ingest([sys.argv[1]], sys.argv[2])"


def _spill_folders(scratch: Path) -> set[Path]:
    return {p for p in scratch.iterdir() if p.name.startswith(PREFIX)}


def _ingest_child(campaign: Path, warehouse: Path, scratch: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "TMPDIR": str(scratch)}
    return subprocess.Popen([sys.executable, "-c", _INGEST, str(campaign), str(warehouse)], env=env)


def _wait_for_a_flight_set_aside(child: subprocess.Popen[bytes], scratch: Path, known: set[Path]) -> Path:
    """The child's spill folder, once it holds a flight's raw bytes (the child is then mid-spill)."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        assert child.poll() is None, "the ingest ended before it set a flight aside"
        for folder in _spill_folders(scratch) - known:
            if any((folder / "0").glob("raw-*")):
                return folder
        time.sleep(0.01)
    pytest.fail("no flight was set aside within two minutes")


@pytest.fixture
def scratch(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The temporary folder of this process and of its ingest children."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def test_the_next_ingest_removes_a_killed_ingests_spill_folder_and_keeps_a_running_ones(
    quick_campaign: Path, tmp_path: Path, scratch: Path
) -> None:
    killed = _ingest_child(quick_campaign, tmp_path / "killed", scratch)
    left = _wait_for_a_flight_set_aside(killed, scratch, set())
    killed.send_signal(signal.SIGKILL)
    assert killed.wait(timeout=60) == -signal.SIGKILL
    assert left.is_dir() and any(left.rglob("raw-*")), "a SIGKILLed ingest cannot remove its folder"
    assert left.name.startswith(f"{PREFIX}{killed.pid}-")  # the name says whose it was

    running = _ingest_child(quick_campaign, tmp_path / "running", scratch)
    held = _wait_for_a_flight_set_aside(running, scratch, {left})
    running.send_signal(signal.SIGSTOP)  # a live ingest, paused mid-spill with its lock held
    try:
        ingest([quick_campaign], str(tmp_path / "next"))
        assert not left.exists(), "the next ingest left the killed ingest's folder"
        assert held.is_dir() and (held / OWNER_LOCK).is_file(), "the next ingest removed a running ingest's folder"
    finally:
        running.send_signal(signal.SIGCONT)
    assert running.wait(timeout=300) == 0
    assert check(tmp_path / "running").ok and check(tmp_path / "next").ok
    assert not any(scratch.iterdir()), sorted(scratch.iterdir())  # every ingest that ended removed its own


def test_the_sweep_leaves_folders_it_cannot_attribute(scratch: Path, tmp_path: Path) -> None:
    """An older windscope's folder (no lock file) has no owner to ask; a staging folder of a live pid may be
    about to take its lock: both stay. A staging folder of a pid that is gone is removed."""
    legacy = scratch / f"{PREFIX}abc123xy"
    legacy.mkdir()
    starting = scratch / f".{PREFIX}new-{os.getpid()}-abcd"
    starting.mkdir()
    (starting / OWNER_LOCK).touch()
    ended = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], check=True, capture_output=True, text=True
    )
    dead = scratch / f".{PREFIX}new-{int(ended.stdout)}-efgh"
    dead.mkdir()
    with spill_folder() as spill:
        assert legacy.is_dir() and starting.is_dir()
        assert not dead.exists()
        del spill
    assert sorted(scratch.iterdir()) == sorted([legacy, starting])
