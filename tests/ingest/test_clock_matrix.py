"""The time base on vehicles, sensors and patterns it was not tuned to: accurate where the signal is strong,
honest where it is weak.

The fast part (in ``make test``) flies three vehicle presets, one seed, a circle (strong signal) and a steady
hover (weak); the slow part (``pytest -m slow``) flies 10 seeds x 3 vehicles x 5 patterns of 5 minutes, with the
sensor presets cycling by seed.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from windscope.ingest.timebase import sync_campaign
from windscope.schemas.manifest import load_campaign
from windscope.sim.campaign import simulate_campaign
from windscope.sim.clockcheck import ClockCheck, check_clocks
from windscope.sim.matrix import MATRIX_PATTERNS, matrix_config

VEHICLES = ("light", "soft", "heavy")
SENSORS = ("thesis", "slow", "fast")
MATCHED = ("pixhawk", "rpm")


def _checks(root: Path) -> list[ClockCheck]:
    return check_clocks(root, sync_campaign(load_campaign(root)))


def _assert_honest(checks: list[ClockCheck]) -> None:
    for c in checks:
        where = f"{c.flight} {c.device} ({c.method}, {c.verdict})"
        assert not c.impossible_drift, f"{where}: drift {c.drift_ppm:+.0f} ppm applied"
        if abs(c.offset_error_s) > 0.1:
            assert c.warned, f"{where}: {c.offset_error_s * 1000:.0f} ms off without a warning"


def _overconfident(checks: list[ClockCheck]) -> list[str]:
    """Clocks that claim 5 ms or better and are more than 10 ms off (issue 11's target: none)."""
    return [
        f"{c.flight} {c.device} ({c.method}, {c.verdict}): {c.offset_error_s * 1000:.1f} ms off, "
        f"claims {c.uncertainty_s * 1000:.1f} ms"
        for c in checks
        if c.uncertainty_s <= 0.005 and abs(c.offset_error_s) > 0.010
    ]


@pytest.fixture(scope="module")
def short_matrix(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[ClockCheck]]:
    out = {}
    for vehicle in VEHICLES:
        root = tmp_path_factory.mktemp(vehicle) / "campaign"
        simulate_campaign(root, matrix_config(1, vehicle, minutes=2.0, patterns=("circle", "steady")))
        out[vehicle] = _checks(root)
    return out


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_a_circle_is_matched_to_milliseconds(short_matrix: dict[str, list[ClockCheck]], vehicle: str) -> None:
    circle = [c for c in short_matrix[vehicle] if c.flight.endswith("_f1") and c.device in MATCHED]
    assert {c.device for c in circle} == set(MATCHED)
    for c in circle:
        assert c.verdict in ("ok", "rejected-drift"), f"{c.device}: {c.verdict}"
        assert abs(c.offset_error_s) < 0.010, f"{c.device}: {c.offset_error_s * 1000:.1f} ms off"
        assert c.uncertainty_s < 0.020 and c.covered  # a 2-minute flight tells the drift poorly: its lever stays


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_every_clock_is_honest(short_matrix: dict[str, list[ClockCheck]], vehicle: str) -> None:
    checks = short_matrix[vehicle]
    _assert_honest(checks)
    assert _overconfident(checks) == []
    for c in checks:  # a clock is either within its 3 sigma or comes with a warning
        assert abs(c.offset_error_s) <= 3 * c.uncertainty_s or c.warned, f"{c.flight} {c.device}"


@pytest.fixture(scope="module")
def full_matrix(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, int], list[ClockCheck]]:
    """10 seeds x 3 vehicles x 5 patterns of 5 minutes, the sensor presets cycling by seed."""
    out = {}
    for vehicle in VEHICLES:
        for seed in range(1, 11):
            root = tmp_path_factory.mktemp(f"{vehicle}-{seed}") / "campaign"
            simulate_campaign(root, matrix_config(seed, vehicle, SENSORS[(seed - 1) % 3], minutes=5.0))
            out[vehicle, seed] = _checks(root)
    return out


@pytest.mark.slow
def test_matrix_of_ten_seeds_and_three_vehicles_is_honest(
    full_matrix: dict[tuple[str, int], list[ClockCheck]],
) -> None:
    checks = [c for found in full_matrix.values() for c in found]
    _assert_honest(checks)
    for (vehicle, seed), found in full_matrix.items():
        strong = [c for c in found if c.device in MATCHED and c.flight.endswith(("_f2", "_f3", "_f4"))]
        assert all(c.verdict in ("ok", "rejected-drift") for c in strong), f"{vehicle} seed {seed}"
    covered = sum(c.covered for c in checks) / len(checks)
    assert covered >= 0.9, f"2 sigma covers {covered:.0%} of {len(checks)} clocks"
    assert len({c.flight for c in checks}) == len(MATRIX_PATTERNS)


@pytest.mark.slow
def test_matrix_clocks_that_claim_5_ms_are_within_10_ms(full_matrix: dict[tuple[str, int], list[ClockCheck]]) -> None:
    assert _overconfident([c for found in full_matrix.values() for c in found]) == []
