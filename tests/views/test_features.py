"""The features view: drag against the simulator's truth, and the in-memory builder the stored view comes from."""

from __future__ import annotations

import numpy as np
import polars as pl
from views_support import Views

from windscope.schemas.manifest import load_campaign
from windscope.schemas.views import features_schema
from windscope.views import flight_features


def test_rotor_drag_matches_the_simulated_aerodynamic_force(views: Views) -> None:
    rmse = views.summary.drag_rmse
    # Noise floor of the simulated sensors (IMU 0.15 m/s^2 white at 25 Hz, attitude 0.15 deg) is about 0.2 N.
    assert rmse["drag"]["e"] < 0.45 and rmse["drag"]["n"] < 0.45
    assert rmse["drag"]["bx"] < 0.45 and rmse["drag"]["by"] < 0.45
    state = views.read("state")
    spread = float(np.nanstd(state["drag_true_e"].to_numpy()))
    assert spread > 3 * rmse["drag"]["e"]


def test_flight_features_in_memory_are_the_stored_features(views: Views) -> None:
    vehicle = load_campaign(views.campaign).vehicle
    flight = views.flight(1)
    state = views.read("state").filter(pl.col("flight") == flight).sort("utc_ns")
    built = flight_features(state, mass_kg=vehicle.mass_kg, thrust_constant=vehicle.thrust_constant)
    assert built.columns == features_schema().names
    stored = views.read("features").filter(pl.col("flight") == flight).sort("utc_ns").select(built.columns)
    assert built.equals(stored)
    heavier = flight_features(state, mass_kg=2 * vehicle.mass_kg, thrust_constant=vehicle.thrust_constant)
    # Twice the mass: half the thrust-to-weight, so fewer rows count as airborne.
    assert heavier["airborne"].sum() < built["airborne"].sum()
