"""The campaign time base: one clock model per (flight, device), estimated and explained.

Each device starts from the clock its own file gives (``ReadResult.clock``): GPS week and ms in the
flight controller's GPS rows, the rover's GNSS epochs, the logging computer's stamps, the RPM logger's RTC
start time. Where physics links two devices the model is then refined by signal matching:

- **Flight controller vs GNSS** (thesis sec 3.3): the flight controller logs its GPS rows after the
  receiver's latency, so GPS week/ms alone misplaces its boot clock by tens to a couple of hundred ms. IMU
  specific force rotated to ENU by the logged attitude, minus gravity, and integrated over the intervals
  between GNSS epochs must equal the change of the rover's velocity over those intervals. The offset that
  minimises the squared mismatch (an accelerometer bias is fitted alongside, each axis weighted by its own
  noise) is found on a 5 ms grid, then a 0.25 ms one, to sub-sample resolution.
- **RPM logger vs flight controller**: the rotors' thrusts over each counting window must explain what the
  IMU measured over the same window: the vertical specific force (their sum) and the roll, pitch and yaw
  accelerations (their differences), up to fitted gains. A coarse scan over +-10 s finds the RTC's error, a
  fine one the offset. The drift comes from the rotor commands the flight controller logs (RCOU): rich in fast
  detail, and their constant lead over the measured speeds (the motors' response) does not bias a slope.
- **Drift per device**: a crystal's error belongs to the device, and one flight of 4 Hz rotor data constrains
  it poorly, so :func:`pool_drifts` combines a device's drift over the campaign's flights and moves each
  flight's offset so that its best-known moment keeps its UTC.

Manual overrides from ``campaign.toml`` replace any estimate. Offsets are found by grid searches refined with a
quadratic vertex; their uncertainty comes from leaving out contiguous blocks of samples in turn (a block
jackknife: neighbouring residuals are correlated, so the cost's curvature would be optimistic), and
``confidence`` maps it to [0, 1]. A flight that gives too little signal is reported in ``warnings`` and keeps the
best model it has. Raw stamps are never changed: the models only say how to map them to UTC.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa

from windscope.errors import ClockSyncError
from windscope.ingest.clock import ClockModel
from windscope.physics import GRAVITY, RPM_TO_RAD_S, rotation_matrix
from windscope.schemas.manifest import Campaign, ClockOverride, Vehicle

__all__ = ["ClockEstimate", "DeviceData", "pool_drifts", "sync_campaign", "sync_flight"]

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

EXACT_METHODS = ("gnss-epoch",)
GNSS_LAG_RANGE_S = 0.4
GNSS_LAG_STEP_S = 0.005
GNSS_WINDOW_EPOCHS = 4
RPM_COARSE_RANGE_S = 10.0
DRIFT_MIN_AIRBORNE_S = 120.0  # a shorter flight keeps its prior drift: it cannot tell
WEAK_SIGNAL_S = 0.01  # an offset less certain than this is reported as weakly constrained
DRIFT_PRIOR_PPM = 50.0  # what a crystal may be off by when a flight cannot tell
POOLED_METHODS = ("thrust-vs-specific-force",)


@dataclass(frozen=True)
class DeviceData:
    """What the time base needs of one device in one flight: its stream tables and its own clock model."""

    streams: Mapping[str, pa.Table]
    clock: ClockModel | None


@dataclass(frozen=True)
class ClockEstimate:
    """The clock model chosen for a device, the model its file gave, and what to know about the choice."""

    device: str
    model: ClockModel
    initial: ClockModel | None
    warnings: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict[str, Any]:
        """The ``windscope sync --json`` entry: offset_s, drift_ppm, uncertainty_s, method and the details."""
        return {
            "offset_s": self.model.offset_s,
            "drift_ppm": self.model.drift_ppm,
            "uncertainty_s": self.model.uncertainty_s,
            "method": self.model.method,
            "confidence": self.model.confidence,
            "d0_ns": self.model.d0_ns,
            "note": self.model.note,
            "initial_offset_s": self.initial.offset_s if self.initial else None,
            "initial_method": self.initial.method if self.initial else None,
            "warnings": list(self.warnings),
        }


def _first_stamp(data: DeviceData) -> int:
    firsts = [int(t.column("device_ns")[0].as_py()) for t in data.streams.values() if t.num_rows]
    if not firsts:
        raise ClockSyncError("a device with no rows cannot be placed in time")
    return min(firsts)


def _manual(data: DeviceData, override: ClockOverride) -> ClockModel:
    return ClockModel(
        offset_ns=round(override.offset_s * 1e9),
        drift_ppm=override.drift_ppm,
        d0_ns=_first_stamp(data),
        uncertainty_s=0.0,
        method="manual",
        confidence=1.0,
        note=override.reason or "set by hand in campaign.toml",
    )


def _confidence(uncertainty_s: float) -> float:
    return float(1.0 / (1.0 + (uncertainty_s / 0.005) ** 2))


def _column(table: pa.Table, name: str) -> Array:
    return np.asarray(table.column(name).to_numpy(zero_copy_only=False), dtype=np.float64)


def _stamps(table: pa.Table) -> IntArray:
    return np.asarray(table.column("device_ns").to_numpy(), dtype=np.int64)


def _first_instance(imu: pa.Table) -> pa.Table:
    instances = imu.column("instance").to_numpy()
    return imu.filter(pa.array(instances == instances.min())) if len(instances) else imu


def _cumulative(t_s: Array, values: Array) -> Array:
    """Trapezoidal running integral of ``values`` (n, k) over ``t_s``."""
    steps = 0.5 * (values[1:] + values[:-1]) * np.diff(t_s)[:, None]
    return np.concatenate([np.zeros((1, values.shape[1])), np.cumsum(steps, axis=0)])


@dataclass
class _Inertial:
    """The flight controller's IMU on its provisional UTC: ENU acceleration and body specific force, integrated."""

    t_s: Array  # seconds since the flight's reference epoch
    velocity: Array  # running integral of ENU acceleration (gravity removed)
    body_z: Array  # running integral of body-z specific force
    gyro: Array  # body angular rate (FLU)

    def interval(self, integral: Array, start_s: Array, end_s: Array) -> Array:
        ends = np.stack([np.interp(end_s, self.t_s, integral[:, j]) for j in range(integral.shape[1])], -1)
        starts = np.stack([np.interp(start_s, self.t_s, integral[:, j]) for j in range(integral.shape[1])], -1)
        return np.asarray(ends - starts, dtype=np.float64)


def _inertial(fc: DeviceData, clock: ClockModel, epoch_ns: int) -> _Inertial:
    imu = _first_instance(fc.streams["imu"])
    att = fc.streams["attitude"]
    t_imu = (clock.to_utc(_stamps(imu)) - epoch_ns) / 1e9
    t_att = (clock.to_utc(_stamps(att)) - epoch_ns) / 1e9
    roll = np.interp(t_imu, t_att, _column(att, "roll"))
    pitch = np.interp(t_imu, t_att, _column(att, "pitch"))
    yaw = np.interp(t_imu, t_att, np.unwrap(_column(att, "yaw")))
    specific = np.stack([_column(imu, "acc_x"), _column(imu, "acc_y"), _column(imu, "acc_z")], -1)
    rot = rotation_matrix(roll, pitch, yaw)
    acc_enu = np.einsum("nij,nj->ni", rot, specific) - np.array([0.0, 0.0, GRAVITY])
    gyro = np.stack([_column(imu, "gyr_x"), _column(imu, "gyr_y"), _column(imu, "gyr_z")], -1)
    return _Inertial(t_imu, _cumulative(t_imu, acc_enu), _cumulative(t_imu, specific[:, 2:3]), gyro)


Residuals = Callable[[Array], Array]


def _row_costs(residuals: Residuals, theta: Array) -> Array:
    r = residuals(theta)
    return np.asarray((r * r).reshape(r.shape[0], -1).sum(axis=1), dtype=np.float64)


def _quadratic_vertex(points: Array, costs: Array) -> Array:
    """The minimum of a quadratic fitted to costs at points (k, p) around a minimum (p = 1 or 2 parameters)."""
    if points.shape[1] == 1:
        x = points[:, 0]
        c2, c1, _ = np.polyfit(x, costs, 2)
        return np.array([-c1 / (2 * c2)]) if c2 > 0 else points[np.argmin(costs)]
    x, y = points[:, 0], points[:, 1]
    design = np.stack([x * x, y * y, x * y, x, y, np.ones_like(x)], -1)
    a, b, c, d, e, _ = np.linalg.lstsq(design, costs, rcond=None)[0]
    hessian = np.array([[2 * a, c], [c, 2 * b]])
    if np.linalg.det(hessian) <= 0 or a <= 0:
        return np.asarray(points[np.argmin(costs)], dtype=np.float64)
    return np.asarray(np.linalg.solve(hessian, [-d, -e]), dtype=np.float64)


def _minimise(
    residuals: Residuals, theta: Array, widths: Array, steps: Array, n_blocks: int = 8
) -> tuple[Array, Array]:
    """Coordinate grid search, coarse then fine, a quadratic vertex, and a block-jackknife covariance.

    The cost is piecewise smooth (samples are interpolated), so derivative-based steps stall; a grid does
    not. Residuals of neighbouring samples are correlated (slow aerodynamic effects, sensor drifts), so the
    curvature of the cost would overstate the precision: contiguous blocks of samples are left out in turn
    and the spread of the re-estimated minimum is the uncertainty.
    """
    theta = np.asarray(theta, dtype=np.float64).copy()
    for width, step in ((widths, steps), (2 * steps, steps / 4)):  # coarse, then fine around the best
        for p in range(len(theta)):
            grid = theta[p] + np.arange(-width[p], width[p] + step[p] / 2, step[p])
            trial = np.repeat(theta[None], len(grid), 0)
            trial[:, p] = grid
            costs = [float(_row_costs(residuals, t).sum()) for t in trial]
            theta[p] = grid[int(np.argmin(costs))]
    offsets = np.array(np.meshgrid(*[[-1.0, 0.0, 1.0]] * len(theta), indexing="ij")).reshape(len(theta), -1).T
    points = theta + offsets * steps
    rows = np.stack([_row_costs(residuals, pt) for pt in points], -1)  # (samples, stencil)
    best = theta + _quadratic_vertex(points - theta, rows.sum(0))
    estimates = []
    for block in np.array_split(np.arange(rows.shape[0]), n_blocks):
        keep = np.ones(rows.shape[0], dtype=bool)
        keep[block] = False
        estimates.append(theta + _quadratic_vertex(points - theta, rows[keep].sum(0)))
    spread = np.array(estimates) - np.mean(estimates, axis=0)
    return best, (n_blocks - 1) / n_blocks * spread.T @ spread


def _lag_vs_gnss(fc: DeviceData, clock: ClockModel, gnss: pa.Table) -> tuple[float, float, str]:
    """Offset correction (s) of the flight controller's clock from IMU vs GNSS velocity, its sigma, and a note."""
    fixed = gnss.filter(pa.compute.greater_equal(gnss.column("fix_type"), 3))
    epoch_ns = int(clock.to_utc(np.array([_first_stamp(fc)]))[0])
    inertial = _inertial(fc, clock, epoch_ns)
    t_gnss = (np.asarray(fixed.column("utc_ns").to_numpy(), dtype=np.int64) - epoch_ns) / 1e9
    vel = np.stack([_column(fixed, f"vel_{a}") for a in "enu"], -1)
    inside = (t_gnss > inertial.t_s[0] + 1.0) & (t_gnss < inertial.t_s[-1] - 1.0) & np.all(np.isfinite(vel), axis=1)
    t_gnss, vel = t_gnss[inside], vel[inside]
    k = GNSS_WINDOW_EPOCHS
    if len(t_gnss) <= k + 10:
        raise ClockSyncError("fewer than a dozen GNSS epochs overlap the IMU")
    start, end = t_gnss[:-k], t_gnss[k:]
    dv = vel[k:] - vel[:-k]
    dt = end - start
    lags = np.arange(-GNSS_LAG_RANGE_S, GNSS_LAG_RANGE_S + GNSS_LAG_STEP_S / 2, GNSS_LAG_STEP_S)
    costs = np.empty(len(lags))
    for i, lag in enumerate(lags):
        # An IMU sample stamped t is truly at t + lag: GNSS interval [s, e] is [s - lag, e - lag] on its clock.
        predicted = inertial.interval(inertial.velocity, start - lag, end - lag)
        residual = dv - predicted
        bias = (residual * dt[:, None]).sum(0) / (dt * dt).sum()  # an accelerometer bias, fitted per axis
        costs[i] = float(((residual - bias * dt[:, None]) ** 2).sum())
    best = int(np.argmin(costs))
    if best in (0, len(lags) - 1):
        return float(lags[best]), float("inf"), f"minimum at the edge of the +-{GNSS_LAG_RANGE_S} s search"

    def unweighted(theta: Array) -> Array:
        residual = dv - inertial.interval(inertial.velocity, start - theta[0], end - theta[0])
        bias = (residual * dt[:, None]).sum(0) / (dt * dt).sum()
        return np.asarray(residual - bias * dt[:, None], dtype=np.float64)

    # Vertical GNSS velocity is noisier than horizontal: weight each axis by its own residual noise.
    scale = unweighted(np.array([lags[best]])).std(axis=0)

    def residuals(theta: Array) -> Array:
        return np.asarray(unweighted(theta) / scale, dtype=np.float64)

    theta, covariance = _minimise(residuals, np.array([lags[best]]), np.array([0.01]), np.array([0.001]))
    lag, sigma = float(theta[0]), float(np.sqrt(covariance[0, 0]))
    rms = float(np.sqrt(np.mean(unweighted(theta) ** 2)))
    note = f"IMU vs GNSS velocity over {len(dv)} intervals of {k} epochs; residual {rms:.3f} m/s"
    return lag, sigma, note


def _rotor_response(inertial: _Inertial, t_end: Array, window_s: float) -> Array:
    """What the IMU saw over each counting window: mean body-z specific force and mean angular acceleration."""
    force = inertial.interval(inertial.body_z, t_end - window_s, t_end) / window_s
    rates_end = np.stack([np.interp(t_end, inertial.t_s, inertial.gyro[:, j]) for j in range(3)], -1)
    rates_start = np.stack([np.interp(t_end - window_s, inertial.t_s, inertial.gyro[:, j]) for j in range(3)], -1)
    return np.concatenate([force, (rates_end - rates_start) / window_s], axis=1)


def _rpm_cost(inertial: _Inertial, thrusts: Array, t_end: Array, window_s: float, lags: Array, mask: Array) -> Array:
    """Mismatch between rotor thrusts and the IMU's response over the counting windows, per trial lag.

    Rotor thrusts make the vertical force and, through their differences, the roll, pitch and yaw torques;
    the IMU measures the specific force and (by the gyro's change over a window) the angular acceleration.
    Each response is fitted as a linear map of the four window-mean thrusts (gains absorb the unknown
    inertia, arm length and yaw-torque ratio), and the normalised residuals are summed.
    """
    design = np.concatenate([thrusts[mask], np.ones((int(mask.sum()), 1))], axis=1)
    pinv = np.linalg.pinv(design)
    costs = np.empty(len(lags))
    for i, lag in enumerate(lags):
        response = _rotor_response(inertial, t_end[mask] + lag, window_s)
        residual = response - design @ (pinv @ response)
        costs[i] = float((residual**2 / response.var(axis=0)).sum())
    return costs


def _command_integral(fc: DeviceData, clock: ClockModel, epoch_ns: int, count: int) -> tuple[Array, Array] | None:
    """Running integral of the flight controller's motor commands (held between RCOU rows), or None without them."""
    rotors = fc.streams.get("rotors")
    if rotors is None or rotors.num_rows < 100:
        return None
    names = [f"pwm_{i}" for i in range(1, count + 1)]
    if any(rotors.column(n).null_count == rotors.num_rows for n in names):
        return None
    t_s = (clock.to_utc(_stamps(rotors)) - epoch_ns) / 1e9
    pwm = np.stack([_column(rotors, n) for n in names], -1)
    held = np.concatenate([np.zeros((1, count)), np.cumsum(pwm[:-1] * np.diff(t_s)[:, None], axis=0)])
    return t_s, held


def _rpm_fit(
    fc: DeviceData, fc_clock: ClockModel, logger: DeviceData, clock: ClockModel, vehicle: Vehicle
) -> tuple[ClockModel, list[str]]:
    """Offset and drift of the RPM logger from thrust vs vertical specific force."""
    warnings: list[str] = []
    rotors = logger.streams["rotors"]
    names = [f"rpm_{i}" for i in range(1, vehicle.rotor_count + 1)]
    rpm = np.stack([_column(rotors, n) for n in names], -1)
    stamps = _stamps(rotors)
    thrusts = vehicle.thrust_constant * (np.nan_to_num(rpm) * RPM_TO_RAD_S) ** 2
    thrust_acc = thrusts.sum(axis=1) / vehicle.mass_kg
    window_s = float(np.median(np.diff(stamps))) / 1e9
    epoch_ns = int(fc_clock.to_utc(np.array([_first_stamp(fc)]))[0])
    inertial = _inertial(fc, fc_clock, epoch_ns)
    t_end = (clock.to_utc(stamps) - epoch_ns) / 1e9
    flying = thrust_acc > 0.7 * GRAVITY
    if flying.sum() < 40:
        raise ClockSyncError("the rotors never carried the vehicle: no thrust signal to align the RPM logger")
    coarse = np.arange(-RPM_COARSE_RANGE_S, RPM_COARSE_RANGE_S, window_s / 5)
    coarse_cost = _rpm_cost(inertial, thrusts, t_end, window_s, coarse, flying)
    lag0 = float(coarse[int(np.argmin(coarse_cost))])
    d_s = (stamps - clock.d0_ns) / 1e9
    airborne = d_s[flying]
    span = float(airborne[-1] - airborne[0])
    d_mid = 0.5 * (airborne[0] + airborne[-1])
    design = np.concatenate([thrusts[flying], np.ones((int(flying.sum()), 1))], axis=1)
    pseudo_inverse = np.linalg.pinv(design)
    t_fly, d_fly = t_end[flying], d_s[flying] - d_mid

    def raw_residuals(lag: Array) -> Array:
        response = _rotor_response(inertial, t_fly + lag, window_s)
        return np.asarray(response - design @ (pseudo_inverse @ response), dtype=np.float64)

    # Weight each response (vertical force, roll, pitch, yaw acceleration) by its own residual noise.
    scale = raw_residuals(np.full(len(t_fly), lag0)).std(axis=0)
    fit_drift = span >= DRIFT_MIN_AIRBORNE_S
    commands = _command_integral(fc, fc_clock, epoch_ns, vehicle.rotor_count)
    slope, slope_var, motor_note = 0.0, 0.0, ""
    if fit_drift and commands is not None:
        # The drift from the rotor commands: rich in fast detail, and their constant lag behind the rotors
        # (the motors' response time) does not bias a slope.
        t_cmd, held = commands
        rpm_fly = np.nan_to_num(rpm[flying])

        def command_residuals(theta: Array) -> Array:
            lag = theta[0] + theta[1] * d_fly
            end = t_fly + lag
            mean_pwm = (
                np.stack(
                    [
                        np.interp(end, t_cmd, held[:, j]) - np.interp(end - window_s, t_cmd, held[:, j])
                        for j in range(held.shape[1])
                    ],
                    -1,
                )
                / window_s
            )
            out = np.empty_like(rpm_fly)
            for j in range(rpm_fly.shape[1]):
                design = np.stack([mean_pwm[:, j], np.ones(len(end))], -1)
                coef = np.linalg.lstsq(design, rpm_fly[:, j], rcond=None)[0]
                out[:, j] = rpm_fly[:, j] - design @ coef
            return np.asarray(out, dtype=np.float64)

        theta_cmd, cov_cmd = _minimise(
            command_residuals, np.array([lag0, 0.0]), np.array([0.2, 120e-6]), np.array([0.005, 4e-6])
        )
        slope, slope_var = float(theta_cmd[1]), float(cov_cmd[1, 1])
        motor_note = f"; rotor commands lead the measured speeds by {(theta_cmd[0] - lag0) * 1000:.0f} ms"

    def imu_residuals(theta: Array) -> Array:
        drift = theta[1] if len(theta) > 1 else slope  # the drift is fitted here only without rotor commands
        return np.asarray(raw_residuals(theta[0] + drift * d_fly) / scale, dtype=np.float64)

    if fit_drift and commands is None:
        theta, covariance = _minimise(
            imu_residuals, np.array([lag0, 0.0]), np.array([0.06, 120e-6]), np.array([0.002, 4e-6])
        )
        slope, slope_var = float(theta[1]), float(covariance[1, 1])
    else:
        theta, covariance = _minimise(imu_residuals, np.array([lag0]), np.array([0.06]), np.array([0.002]))
    # theta[0] is the correction at mid-flight; the model's offset is at d0.
    offset = float(theta[0]) - slope * d_mid
    offset_sigma = float(np.sqrt(covariance[0, 0] + d_mid**2 * slope_var))
    drift_ppm = clock.drift_ppm + slope * 1e6
    if fit_drift:
        source = "rotor commands" if commands is not None else "thrust vs IMU"
        note = (
            f"offset from thrust vs IMU over {span:.0f} s airborne, drift from {source}: "
            f"{drift_ppm:+.1f} ppm +- {np.sqrt(slope_var) * 1e6:.1f}{motor_note}"
        )
    else:
        note = f"thrust vs IMU over {span:.0f} s airborne"
        warnings.append(
            f"only {span:.0f} s airborne: too short to estimate the RPM logger's drift; kept {drift_ppm:g} ppm"
        )
    model = clock.shifted(
        round(offset * 1e9),
        drift_ppm=drift_ppm,
        method="thrust-vs-specific-force",
        uncertainty_s=offset_sigma,
        confidence=_confidence(offset_sigma),
        note=f"{note}; start time corrected by {offset:+.3f} s",
        drift_uncertainty_ppm=float(np.sqrt(slope_var)) * 1e6 if fit_drift else DRIFT_PRIOR_PPM,
        pivot_ns=int(clock.d0_ns + round(d_mid * 1e9)),
    )
    return model, warnings


def _role(data: DeviceData) -> str:
    streams = data.streams
    if "imu" in streams and "attitude" in streams and streams["imu"].num_rows and streams["attitude"].num_rows:
        return "flight_controller"
    if "gnss" in streams and data.clock is not None and data.clock.method in EXACT_METHODS:
        return "gnss_reference"
    rotors = streams.get("rotors")
    if rotors is not None and rotors.num_rows and rotors.column("rpm_1").null_count < rotors.num_rows:
        return "rotor_logger"
    return "other"


def sync_flight(
    devices: Mapping[str, DeviceData],
    vehicle: Vehicle,
    overrides: Mapping[str, ClockOverride] | None = None,
) -> dict[str, ClockEstimate]:
    """Estimate the clock model of every device of one flight.

    Args:
        devices: device id -> its streams and the clock its file gave.
        vehicle: mass and thrust constant, for thrust vs specific force.
        overrides: device id -> a clock model fixed by hand (campaign.toml ``clock_overrides``).

    Returns:
        device id -> :class:`ClockEstimate`, for every device.

    Raises:
        ClockSyncError: a device has no time of its own, no override, and nothing to align it with.
    """
    overrides = overrides or {}
    chosen: dict[str, ClockModel] = {}
    notes: dict[str, list[str]] = {device: [] for device in devices}
    roles = {device: _role(data) for device, data in devices.items()}
    for device, data in devices.items():
        if device in overrides:
            chosen[device] = _manual(data, overrides[device])
        elif data.clock is not None:
            chosen[device] = data.clock
    references = [d for d, r in roles.items() if r == "gnss_reference"]
    for device in (d for d, r in roles.items() if r == "flight_controller"):
        if device in overrides or device not in chosen:
            continue
        if not references:
            notes[device].append(
                "no GNSS receiver with its own time in this flight: the GPS-row latency of the flight controller "
                "is not corrected (up to ~0.2 s)"
            )
            continue
        try:
            lag, sigma, note = _lag_vs_gnss(devices[device], chosen[device], devices[references[0]].streams["gnss"])
        except ClockSyncError as err:
            notes[device].append(f"IMU vs GNSS velocity not possible: {err}")
            continue
        if not np.isfinite(sigma):
            notes[device].append(f"IMU vs GNSS velocity gave no clear minimum ({note}); kept {chosen[device].method}")
            continue
        if sigma > WEAK_SIGNAL_S:
            notes[device].append(f"weak signal: offset uncertain by {sigma * 1000:.0f} ms ({note})")
        chosen[device] = chosen[device].shifted(
            round(lag * 1e9),
            method="imu-vs-gnss-velocity",
            uncertainty_s=sigma,
            confidence=_confidence(sigma),
            note=f"{note}; GPS-row latency {lag * 1000:+.1f} ms",
        )
    controllers = [d for d, r in roles.items() if r == "flight_controller" and d in chosen]
    for device in (d for d, r in roles.items() if r == "rotor_logger"):
        if device in overrides:
            continue
        if device not in chosen or not controllers:
            reason = "it has no start time" if device not in chosen else "no flight controller IMU in this flight"
            raise ClockSyncError(
                f"device {device!r} cannot be placed in time ({reason}); add clock_overrides.{device} "
                "(offset_s, drift_ppm) to this flight in campaign.toml"
            )
        fc = controllers[0]
        chosen[device], extra = _rpm_fit(devices[fc], chosen[fc], devices[device], chosen[device], vehicle)
        notes[device] += extra
        if chosen[device].uncertainty_s > WEAK_SIGNAL_S:
            notes[device].append(f"weak signal: offset uncertain by {chosen[device].uncertainty_s * 1000:.0f} ms")
    estimates: dict[str, ClockEstimate] = {}
    for device, data in devices.items():
        if device not in chosen:
            raise ClockSyncError(
                f"device {device!r} has no time of its own; add clock_overrides.{device} "
                "(offset_s, drift_ppm) to this flight in campaign.toml"
            )
        estimates[device] = ClockEstimate(device, chosen[device], data.clock, tuple(notes[device]))
    return estimates


def pool_drifts(flights: Mapping[str, Mapping[str, ClockEstimate]]) -> dict[str, dict[str, ClockEstimate]]:
    """Share each matched device's drift across the flights of a campaign.

    A crystal's frequency error belongs to the device and changes only a little with temperature, while a
    single flight constrains it poorly (a few minutes of 4 Hz rotor data). The drift estimates of a device
    over all flights are combined (inverse-variance mean, flights more than 4 sigma away left out), and each
    flight's offset is moved so that its best-known moment (``pivot_ns``, mid-flight) keeps its UTC.
    """
    out = {flight: dict(devices) for flight, devices in flights.items()}
    by_device: dict[str, list[tuple[str, ClockModel]]] = {}
    for flight, devices in flights.items():
        for device, estimate in devices.items():
            model = estimate.model
            if model.method in POOLED_METHODS and model.pivot_ns is not None and model.drift_uncertainty_ppm > 0:
                by_device.setdefault(device, []).append((flight, model))
    for device, entries in by_device.items():
        # Flights too short to measure a drift receive the pooled one but do not vote.
        drifts = np.array([m.drift_ppm for _, m in entries])
        sigmas = np.array([m.drift_uncertainty_ppm for _, m in entries])
        voters = sigmas < DRIFT_PRIOR_PPM
        if voters.sum() < (2 if voters.all() else 1):
            continue
        used = voters.copy()
        for _ in range(3):
            w = used / sigmas**2
            pooled = float((w * drifts).sum() / w.sum())
            used = voters & (np.abs(drifts - pooled) <= 4 * sigmas)
            if not used.any():  # every flight disagrees with every other: keep them all rather than none
                used = voters.copy()
        pooled_sigma = float(1.0 / np.sqrt((used / sigmas**2).sum()))
        for (flight, model), alone, alone_sigma in zip(entries, drifts, sigmas, strict=True):
            assert model.pivot_ns is not None
            lever_s = (model.pivot_ns - model.d0_ns) / 1e9
            at_pivot = max(model.uncertainty_s**2 - (lever_s * alone_sigma * 1e-6) ** 2, 0.0)
            shift_ns = round((alone - pooled) * 1e-6 * lever_s * 1e9)
            sigma = float(np.sqrt(at_pivot + (lever_s * pooled_sigma * 1e-6) ** 2))
            note = (
                f"{model.note}; drift pooled over {int(used.sum())} flights of this device: {pooled:+.1f} +- "
                f"{pooled_sigma:.1f} ppm (this flight alone: {alone:+.1f} +- {alone_sigma:.1f})"
            )
            pooled_model = model.shifted(
                shift_ns,
                drift_ppm=pooled,
                drift_uncertainty_ppm=pooled_sigma,
                uncertainty_s=sigma,
                confidence=_confidence(sigma),
                note=note,
            )
            estimate = out[flight][device]
            remaining = tuple(w for w in estimate.warnings if "too short to estimate" not in w)
            out[flight][device] = ClockEstimate(device, pooled_model, estimate.initial, remaining)
    return out


Progress = Callable[[str], None]


def sync_campaign(campaign: Campaign, progress: Progress | None = None) -> dict[str, dict[str, ClockEstimate]]:
    """Read every raw file of a campaign folder and estimate all its clock models (nothing is written)."""
    from windscope.ingest.detect import read_any

    say = progress or (lambda _m: None)
    stations = {s.id: s for s in campaign.stations}
    out: dict[str, dict[str, ClockEstimate]] = {}
    for flight in campaign.flights:
        say(f"reading {flight.id}")
        devices: dict[str, DeviceData] = {}
        for device, path in flight.files.items():
            if device in stations:
                result = read_any(Path(path), north_offset_deg=stations[device].north_offset_deg)
            else:
                result = read_any(Path(path))
            devices[device] = DeviceData(result.streams, result.clock)
        say(f"aligning {flight.id}")
        try:
            out[flight.id] = sync_flight(devices, campaign.vehicle, flight.clock_overrides)
        except ClockSyncError as err:
            raise ClockSyncError(f"flight {flight.id}: {err}") from None
    return pool_drifts(out)
