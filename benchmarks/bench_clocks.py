"""Clock estimates against the simulator's truth: accuracy, honesty of the reported sigma, and sync time.

Targets (issue 11): on the default campaign, seeds 1-10, every clock of flights of 5 minutes or more within 10 ms
and 10 ppm; on the varied vehicles (``windscope.sim.matrix``: the light, soft, heavy and hex presets, one flight
per pattern including figure-eights and a steady hover, sensor presets cycling thesis/slow/fast by seed), every
clock whose reported uncertainty is <= 5 ms within 10 ms; no clock error above 100 ms without a warning; no drift
outside +-200 ppm applied; coverage of the reported 2 sigma >= 90 %; sync of the default campaign under 10 s.

Usage: ``.venv/bin/python benchmarks/bench_clocks.py [--quick] [--seeds N] [--default-seeds N] [--keep DIR]``.
``--quick``: the quick campaign and two seeds of 2-minute matrix flights. Campaigns are simulated into a scratch
folder (or ``--keep DIR``, reused when already there), so the full run takes several minutes of simulation.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

from common import Figure, judged, load_average, parse_arguments, publish

from windscope.ingest.timebase import sync_campaign
from windscope.schemas.manifest import load_campaign
from windscope.sim.campaign import simulate_campaign
from windscope.sim.clockcheck import ClockCheck, check_clocks
from windscope.sim.config import SimConfig, default_config, quick_config
from windscope.sim.matrix import matrix_config

VEHICLES = ("light", "soft", "heavy", "hex")
SENSORS = ("thesis", "slow", "fast")
LONG_FLIGHT_S = 300.0
MATCHED = ("pixhawk", "rpm")  # the clocks the physics match sets; the others are their own device time


def _campaign(folder: Path, config: SimConfig) -> Path:
    if not (folder / "campaign.toml").exists():
        simulate_campaign(folder, config)
    return folder


def _synced(root: Path) -> tuple[list[ClockCheck], float, float]:
    """The campaign's clocks against the truth, with the sync's wall and CPU seconds (read + align)."""
    started, cpu_started = time.perf_counter(), time.process_time()
    estimates = sync_campaign(load_campaign(root))
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu_started
    return check_clocks(root, estimates), wall, cpu


def _share(checks: Sequence[ClockCheck]) -> float:
    return 100.0 * sum(c.covered for c in checks) / len(checks) if checks else 100.0


def _worst_ms(checks: Sequence[ClockCheck]) -> float:
    return max((abs(c.offset_error_s) * 1000 for c in checks), default=0.0)


def _coverage_table(checks: Sequence[ClockCheck]) -> str:
    groups: dict[tuple[str, str, str], list[ClockCheck]] = defaultdict(list)
    for c in checks:
        groups[(c.device, c.method, c.verdict)].append(c)
    lines = [
        "| device | method | verdict | clocks | 2 sigma covers | median sigma ms | worst error ms |",
        "|---|---|---|---|---|---|---|",
    ]
    for (device, method, verdict), group in sorted(groups.items()):
        sigmas = sorted(c.uncertainty_s * 1000 for c in group)
        lines.append(
            f"| {device} | {method} | {verdict} | {len(group)} | {_share(group):.0f} % | "
            f"{sigmas[len(sigmas) // 2]:.2f} | {_worst_ms(group):.1f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=None, help="seeds per vehicle of the matrix (10; --quick 2)")
    parser.add_argument("--default-seeds", type=int, default=None, help="seeds of the default campaign (10)")
    parser.add_argument("--keep", type=Path, default=None, help="folder to keep (and reuse) the campaigns in")
    args = parse_arguments(parser, repeats=1, quick_repeats=1)
    load_at_start = load_average()
    seeds = args.seeds or (2 if args.quick else 10)
    default_seeds = args.default_seeds or (1 if args.quick else 10)
    minutes = 2.0 if args.quick else 5.0
    with tempfile.TemporaryDirectory() as scratch:
        base = args.keep or Path(scratch)
        default_checks: list[ClockCheck] = []
        sync_seconds: list[float] = []
        sync_cpu_seconds: list[float] = []
        sync_loads: list[str] = []
        worst_per_seed: list[float] = []
        for seed in range(1, default_seeds + 1):
            config = quick_config(seed) if args.quick else default_config(seed)
            name = "quick" if args.quick else "default"
            print(f"{name} campaign, seed {seed}", file=sys.stderr)
            folder = _campaign(base / f"{name}-seed{seed}", config)
            sync_loads.append(load_average().split(" / ")[0])
            checks, seconds, cpu_seconds = _synced(folder)
            default_checks += checks
            sync_seconds.append(seconds)
            sync_cpu_seconds.append(cpu_seconds)
            worst_per_seed.append(_worst_ms([c for c in checks if c.airborne_s >= LONG_FLIGHT_S or args.quick]))
        matrix_checks: list[ClockCheck] = []
        for vehicle in VEHICLES:
            for seed in range(1, seeds + 1):
                sensors = SENSORS[(seed - 1) % len(SENSORS)]
                print(f"matrix {vehicle} {sensors}, seed {seed}", file=sys.stderr)
                folder = base / f"matrix-{vehicle}-{sensors}-{minutes:g}min-seed{seed}"
                checks, _, _ = _synced(_campaign(folder, matrix_config(seed, vehicle, sensors, minutes=minutes)))
                matrix_checks += checks
    campaign = "quick campaign" if args.quick else "default campaign"
    long_default = [c for c in default_checks if c.airborne_s >= LONG_FLIGHT_S or args.quick]
    everything = default_checks + matrix_checks
    sharp = [c for c in matrix_checks if c.uncertainty_s <= 0.005]
    unwarned = [c for c in everything if abs(c.offset_error_s) > 0.1 and not c.warned]
    matched = [c for c in everything if c.device in MATCHED]
    figures: list[Figure] = [
        judged(
            f"{campaign}, seeds 1-{default_seeds}: worst offset error, flights >= 5 min",
            _worst_ms(long_default),
            "ms",
            op="<=",
            target=10.0,
            quick=args.quick,
        ),
        judged(
            f"{campaign}, seeds 1-{default_seeds}: worst drift error, flights >= 5 min",
            max((abs(c.drift_error_ppm) for c in long_default), default=0.0),
            "ppm",
            op="<=",
            target=10.0,
            quick=args.quick,
        ),
        judged(
            f"varied vehicles ({seeds} seeds x {len(VEHICLES)} vehicles): worst error of clocks with sigma <= 5 ms",
            _worst_ms(sharp),
            "ms",
            op="<=",
            target=10.0,
            quick=args.quick,
        ),
        judged(
            "clock errors above 100 ms without a warning (all campaigns)", float(len(unwarned)), "", op="<=", target=0
        ),
        judged(
            "applied drifts outside +-200 ppm (all campaigns)",
            float(sum(c.impossible_drift for c in everything)),
            "",
            op="<=",
            target=0,
        ),
        judged("2 sigma coverage, all clocks", _share(everything), "%", op=">=", target=90.0),
        judged(
            "2 sigma coverage, matched clocks (flight controller, RPM logger)",
            _share(matched),
            "%",
            op=">=",
            target=90.0,
        ),
        judged(f"sync of the {campaign} (seed 1), wall", sync_seconds[0], "s", op="<", target=10.0, quick=args.quick),
        judged(
            f"sync of the {campaign} (seed 1), CPU", sync_cpu_seconds[0], "s", op="<", target=10.0, quick=args.quick
        ),
    ]
    verdicts: dict[str, int] = defaultdict(int)
    for c in matrix_checks:
        if c.device in MATCHED:
            verdicts[c.verdict] += 1
    details = "\n".join(
        [
            f"- Clocks: {len(default_checks)} on the {campaign} ({default_seeds} seeds), {len(matrix_checks)} on the "
            f"matrix ({len(VEHICLES)} vehicles x {seeds} seeds x 5 patterns of {minutes:g} min; sensors thesis/slow/"
            "fast by seed).",
            f"- Matrix verdicts of matched clocks: {dict(sorted(verdicts.items()))}.",
            f"- Worst offset error per seed of the {campaign} (flights >= 5 min): "
            f"{', '.join(f'{w:.1f}' for w in worst_per_seed)} ms.",
            f"- Sync of the {campaign} per seed (read + align, one process), wall / CPU s at the 1-minute load: "
            + ", ".join(
                f"{w:.1f} / {c:.1f} ({load})"
                for w, c, load in zip(sync_seconds, sync_cpu_seconds, sync_loads, strict=True)
            )
            + ".",
            "",
            f"Coverage per device, method and verdict, {campaign}:",
            "",
            _coverage_table(default_checks),
            "",
            "Coverage per device, method and verdict, varied vehicles:",
            "",
            _coverage_table(matrix_checks),
            "",
            f"- Command: `.venv/bin/python benchmarks/bench_clocks.py {' '.join(sys.argv[1:])}`.",
        ]
    )
    publish(args, "Clock estimates against the truth", figures, details, load_at_start)


if __name__ == "__main__":
    main()
