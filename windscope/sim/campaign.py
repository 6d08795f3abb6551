"""Fly a whole campaign and write it as a campaign folder of native raw logs, a manifest and the truth.

Layout written under ``DIR``::

    campaign.toml                         the manifest (windscope.schemas.manifest)
    raw/<date>/<flight>/00000NNN.BIN      Pixhawk DataFlash log (boot clock, drifting)
    raw/<date>/<flight>/rosbag2_<...>/    instead, with fc_format "ros2": the flight controller as a ROS 2 bag
                                          (windscope.sim.ros2_writer): metadata.yaml and a .mcap or .db3 file
    raw/<date>/<flight>/rover_HHMMSS.ubx  u-blox rover, NAV-PVT 5 Hz with NMEA GGA interleaved (GPS time)
    raw/<date>/<flight>/RPMNNNNN.CSV      rotor-speed logger (Arduino millis + RTC start, drifting)
    raw/<date>/<flight>/<station>.txt     Gill anemometer ASCII, stamped by an NTP-disciplined computer
    truth/clocks.json                     each device's true clock model per flight
    truth/wind.parquet                    true wind at the drone and the stations, airspeed and drag, 20 Hz
    truth/state.parquet                   noiseless state (the inputs of the inverse equations of motion), 20 Hz
    truth/faults.json                     the anemometer lines written with a bad checksum or a fault status

Nothing under ``truth/`` is read by ingest; it exists so tests and reports can measure windscope.
"""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq

from windscope.atomic import atomic_write_text
from windscope.errors import SimulationError
from windscope.ingest.clock import ClockModel
from windscope.ingest.common import Progress
from windscope.ingest.gpstime import gps_to_utc_ns
from windscope.physics import RPM_TO_RAD_S, enu_flu_euler_from_ned_frd, euler_from_matrix, thrust_from_rpm
from windscope.schemas.manifest import MANIFEST_NAME, dumps_toml
from windscope.sim.config import FC_FORMATS, FlightSpec, SimConfig, StationSpec
from windscope.sim.dataflash_writer import DataFlashWriter
from windscope.sim.gill_writer import write_windmaster, write_windsonic
from windscope.sim.patterns import PatternPlan, Reference, build_reference
from windscope.sim.ros2_writer import (
    STORAGES,
    FlightControllerBag,
    ImuSamples,
    LogLines,
    MotorOutputs,
    NavSatFixes,
    PoseSamples,
    Stamps,
    write_flight_bag,
)
from windscope.sim.rpm_writer import write_rpm_log
from windscope.sim.sensors import (
    FlightTrack,
    Sampler,
    anemometer_stamps,
    gauss_markov,
    gnss_solution,
    pixhawk_logs,
    rotor_noise,
    rpm_counts,
)
from windscope.sim.ubx_writer import write_nav_pvt
from windscope.sim.vehicle import simulate_batch
from windscope.sim.wind import CampaignWind, make_flight_wind

__all__ = ["CampaignSummary", "simulate_campaign"]

TRUTH_STEP = 5  # simulation steps per truth row (20 Hz at dt = 10 ms)
POST_DISARM_S = 8.0

_COPTER_MODES = {"STABILIZE": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "LAND": 9}
_PARAMS = {
    "FRAME_CLASS": 1.0,
    "FRAME_TYPE": 1.0,
    "INS_ACCEL_FILTER": 20.0,
    "INS_GYRO_FILTER": 20.0,
    "LOG_BITMASK": 180222.0,
    "MOT_THST_HOVER": 0.39,
    "MOT_SPIN_MIN": 0.15,
    "MOT_PWM_MIN": 1100.0,
    "MOT_PWM_MAX": 1900.0,
    "ATC_RAT_RLL_P": 0.135,
    "ATC_RAT_PIT_P": 0.135,
    "ATC_RAT_YAW_P": 0.18,
    "PSC_POSXY_P": 1.0,
    "PSC_VELXY_P": 2.0,
    "WPNAV_SPEED": 600.0,
    "GPS_TYPE": 2.0,
    "GPS_RATE_MS": 200.0,
    "EK3_ENABLE": 1.0,
    "AHRS_EKF_TYPE": 3.0,
    "BATT_CAPACITY": 5700.0,
}


@dataclass(frozen=True)
class CampaignSummary:
    """What :func:`simulate_campaign` wrote."""

    root: Path
    flights: int
    airborne_s: float
    files: int
    bytes: int


def _start_ns(spec: FlightSpec) -> int:
    try:
        moment = dt.datetime.fromisoformat(f"{spec.date}T{spec.start_utc}+00:00")
    except ValueError as err:
        raise SimulationError(
            f"flight {spec.id}: date/start_utc not ISO ({spec.date} {spec.start_utc}): {err}"
        ) from None
    return int(moment.timestamp()) * 1_000_000_000


def _stations_for(config: SimConfig, spec: FlightSpec) -> list[StationSpec]:
    return [s for s in config.stations if s.since <= spec.date]


def _plan(config: SimConfig, spec: FlightSpec) -> PatternPlan:
    center = config.stations[0].position
    return PatternPlan(
        pattern=spec.pattern,
        airborne_s=spec.airborne_s,
        altitude_m=spec.altitude_m,
        speed_mps=spec.speed_mps if spec.speed_mps > 0 else 2.0,
        radius_m=spec.radius_m,
        heading_deg=spec.heading_deg,
        downwind_deg=(spec.wind_from_deg + 180.0) % 360.0,
        center=(center[0], center[1]),
        home=config.home,
    )


def _track(traj_slice: dict[str, np.ndarray], start_ns: int, dt_ns: int, n: int) -> FlightTrack:
    return FlightTrack(
        utc_ns=start_ns + np.arange(n, dtype=np.int64) * dt_ns, **{k: v[:n] for k, v in traj_slice.items()}
    )


_FRAMES = {4: (1.0, "QUAD/X"), 6: (2.0, "HEXA/X"), 8: (3.0, "OCTA/X")}


def _parameters(config: SimConfig) -> tuple[dict[str, float], str]:
    """The PARM values and the frame name the flight controller logs for this vehicle and these rates."""
    params = dict(_PARAMS)
    frame_class, frame = _FRAMES.get(config.vehicle.rotor_count, (1.0, "QUAD/X"))
    params["FRAME_CLASS"] = frame_class
    params["GPS_RATE_MS"] = float(round(1000.0 / config.rates.gps))
    if config.vehicle.rcou_mapping == "thrust":
        params["MOT_THST_EXPO"] = config.vehicle.thrust_expo
    return params, frame


def _boot_us(clock: ClockModel, start_ns: int, seconds: float) -> int:
    """The flight controller's boot-clock microseconds ``seconds`` after the simulation's start."""
    return int(clock.to_device(np.array([start_ns + int(seconds * 1e9)]))[0]) // 1000


def _fc_messages(clock: ClockModel, ref: Reference, start_ns: int, frame: str) -> list[tuple[int, str]]:
    """The flight controller's text messages: (boot-clock microseconds, text)."""
    d0_us = clock.d0_ns // 1000
    return [
        (d0_us, "ArduCopter V4.3.7 (c9a5b39f)"),
        (d0_us, "ChibiOS: 49b2d5d8"),
        (d0_us, f"Frame: {frame}"),
        (_boot_us(clock, start_ns, 5.0), "EKF3 IMU0 is using GPS"),
        (_boot_us(clock, start_ns, ref.arm_s), "Arming motors"),
        (_boot_us(clock, start_ns, ref.disarm_s), "Disarming motors"),
    ]


def _write_pixhawk(
    path: Path,
    logs: dict[str, dict[str, object]],
    clock: ClockModel,
    ref: Reference,
    start_ns: int,
    config: SimConfig,
) -> None:
    def stamp(seconds: float) -> int:
        return _boot_us(clock, start_ns, seconds)

    parameters, frame = _parameters(config)
    d0_us = clock.d0_ns // 1000
    mode_times = [d0_us, stamp(ref.takeoff_s), stamp(ref.pattern_start_s), stamp(ref.pattern_end_s + 10.0)]
    mode_names = ["STABILIZE", "LOITER", "AUTO", "LAND"]
    messages = _fc_messages(clock, ref, start_ns, frame)
    with DataFlashWriter(path) as log:
        log.add_messages(
            "PARM",
            {
                "TimeUS": np.full(len(parameters), d0_us),
                "Name": list(parameters),
                "Value": np.array(list(parameters.values())),
            },
        )
        log.add_messages("MSG", {"TimeUS": np.array([m[0] for m in messages]), "Message": [m[1] for m in messages]})
        log.add_messages(
            "MODE",
            {
                "TimeUS": np.array(mode_times),
                "Mode": np.array([_COPTER_MODES[m] for m in mode_names]),
                "ModeNum": np.array([_COPTER_MODES[m] for m in mode_names]),
                "Rsn": np.full(len(mode_names), 2),
            },
        )
        for name in ("IMU", "ATT", "GPS", "BARO", "RCOU"):
            log.add_messages(name, logs[name])  # type: ignore[arg-type]


def _logged(logs: dict[str, dict[str, object]], message: str, *labels: str) -> npt.NDArray[np.float64]:
    """Columns of one DataFlash message as floats, side by side (one label gives a 1-D array)."""
    columns = [np.asarray(logs[message][label], dtype=np.float64) for label in labels]
    return columns[0] if len(columns) == 1 else np.stack(columns, axis=1)


def _rtc_shift_ns(logs: dict[str, dict[str, object]]) -> int:
    """How far the flight controller's real-time clock runs ahead of its boot clock.

    ArduPilot sets its RTC from the first GPS fix's time and runs it on the boot clock from then on, so the RTC is
    late by that fix's latency and drifts with the boot clock's crystal; its ROS 2 messages carry that time.
    """
    gps = logs["GPS"]
    weeks = np.asarray(gps["GWk"], dtype=np.int64)
    fixed = np.flatnonzero(weeks > 0)
    if not len(fixed):
        raise SimulationError("the flight controller has no GPS fix to set its clock from; fly a longer flight")
    first = int(fixed[0])
    fix_utc = int(gps_to_utc_ns(weeks[first], np.asarray(gps["GMS"], dtype=np.int64)[first]))
    return fix_utc - int(np.asarray(gps["TimeUS"], dtype=np.int64)[first]) * 1000


def _bag_name(spec: FlightSpec) -> str:
    """The folder name ``ros2 bag record`` gives a bag started at the flight's start."""
    return f"rosbag2_{spec.date.replace('-', '_')}-{spec.start_utc.replace(':', '_')}"


def _write_fc_bag(
    folder: Path,
    logs: dict[str, dict[str, object]],
    clock: ClockModel,
    ref: Reference,
    start_ns: int,
    config: SimConfig,
    track: FlightTrack,
    rng: np.random.Generator,
) -> tuple[Path, ClockModel]:
    """The flight controller's samples (the very ones its DataFlash log would hold) as a ROS 2 bag.

    Returns the bag's folder and the clock of its header stamps (the RTC, see :func:`_rtc_shift_ns`).
    """
    shift_ns = _rtc_shift_ns(logs)
    rtc = clock.shifted(-shift_ns, d0_ns=clock.d0_ns + shift_ns)
    delay_s = config.clocks.transport_delay_s
    recorder_offset_ns = round(float(rng.uniform(-1, 1)) * config.clocks.ntp_offset_s * 1e9)

    def stamps(boot_us: npt.ArrayLike) -> Stamps:
        boot_ns = np.asarray(boot_us, dtype=np.int64) * 1000
        delay_ns = np.rint(rng.uniform(*delay_s, len(boot_ns)) * 1e9).astype(np.int64)
        # One topic's messages travel in order: none overtakes the one sent before it.
        received = np.maximum.accumulate(clock.to_utc(boot_ns) + delay_ns) + recorder_offset_ns
        return Stamps(boot_ns + shift_ns, received)

    noise = config.noise
    frd_to_flu = np.array([1.0, -1.0, -1.0])
    imu = ImuSamples(
        stamps(logs["IMU"]["TimeUS"]),  # type: ignore[arg-type]
        _logged(logs, "IMU", "AccX", "AccY", "AccZ") * frd_to_flu,
        _logged(logs, "IMU", "GyrX", "GyrY", "GyrZ") * frd_to_flu,
        noise.imu_acc,
        noise.imu_gyro,
    )
    # The estimator's pose at the attitude's times: the logged attitude, and position and velocity with errors of
    # the GNSS they come from.
    att_us = np.asarray(logs["ATT"]["TimeUS"], dtype=np.int64)
    roll, pitch, yaw = enu_flu_euler_from_ned_frd(*np.radians(_logged(logs, "ATT", "Roll", "Pitch", "Yaw")).T)
    at_att = Sampler(track.utc_ns, clock.to_utc(att_us * 1000))
    n = len(att_us)
    position_sigma = np.array([noise.gnss_pos_h, noise.gnss_pos_h, noise.gnss_pos_v])
    velocity_sigma = np.array([noise.gnss_vel_h, noise.gnss_vel_h, noise.gnss_vel_v])
    pose = PoseSamples(
        stamps(att_us),
        at_att.of(track.pos) + gauss_markov(rng, n, 1.0 / config.rates.attitude, 1.0, 30.0, 3) * position_sigma,
        at_att.of(track.vel) + rng.standard_normal((n, 3)) * velocity_sigma,
        roll,
        pitch,
        yaw,
        at_att.of(track.rates),
    )
    gps_status = np.asarray(logs["GPS"]["Status"], dtype=np.int64)
    fixed = gps_status >= 3
    fix = NavSatFixes(
        stamps(logs["GPS"]["TimeUS"]),  # type: ignore[arg-type]
        _logged(logs, "GPS", "Lat"),
        _logged(logs, "GPS", "Lng"),
        # NavSatFix holds the height above the ellipsoid, DataFlash the height above mean sea level.
        np.where(fixed, _logged(logs, "GPS", "Alt") + config.geoid_undulation_m, 0.0),
        # RTK (float or fixed) is a ground-based augmentation in NavSatStatus' terms.
        np.select([gps_status >= 5, fixed], [2, 0], -1).astype(np.int8),
    )
    channels = [label for label in logs["RCOU"] if label.startswith("C")]
    motors = MotorOutputs(
        stamps(logs["RCOU"]["TimeUS"]),  # type: ignore[arg-type]
        np.rint(_logged(logs, "RCOU", *channels)).astype(np.uint16),
    )
    messages = _fc_messages(clock, ref, start_ns, _parameters(config)[1])
    log = LogLines(
        stamps([t for t, _ in messages]), [text for _, text in messages], np.full(len(messages), 20, dtype=np.uint8)
    )
    write_flight_bag(folder, FlightControllerBag(imu, pose, fix, motors, log), storage=config.ros2_storage)
    return folder, rtc


def _truth_frames(
    config: SimConfig,
    spec: FlightSpec,
    track: FlightTrack,
    wind: CampaignWind,
    flight_index: int,
    start_ns: int,
) -> tuple[pa.Table, pa.Table]:
    rows = slice(0, len(track.utc_ns), TRUTH_STEP)
    t_ns = track.utc_ns[rows]
    seconds = (t_ns - start_ns) / 1e9
    rot = track.rot[rows]
    airspeed = track.vel[rows] - track.wind[rows]
    airspeed_b = np.einsum("nji,nj->ni", rot, airspeed)
    drag = track.drag[rows]
    drag_b = np.einsum("nji,nj->ni", rot, drag)
    n = len(t_ns)
    wind_cols: dict[str, np.ndarray] = {
        "utc_ns": t_ns,
        "flight": np.full(n, spec.id),
        "wind_e": track.wind[rows, 0],
        "wind_n": track.wind[rows, 1],
        "wind_u": track.wind[rows, 2],
    }
    present = {s.id for s in _stations_for(config, spec)}
    for station in config.stations:
        if station.id in present:
            w = wind.at(flight_index, seconds, np.asarray(station.position))
            wind_cols[f"wind_e_{station.id}"], wind_cols[f"wind_n_{station.id}"] = w[:, 0], w[:, 1]
        else:
            wind_cols[f"wind_e_{station.id}"] = wind_cols[f"wind_n_{station.id}"] = np.full(n, np.nan)
    for i, axis in enumerate("enu"):
        wind_cols[f"airspeed_{axis}"] = airspeed[:, i]
    for i, axis in enumerate(("bx", "by", "bz")):
        wind_cols[f"airspeed_{axis}"] = airspeed_b[:, i]
    for i, axis in enumerate("enu"):
        wind_cols[f"drag_{axis}"] = drag[:, i]
    for i, axis in enumerate(("bx", "by", "bz")):
        wind_cols[f"drag_{axis}"] = drag_b[:, i]
    wind_cols["airborne"] = track.airborne[rows]
    roll, pitch, yaw = euler_from_matrix(rot)
    rpm = track.omega[rows] / RPM_TO_RAD_S
    state_cols: dict[str, np.ndarray] = {"utc_ns": t_ns, "flight": np.full(n, spec.id)}
    for name, values in (("pos", track.pos[rows]), ("vel", track.vel[rows]), ("acc", track.acc[rows])):
        for i, axis in enumerate("enu"):
            state_cols[f"{name}_{axis}"] = values[:, i]
    state_cols.update(roll=roll, pitch=pitch, yaw=yaw)
    for i in range(rpm.shape[1]):
        state_cols[f"rpm_{i + 1}"] = rpm[:, i]
    state_cols["thrust"] = thrust_from_rpm(rpm, config.vehicle.thrust_constant)
    state_cols["airborne"] = track.airborne[rows]
    return pa.table(wind_cols), pa.table(state_cols)


def _file_size(paths: list[Path]) -> int:
    """Bytes written: files, and every file of a bag folder."""
    return sum(sum(f.stat().st_size for f in p.iterdir()) if p.is_dir() else p.stat().st_size for p in paths)


def simulate_campaign(root: str | Path, config: SimConfig, progress: Progress | None = None) -> CampaignSummary:
    """Simulate every flight of ``config`` and write the campaign folder under ``root``."""
    say = progress or (lambda _msg: None)
    out = Path(root)
    if (out / MANIFEST_NAME).exists():
        raise SimulationError(f"{out} already holds a campaign; choose an empty folder")
    if not config.flights:
        raise SimulationError("the configuration has no flights")
    if len(config.vehicle.spin) != config.vehicle.rotor_count or config.vehicle.rotor_count not in _FRAMES:
        raise SimulationError(
            f"vehicle: {config.vehicle.rotor_count} rotors with {len(config.vehicle.spin)} spins; "
            f"give rotor_count 4, 6 or 8 and one spin (+1 or -1) per rotor"
        )
    if config.fc_format not in FC_FORMATS:
        raise SimulationError(f"fc_format {config.fc_format!r} is not one of {', '.join(FC_FORMATS)}")
    if config.ros2_storage not in STORAGES:
        raise SimulationError(f"ros2_storage {config.ros2_storage!r} is not one of {', '.join(STORAGES)}")
    ids = {f.id for f in config.flights}
    for name in config.test_flights:
        if name not in ids:
            raise SimulationError(f"test_flights names {name}, which is not a flight of the configuration")
    seeds = np.random.SeedSequence(config.seed).spawn(len(config.flights) + 1)
    rngs = [np.random.default_rng(s) for s in seeds[1:]]
    device_rng = np.random.default_rng(seeds[0])
    base_drift = {
        "pixhawk": float(device_rng.uniform(-1, 1) * config.clocks.pixhawk_drift_ppm),
        "rpm": float(device_rng.uniform(-1, 1) * config.clocks.rpm_drift_ppm),
    }
    total_s = max(f.airborne_s for f in config.flights) + 90.0
    dt_s = config.dt_s
    dt_ns = int(round(dt_s * 1e9))
    say(f"planning {len(config.flights)} flights")
    refs = [
        build_reference(_plan(config, spec), dt_s, total_s, rng) for spec, rng in zip(config.flights, rngs, strict=True)
    ]
    winds = CampaignWind(
        config.wind,
        [
            make_flight_wind(rng, config.wind, total_s, s.wind_speed, s.wind_from_deg)
            for s, rng in zip(config.flights, rngs, strict=True)
        ],
    )
    steps = refs[0].pos.shape[0]
    grid_s = np.arange(steps, dtype=np.float64) * dt_s
    history = [f.history(grid_s) for f in winds.flights]
    speed = np.stack([h[0] for h in history], 1)
    toward = np.stack([h[1] for h in history], 1)
    shift = np.stack([h[2] for h in history], 1)
    flight_index = np.arange(len(config.flights), dtype=np.int64)

    def wind_at(step: int, pos: np.ndarray) -> np.ndarray:
        return winds.sample(flight_index, speed[step], toward[step], shift[step], pos)

    def stacked(attr: str) -> np.ndarray:
        return np.stack([getattr(r, attr) for r in refs], axis=1)

    say(f"flying {len(config.flights)} flights ({steps} steps of {dt_s * 1000:.0f} ms)")
    traj = simulate_batch(
        config.vehicle,
        stacked("pos"),
        stacked("vel"),
        stacked("acc"),
        stacked("yaw"),
        stacked("armed"),
        stacked("controlled"),
        wind_at,
        dt_s,
        np.array([r.pos[0] for r in refs]),
        np.array([r.yaw[0] for r in refs]),
        # Its own random stream, so that a quiet vehicle's flights do not depend on whether rotors are noisy.
        rotor_noise(np.random.default_rng([config.seed, 11]), steps, dt_s, config.vehicle, len(config.flights)),
    )
    truth_dir = out / "truth"
    truth_dir.mkdir(parents=True, exist_ok=True)
    clocks_truth: dict[str, dict[str, dict[str, float]]] = {}
    faults: dict[str, dict[str, object]] = {}
    wind_tables: list[pa.Table] = []
    state_tables: list[pa.Table] = []
    written: list[Path] = []
    flights_doc: list[dict[str, object]] = []
    airborne_total = 0.0
    site = config.site
    for index, (spec, ref, rng) in enumerate(zip(config.flights, refs, rngs, strict=True)):
        say(f"writing {spec.id}")
        start_ns = _start_ns(spec)
        n = min(steps, int(round((ref.disarm_s + POST_DISARM_S) / dt_s)))
        fields = ("pos", "vel", "acc", "rot", "rates", "omega", "omega_cmd", "wind", "drag", "airborne", "desired_rot")
        track = _track({k: getattr(traj, k)[:, index] for k in fields}, start_ns, dt_ns, n)
        airborne_total += float(track.airborne.sum()) * dt_s
        end_ns = int(track.utc_ns[-1])
        folder = out / "raw" / spec.date / spec.id
        folder.mkdir(parents=True, exist_ok=True)
        clk = config.clocks
        # Pixhawk: boot clock, first record a few seconds after boot, drifting crystal.
        d0_px = int(rng.uniform(2.5, 4.5) * 1e6) * 1000
        px_drift = base_drift["pixhawk"] + float(rng.normal(0.0, clk.drift_per_flight_ppm))
        px_clock = ClockModel(
            offset_ns=start_ns - d0_px, drift_ppm=px_drift, d0_ns=d0_px, uncertainty_s=0.0, method="truth"
        )
        latency = float(rng.uniform(*clk.gps_latency_s))
        solution = gnss_solution(rng, track, site, config.rates.gps, config.noise)
        px_logs = pixhawk_logs(
            rng, track, px_clock, solution, latency, config.rates, config.noise, site, config.vehicle
        )
        if config.fc_format == "ros2":
            # Its own random stream: a campaign's other devices are the same whichever way the FC is written.
            ros_rng = np.random.default_rng([config.seed, 13, index])
            px_path, bag_clock = _write_fc_bag(
                folder / _bag_name(spec), px_logs, px_clock, ref, start_ns, config, track, ros_rng
            )
            px_truth = {**_truth_entry(bag_clock, bag_clock.d0_ns), "gps_latency_s": latency}
        else:
            px_path = folder / f"{index + 1:08d}.BIN"
            _write_pixhawk(px_path, px_logs, px_clock, ref, start_ns, config)
            px_truth = {"offset_s": px_clock.offset_s, "drift_ppm": px_clock.drift_ppm, "gps_latency_s": latency}
        # Rover: GNSS time is its clock.
        rover_path = folder / f"rover_{spec.start_utc.replace(':', '')}.ubx"
        vel = solution.vel_enu
        write_nav_pvt(
            rover_path,
            solution.epoch_utc_ns,
            lat_deg=solution.lat,
            lon_deg=solution.lon,
            height_m=solution.alt_msl + config.geoid_undulation_m,
            hmsl_m=solution.alt_msl,
            vel_n=vel[:, 1],
            vel_e=vel[:, 0],
            vel_d=-vel[:, 2],
            h_acc_m=solution.h_acc,
            v_acc_m=solution.v_acc,
            s_acc_mps=solution.s_acc,
            fix_type=np.full(len(vel), 3),
            carr_soln=solution.carr_soln,
            num_sv=solution.num_sv,
            nmea_every=5,
        )
        # RPM logger: powered a moment after the vehicle, millis on a drifting resonator, RTC whole seconds.
        power_on = start_ns + int(rng.uniform(0.5, 3.0) * 1e9)
        d0_rpm = config.rates.rpm_window_ms * 1_000_000
        rpm_drift = base_drift["rpm"] + float(rng.normal(0.0, clk.drift_per_flight_ppm))
        rpm_clock = ClockModel(offset_ns=power_on, drift_ppm=rpm_drift, d0_ns=d0_rpm, uncertainty_s=0.0, method="truth")
        stamps, counts = rpm_counts(rng, track, rpm_clock, config.rates, end_ns)
        rtc_start = int(np.floor((power_on + rng.uniform(-1, 1) * clk.rpm_rtc_error_s * 1e9) / 1e9))
        rpm_path = folder / f"RPM{index + 1:05d}.CSV"
        write_rpm_log(
            rpm_path,
            rtc_start,
            stamps // 1_000_000,
            counts,
            window_ms=config.rates.rpm_window_ms,
            pulses_per_rev=config.rates.pulses_per_rev,
        )
        files = {"pixhawk": px_path, "rover": rover_path, "rpm": rpm_path}
        first_rpm = int(stamps[0]) // 1_000_000 * 1_000_000
        clocks_truth[spec.id] = {
            "pixhawk": px_truth,
            "rover": {"offset_s": 0.0, "drift_ppm": 0.0},
            "rpm": _truth_entry(rpm_clock, first_rpm),
        }
        for station in _stations_for(config, spec):
            ntp = float(rng.uniform(-1, 1) * clk.ntp_offset_s)
            times, stamps_ns = anemometer_stamps(
                rng, start_ns + 500_000_000, end_ns, station.rate_hz, ntp, clk.ntp_jitter_s
            )
            w = winds.at(index, (times - start_ns) / 1e9, np.asarray(station.position))
            w[:, :2] += rng.normal(0.0, config.noise.anemometer, (len(w), 2))
            bad_checksum = rng.random(len(times)) < config.noise.bad_checksum_rate
            status = _fault_bursts(rng, len(times), config.noise.bad_status_rate, station.model)
            path = folder / f"{station.id}_{spec.date}_{spec.start_utc.replace(':', '')}.txt"
            if station.model == "windsonic":
                speed_h = np.hypot(w[:, 0], w[:, 1])
                direction = np.mod(np.rad2deg(np.arctan2(-w[:, 0], -w[:, 1])), 360.0)
                write_windsonic(path, stamps_ns, speed_h, direction, status, bad_checksum=bad_checksum)
            else:
                temperature = 8.0 + rng.normal(0, 0.05, len(w))
                sos = 331.3 * np.sqrt(1.0 + temperature / 273.15)
                write_windmaster(
                    path, stamps_ns, w[:, 1], -w[:, 0], w[:, 2], sos, temperature, status, bad_checksum=bad_checksum
                )
            files[station.id] = path
            codes, counts = np.unique(status[status != "00"], return_counts=True)
            faults[str(path.relative_to(out))] = {
                "bad_checksum_lines": np.flatnonzero(bad_checksum).tolist(),
                "status_lines": {str(c): int(k) for c, k in zip(codes, counts, strict=True)},
                "lines": len(times),
            }
            clocks_truth[spec.id][station.id] = {"offset_s": -ntp, "drift_ppm": 0.0}
        written += list(files.values())
        wind_t, state_t = _truth_frames(config, spec, track, winds, index, start_ns)
        wind_tables.append(wind_t)
        state_tables.append(state_t)
        flights_doc.append(
            {
                "id": spec.id,
                "pattern": spec.pattern,
                "notes": spec.notes
                or f"{spec.pattern}, mean wind {spec.wind_speed:g} m/s from {spec.wind_from_deg:g} deg",
                "files": {k: str(v.relative_to(out)) for k, v in files.items()},
            }
        )
    pq.write_table(pa.concat_tables(wind_tables), truth_dir / "wind.parquet")
    pq.write_table(pa.concat_tables(state_tables), truth_dir / "state.parquet")
    atomic_write_text(truth_dir / "clocks.json", json.dumps(clocks_truth, indent=2, sort_keys=True))
    atomic_write_text(truth_dir / "faults.json", json.dumps(faults, indent=2, sort_keys=True))
    atomic_write_text(out / MANIFEST_NAME, _manifest(config, flights_doc))
    return CampaignSummary(out, len(config.flights), airborne_total, len(written), _file_size(written))


def _truth_entry(clock: ClockModel, first_stamp_ns: int) -> dict[str, float]:
    """The clock model re-expressed with d0 at the file's first stamp (the convention of clocks.json)."""
    offset_ns = clock.to_utc(np.array([first_stamp_ns]))[0] - first_stamp_ns
    return {"offset_s": float(offset_ns) / 1e9, "drift_ppm": clock.drift_ppm}


_FAULTS = {"windsonic": ["01", "02", "04"], "windmaster": ["01", "02", "04", "0A"]}


def _fault_bursts(rng: np.random.Generator, n: int, rate: float, model: str) -> np.ndarray:
    """Status codes: mostly "00", with short bursts of an axis fault (a bird, rain on a transducer)."""
    status = np.full(n, "00", dtype="<U2")
    for start in np.flatnonzero(rng.random(n) < rate):
        status[start : start + int(rng.integers(1, 8))] = rng.choice(_FAULTS[model])
    return status


def _manifest(config: SimConfig, flights: list[dict[str, object]]) -> str:
    models = {
        "windsonic": "Gill WindSonic 60 (2-axis, polar ASCII)",
        "windmaster": "Gill WindMaster (3-axis, UVW ASCII)",
    }
    v = config.vehicle
    document = {
        "campaign": {
            "name": config.campaign,
            "licence": config.licence,
            "description": (
                f"Simulated by windscope (seed {config.seed}): {len(config.flights)} flights of a {v.mass_kg:g} kg "
                f"{'quadrotor' if v.rotor_count == 4 else f'{v.rotor_count}-rotor'} "
                "near ground sonic anemometers, in the shape of the thesis campaign."
            ),
            "test_flights": list(config.test_flights),
        },
        "site": {"lat": config.site[0], "lon": config.site[1], "alt": config.site[2]},
        "vehicle": {
            "name": v.name,
            "mass_kg": v.mass_kg,
            "thrust_constant": v.thrust_constant,
            "rotor_count": v.rotor_count,
            "spin": list(v.spin),
        },
        "stations": [
            {"id": s.id, "model": models.get(s.model, s.model), "position": list(s.position), "north_offset_deg": 0.0}
            for s in config.stations
        ],
        "flights": flights,
    }
    return dumps_toml(document)
