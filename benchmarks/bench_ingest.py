"""Warehouse ingest of the default simulated campaign: first ingest (with sync), re-ingest, check, export, and
incremental ingest (one new flight into a warehouse holding the 18 flights).

Targets: the first ingest, clock alignment included, under 30 s on 2 cores; the second ingest a no-op (issue 4);
one new flight into the 18-flight warehouse at most 1.5x the cost of that flight into an empty one (issue 10).

The new flight is the first flight of the default campaign simulated with seed 2, added to the seed-1 campaign
under another id (so that its devices pool with the campaign's). It is ingested in a child process per run,
(a) into a copy of the warehouse holding the 18 flights, through the campaign's manifest with the new flight
added, and (b) into an empty warehouse through a manifest listing only it; each child reports its wall time and
peak RSS growth. ``--before DIR`` measures the same with the code in DIR too (``PYTHONPATH=DIR`` for the
children, which also build that code's own 18-flight warehouse), side by side.

Usage: ``.venv/bin/python benchmarks/bench_ingest.py [--campaign DIR] [--quick] [--repeats N]
[--incremental-only] [--before DIR]`` (default: simulate the default campaign, seed 1, or with ``--quick`` the
quick one, into a temporary folder first; the simulation is not timed). Each repeat ingests into a fresh warehouse.
Appends a dated section to ``benchmarks/RESULTS.md`` (``--json FILE``: hands it to ``run.py`` instead).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common import (
    REPOSITORY,
    Figure,
    Timing,
    judged,
    load_average,
    parse_arguments,
    peak_rss_bytes,
    publish,
    reset_peak_rss,
    rss_bytes,
    run_child,
)

from windscope.schemas.manifest import MANIFEST_NAME, dumps_toml
from windscope.store.check import check
from windscope.store.export import export
from windscope.store.ingest import ingest

TARGET_S = 30.0
INCREMENTAL_TARGET_RATIO = 1.5
NEW_FLIGHT_ID = "seed2_f1"

# Run in a child process per measurement, so that each has its own peak RSS and its own code (PYTHONPATH).
_CHILD = """
import json, sys, time
sys.path.insert(0, sys.argv[3])
from common import peak_rss_bytes, reset_peak_rss, rss_bytes
from windscope.store.ingest import ingest
reset_peak_rss()
base = rss_bytes()
started, cpu = time.perf_counter(), time.process_time()
summary = ingest([sys.argv[1]], sys.argv[2])
print(json.dumps({"s": time.perf_counter() - started, "cpu": time.process_time() - cpu,
                  "growth": peak_rss_bytes() - base,
                  "ingested": list(summary.flights_ingested), "skipped": len(summary.flights_skipped),
                  "rewritten": sum("utc_ns rewritten" in w for w in summary.warnings)}))
"""


@dataclass(frozen=True)
class IngestRun:
    """One pass over a fresh warehouse: seconds of each step, what they did, the first ingest's peak RSS growth."""

    first_s: float
    second_s: float
    check_s: float
    export_s: float
    flights: int
    rows: int
    second_was_noop: bool
    files_skipped: int
    check_ok: bool
    files_hashed: int
    first_peak_bytes: int
    first_peak_total: int


def ingest_once(campaign: Path, scratch: Path) -> IngestRun:
    """First ingest, second ingest, check and parquet export of ``campaign`` into a new warehouse under ``scratch``."""
    warehouse = str(scratch / "warehouse")
    reset_peak_rss()
    base = rss_bytes()
    started = time.perf_counter()
    summary = ingest([campaign], warehouse)
    first_s = time.perf_counter() - started
    first_peak_total = peak_rss_bytes()
    first_peak = first_peak_total - base
    started = time.perf_counter()
    again = ingest([campaign], warehouse)
    second_s = time.perf_counter() - started
    started = time.perf_counter()
    checked = check(warehouse)
    check_s = time.perf_counter() - started
    started = time.perf_counter()
    export(warehouse, scratch / "export")
    export_s = time.perf_counter() - started
    return IngestRun(
        first_s,
        second_s,
        check_s,
        export_s,
        len(summary.flights_ingested),
        sum(summary.rows.values()),
        not again.flights_ingested,
        again.files_skipped,
        checked.ok,
        checked.files,
        first_peak,
        first_peak_total,
    )


def _child_ingest(campaign: Path, warehouse: Path, code: Path | None) -> dict[str, Any]:
    return run_child(_CHILD, [str(campaign), str(warehouse)], code)


def _linked_copy(source: Path, target: Path) -> None:
    shutil.copytree(source, target, copy_function=os.link)


def incremental_campaigns(campaign: Path, scratch: Path, quick: bool) -> tuple[Path, Path]:
    """``campaign`` plus one new flight (from a seed-2 simulation), and a campaign holding only that flight."""
    windscope = Path(sys.executable).parent / "windscope"
    other = scratch / "seed2"
    quick_flag = ["--quick"] if quick else []
    subprocess.run([windscope, "simulate", other, "--seed", "2", *quick_flag], check=True, capture_output=True)
    document = tomllib.loads((campaign / MANIFEST_NAME).read_text(encoding="utf-8"))
    extra = dict(tomllib.loads((other / MANIFEST_NAME).read_text(encoding="utf-8"))["flights"][0])
    extra.pop("clock_overrides", None)
    extra["id"] = NEW_FLIGHT_ID
    files = {}
    plus, solo = scratch / "plus", scratch / "solo"
    _linked_copy(campaign, plus)
    for device, relative in extra["files"].items():
        target = f"raw/{NEW_FLIGHT_ID}/{Path(relative).name}"
        for folder in (plus, solo):
            (folder / target).parent.mkdir(parents=True, exist_ok=True)
            os.link(other / relative, folder / target)
        files[device] = target
    extra["files"] = files
    with_extra = document | {"flights": [*document["flights"], extra]}
    (plus / MANIFEST_NAME).unlink()
    (plus / MANIFEST_NAME).write_text(dumps_toml(with_extra), encoding="utf-8")
    alone = document | {"flights": [extra]}
    alone["campaign"] = {k: v for k, v in document["campaign"].items() if k != "test_flights"}
    (solo / MANIFEST_NAME).write_text(dumps_toml(alone), encoding="utf-8")
    return plus, solo


@dataclass(frozen=True)
class Incremental:
    """Medians of one code's runs: the new flight into the full warehouse, and into an empty one."""

    into_full_s: float
    into_empty_s: float
    into_full_cpu_s: float
    into_empty_cpu_s: float
    alone_into_full_cpu_s: float
    into_full_mb: float
    into_empty_mb: float
    committed: int
    rewritten: int
    runs: int

    @property
    def time_ratio(self) -> float:
        return self.into_full_s / self.into_empty_s

    @property
    def cpu_ratio(self) -> float:
        return self.into_full_cpu_s / self.into_empty_cpu_s

    @property
    def memory_ratio(self) -> float:
        return self.into_full_mb / self.into_empty_mb


def incremental(campaign: Path, plus: Path, solo: Path, scratch: Path, code: Path | None, repeats: int) -> Incremental:
    """Build the full warehouse with ``code`` (not timed), then time the new flight into it and into an empty one."""
    full = scratch / "full"
    built = _child_ingest(campaign, full, code)
    into_full, into_empty, alone_into_full = [], [], []
    for repeat in range(repeats):
        copy = scratch / f"full-{repeat}"
        shutil.copytree(full, copy)
        into_full.append(_child_ingest(plus, copy, code))
        into_empty.append(_child_ingest(solo, scratch / f"empty-{repeat}", code))
        shutil.rmtree(copy)
        shutil.copytree(full, copy)
        alone_into_full.append(_child_ingest(solo, copy, code))
        shutil.rmtree(copy)
        print(
            f"  run {repeat + 1}: into the full warehouse {into_full[-1]['s']:.2f} s ({into_full[-1]['cpu']:.2f} s "
            f"CPU), into an empty one {into_empty[-1]['s']:.2f} s ({into_empty[-1]['cpu']:.2f} s CPU)"
        )
    every = into_full + into_empty + alone_into_full
    assert all([f.split("/")[1] for f in r["ingested"]] == [NEW_FLIGHT_ID] for r in every), every
    return Incremental(
        into_full_s=statistics.median(r["s"] for r in into_full),
        into_empty_s=statistics.median(r["s"] for r in into_empty),
        into_full_cpu_s=statistics.median(r["cpu"] for r in into_full),
        into_empty_cpu_s=statistics.median(r["cpu"] for r in into_empty),
        alone_into_full_cpu_s=statistics.median(r["cpu"] for r in alone_into_full),
        into_full_mb=statistics.median(r["growth"] for r in into_full) / 1e6,
        into_empty_mb=statistics.median(r["growth"] for r in into_empty) / 1e6,
        committed=len(built["ingested"]),
        rewritten=max(r["rewritten"] for r in into_full),
        runs=repeats,
    )


def incremental_figures(label: str, result: Incremental, quick: bool) -> list[Figure]:
    """The figures of one code's incremental runs (the ratios judged against the 1.5x target)."""
    target = INCREMENTAL_TARGET_RATIO
    return [
        judged(f"{label}: one new flight into the {result.committed}-flight warehouse", result.into_full_s, "s"),
        judged(f"{label}: the same flight into an empty warehouse", result.into_empty_s, "s"),
        judged(f"{label}: wall time, full / empty", result.time_ratio, "x", op="<=", target=target, quick=quick),
        judged(f"{label}: process CPU into the full warehouse", result.into_full_cpu_s, "s"),
        judged(f"{label}: process CPU into an empty warehouse", result.into_empty_cpu_s, "s"),
        judged(f"{label}: process CPU, full / empty", result.cpu_ratio, "x", op="<=", target=target, quick=quick),
        judged(
            f"{label}: process CPU, full / empty, the new flight's manifest alone",
            result.alone_into_full_cpu_s / result.into_empty_cpu_s,
            "x",
        ),
        judged(f"{label}: peak RSS growth into the full warehouse", result.into_full_mb, "MB"),
        judged(f"{label}: peak RSS growth into an empty warehouse", result.into_empty_mb, "MB"),
        judged(
            f"{label}: peak RSS growth, full / empty", result.memory_ratio, "x", op="<=", target=target, quick=quick
        ),
    ]


def _full_section(args: argparse.Namespace, campaign: Path, scratch: Path) -> tuple[list[Figure], list[str]]:
    raw = [p for p in (campaign / "raw").rglob("*") if p.is_file()]
    raw_mb = sum(p.stat().st_size for p in raw) / 1e6
    runs = []
    for repeat in range(args.repeats):
        run_dir = scratch / f"run-{repeat}"
        run_dir.mkdir()
        runs.append(ingest_once(campaign, run_dir))
        print(f"run {repeat + 1}: first ingest {runs[-1].first_s:.2f} s")
    first, second, checked, exported = (
        Timing(tuple(getattr(r, step) for r in runs)) for step in ("first_s", "second_s", "check_s", "export_s")
    )
    last = runs[-1]
    name = "quick campaign" if args.quick else "default campaign"
    if args.campaign is not None:
        name = f"campaign {args.campaign}"
    quick = args.quick
    figures = [
        judged(f"ingest + sync of the {name}, first ingest", first.median, "s", op="<", target=TARGET_S, quick=quick),
        judged(f"ingest of the {name}, second ingest (no-op)", second.median, "s"),
        judged(f"check of the {name} warehouse", checked.median, "s"),
        judged(f"parquet export of the {name} warehouse", exported.median, "s"),
        judged(f"ingest + sync of the {name}: peak RSS growth", max(r.first_peak_bytes for r in runs) / 1e6, "MB"),
        judged(
            f"ingest + sync of the {name}: peak RSS of the process", max(r.first_peak_total for r in runs) / 1e6, "MB"
        ),
    ]
    details = [
        f"- Input: {last.flights} flights, {len(raw)} raw files, {raw_mb:.1f} MB, {last.rows:,} rows.",
        f"- First ingest (sync, Delta tables, MCAP archives, catalog): {first.spread()}.",
        f"- Second ingest: {second.spread()}; {'no-op' if last.second_was_noop else 'NOT a no-op'}, "
        f"{last.files_skipped} files skipped.",
        f"- Check: {checked.spread()}; ok={last.check_ok}, {last.files_hashed} files hashed.",
        f"- Export (parquet): {exported.spread()}.",
        "- Peak RSS growth: VmHWM during the first ingest minus VmRSS before it (VmHWM reset through "
        "/proc/self/clear_refs), the largest of the runs; the process's peak RSS (imports included) beside it. "
        "The campaign is simulated in another process, so its heap is not counted (nor left resident here).",
    ]
    if quick:
        details.append("- --quick: the 30 s target is for the default campaign and is not judged on this input.")
    return figures, details


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--campaign", type=Path, help="an existing campaign folder (default: simulate one)")
    parser.add_argument("--incremental-only", action="store_true", help="only the incremental-ingest figures")
    parser.add_argument("--before", type=Path, help="also measure incremental ingest with the code in this folder")
    args = parse_arguments(parser, repeats=3, quick_repeats=1)
    figures: list[Figure] = []
    details: list[str] = []
    with tempfile.TemporaryDirectory() as scratch:
        campaign = args.campaign
        if campaign is None:
            campaign = Path(scratch) / "campaign"
            print(f"simulating the {'quick' if args.quick else 'default'} campaign (seed 1)...")
            # In another process: the simulation's freed heap would otherwise stay resident here and hide the
            # ingest's own peak memory.
            windscope = Path(sys.executable).parent / "windscope"
            quick_flag = ["--quick"] if args.quick else []
            subprocess.run(
                [windscope, "simulate", campaign, "--seed", "1", *quick_flag], check=True, capture_output=True
            )
        load_at_start = load_average()
        if not args.incremental_only:
            figures, details = _full_section(args, campaign, Path(scratch))
        plus, solo = incremental_campaigns(campaign, Path(scratch), args.quick)
        codes = [("after (this tree)", REPOSITORY)]
        if args.before is not None:
            codes.insert(0, (f"before ({args.before})", args.before.resolve()))
        measured = []
        for label, code in codes:
            print(f"incremental ingest, {label}...")
            work = Path(scratch) / f"incremental-{len(measured)}"
            work.mkdir()
            measured.append((label, incremental(campaign, plus, solo, work, code, args.repeats)))
            figures += incremental_figures(f"incremental ingest, {label}", measured[-1][1], args.quick)
    details += [
        f"- Incremental ingest: the first flight of the seed-2 simulation added as `{NEW_FLIGHT_ID}`; medians of "
        f"{args.repeats} runs, each in a child process (wall time and process CPU time of the ingest call; peak RSS "
        "growth = VmHWM minus VmRSS after imports; on a loaded machine the CPU time is the steadier figure). "
        "Into the full warehouse: through the campaign's manifest with the new flight added "
        "(the 18 committed flights' raw files are hashed and skipped); into an empty one: a manifest with only it. "
        "The last ratio ingests that manifest with only the new flight into the full warehouse: what the committed "
        "flights cost beyond hashing their files.",
        *(
            f"- {label}: {m.committed} flights committed first; {m.rewritten} committed flights rewritten by the "
            f"new flight's pooling; wall-time ratio {m.time_ratio:.2f}x, CPU ratio {m.cpu_ratio:.2f}x, memory ratio "
            f"{m.memory_ratio:.2f}x."
            for label, m in measured
        ),
        f"- Command: `.venv/bin/python benchmarks/bench_ingest.py{' --quick' if args.quick else ''}"
        f"{' --incremental-only' if args.incremental_only else ''}"
        f"{f' --before {args.before}' if args.before else ''}`.",
    ]
    publish(args, "Warehouse ingest", figures, "\n".join(details), load_at_start)


if __name__ == "__main__":
    main()
