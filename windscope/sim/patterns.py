"""Reference trajectories of the flight patterns, 5-10 m from the anemometer.

The thesis flew hover, circle and square. ``figure8`` (a figure-eight of two touching circles) is periodic like
the circle, so a time match over it sees several correlation peaks; ``steady`` holds one spot and one altitude
for the whole pattern, the weakest signal a time match can meet.

Every flight has the same phases: on the ground disarmed, armed with the rotors at idle, a climb to the
flight altitude, a transit to the pattern, the pattern itself, a transit home and a descent to touch-down,
then disarmed again. The reference is built at the simulation rate as raw piecewise motion and smoothed
forward-backward so that velocity and acceleration references (its derivatives) stay feasible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from windscope.errors import SimulationError

__all__ = ["PATTERNS", "PatternPlan", "Reference", "build_reference"]

Array = npt.NDArray[np.float64]
PATTERNS = ("hover", "circle", "square", "figure8", "steady")

PRE_ARM_S = 20.0
SPOOL_S = 2.0
CLIMB_RATE = 1.0
DESCENT_RATE = 0.6
TRANSIT_SPEED = 2.0
DISARM_AFTER_S = 3.0


@dataclass(frozen=True)
class PatternPlan:
    """What one flight flies, relative to the reference anemometer at ``center`` (ENU m)."""

    pattern: str
    airborne_s: float
    altitude_m: float
    speed_mps: float  # ground speed of circle legs and square legs (hover: unused)
    radius_m: float  # circle radius, square half-side, hover distance from the anemometer
    heading_deg: float  # compass heading held during the pattern (clockwise from North)
    downwind_deg: float  # compass bearing the wind blows toward, to keep the hover out of the downwash path
    center: tuple[float, float]
    home: tuple[float, float]


@dataclass
class Reference:
    """Position, velocity, acceleration and yaw references at the simulation rate, and the phase flags."""

    dt: float
    pos: Array  # (n, 3)
    vel: Array
    acc: Array
    yaw: Array  # ENU yaw, rad
    armed: npt.NDArray[np.bool_]
    controlled: npt.NDArray[np.bool_]
    arm_s: float
    takeoff_s: float
    pattern_start_s: float
    pattern_end_s: float
    disarm_s: float


def _segment(start: Array, end: Array, speed: float, dt: float) -> Array:
    """Points from start to end at constant speed (excluding start)."""
    distance = float(np.linalg.norm(end - start))
    n = max(int(np.ceil(distance / (speed * dt))), 1)
    frac = np.arange(1, n + 1) / n
    return start + frac[:, None] * (end - start)


def _hold(point: Array, seconds: float, dt: float) -> Array:
    return np.repeat(point[None, :], max(int(round(seconds / dt)), 1), axis=0)


def _circle(plan: PatternPlan, seconds: float, dt: float, rng: np.random.Generator) -> Array:
    n = int(round(seconds / dt))
    t = np.arange(n) * dt
    ramp = np.clip(t / 6.0, 0.0, 1.0) * np.clip((seconds - t) / 6.0, 0.0, 1.0)
    # Alternate the sense of rotation every few laps so that both directions are in the data.
    lap_s = 2.0 * np.pi * plan.radius_m / plan.speed_mps
    sense = np.where((t // (3.0 * lap_s)) % 2 == 0, 1.0, -1.0)
    start_angle = rng.uniform(0, 2 * np.pi)
    rate = sense * ramp * plan.speed_mps / plan.radius_m
    angle = start_angle + np.cumsum(rate) * dt
    cx, cy = plan.center
    return np.stack(
        [cx + plan.radius_m * np.cos(angle), cy + plan.radius_m * np.sin(angle), np.full(n, plan.altitude_m)], -1
    )


def _figure8(plan: PatternPlan, seconds: float, dt: float, rng: np.random.Generator) -> Array:
    """Two circles of ``radius_m`` touching at the centre, flown one clockwise and one anticlockwise."""
    n = int(round(seconds / dt))
    t = np.arange(n) * dt
    ramp = np.clip(t / 6.0, 0.0, 1.0) * np.clip((seconds - t) / 6.0, 0.0, 1.0)
    phase = rng.uniform(0, 2 * np.pi) + np.cumsum(ramp * plan.speed_mps / plan.radius_m) * dt
    # The parameter runs over two laps: the first circle, then the second in the other sense.
    lobe = np.where(np.mod(phase, 4 * np.pi) < 2 * np.pi, 1.0, -1.0)
    cx, cy = plan.center
    east = cx + lobe * plan.radius_m * (1.0 - np.cos(phase))
    north = cy + plan.radius_m * np.sin(phase)
    return np.stack([east, north, np.full(n, plan.altitude_m)], -1)


def _steady(plan: PatternPlan, seconds: float, dt: float, rng: np.random.Generator) -> Array:
    """One spot downwind of the anemometer, held at one altitude for the whole pattern."""
    bearing = np.deg2rad(plan.downwind_deg)
    spot = np.array(plan.center) + plan.radius_m * np.array([np.sin(bearing), np.cos(bearing)])
    return _hold(np.array([*spot, plan.altitude_m]), seconds, dt)


def _square_leg(a: Array, b: Array, vmax: float, accel: float, dt: float) -> Array:
    """A trapezoidal-speed straight leg from a to b."""
    length = float(np.linalg.norm(b - a))
    t_acc = vmax / accel
    if accel * t_acc**2 > length:  # triangle profile
        t_acc = np.sqrt(length / accel)
        vmax = accel * t_acc
    t_cruise = (length - accel * t_acc**2) / vmax
    total = 2 * t_acc + t_cruise
    t = np.arange(1, int(np.ceil(total / dt)) + 1) * dt
    t = np.minimum(t, total)
    s = np.where(
        t < t_acc,
        0.5 * accel * t**2,
        np.where(
            t < t_acc + t_cruise,
            0.5 * accel * t_acc**2 + vmax * (t - t_acc),
            length - 0.5 * accel * np.maximum(total - t, 0.0) ** 2,
        ),
    )
    return np.asarray(a + (s / length)[:, None] * (b - a), dtype=np.float64)


def _square(plan: PatternPlan, seconds: float, dt: float, rng: np.random.Generator) -> Array:
    cx, cy = plan.center
    r = plan.radius_m
    corners = np.array([[cx + r, cy + r], [cx - r, cy + r], [cx - r, cy - r], [cx + r, cy - r]])
    if rng.random() < 0.5:
        corners = corners[::-1]
    corners = np.column_stack([corners, np.full(4, plan.altitude_m)])
    pieces = [corners[:1]]
    total = 0
    i = 0
    target = int(round(seconds / dt))
    while total < target:
        a, b = corners[i % 4], corners[(i + 1) % 4]
        leg = _square_leg(a, b, plan.speed_mps, 2.0, dt)
        pause = _hold(b, 1.0, dt)
        pieces += [leg, pause]
        total += len(leg) + len(pause)
        i += 1
    return np.concatenate(pieces)[:target]


def _hover(plan: PatternPlan, seconds: float, dt: float, rng: np.random.Generator) -> Array:
    """Hover downwind of the anemometer, stepping to a nearby spot every couple of minutes."""
    bearing = np.deg2rad(plan.downwind_deg)
    direction = np.array([np.sin(bearing), np.cos(bearing)])  # compass bearing -> (east, north)
    base = np.array(plan.center) + plan.radius_m * direction
    pieces = []
    total = 0
    target = int(round(seconds / dt))
    point = np.array([*base, plan.altitude_m])
    while total < target:
        dwell = _hold(point, rng.uniform(90.0, 150.0), dt)
        pieces.append(dwell)
        total += len(dwell)
        jitter = rng.uniform(-2.0, 2.0, 2)
        nxt = np.array([*(base + jitter), plan.altitude_m + rng.uniform(-0.3, 0.3)])
        move = _segment(point, nxt, 0.8, dt)
        pieces.append(move)
        total += len(move)
        point = nxt
    return np.concatenate(pieces)[:target]


def _altitude_steps(n: int, dt: float, rng: np.random.Generator, altitude: float) -> Array:
    """Climbs and descents of half a metre to a metre every 30-60 s, as pilots reposition (and as clocks need).

    Each change of level is flown at the climb rate; changes are 30 s apart and last at most a second or so,
    so every ramp ends before the next begins.
    """
    out = np.zeros(n)
    t = np.arange(n) * dt
    level = 0.0
    k = int(rng.uniform(10.0, 30.0) / dt)
    while k < n:
        step = rng.uniform(0.5, 1.0) * (1.0 if level <= 0.0 else -1.0)
        new_level = float(np.clip(level + step, 2.0 - altitude, 5.0 - altitude))
        ramp = np.clip((t[k:] - t[k] + dt) * CLIMB_RATE, 0.0, abs(new_level - level))
        out[k:] = level + np.sign(new_level - level) * ramp
        level = new_level
        k += int(rng.uniform(30.0, 60.0) / dt)
    return out


def _pattern_start(plan: PatternPlan, seconds: float, dt: float, rng: np.random.Generator) -> Array:
    if plan.pattern == "hover":
        path = _hover(plan, seconds, dt, rng)
    elif plan.pattern == "circle":
        path = _circle(plan, seconds, dt, rng)
    elif plan.pattern == "square":
        path = _square(plan, seconds, dt, rng)
    elif plan.pattern == "figure8":
        path = _figure8(plan, seconds, dt, rng)
    elif plan.pattern == "steady":
        return _steady(plan, seconds, dt, rng)  # no repositioning in height either
    else:
        raise SimulationError(f"unknown flight pattern {plan.pattern!r}; choose one of {', '.join(PATTERNS)}")
    path[:, 2] += _altitude_steps(len(path), dt, rng, plan.altitude_m)
    return path


def _smooth(x: Array, dt: float, sigma_s: float) -> Array:
    """Zero-phase Gaussian smoothing along time, with the ends held at their values."""
    half = int(np.ceil(4 * sigma_s / dt))
    offsets = np.arange(-half, half + 1) * dt
    kernel = np.exp(-0.5 * (offsets / sigma_s) ** 2)
    kernel /= kernel.sum()
    padded = np.concatenate([np.repeat(x[:1], half, 0), x, np.repeat(x[-1:], half, 0)])
    return np.stack([np.convolve(padded[:, j], kernel, mode="valid") for j in range(x.shape[1])], axis=-1)


def build_reference(plan: PatternPlan, dt: float, total_s: float, rng: np.random.Generator) -> Reference:
    """The full reference of one flight over ``total_s`` seconds of simulation (the rest is on the ground)."""
    if plan.pattern not in PATTERNS:
        raise SimulationError(f"unknown flight pattern {plan.pattern!r}; choose one of {', '.join(PATTERNS)}")
    home = np.array([*plan.home, 0.0])
    up = np.array([*plan.home, plan.altitude_m])
    climb = _segment(home, up, CLIMB_RATE, dt)
    descent_target = np.array([*plan.home, -0.4])
    descent_len = int(np.ceil((plan.altitude_m + 0.4) / (DESCENT_RATE * dt)))
    # Budget the pattern so the airborne time (take-off to touch-down) is about plan.airborne_s.
    transit_guess = 2 * 15.0 / TRANSIT_SPEED
    pattern_s = plan.airborne_s - len(climb) * dt - plan.altitude_m / DESCENT_RATE - transit_guess
    if pattern_s < 10.0:
        raise SimulationError(
            f"a {plan.airborne_s:.0f} s flight is too short for take-off, transit and landing; give at least 60 s"
        )
    pattern = _pattern_start(plan, pattern_s, dt, rng)
    transit_in = _segment(up, pattern[0], TRANSIT_SPEED, dt)
    transit_out = _segment(pattern[-1], up, TRANSIT_SPEED, dt)
    descent = _segment(up, descent_target, DESCENT_RATE, dt)[:descent_len]
    n_pre = int(round((PRE_ARM_S + SPOOL_S) / dt))
    flying = np.concatenate([climb, transit_in, pattern, transit_out, descent])
    n_total = int(round(total_s / dt))
    n_disarm = n_pre + len(flying) + int(round(DISARM_AFTER_S / dt))
    if n_disarm + int(round(5.0 / dt)) > n_total:
        raise SimulationError("simulation window too short for the flight plan")
    pos = np.concatenate(
        [np.repeat(home[None], n_pre, 0), flying, np.repeat(descent_target[None], n_total - n_pre - len(flying), 0)]
    )
    pos = _smooth(pos, dt, 0.2)
    vel = np.gradient(pos, dt, axis=0)
    acc = np.gradient(vel, dt, axis=0)
    heading = np.deg2rad(plan.heading_deg)
    yaw = np.full(n_total, np.pi / 2 - heading)
    steps = np.arange(n_total)
    n_arm = int(round(PRE_ARM_S / dt))
    armed = (steps >= n_arm) & (steps < n_disarm)
    controlled = (steps >= n_pre) & (steps < n_disarm)
    n_pattern = n_pre + len(climb) + len(transit_in)
    return Reference(
        dt=dt,
        pos=pos,
        vel=vel,
        acc=acc,
        yaw=yaw,
        armed=armed,
        controlled=controlled,
        arm_s=n_arm * dt,
        takeoff_s=n_pre * dt,
        pattern_start_s=n_pattern * dt,
        pattern_end_s=(n_pattern + len(pattern)) * dt,
        disarm_s=n_disarm * dt,
    )
