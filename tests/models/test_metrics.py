"""Wind errors against hand-worked values, and the floor of a state view."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from windscope.models.metrics import experimental_floor, wind_errors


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
