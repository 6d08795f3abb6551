"""Warehouse ingest of the default simulated campaign: first ingest (with sync), re-ingest, check, export.

Target (issue 4): the first ingest, clock alignment included, under 30 s on 2 cores; the second ingest a no-op.

Usage: ``.venv/bin/python benchmarks/bench_ingest.py [--campaign DIR]`` (default: simulate the default campaign,
seed 1, into a temporary folder first; the simulation is not timed). Appends a dated section to
``benchmarks/RESULTS.md``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import resource
import tempfile
import time
from pathlib import Path

from windscope.sim.campaign import simulate_campaign
from windscope.sim.config import load_config
from windscope.store.check import check
from windscope.store.export import export
from windscope.store.ingest import ingest

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"
TARGET_S = 30.0


def _since(started: float, label: str) -> float:
    elapsed = time.perf_counter() - started
    print(f"{label}: {elapsed:.2f} s")
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--campaign", type=Path, help="an existing campaign folder (default: simulate one)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        campaign = args.campaign
        if campaign is None:
            campaign = Path(scratch) / "campaign"
            print("simulating the default campaign (seed 1)...")
            simulate_campaign(campaign, load_config(None, quick=False, seed=1))
        raw = [p for p in (campaign / "raw").rglob("*") if p.is_file()]
        raw_mb = sum(p.stat().st_size for p in raw) / 1e6
        warehouse = str(Path(scratch) / "warehouse")
        started = time.perf_counter()
        summary = ingest([campaign], warehouse)
        first_s = _since(started, "first ingest")
        started = time.perf_counter()
        again = ingest([campaign], warehouse)
        second_s = _since(started, "second ingest")
        started = time.perf_counter()
        checked = check(warehouse)
        check_s = _since(started, "check")
        started = time.perf_counter()
        export(warehouse, Path(scratch) / "export")
        export_s = _since(started, "export parquet")
        rows = sum(summary.rows.values())
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    verdict = "met" if first_s < TARGET_S else "NOT met"
    noop = "no-op" if not again.flights_ingested else "NOT a no-op"
    stamp = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    section = [
        "",
        "## Warehouse ingest (default simulated campaign)",
        "",
        f"{stamp}. Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}.",
        "",
        "| step | seconds | notes |",
        "|---|---|---|",
        f"| first ingest with sync (target < {TARGET_S:.0f} s) | {first_s:.1f} {verdict} | "
        f"{len(summary.flights_ingested)} flights, {len(raw)} raw files, {raw_mb:.1f} MB, {rows:,} rows |",
        f"| second ingest | {second_s:.2f} | {noop}, {again.files_skipped} files skipped |",
        f"| check | {check_s:.2f} | ok={checked.ok}, {checked.files} files hashed |",
        f"| export (parquet) | {export_s:.2f} | |",
        "",
        f"- Peak RSS of the whole run: {peak_mb:.0f} MB. Command: `.venv/bin/python benchmarks/bench_ingest.py`.",
    ]
    with RESULTS.open("a", encoding="utf-8") as handle:
        handle.write("\n".join(section) + "\n")
    print("\n".join(section))


if __name__ == "__main__":
    main()
