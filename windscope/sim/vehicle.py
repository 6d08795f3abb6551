"""Rigid-body quadrotor dynamics, its aerodynamics and a cascaded position/attitude controller.

Several flights are integrated at once (a batch axis first), which keeps a 150-minute campaign inside a
couple of minutes of numpy on two cores. The aerodynamic force is what the wind observers must learn, so
it is deliberately not a constant drag coefficient: anisotropic quadratic body drag, rotor momentum drag
proportional to airspeed and rotor speed, translational lift and a tilt-dependent normal force.

Sign convention (thesis eq 2.1): ``m a = [0, 0, -m g] + R [0, 0, F] - D`` with ``F = k sum(omega^2)``;
``drag`` below is ``D``, so the aerodynamic force on the vehicle is ``-D``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from windscope.physics import GRAVITY, RPM_TO_RAD_S

__all__ = ["Trajectory", "VehicleParams", "body_drag", "simulate_batch"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class VehicleParams:
    """Plant and controller parameters (defaults: a 3.2 kg DJI Matrice 100-class quad, as in the thesis).

    ``rotor_count`` may be 4 (ArduPilot quad-X order) or any even number from 6 (rotors evenly spaced,
    alternating spin). ``rotor_noise_rpm`` is an independent fluctuation of each rotor's speed and
    ``common_rotor_noise_rpm`` one shared by all (supply ripple), both Gauss-Markov with
    ``rotor_noise_time_s``: real speed changes that the IMU feels, not logger noise. ``vertical_gain_scale``
    slows (below 1) the altitude loop relative to the horizontal one. ``rcou_mapping`` is how the logged motor
    command (PWM) follows the commanded rotor: ``"speed"`` (linear in rotor speed) or ``"thrust"`` (ArduPilot's
    thrust curve, ``thrust = (1 - expo) t + expo t^2`` of the throttle ``t``, with ``thrust_expo`` as
    ``MOT_THST_EXPO``; 0 makes PWM linear in thrust).
    """

    name: str = "simulated DJI Matrice 100-class quad (Pixhawk)"
    mass_kg: float = 3.2
    thrust_constant: float = 3.41e-5  # N s^2 per rotor
    rotor_count: int = 4
    spin: tuple[int, ...] = (1, 1, -1, -1)  # ArduPilot quad-X: motors 1, 2 counter-clockwise
    arm_m: float = 0.325
    inertia: tuple[float, float, float] = (0.08, 0.08, 0.14)
    torque_per_thrust_m: float = 0.016
    rotor_time_constant_s: float = 0.04
    rpm_max: float = 7000.0
    rpm_idle: float = 1400.0
    air_density: float = 1.225
    # Aerodynamics.
    body_drag_area_m2: tuple[float, float, float] = (0.15, 0.20, 0.25)  # C_D * S along body x, y, z
    rotor_drag_coefficient: float = 4.0e-4  # N per (m/s) per (rad/s of summed rotor speed)
    translational_lift: float = 0.012  # N per (m/s)^2 of in-plane airspeed, upward
    tilt_normal_area_m2: float = 0.06  # C_N * S of the body normal force ~ sin(2 alpha)
    # Controller.
    pos_gain: float = 1.2
    vel_gain: float = 2.2
    int_gain: float = 0.35
    att_bandwidth: float = 9.0
    max_tilt_deg: float = 40.0
    vertical_gain_scale: float = 1.0
    # Rotor speed fluctuations and the motor-command mapping.
    rotor_noise_rpm: float = 0.0
    common_rotor_noise_rpm: float = 0.0
    rotor_noise_time_s: float = 0.1
    rcou_mapping: str = "speed"
    thrust_expo: float = 0.0

    def motor_positions(self) -> Array:
        """Rotor (x, y), FLU body frame.

        A quad is in ArduPilot quad-X order (front-right, back-left, front-left, back-right); other counts are
        evenly spaced counter-clockwise from half a spacing right of the nose.
        """
        if self.rotor_count == 4:
            a = self.arm_m / np.sqrt(2.0)
            return np.array([[a, -a], [-a, a], [a, a], [-a, -a]])
        angles = -np.pi / self.rotor_count + 2.0 * np.pi * np.arange(self.rotor_count) / self.rotor_count
        return np.stack([self.arm_m * np.cos(angles), self.arm_m * np.sin(angles)], -1)

    def mixer(self) -> Array:
        """Matrix mapping rotor thrusts to [F, tau_x, tau_y, tau_z]."""
        xy = self.motor_positions()
        spin = np.asarray(self.spin, dtype=np.float64)
        return np.stack([np.ones(self.rotor_count), xy[:, 1], -xy[:, 0], -spin * self.torque_per_thrust_m])

    def pwm(self, omega: Array) -> Array:
        """The logged motor command (PWM, us) for commanded rotor speeds (rad/s); 1000 when stopped."""
        fraction = np.clip(omega / (self.rpm_max * RPM_TO_RAD_S), 0, 1)
        if self.rcou_mapping == "thrust":
            thrust = fraction**2
            expo = self.thrust_expo
            # Invert thrust = (1 - expo) t + expo t^2 for the throttle t.
            fraction = thrust if expo == 0 else (np.sqrt((1 - expo) ** 2 + 4 * expo * thrust) - (1 - expo)) / (2 * expo)
        elif self.rcou_mapping != "speed":
            raise ValueError(f"rcou_mapping {self.rcou_mapping!r}: use 'speed' or 'thrust'")
        return np.asarray(np.where(omega > 1.0, 1100.0 + 800.0 * fraction, 1000.0), dtype=np.float64)


def body_drag(params: VehicleParams, airspeed_body: Array, omega_sum: Array) -> Array:
    """``D`` in the body frame for airspeed (FLU, the vehicle's velocity relative to the air) and summed rotor speed."""
    v = airspeed_body
    speed = np.sqrt(np.sum(v * v, axis=-1))
    half_rho = 0.5 * params.air_density
    drag = half_rho * speed[..., None] * np.asarray(params.body_drag_area_m2) * v
    in_plane_sq = v[..., 0] ** 2 + v[..., 1] ** 2
    drag[..., 0] += params.rotor_drag_coefficient * omega_sum * v[..., 0]
    drag[..., 1] += params.rotor_drag_coefficient * omega_sum * v[..., 1]
    alpha = np.arctan2(v[..., 2], np.sqrt(in_plane_sq))
    drag[..., 2] += half_rho * params.tilt_normal_area_m2 * np.sin(2.0 * alpha) * speed**2
    drag[..., 2] -= params.translational_lift * in_plane_sq
    return np.asarray(drag, dtype=np.float64)


_NEXT = np.array([1, 2, 0])
_PREV = np.array([2, 0, 1])


def _cross(a: Array, b: Array) -> Array:
    """Row-wise cross product of (n, 3) arrays; np.cross costs ten times more on small batches."""
    return a[:, _NEXT] * b[:, _PREV] - a[:, _PREV] * b[:, _NEXT]


def _quat_to_matrix(q: Array) -> Array:
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    out = np.empty((len(q), 3, 3))
    out[:, 0, 0] = 1 - 2 * (y * y + z * z)
    out[:, 0, 1] = 2 * (x * y - w * z)
    out[:, 0, 2] = 2 * (x * z + w * y)
    out[:, 1, 0] = 2 * (x * y + w * z)
    out[:, 1, 1] = 1 - 2 * (x * x + z * z)
    out[:, 1, 2] = 2 * (y * z - w * x)
    out[:, 2, 0] = 2 * (x * z - w * y)
    out[:, 2, 1] = 2 * (y * z + w * x)
    out[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def _yaw_quat(yaw: Array) -> Array:
    half = 0.5 * yaw
    return np.stack([np.cos(half), np.zeros_like(half), np.zeros_like(half), np.sin(half)], -1)


@dataclass
class Trajectory:
    """Recorded true state at every simulation step, shape (steps, batch, ...)."""

    dt: float
    pos: Array
    vel: Array
    acc: Array  # kinematic acceleration, ENU
    rot: Array  # (steps, batch, 3, 3) body to ENU
    rates: Array  # body angular rate, FLU
    omega: Array  # rotor speeds, rad/s
    omega_cmd: Array  # commanded rotor speeds (what the flight controller outputs), rad/s
    wind: Array  # at the vehicle, ENU
    drag: Array  # D, ENU (eq 2.1 sign)
    airborne: npt.NDArray[np.bool_]
    desired_rot: Array = field(repr=False)


WindAt = Callable[[int, Array], Array]


def simulate_batch(
    params: VehicleParams,
    ref_pos: Array,
    ref_vel: Array,
    ref_acc: Array,
    ref_yaw: Array,
    armed: npt.NDArray[np.bool_],
    controlled: npt.NDArray[np.bool_],
    wind_at: WindAt,
    dt: float,
    start_pos: Array,
    start_yaw: Array,
    rotor_noise: Array | None = None,
) -> Trajectory:
    """Integrate a batch of flights with semi-implicit Euler at ``dt``.

    References have shape (steps, batch, ...); ``wind_at(step, pos)`` returns the wind (batch, 3) at that
    step for positions (batch, 3); ``rotor_noise`` (steps, batch, rotors), rad/s, is added to the rotors'
    speeds while they turn.
    """
    steps, batch = ref_pos.shape[:2]
    m, k = params.mass_kg, params.thrust_constant
    inertia = np.asarray(params.inertia)
    mixer = params.mixer()
    mixer_inv = np.linalg.inv(mixer) if mixer.shape[0] == mixer.shape[1] else np.linalg.pinv(mixer)
    omega_max = params.rpm_max * RPM_TO_RAD_S
    omega_idle = params.rpm_idle * RPM_TO_RAD_S
    kr = inertia * params.att_bandwidth**2
    kw = inertia * 2.0 * 0.8 * params.att_bandwidth
    max_tilt = np.deg2rad(params.max_tilt_deg)
    gvec = np.array([0.0, 0.0, GRAVITY])
    torque_map = mixer[1:].T  # rotor thrusts -> body torques
    gains = np.array([1.0, 1.0, params.vertical_gain_scale])
    pos_gain, vel_gain, int_gain = params.pos_gain * gains, params.vel_gain * gains, params.int_gain * gains
    headings = np.stack([np.cos(ref_yaw), np.sin(ref_yaw), np.zeros_like(ref_yaw)], -1)

    pos = start_pos.astype(np.float64).copy()
    vel = np.zeros((batch, 3))
    quat = _yaw_quat(start_yaw)
    rates = np.zeros((batch, 3))
    omega = np.zeros((batch, params.rotor_count))
    integral = np.zeros((batch, 3))
    on_ground = np.ones(batch, dtype=bool)

    out = Trajectory(
        dt=dt,
        pos=np.empty((steps, batch, 3)),
        vel=np.empty((steps, batch, 3)),
        acc=np.empty((steps, batch, 3)),
        rot=np.empty((steps, batch, 3, 3)),
        rates=np.empty((steps, batch, 3)),
        omega=np.empty((steps, batch, params.rotor_count)),
        omega_cmd=np.empty((steps, batch, params.rotor_count)),
        wind=np.empty((steps, batch, 3)),
        drag=np.empty((steps, batch, 3)),
        airborne=np.empty((steps, batch), dtype=bool),
        desired_rot=np.empty((steps, batch, 3, 3)),
    )
    for i in range(steps):
        rot = _quat_to_matrix(quat)
        wind = wind_at(i, pos)
        # Outer loop: position -> desired thrust vector (ENU).
        ctrl = controlled[i]
        err_p = ref_pos[i] - pos
        err_v = ref_vel[i] - vel
        integrating = ctrl & ~on_ground
        integral[integrating] = np.clip(integral[integrating] + err_p[integrating] * dt, -4.0, 4.0)
        acc_cmd = ref_acc[i] + pos_gain * err_p + vel_gain * err_v + int_gain * integral
        thrust_vec = m * (acc_cmd + gvec)
        thrust_vec[:, 2] = np.maximum(thrust_vec[:, 2], 0.3 * m * GRAVITY)
        horiz = np.sqrt(thrust_vec[:, 0] ** 2 + thrust_vec[:, 1] ** 2)
        limit = thrust_vec[:, 2] * np.tan(max_tilt)
        scale = np.where(horiz > limit, limit / np.maximum(horiz, 1e-9), 1.0)
        thrust_vec[:, :2] *= scale[:, None]
        b3 = thrust_vec / np.linalg.norm(thrust_vec, axis=-1, keepdims=True)
        b2 = _cross(b3, headings[i])
        b2 /= np.linalg.norm(b2, axis=-1, keepdims=True)
        rot_des = np.empty((batch, 3, 3))
        rot_des[:, :, 0] = _cross(b2, b3)
        rot_des[:, :, 1] = b2
        rot_des[:, :, 2] = b3
        collective = (thrust_vec * rot[:, :, 2]).sum(-1)
        # Inner loop: geometric attitude control.
        e_half = np.matmul(rot_des.transpose(0, 2, 1), rot)
        e_mat = e_half - e_half.transpose(0, 2, 1)
        e_rot = 0.5 * e_mat[:, [2, 0, 1], [1, 2, 0]]
        gyroscopic = _cross(rates, inertia * rates)
        torque = -kr * e_rot - kw * rates + gyroscopic
        wrench = np.concatenate([collective[:, None], torque], axis=-1)
        thrusts = wrench @ mixer_inv.T
        omega_cmd = np.sqrt(np.clip(thrusts, k * omega_idle**2, k * omega_max**2) / k)
        omega_cmd = np.where(ctrl[:, None], omega_cmd, np.where(armed[i][:, None], omega_idle, 0.0))
        # Forces.
        # The fluctuation rides on the response to the command; it does not feed back into the motor state.
        spinning = omega if rotor_noise is None else np.where(omega > 0.0, np.maximum(omega + rotor_noise[i], 0.0), 0.0)
        rotor_thrust = k * spinning * spinning
        total_thrust = rotor_thrust.sum(-1)
        airspeed_body = np.matmul((vel - wind)[:, None, :], rot)[:, 0]
        drag_b = body_drag(params, airspeed_body, spinning.sum(-1))
        drag = np.matmul(rot, drag_b[:, :, None])[:, :, 0]
        acc = (rot[:, :, 2] * total_thrust[:, None] - drag) / m - gvec
        body_torque = rotor_thrust @ torque_map
        # Ground contact: the ground pushes back while the net force points into it.
        resting = on_ground & (acc[:, 2] <= 0.0)
        acc[resting] = 0.0
        out.pos[i], out.vel[i], out.acc[i], out.rot[i] = pos, vel, acc, rot
        out.rates[i], out.omega[i], out.wind[i], out.drag[i] = rates, spinning, wind, drag
        out.airborne[i] = ~resting
        out.desired_rot[i] = rot_des
        out.omega_cmd[i] = omega_cmd
        # Integrate.
        vel = vel + acc * dt
        pos = pos + vel * dt
        touching = pos[:, 2] <= 0.0
        pos[touching, 2] = 0.0
        vel[touching] = 0.0
        on_ground = touching
        ang_acc = (body_torque - gyroscopic) / inertia
        rates = np.where(resting[:, None], 0.0, rates + ang_acc * dt)
        wx, wy, wz = rates[:, 0], rates[:, 1], rates[:, 2]
        qw, qx, qy, qz = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
        dq = np.empty_like(quat)
        dq[:, 0] = -qx * wx - qy * wy - qz * wz
        dq[:, 1] = qw * wx + qy * wz - qz * wy
        dq[:, 2] = qw * wy - qx * wz + qz * wx
        dq[:, 3] = qw * wz + qx * wy - qy * wx
        quat = quat + dq * (0.5 * dt)
        quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
        omega = omega + (omega_cmd - omega) * (dt / params.rotor_time_constant_s)
    return out
