"""Wind observers' accuracy on the default simulated campaign against the true wind at the drone (issue 13 targets).

Targets (complete test flights, RMSE against the simulator's true wind): the hybrid GRU with rotor speeds at least
30 % below both physics baselines (goal: half the constant-drag error) and below the best station used as if it
were at the drone; the thesis' orderings: hybrid < pure ML, with rotor speeds <= without, rotated+reduced training
beats unrotated on the rotated validation set (against the station, as the thesis scores it). Also: which training
target (station, convection, stations-weighted) trains the observer closest to the truth. The truth is used here to
score only; every model learns from the ground stations.

Usage: ``.venv/bin/python benchmarks/bench_accuracy.py [--warehouse WH] [--epochs N] [--quick]`` (default: simulate
the default campaign, seed 1, or with ``--quick`` the quick one, ingest it and build its views with truth in a
temporary warehouse first. ``--warehouse`` must have views with truth; it is read, never changed: model folders go
to a temporary folder and no predictions are written). Each model is trained with the thesis' settings (50 epochs,
Adam 1e-3 x0.2 every 10, batch 30, seed 0) and scored by ``windscope.models.evaluate``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

from common import Figure, judged, load_average, parse_arguments, publish

from windscope.models.config import ModelConfig
from windscope.models.evaluate import evaluate
from windscope.models.training import train_model
from windscope.sim.campaign import simulate_campaign
from windscope.sim.config import load_config
from windscope.store.ingest import ingest
from windscope.views import materialise_views

BASELINE_RATIO_TARGET = 0.7  # at least 30 % below
CONSTANT_DRAG_GOAL = 0.5
# (label, config values): the observer of the targets first, then what it is compared with.
RUNS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("hybrid GRU, rotor speeds (target: station)", {"kind": "gru", "scope": "hybrid"}),
    ("constant drag, S C_D = 1 m^2", {"kind": "constant_drag", "scope": "drag_airspeed"}),
    ("constant drag, S C_D fitted", {"kind": "constant_drag", "scope": "drag_airspeed", "drag_area": None}),
    ("polynomial drag->airspeed", {"kind": "polynomial", "scope": "drag_airspeed"}),
    ("hybrid GRU, no rotor speeds", {"kind": "gru", "scope": "hybrid", "rpm": False}),
    ("pure-ML GRU, rotor speeds", {"kind": "gru", "scope": "pure"}),
    ("hybrid GRU, unrotated, unreduced", {"kind": "gru", "scope": "hybrid", "rotations": 1, "cells": 0}),
    ("hybrid GRU, target: convection", {"kind": "gru", "scope": "hybrid", "target": "convection"}),
    ("hybrid GRU, target: stations-weighted", {"kind": "gru", "scope": "hybrid", "target": "stations-weighted"}),
)


# The rotor-speed study (--rpm-study): with and without rotor speeds, in the hybrid scope (rotor drag with its
# vertical axis and the four rotor speeds, against the quasi-static drag) and in drag->windspeed (the drag's source
# alone: no rotor-speed inputs), each over the network seeds 1-3.
RPM_STUDY: tuple[tuple[str, dict[str, Any]], ...] = (
    ("hybrid, rotor speeds", {"kind": "gru", "scope": "hybrid"}),
    ("hybrid, no rotor speeds", {"kind": "gru", "scope": "hybrid", "rpm": False}),
    ("drag->windspeed, rotor drag", {"kind": "gru", "scope": "drag_windspeed"}),
    ("drag->windspeed, quasi-static drag", {"kind": "gru", "scope": "drag_windspeed", "rpm": False}),
)
RPM_STUDY_SEEDS = (1, 2, 3)


def _rmse(metrics: dict[str, Any], split: str, against: str) -> float:
    return float(metrics["splits"][split][against]["rmse"])


def _rpm_study(args: argparse.Namespace, warehouse: Path, scratch: Path, epochs: int) -> None:
    """Train and score every RPM_STUDY config for every seed; publish one row per model and the ratios."""
    load_at_start = load_average()
    scores: dict[tuple[str, int], dict[str, Any]] = {}
    for seed in RPM_STUDY_SEEDS:
        for label, values in RPM_STUDY:
            config = ModelConfig(**values, epochs=epochs, seed=seed)
            print(f"seed {seed}: training and evaluating {config.id} ({label})...", flush=True)
            model = train_model(warehouse, config, out=scratch / "models" / f"{config.id}_seed{seed}")
            assert model.directory is not None  # saved
            scores[label, seed] = evaluate(warehouse, model.directory, report=False, predictions=False).metrics
    rows = [
        "| model | seed | validation vs station | validation vs truth | test vs station | test vs truth | per test "
        "flight vs truth |",
        "|---|---|---|---|---|---|---|",
    ]
    for (label, seed), metrics in scores.items():
        flights = ", ".join(
            f"{split[5:]} {by['truth']['rmse']:.3f}" for split, by in metrics["splits"].items() if "/" in split
        )
        rows.append(
            f"| {label} | {seed} | {_rmse(metrics, 'validation', 'reference'):.3f} | "
            f"{_rmse(metrics, 'validation', 'truth'):.3f} | {_rmse(metrics, 'test', 'reference'):.3f} | "
            f"{_rmse(metrics, 'test', 'truth'):.3f} | {flights} |"
        )
    figures: list[Figure] = []
    for with_rpm, without in ((RPM_STUDY[0][0], RPM_STUDY[1][0]), (RPM_STUDY[2][0], RPM_STUDY[3][0])):
        for split, against in (("test", "truth"), ("validation", "reference"), ("validation", "truth")):
            ratios = [
                _rmse(scores[with_rpm, s], split, against) / _rmse(scores[without, s], split, against)
                for s in RPM_STUDY_SEEDS
            ]
            figures.append(
                judged(
                    f"{with_rpm} / {without}, {split} vs {against}, mean of seeds {RPM_STUDY_SEEDS}",
                    sum(ratios) / len(ratios),
                    "x",
                )
            )
            rows.append(
                f"\n{with_rpm} / {without}, {split} vs {against} per seed: " + ", ".join(f"{r:.3f}" for r in ratios)
            )
    details = "\n".join(
        [
            f"Epochs {epochs}, network seeds {RPM_STUDY_SEEDS}, rotated+reduced training set of the views.",
            "",
            *rows,
            "",
            "Command: `.venv/bin/python benchmarks/bench_accuracy.py --rpm-study"
            + (f" --epochs {epochs}" if args.epochs else "")
            + (f" --warehouse {args.warehouse}" if args.warehouse else "")
            + "`",
        ]
    )
    publish(args, "With and without rotor speeds over seeds", figures, details, load_at_start)


def _warehouse(args: argparse.Namespace, scratch: Path) -> Path:
    if args.warehouse is not None:
        return Path(args.warehouse)
    campaign = scratch / "campaign"
    print(f"simulating the {'quick' if args.quick else 'default'} campaign (seed 1)...", flush=True)
    simulate_campaign(campaign, load_config(None, quick=args.quick, seed=1))
    print("ingesting and building views with truth...", flush=True)
    warehouse = scratch / "warehouse"
    ingest([campaign], str(warehouse))
    name = "quick-sim" if args.quick else "thesis-sim"
    materialise_views(str(warehouse), cells=40 if args.quick else 300, truth_dirs={name: campaign})
    return warehouse


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--warehouse", type=Path, help="a warehouse with views (with truth) of the default campaign")
    parser.add_argument("--epochs", type=int, help="network training epochs (default 50; --quick 2)")
    parser.add_argument(
        "--rpm-study",
        action="store_true",
        help="only the rotor-speed study: with/without rotor speeds, hybrid and drag->windspeed, seeds 1-3",
    )
    args = parse_arguments(parser, repeats=1, quick_repeats=1)
    epochs = args.epochs or (2 if args.quick else 50)
    if args.rpm_study:
        with tempfile.TemporaryDirectory() as scratch_name:
            _rpm_study(args, _warehouse(args, Path(scratch_name)), Path(scratch_name), epochs)
        return
    results: dict[str, dict[str, Any]] = {}
    seconds: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as scratch_name:
        scratch = Path(scratch_name)
        warehouse = _warehouse(args, scratch)
        load_at_start = load_average()
        for label, values in RUNS:
            config = ModelConfig(**values, **({} if values["kind"] != "gru" else {"epochs": epochs}))
            print(f"training and evaluating {config.id} ({label})...", flush=True)
            started = time.perf_counter()
            model = train_model(warehouse, config, out=scratch / "models" / config.id)
            assert model.directory is not None  # saved
            summary = evaluate(warehouse, model.directory, report=False, predictions=False)
            seconds[label] = time.perf_counter() - started
            results[label] = summary.metrics
    gru = results[RUNS[0][0]]
    truth = _rmse(gru, "test", "truth")
    constant, polynomial = _rmse(results[RUNS[1][0]], "test", "truth"), _rmse(results[RUNS[3][0]], "test", "truth")
    floor = gru["floor"]
    best = floor["best_station"]
    station = floor["test"][f"station:{best}"]["truth"]["rmse"]
    q = args.quick
    figures: list[Figure] = [
        judged("hybrid GRU with rotor speeds, test flights: RMSE vs truth", truth, "m/s"),
        judged(
            "... / constant drag (S C_D = 1 m^2), both vs truth",
            truth / constant,
            "x",
            op="<=",
            target=BASELINE_RATIO_TARGET,
            quick=q,
        ),
        judged(
            "... / polynomial baseline, both vs truth",
            truth / polynomial,
            "x",
            op="<=",
            target=BASELINE_RATIO_TARGET,
            quick=q,
        ),
        judged(
            f"... / best station ({best}) as the wind at the drone, vs truth",
            truth / station,
            "x",
            op="<",
            target=1.0,
            quick=q,
        ),
        judged(
            "ordering: hybrid / pure ML, test vs truth",
            truth / _rmse(results["pure-ML GRU, rotor speeds"], "test", "truth"),
            "x",
            op="<",
            target=1.0,
            quick=q,
        ),
        judged(
            "ordering: with rotor speeds / without, test vs truth",
            truth / _rmse(results["hybrid GRU, no rotor speeds"], "test", "truth"),
            "x",
            op="<=",
            target=1.0,
            quick=q,
        ),
        judged(
            "ordering: rotated+reduced / unrotated, rotated validation set vs station",
            _rmse(gru, "validation", "reference")
            / _rmse(results["hybrid GRU, unrotated, unreduced"], "validation", "reference"),
            "x",
            op="<",
            target=1.0,
            quick=q,
        ),
    ]
    targets = {label: _rmse(results[label], "test", "truth") for label in (RUNS[0][0], RUNS[7][0], RUNS[8][0])}
    closest = min(targets, key=lambda k: targets[k])
    goal = CONSTANT_DRAG_GOAL * constant
    rows = [
        "| model | id | validation vs station | validation vs truth | test vs station | test vs truth | test NRMSE "
        "vs truth | per test flight vs truth | train + evaluate (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, metrics in results.items():
        flights = ", ".join(
            f"{split[5:]} {by['truth']['rmse']:.3f}" for split, by in metrics["splits"].items() if "/" in split
        )
        rows.append(
            f"| {label} | `{metrics['model']}` | {_rmse(metrics, 'validation', 'reference'):.3f} | "
            f"{_rmse(metrics, 'validation', 'truth'):.3f} | {_rmse(metrics, 'test', 'reference'):.3f} | "
            f"{_rmse(metrics, 'test', 'truth'):.3f} | {100 * metrics['splits']['test']['truth']['nrmse']:.1f} % | "
            f"{flights} | {seconds[label]:.0f} |"
        )
    floors = [
        f"- {name} as the wind at the drone, test samples: {by['truth']['rmse']:.3f} m/s vs truth"
        for name, by in floor["test"].items()
        if "truth" in by
    ]
    floors += [
        f"- stations {name}, every airborne row where both report: {e['rmse']:.3f} m/s"
        for name, e in (floor.get("stations") or {}).items()
    ]
    details = "\n".join(
        [
            f"Epochs {epochs}; RMSE in m/s over both horizontal axes. Goal for the GRU: half the constant-drag "
            f"error ({CONSTANT_DRAG_GOAL * constant:.3f} m/s): {'met' if truth <= goal else 'missed'}.",
            f"Training target closest to the truth: {closest} ({targets[closest]:.3f} m/s; "
            + ", ".join(f"{k}: {v:.3f}" for k, v in targets.items())
            + ").",
            "",
            *rows,
            "",
            "Floors (the same test samples):",
            *floors,
            "",
            "Command: `.venv/bin/python benchmarks/bench_accuracy.py"
            + (" --quick" if q else "")
            + (f" --warehouse {args.warehouse}" if args.warehouse else "")
            + "`",
        ]
    )
    publish(args, "Observer accuracy against the true wind", figures, details, load_at_start)


if __name__ == "__main__":
    main()
