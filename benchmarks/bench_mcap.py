"""MCAP archive writing: windscope's columnar protobuf encoding against protobuf objects, and whole archives.

Measures, on the IMU rows of the quick simulated campaign repeated to ``--rows`` rows: messages/s of
:func:`windscope.schemas.mcap.encode_rows` and of building and serialising one protobuf object per row (the same
bytes, checked), then the MB/s and messages/s of writing every flight's archive of that campaign.

Usage: ``.venv/bin/python benchmarks/bench_mcap.py [--rows N]``. Appends a dated section to
``benchmarks/RESULTS.md``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import tempfile
import time
from pathlib import Path

import pyarrow as pa
from mcap.reader import make_reader

from windscope.schemas.mcap import MESSAGES, encode_rows, message_class
from windscope.sim.campaign import simulate_campaign
from windscope.sim.config import quick_config
from windscope.store.ingest import ingest
from windscope.store.layout import Warehouse
from windscope.store.tables import read_table

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rows", type=int, default=200_000)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        campaign = Path(scratch) / "campaign"
        simulate_campaign(campaign, quick_config(seed=1))
        warehouse = Path(scratch) / "warehouse"
        started = time.perf_counter()
        ingest([campaign], str(warehouse))
        ingest_s = time.perf_counter() - started
        imu = read_table(Warehouse.at(warehouse), "imu")
        imu = pa.concat_tables([imu] * (args.rows // imu.num_rows + 1)).slice(0, args.rows)
        started = time.perf_counter()
        encoded, _ = encode_rows("Imu", imu)
        columnar_s = time.perf_counter() - started
        cls = message_class("Imu")
        names = [name for name, _ in MESSAGES["Imu"]]
        columns = {name: imu[name].to_pylist() for name in names}
        started = time.perf_counter()
        objects = [
            cls(
                **{name: columns[name][i] if columns[name][i] is not None else float("nan") for name in names}
            ).SerializeToString(deterministic=True)
            for i in range(imu.num_rows)
        ]
        objects_s = time.perf_counter() - started
        same = all(
            cls.FromString(encoded[i].tobytes()) == cls.FromString(objects[i]) for i in range(0, len(objects), 997)
        )
        archives = sorted((warehouse / "archive").rglob("*.mcap"))
        archive_mb = sum(p.stat().st_size for p in archives) / 1e6
        messages = 0
        for path in archives:
            with open(path, "rb") as handle:
                summary = make_reader(handle).get_summary()
                messages += summary.statistics.message_count if summary and summary.statistics else 0
    stamp = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    section = [
        "",
        "## MCAP archive encoding",
        "",
        f"{stamp}. Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}.",
        "",
        "| what | rows | msg/s |",
        "|---|---|---|",
        f"| windscope.Imu, columnar numpy encoding | {args.rows:,} | {args.rows / columnar_s:,.0f} |",
        f"| windscope.Imu, one protobuf object per row | {args.rows:,} | {args.rows / objects_s:,.0f} |",
        "",
        f"- Decoded values equal on every 997th row: {same}.",
        f"- Quick campaign: ingest (3 flights, archives included) {ingest_s:.1f} s; {len(archives)} archives, "
        f"{archive_mb:.1f} MB, {messages:,} messages (zstd chunks, raw files attached).",
        "- Command: `.venv/bin/python benchmarks/bench_mcap.py`.",
    ]
    with RESULTS.open("a", encoding="utf-8") as handle:
        handle.write("\n".join(section) + "\n")
    print("\n".join(section))


if __name__ == "__main__":
    main()
