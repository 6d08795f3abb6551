"""The default campaign's export built by two windscope trees, compared file by file and column by column.

Issue 10 asks that the default campaign's export be byte-identical before and after the architecture step (views
included). This script builds the exports with two trees of this repository (``git archive REV windscope``, each
run in its own interpreter with ``PYTHONPATH`` set to the tree, and each run checks that ``windscope.__file__`` is
inside that tree, since the editable install could shadow it) from one simulated campaign, and compares them:

1. *whole pipeline*: ingest, views (with the truth) and export by the before tree (polars' defaults, and again with
   its in-memory engine), against the same by the after tree;
2. *views only*: the after tree's warehouse copied, its views written by each tree's views code (several runs, with
   the default settings, one thread, polars' in-memory engine for lazy queries, and both), each copy exported by the
   after tree's export code, so the streams and the export code are the same and only the views code differs; plus
   the before tree's export code on one of those warehouses (is the export code's output unchanged?);
3. *cause*: the before tree's own interval-mean function (``_interval_means`` of ``store/views.py``) run several
   times on one flight's simulator truth in each setting, against Kahan sums in sample order (the after tree's) and
   plain sums in sample order.

Usage: ``.venv/bin/python benchmarks/compare_exports.py [--before c360929] [--after HEAD] [--campaign DIR]
[--work DIR] [--runs 2] [--pipeline-only] [--json FILE]`` (default: simulate the default campaign, seed 1, with the
after tree; ``--work`` keeps the trees, warehouses and exports, otherwise a temporary folder is used;
``--pipeline-only`` does step 1 alone). Prints a markdown report; ``--json`` also writes every comparison as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

REPOSITORY = Path(__file__).resolve().parent.parent
# Every thread pool the views could use: polars' own, and the BLAS/OpenMP pools numpy may use.
ONE_THREAD = dict.fromkeys(("POLARS_MAX_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"), "1")
# polars' engine for lazy queries: "auto" (the default) runs the before tree's group-by on the streaming engine.
IN_MEMORY = {"POLARS_ENGINE_AFFINITY": "in-memory"}
# How each tree's views are run: environment settings by name (none: polars' and numpy's defaults).
SETTINGS: dict[str, dict[str, str]] = {
    "default": {},
    "1thread": ONE_THREAD,
    "in-memory": IN_MEMORY,
    "in-memory-1thread": {**IN_MEMORY, **ONE_THREAD},
}
AFTER_SETTINGS = ("default", "1thread")

# Runs ``windscope`` from the tree in WINDSCOPE_TREE after checking that this tree is what Python imported.
_RUN_CLI = textwrap.dedent(
    """
    import os, sys
    tree = os.path.realpath(os.environ["WINDSCOPE_TREE"])
    import windscope
    imported = os.path.realpath(windscope.__file__)
    if not imported.startswith(tree + os.sep):
        sys.exit(f"imported {imported}, not the tree {tree}")
    from windscope.cli import main
    sys.argv = ["windscope", *sys.argv[1:]]
    main()
    """
)

# In the before tree: its own interval means of one flight's simulator truth (about five samples per interval),
# several times, with the samples they are means of.
_CAUSE = textwrap.dedent(
    """
    import json, os, sys
    from pathlib import Path
    import numpy as np, polars as pl
    import windscope
    from windscope.store.views import _TRUTH_COLUMNS, _Campaign, _interval_means, _truth
    assert os.path.realpath(windscope.__file__).startswith(os.path.realpath(os.environ["WINDSCOPE_TREE"]) + os.sep)
    truth_file, flight, t0, n, runs = sys.argv[1], sys.argv[2], *map(int, sys.argv[3:])
    period = 250_000_000
    names = list(_TRUTH_COLUMNS.values())
    campaign = _Campaign(name="", stations=(), mass=0.0, thrust_constant=0.0, test_flights=(), truth=Path(truth_file))
    truth = _truth(campaign, flight)
    k = (truth["utc_ns"].to_numpy() - t0 + period // 2) // period
    inside = (k >= 0) & (k < n)
    out = {"threads": pl.thread_pool_size(), "samples": int(inside.sum()), "runs": []}
    for _ in range(runs):
        means = _interval_means(truth, t0, period, n, names).collect().sort("k")
        out["runs"].append({"k": means["k"].to_list(), **{c: means[c].to_list() for c in names}})
    out["values"] = {c: truth[c].to_numpy()[inside].tolist() for c in names}
    out["bins"] = k[inside].tolist()
    print(json.dumps(out))
    """
)


def tree_of(revision: str, work: Path) -> Path:
    """``windscope/`` of a revision of this repository, extracted under ``work`` (once)."""
    commit = subprocess.run(
        ["git", "rev-parse", "--short", revision], cwd=REPOSITORY, check=True, capture_output=True, text=True
    ).stdout.strip()
    folder = work / f"tree-{commit}"
    if not (folder / "windscope").is_dir():
        folder.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(
            ["git", "archive", commit, "windscope"], cwd=REPOSITORY, check=True, capture_output=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return folder


def in_tree(tree: Path, code: str, *args: str, threads: dict[str, str] | None = None) -> str:
    """Run ``code`` in a fresh interpreter that imports windscope from ``tree``; its standard output."""
    env = {**os.environ, "PYTHONPATH": str(tree), "WINDSCOPE_TREE": str(tree)}
    for name in (*ONE_THREAD, *IN_MEMORY):
        env.pop(name, None)  # the defaults unless a setting asks otherwise
    env.update(threads or {})
    # In the tree's folder: ``python -c`` puts the working folder first on sys.path (this repository's would win).
    done = subprocess.run(
        [sys.executable, "-c", code, *args], cwd=tree, env=env, capture_output=True, text=True, check=False
    )
    if done.returncode:
        raise SystemExit(f"{tree}: {' '.join(args[:3])} failed:\n{done.stderr[-3000:]}")
    return done.stdout


def windscope(tree: Path, *args: str, threads: dict[str, str] | None = None) -> None:
    """The ``windscope`` command of ``tree``."""
    in_tree(tree, _RUN_CLI, *args, threads=threads)


@dataclass
class ColumnDifference:
    """How one column differs between two Parquet files (rows aligned by the export's fixed order)."""

    column: str
    differing: int
    null_mismatches: int = 0
    max_abs: float | None = None
    max_rel: float | None = None


@dataclass
class FileComparison:
    """One file of two exports: identical bytes, missing on one side, or how it differs."""

    path: str
    status: str  # identical, only before, only after, differs
    rows: tuple[int, int] | None = None
    columns_only: tuple[list[str], list[str]] | None = None
    columns: list[ColumnDifference] = field(default_factory=list)
    lines: str | None = None


def _column_difference(name: str, before: pa.ChunkedArray, after: pa.ChunkedArray) -> ColumnDifference | None:
    if before.equals(after):
        return None
    left, right = before.combine_chunks(), after.combine_chunks()
    null_mismatch = pc.xor(left.is_null(), right.is_null())
    null_mismatches = int(pc.sum(null_mismatch).as_py() or 0)
    if pa.types.is_floating(left.type) or pa.types.is_integer(left.type):
        a = left.to_numpy(zero_copy_only=False).astype(np.float64)
        b = right.to_numpy(zero_copy_only=False).astype(np.float64)
        both = ~(left.is_null().to_numpy(zero_copy_only=False) | right.is_null().to_numpy(zero_copy_only=False))
        a, b = a[both], b[both]
        unequal = a != b
        if pa.types.is_floating(left.type):
            unequal &= ~(np.isnan(a) & np.isnan(b))
        scale = np.maximum(np.abs(a), np.abs(b))
        gaps = np.abs(a - b)[unequal]
        relative = gaps / np.where(scale[unequal] > 0, scale[unequal], 1.0)
        return ColumnDifference(
            name,
            int(unequal.sum()) + null_mismatches,
            null_mismatches,
            float(gaps.max()) if gaps.size else 0.0,
            float(relative.max()) if relative.size else 0.0,
        )
    unequal_values = pc.fill_null(pc.not_equal(left, right), False)
    return ColumnDifference(name, int(pc.sum(unequal_values).as_py() or 0) + null_mismatches, null_mismatches)


def compare_files(before: Path, after: Path, relative: str) -> FileComparison:
    """Compare one file of two export folders."""
    a, b = before / relative, after / relative
    if not a.exists() or not b.exists():
        return FileComparison(relative, "only after" if not a.exists() else "only before")
    if a.read_bytes() == b.read_bytes():
        return FileComparison(relative, "identical")
    if relative.endswith(".parquet"):
        ta, tb = pq.read_table(a), pq.read_table(b)
        names_a, names_b = ta.schema.names, tb.schema.names
        result = FileComparison(
            relative,
            "differs",
            rows=(ta.num_rows, tb.num_rows),
            columns_only=(sorted(set(names_a) - set(names_b)), sorted(set(names_b) - set(names_a))),
        )
        if ta.num_rows == tb.num_rows:
            for name in (n for n in names_a if n in names_b):
                difference = _column_difference(name, ta[name], tb[name])
                if difference is not None:
                    result.columns.append(difference)
        if not result.columns and not any(result.columns_only) and ta.num_rows == tb.num_rows:
            same_schema = ta.schema.equals(tb.schema, check_metadata=True)
            result.lines = "same values; " + ("same schema, other encoding" if same_schema else "schema differs")
        return result
    lines_a, lines_b = a.read_text().splitlines(), b.read_text().splitlines()
    changed = [i for i in range(max(len(lines_a), len(lines_b))) if lines_a[i : i + 1] != lines_b[i : i + 1]]
    first = changed[0]
    shown = [(lines[first : first + 1] or [""])[0].strip()[:80] for lines in (lines_a, lines_b)]
    return FileComparison(
        relative,
        "differs",
        lines=f"{len(changed)} of {len(lines_a)}/{len(lines_b)} lines differ, first at line {first + 1}: "
        f"{shown[0]!r} vs {shown[1]!r}",
    )


def compare_exports(before: Path, after: Path) -> list[FileComparison]:
    """Every file of two export folders, compared."""
    files = sorted({p.relative_to(root).as_posix() for root in (before, after) for p in root.rglob("*") if p.is_file()})
    return [compare_files(before, after, relative) for relative in files]


def describe(comparisons: list[FileComparison]) -> list[str]:
    """Markdown lines for one pair of exports."""
    lines = []
    for c in comparisons:
        if c.status != "differs":
            lines.append(f"  - `{c.path}`: {c.status}")
            continue
        head = f"  - `{c.path}`: differs"
        if c.rows is not None:
            head += f" (rows {c.rows[0]:,} / {c.rows[1]:,}"
            if c.columns_only and any(c.columns_only):
                head += f"; only before: {c.columns_only[0]}, only after: {c.columns_only[1]}"
            head += ")"
        if c.lines:
            head += f": {c.lines}"
        lines.append(head)
        for d in c.columns:
            detail = f"    - `{d.column}`: {d.differing:,} values differ"
            if d.null_mismatches:
                detail += f" ({d.null_mismatches:,} null on one side only)"
            if d.max_rel is not None:
                detail += f", max abs {d.max_abs:.3g}, max rel {d.max_rel:.2g}"
            lines.append(detail)
    return lines


def _plain_sum(values: list[float]) -> float:
    total = -0.0
    for v in values:
        total += v
    return total


def _kahan_sum(values: list[float]) -> float:
    total, carry = -0.0, 0.0
    for v in values:
        y = v - carry
        t = total + y
        carry = (t - total) - y
        total = t
    return total


def cause(before_tree: Path, truth_file: Path, state: pa.Table, runs: int, threads: dict[str, str]) -> dict[str, Any]:
    """The before tree's interval means of one flight's simulator truth, ``runs`` times, against sums in row order.

    Each run's means are compared with the means of Kahan sums in row order (what the after tree takes) and of
    plain sums in row order; where a mean is neither, it is checked against plain sums split at one row into two
    partial sums then added (a group-by that summed its rows in two pieces).
    """
    flights = state.select(["campaign", "flight"]).group_by(["campaign", "flight"]).aggregate([])
    campaign, flight = flights["campaign"][0].as_py(), flights["flight"][0].as_py()
    rows = state.filter(pc.and_(pc.equal(state["campaign"], campaign), pc.equal(state["flight"], flight)))
    utc = rows["utc_ns"].to_numpy()
    arguments = (str(truth_file), flight, str(int(utc[0])), str(utc.size), str(runs))
    out = json.loads(in_tree(before_tree, _CAUSE, *arguments, threads=threads))
    bins = np.asarray(out["bins"])
    samples = {name: np.asarray(values) for name, values in out["values"].items()}
    report: dict[str, Any] = {"flight": f"{campaign}/{flight}", "threads": out["threads"], "samples": out["samples"]}
    report["runs"] = []
    for run in out["runs"]:
        k = np.asarray(run["k"])
        report["intervals"] = int(k.size)
        tally = {"means": 0, "not_kahan": 0, "not_plain": 0, "neither": 0, "split_plain": 0}
        for name, x in samples.items():
            for interval, mean in zip(k, run[name], strict=True):
                rows_of = x[bins == interval].tolist()
                kahan = _kahan_sum(rows_of) / len(rows_of) == mean
                plain = _plain_sum(rows_of) / len(rows_of) == mean
                tally["means"] += 1
                tally["not_kahan"] += not kahan
                tally["not_plain"] += not plain
                if not kahan and not plain:
                    tally["neither"] += 1
                    tally["split_plain"] += any(
                        (_plain_sum(rows_of[:j]) + _plain_sum(rows_of[j:])) / len(rows_of) == mean
                        for j in range(1, len(rows_of))
                    )
        report["runs"].append(tally)
    report["runs_identical"] = all(r == out["runs"][0] for r in out["runs"])
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", default="c360929", help="the tree before the change (default: c360929)")
    parser.add_argument("--after", default="HEAD", help="the tree after it (default: HEAD)")
    parser.add_argument("--campaign", type=Path, help="a simulated campaign folder (default: simulate seed 1)")
    parser.add_argument("--work", type=Path, help="keep trees, warehouses and exports here (default: a temp folder)")
    parser.add_argument("--runs", type=int, default=2, help="views runs per tree and thread setting (default 2)")
    parser.add_argument("--pipeline-only", action="store_true", help="only the whole pipeline of each tree")
    parser.add_argument("--json", type=Path, help="write the comparisons as JSON here too")
    args = parser.parse_args()
    scratch = None if args.work else tempfile.TemporaryDirectory()
    work = args.work or Path(scratch.name if scratch else "")
    work.mkdir(parents=True, exist_ok=True)
    try:
        report, lines = run(args, work.resolve())
    finally:
        if scratch is not None:
            scratch.cleanup()
    print("\n".join(lines))
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")


def view_pairs(runs: int) -> list[tuple[str, str, str]]:
    """(title, before export, after export) of the views-only comparisons."""
    reference = "views-after-default-1"
    pairs = [
        ("export code: before tree's export vs after tree's, same warehouse", "views-after-default-1-before-export",
         reference),
    ]  # fmt: skip
    for tree_name, settings in (("before", SETTINGS), ("after", AFTER_SETTINGS)):
        for setting in settings:
            pairs += [
                (f"views by the {tree_name} tree ({setting}): run 1 vs run {n}",
                 f"views-{tree_name}-{setting}-1", f"views-{tree_name}-{setting}-{n}")
                for n in range(2, runs + 1)
            ]  # fmt: skip
    pairs += [
        (f"views by the after tree: {setting} run {n} vs default run 1", f"views-after-{setting}-{n}", reference)
        for setting in AFTER_SETTINGS
        for n in range(1, runs + 1)
        if (setting, n) != ("default", 1)
    ]
    pairs += [
        (f"views: before tree ({setting}, run {n}) vs after tree (default)", f"views-before-{setting}-{n}", reference)
        for setting in SETTINGS
        for n in range(1, runs + 1)
    ]
    return pairs


def run(args: argparse.Namespace, work: Path) -> tuple[dict[str, Any], list[str]]:
    """Build every export and compare them; the JSON report and its markdown lines."""
    before, after = tree_of(args.before, work), tree_of(args.after, work)
    campaign = args.campaign.resolve() if args.campaign else work / "campaign"
    if not args.campaign and not (campaign / "campaign.toml").is_file():
        windscope(after, "simulate", str(campaign), "--seed", "1")
    warehouses = {}  # as ingested: every views run works on a copy, so every export's table versions are alike
    for name, tree in (("before", before), ("after", after)):
        warehouse = work / f"wh-{name}-ingested"
        shutil.rmtree(warehouse, ignore_errors=True)
        windscope(tree, "ingest", str(campaign), "--warehouse", str(warehouse))
        warehouses[name] = warehouse

    def views_and_export(label: str, tree: Path, source: Path, threads: dict[str, str] | None, exporter: Path) -> Path:
        warehouse, out = work / f"wh-{label}", work / f"ds-{label}"
        shutil.rmtree(warehouse, ignore_errors=True)
        shutil.copytree(source, warehouse)
        windscope(tree, "views", "--warehouse", str(warehouse), "--truth", str(campaign), threads=threads)
        shutil.rmtree(out, ignore_errors=True)
        windscope(exporter, "export", "--warehouse", str(warehouse), "--out", str(out))
        return out

    exports: dict[str, Path] = {}
    exports["pipeline-before"] = views_and_export("before", before, warehouses["before"], None, before)
    exports["pipeline-after"] = views_and_export("after", after, warehouses["after"], None, after)
    pairs = [("whole pipeline: before tree vs after tree", "pipeline-before", "pipeline-after")]
    exports["pipeline-before-in-memory"] = views_and_export(
        "before-in-memory", before, warehouses["before"], IN_MEMORY, before
    )
    pairs.append(
        ("whole pipeline: before tree (in-memory engine) vs after tree", "pipeline-before-in-memory", "pipeline-after")
    )
    for tree_name, tree, settings in (("before", before, tuple(SETTINGS)), ("after", after, AFTER_SETTINGS)):
        for setting in () if args.pipeline_only else settings:
            for number in range(1, args.runs + 1):
                label = f"views-{tree_name}-{setting}-{number}"
                exports[label] = views_and_export(label, tree, warehouses["after"], SETTINGS[setting], after)
    if not args.pipeline_only:
        old_export = work / "ds-views-after-default-1-before-export"
        shutil.rmtree(old_export, ignore_errors=True)
        windscope(before, "export", "--warehouse", str(work / "wh-views-after-default-1"), "--out", str(old_export))
        exports["views-after-default-1-before-export"] = old_export
        pairs += view_pairs(args.runs)
    report: dict[str, Any] = {"before": args.before, "after": args.after, "campaign": str(campaign), "pairs": []}
    lines = [f"Before: `{args.before}` ({before.name}), after: `{args.after}` ({after.name}); campaign {campaign}."]
    for title, a, b in pairs:
        comparisons = compare_exports(exports[a], exports[b])
        same = sum(c.status == "identical" for c in comparisons)
        lines.append(f"- {title}: {same} of {len(comparisons)} files byte-identical")
        lines += describe([c for c in comparisons if c.status != "identical"])
        report["pairs"].append({"title": title, "before": a, "after": b, "files": [asdict(c) for c in comparisons]})
    if args.pipeline_only:
        return report, lines
    state = pq.read_table(exports["views-after-default-1"] / "data" / "state.parquet")
    for setting, environment in SETTINGS.items():
        found = cause(before, campaign / "truth" / "wind.parquet", state, max(args.runs, 3), environment)
        report.setdefault("cause", {})[setting] = found
        runs = "; ".join(
            f"run {i + 1}: {r['not_kahan']} not Kahan, {r['not_plain']} not plain, {r['neither']} neither "
            f"({r['split_plain']} of them a plain sum in two pieces)"
            for i, r in enumerate(found["runs"])
        )
        lines.append(
            f"- cause ({setting}, polars pool {found['threads']}): the before tree's `_interval_means` of "
            f"{found['flight']}'s truth ({found['samples']:,} samples, {found['intervals']:,} intervals x 9 columns "
            f"= {found['runs'][0]['means']:,} means) against row-order sums: {runs}; runs identical to each other: "
            f"{found['runs_identical']}"
        )
    return report, lines


if __name__ == "__main__":
    main()
