"""Warehouse ingest of the default simulated campaign: first ingest (with sync), re-ingest, check, export.

Target (issue 4): the first ingest, clock alignment included, under 30 s on 2 cores; the second ingest a no-op.

Usage: ``.venv/bin/python benchmarks/bench_ingest.py [--campaign DIR] [--quick] [--repeats N]`` (default: simulate
the default campaign, seed 1, or with ``--quick`` the quick one, into a temporary folder first; the simulation is
not timed). Each repeat ingests into a fresh warehouse. Appends a dated section to ``benchmarks/RESULTS.md``
(``--json FILE``: hands it to ``run.py`` instead).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from common import Timing, judged, load_average, parse_arguments, peak_rss_bytes, publish, reset_peak_rss, rss_bytes

from windscope.store.check import check
from windscope.store.export import export
from windscope.store.ingest import ingest

TARGET_S = 30.0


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--campaign", type=Path, help="an existing campaign folder (default: simulate one)")
    args = parse_arguments(parser, repeats=3, quick_repeats=1)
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
        raw = [p for p in (campaign / "raw").rglob("*") if p.is_file()]
        raw_mb = sum(p.stat().st_size for p in raw) / 1e6
        load_at_start = load_average()
        runs = []
        for repeat in range(args.repeats):
            run_dir = Path(scratch) / f"run-{repeat}"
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
    details = "\n".join(
        [
            f"- Input: {last.flights} flights, {len(raw)} raw files, {raw_mb:.1f} MB, {last.rows:,} rows.",
            f"- First ingest (sync, Delta tables, MCAP archives, catalog): {first.spread()}.",
            f"- Second ingest: {second.spread()}; {'no-op' if last.second_was_noop else 'NOT a no-op'}, "
            f"{last.files_skipped} files skipped.",
            f"- Check: {checked.spread()}; ok={last.check_ok}, {last.files_hashed} files hashed.",
            f"- Export (parquet): {exported.spread()}.",
            "- Peak RSS growth: VmHWM during the first ingest minus VmRSS before it (VmHWM reset through "
            "/proc/self/clear_refs), the largest of the runs; the process's peak RSS (imports included) beside it. "
            "The campaign is simulated in another process, so its heap is not counted (nor left resident here).",
            f"- Command: `.venv/bin/python benchmarks/bench_ingest.py{' --quick' if args.quick else ''}`.",
        ]
    )
    if quick:
        details += "\n- --quick: the 30 s target is for the default campaign and is not judged on this input."
    publish(args, "Warehouse ingest", figures, details, load_at_start)


if __name__ == "__main__":
    main()
