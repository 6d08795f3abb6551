"""Run every benchmark script and record one dated section in RESULTS.md with every figure, target and verdict.

Usage: ``make bench`` or ``.venv/bin/python benchmarks/run.py [--quick] [--only NAME ...] [--repeats N]``.

Scripts are discovered as ``benchmarks/bench_*.py`` and run one after another, each in its own interpreter (so one
script's memory and imports never weigh on the next). A script that takes ``--json`` hands its figures to the
runner; one that does not still runs, and whatever section it appends to RESULTS.md is moved under this run.
Figures the issue plans for stages not built yet are listed with their targets as not measured, never with a
made-up number.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from common import (
    BENCHMARKS,
    RESULTS,
    Figure,
    header,
    load_average,
    machine,
    utc_stamp,
    versions,
)

# The order a reader follows the data path in; scripts not named here run afterwards, alphabetically.
ORDER = ("simulate", "ingest", "views", "dataflash", "mcap", "models", "replay")

THESIS_INFERENCE = "thesis table 5.3 (MATLAB): LSTM 1.29e-4 s, ANN 1.75e-5 s, GPR 8.17e-4 s"


@dataclass(frozen=True)
class Planned:
    """Figures a script is expected to measure, shown when it is missing, fails or reports none."""

    missing_reason: str
    figures: tuple[tuple[str, str], ...]


PLANNED = {
    "views": Planned(
        "bench_views.py not in benchmarks/ yet",
        (
            ("views of the default campaign (1x)", "< 10 s"),
            ("views of a 10x campaign, time over the 1x time", "<= 12 x"),
            ("views of the default and 10x campaigns: peak memory", "bounded (reported)"),
        ),
    ),
    "models": Planned(
        "bench_models.py not in benchmarks/ yet",
        (
            ("GRU training, 50 epochs, rotated+reduced examples", "compare: thesis 324 s (MATLAB, cluster)"),
            ("batched inference per example (GRU, LSTM, ANN, GPR)", f"compare: {THESIS_INFERENCE}"),
            ("streaming step latency p50", "none set (reported)"),
            ("streaming step latency p99", "none set (reported)"),
        ),
    ),
    "replay": Planned(
        "bench_replay.py not in benchmarks/ yet",
        (
            ("replay of a 10-minute flight, warehouse to .rrd", "< 1.5 s"),
            ("replay over bare send_columns of comparable columns", "none set (reported)"),
        ),
    ),
}


@dataclass(frozen=True)
class ScriptRun:
    """What running one script gave: its figures, its detail section and how the run went."""

    name: str
    title: str
    figures: list[Figure]
    details: str
    seconds: float
    load_at_start: str
    finished: bool


def discover(folder: Path = BENCHMARKS) -> dict[str, Path]:
    """``bench_<name>.py`` scripts of ``folder`` keyed by ``<name>``, in :data:`ORDER` then alphabetically."""
    found = {path.stem.removeprefix("bench_"): path for path in folder.glob("bench_*.py")}
    rank = {name: i for i, name in enumerate(ORDER)}
    return {name: found[name] for name in sorted(found, key=lambda n: (rank.get(n, len(ORDER)), n))}


def _options(script: Path) -> str:
    """The script's ``--help`` text, to pass only the options it takes."""
    done = subprocess.run(
        [sys.executable, str(script), "--help"], check=False, capture_output=True, text=True, timeout=120
    )
    return done.stdout if done.returncode == 0 else ""


def _planned_rows(name: str, verdict: str) -> list[Figure]:
    planned = PLANNED.get(name)
    if planned is None:
        return []
    return [Figure(figure, None, "", target, verdict) for figure, target in planned.figures]


def _appended_section(before: str) -> str:
    """Text a script appended to RESULTS.md, which is then taken out again (it belongs under this run)."""
    after = RESULTS.read_text(encoding="utf-8") if RESULTS.exists() else ""
    if after == before or not after.startswith(before):
        return ""
    RESULTS.write_text(before, encoding="utf-8")
    return after[len(before) :]


def run_script(
    name: str, script: Path, *, quick: bool, repeats: int | None, timeout: float, scratch_results: Path
) -> ScriptRun:
    """Run one script in a fresh interpreter and collect its figures.

    Args:
        name: the script's name (``dataflash`` for ``bench_dataflash.py``).
        script: its path.
        quick: pass ``--quick`` (when the script takes it).
        repeats: pass ``--repeats`` (when given and the script takes it).
        timeout: seconds before the script is stopped.
        scratch_results: passed as ``--results`` to a script that takes it but not ``--json``.

    Returns:
        The figures the script reported; a failed, stopped or silent script gives its planned figures as not
        measured, with the reason and the end of its output.
    """
    options = _options(script)
    command = [sys.executable, str(script)]
    if quick and "--quick" in options:
        command.append("--quick")
    if repeats is not None and "--repeats" in options:
        command += ["--repeats", str(repeats)]
    takes_json = "--json" in options
    if not takes_json and "--results" in options:
        command += ["--results", str(scratch_results)]
    load_at_start = load_average()
    before = RESULTS.read_text(encoding="utf-8") if RESULTS.exists() else ""
    print(f"== {script.name}: {' '.join(command[1:])} (load {load_at_start})", flush=True)
    with tempfile.TemporaryDirectory() as scratch:
        handed = Path(scratch) / "figures.json"
        if takes_json:
            command += ["--json", str(handed)]
        started = time.perf_counter()
        try:
            done = subprocess.run(command, check=False, capture_output=True, text=True, timeout=timeout)
            returncode, output = done.returncode, done.stdout + done.stderr
        except subprocess.TimeoutExpired as stopped:
            returncode = None
            parts = (stopped.stdout or "", stopped.stderr or "")
            output = "".join(p if isinstance(p, str) else p.decode(errors="replace") for p in parts)
        seconds = time.perf_counter() - started
        appended = ""
        if not takes_json:
            # Only a script that cannot hand its figures over writes a section; touching RESULTS.md otherwise could
            # take away a section someone else's script is appending at the same time.
            appended = _appended_section(before)
            if scratch_results.exists():
                appended += scratch_results.read_text(encoding="utf-8")
                scratch_results.unlink()
        document = json.loads(handed.read_text(encoding="utf-8")) if takes_json and handed.exists() else None
    tail = "\n".join(output.strip().splitlines()[-15:])
    print(tail, flush=True)
    title = script.name
    if returncode != 0:
        why = f"timed out after {timeout:.0f} s" if returncode is None else f"exited {returncode}"
        details = f"{script.name} {why}; the end of its output:\n\n```\n{tail}\n```"
        reason = f"not measured: {script.name} {why}"
        figures = _planned_rows(name, reason) or [Figure(script.name, None, "", "", reason)]
        return ScriptRun(name, title, figures, details, seconds, load_at_start, finished=False)
    if document is not None:
        figures = [Figure(**f) for f in document["figures"]]
        return ScriptRun(name, document["title"], figures, document["details"], seconds, load_at_start, True)
    verdict = "see the script's own section below (it hands no figures to the runner)"
    figures = _planned_rows(name, verdict) or [Figure(script.name, None, "", "", verdict)]
    details = appended.strip() or f"{script.name} wrote no section; the end of its output:\n\n```\n{tail}\n```"
    return ScriptRun(name, title, figures, details, seconds, load_at_start, finished=True)


def render(runs: list[ScriptRun], unplanned: list[Figure], *, quick: bool, load_at_start: str, seconds: float) -> str:
    """The run's section: header, one table of every figure, then each script's details."""
    mode = " (--quick)" if quick else ""
    lines = [
        f"\n## Benchmark run {utc_stamp()}{mode}",
        "",
        header(quick=quick, load_at_start=load_at_start),
        "",
        f"Command: `.venv/bin/python benchmarks/run.py{''.join(' ' + a for a in sys.argv[1:])}` (what `make bench` "
        f"runs); {seconds:.0f} s in all.",
        "",
        "| figure | value | target | verdict | script (s, load at its start) |",
        "|---|---|---|---|---|",
    ]
    for run in runs:
        where = f"bench_{run.name}.py ({run.seconds:.0f} s, {run.load_at_start})"
        lines += [f"| {f.name} | {f.shown_value()} | {f.target or '-'} | {f.verdict} | {where} |" for f in run.figures]
    lines += [f"| {f.name} | - | {f.target or '-'} | {f.verdict} | - |" for f in unplanned]
    for run in runs:
        lines += ["", f"### {run.title} (bench_{run.name}.py)", "", run.details]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="every figure on small inputs (a couple of minutes)")
    parser.add_argument("--only", nargs="+", metavar="NAME", help="only these scripts (dataflash for bench_dataflash)")
    parser.add_argument("--repeats", type=int, help="runs per timed figure, passed to every script that takes it")
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds before one script is stopped")
    parser.add_argument("--list", action="store_true", help="list the scripts and planned figures, run nothing")
    parser.add_argument("--results", type=Path, default=RESULTS, help="the file this run's section is appended to")
    args = parser.parse_args()
    scripts = discover()
    if args.only:
        unknown = sorted(set(args.only) - set(scripts) - set(PLANNED))
        if unknown:
            parser.error(f"no benchmarks/bench_{unknown[0]}.py; known: {', '.join(scripts)}")
        scripts = {name: path for name, path in scripts.items() if name in args.only}
    wanted = set(args.only or [*scripts, *PLANNED])
    unplanned = [
        figure
        for name, plan in PLANNED.items()
        if name not in scripts and name in wanted
        for figure in _planned_rows(name, f"not measured: {plan.missing_reason}")
    ]
    if args.list:
        print(f"{machine()}\n{versions()}")
        print("\n".join(f"{name}: {path}" for name, path in scripts.items()))
        print("\n".join(f"not run: {f.name} (target {f.target}; {f.verdict})" for f in unplanned))
        return
    load_at_start = load_average()
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as scratch:
        runs = [
            run_script(
                name,
                path,
                quick=args.quick,
                repeats=args.repeats,
                timeout=args.timeout,
                scratch_results=Path(scratch) / "RESULTS.md",
            )
            for name, path in scripts.items()
        ]
    section = render(
        runs, unplanned, quick=args.quick, load_at_start=load_at_start, seconds=time.perf_counter() - started
    )
    with args.results.open("a", encoding="utf-8") as out:
        out.write(section)
    print(section)
    failed = [run.name for run in runs if not run.finished]
    if failed:
        sys.exit(f"benchmarks that did not finish: {', '.join(failed)} (see RESULTS.md)")


if __name__ == "__main__":
    main()
