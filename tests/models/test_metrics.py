"""Wind errors against hand-worked values, and the floor of a state view."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from windscope.models.metrics import (
    experimental_floor,
    moving_average,
    moving_window_rmse,
    power_spectrum,
    weibull_fit,
    weibull_pdf,
    wind_errors,
)


def test_hand_worked_errors() -> None:
    # Truth: 3 m/s from the west (air toward east) twice; estimates off by +1 east, then -1 north.
    errors = wind_errors([4.0, 3.0], [0.0, -1.0], [3.0, 3.0], [0.0, 0.0])
    assert errors["rmse_e"] == pytest.approx(np.sqrt(0.5))
    assert errors["rmse_n"] == pytest.approx(np.sqrt(0.5))
    assert errors["rmse"] == pytest.approx(np.sqrt(0.5))
    assert errors["nrmse"] == pytest.approx(np.sqrt(0.5) / np.sqrt(4.5))
    assert errors["rmse_speed"] == pytest.approx(np.sqrt((1.0 + (np.sqrt(10.0) - 3.0) ** 2) / 2))
    assert errors["rmse_dir_deg"] == pytest.approx(np.sqrt(np.rad2deg(np.arctan2(1.0, 3.0)) ** 2 / 2))
    assert errors["n"] == 2


def test_direction_wraps_and_ignores_calm_and_missing() -> None:
    # From 359 deg vs from 1 deg is a 2 deg error, not 358; a calm truth sample has no direction; NaN is skipped.
    def toward(from_deg: float, speed: float) -> tuple[float, float]:
        r = np.deg2rad(from_deg)
        return -speed * np.sin(r), -speed * np.cos(r)

    (e1, n1), (t1, u1) = toward(359.0, 2.0), toward(1.0, 2.0)
    errors = wind_errors([e1, 0.3, np.nan], [n1, 0.0, 1.0], [t1, 0.1, 1.0], [u1, 0.0, 1.0])
    assert errors["n"] == 2
    assert errors["rmse_dir_deg"] == pytest.approx(2.0)


def test_floor_of_a_state_view() -> None:
    state = pl.DataFrame(
        {
            "wind_e_a": [1.0, 2.0],
            "wind_n_a": [0.0, 0.0],
            "wind_e_b": [1.5, 2.5],
            "wind_n_b": [0.0, 0.0],
            "wind_true_e": [1.0, 2.0],
            "wind_true_n": [1.0, 1.0],
        }
    )
    floor = experimental_floor(state, "a", "b")
    assert floor["stations"]["rmse_e"] == pytest.approx(0.5)
    assert floor["truth"]["rmse_n"] == pytest.approx(1.0)
    assert set(experimental_floor(state.drop("wind_true_e", "wind_true_n"), "a")) == set()


def test_moving_average_is_centred_and_skips_missing() -> None:
    values = np.array([0.0, 1.0, 2.0, np.nan, 4.0, 5.0])
    assert np.allclose(moving_average(values, 1), values, equal_nan=True)
    # Width 3 around index 2 is (1, 2, nan): the mean of the finite two; at the ends the window is cut short.
    assert moving_average(values, 3) == pytest.approx([0.5, 1.0, 1.5, 3.0, 4.5, 4.5])
    # Fewer than half of a window finite: no average.
    assert np.isnan(moving_average(np.array([np.nan, np.nan, np.nan, 1.0]), 4)[1])


def test_moving_window_rmse_follows_eq_7_1() -> None:
    error = np.array([1.0, 1.0, 3.0, 3.0, 3.0])
    zeros = np.zeros(5)
    # Both axes carry the same error, so the pooled RMSE is the per-axis one; window of 2 from each sample on.
    rmse = moving_window_rmse(error, error, zeros, zeros, width=2)
    assert rmse[:4] == pytest.approx([1.0, np.sqrt(5.0), 3.0, 3.0])
    assert np.isnan(rmse[4])  # runs past the end
    assert np.isnan(moving_window_rmse(error, error, zeros, zeros, width=800)).all()


def test_weibull_fit_recovers_the_parameters_of_a_sample() -> None:
    rng = np.random.default_rng(3)
    speeds = 2.5 * rng.weibull(2.2, size=20_000)
    fit = weibull_fit(speeds)
    assert fit is not None
    assert fit[0] == pytest.approx(2.2, rel=0.03) and fit[1] == pytest.approx(2.5, rel=0.02)
    grid = np.linspace(0.0, 15.0, 3001)
    assert np.trapezoid(weibull_pdf(grid, *fit), grid) == pytest.approx(1.0, abs=1e-3)
    assert weibull_fit([1.0, 2.0]) is None  # too few samples


def test_power_spectrum_peaks_at_a_tone_and_keeps_its_power() -> None:
    rate = 4.0
    t = np.arange(4096) / rate
    tone = np.sqrt(2.0) * np.sin(2 * np.pi * 0.5 * t)  # variance 1 at 0.5 Hz
    signal = np.concatenate([tone[:2048], [np.nan], tone[2048:]])  # a gap splits the stretches
    freq, density = power_spectrum(signal, rate, segment=256)
    assert freq[np.argmax(density)] == pytest.approx(0.5, abs=rate / 256)
    assert np.sum(density) * (freq[1] - freq[0]) == pytest.approx(1.0, rel=0.05)  # Parseval
    assert power_spectrum(np.full(100, 1.0), rate, segment=256)[0].size == 0
