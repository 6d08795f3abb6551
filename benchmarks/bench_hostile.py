"""Reader memory on hostile input: generated files built to make each reader do the most work per byte.

Target (issue 12, item 6): the peak RSS growth of reading any file stays at most 4x its size, or 64 MB beyond its
size, whichever is larger; and the report's corrupt ranges are coalesced and capped. Each hostile file is read in a
fresh interpreter, after a warm-up read of a small copy of the same kind (pyarrow's and the reader's one-time set-up
is excluded), by windscope's own reader in lenient mode, as ingest reads it.

The text readers read line blocks, so they must not get slower on clean files for it: clean logs of the same size
(a stamped WindMaster at 20 Hz, the rotor-speed logger's CSV, a station CSV through its mapping) are read too, and
``--before DIR`` reads them with the code in DIR as well (``PYTHONPATH=DIR``), alternating, for a side-by-side ratio.

Usage: ``.venv/bin/python benchmarks/bench_hostile.py [--quick] [--size-mb N] [--before DIR]`` (``--quick``: 1 MB
files, targets not judged). Appends a dated section to ``benchmarks/RESULTS.md`` (``--json FILE``: hands it to
``run.py`` instead).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import struct
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from common import Figure, judged, load_average, parse_arguments, publish

# The robustness suite's small valid logs (built with our own writers) are the heads of the hostile files.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "robustness"))
import logs

RATIO_TARGET = 4.0
ALLOWANCE_MB = 64.0
FULL_SIZE_MB = 8.0
QUICK_SIZE_MB = 1.0
WARM_UP_BYTES = 64 * 1024

_FMT_LAYOUT = "<3sBB4s16s64s"


def _fmt(type_id: int, name: str, format: str, labels: str, length: int) -> bytes:
    return struct.pack(_FMT_LAYOUT, b"\xa3\x95\x80", type_id, length, name.encode(), format.encode(), labels.encode())


def _repeat(unit: bytes, size: int, head: bytes = b"") -> bytes:
    return head + unit * max((size - len(head)) // len(unit), 1)


def dataflash_fmt_then_headers(size: int) -> bytes:
    """The issue's file: one FMT (id 0x81, 19 bytes) then ``A3 95 81`` repeated, a corrupt range every 21 bytes."""
    return _repeat(b"\xa3\x95\x81", size, _fmt(0x81, "HOST", "QII", "TimeUS,A,B", 19))


def dataflash_dense_headers(size: int) -> bytes:
    """A header candidate at every second byte, all of a known 5-byte id: a one-byte corrupt range every 6 bytes."""
    return _repeat(b"\xa3\x95", size, _fmt(0xA3, "DENS", "BB", "A,B", 5))


def ubx_dense_sync(size: int) -> bytes:
    """NAV-PVT frame headers (class, id, length 92) every 8 bytes: each candidate fails its checksum."""
    return _repeat(b"\xb5\x62\x01\x07\x5c\x00\xb5\x62", size)


def ubx_nmea_starts(size: int) -> bytes:
    """``$`` sentence starts without an end, between sync pairs: the NMEA scan and the damage accounting."""
    return _repeat(b"$GPGGA,\xb5\x62", size)


def _small_log(builder: str) -> bytes:
    """A small valid log of the robustness suite (built with our own writers), as the head of a hostile file."""
    with tempfile.TemporaryDirectory() as tmp:
        return bytes(getattr(logs, builder)(Path(tmp)).read_bytes())


def tlog_dense_magic(size: int) -> bytes:
    """A valid telemetry log, then MAVLink 2 start bytes with a plausible time stamp before each, none a packet."""
    stamp = struct.pack(">Q", 1_717_000_000_000_000)
    return _repeat(stamp + b"\xfd\x09\x00\x00\x00\x01\x01\x00\x00\x00", size, _small_log("tlog_log"))


def ulog_garbage_data(size: int) -> bytes:
    """A valid ULog header and definitions (the small test log's), then repeated bogus message headers."""
    return _repeat(b"\x05\x00D\x01\x00", size, _small_log("ulog_log"))


def gill_malformed_lines(size: int) -> bytes:
    """A valid stamped WindSonic log, then short stamped lines that are no sentence: one drop per line."""
    return _repeat(b"2024-05-29T16:26:40.000Z x\n", size, _small_log("gill_log"))


def rpm_malformed_lines(size: int) -> bytes:
    """The logger's valid CSV, then short lines of the wrong field count."""
    return _repeat(b"1,2\n", size, _small_log("rpm_log"))


def rpm_tiny_valid_rows(size: int) -> bytes:
    """The logger's valid CSV, then the shortest valid rows (increasing millis): every byte becomes table cells."""
    head = _small_log("rpm_log")
    count = max(0, size - len(head)) // 16
    rows = "".join(f"{1_000_000 + i},1,2,3,4\n" for i in range(count)).encode()
    return head + rows


def rpm_shortest_rows_of_all(size: int) -> bytes:
    """The logger's comments and header, then the shortest valid rows there are: one digit per column (10 bytes for
    four rotors), one millis repeated (equal stamps are not "millis backwards"): 1.6x the rows of the file above."""
    log = _small_log("rpm_log")
    header_end = log.index(b"\n", log.index(b"\nmillis,") + 1) + 1
    return _repeat(b"5,1,2,3,4\n", size, log[:header_end])


def rosbag_undecodable_messages(size: int) -> bytes:
    """A ROS 2 MCAP (unchunked) whose IMU channel carries one-byte messages: each record fails its CDR decode."""
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    definition, _ = get_typestore(Stores.ROS2_HUMBLE).generate_msgdef("sensor_msgs/msg/Imu", ros_version=2)
    buffer = io.BytesIO()
    writer = Writer(buffer, use_chunking=False)
    writer.start(profile="ros2", library="bench_hostile")
    channel = writer.register_channel(
        "/imu", "cdr", writer.register_schema("sensor_msgs/msg/Imu", "ros2msg", definition.encode())
    )
    start_ns = 1_754_999_000_000_000_000
    for i in range(size // 32):  # a message record of a one-byte payload is 32 bytes
        writer.add_message(channel, log_time=start_ns + i, publish_time=start_ns + i, data=b"\x00", sequence=i)
    writer.finish()
    return buffer.getvalue()


def mapped_malformed_rows(size: int) -> bytes:
    """A foreign station CSV (read through its TOML mapping), then short rows whose time does not parse."""
    return _repeat(b"x,1\n", size, _small_log("mapped_log"))


@dataclass(frozen=True)
class Hostile:
    """One hostile input: its reader (``windscope.ingest.<module>.read``) and how to build it at a size."""

    name: str
    module: str
    suffix: str
    build: Callable[[int], bytes]
    mapping: bool = False  # read through a mapping file beside it (mapped CSV)


HOSTILE = (
    Hostile("DataFlash: one FMT, then A3 95 81 repeated", "dataflash", ".bin", dataflash_fmt_then_headers),
    Hostile("DataFlash: a known header at every 2nd byte", "dataflash", ".bin", dataflash_dense_headers),
    Hostile("UBX: NAV-PVT headers every 8 bytes", "ubx", ".ubx", ubx_dense_sync),
    Hostile("UBX: unterminated NMEA starts", "ubx", ".ubx", ubx_nmea_starts),
    Hostile("tlog: stamp + MAVLink 2 start every 18 bytes", "tlog", ".tlog", tlog_dense_magic),
    Hostile("ULog: bogus message headers after valid definitions", "ulog", ".ulg", ulog_garbage_data),
    Hostile("Gill: malformed lines", "gill", ".txt", gill_malformed_lines),
    Hostile("RPM logger: malformed lines", "rpmlog", ".csv", rpm_malformed_lines),
    Hostile("RPM logger: shortest valid rows", "rpmlog", ".csv", rpm_tiny_valid_rows),
    Hostile("RPM logger: shortest valid rows, one millis repeated", "rpmlog", ".csv", rpm_shortest_rows_of_all),
    Hostile("ROS 2 MCAP: one-byte IMU messages", "rosbag", ".mcap", rosbag_undecodable_messages),
    Hostile("mapped CSV: rows whose time does not parse", "mapped", ".csv", mapped_malformed_rows, mapping=True),
)

_PROBE = """
import importlib, json, sys
from pathlib import Path
read = importlib.import_module("windscope.ingest." + sys.argv[1]).read
def status_kb(key):
    return int(next(l for l in open("/proc/self/status") if l.startswith(key)).split()[1])
def outcome(path):
    path = Path(path)
    if sys.argv[1] == "mapped":
        path = path.with_suffix(".toml")
    try:
        report = read(path).report
    except Exception as err:  # a WindscopeError is an answer too; anything else is reported as such
        return {"error": type(err).__name__ + ": " + str(err)[:200]}
    return {"corrupt_ranges": len(report.corrupt_ranges), "more": getattr(report, "corrupt_ranges_omitted", 0),
            "dropped": sum(report.dropped.values())}
outcome(sys.argv[2])  # warm-up on a small file of the same kind
with open("/proc/self/clear_refs", "w") as refs:
    refs.write("5")
before = status_kb("VmRSS")
result = outcome(sys.argv[3])
result["peak_growth_bytes"] = (status_kb("VmHWM") - before) * 1024
print(json.dumps(result))
"""


def clean_windmaster(size: int) -> bytes:
    """A stamped WindMaster UVW log at 20 Hz, every line valid."""
    from windscope.sim.gill_writer import write_windmaster

    lines = max(size // 85, 1)
    rng = np.random.default_rng(1)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "clean.txt"
        stamps = logs.UTC0_NS + np.arange(lines) * 50_000_000
        wind = rng.normal(0.0, 3.0, (3, lines))
        write_windmaster(path, stamps, *wind, np.full(lines, 340.0), np.full(lines, 15.0), np.zeros(lines, dtype=int))
        return path.read_bytes()


def clean_rpm(size: int) -> bytes:
    """The rotor-speed logger's CSV at 4 Hz, four rotors, every line valid."""
    from windscope.sim.rpm_writer import write_rpm_log

    rows = max(size // 36, 1)
    counts = 300 + (np.arange(rows * 4).reshape(rows, 4) * 7) % 200
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "clean.csv"
        write_rpm_log(path, 1_717_000_000, 250 * np.arange(1, rows + 1), counts)
        return path.read_bytes()


def clean_station(size: int) -> bytes:
    """A foreign station CSV at 10 Hz (ISO 8601 stamps), every row valid, read through its mapping."""
    rows = max(size // 40, 1)
    stamps = np.datetime64("2024-05-01T12:00:00", "ms") + np.arange(rows) * np.timedelta64(100, "ms")
    k = np.arange(rows)
    lines = [
        f"{stamp}Z,{u:.2f},{v:.2f},{ws:.2f}"
        for stamp, u, v, ws in zip(stamps.astype(str), np.sin(k * 0.01), np.cos(k * 0.01), 1 + 0 * k, strict=True)
    ]
    return ("timestamp,u,v,ws\n" + "\n".join(lines) + "\n").encode()


CLEAN = (
    Hostile("Gill WindMaster UVW, 20 Hz", "gill", ".txt", clean_windmaster),
    Hostile("RPM logger, 4 rotors", "rpmlog", ".csv", clean_rpm),
    Hostile("mapped station CSV, ISO stamps", "mapped", ".csv", clean_station, mapping=True),
)
CLEAN_READS = 5

_TIMER = """
import importlib, json, sys, time
from pathlib import Path
read = importlib.import_module("windscope.ingest." + sys.argv[1]).read
path = Path(sys.argv[2])
if sys.argv[1] == "mapped":
    path = path.with_suffix(".toml")
rows = read(path).streams  # warm-up
seconds = []
for _ in range(int(sys.argv[3])):
    start = time.perf_counter()
    result = read(path)
    seconds.append(time.perf_counter() - start)
print(json.dumps({"seconds": seconds, "rows": sum(t.num_rows for t in result.streams.values()),
                  "dropped": sum(result.report.dropped.values())}))
"""


def time_clean(clean: Hostile, path: Path, code: Path | None, reads: int) -> dict[str, object]:
    """Read times of one clean file, in a fresh interpreter running the code in ``code`` (this tree if None)."""
    env = dict(os.environ)
    if code is not None:
        env["PYTHONPATH"] = str(code)
    done = subprocess.run(
        [sys.executable, "-P", "-c", _TIMER, clean.module, str(path), str(reads)],
        check=True,
        capture_output=True,
        text=True,
        timeout=1800,
        env=env,
        cwd=str(code) if code is not None else str(Path(__file__).resolve().parents[1]),
    )
    result: dict[str, object] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


@dataclass(frozen=True)
class Measured:
    hostile: Hostile
    size_bytes: int
    peak_growth_bytes: int
    outcome: dict[str, object]

    @property
    def limit_bytes(self) -> float:
        return max(RATIO_TARGET * self.size_bytes, self.size_bytes + ALLOWANCE_MB * 1e6)


def measure(hostile: Hostile, size: int, folder: Path) -> Measured:
    """Peak RSS growth of one read of the hostile file, in a fresh interpreter."""
    small, big = folder / f"warm{hostile.suffix}", folder / f"hostile{hostile.suffix}"
    small.write_bytes(hostile.build(WARM_UP_BYTES))
    data = hostile.build(size)
    big.write_bytes(data)
    if hostile.mapping:
        for csv in (small, big):
            csv.with_suffix(".toml").write_text(logs.MAPPING.replace('"station.csv"', f'"{csv.name}"'))
    done = subprocess.run(
        [sys.executable, "-c", _PROBE, hostile.module, str(small), str(big)],
        check=True,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    outcome = json.loads(done.stdout.strip().splitlines()[-1])
    return Measured(hostile, len(data), int(outcome.pop("peak_growth_bytes")), outcome)


def render(measured: list[Measured]) -> str:
    rows = [
        "| hostile file | MB | peak RSS growth MB | growth / size | limit MB | corrupt ranges kept + counted "
        "| dropped |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in measured:
        outcome = m.outcome
        ranges = f"{outcome.get('corrupt_ranges')} + {outcome.get('more')}" if "error" not in outcome else "-"
        dropped = outcome.get("dropped", outcome.get("error"))
        rows.append(
            f"| {m.hostile.name} | {m.size_bytes / 1e6:.1f} | {m.peak_growth_bytes / 1e6:.1f} | "
            f"{m.peak_growth_bytes / m.size_bytes:.2f}x | {m.limit_bytes / 1e6:.0f} | {ranges} | {dropped} |"
        )
    return "\n".join(rows)


def render_clean(rows: list[tuple[Hostile, int, dict[str, float], dict[str, object]]], trees: list[str]) -> str:
    lines = [
        "| clean file | MB | rows | " + " | ".join(f"read s ({tree})" for tree in trees) + " | MB/s (this tree) |",
        "|---|---|---|" + "---|" * len(trees) + "---|",
    ]
    for clean, size, medians, outcome in rows:
        times = " | ".join(f"{medians[tree]:.3f}" for tree in trees)
        lines.append(
            f"| {clean.name} | {size / 1e6:.1f} | {outcome['rows']} | {times} | {size / 1e6 / medians[trees[-1]]:.0f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size-mb", type=float, help=f"size of each hostile file (default {FULL_SIZE_MB:g} MB)")
    parser.add_argument("--before", type=Path, help="also read the clean files with the code in this folder")
    args = parse_arguments(parser, repeats=1, quick_repeats=1)
    load_at_start = load_average()
    size_mb = args.size_mb or (QUICK_SIZE_MB if args.quick else FULL_SIZE_MB)
    codes: list[tuple[str, Path | None]] = [("this tree", None)]
    if args.before is not None:
        codes.insert(0, (f"before ({args.before})", args.before.resolve()))
    with tempfile.TemporaryDirectory() as tmp:
        measured = [measure(h, int(size_mb * 1e6), Path(tmp)) for h in HOSTILE]
        clean_rows = []
        for clean in CLEAN:
            path = Path(tmp) / f"clean{clean.suffix}"
            path.write_bytes(clean.build(int(size_mb * 1e6)))
            if clean.mapping:
                path.with_suffix(".toml").write_text(logs.MAPPING.replace('"station.csv"', f'"{path.name}"'))
            seconds: dict[str, list[float]] = {name: [] for name, _ in codes}
            outcome: dict[str, object] = {}
            for _ in range(2):  # alternate the trees, so that the load of the moment falls on both
                for name, code in codes:
                    outcome = time_clean(clean, path, code, CLEAN_READS)
                    seconds[name] += list(outcome["seconds"])  # type: ignore[call-overload]
            clean_rows.append(
                (clean, path.stat().st_size, {k: statistics.median(v) for k, v in seconds.items()}, outcome)
            )
    figures: list[Figure] = []
    for m in measured:
        excess_mb = (m.peak_growth_bytes - m.limit_bytes) / 1e6
        figures.append(
            judged(f"{m.hostile.name}: growth beyond the limit", excess_mb, "MB", op="<=", target=0.0, quick=args.quick)
        )
    for clean, _, medians, _ in clean_rows:
        if len(codes) == 2:
            ratio = medians[codes[1][0]] / medians[codes[0][0]]
            figures.append(
                judged(
                    f"{clean.name}: read time, this tree / before", ratio, "x", op="<=", target=1.1, quick=args.quick
                )
            )
    details = "\n".join(
        [
            render(measured),
            "",
            render_clean(clean_rows, [name for name, _ in codes]),
            "",
            f"- Limit per file: the larger of {RATIO_TARGET:g}x its size and its size + {ALLOWANCE_MB:g} MB; a figure "
            "is the peak RSS growth minus that limit (met when <= 0).",
            "- Peak RSS growth: VmHWM after the read minus VmRSS before it (VmHWM reset through /proc/self/clear_refs),"
            f" in a fresh interpreter after a warm-up read of a {WARM_UP_BYTES // 1024} KiB file of the same kind.",
            "- Corrupt ranges: those kept in the report (coalesced, the first ones) + those only counted.",
            f"- Clean files: median of {2 * CLEAN_READS} reads per tree after a warm-up read, in fresh interpreters,"
            " the trees alternating; the target for the ratio is 1.1 (no slower, within the noise of a shared machine)",
            f"- Command: `.venv/bin/python benchmarks/bench_hostile.py{' --quick' if args.quick else ''}"
            f"{f' --before {args.before}' if args.before else ''}`.",
        ]
    )
    publish(args, "Reader memory on hostile input (bench_hostile.py)", figures, details, load_at_start)


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
