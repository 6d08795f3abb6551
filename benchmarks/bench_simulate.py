"""Simulation of the default campaign through the command line: `windscope simulate DIR --seed 1`.

Target (issue text): under 120 s on this 2-core machine. Each run is a fresh interpreter writing into an empty
folder, timed from the outside (interpreter start and imports included, as a user waits for it); its peak RSS
comes from ``wait4``.

Usage: ``.venv/bin/python benchmarks/bench_simulate.py [--quick] [--repeats N]`` (``--quick``: the three-flight
quick campaign). Appends a dated section to ``benchmarks/RESULTS.md`` (``--json FILE``: hands it to ``run.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from common import Timing, judged, load_average, parse_arguments, publish

TARGET_S = 120.0
WINDSCOPE = Path(sys.executable).parent / "windscope"


@dataclass(frozen=True)
class SimulateRun:
    """One `windscope simulate` run: wall time, the child's peak RSS and the command's own JSON summary."""

    seconds: float
    peak_rss_bytes: int
    summary: dict[str, object]


def simulate_once(directory: Path, *, quick: bool, seed: int = 1) -> SimulateRun:
    """Run `windscope simulate DIRECTORY --seed SEED --json` (``--quick`` too when asked) and measure it.

    Raises:
        RuntimeError: the command failed; its stderr is in the message.
    """
    command = [
        str(WINDSCOPE),
        "simulate",
        str(directory),
        "--seed",
        str(seed),
        "--json",
        *(["--quick"] if quick else []),
    ]
    with tempfile.TemporaryFile() as stdout, tempfile.TemporaryFile() as stderr:
        started = time.perf_counter()
        child = subprocess.Popen(command, stdout=stdout, stderr=stderr)
        # wait4 rather than Popen.wait: it returns the child's own resource usage, so its peak RSS is its own.
        _, status, usage = os.wait4(child.pid, 0)
        seconds = time.perf_counter() - started
        child.returncode = os.waitstatus_to_exitcode(status)
        stdout.seek(0)
        stderr.seek(0)
        out, err = stdout.read(), stderr.read()
    if child.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} exited {child.returncode}: {err.decode(errors='replace')[-2000:]}")
    return SimulateRun(seconds, usage.ru_maxrss * 1024, json.loads(out))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    args = parse_arguments(parser, repeats=3, quick_repeats=1)
    load_at_start = load_average()
    runs = []
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as scratch:
            runs.append(simulate_once(Path(scratch) / "campaign", quick=args.quick, seed=args.seed))
    timing = Timing(tuple(r.seconds for r in runs))
    campaign = "quick campaign" if args.quick else "default campaign"
    quick_flag = " --quick" if args.quick else ""
    summary = runs[-1].summary
    figures = [
        judged(
            f"simulate the {campaign} (`windscope simulate DIR --seed {args.seed}{quick_flag}`)",
            timing.median,
            "s",
            op="<",
            target=TARGET_S,
            quick=args.quick,
        ),
        judged(f"simulate the {campaign}: peak RSS", max(r.peak_rss_bytes for r in runs) / 1e6, "MB"),
    ]
    details = "\n".join(
        [
            f"- Wall time: {timing.spread()}; the command's own figure (after its imports): "
            f"{', '.join(str(r.summary['seconds']) for r in runs)} s.",
            f"- Output: {summary['flights']} flights, {summary['airborne_min']} min airborne, {summary['files']} raw "
            f"files, {int(str(summary['bytes'])) / 1e6:.1f} MB.",
            "- Peak RSS: the largest of the runs, ru_maxrss of the child from wait4 (Linux carries the forking "
            "parent's peak, this script's few tens of MB, into a child's figure, so it is an upper bound).",
            f"- Command: `.venv/bin/python benchmarks/bench_simulate.py{quick_flag}`.",
        ]
    )
    publish(args, "Campaign simulation", figures, details, load_at_start)


if __name__ == "__main__":
    main()
