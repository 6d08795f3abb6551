"""The ``features`` view of one flight: the physics applied to its ``state`` rows (SCIENCE.md).

Thrust from the rotor speeds and quasi-static thrust (eqs 2.7, 2.8), global drag from each thrust (eq 2.3), body
drag (eq 6.5), the constant-drag airspeed and wind (eq 4.1, S C_D = 1 m^2, rho = 1.225 kg/m^3) and, when the state
has the simulator's truth, each drag estimate's error. One row per state row, same ``utc_ns``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

from windscope.physics import (
    GRAVITY,
    airspeed_constant_drag,
    drag_global,
    rotation_matrix,
    thrust_from_rpm,
    thrust_quasi_static,
    to_body,
)
from windscope.schemas.views import features_schema
from windscope.views._frames import column, stack

__all__ = ["AIRBORNE_WEIGHT_FRACTION", "flight_features"]

# Below half the weight in rotor thrust the drone rests on the ground and eq 2.3 does not describe it.
AIRBORNE_WEIGHT_FRACTION = 0.5
_ROTORS = 4
_AXES = ("e", "n", "u", "bx", "by", "bz")


def flight_features(state: pl.DataFrame, *, mass_kg: float, thrust_constant: float) -> pl.DataFrame:
    """The ``features`` rows of one flight's ``state`` rows (in memory; NaN from missing inputs become nulls).

    Args:
        state: ``state`` rows (from :func:`windscope.views.state.flight_state` or the ``state`` table), any number of
            rows; the ``drag_true_*`` columns may be null.
        mass_kg: the vehicle's mass (campaign facts).
        thrust_constant: k of eq 2.7 in N / (rad/s)^2 (campaign facts).

    Returns:
        The rows with the columns of :func:`windscope.schemas.views.features_schema`, in the state's row order.
    """
    R = rotation_matrix(column(state, "roll"), column(state, "pitch"), column(state, "yaw"))
    acc = stack(state, ["acc_e", "acc_n", "acc_u"])
    thrust = thrust_from_rpm(stack(state, [f"rpm_{i}" for i in range(1, _ROTORS + 1)]), thrust_constant)
    thrust_qs = thrust_quasi_static(acc[:, 2], column(state, "roll"), column(state, "pitch"), mass_kg)
    drag = drag_global(R, thrust, acc, mass_kg)
    drag_qs = drag_global(R, thrust_qs, acc, mass_kg)
    body = to_body(R, drag)
    body_qs = to_body(R, drag_qs)
    air_e, air_n = airspeed_constant_drag(drag[:, 0], drag[:, 1])
    truth = stack(state, [f"drag_true_{a}" for a in _AXES])
    columns: dict[str, Any] = {
        "utc_ns": state["utc_ns"],
        "campaign": state["campaign"],
        "flight": state["flight"],
        "thrust": thrust,
        "thrust_qs": thrust_qs,
        "drag_e": drag[:, 0],
        "drag_n": drag[:, 1],
        "drag_u": drag[:, 2],
        "drag_qs_e": drag_qs[:, 0],
        "drag_qs_n": drag_qs[:, 1],
        "drag_qs_u": drag_qs[:, 2],
        "drag_bx": body[:, 0],
        "drag_by": body[:, 1],
        "drag_bz": body[:, 2],
        "drag_qs_bx": body_qs[:, 0],
        "drag_qs_by": body_qs[:, 1],
        "airspeed_cd_e": air_e,
        "airspeed_cd_n": air_n,
        "wind_cd_e": column(state, "vel_e") - air_e,
        "wind_cd_n": column(state, "vel_n") - air_n,
    }
    estimate = np.column_stack([drag, body])
    for j, axis in enumerate(_AXES):
        columns[f"drag_err_{axis}"] = estimate[:, j] - truth[:, j]
    for j, axis in enumerate(_AXES[:3]):
        columns[f"drag_qs_err_{axis}"] = drag_qs[:, j] - truth[:, j]
    airborne = pl.col("thrust") >= AIRBORNE_WEIGHT_FRACTION * mass_kg * GRAVITY
    frame = pl.DataFrame(columns).fill_nan(None).with_columns(airborne.alias("airborne"))
    return frame.select(features_schema().names)
