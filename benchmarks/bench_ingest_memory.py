"""Peak memory of streaming ingest (issue 12 item 7) and the cost of reading each raw file once (issue 10).

Targets: ingesting the default campaign peaks at most 250 MB of RSS (issue 12), and that peak is bounded by the
largest flight, not by the campaign.

Each measurement is one ingest in a child process (``python -P``, ``PYTHONPATH`` = the code measured) into a fresh
warehouse, reporting its wall time, process CPU time (all its threads), peak RSS (VmHWM, imports included; an ingest
starts no processes, so that is the whole tree's) and RSS after imports: (a) the whole campaign, (b) a manifest
listing only its largest flight (most raw bytes). ``--before DIR`` measures the code in DIR the same way, alternately
with this tree's, side by side.

Each is measured in two environments. *dev*: this virtual environment as it is, pandas included (a ``dev`` extra,
for the tests): pyarrow imports pandas the first time it is handed anything but Arrow data (or converts Arrow data
to numpy), and ``pyarrow.dataset`` imports it outright; windscope never uses pandas, and since issue 12 item 7 its
ingest builds Arrow data from buffers (:mod:`windscope.schemas.arrowcols`), so an ingest imports it in neither
environment (a figure says whether it did). *runtime*: windscope's own dependencies, as ``pip install windscope``
gives them: the child makes ``import pandas`` fail as it fails where pandas is not installed
(``ModuleNotFoundError``, which pyarrow and polars expect), before anything is imported.

The peak counts the pages of every shared library the ingest touches, and how many pages one touch maps depends on
how each file entered the page cache: Linux 6.x maps a whole large folio at a fault, files written by ``pip install``
(or any write) sit in large folios, and files read from disk in smaller ones. The same code measured 279 MB and
347 MB on one machine (benchmarks/RESULTS.md). Each run therefore reports the *library residency*: the MB resident
after reading one byte per MiB of pyarrow's ``libarrow`` (in a fresh process, before and after the runs).

The read-once figure reads every raw file of the campaign as an ingest does (read and hash the file, then decode
it), once giving the reader the path (it reads the file again: the old way) and once the bytes already read
(:class:`windscope.ingest.common.RawSource`), alternately in this process; medians of process CPU and wall time.

Usage: ``.venv/bin/python benchmarks/bench_ingest_memory.py [--campaign DIR] [--quick] [--repeats N]
[--before DIR]`` (default: simulate the default campaign, seed 1, in another process; not timed).
Appends a dated section to ``benchmarks/RESULTS.md`` (``--json FILE``: hands it to ``run.py`` instead).
"""

from __future__ import annotations

import argparse
import json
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

from common import REPOSITORY, Figure, judged, load_average, parse_arguments, publish, run_child

from windscope import JEMALLOC_CONF, JEMALLOC_CONF_VARIABLE
from windscope.ingest.common import RawSource
from windscope.ingest.detect import read_campaign_file
from windscope.schemas.manifest import MANIFEST_NAME, dumps_toml, load_campaign
from windscope.store.plan import load_raw

TARGET_MB = 250.0

#: The environments measured: this virtual environment as it is, and one where pandas is not installed.
ENVIRONMENTS = ("dev", "runtime")
ENVIRONMENT_NOTES = {"dev": "pandas installed", "runtime": "no pandas"}

# The child reads its RSS itself rather than through common: that module's imports (argparse, statistics, subprocess,
# importlib.metadata...) cost about 7 MB that an ingest does not.
_CHILD = """
import importlib.abc, json, sys, time
if sys.argv[3] == "runtime":
    class NotInstalled(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] == "pandas":
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None
    sys.meta_path.insert(0, NotInstalled())
def status_bytes(key):
    with open("/proc/self/status", encoding="ascii") as status:
        return next(int(line.split()[1]) * 1024 for line in status if line.startswith(key))
from windscope.store.ingest import ingest
base = status_bytes("VmRSS:")
started, cpu = time.perf_counter(), time.process_time()
summary = ingest([sys.argv[1]], sys.argv[2])
print(json.dumps({"s": time.perf_counter() - started, "cpu": time.process_time() - cpu,
                  "peak": status_bytes("VmHWM:"), "base": base, "flights": len(summary.flights_ingested),
                  "pandas": "pandas" in sys.modules}))
"""


# One byte per MiB of a library read through a private mapping; the mapping's Rss in smaps is what those reads mapped.
_RESIDENCY = """
import json, mmap, sys
path = sys.argv[1]
with open(path, "rb") as handle:
    mapped = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
    touched = sum(mapped[offset] for offset in range(0, len(mapped), 1 << 20))
    resident, inside = 0, False
    with open("/proc/self/smaps", encoding="utf-8") as smaps:
        for line in smaps:
            if "-" in line.split(" ", 1)[0]:
                inside = line.rstrip().endswith(path)
            elif inside and line.startswith("Rss:"):
                resident += int(line.split()[1]) * 1024
print(json.dumps({"resident": resident, "size": len(mapped), "touched": touched}))
"""


def library_residency() -> tuple[float, float]:
    """(MB resident after reading one byte per MiB of pyarrow's libarrow, its size in MB), in a fresh process."""
    import pyarrow as pa  # only for its location

    library = min(Path(pa.__file__).parent.glob("libarrow.so*"), key=lambda path: len(path.name))
    done = subprocess.run(
        [sys.executable, "-P", "-c", _RESIDENCY, str(library)], check=True, capture_output=True, text=True
    )
    result = json.loads(done.stdout.strip().splitlines()[-1])
    return result["resident"] / 1e6, result["size"] / 1e6


def _child_ingest(campaign: Path, warehouse: Path, code: Path, environment: str) -> dict[str, Any]:
    # Children run in the environment this script was started in. Importing windscope here put its jemalloc default
    # into this process's environment, which the *before* code would inherit: it is taken out for the child (so a
    # user who had set that very value would see the before code measured without it).
    own_default = os.environ.get(JEMALLOC_CONF_VARIABLE) == JEMALLOC_CONF
    if own_default:
        del os.environ[JEMALLOC_CONF_VARIABLE]
    try:
        return run_child(_CHILD, [str(campaign), str(warehouse), environment], code)
    finally:
        if own_default:
            os.environ[JEMALLOC_CONF_VARIABLE] = JEMALLOC_CONF


def largest_flight_campaign(campaign: Path, scratch: Path) -> tuple[Path, str, float]:
    """A copy of ``campaign`` (hard links) whose manifest lists only its largest flight: folder, flight id, MB."""
    manifest = load_campaign(campaign / MANIFEST_NAME)
    sizes = {f.id: sum(p.stat().st_size for p in f.files.values()) for f in manifest.flights}
    largest = max(sizes, key=lambda flight: sizes[flight])
    solo = scratch / "largest"
    shutil.copytree(campaign, solo, copy_function=os.link)
    document = tomllib.loads((campaign / MANIFEST_NAME).read_text(encoding="utf-8"))
    alone = document | {"flights": [f for f in document["flights"] if f["id"] == largest]}
    alone["campaign"] = {k: v for k, v in document["campaign"].items() if k != "test_flights"}
    (solo / MANIFEST_NAME).unlink()
    (solo / MANIFEST_NAME).write_text(dumps_toml(alone), encoding="utf-8")
    return solo, largest, sizes[largest] / 1e6


@dataclass(frozen=True)
class Measured:
    """Medians of one code's child ingests: the campaign and its largest flight alone."""

    campaign_peak_mb: float
    campaign_base_mb: float
    campaign_s: float
    campaign_cpu_s: float
    largest_peak_mb: float
    flights: int
    pandas_imported: bool


def _median(runs: list[dict[str, Any]], key: str, scale: float = 1.0) -> float:
    return statistics.median(r[key] for r in runs) / scale


def _summarise(campaign_runs: list[dict[str, Any]], largest_runs: list[dict[str, Any]]) -> Measured:
    return Measured(
        campaign_peak_mb=_median(campaign_runs, "peak", 1e6),
        campaign_base_mb=_median(campaign_runs, "base", 1e6),
        campaign_s=_median(campaign_runs, "s"),
        campaign_cpu_s=_median(campaign_runs, "cpu"),
        largest_peak_mb=_median(largest_runs, "peak", 1e6),
        flights=campaign_runs[0]["flights"],
        pandas_imported=any(r["pandas"] for r in campaign_runs + largest_runs),
    )


def read_once_figures(campaign: Path, repeats: int) -> tuple[float, float, float, float, int, float]:
    """Medians (CPU s, wall s) of reading the campaign's files with the path handed on, then with the bytes."""
    manifest = load_campaign(campaign / MANIFEST_NAME)
    offsets = {s.id: s.north_offset_deg for s in manifest.stations}
    files = [(device, path) for f in manifest.flights for device, path in sorted(f.files.items())]
    timezone = manifest.site.timezone

    def read_all(hand_on_bytes: bool) -> tuple[float, float]:
        started, cpu = time.perf_counter(), time.process_time()
        for device, path in files:
            raw = load_raw(path)
            source = RawSource(path, raw.data) if hand_on_bytes else path
            read_campaign_file(source, north_offset_deg=offsets.get(device, 0.0), timezone=timezone)
        return time.process_time() - cpu, time.perf_counter() - started

    read_all(True)  # warm the page cache and the imports
    by_path, by_bytes = [], []
    for _ in range(repeats):
        by_path.append(read_all(False))
        by_bytes.append(read_all(True))
    total_mb = sum(p.stat().st_size for _, p in files) / 1e6
    return (
        statistics.median(c for c, _ in by_path),
        statistics.median(w for _, w in by_path),
        statistics.median(c for c, _ in by_bytes),
        statistics.median(w for _, w in by_bytes),
        len(files),
        total_mb,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--campaign", type=Path, help="an existing campaign folder (default: simulate one)")
    parser.add_argument("--before", type=Path, help="also measure the code in this folder, side by side")
    args = parse_arguments(parser, repeats=3, quick_repeats=1)
    name = "quick campaign" if args.quick else "default campaign"
    if args.campaign is not None:
        name = f"campaign {args.campaign}"
    codes = [("after (this tree)", REPOSITORY)]
    if args.before is not None:
        codes.insert(0, (f"before ({args.before})", args.before.resolve()))
    with tempfile.TemporaryDirectory() as folder:
        scratch = Path(folder)
        campaign = args.campaign
        if campaign is None:
            campaign = scratch / "campaign"
            print(f"simulating the {'quick' if args.quick else 'default'} campaign (seed 1)...")
            windscope = Path(sys.executable).parent / "windscope"
            quick_flag = ["--quick"] if args.quick else []
            subprocess.run(
                [windscope, "simulate", campaign, "--seed", "1", *quick_flag], check=True, capture_output=True
            )
        raw_mb = sum(p.stat().st_size for p in (campaign / "raw").rglob("*") if p.is_file()) / 1e6
        solo, largest, largest_mb = largest_flight_campaign(campaign, scratch)
        load_at_start = load_average()
        residency_before, library_mb = library_residency()
        measures = [(label, code, environment) for label, code in codes for environment in ENVIRONMENTS]
        runs: dict[tuple[str, str], tuple[list[dict[str, Any]], list[dict[str, Any]]]] = {
            (label, environment): ([], []) for label, _, environment in measures
        }
        for repeat in range(args.repeats):
            for label, code, environment in measures:  # alternately, so that every code sees the same load
                whole, alone = runs[label, environment]
                tag = f"{len(whole)}-{label[:5]}-{environment}"
                whole.append(_child_ingest(campaign, scratch / f"wh-{tag}", code, environment))
                alone.append(_child_ingest(solo, scratch / f"solo-{tag}", code, environment))
                print(
                    f"run {repeat + 1}, {label}, {environment}: {whole[-1]['s']:.1f} s, peak "
                    f"{whole[-1]['peak'] / 1e6:.0f} MB; largest flight alone peak {alone[-1]['peak'] / 1e6:.0f} MB"
                )
        residency_after, _ = library_residency()
        path_cpu, path_s, bytes_cpu, bytes_s, n_files, read_mb = read_once_figures(campaign, args.repeats)
    measured = {key: _summarise(*value) for key, value in runs.items()}
    figures: list[Figure] = []
    for (label, environment), m in measured.items():
        where = f"{label}, {environment} ({ENVIRONMENT_NOTES[environment]})"
        figures += [
            judged(f"{where}: did the ingest import pandas? (1 yes, 0 no)", float(m.pandas_imported), ""),
            judged(
                f"{where}: ingest of the {name}, peak RSS of the process",
                m.campaign_peak_mb,
                "MB",
                op="<=",
                target=TARGET_MB,
                quick=args.quick,
            ),
            judged(
                f"{where}: ingest of the {name}, peak RSS growth beyond the imports",
                m.campaign_peak_mb - m.campaign_base_mb,
                "MB",
            ),
            judged(f"{where}: ingest of its largest flight alone, peak RSS of the process", m.largest_peak_mb, "MB"),
            judged(
                f"{where}: peak RSS, whole campaign / largest flight alone", m.campaign_peak_mb / m.largest_peak_mb, "x"
            ),
            judged(f"{where}: ingest of the {name}, wall", m.campaign_s, "s"),
            judged(f"{where}: ingest of the {name}, process CPU", m.campaign_cpu_s, "s"),
        ]
    if args.before is not None:
        for environment in ENVIRONMENTS:
            before, after = measured[codes[0][0], environment], measured[codes[1][0], environment]
            figures += [
                judged(
                    f"{environment}: peak RSS of the process, after / before",
                    after.campaign_peak_mb / before.campaign_peak_mb,
                    "x",
                ),
                judged(
                    f"{environment}: ingest process CPU, after / before",
                    after.campaign_cpu_s / before.campaign_cpu_s,
                    "x",
                ),
                judged(f"{environment}: ingest wall, after / before", after.campaign_s / before.campaign_s, "x"),
            ]
    residency = f"library residency: MB of pyarrow's libarrow ({library_mb:.0f} MB) resident after one read per MiB"
    figures += [
        judged(f"{residency}, before the runs", residency_before, "MB"),
        judged(f"{residency}, after the runs", residency_after, "MB"),
        judged(f"reading the {n_files} raw files, path handed to the readers (read twice): CPU", path_cpu, "s"),
        judged(f"reading the {n_files} raw files, bytes handed to the readers (read once): CPU", bytes_cpu, "s"),
        judged("reading the raw files: CPU, bytes / path", bytes_cpu / path_cpu, "x"),
        judged("reading the raw files: wall, bytes / path", bytes_s / path_s, "x"),
    ]
    flights = measured[codes[-1][0], ENVIRONMENTS[0]].flights
    details = [
        f"- Input: the {name}, {flights} flights, {raw_mb:.1f} MB of raw files; its largest "
        f"flight `{largest}` holds {largest_mb:.1f} MB.",
        f"- Medians of {args.repeats} runs; each ingest in a child process (`python -P`, `PYTHONPATH` = the code), "
        "into a fresh warehouse, the codes and environments alternately. Peak RSS of the process: VmHWM at the end of "
        "the ingest, imports included (the ingest starts no processes); growth: VmHWM minus VmRSS after "
        "`import windscope.store.ingest`. CPU: the process's, all threads.",
        "- Environments: *dev* is this virtual environment as it is (pandas installed, as a `dev` extra for the "
        "tests; pyarrow imports it the first time it is handed anything but Arrow data, or converts Arrow data to "
        "numpy, and `pyarrow.dataset` imports it outright; a figure says whether the ingest imported it); "
        "*runtime* has windscope's own dependencies only: `import pandas` fails in the child as where pandas is "
        "not installed (`ModuleNotFoundError`).",
        "- Library residency: one byte per MiB of pyarrow's libarrow read through a fresh mapping in a fresh process; "
        "the more of the library those reads make resident, the larger the page-cache folios the libraries sit in, and "
        "the larger every peak (files just written, as pip writes them, count almost whole; files the dynamic loader "
        "read from disk, a small part).",
        f"- Read once: every raw file of the campaign ({read_mb:.1f} MB) read and hashed (`load_raw`), then decoded "
        "with `read_campaign_file`, given the path (the reader reads the file again) or a `RawSource` of the bytes "
        "read; this tree's code, alternately, after one warm-up pass (files in the page cache). ULog and mapped CSV "
        "readers open the path themselves in both cases.",
        f"- Command: `.venv/bin/python benchmarks/bench_ingest_memory.py{' --quick' if args.quick else ''}"
        f"{f' --campaign {args.campaign}' if args.campaign else ''} --repeats {args.repeats}"
        f"{f' --before {args.before}' if args.before else ''}`.",
    ]
    publish(args, "Streaming ingest: peak memory, and raw files read once", figures, "\n".join(details), load_at_start)


if __name__ == "__main__":
    main()
