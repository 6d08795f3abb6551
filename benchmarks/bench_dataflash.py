"""DataFlash decode: windscope's columnar decoder against pymavlink on the same file, in one run.

Targets (issue text): at least 50x pymavlink's messages per second on the real Copter log and on a simulated
log of at least 100 MB; peak memory of the decode at most 3x the file size; MB/s shown next to the plain
read speed of the same file.

Usage: ``.venv/bin/python benchmarks/bench_dataflash.py [--quick] [--repeats N]`` (``--quick``: the real Copter log
only). Appends a dated section to ``benchmarks/RESULTS.md`` (``--json FILE``: hands it to ``run.py`` instead).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from common import Figure, judged, load_average, parse_arguments, publish, timed
from pymavlink import mavutil

from windscope.ingest.dataflash import read_messages_with_report
from windscope.sim.dataflash_writer import DataFlashWriter

REAL_COPTER_LOG = Path(__file__).resolve().parents[1] / "tests" / "data" / "real" / "arducopter-3.3-log171.bin"
SPEEDUP_TARGET = 50.0
MEMORY_TARGET = 3.0
BIG_LOG_MB = 110
PYMAVLINK_PREFIX = 300_000

_MEMORY_PROBE = """
import sys, tempfile
from pathlib import Path
import numpy as np
from windscope.ingest.dataflash import read_messages_with_report
from windscope.sim.dataflash_writer import DataFlashWriter
# Warm up on a one-record log: pyarrow initialises its kernels and memory pool once per process (~55 MB).
with tempfile.TemporaryDirectory() as tmp:
    with DataFlashWriter(Path(tmp) / "warm.bin") as log:
        log.add_messages("MSG", {"TimeUS": np.array([1]), "Message": ["warm-up"]})
    read_messages_with_report(Path(tmp) / "warm.bin")
def status_kb(key):
    return int(next(l for l in open("/proc/self/status") if l.startswith(key)).split()[1])
# VmHWM, not ru_maxrss: a child's ru_maxrss starts at its parent's peak (this benchmark holds a 110 MB log),
# and the current RSS as the base, since the imports' transient peak would hide a small file's decode.
before = status_kb("VmRSS")
tables, report = read_messages_with_report(sys.argv[1])
print((status_kb("VmHWM") - before) * 1024)
"""


@dataclass(frozen=True)
class Figures:
    """What one file measured: sizes, rates and the decode's peak memory."""

    name: str
    size_bytes: int
    messages: int
    windscope_s: float
    pymavlink_messages: int
    pymavlink_s: float
    plain_read_s: float
    peak_bytes: int

    @property
    def windscope_rate(self) -> float:
        return self.messages / self.windscope_s

    @property
    def pymavlink_rate(self) -> float:
        return self.pymavlink_messages / self.pymavlink_s

    @property
    def speedup(self) -> float:
        return self.windscope_rate / self.pymavlink_rate

    @property
    def memory_ratio(self) -> float:
        return self.peak_bytes / self.size_bytes


def build_big_log(path: Path, target_mb: float = BIG_LOG_MB, seed: int = 7) -> Path:
    """A realistic simulated Copter log of at least ``target_mb`` MB: 3 IMUs at 400 Hz, ATT/RCOU/BARO, GPS 5 Hz."""
    rng = np.random.default_rng(seed)
    bytes_per_second = 3 * 400 * 54 + 100 * 28 + 50 * 34 + 50 * 42 + 5 * 59 + 5 * 36
    seconds = int(np.ceil(target_mb * 1e6 / bytes_per_second))
    start_us = 3_000_000
    with DataFlashWriter(path) as log:
        log.add_messages(
            "PARM",
            {
                "TimeUS": np.full(3, start_us),
                "Name": ["ATC_RAT_RLL_P", "INS_GYRO_FILTER", "MOT_SPIN_MIN"],
                "Value": np.array([0.135, 20.0, 0.15]),
            },
        )
        log.add_messages("MSG", {"TimeUS": np.array([start_us]), "Message": ["ArduCopter V4.3.7 (windscope-sim)"]})
        log.add_messages(
            "MODE",
            {"TimeUS": np.array([start_us]), "Mode": np.array([5]), "ModeNum": np.array([5]), "Rsn": np.array([1])},
        )
        for chunk_start in range(0, seconds, 60):
            span = min(60, seconds - chunk_start)
            t0 = start_us + chunk_start * 1_000_000

            def stamps(rate: int, phase: int, t0: int = t0, span: int = span) -> np.ndarray:
                return (t0 + phase + np.arange(span * rate) * (1_000_000 // rate)).astype(np.uint64)

            for instance in range(3):
                t = stamps(400, 37 * instance)
                n = len(t)
                log.add_messages(
                    "IMU",
                    {
                        "TimeUS": t,
                        "I": np.full(n, instance),
                        "GyrX": rng.normal(0, 0.2, n),
                        "GyrY": rng.normal(0, 0.2, n),
                        "GyrZ": rng.normal(0, 0.1, n),
                        "AccX": rng.normal(0, 0.5, n),
                        "AccY": rng.normal(0, 0.5, n),
                        "AccZ": rng.normal(-9.81, 0.8, n),
                        "T": np.full(n, 45.0 + instance),
                        "GH": np.ones(n),
                        "AH": np.ones(n),
                        "GHz": np.full(n, 400),
                        "AHz": np.full(n, 400),
                    },
                )
            t = stamps(100, 500)
            n = len(t)
            log.add_messages(
                "ATT",
                {
                    "TimeUS": t,
                    "Roll": rng.normal(0, 4, n),
                    "Pitch": rng.normal(0, 4, n),
                    "Yaw": rng.uniform(0, 359.99, n),
                    "DesYaw": np.full(n, 90.0),
                },
            )
            t = stamps(50, 900)
            n = len(t)
            log.add_messages("RCOU", {"TimeUS": t, **{f"C{i}": rng.integers(1100, 1900, n) for i in range(1, 5)}})
            log.add_messages(
                "BARO",
                {
                    "TimeUS": t + 100,
                    "Alt": rng.normal(30, 0.2, n),
                    "Press": rng.normal(95000, 20, n),
                    "Temp": np.full(n, 21.5),
                },
            )
            t = stamps(5, 1300)
            n = len(t)
            log.add_messages(
                "GPS",
                {
                    "TimeUS": t,
                    "Status": np.full(n, 3),
                    "GWk": np.full(n, 2300),
                    "GMS": 345_600_000 + (t.astype(np.int64) - 1300) // 1000,
                    "NSats": np.full(n, 15),
                    "HDop": np.full(n, 0.7),
                    "Lat": 47.39 + rng.normal(0, 1e-4, n),
                    "Lng": 8.54 + rng.normal(0, 1e-4, n),
                    "Alt": rng.normal(520, 1, n),
                    "Spd": np.abs(rng.normal(3, 1, n)),
                    "GCrs": rng.uniform(0, 359, n),
                },
            )
            log.add_messages(
                "GPA", {"TimeUS": t, "HAcc": np.full(n, 0.8), "VAcc": np.full(n, 1.3), "SAcc": np.full(n, 0.3)}
            )
    return path


def _pymavlink_pass(path: Path, limit: int | None) -> tuple[int, float]:
    start = time.perf_counter()
    log = mavutil.mavlink_connection(str(path))
    count = 0
    while (message := log.recv_match()) is not None:
        message.to_dict()
        count += 1
        if limit is not None and count >= limit:
            break
    return count, time.perf_counter() - start


def peak_memory(path: Path) -> int:
    """Peak RSS of decoding ``path`` in a fresh interpreter minus its RSS after the imports (bytes)."""
    out = subprocess.run(
        [sys.executable, "-c", _MEMORY_PROBE, str(path)], check=True, capture_output=True, text=True
    ).stdout
    return int(out.strip().splitlines()[-1])


def compare(path: Path, *, repeats: int = 5, pymavlink_limit: int | None = None, name: str = "") -> Figures:
    """Measure one file: windscope decode (median of ``repeats``), one pymavlink pass, plain read, peak memory."""
    size = path.stat().st_size
    _, report = read_messages_with_report(path)
    messages = sum(report.records.values())
    windscope_s = timed(lambda: read_messages_with_report(path), repeats).median
    pymavlink_messages, pymavlink_s = _pymavlink_pass(path, pymavlink_limit)
    plain_read_s = timed(path.read_bytes, repeats).median
    return Figures(
        name or path.name, size, messages, windscope_s, pymavlink_messages, pymavlink_s, plain_read_s, peak_memory(path)
    )


def render(figures: list[Figures], notes: list[str]) -> str:
    """The detail table and notes under the figures."""
    lines = [
        "| file | MB | messages | windscope msg/s | pymavlink msg/s | speedup (target >= 50x) | windscope MB/s | "
        "plain read MB/s | peak / file (target <= 3x) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for f in figures:
        mb = f.size_bytes / 1e6
        lines.append(
            f"| {f.name} | {mb:.1f} | {f.messages:,} | {f.windscope_rate:,.0f} | {f.pymavlink_rate:,.0f} | "
            f"{f.speedup:.0f}x | {mb / f.windscope_s:.0f} | {mb / f.plain_read_s:.0f} | {f.memory_ratio:.2f}x |"
        )
    return "\n".join([*lines, "", *(f"- {n}" for n in notes)])


def judge(f: Figures) -> list[Figure]:
    """The figures of one file with their verdicts; both files are full-size inputs, so both are judged."""
    mb = f.size_bytes / 1e6
    name = f"DataFlash decode, {f.name}"
    return [
        judged(f"{name}: speedup vs pymavlink", f.speedup, "x", op=">=", target=SPEEDUP_TARGET),
        judged(f"{name}: peak memory / file size", f.memory_ratio, "x", op="<=", target=MEMORY_TARGET),
        judged(f"{name}: windscope", f.windscope_rate, "msg/s"),
        judged(f"{name}: pymavlink", f.pymavlink_rate, "msg/s"),
        judged(f"{name}: windscope", mb / f.windscope_s, "MB/s"),
        judged(f"{name}: plain read_bytes() (the I/O limit)", mb / f.plain_read_s, "MB/s"),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    args = parse_arguments(parser, repeats=5, quick_repeats=3)
    load_at_start = load_average()
    figures = [compare(REAL_COPTER_LOG, repeats=args.repeats, name="real ArduCopter 3.3 log")]
    notes = [
        f"windscope: median of {args.repeats} decodes of every message to Arrow columns (file read included).",
        "pymavlink: one pass of mavlink_connection() + recv_match() + to_dict(), open and index included.",
    ]
    if args.quick:
        notes.append("--quick: the real log only; the simulated 110 MB log was not measured in this run.")
    else:
        with tempfile.TemporaryDirectory() as tmp:
            big = build_big_log(Path(tmp) / "sim-copter.bin")
            figures.append(
                compare(
                    big, repeats=args.repeats, pymavlink_limit=PYMAVLINK_PREFIX, name="simulated Copter log (seed 7)"
                )
            )
        notes.append(
            f"Simulated log: pymavlink timed on its first {PYMAVLINK_PREFIX:,} messages only (a full pass "
            "takes minutes); its rate is flat over a file, so the ratio stands."
        )
    notes.append(
        "Peak memory: VmHWM after the decode minus VmRSS before it, in a fresh interpreter after its imports and "
        "a warm-up decode of a one-record log (pyarrow's one-time kernel and pool set-up, about 55 MB, is excluded), "
        "over the file size."
    )
    notes.append(f"Command: `.venv/bin/python benchmarks/bench_dataflash.py{' --quick' if args.quick else ''}`.")
    publish(args, "DataFlash decode", [g for f in figures for g in judge(f)], render(figures, notes), load_at_start)


if __name__ == "__main__":
    main()
