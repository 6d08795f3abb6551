"""Feature views of the default simulated campaign at 1x and replicated 10x: time, peak memory, drag vs truth.

Targets (issue 5): the views of the default campaign under 10 s on 2 cores; a 10x campaign (the default warehouse's
flights replicated 10 times under new flight ids) at most 12x as long, with bounded memory.

Usage: ``.venv/bin/python benchmarks/bench_views.py [--campaign DIR [--warehouse WH]] [--quick] [--repeats N]``
(default: simulate the default campaign, seed 1, or with ``--quick`` the quick one, and ingest it into a temporary
warehouse first; neither is timed. ``--warehouse`` is copied, never changed). Each timed run rewrites the views of
the same warehouse. Appends a dated section to ``benchmarks/RESULTS.md`` (``--json FILE``: hands it to ``run.py``).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
from common import Timing, judged, load_average, parse_arguments, peak_rss_bytes, publish, reset_peak_rss, rss_bytes
from deltalake import DeltaTable, write_deltalake

import windscope
from windscope.sim.campaign import simulate_campaign
from windscope.sim.config import load_config
from windscope.store.catalog import campaigns_facts
from windscope.store.ingest import ingest
from windscope.store.layout import PARTITION_COLUMNS
from windscope.views import ViewsSummary, load_windows, materialise_views

TARGET_S = 10.0
TARGET_RATIO = 12.0
COPIES = 10


def replicate(source: Path, target: Path, copies: int) -> int:
    """A warehouse whose catalog and stream tables hold every flight of ``source`` ``copies`` times.

    Copy ``i`` of flight ``F`` is flight ``F_x{i}``; the campaign facts are shared. Returns the flights written.
    """
    shutil.copytree(source / "campaigns", target / "campaigns")
    tables = [source / "catalog", *(p for p in sorted((source / "tables").iterdir()) if p.is_dir())]
    flights = 0
    for folder in tables:
        uri = str(target / folder.relative_to(source))
        original = DeltaTable(str(folder)).to_pyarrow_dataset().to_table()
        for copy in range(copies):
            renamed = pc.binary_join_element_wise(original["flight"], pa.scalar(f"x{copy}"), "_")
            table = original.set_column(original.schema.get_field_index("flight"), "flight", renamed)
            write_deltalake(uri, table, partition_by=PARTITION_COLUMNS, mode="append")
        if folder.name == "catalog":
            flights = len(set(original["flight"].to_pylist())) * copies
    return flights


def views_run(warehouse: Path, **options: object) -> tuple[float, int, ViewsSummary]:
    """One materialisation: wall seconds (the summary's own total), peak RSS growth, and the summary."""
    before = rss_bytes()
    reset_peak_rss()
    summary = materialise_views(str(warehouse), **options)  # type: ignore[arg-type]
    return summary.seconds["total"], peak_rss_bytes() - before, summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--campaign", type=Path, help="an existing simulated campaign folder (default: simulate one)")
    parser.add_argument("--warehouse", type=Path, help="a warehouse already ingested from --campaign (copied)")
    args = parse_arguments(parser, repeats=3, quick_repeats=1)
    print(f"windscope from {Path(windscope.__file__).parent}")  # a tree on PYTHONPATH can stand in for this one
    if args.warehouse is not None and args.campaign is None:
        parser.error("--warehouse needs the --campaign it was ingested from (for the truth)")
    with tempfile.TemporaryDirectory() as scratch_name:
        scratch = Path(scratch_name)
        campaign = args.campaign
        if campaign is None:
            campaign = scratch / "campaign"
            print(f"simulating the {'quick' if args.quick else 'default'} campaign (seed 1)...")
            simulate_campaign(campaign, load_config(None, quick=args.quick, seed=1))
        one = scratch / "wh1"
        if args.warehouse is not None:
            shutil.copytree(args.warehouse, one)
        else:
            print("ingesting...")
            ingest([campaign], str(one))
        print(f"replicating {COPIES}x...")
        ten = scratch / "wh10"
        flights_10 = replicate(one, ten, COPIES)
        load_at_start = load_average()
        ones, tens = [], []
        for repeat in range(args.repeats):
            ones.append(views_run(one))
            print(f"run {repeat + 1}: 1x {ones[-1][0]:.2f} s")
        for repeat in range(args.repeats):
            tens.append(views_run(ten))
            print(f"run {repeat + 1}: 10x {tens[-1][0]:.2f} s")
        name = "quick campaign" if args.quick else "default campaign"
        _, truth_peak, truth = views_run(one, truth_dirs={truth_name(one): campaign}, histogram_dir=scratch / "hist")
        windows, examples = load_windows(str(one), WINDOW_COLUMNS, split="train")
        compact_bytes = examples.estimated_size() / max(examples.height, 1)
        window_bytes = windows.nbytes / max(windows.shape[0], 1)
    one_t, ten_t = Timing(tuple(r[0] for r in ones)), Timing(tuple(r[0] for r in tens))
    ratio = ten_t.median / one_t.median
    summary = ones[-1][2]
    quick = args.quick
    rmse = truth.drag_rmse
    figures = [
        judged(f"views of the {name} (1x)", one_t.median, "s", op="<", target=TARGET_S, quick=quick),
        judged(
            f"views of a {COPIES}x {name}, time over the 1x time", ratio, "x", op="<=", target=TARGET_RATIO, quick=quick
        ),
        judged(f"views of a {COPIES}x {name}", ten_t.median, "s"),
        judged(f"views of the {name}: peak RSS growth", max(r[1] for r in ones) / 1e6, "MB"),
        judged(f"views of a {COPIES}x {name}: peak RSS growth", max(r[1] for r in tens) / 1e6, "MB"),
        judged("rotor-speed drag vs true aerodynamic force, RMSE east", rmse["drag"]["e"], "N"),
        judged("rotor-speed drag vs true aerodynamic force, RMSE north", rmse["drag"]["n"], "N"),
        judged("rotor-speed drag vs true aerodynamic force, RMSE up", rmse["drag"]["u"], "N"),
    ]
    stages = ", ".join(f"{k} {v:.2f} s" for k, v in summary.seconds.items())
    details = "\n".join(
        [
            f"- Input: {len(summary.flights)} flights -> {summary.rows['state']:,} state rows, "
            f"{summary.rows['examples']:,} examples ({summary.splits}); 10x: {flights_10} flights, "
            f"{tens[-1][2].rows['state']:,} state rows, {tens[-1][2].rows['examples']:,} examples.",
            f"- 1x: {one_t.spread()}; stages of the last run: {stages}.",
            f"- 10x: {ten_t.spread()}.",
            "- Peak RSS growth: VmHWM during materialise_views minus VmRSS before it (VmHWM reset through "
            "/proc/self/clear_refs), the largest of the runs. Flights are processed and streamed to Delta one at a "
            "time; only the per-window reduction inputs (a few floats per window) are held for the whole warehouse.",
            f"- With truth and histograms (1x, one run, peak RSS growth {truth_peak / 1e6:.0f} MB): drag RMSE over "
            f"airborne rows {rmse}.",
            f"- Examples stored compactly: {compact_bytes:.0f} B per example in memory (polars estimate) against "
            f"{window_bytes:.0f} B for its window of {len(WINDOW_COLUMNS)} columns x {windows.shape[1]} rows as "
            "float64 (what list columns would hold, before compression).",
            "- Body-drag histograms: `materialise_views(..., histogram_dir=DIR)` writes drag_body_histogram.png "
            "and .parquet (before: every rotated pool example; after: the training set).",
            f"- Command: `.venv/bin/python benchmarks/bench_views.py{' --quick' if quick else ''}`.",
        ]
    )
    if quick:
        details += "\n- --quick: the targets are for the default campaign and are not judged on this input."
    publish(args, "Feature views", figures, details, load_at_start)


WINDOW_COLUMNS = [
    "vel_e", "vel_n", "vel_u", "acc_e", "acc_n", "acc_u", "roll", "pitch", "yaw",
    "rpm_1", "rpm_2", "rpm_3", "rpm_4", "drag_e", "drag_n", "drag_u", "drag_qs_e", "drag_qs_n", "drag_qs_u",
]  # fmt: skip


def truth_name(warehouse: Path) -> str:
    """The single campaign of a benchmark warehouse."""
    names = list(campaigns_facts(str(warehouse)))
    if len(names) != 1:
        raise SystemExit(f"{warehouse}: expected one campaign, found {names}")
    return names[0]


if __name__ == "__main__":
    main()
