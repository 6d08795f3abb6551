"""Crash safety: ingest SIGKILLed at random moments, concurrent ingests, stale locks.

Every kill is followed by ``check`` (it must pass: a kill leaves only uncommitted leftovers, never damage to
committed data) and by a complete re-ingest, whose tables must equal those of an uninterrupted ingest of the same
campaign. Ingest runs in a child process driven by ``_DRIVER``, which prints each progress message with a time
stamp, so every kill is attributed to the phase it interrupted.
"""

from __future__ import annotations

import fcntl
import itertools
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pytest

from windscope.schemas.streams import STREAMS, stored_schema
from windscope.sim.campaign import simulate_campaign
from windscope.sim.config import default_config, quick_config
from windscope.store.catalog import committed_flights
from windscope.store.check import check
from windscope.store.ingest import IngestSummary, ingest
from windscope.store.layout import CATALOG, CLOCKS, FILES, Warehouse
from windscope.store.seal import seal
from windscope.store.tables import delete_flights, read_table, write_partition

_DRIVER = """
import sys, time
start = float(sys.argv[4])
def say(message):
    print(f"{time.monotonic() - start:.3f} {message}", flush=True)
say("started")
from windscope.store.ingest import ingest
ingest([sys.argv[1]], sys.argv[2], campaign=sys.argv[3] or None, progress=say)
say("done")
"""

_SEED = 6


@dataclass(frozen=True)
class _Run:
    """One ingest child process: its exit code and its time-stamped progress lines."""

    returncode: int
    lines: tuple[tuple[float, str], ...]

    @property
    def phase(self) -> str:
        """The step the process was in when it ended (the last progress message, without the flight's name)."""
        if not self.lines:
            return "starting python"
        last = self.lines[-1][1]
        return last.split(": ", 1)[1].split()[0] if ": " in last else last.split()[0]


def _spawn(campaign: Path, warehouse: Path, name: str = "") -> tuple[subprocess.Popen[str], float]:
    """An ingest child whose temporary folder is beside the warehouse: the spill folders the kills leave stay in
    the test's own folder, not in the machine's /tmp."""
    start = time.monotonic()
    command = [sys.executable, "-c", _DRIVER, str(campaign), str(warehouse), name, repr(start)]
    scratch = warehouse.with_name(f"{warehouse.name}-tmp")
    scratch.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "TMPDIR": str(scratch)}
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env), start


def _finish(process: subprocess.Popen[str]) -> _Run:
    out, err = process.communicate(timeout=120)
    if process.returncode not in (0, -signal.SIGKILL):
        pytest.fail(f"ingest failed with {process.returncode}:\n{err}")
    lines = []
    for line in out.splitlines():
        stamp, _, message = line.partition(" ")
        lines.append((float(stamp), message))
    return _Run(process.returncode, tuple(lines))


def _killed_after(campaign: Path, warehouse: Path, anchor: str, delay: float) -> _Run:
    """Kill an ingest ``delay`` seconds after its first progress message containing ``anchor`` ("": its start).

    Counting from the child's own progress rather than from the spawn keeps the kills spread over the ingest
    when other work on the machine slows the interpreter's start.
    """
    process, start = _spawn(campaign, warehouse)
    seen = []
    if anchor:
        assert process.stdout is not None
        while line := process.stdout.readline():
            seen.append(line)
            if anchor in line:
                break
        start = time.monotonic()
    time.sleep(max(0.0, start + delay - time.monotonic()))
    process.send_signal(signal.SIGKILL)
    run = _finish(process)
    earlier = tuple((float(line.split(" ", 1)[0]), line.split(" ", 1)[1].rstrip("\n")) for line in seen)
    return _Run(run.returncode, earlier + run.lines)


def _logical(root: Path) -> dict[str, Any]:
    """Every table's rows (sorted) per committed flight, and each archive's sha256: what must survive a crash."""
    wh = Warehouse.at(root)
    content: dict[str, Any] = {}
    for name in (*STREAMS, CLOCKS, CATALOG):
        rows = read_table(wh, name).to_pylist()
        content[name] = sorted(json.dumps(row, sort_keys=True, default=str) for row in rows)
    files = read_table(wh, FILES)
    archives = files.filter(pc.equal(files["table"], "archive"))
    content["archives"] = sorted(zip(archives["path"].to_pylist(), archives["sha256"].to_pylist(), strict=True))
    return content


@pytest.fixture(scope="module")
def reference(quick_warehouse: tuple[Path, IngestSummary]) -> dict[str, Any]:
    return _logical(quick_warehouse[0])


@pytest.fixture(scope="module")
def timing(quick_campaign: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[float, float]:
    """Seconds from holding the lock, and from the first write, to the end: medians of three uninterrupted runs."""
    runs = [_finish(_spawn(quick_campaign, tmp_path_factory.mktemp("timing") / "wh")[0]) for _ in range(3)]
    working = sorted(run.lines[-1][0] - next(t for t, m in run.lines if "reading" in m) for run in runs)
    writing = sorted(run.lines[-1][0] - next(t for t, m in run.lines if "writing" in m) for run in runs)
    return working[1], writing[1]


def _kill_moments(working: float, writing: float) -> Iterator[tuple[str, float]]:
    """Seeded (anchor, delay) pairs: a few right at the start and just before the end, then ever more spread over
    the whole locked run and (every other one) over its writes, where the interesting states are."""
    rng = random.Random(_SEED)
    yield from [("", 0.0), ("started", 0.0), ("reading", 0.0), ("writing", writing * 0.97), ("writing", writing * 0.99)]
    spans = [("reading", working), ("writing", writing)]
    for i in itertools.count():
        yield spans[i % 2][0], rng.uniform(0.0, spans[i % 2][1])


def _leftover_kind(leftover: str) -> str:
    if "no flight committed yet" in leftover:
        return "first ingest, no catalog yet"
    if "holds rows of" in leftover:
        return "uncommitted rows"
    if "killed before its commit" in leftover:
        return "Delta data file before its commit"
    return "archive or facts file of an uncommitted flight"


def _inside(phases: Counter[str]) -> int:
    """Kills that landed inside an ingest: after its start, before its end."""
    outside = ("starting python", "started", "finished before the kill")
    return sum(n for phase, n in phases.items() if phase not in outside)


def _crash_and_recover(
    quick_campaign: Path,
    reference: dict[str, Any],
    tmp_path: Path,
    timing: tuple[float, float],
    inside: int,
    writing: int = 0,
) -> tuple[Counter[str], Counter[str]]:
    """Kill, check, re-ingest and compare, once per moment, until ``inside`` kills landed inside an ingest and
    ``writing`` of them in its writes.

    The moments come from uninterrupted runs timed beforehand; on a machine whose load changes, an ingest may end
    before its kill, so moments are drawn until enough kills hit (at most three times as many as wanted).
    Returns kills per phase and leftovers per kind.
    """
    phases: Counter[str] = Counter()
    kinds: Counter[str] = Counter()
    moments = _kill_moments(*timing)
    for index in range(3 * inside + 5):
        if _inside(phases) >= inside and phases["writing"] >= writing:
            break
        anchor, delay = next(moments)
        root = tmp_path / f"wh{index}"
        run = _killed_after(quick_campaign, root, anchor, delay)
        phases["finished before the kill" if run.returncode == 0 else run.phase] += 1
        if root.exists():
            result = check(root)
            assert result.ok, (delay, run.phase, result.problems)
            kinds.update({_leftover_kind(leftover) for leftover in result.leftovers})
        else:
            assert run.phase in ("starting python", "started"), "ingest wrote something outside the warehouse"
        ingest([quick_campaign], str(root))
        after = check(root)
        assert after.ok and not after.leftovers, (delay, run.phase, after)
        assert _logical(root) == reference, (delay, run.phase)
    print(f"\n{sum(phases.values())} kills by phase: {dict(phases)}; leftovers found by check: {dict(kinds)}")
    return phases, kinds


def test_ingest_killed_at_random_moments_recovers_to_the_uninterrupted_tables(
    quick_campaign: Path, reference: dict[str, Any], tmp_path: Path, timing: tuple[float, float]
) -> None:
    phases, kinds = _crash_and_recover(quick_campaign, reference, tmp_path, timing, inside=20, writing=8)
    assert _inside(phases) >= 20
    assert phases["writing"] >= 8
    assert kinds["uncommitted rows"] >= 3


@pytest.mark.slow
def test_ingest_killed_fifty_times_recovers(
    quick_campaign: Path, reference: dict[str, Any], tmp_path: Path, timing: tuple[float, float]
) -> None:
    phases, _ = _crash_and_recover(quick_campaign, reference, tmp_path, timing, inside=50)
    assert _inside(phases) >= 50


def test_two_ingests_of_one_campaign_at_once_equal_one_ingest(
    quick_campaign: Path, reference: dict[str, Any], tmp_path: Path
) -> None:
    root = tmp_path / "wh"
    runs = [_finish(process) for process, _ in [_spawn(quick_campaign, root), _spawn(quick_campaign, root)]]
    assert [run.returncode for run in runs] == [0, 0]
    messages = [[message for _, message in run.lines] for run in runs]
    assert sum(any("already in the warehouse" in m for m in ms) for ms in messages) == 1
    assert check(root).ok
    assert _logical(root) == reference


def test_two_ingests_of_different_campaigns_at_once_equal_them_one_after_the_other(
    quick_campaign: Path, tmp_path: Path
) -> None:
    other = tmp_path / "other"
    simulate_campaign(other, quick_config(seed=2))
    sequential = tmp_path / "sequential"
    ingest([quick_campaign], str(sequential))
    ingest([other], str(sequential), campaign="other")
    together = tmp_path / "together"
    first, _ = _spawn(quick_campaign, together)
    second, _ = _spawn(other, together, "other")
    assert [_finish(first).returncode, _finish(second).returncode] == [0, 0]
    assert check(together).ok
    assert _logical(together) == _logical(sequential)


def test_a_lock_left_by_a_killed_ingest_does_not_block_the_next(
    quick_campaign: Path, reference: dict[str, Any], tmp_path: Path
) -> None:
    root = tmp_path / "wh"
    process, _ = _spawn(quick_campaign, root)
    assert process.stdout is not None
    while "reading" not in process.stdout.readline():  # the lock is taken before the first file is read
        pass
    holder = int((root / ".windscope.lock").read_text())
    assert holder == process.pid
    process.kill()
    process.communicate(timeout=60)
    assert (root / ".windscope.lock").read_text() == str(holder), "the killed process could not clean up"
    fd = os.open(root / ".windscope.lock", os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # the kernel released the dead process's lock
        fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
    started = time.monotonic()
    summary = ingest([quick_campaign], str(root), lock_wait_s=0.0)
    assert time.monotonic() - started < 60
    assert len(summary.flights_ingested) == 3
    assert _logical(root) == reference


def test_a_delta_write_or_archive_write_killed_before_its_commit_is_a_leftover_that_ingest_removes(
    quick_campaign: Path, quick_warehouse: tuple[Path, IngestSummary], reference: dict[str, Any], tmp_path: Path
) -> None:
    root = Path(shutil.copytree(quick_warehouse[0], tmp_path / "wh"))
    wh = Warehouse.at(root)
    imu = read_table(wh, "imu", flights=[("quick-sim", "2021-09-12_f1")])
    crashed = imu.set_column(1, stored_schema("imu").field("flight"), pa.array(["crashed"] * imu.num_rows))
    write_partition(wh, "imu", crashed, "quick-sim", "crashed")
    # What a kill between a Delta write's data files and its commit leaves: the files, no commit naming them.
    log = sorted((root / "tables" / "imu" / "_delta_log").glob("*.json"))
    log[-1].unlink()
    partition = root / "tables" / "imu" / "campaign=quick-sim" / "flight=crashed"
    data_file = next(partition.glob("*.parquet"))
    (partition / f"{data_file.name}#1").write_bytes(data_file.read_bytes()[:100])  # an object-store staging file
    (root / "archive" / "quick-sim" / "crashed.mcap.partial").write_bytes(b"\x89MCAP0\r\n")
    (root / "campaigns" / "quick-sim.json.partial").write_text("{")
    result = check(root)
    assert result.ok, result.problems
    assert {_leftover_kind(leftover) for leftover in result.leftovers} == {
        "Delta data file before its commit",
        "archive or facts file of an uncommitted flight",
    }
    assert sum("killed before its commit" in leftover for leftover in result.leftovers) == 2
    summary = ingest([quick_campaign], str(root))
    assert summary.repaired == ("quick-sim/crashed",)
    after = check(root)
    assert after.ok and after.leftovers == (), after
    assert not partition.exists() or not any(partition.iterdir())
    assert _logical(root) == reference


def test_an_unreferenced_file_in_a_committed_flight_is_still_damage(
    quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    root = Path(shutil.copytree(quick_warehouse[0], tmp_path / "wh"))
    partition = root / "tables" / "gnss" / "campaign=quick-sim" / "flight=2021-09-12_f1"
    (partition / "part-stray.parquet").write_bytes(b"x")
    result = check(root)
    assert not result.ok
    assert any(
        p.startswith("orphaned: ") and "part-stray.parquet is in no commit of table gnss" in p for p in result.problems
    )


@pytest.mark.slow
def test_the_default_campaign_resumed_after_a_crash_gets_the_clocks_of_one_run(tmp_path: Path) -> None:
    """A kill after the first flight's commit: the resumed run must pool drifts with the committed flight too."""
    campaign = tmp_path / "campaign"
    simulate_campaign(campaign, default_config(seed=1))
    whole = tmp_path / "whole"
    ingest([campaign], str(whole))
    resumed = Path(shutil.copytree(whole, tmp_path / "resumed"))
    flights = sorted(committed_flights(Warehouse.at(resumed)))
    # Removing the catalog rows of the later flights is the state the kill leaves: their rows are uncommitted.
    delete_flights(Warehouse.at(resumed), CATALOG, flights[1:])
    # The catalog commit made here by hand stands for the one a killed ingest left; sealed as that ingest sealed it.
    seal(Warehouse.at(resumed), "ingest", tables=(CATALOG,))
    assert check(resumed).ok
    summary = ingest([campaign], str(resumed))
    assert len(summary.flights_ingested) == len(flights) - 1
    assert _logical(resumed) == _logical(whole)


@pytest.fixture(scope="module")
def rewrite_case(
    quick_campaign: Path, quick_warehouse: tuple[Path, IngestSummary], tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, dict[str, Any], float]:
    """The campaign with a committed flight's log changed, the tables an uninterrupted re-ingest gives, and how
    long that re-ingest writes (from its "writing" message to its end)."""
    campaign = Path(shutil.copytree(quick_campaign, tmp_path_factory.mktemp("changed") / "campaign"))
    log = next((campaign / "raw").rglob("*.BIN"))
    log.write_bytes(log.read_bytes()[: int(log.stat().st_size * 0.9)])
    root = Path(shutil.copytree(quick_warehouse[0], tmp_path_factory.mktemp("rewritten") / "wh"))
    run = _finish(_spawn(campaign, root)[0])
    writing = run.lines[-1][0] - next(t for t, m in run.lines if "writing" in m)
    return campaign, _logical(root), writing


def _rewrite_killed(
    quick_warehouse: tuple[Path, IngestSummary],
    rewrite_case: tuple[Path, dict[str, Any], float],
    tmp_path: Path,
    kills: int,
) -> Counter[str]:
    """Kill the rewrite of a committed flight at seeded moments of its writes; check, re-ingest and compare."""
    campaign, reference, writing = rewrite_case
    rng = random.Random(_SEED)
    phases: Counter[str] = Counter()
    kinds: Counter[str] = Counter()
    for index in range(kills):
        root = Path(shutil.copytree(quick_warehouse[0], tmp_path / f"wh{index}"))
        # The writes' span varies with the machine's load, so the kills aim at its first four fifths.
        delay = writing * rng.uniform(0.0, 0.8)
        run = _killed_after(campaign, root, "writing", delay)
        phases["finished before the kill" if run.returncode == 0 else run.phase] += 1
        result = check(root)
        assert result.ok, (delay, run.phase, result.problems)
        kinds.update(leftover.split(":")[0] for leftover in result.leftovers)
        ingest([campaign], str(root))
        after = check(root)
        assert after.ok and not after.leftovers, (delay, run.phase, after)
        assert _logical(root) == reference, (delay, run.phase)
    print(f"\n{kills} kills of a rewrite by phase: {dict(phases)}; leftovers found by check: {dict(kinds)}")
    return phases


def test_a_rewrite_of_a_committed_flight_killed_at_random_moments_recovers(
    quick_warehouse: tuple[Path, IngestSummary], rewrite_case: tuple[Path, dict[str, Any], float], tmp_path: Path
) -> None:
    phases = _rewrite_killed(quick_warehouse, rewrite_case, tmp_path, kills=6)
    assert phases["writing"] >= 3


@pytest.mark.slow
def test_a_rewrite_of_a_committed_flight_killed_thirty_times_recovers(
    quick_warehouse: tuple[Path, IngestSummary], rewrite_case: tuple[Path, dict[str, Any], float], tmp_path: Path
) -> None:
    phases = _rewrite_killed(quick_warehouse, rewrite_case, tmp_path, kills=30)
    assert phases["writing"] >= 20
