"""The uncertainty model's mechanics on synthetic residuals whose answer is known."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from windscope.models.uncertainty import (
    COVERAGE_LEVELS,
    MIN_WIND_FRACTION,
    Calibration,
    CalibrationError,
    Discrepancy,
    coverage,
    coverage_curve,
    fit_calibration,
    load_calibration,
    normal_coverage,
    station_discrepancy,
)
from windscope.store.catalog import campaign_facts

ONE_SIGMA, TWO_SIGMA = normal_coverage(1.0), normal_coverage(2.0)


def _residuals(sigma: np.ndarray, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(sigma.size, 2)) * sigma[:, None]


def _flights(n: int) -> list[str]:
    return [f"c/f{i % 6}" for i in range(n)]


def test_coverage_of_normal_errors_is_the_normal_probability() -> None:
    rng = np.random.default_rng(1)
    truth = rng.normal(size=(40_000, 2))
    estimate = truth + rng.normal(scale=0.3, size=truth.shape)
    right = coverage(estimate, np.full(truth.shape, 0.3), truth)
    assert right["coverage_1sigma"] == pytest.approx(ONE_SIGMA, abs=0.01)
    assert right["coverage_2sigma"] == pytest.approx(TWO_SIGMA, abs=0.005)
    assert right["z_rms"] == pytest.approx(1.0, abs=0.02)
    assert right["n_coverage"] == truth.size
    # A sigma twice too large covers what a 2-sigma interval should at 1 sigma; half as large, the reverse.
    wide = coverage(estimate, np.full(truth.shape, 0.6), truth)
    assert wide["coverage_1sigma"] == pytest.approx(TWO_SIGMA, abs=0.005)
    narrow = coverage(estimate, np.full(truth.shape, 0.15), truth)
    assert narrow["coverage_2sigma"] == pytest.approx(ONE_SIGMA, abs=0.01)
    curve = coverage_curve(estimate, np.full(truth.shape, 0.3), truth)
    np.testing.assert_allclose(np.array(curve, dtype=float), COVERAGE_LEVELS, atol=0.012)


def test_coverage_skips_missing_values_and_says_when_it_has_none() -> None:
    estimate = np.array([[0.0, 0.0], [np.nan, 1.0], [0.0, 0.0]])
    std = np.array([[1.0, 1.0], [1.0, 1.0], [np.nan, np.nan]])
    result = coverage(estimate, std, np.array([[0.5, 3.0], [0.0, 1.0], [0.0, 0.0]]))
    assert result["n_coverage"] == 3  # (0.5 in, 3.0 out) of row 0 and the north of row 1
    assert result["coverage_1sigma"] == pytest.approx(2 / 3)
    none = coverage(estimate, np.full((3, 2), np.nan), estimate)
    assert none == {"coverage_1sigma": None, "coverage_2sigma": None, "std_mean": None, "z_rms": None, "n_coverage": 0}


def test_a_constant_sigma_is_recovered_and_covers_new_errors() -> None:
    n = 6000
    sigma = np.full(n, 0.4)
    drivers = {"ground_speed": np.random.default_rng(2).uniform(0, 6, n), "estimate_speed": np.zeros(n) + 2.0}
    calibration = fit_calibration(drivers, _residuals(sigma, 3), _flights(n))
    assert calibration.conditioner == "none"  # no conditioner tells these errors apart
    assert calibration.sigma_e[0] == pytest.approx(0.4, rel=0.04)
    assert calibration.sigma_n[0] == pytest.approx(0.4, rel=0.04)
    new = _residuals(sigma, 4)
    std = calibration.std(drivers)
    assert coverage(new, std, np.zeros_like(new))["coverage_2sigma"] == pytest.approx(TWO_SIGMA, abs=0.01)
    # The check above would fail for a sigma off by 2x in either direction.
    for wrong in (2.0, 0.5):
        covered = coverage(new, wrong * std, np.zeros_like(new))["coverage_2sigma"]
        assert abs(covered - TWO_SIGMA) > 0.04  # outside the 0.01 the calibrated sigma meets


def test_a_speed_dependent_error_picks_the_conditioner_and_covers_every_speed() -> None:
    n = 8000
    speed = np.random.default_rng(5).uniform(0.0, 6.0, n)
    sigma = 0.1 + 0.15 * speed
    drivers = {"ground_speed": speed, "estimate_speed": np.random.default_rng(6).uniform(0, 5, n)}
    calibration = fit_calibration(drivers, _residuals(sigma, 7), _flights(n))
    assert calibration.conditioner == "ground_speed"
    assert calibration.selection["ground_speed"]["nll"] < calibration.selection["none"]["nll"] - 0.05
    new = _residuals(sigma, 8)
    std = calibration.std(drivers)
    for low, high in ((0.5, 2.0), (2.0, 4.0), (4.0, 5.5)):
        inside = (speed >= low) & (speed < high)
        covered = coverage(new[inside], std[inside], np.zeros_like(new[inside]))["coverage_2sigma"]
        assert covered == pytest.approx(TWO_SIGMA, abs=0.02), (low, high)
    # One constant sigma would over-cover the slow and under-cover the fast.
    flat = fit_calibration({"ground_speed": np.zeros(n)}, _residuals(sigma, 7), _flights(n)).std(drivers)
    slow = speed < 1.0
    assert coverage(new[slow], flat[slow], np.zeros_like(new[slow]))["coverage_2sigma"] > 0.99


def test_the_gp_own_sigma_is_kept_as_it_is_when_it_is_right() -> None:
    n = 6000
    own = np.random.default_rng(9).uniform(0.2, 1.0, n)
    drivers = {"ground_speed": np.zeros(n), "gp_raw": np.column_stack([own, own]), "gp_std": own}
    calibration = fit_calibration(drivers, _residuals(own, 10), _flights(n))
    assert calibration.conditioner in ("gp_raw", "gp_std")
    assert calibration.selection["gp_raw"]["coverage_2sigma"] == pytest.approx(TWO_SIGMA, abs=0.015)


def test_the_discrepancy_removed_variant_takes_the_station_variance_out() -> None:
    calibration = Calibration("none", (), (0.5,), (0.5,), Discrepancy(std_e=0.3, std_n=0.49, method="test"))
    std = calibration.std({"ground_speed": np.zeros(3)})
    np.testing.assert_allclose(std, 0.5)  # the sigma itself keeps the discrepancy (see the module docstring)
    removed = calibration.discrepancy_removed(std)
    np.testing.assert_allclose(removed[:, 0], 0.4)  # sqrt(0.5^2 - 0.3^2)
    np.testing.assert_allclose(removed[:, 1], MIN_WIND_FRACTION * 0.5)  # never below the floor
    without = dataclasses.replace(calibration, discrepancy=Discrepancy())
    np.testing.assert_allclose(without.discrepancy_removed(std), std)


def test_too_few_residuals_is_an_error() -> None:
    with pytest.raises(CalibrationError, match="only 5 finite validation residuals"):
        fit_calibration({"ground_speed": np.zeros(5)}, np.zeros((5, 2)), ["a"] * 5)


def test_calibration_json_round_trip(tmp_path: Path) -> None:
    n = 1000
    drivers = {"ground_speed": np.linspace(0, 5, n), "estimate_speed": np.linspace(0, 3, n)}
    calibration = fit_calibration(
        drivers, _residuals(np.full(n, 0.3), 11), _flights(n), discrepancy=Discrepancy(0.1, 0.2, "x", "a/b", 10.0)
    )
    assert load_calibration(tmp_path) is None  # a model folder without one
    path = calibration.save(tmp_path)
    loaded = load_calibration(tmp_path)
    assert loaded == calibration
    np.testing.assert_array_equal(loaded.std(drivers), calibration.std(drivers))
    document = json.loads(path.read_text())
    path.write_text(json.dumps({**document, "version": 99}))
    with pytest.raises(CalibrationError, match="calibration version 99"):
        load_calibration(tmp_path)
    path.write_text("{")
    with pytest.raises(CalibrationError, match="not readable as JSON"):
        load_calibration(tmp_path)
    path.write_text(json.dumps({**document, "conditioner": "moon_phase"}))
    with pytest.raises(CalibrationError, match="unknown conditioner 'moon_phase'"):
        load_calibration(tmp_path)


def test_station_discrepancy_scales_the_pair_difference_to_the_drone(models_warehouse: Path) -> None:
    real = campaign_facts(str(models_warehouse), "quick-sim")
    a, b = real.stations[0], real.stations[1]
    facts = dataclasses.replace(
        real,
        stations=(dataclasses.replace(a, position=(0.0, 0.0, 2.0)), dataclasses.replace(b, position=(-10.0, 0.0, 2.0))),
    )
    rng = np.random.default_rng(12)
    n = 20_000
    wind = rng.normal(size=(n, 2))
    other = wind + rng.normal(scale=[0.2, 0.4], size=(n, 2))

    def frames(distance: float) -> list[tuple[pl.DataFrame, pl.DataFrame]]:
        utc = np.arange(n, dtype=np.int64) * 250_000_000
        state = pl.DataFrame(
            {
                "utc_ns": utc,
                "pos_e": np.full(n, distance),
                "pos_n": np.zeros(n),
                f"wind_e_{a.id}": wind[:, 0],
                f"wind_n_{a.id}": wind[:, 1],
                f"wind_e_{b.id}": other[:, 0],
                f"wind_n_{b.id}": other[:, 1],
            }
        )
        airborne = np.ones(n, dtype=bool)
        airborne[: n // 10] = False  # ground rows are left out
        return [(state, pl.DataFrame({"utc_ns": utc, "airborne": airborne}))]

    same = station_discrepancy(frames(10.0), facts, a.id)
    assert same.pair == f"{a.id}/{b.id}" and same.separation_m == pytest.approx(10.0)
    assert same.rows == n - n // 10
    assert (same.std_e, same.std_n) == pytest.approx((0.2, 0.4), rel=0.03)
    half = station_discrepancy(frames(5.0), facts, a.id)
    assert half.scale == pytest.approx(0.5 ** (2 / 3))
    assert half.std_n == pytest.approx(0.4 * 0.5 ** (1 / 3), rel=0.03)
    alone = station_discrepancy(frames(5.0), dataclasses.replace(facts, stations=facts.stations[:1]), a.id)
    assert alone == Discrepancy()
