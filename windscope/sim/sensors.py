"""Sensor and clock models: what each device would have logged of a simulated flight, on its own clock.

Every function takes the flight's true trajectory on the simulation grid (UTC ns) and returns the columns
its device writes, stamped on the device's clock through a :class:`~windscope.ingest.clock.ClockModel`
(the truth that ``truth/clocks.json`` records). Noise levels are :class:`~windscope.sim.config.NoiseConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from windscope.ingest.clock import ClockModel
from windscope.ingest.gpstime import SECONDS_PER_WEEK, utc_to_gps_ns
from windscope.physics import GRAVITY, RPM_TO_RAD_S, enu_to_geodetic, euler_from_matrix
from windscope.sim.config import NoiseConfig, RateConfig
from windscope.sim.vehicle import VehicleParams

__all__ = [
    "FlightTrack",
    "GnssSolution",
    "Sampler",
    "anemometer_stamps",
    "device_grid",
    "gauss_markov",
    "gnss_solution",
    "pixhawk_logs",
    "rotor_noise",
    "rpm_counts",
]

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass
class FlightTrack:
    """The true state of one flight on the simulation grid (``utc_ns`` of each step)."""

    utc_ns: IntArray
    pos: Array
    vel: Array
    acc: Array
    rot: Array
    rates: Array
    omega: Array
    omega_cmd: Array
    wind: Array
    drag: Array
    airborne: npt.NDArray[np.bool_]
    desired_rot: Array


class Sampler:
    """Linear interpolation of grid arrays at arbitrary UTC times (index and weights computed once)."""

    def __init__(self, grid_ns: IntArray, query_ns: IntArray) -> None:
        step = grid_ns[1] - grid_ns[0]
        pos = (query_ns - grid_ns[0]) / step
        self.index = np.clip(np.floor(pos).astype(np.int64), 0, len(grid_ns) - 2)
        self.frac = np.clip(pos - self.index, 0.0, 1.0)

    def held(self, values: Array) -> Array:
        """The value of the last grid step at or before each query (a zero-order hold)."""
        return np.asarray(values[self.index + (self.frac >= 1.0)], dtype=np.float64)

    def of(self, values: Array) -> Array:
        shape = (-1,) + (1,) * (values.ndim - 1)
        w = self.frac.reshape(shape)
        return np.asarray(values[self.index] * (1.0 - w) + values[self.index + 1] * w, dtype=np.float64)


def gauss_markov(rng: np.random.Generator, n: int, dt: float, sigma: float, tau: float, dims: int = 1) -> Array:
    """A stationary first-order Gauss-Markov process: standard deviation ``sigma``, correlation time ``tau``.

    A plain recursion: series here are a few thousand samples, and the closed form loses precision.
    """
    phi = np.exp(-dt / tau)
    drive = rng.standard_normal((n, dims)) * sigma * np.sqrt(1.0 - phi * phi)
    out = np.empty((n, dims))
    out[0] = rng.standard_normal(dims) * sigma
    for k in range(1, n):
        out[k] = phi * out[k - 1] + drive[k]
    return out


def device_grid(clock: ClockModel, start_utc_ns: int, end_utc_ns: int, period_ns: int, first_ns: int) -> IntArray:
    """Device stamps every ``period_ns`` from ``first_ns`` (device clock) within a UTC window."""
    first_device = int(clock.to_device(np.array([start_utc_ns]))[0])
    last_device = int(clock.to_device(np.array([end_utc_ns]))[0])
    start = first_ns + max(0, -(-(first_device - first_ns) // period_ns)) * period_ns
    return np.arange(start, last_device, period_ns, dtype=np.int64)


@dataclass
class GnssSolution:
    """The rover's navigation solution at its epochs (exact GPS-time multiples of its period)."""

    epoch_utc_ns: IntArray
    lat: Array
    lon: Array
    alt_msl: Array
    vel_enu: Array
    h_acc: Array
    v_acc: Array
    s_acc: Array
    carr_soln: npt.NDArray[np.int64]
    num_sv: npt.NDArray[np.int64]


def gnss_solution(
    rng: np.random.Generator,
    track: FlightTrack,
    origin: tuple[float, float, float],
    rate_hz: float,
    noise: NoiseConfig,
) -> GnssSolution:
    """RTK solution at GPS-time epochs: slowly wandering position error, white velocity noise, some RTK float."""
    period = int(round(1e9 / rate_hz))
    gps = utc_to_gps_ns(track.utc_ns[[0, -1]])
    first_epoch = (gps[0] // period + 1) * period
    epochs_gps = np.arange(first_epoch, gps[1] - period, period, dtype=np.int64)
    epochs = epochs_gps - (gps[0] - track.utc_ns[0])
    sample = Sampler(track.utc_ns, epochs)
    n = len(epochs)
    dt = 1.0 / rate_hz
    # RTK float for a stretch in about a third of the flights, with a larger, faster-wandering error.
    carr = np.full(n, 2, dtype=np.int64)
    if rng.random() < 0.35:
        start = rng.integers(0, max(n - 1, 1))
        carr[start : start + rng.integers(50, 400)] = 1
    scale = np.where(carr == 2, 1.0, 3.0)[:, None]
    pos_err = gauss_markov(rng, n, dt, 1.0, 30.0, 3) * np.array([noise.gnss_pos_h, noise.gnss_pos_h, noise.gnss_pos_v])
    pos = sample.of(track.pos) + pos_err * scale
    vel_noise = rng.standard_normal((n, 3)) * np.array([noise.gnss_vel_h, noise.gnss_vel_h, noise.gnss_vel_v])
    vel = sample.of(track.vel) + vel_noise * scale
    lat, lon, alt = enu_to_geodetic(pos, origin)
    h_acc = (0.3 + 0.05 * rng.standard_normal(n)) * scale[:, 0]
    return GnssSolution(
        epoch_utc_ns=epochs,
        lat=lat,
        lon=lon,
        alt_msl=alt,
        vel_enu=vel,
        h_acc=np.abs(h_acc),
        v_acc=np.abs(h_acc * 1.5),
        s_acc=np.abs(0.1 + 0.02 * rng.standard_normal(n)) * scale[:, 0],
        carr_soln=carr,
        num_sv=rng.integers(17, 25, n),
    )


def _imu_columns(
    rng: np.random.Generator, track: FlightTrack, clock: ClockModel, stamps: IntArray, noise: NoiseConfig
) -> dict[str, Array]:
    utc = clock.to_utc(stamps)
    sample = Sampler(track.utc_ns, utc)
    rot = sample.of(track.rot)
    # The integrator holds step i's acceleration over [t_i, t_i+1]: sampled half a step earlier, the
    # interpolated acceleration is the derivative of the interpolated velocity (no half-step lag).
    half_step = (track.utc_ns[1] - track.utc_ns[0]) // 2
    acc = Sampler(track.utc_ns, utc - half_step).of(track.acc)
    specific = np.einsum("nji,nj->ni", rot, acc + np.array([0.0, 0.0, GRAVITY]))
    n = len(stamps)
    acc = specific + rng.standard_normal((n, 3)) * noise.imu_acc + rng.uniform(-1, 1, 3) * noise.imu_acc_bias
    gyr = sample.of(track.rates) + rng.standard_normal((n, 3)) * noise.imu_gyro
    gyr += rng.uniform(-1, 1, 3) * noise.imu_gyro_bias
    frd = np.array([1.0, -1.0, -1.0])  # FLU -> FRD, as ArduPilot logs
    acc, gyr = acc * frd, gyr * frd
    return {
        "TimeUS": stamps // 1000,
        "I": np.zeros(n),
        "GyrX": gyr[:, 0],
        "GyrY": gyr[:, 1],
        "GyrZ": gyr[:, 2],
        "AccX": acc[:, 0],
        "AccY": acc[:, 1],
        "AccZ": acc[:, 2],
        "T": 38.0 + 4.0 * np.linspace(0.0, 1.0, n) + rng.normal(0, 0.05, n),
        "GH": np.ones(n),
        "AH": np.ones(n),
        "GHz": np.full(n, 400.0),
        "AHz": np.full(n, 400.0),
    }


def _ned_degrees(rot: Array) -> tuple[Array, Array, Array]:
    roll, pitch, yaw = euler_from_matrix(rot)
    heading = np.mod(np.rad2deg(np.pi / 2 - yaw), 360.0)
    return np.rad2deg(roll), -np.rad2deg(pitch), heading


def pixhawk_logs(
    rng: np.random.Generator,
    track: FlightTrack,
    clock: ClockModel,
    solution: GnssSolution,
    gps_latency_s: float,
    rates: RateConfig,
    noise: NoiseConfig,
    origin: tuple[float, float, float],
    vehicle: VehicleParams,
) -> dict[str, dict[str, object]]:
    """Columns of IMU, ATT, GPS, BARO and RCOU as the flight controller logs them (pymavlink units)."""
    start, end = int(track.utc_ns[0]), int(track.utc_ns[-1])
    first = int(clock.d0_ns)
    imu_t = device_grid(clock, start, end, int(round(1e9 / rates.imu)), first)
    att_t = device_grid(clock, start, end, int(round(1e9 / rates.attitude)), first + 3_000_000)
    baro_t = device_grid(clock, start, end, int(round(1e9 / rates.baro)), first + 7_000_000)
    rcou_t = device_grid(clock, start, end, int(round(1e9 / rates.rcou)), first + 5_000_000)
    logs: dict[str, dict[str, object]] = {"IMU": dict(_imu_columns(rng, track, clock, imu_t, noise))}

    s = Sampler(track.utc_ns, clock.to_utc(att_t))
    n = len(att_t)
    att_err = gauss_markov(rng, n, 1.0 / rates.attitude, noise.attitude_deg, 20.0, 3)
    roll, pitch, heading = _ned_degrees(s.of(track.rot))
    des_roll, des_pitch, des_heading = _ned_degrees(s.of(track.desired_rot))
    logs["ATT"] = {
        "TimeUS": att_t // 1000,
        "DesRoll": des_roll,
        "Roll": roll + att_err[:, 0],
        "DesPitch": des_pitch,
        "Pitch": pitch + att_err[:, 1],
        "DesYaw": des_heading,
        "Yaw": np.mod(heading + att_err[:, 2], 360.0),
        "ErrRP": np.full(n, 0.02),
        "ErrYaw": np.full(n, 0.05),
        "AEKF": np.full(n, 3.0),
    }

    # GPS rows: the rover's epochs, logged by the flight controller after the receiver's latency.
    latency = gps_latency_s + rng.normal(0.0, 0.002, len(solution.epoch_utc_ns))
    logged_utc = solution.epoch_utc_ns + np.rint(np.maximum(latency, 0.01) * 1e9).astype(np.int64)
    keep = logged_utc < end
    gps_stamps = clock.to_device(logged_utc[keep])
    gps_ns = utc_to_gps_ns(solution.epoch_utc_ns[keep])
    week = gps_ns // (SECONDS_PER_WEEK * 1_000_000_000)
    gms = (gps_ns - week * SECONDS_PER_WEEK * 1_000_000_000) // 1_000_000
    m = int(keep.sum())
    vel = solution.vel_enu[keep]
    status = np.where(solution.carr_soln[keep] == 2, 6, 5)
    # The receiver needs a few seconds after power-on before its first fix: no time, no position.
    no_fix = (solution.epoch_utc_ns[keep] - start) < 3_000_000_000
    logs["GPS"] = {
        "TimeUS": gps_stamps // 1000,
        "I": np.zeros(m),
        "Status": np.where(no_fix, 1, status),
        "GMS": np.where(no_fix, 0, gms),
        "GWk": np.where(no_fix, 0, week),
        "NSats": np.where(no_fix, 0, solution.num_sv[keep]),
        "HDop": np.where(no_fix, 99.99, 0.7),
        "Lat": np.where(no_fix, 0.0, solution.lat[keep]),
        "Lng": np.where(no_fix, 0.0, solution.lon[keep]),
        "Alt": np.where(no_fix, 0.0, solution.alt_msl[keep]),
        "Spd": np.hypot(vel[:, 0], vel[:, 1]),
        "GCrs": np.mod(np.rad2deg(np.arctan2(vel[:, 0], vel[:, 1])), 360.0),
        "VZ": -vel[:, 2],
        "Yaw": np.zeros(m),
        "U": np.ones(m),
    }

    s = Sampler(track.utc_ns, clock.to_utc(baro_t))
    n = len(baro_t)
    height = s.of(track.pos)[:, 2]
    drift = gauss_markov(rng, n, 1.0 / rates.baro, 0.3, 120.0)[:, 0]
    alt = height + drift + rng.normal(0, noise.baro_alt, n)
    pressure = 101325.0 * (1.0 - 2.25577e-5 * (origin[2] + height)) ** 5.25588
    logs["BARO"] = {
        "TimeUS": baro_t // 1000,
        "I": np.zeros(n),
        "Alt": alt,
        "Press": pressure + rng.normal(0, 2.0, n),
        "Temp": np.full(n, 21.5),
        "CRt": s.of(track.vel)[:, 2] + rng.normal(0, 0.1, n),
        "SMS": (baro_t // 1_000_000) % 2**32,
        "Offset": np.zeros(n),
        "GndTemp": np.full(n, 21.0),
        "Health": np.ones(n),
    }

    # RCOU is what the flight controller commands; the rotors follow with the motors' response time.
    command = Sampler(track.utc_ns, clock.to_utc(rcou_t)).held(track.omega_cmd)
    pwm = vehicle.pwm(command)
    logs["RCOU"] = {"TimeUS": rcou_t // 1000}
    for i in range(14):
        logs["RCOU"][f"C{i + 1}"] = np.rint(pwm[:, i]) if i < command.shape[1] else np.zeros(len(rcou_t))
    return logs


def rotor_noise(rng: np.random.Generator, steps: int, dt: float, vehicle: VehicleParams, batch: int) -> Array | None:
    """Rotor speed fluctuations (steps, batch, rotors), rad/s: per rotor plus common to all; None if both are 0."""
    if vehicle.rotor_noise_rpm == 0.0 and vehicle.common_rotor_noise_rpm == 0.0:
        return None
    tau, count = vehicle.rotor_noise_time_s, vehicle.rotor_count
    own = gauss_markov(rng, steps, dt, vehicle.rotor_noise_rpm, tau, batch * count).reshape(steps, batch, count)
    common = gauss_markov(rng, steps, dt, vehicle.common_rotor_noise_rpm, tau, batch)[:, :, None]
    return np.asarray((own + common) * RPM_TO_RAD_S, dtype=np.float64)


def rpm_counts(
    rng: np.random.Generator, track: FlightTrack, clock: ClockModel, rates: RateConfig, end_utc_ns: int
) -> tuple[IntArray, npt.NDArray[np.int64]]:
    """The RPM logger's window-end millis stamps and edge counts per rotor (pulse counting, carried phase)."""
    window_ns = rates.rpm_window_ms * 1_000_000
    stamps = np.arange(clock.d0_ns, int(clock.to_device(np.array([end_utc_ns]))[0]), window_ns, dtype=np.int64)
    stamps = stamps[clock.to_utc(stamps) > track.utc_ns[0] + window_ns]
    # Rotor angle at t_i: the speeds of the steps before it (step i's speed turns the rotor over [t_i, t_i+1]).
    step_s = 1e-9 * float(track.utc_ns[1] - track.utc_ns[0])
    turned = np.concatenate([np.zeros((1, track.omega.shape[1])), np.cumsum(track.omega[:-1], axis=0)])
    revolutions = turned * step_s / (2 * np.pi)
    edges = revolutions * rates.pulses_per_rev + rng.uniform(0, 1, track.omega.shape[1])
    at_end = Sampler(track.utc_ns, clock.to_utc(stamps)).of(edges)
    at_start = Sampler(track.utc_ns, clock.to_utc(stamps - window_ns)).of(edges)
    counts = np.floor(at_end).astype(np.int64) - np.floor(at_start).astype(np.int64)
    return stamps, counts


def anemometer_stamps(
    rng: np.random.Generator, start_utc_ns: int, end_utc_ns: int, rate_hz: float, ntp_error_s: float, jitter_s: float
) -> tuple[IntArray, IntArray]:
    """True sample times of an anemometer and the logging computer's stamps of its lines."""
    period = 1e9 / rate_hz
    phase = rng.uniform(0, period)
    count = int((end_utc_ns - start_utc_ns - phase) // period)
    times: IntArray = (start_utc_ns + phase + np.arange(count) * period).astype(np.int64)
    stamps: IntArray = times + np.rint((ntp_error_s + rng.normal(0.0, jitter_s, len(times))) * 1e9).astype(np.int64)
    return times, stamps
