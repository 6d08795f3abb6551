"""What every benchmark script shares: machine, versions and load, medians, peak memory, verdicts and output.

A script measures its figures and hands them to :func:`publish` with the markdown section that details them. Run
alone, the script appends that section to ``RESULTS.md`` under a dated header with the machine, versions and load;
run by ``run.py`` (``--json FILE``), it writes the figures and the section to FILE instead, and the runner
assembles one section per run with every figure's target and verdict.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

BENCHMARKS = Path(__file__).resolve().parent
RESULTS = BENCHMARKS / "RESULTS.md"
REPOSITORY = BENCHMARKS.parent
VERSIONED = ("numpy", "pyarrow", "polars", "deltalake", "mcap", "pymavlink", "torch")
QUICK_VERDICT = "not judged (--quick input)"
NO_TARGET = "no target"


@dataclass(frozen=True)
class Figure:
    """One measured (or not measured) figure as RESULTS.md shows it.

    Attributes:
        name: what was measured, on what input.
        value: the measurement (a median unless the name says otherwise); None when not measured.
        unit: unit shown after the value (``s``, ``x``, ``msg/s``...).
        target: the target as text (``< 30 s``), empty when the issue sets none.
        verdict: ``met``, ``missed by N <unit>``, :data:`QUICK_VERDICT`, :data:`NO_TARGET` or why it was not measured.
    """

    name: str
    value: float | None
    unit: str
    target: str
    verdict: str

    def shown_value(self) -> str:
        """The value with a sensible number of digits, or a dash when not measured."""
        if self.value is None:
            return "-"
        magnitude = abs(self.value)
        if 0 < magnitude < 0.1:
            return f"{self.value:.3g} {self.unit}".rstrip()
        digits = 0 if magnitude >= 100 else 1 if magnitude >= 10 else 2
        return f"{self.value:,.{digits}f} {self.unit}".rstrip()


_BETTER_WHEN = {"<": lambda v, t: v < t, "<=": lambda v, t: v <= t, ">": lambda v, t: v > t, ">=": lambda v, t: v >= t}


def judged(
    name: str, value: float, unit: str, *, op: str | None = None, target: float | None = None, quick: bool = False
) -> Figure:
    """A figure with its verdict against ``value <op> target``.

    Args:
        name: what was measured.
        value: the measurement.
        unit: its unit.
        op: one of ``<``, ``<=``, ``>``, ``>=``; None when the issue sets no target.
        target: the target value in ``unit``.
        quick: the input was the small ``--quick`` one, so a target set for the full input is not applied.

    Returns:
        The figure; a miss says by how much, in ``unit``.
    """
    if op is None or target is None:
        return Figure(name, value, unit, "", NO_TARGET)
    target_text = f"{op} {target:g} {unit}".rstrip()
    if quick:
        return Figure(name, value, unit, target_text, QUICK_VERDICT)
    if _BETTER_WHEN[op](value, target):
        return Figure(name, value, unit, target_text, "met")
    return Figure(name, value, unit, target_text, f"missed by {abs(value - target):.2f} {unit}".rstrip())


@dataclass(frozen=True)
class Timing:
    """Wall-clock seconds of repeated runs of one action."""

    runs: tuple[float, ...]

    @property
    def median(self) -> float:
        return statistics.median(self.runs)

    def spread(self) -> str:
        """``median (min-max of N runs)`` for the detail notes."""
        if len(self.runs) == 1:
            return f"{self.runs[0]:.3f} s (1 run)"
        return f"{self.median:.3f} s (min {min(self.runs):.3f}, max {max(self.runs):.3f} of {len(self.runs)} runs)"


def timed(action: Callable[[], object], repeats: int) -> Timing:
    """Run ``action`` ``repeats`` times and keep every wall-clock duration (perf_counter)."""
    runs = []
    for _ in range(repeats):
        started = time.perf_counter()
        action()
        runs.append(time.perf_counter() - started)
    return Timing(tuple(runs))


def _status_bytes(key: str) -> int:
    with open("/proc/self/status", encoding="ascii") as status:
        line = next(line for line in status if line.startswith(key))
    return int(line.split()[1]) * 1024


def rss_bytes() -> int:
    """This process's resident set size now (Linux ``VmRSS``)."""
    return _status_bytes("VmRSS:")


def reset_peak_rss() -> None:
    """Reset this process's peak RSS to its current RSS, so :func:`peak_rss_bytes` measures what follows.

    Writing ``5`` to ``/proc/self/clear_refs`` resets ``VmHWM`` (Linux 4.0 and later); ``ru_maxrss`` cannot be
    reset, which is why the scripts read ``VmHWM``.
    """
    with open("/proc/self/clear_refs", "w", encoding="ascii") as refs:
        refs.write("5")


def peak_rss_bytes() -> int:
    """This process's peak RSS since it started or since the last :func:`reset_peak_rss` (Linux ``VmHWM``)."""
    return _status_bytes("VmHWM:")


def run_child(script: str, arguments: Sequence[str], code: Path | None = None) -> dict[str, Any]:
    """Run ``script`` in a fresh interpreter on ``arguments`` and return the JSON its last output line prints.

    ``code`` is the windscope tree to import (``PYTHONPATH``), None for this one. The benchmarks folder is passed as
    the child's last argument, for ``common``'s RSS helpers.
    """
    env = dict(os.environ)
    if code is not None:
        env["PYTHONPATH"] = str(code)
    # -P: without it the working directory comes first on sys.path and may hold another windscope than ``code``.
    done = subprocess.run(
        [sys.executable, "-P", "-c", script, *arguments, str(Path(__file__).resolve().parent)],
        check=True,
        capture_output=True,
        text=True,
        env=env,
    )
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def load_average() -> str:
    """The 1, 5 and 15 minute load averages: other jobs on the shared cores slow every timing."""
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} / {five:.2f} / {fifteen:.2f}"


def machine() -> str:
    """CPU model, core count, memory and kernel."""
    cpu = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        model = next((ln for ln in cpuinfo.read_text().splitlines() if ln.startswith("model name")), None)
        if model is not None:
            cpu = model.split(":", 1)[1].strip()
    memory_gb = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 1e9
    return f"{cpu}, {os.cpu_count()} cores, {memory_gb:.1f} GB RAM, {platform.system()} {platform.release()}"


def _commit() -> str:
    try:
        done = subprocess.run(
            ["git", "-C", str(REPOSITORY), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown commit"
    dirty = subprocess.run(
        ["git", "-C", str(REPOSITORY), "status", "--porcelain", "--untracked-files=no"],
        capture_output=True,
        text=True,
        check=False,
    ).stdout.strip()
    return f"commit {done.stdout.strip()}{' (uncommitted changes)' if dirty else ''}"


def versions(names: Sequence[str] = VERSIONED) -> str:
    """Python, windscope's commit and the versions of the installed libraries among ``names``."""
    found = []
    for name in names:
        try:
            found.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            continue
    return f"Python {platform.python_version()}, windscope {_commit()}, " + ", ".join(found)


def utc_stamp() -> str:
    """Now, to the minute, in UTC."""
    return dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")


def header(*, quick: bool, load_at_start: str) -> str:
    """The dated line under a section title: date, mode, machine, versions and load."""
    return (
        f"{utc_stamp()}{' (--quick)' if quick else ''}. Machine: {machine()}. {versions()}. "
        f"Load average (1/5/15 min) at start: {load_at_start}; at end: {load_average()}."
    )


def figure_table(figures: Sequence[Figure]) -> str:
    """The markdown table of figures: name, value, target, verdict."""
    rows = ["| figure | value | target | verdict |", "|---|---|---|---|"]
    rows += [f"| {f.name} | {f.shown_value()} | {f.target or '-'} | {f.verdict} |" for f in figures]
    return "\n".join(rows)


def parse_arguments(parser: argparse.ArgumentParser, *, repeats: int, quick_repeats: int) -> argparse.Namespace:
    """Add the options every script takes (``--quick``, ``--repeats``, ``--json``, ``--results``) and parse them.

    Args:
        parser: the script's parser, with its own options already added.
        repeats: runs per timed figure by default.
        quick_repeats: runs per timed figure by default with ``--quick``.

    Returns:
        The options; ``repeats`` is filled in from the defaults when not given.
    """
    parser.add_argument("--quick", action="store_true", help="small inputs: seconds, targets not judged")
    parser.add_argument(
        "--repeats", type=int, help=f"runs per timed figure, median kept (default {repeats}, quick {quick_repeats})"
    )
    parser.add_argument("--json", type=Path, help="write figures and section here (run.py) instead of RESULTS.md")
    parser.add_argument("--results", type=Path, default=RESULTS, help="the RESULTS.md a standalone run appends to")
    args = parser.parse_args()
    if args.repeats is None:
        args.repeats = quick_repeats if args.quick else repeats
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")
    return args


def publish(args: argparse.Namespace, title: str, figures: Sequence[Figure], details: str, load_at_start: str) -> None:
    """Print the figures and details, then hand them to run.py (``--json``) or append them to RESULTS.md.

    Args:
        args: the options of :func:`parse_arguments`.
        title: the section title (``DataFlash decode``).
        figures: every figure of the script, with verdicts.
        details: markdown detail (tables, notes, command) shown under the figures.
        load_at_start: :func:`load_average` taken before the first measurement.
    """
    body = f"{figure_table(figures)}\n\n{details.strip()}\n"
    print(f"{title}\n\n{body}")
    if args.json is not None:
        document = {"title": title, "figures": [asdict(f) for f in figures], "details": details.strip()}
        args.json.write_text(json.dumps(document, indent=2), encoding="utf-8")
        return
    section = f"\n## {title}\n\n{header(quick=args.quick, load_at_start=load_at_start)}\n\n{body}"
    with args.results.open("a", encoding="utf-8") as out:
        out.write(section)
