"""Physics: each equation against hand-worked values, and the rotation invariances the augmentation relies on."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from windscope.physics import (
    GRAVITY,
    acceleration_from_specific_force,
    airspeed_constant_drag,
    drag_global,
    enu_flu_euler_from_ned_frd,
    enu_flu_euler_from_ned_frd_quaternion,
    rotate_z,
    rotate_z_expr,
    rotation_matrix,
    thrust_from_rpm,
    thrust_quasi_static,
    to_body,
    wrap_angle,
)

MASS = 3.2
K = 3.41e-5


def test_yaw_of_ninety_degrees_points_the_nose_north() -> None:
    R = rotation_matrix(0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(to_body(R, np.array([1.0, 0.0, 0.0])), [0.0, -1.0, 0.0], atol=1e-15)


def test_specific_force_at_rest_is_no_acceleration_and_turns_with_yaw() -> None:
    level = rotation_matrix(0.0, 0.0, 0.0)
    np.testing.assert_allclose(acceleration_from_specific_force(level, np.array([0.0, 0.0, GRAVITY])), 0.0)
    north = rotation_matrix(0.0, 0.0, np.pi / 2)
    acc = acceleration_from_specific_force(north, np.array([1.0, 0.0, GRAVITY]))
    np.testing.assert_allclose(acc, [0.0, 1.0, 0.0], atol=1e-12)


def test_rotor_thrust_at_hover_speed_eq_2_7() -> None:
    # 4600 rpm = 481.7109 rad/s; 4 * 3.41e-5 * 481.7109^2 = 31.6510 N, about the weight of 3.2 kg (31.38 N).
    assert thrust_from_rpm(np.full(4, 4600.0), K) == pytest.approx(31.6510, abs=1e-4)


def test_quasi_static_thrust_eq_2_8() -> None:
    assert thrust_quasi_static(0.0, 0.0, 0.0, MASS) == pytest.approx(MASS * GRAVITY)
    # 60 degrees of roll halves the vertical share of the thrust: twice the weight.
    assert thrust_quasi_static(0.0, np.pi / 3, 0.0, MASS) == pytest.approx(2 * MASS * GRAVITY)
    assert thrust_quasi_static(1.0, 0.0, 0.0, MASS) == pytest.approx(MASS * (GRAVITY + 1.0))


def test_drag_of_a_rolled_drone_holding_still_eq_2_3() -> None:
    roll = 0.1
    R = rotation_matrix(roll, 0.0, 0.0)
    thrust = MASS * GRAVITY / np.cos(roll)
    # Positive roll tilts the thrust toward -y (south here); held still, the drag balances it: -m g tan(roll).
    drag = drag_global(R, thrust, np.zeros(3), MASS)
    np.testing.assert_allclose(drag, [0.0, -MASS * GRAVITY * np.tan(roll), 0.0], atol=1e-12)
    assert drag[1] == pytest.approx(-3.14863, abs=1e-5)


def test_rotate_z_numpy_and_polars_agree() -> None:
    e, n = rotate_z(1.0, 0.0, np.pi / 2)
    assert (float(e), float(n)) == pytest.approx((0.0, 1.0), abs=1e-15)
    frame = pl.DataFrame({"x": [1.0, 0.5], "y": [0.0, -2.0], "a": [np.pi / 2, 1.0]})
    x_expr, y_expr = rotate_z_expr(pl.col("x"), pl.col("y"), pl.col("a"))
    out = frame.select(x_expr.alias("x"), y_expr.alias("y"))
    expected = rotate_z(frame["x"].to_numpy(), frame["y"].to_numpy(), frame["a"].to_numpy())
    np.testing.assert_allclose(out["x"].to_numpy(), expected[0], atol=1e-15)
    np.testing.assert_allclose(out["y"].to_numpy(), expected[1], atol=1e-15)
    x_const, _ = rotate_z_expr(pl.col("x"), pl.col("y"), np.pi)
    np.testing.assert_allclose(frame.select(x_const).to_series().to_numpy(), [-1.0, -0.5], atol=1e-15)


def test_constant_drag_airspeed_eq_4_1() -> None:
    # |V_a| = sqrt(2 * 2 N / (1.225 kg/m^3 * 1 m^2)) = 1.80702 m/s along the drag.
    e, n = airspeed_constant_drag(np.array([2.0, 0.0]), np.array([0.0, 0.0]))
    np.testing.assert_allclose(e, [1.80702, 0.0], atol=1e-5)
    np.testing.assert_allclose(n, [0.0, 0.0])
    e, n = airspeed_constant_drag(-3.0, 4.0)
    assert float(np.hypot(e, n)) == pytest.approx(np.sqrt(10.0 / 1.225))
    assert float(e) / float(n) == pytest.approx(-0.75)


def test_rotating_the_global_frame_rotates_global_drag_and_leaves_body_drag_unchanged() -> None:
    rng = np.random.default_rng(3)
    n = 500
    roll, pitch, yaw = rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n), rng.uniform(-np.pi, np.pi, n)
    acc = rng.normal(0.0, 2.0, (n, 3))
    thrust = rng.uniform(20.0, 40.0, n)
    R = rotation_matrix(roll, pitch, yaw)
    drag = drag_global(R, thrust, acc, MASS)
    for alpha in 2 * np.pi * np.arange(10) / 10:
        acc_e, acc_n = rotate_z(acc[:, 0], acc[:, 1], alpha)
        R_rot = rotation_matrix(roll, pitch, wrap_angle(yaw + alpha))
        drag_rot = drag_global(R_rot, thrust, np.column_stack([acc_e, acc_n, acc[:, 2]]), MASS)
        expected_e, expected_n = rotate_z(drag[:, 0], drag[:, 1], alpha)
        np.testing.assert_allclose(drag_rot[:, 0], expected_e, atol=1e-12)
        np.testing.assert_allclose(drag_rot[:, 1], expected_n, atol=1e-12)
        np.testing.assert_allclose(drag_rot[:, 2], drag[:, 2], atol=1e-12)
        np.testing.assert_allclose(to_body(R_rot, drag_rot), to_body(R, drag), atol=1e-12)


def test_ned_frd_euler_keeps_roll_negates_pitch_and_turns_a_heading_into_yaw_from_east() -> None:
    roll, pitch, yaw = enu_flu_euler_from_ned_frd(np.array([0.2]), np.array([0.1]), np.array([np.pi]))
    assert yaw[0] == pytest.approx(-np.pi / 2) and roll[0] == 0.2 and pitch[0] == -0.1
    # Heading 270 deg (West) is yaw pi; the wrap keeps the upper bound: pi, never -pi.
    assert enu_flu_euler_from_ned_frd(0.0, 0.0, np.radians(270.0))[2] == pytest.approx(np.pi)
    assert enu_flu_euler_from_ned_frd(0.0, 0.0, -np.pi / 2)[2] > 0


@pytest.mark.parametrize("heading_deg", [0.0, 45.0, 90.0, 180.0, 270.0])
def test_the_nose_points_along_the_heading_and_tilts_as_ned_says(heading_deg: float) -> None:
    h = np.radians(heading_deg)
    R = rotation_matrix(*enu_flu_euler_from_ned_frd(0.0, 0.0, h))
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [np.sin(h), np.cos(h), 0.0], atol=1e-12)
    # NED pitch up (positive) lifts the nose; NED roll right (positive) lifts the left wing (FLU +y).
    nose_up = rotation_matrix(*enu_flu_euler_from_ned_frd(0.0, 0.3, h)) @ [1.0, 0.0, 0.0]
    left_wing = rotation_matrix(*enu_flu_euler_from_ned_frd(0.3, 0.0, h)) @ [0.0, 1.0, 0.0]
    assert nose_up[2] == pytest.approx(np.sin(0.3)) and left_wing[2] == pytest.approx(np.sin(0.3))


@pytest.mark.parametrize("heading_deg", [0.0, 45.0, 90.0, 180.0, 270.0])
def test_pure_heading_quaternion_gives_yaw_from_east(heading_deg: float) -> None:
    h = np.radians(heading_deg)
    roll, pitch, yaw = enu_flu_euler_from_ned_frd_quaternion(np.array([[np.cos(h / 2), 0, 0, np.sin(h / 2)]]))
    # Compared as a direction: at a heading of 270 deg the yaw is +-pi to rounding.
    np.testing.assert_allclose([np.cos(yaw[0]), np.sin(yaw[0])], [np.sin(h), np.cos(h)], atol=1e-12)
    assert -np.pi < yaw[0] <= np.pi
    assert roll[0] == pytest.approx(0.0, abs=1e-12) and pitch[0] == pytest.approx(0.0, abs=1e-12)


def test_quaternion_roll_is_kept_and_pitch_changes_sign() -> None:
    a = 0.3
    q = np.array([[np.cos(a / 2), np.sin(a / 2), 0, 0], [np.cos(a / 2), 0, np.sin(a / 2), 0]])
    roll, pitch, _ = enu_flu_euler_from_ned_frd_quaternion(q)
    assert roll[0] == pytest.approx(a) and pitch[0] == pytest.approx(0.0, abs=1e-12)
    assert roll[1] == pytest.approx(0.0, abs=1e-12) and pitch[1] == pytest.approx(-a)


def test_quaternion_and_euler_routes_give_the_same_attitude() -> None:
    rng = np.random.default_rng(7)
    n = 200
    roll, pitch, heading = rng.uniform(-1.0, 1.0, n), rng.uniform(-1.2, 1.2, n), rng.uniform(-np.pi, np.pi, n)
    # The NED/FRD quaternion of Z-Y-X Euler angles: q = qz(heading) qy(pitch) qx(roll), scaled (not normalised).
    cr, sr, cp, sp, cy, sy = (f(a / 2) for a in (roll, pitch, heading) for f in (np.cos, np.sin))
    q = 3.0 * np.column_stack(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ]
    )
    from_q = enu_flu_euler_from_ned_frd_quaternion(q)
    from_euler = enu_flu_euler_from_ned_frd(roll, pitch, heading)
    for got, expected in zip(from_q, from_euler, strict=True):
        np.testing.assert_allclose(got, expected, atol=1e-9)
