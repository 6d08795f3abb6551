"""Wind observers' uncertainty checked against the truth: coverage of the simulator's true wind on the test flights.

Every model learns from the reference station and is calibrated on its validation residuals against that station
(windscope.models.uncertainty); the truth is used here to score only. For each simulated campaign (the default
campaign with simulator seeds 1, 2, 3 and, with seed 1, another vehicle) and each model kind, the study trains the
model, evaluates it and reads from ``metrics.json`` how often the true wind at the drone lies within 1 and 2 sigma
of the estimate on the complete test flights (a calibrated normal sigma: 68.3 % and 95.4 %), beside the same
against the station, the variant with the station-to-drone discrepancy removed, and the conditioner chosen.

Target (issue: "near 95 %"): the 2-sigma coverage of the true wind on the test flights within 92.5-97.5 % for
every campaign and model kind.

Usage: ``.venv/bin/python benchmarks/bench_uncertainty.py [--epochs N] [--models gru,constant_drag,gpr,polynomial]
[--campaigns 1:thesis,2:thesis,3:thesis,1:heavy] [--cache DIR] [--quick]``. ``--cache DIR`` keeps the simulated,
ingested and viewed campaigns (DIR/seed<N>_<vehicle>/) for the next run; models go to a temporary folder and no
predictions are written. ``--quick``: the quick campaign (seed 1), 2 epochs, targets not judged.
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

TWO_SIGMA = 95.45
NEAR = 2.5  # percentage points either side of 95.45 %
MODELS: dict[str, dict[str, Any]] = {
    "gru": {"kind": "gru", "scope": "hybrid"},
    "constant_drag": {"kind": "constant_drag", "scope": "drag_airspeed"},
    "gpr": {"kind": "gpr", "scope": "hybrid"},
    "polynomial": {"kind": "polynomial", "scope": "drag_airspeed"},
}
LABELS = {
    "gru": "hybrid GRU, rotor speeds",
    "constant_drag": "constant drag, S C_D = 1 m^2",
    "gpr": "hybrid GPR, rotor speeds",
    "polynomial": "polynomial drag->airspeed",
}
DEFAULT_CAMPAIGNS = "1:thesis,2:thesis,3:thesis,1:heavy"


def _warehouse(root: Path, seed: int, vehicle: str, quick: bool) -> Path:
    """The campaign simulated, ingested and viewed with truth under ``root`` (reused when already there)."""
    folder = root / (f"quick_seed{seed}" if quick else f"seed{seed}_{vehicle}")
    warehouse = folder / "warehouse"
    if (warehouse / "tables" / "examples").is_dir():
        return warehouse
    config = load_config(None, quick=quick, seed=seed, vehicle=None if vehicle == "thesis" else vehicle)
    print(f"simulating {folder.name}, ingesting, views with truth...", flush=True)
    simulate_campaign(folder / "campaign", config)
    ingest([folder / "campaign"], str(warehouse))
    materialise_views(str(warehouse), cells=40 if quick else 300, truth_dirs={config.campaign: folder / "campaign"})
    return warehouse


def _percent(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, help="GRU training epochs (default 50; --quick 2)")
    parser.add_argument("--models", default=",".join(MODELS), help=f"comma-separated, of {', '.join(MODELS)}")
    parser.add_argument("--campaigns", default=DEFAULT_CAMPAIGNS, help="comma-separated seed:vehicle")
    parser.add_argument("--cache", type=Path, help="keep the prepared campaigns here for the next run")
    args = parse_arguments(parser, repeats=1, quick_repeats=1)
    epochs = args.epochs or (2 if args.quick else 50)
    kinds = [k for k in args.models.split(",") if k]
    campaigns = (
        [(1, "thesis")] if args.quick else [(int(s), v) for s, v in (c.split(":") for c in args.campaigns.split(","))]
    )
    load_at_start = load_average()
    results: dict[tuple[str, str], dict[str, Any]] = {}
    seconds: dict[tuple[str, str], float] = {}
    with tempfile.TemporaryDirectory() as scratch_name:
        scratch = Path(scratch_name)
        root = args.cache or scratch
        for seed, vehicle in campaigns:
            warehouse = _warehouse(root, seed, vehicle, args.quick)
            name = f"seed {seed}, {vehicle}"
            for kind in kinds:
                config = ModelConfig(**MODELS[kind], **({"epochs": epochs} if kind == "gru" else {}))
                print(f"{name}: training and evaluating {config.id}...", flush=True)
                started = time.perf_counter()
                model = train_model(warehouse, config, out=scratch / "models" / f"{seed}_{vehicle}_{config.id}")
                assert model.directory is not None  # saved
                results[name, kind] = evaluate(warehouse, model.directory, report=False, predictions=False).metrics
                seconds[name, kind] = time.perf_counter() - started
    rows = [
        "| campaign | model | conditioner | test vs truth: RMSE (m/s) | mean sigma (m/s) | within 1 sigma (%) | "
        "within 2 sigma (%) | 2 sigma, discrepancy removed (%) | test vs station: within 1 / 2 sigma (%) | "
        "validation vs station: within 2 sigma (%) | per test flight vs truth, within 2 sigma (%) | s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    figures: list[Figure] = []
    for (name, kind), metrics in results.items():
        truth = metrics["splits"]["test"]["truth"]
        station = metrics["splits"]["test"]["reference"]
        validation = metrics["splits"]["validation"]["reference"]
        calibration = metrics["uncertainty"]["calibration"] or {}
        flights = ", ".join(
            f"{split[5:]} {_percent(by['truth']['coverage_2sigma'])}"
            for split, by in metrics["splits"].items()
            if split.startswith("test/")
        )
        rows.append(
            f"| {name} | {LABELS[kind]} | {calibration.get('conditioner', 'none (no calibration)')} | "
            f"{truth['rmse']:.3f} | {truth['std_mean']:.3f} | {_percent(truth['coverage_1sigma'])} | "
            f"{_percent(truth['coverage_2sigma'])} | {_percent(truth['coverage_2sigma_discrepancy_removed'])} | "
            f"{_percent(station['coverage_1sigma'])} / {_percent(station['coverage_2sigma'])} | "
            f"{_percent(validation['coverage_2sigma'])} | {flights} | {seconds[name, kind]:.0f} |"
        )
        covered = 100 * float(truth["coverage_2sigma"])
        figures.append(
            judged(
                f"{LABELS[kind]}, {name}: test flights, true wind within 2 sigma, distance from 95.45 %",
                abs(covered - TWO_SIGMA),
                "points",
                op="<=",
                target=NEAR,
                quick=args.quick,
            )
        )
    details = "\n".join(
        [
            f"GRU epochs {epochs} (thesis settings otherwise); GPR and baselines as `windscope train` defaults. Sigma "
            "calibrated at training on the validation residuals against the reference station; coverage pooled "
            "over both horizontal axes of the test samples (complete, unrotated test flights).",
            "",
            *rows,
            "",
            "Command: `.venv/bin/python benchmarks/bench_uncertainty.py"
            + (f" --epochs {epochs}" if args.epochs else "")
            + (f" --models {args.models}" if args.models != ",".join(MODELS) else "")
            + (f" --campaigns {args.campaigns}" if args.campaigns != DEFAULT_CAMPAIGNS else "")
            + (" --quick" if args.quick else "")
            + "`",
        ]
    )
    publish(args, "Wind uncertainty: coverage of the true wind", figures, details, load_at_start)


if __name__ == "__main__":
    main()
