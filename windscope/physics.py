"""Frames, rotations, thrust and drag: pure vectorised functions (SCIENCE.md, thesis eqs 2.2-2.8, 6.5).

Frames: global East-North-Up, body Forward-Left-Up; ``R = Rz(yaw) Ry(pitch) Rx(roll)`` maps body vectors
to the global frame (eq 2.2, with the (2,3) element as used in eq 2.3). Arrays broadcast over leading
axes; vectors are on the last axis.

Sign of drag: the thesis writes ``m a = [0, 0, -m g] + R [0, 0, F] - D`` (eq 2.1), so ``D`` points along
the airspeed (the drone's velocity relative to the air) and the aerodynamic force on the drone is ``-D``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, TypeVar

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    # Only rotate_z_expr needs polars; the readers use this module and must not pay for importing it.
    import polars as pl

__all__ = [
    "AIR_DENSITY",
    "GRAVITY",
    "RPM_TO_RAD_S",
    "acceleration_from_specific_force",
    "airspeed_constant_drag",
    "drag_global",
    "enu_flu_euler_from_ned_frd",
    "enu_flu_euler_from_ned_frd_quaternion",
    "enu_to_geodetic",
    "euler_from_matrix",
    "euler_from_quaternion",
    "geodetic_to_enu",
    "matrix_from_quaternion",
    "rotate_z",
    "rotate_z_expr",
    "rotation_matrix",
    "thrust_from_rpm",
    "thrust_quasi_static",
    "to_body",
    "to_global",
    "wrap_angle",
]

GRAVITY = 9.80665
RPM_TO_RAD_S = 2.0 * np.pi / 60.0
AIR_DENSITY = 1.225

Array = npt.NDArray[np.float64]
_Column = TypeVar("_Column", Array, "pl.Expr")


def wrap_angle(angle: npt.ArrayLike) -> Array:
    """Wrap radians to (-pi, pi]."""
    a = np.asarray(angle, dtype=np.float64)
    wrapped = np.remainder(a + np.pi, 2.0 * np.pi) - np.pi
    return np.where(wrapped == -np.pi, np.pi, wrapped)


def rotation_matrix(roll: npt.ArrayLike, pitch: npt.ArrayLike, yaw: npt.ArrayLike) -> Array:
    """``Rz(yaw) Ry(pitch) Rx(roll)``, shape ``(..., 3, 3)``: body (FLU) to global (ENU)."""
    phi, theta, psi = (np.asarray(x, dtype=np.float64) for x in (roll, pitch, yaw))
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    rows = (
        (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf),
        (sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf),
        (-st, ct * sf, ct * cf),
    )
    return np.stack([np.stack(np.broadcast_arrays(*row), axis=-1) for row in rows], axis=-2)


def euler_from_matrix(R: Array) -> tuple[Array, Array, Array]:
    """Roll, pitch, yaw of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (yaw in (-pi, pi])."""
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    yaw = wrap_angle(np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    return roll, pitch, yaw


def matrix_from_quaternion(q: npt.ArrayLike) -> Array:
    """Rotation matrices, shape ``(n, 3, 3)``, of quaternions ``(n, 4)`` holding w, x, y, z (Hamilton convention).

    Quaternions need not be normalised; a zero one gives the identity. For a quaternion rotating FLU body vectors to
    ENU (REP 103, as ROS 2 and Foxglove write them) this is the ``R`` of :func:`rotation_matrix`.
    """
    quaternions = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    norm = np.linalg.norm(quaternions, axis=1, keepdims=True)
    unit = np.where(norm > 0, quaternions / np.where(norm > 0, norm, 1.0), np.array([1.0, 0.0, 0.0, 0.0]))
    w, x, y, z = unit.T
    rows = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def euler_from_quaternion(q: npt.ArrayLike) -> tuple[Array, Array, Array]:
    """Roll, pitch, yaw (rad, yaw in (-pi, pi]) of quaternions ``(n, 4)`` (w, x, y, z) rotating FLU body vectors to ENU.

    The counterpart, for sources already in ENU/FLU, of :func:`enu_flu_euler_from_ned_frd_quaternion`.
    """
    return euler_from_matrix(matrix_from_quaternion(q))


def _wrap_heading(angle: Array) -> Array:
    # The readers' own spelling of the wrap to (-pi, pi]; it rounds differently from wrap_angle in the last bit,
    # and stored attitude values must stay bit-identical to those already in warehouses.
    wrapped: Array = np.pi - np.mod(np.pi - angle, 2.0 * np.pi)
    return wrapped


def enu_flu_euler_from_ned_frd(
    roll: npt.ArrayLike, pitch: npt.ArrayLike, yaw: npt.ArrayLike
) -> tuple[Array, Array, Array]:
    """Z-Y-X Euler angles of an FRD body in NED (ArduPilot, PX4, MAVLink) in the ENU/FLU convention of the schemas.

    Turning both frames (NED to ENU, FRD to FLU) keeps the roll, negates the pitch and turns a heading ``h``
    (clockwise from North) into the yaw ``pi/2 - h`` (counter-clockwise from East).

    Args:
        roll: FRD roll (rad).
        pitch: FRD pitch (rad, positive nose up).
        yaw: heading (rad, clockwise from North).

    Returns:
        roll (unchanged), pitch (negated) and yaw = pi/2 - heading wrapped to (-pi, pi], all float64.
    """
    enu_yaw = _wrap_heading(np.pi / 2 - np.asarray(yaw, dtype=np.float64))
    return np.asarray(roll, dtype=np.float64), -np.asarray(pitch, dtype=np.float64), enu_yaw


def enu_flu_euler_from_ned_frd_quaternion(q: npt.ArrayLike) -> tuple[Array, Array, Array]:
    """Roll, pitch and yaw (rad, ENU/FLU convention) from quaternions rotating FRD body vectors to NED (PX4).

    ``R_enu_flu = A R_ned_frd B`` with ``A`` swapping x/y and negating z and ``B = diag(1, -1, -1)``, then the
    Z-Y-X Euler angles of ``R_enu_flu``: the same angles :func:`enu_flu_euler_from_ned_frd` gives from the
    NED/FRD Euler angles of the same attitude. Quaternions need not be normalised (a zero one gives zeros).

    Args:
        q: array of shape (n, 4) holding w, x, y, z.

    Returns:
        roll, pitch, yaw arrays, yaw wrapped to (-pi, pi].
    """
    quaternions = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(quaternions, axis=1, keepdims=True)
    w, x, y, z = (quaternions / np.where(norm > 0, norm, 1.0)).T
    r00 = 1 - 2 * (y * y + z * z)
    r10 = 2 * (x * y + w * z)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    # Entries of A R B: row 0 = (r10, -r11, -r12), row 1 = (r00, -r01, -r02), row 2 = (-r20, r21, r22).
    yaw = np.arctan2(r00, r10)
    pitch = np.arcsin(np.clip(r20, -1.0, 1.0))
    roll = np.arctan2(r21, r22)
    return roll, pitch, _wrap_heading(yaw)


def to_global(R: Array, body: Array) -> Array:
    """Rotate body-frame vectors to the global frame: ``R v``."""
    return np.asarray(np.einsum("...ij,...j->...i", R, body), dtype=np.float64)


def to_body(R: Array, vec: Array) -> Array:
    """Rotate global-frame vectors to the body frame: ``R^T v`` (eq 6.5 for drag)."""
    return np.asarray(np.einsum("...ji,...j->...i", R, vec), dtype=np.float64)


def thrust_from_rpm(rpm: npt.ArrayLike, thrust_constant: float) -> Array:
    """Total rotor thrust ``F = k sum(omega_i^2)`` with omega in rad/s (eq 2.7); rotors on the last axis."""
    omega = np.asarray(rpm, dtype=np.float64) * RPM_TO_RAD_S
    return np.asarray(thrust_constant * np.sum(omega * omega, axis=-1), dtype=np.float64)


def thrust_quasi_static(acc_u: npt.ArrayLike, roll: npt.ArrayLike, pitch: npt.ArrayLike, mass: float) -> Array:
    """Thrust assuming no vertical drag, ``F = m (g + z_ddot) / (cos(theta) cos(phi))`` (eq 2.8)."""
    acc = np.asarray(acc_u, dtype=np.float64)
    return np.asarray(mass * (GRAVITY + acc) / (np.cos(np.asarray(pitch)) * np.cos(np.asarray(roll))), dtype=np.float64)


def drag_global(R: Array, thrust: npt.ArrayLike, acc: Array, mass: float) -> Array:
    """Drag by the inverse equations of motion, ``D = R [0, 0, F] - [0, 0, m g] - m a`` (eq 2.3).

    ``acc`` is the acceleration of the vehicle in the global frame (not the specific force).
    """
    f = np.asarray(thrust, dtype=np.float64)[..., None]
    drag = R[..., :, 2] * f - mass * np.asarray(acc, dtype=np.float64)
    drag[..., 2] -= mass * GRAVITY
    return drag


def acceleration_from_specific_force(R: Array, specific_force: Array) -> Array:
    """Acceleration in the global frame from an IMU's body-frame specific force: ``R f - [0, 0, g]``.

    An accelerometer at rest reads ``+g`` up in the body frame, so gravity is removed after the rotation.
    """
    acc = to_global(R, specific_force)
    acc[..., 2] -= GRAVITY
    return acc


def _rotated(x: _Column, y: _Column, cos: _Column | float, sin: _Column | float) -> tuple[_Column, _Column]:
    # The single definition behind rotate_z and rotate_z_expr (numpy arrays and polars expressions alike).
    return x * cos - y * sin, x * sin + y * cos


def rotate_z(x: npt.ArrayLike, y: npt.ArrayLike, alpha: npt.ArrayLike) -> tuple[Array, Array]:
    """Rotate horizontal vector components by ``alpha`` (rad, counter-clockwise) about global z (eqs 6.6-6.10).

    This is the rotation augmentation of the thesis: rotating the global frame's data by ``alpha`` turns
    ``(x, y)`` into ``(x cos a - y sin a, x sin a + y cos a)`` and adds ``alpha`` to the yaw.
    """
    a = np.asarray(alpha, dtype=np.float64)
    return _rotated(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64), np.cos(a), np.sin(a))


def rotate_z_expr(x: pl.Expr, y: pl.Expr, alpha: pl.Expr | float) -> tuple[pl.Expr, pl.Expr]:
    """:func:`rotate_z` as polars expressions (``alpha`` a column expression or a constant)."""
    import polars as pl

    if isinstance(alpha, pl.Expr):
        return _rotated(x, y, alpha.cos(), alpha.sin())
    return _rotated(x, y, float(np.cos(alpha)), float(np.sin(alpha)))


def airspeed_constant_drag(
    drag_e: npt.ArrayLike, drag_n: npt.ArrayLike, *, rho: float = AIR_DENSITY, s_cd: float = 1.0
) -> tuple[Array, Array]:
    """Horizontal airspeed by the constant-drag law (eq 4.1), from the horizontal drag.

    ``|V_a| = sqrt(2 |D| / (rho S C_D))`` along ``D / |D|`` (drag points along the airspeed); zero drag gives
    zero airspeed. The wind is then ``p_dot - V_a`` (eq 2.6). Only the horizontal drag is used because only the
    horizontal wind is estimated and the vertical drag estimate carries the whole thrust error.
    """
    d_e = np.asarray(drag_e, dtype=np.float64)
    d_n = np.asarray(drag_n, dtype=np.float64)
    magnitude = np.hypot(d_e, d_n)
    speed = np.sqrt(2.0 * magnitude / (rho * s_cd))
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(magnitude > 0.0, speed / magnitude, 0.0)
    return d_e * scale, d_n * scale


_WGS84_A = 6_378_137.0
_WGS84_E2 = 6.694_379_990_14e-3


def _radii(lat0_deg: float) -> tuple[float, float]:
    """Meridian and prime-vertical radii of curvature of WGS84 at a latitude."""
    s = np.sin(np.deg2rad(lat0_deg))
    w = np.sqrt(1.0 - _WGS84_E2 * s * s)
    return _WGS84_A * (1.0 - _WGS84_E2) / w**3, _WGS84_A / w


def geodetic_to_enu(
    lat: npt.ArrayLike, lon: npt.ArrayLike, alt: npt.ArrayLike, origin: tuple[float, float, float]
) -> Array:
    """Local ENU metres from a site origin (lat, lon deg, alt m), tangent-plane approximation.

    Within a few hundred metres of the origin (a flight campaign site) the error is below a millimetre.
    """
    lat0, lon0, alt0 = origin
    meridian, normal = _radii(lat0)
    east = np.deg2rad(np.asarray(lon, dtype=np.float64) - lon0) * (normal + alt0) * np.cos(np.deg2rad(lat0))
    north = np.deg2rad(np.asarray(lat, dtype=np.float64) - lat0) * (meridian + alt0)
    up = np.asarray(alt, dtype=np.float64) - alt0
    return np.stack(np.broadcast_arrays(east, north, up), axis=-1)


def enu_to_geodetic(enu: Array, origin: tuple[float, float, float]) -> tuple[Array, Array, Array]:
    """The inverse of :func:`geodetic_to_enu`: latitude, longitude (deg) and altitude (m)."""
    lat0, lon0, alt0 = origin
    meridian, normal = _radii(lat0)
    lat = lat0 + np.rad2deg(enu[..., 1] / (meridian + alt0))
    lon = lon0 + np.rad2deg(enu[..., 0] / ((normal + alt0) * np.cos(np.deg2rad(lat0))))
    return lat, lon, enu[..., 2] + alt0
