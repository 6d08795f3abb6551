"""Simulator configuration: the thesis-shaped default campaign, the quick campaign, and TOML overrides.

``windscope simulate DIR --config FILE`` reads a TOML file whose tables mirror :class:`SimConfig`:
``[vehicle]``, ``[wind]``, ``[noise]``, ``[clocks]``, ``[rates]`` override single fields; ``[[stations]]`` and
``[[flights]]`` replace the whole list; top-level keys set single fields (``fc_format = "ros2"`` writes each flight
controller as a ROS 2 bag, ``ros2_storage = "sqlite3"`` picks the bag's storage). Unknown keys are errors that name
the key and the file.

Presets (``windscope simulate --vehicle NAME --sensors NAME``) replace the ``[vehicle]`` and ``[rates]`` tables
before a TOML file's overrides apply; :data:`VEHICLE_PRESETS` and :data:`SENSOR_PRESETS` list them.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from windscope.errors import ManifestError, SimulationError
from windscope.sim.vehicle import VehicleParams
from windscope.sim.wind import WindConfig

__all__ = [
    "FC_FORMATS",
    "SENSOR_PRESETS",
    "VEHICLE_PRESETS",
    "ClockConfig",
    "FlightSpec",
    "NoiseConfig",
    "RateConfig",
    "SimConfig",
    "StationSpec",
    "default_config",
    "load_config",
    "quick_config",
]


@dataclass(frozen=True)
class NoiseConfig:
    """Sensor noise (one sigma unless stated) and fault rates."""

    imu_acc: float = 0.15  # m/s^2, white
    imu_acc_bias: float = 0.05  # m/s^2, constant per flight
    imu_gyro: float = 0.01  # rad/s
    imu_gyro_bias: float = 0.003
    attitude_deg: float = 0.15  # slowly varying estimation error
    gnss_pos_h: float = 0.15  # m, slowly varying (RTK fixed)
    gnss_pos_v: float = 0.25
    gnss_vel_h: float = 0.03  # m/s, white
    gnss_vel_v: float = 0.05
    baro_alt: float = 0.1
    anemometer: float = 0.01  # m/s
    bad_checksum_rate: float = 3e-4  # fraction of anemometer lines
    bad_status_rate: float = 2e-4  # fraction of lines that start a short fault burst


@dataclass(frozen=True)
class ClockConfig:
    """How wrong each device's clock is.

    A crystal's frequency error is a property of the device: each device gets one drift for the campaign
    (uniform within the bound) and each flight adds a small temperature-driven change.
    """

    pixhawk_drift_ppm: float = 50.0
    drift_per_flight_ppm: float = 1.5  # one sigma of the flight-to-flight change
    gps_latency_s: tuple[float, float] = (0.05, 0.2)
    gps_latency_jitter_s: float = 0.002
    rpm_rtc_error_s: float = 4.0
    rpm_drift_ppm: float = 50.0
    ntp_offset_s: float = 0.005
    ntp_jitter_s: float = 0.002
    # A ROS 2 bag's receipt times: the flight controller's messages reach the recorder this much later (the serial
    # or network link and the bridge), on the recording computer's NTP-disciplined clock (ntp_offset_s).
    transport_delay_s: tuple[float, float] = (0.002, 0.02)


@dataclass(frozen=True)
class RateConfig:
    """Logging rates (Hz) and the RPM logger's counting."""

    imu: float = 25.0
    attitude: float = 10.0
    gps: float = 5.0
    baro: float = 10.0
    rcou: float = 10.0
    rpm_window_ms: int = 250
    pulses_per_rev: int = 21


@dataclass(frozen=True)
class StationSpec:
    """A reference anemometer and the first day it stood in the field."""

    id: str
    model: str  # "windsonic" (2-axis, polar ASCII) or "windmaster" (3-axis, UVW ASCII)
    position: tuple[float, float, float]
    rate_hz: float
    since: str = "0000-00-00"  # ISO date


@dataclass(frozen=True)
class FlightSpec:
    """One flight of the campaign."""

    id: str
    date: str  # ISO date (UTC)
    start_utc: str  # HH:MM:SS, when the simulation (vehicle on the ground, logging) starts
    pattern: str  # hover | circle | square | figure8 | steady
    airborne_s: float
    wind_speed: float  # mean at 2 m, m/s
    wind_from_deg: float  # meteorological direction
    speed_mps: float = 0.0
    radius_m: float = 7.0
    altitude_m: float = 3.0
    heading_deg: float = 0.0
    notes: str = ""


_STATIONS = (
    StationSpec("sonic_a", "windsonic", (0.0, 0.0, 2.0), 4.0),
    StationSpec("sonic_b", "windmaster", (-10.0, 0.0, 2.0), 10.0, since="2022-01-01"),
)


def _f(n: int, date: str, start: str, pattern: str, minutes: float, wind: float, wdir: float, **kw: Any) -> FlightSpec:
    return FlightSpec(f"{date}_f{n}", date, start, pattern, minutes * 60.0, wind, wdir, **kw)


# Seven days, eighteen flights, 151 minutes airborne: the shape of the thesis' campaign (SCIENCE.md).
_THESIS_FLIGHTS = (
    _f(1, "2021-07-21", "17:40:00", "hover", 8, 2.0, 270, heading_deg=0, notes="hover, moderate wind"),
    _f(2, "2021-07-21", "18:10:00", "circle", 9, 2.0, 270, speed_mps=2.0, heading_deg=0),
    _f(
        1,
        "2021-08-06",
        "17:30:00",
        "hover",
        7,
        1.0,
        225,
        altitude_m=2.5,
        notes="low hover, thrust-constant identification",
    ),
    _f(2, "2021-08-06", "17:55:00", "circle", 9, 1.0, 225, speed_mps=3.0, heading_deg=90),
    _f(3, "2021-08-06", "18:25:00", "square", 8, 1.0, 225, speed_mps=4.0, heading_deg=0),
    _f(1, "2021-09-08", "18:00:00", "hover", 6, 0.5, 0, heading_deg=180),
    _f(2, "2021-09-08", "18:25:00", "square", 9, 0.5, 0, speed_mps=6.0, notes="fast square, near-zero wind"),
    _f(1, "2021-09-12", "18:00:00", "hover", 10, 3.0, 135, heading_deg=0, notes="hover, high wind"),
    _f(2, "2021-09-12", "18:30:00", "square", 9, 3.0, 135, speed_mps=5.0, notes="fast square, high wind"),
    _f(3, "2021-09-12", "19:00:00", "circle", 8, 3.0, 135, speed_mps=3.0, heading_deg=270),
    _f(1, "2022-01-28", "20:00:00", "hover", 8, 4.0, 90, heading_deg=90),
    _f(2, "2022-01-28", "20:30:00", "circle", 10, 4.0, 90, speed_mps=4.0),
    _f(3, "2022-01-28", "21:00:00", "square", 8, 4.0, 90, speed_mps=5.0, heading_deg=45),
    _f(1, "2022-02-04", "20:00:00", "hover", 9, 5.5, 240, heading_deg=0),
    _f(2, "2022-02-04", "20:30:00", "circle", 9, 5.5, 240, speed_mps=3.0, heading_deg=180),
    _f(1, "2022-02-19", "20:00:00", "hover", 8, 2.0, 315, heading_deg=315),
    _f(2, "2022-02-19", "20:30:00", "circle", 8, 2.0, 315, speed_mps=5.0),
    _f(3, "2022-02-19", "21:00:00", "square", 8, 2.0, 315, speed_mps=6.0, heading_deg=0),
)

_QUICK_FLIGHTS = (
    _f(1, "2021-09-12", "18:00:00", "hover", 1.0, 3.0, 135, notes="quick: hover"),
    _f(1, "2022-01-28", "20:00:00", "circle", 1.0, 4.0, 90, speed_mps=3.0, radius_m=6.0, notes="quick: circle"),
    _f(2, "2022-01-28", "20:10:00", "square", 1.0, 4.0, 90, speed_mps=4.0, notes="quick: square"),
)


@dataclass(frozen=True)
class SimConfig:
    """Everything the simulator needs; the defaults fly the thesis-shaped campaign."""

    seed: int = 1
    campaign: str = "thesis-sim"
    licence: str = "CC-BY-4.0"
    site: tuple[float, float, float] = (49.2606, -123.2460, 80.0)  # lat, lon (deg), alt (m MSL)
    geoid_undulation_m: float = -17.0
    home: tuple[float, float] = (6.0, -12.0)  # take-off spot, ENU m from the site origin
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    wind: WindConfig = field(default_factory=WindConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    clocks: ClockConfig = field(default_factory=ClockConfig)
    rates: RateConfig = field(default_factory=RateConfig)
    stations: tuple[StationSpec, ...] = _STATIONS
    flights: tuple[FlightSpec, ...] = _THESIS_FLIGHTS
    test_flights: tuple[str, ...] = ("2021-08-06_f1", "2021-09-12_f1", "2021-09-12_f2")
    dt_s: float = 0.01
    fc_format: str = "dataflash"  # the flight controller's log: one of FC_FORMATS
    ros2_storage: str = "mcap"  # with fc_format "ros2": the bag's storage, one of windscope.sim.ros2_writer.STORAGES


#: How the simulated flight controller's data is written: an ArduPilot DataFlash log, or a ROS 2 bag recorded on a
#: companion computer (windscope.sim.ros2_writer).
FC_FORMATS = ("dataflash", "ros2")


#: Vehicles the time base was not tuned to: mass 1.5-6 kg, 4 or 6 rotors, other controller bandwidths,
#: rotor noise, and motor commands (RCOU) that follow thrust rather than rotor speed.
VEHICLE_PRESETS: dict[str, VehicleParams] = {
    "thesis": VehicleParams(),
    "light": VehicleParams(
        name="simulated 1.5 kg quad (Pixhawk), fast attitude loop, RCOU on ArduPilot's thrust curve",
        mass_kg=1.5,
        thrust_constant=1.2e-5,
        arm_m=0.18,
        inertia=(0.012, 0.012, 0.022),
        rotor_time_constant_s=0.025,
        rpm_max=9000.0,
        rpm_idle=1500.0,
        body_drag_area_m2=(0.05, 0.07, 0.10),
        rotor_drag_coefficient=1.5e-4,
        att_bandwidth=14.0,
        rotor_noise_rpm=30.0,
        rcou_mapping="thrust",
        thrust_expo=0.65,
    ),
    "soft": VehicleParams(
        name="simulated 2.4 kg quad (Pixhawk), slow altitude loop, noisy rotors, RCOU linear in thrust",
        mass_kg=2.4,
        thrust_constant=2.2e-5,
        arm_m=0.25,
        inertia=(0.035, 0.035, 0.06),
        rpm_max=8000.0,
        body_drag_area_m2=(0.10, 0.14, 0.18),
        rotor_drag_coefficient=2.5e-4,
        vertical_gain_scale=0.35,
        rotor_noise_rpm=40.0,
        rcou_mapping="thrust",
    ),
    "heavy": VehicleParams(
        name="simulated 6 kg heavy-lift quad (Pixhawk), slow loops, common rotor noise",
        mass_kg=6.0,
        thrust_constant=6.5e-5,
        arm_m=0.5,
        inertia=(0.25, 0.25, 0.45),
        rotor_time_constant_s=0.07,
        body_drag_area_m2=(0.25, 0.30, 0.40),
        rotor_drag_coefficient=6.0e-4,
        pos_gain=1.0,
        vel_gain=1.8,
        att_bandwidth=6.0,
        rotor_noise_rpm=15.0,
        common_rotor_noise_rpm=25.0,
        rcou_mapping="thrust",
        thrust_expo=0.65,
    ),
    "hex": VehicleParams(
        name="simulated 4.5 kg hexarotor (Pixhawk)",
        mass_kg=4.5,
        thrust_constant=3.0e-5,
        rotor_count=6,
        spin=(1, -1, 1, -1, 1, -1),
        arm_m=0.4,
        inertia=(0.12, 0.12, 0.22),
        rpm_max=7500.0,
        body_drag_area_m2=(0.18, 0.22, 0.30),
        rotor_noise_rpm=20.0,
        common_rotor_noise_rpm=10.0,
    ),
}

#: Logging rates from the slowest to the fastest a time match should meet (IMU 10-400 Hz, GNSS 1-10 Hz).
SENSOR_PRESETS: dict[str, RateConfig] = {
    "thesis": RateConfig(),
    "slow": RateConfig(imu=10.0, attitude=5.0, gps=1.0, baro=5.0, rcou=5.0),
    "fast": RateConfig(imu=400.0, attitude=50.0, gps=10.0, baro=20.0, rcou=50.0),
}


def default_config(seed: int = 1) -> SimConfig:
    """The thesis-shaped campaign: 7 days, 18 flights, 151 minutes airborne."""
    return SimConfig(seed=seed)


def quick_config(seed: int = 1) -> SimConfig:
    """Three one-minute flights on two days (both stations on the second), for tests."""
    return SimConfig(seed=seed, campaign="quick-sim", flights=_QUICK_FLIGHTS, test_flights=("2021-09-12_f1",))


def _convert(path: Path, key: str, current: Any, value: Any) -> Any:
    if isinstance(current, bool) or current is None:
        ok = isinstance(value, bool)
    elif isinstance(current, int | float):
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        value = type(current)(value) if ok else value
    elif isinstance(current, str):
        ok = isinstance(value, str)
    elif isinstance(current, tuple) and all(isinstance(c, str) for c in current):  # lists of names
        ok = isinstance(value, list) and all(isinstance(v, str) for v in value)
        value = tuple(value) if ok else value
    elif isinstance(current, tuple):  # fixed-size vectors
        ok = isinstance(value, list) and len(value) == len(current)
        value = tuple(value) if ok else value
    else:
        ok = False
    if not ok:
        raise ManifestError(path, key, f"expected a value like {current!r}, found {value!r}")
    return value


def _override(path: Path, prefix: str, obj: Any, table: Any) -> Any:
    if not isinstance(table, dict):
        raise ManifestError(path, prefix, "must be a table")
    names = {f.name: f for f in dataclasses.fields(obj)}
    changes: dict[str, Any] = {}
    for key, value in table.items():
        full = f"{prefix}.{key}" if prefix else key
        if key not in names:
            raise ManifestError(path, full, f"unknown key; known keys: {', '.join(sorted(names))}")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            changes[key] = _override(path, full, current, value)
        elif key in ("flights", "stations"):
            item_type = FlightSpec if key == "flights" else StationSpec
            if not isinstance(value, list):
                raise ManifestError(path, full, "must be an array of tables")
            changes[key] = tuple(_build(path, f"{full}[{i}]", item_type, item) for i, item in enumerate(value))
        else:
            changes[key] = _convert(path, full, current, value)
    return dataclasses.replace(obj, **changes)


def _build(path: Path, prefix: str, cls: type[Any], table: Any) -> Any:
    if not isinstance(table, dict):
        raise ManifestError(path, prefix, "must be a table")
    names = {f.name: f for f in dataclasses.fields(cls)}
    for key in table:
        if key not in names:
            raise ManifestError(path, f"{prefix}.{key}", f"unknown key; known keys: {', '.join(sorted(names))}")
    missing = [n for n, f in names.items() if f.default is dataclasses.MISSING and n not in table]
    if missing:
        raise ManifestError(path, f"{prefix}.{missing[0]}", "is required but missing")
    values = {}
    for key, value in table.items():
        default = names[key].default
        probe = default if default is not dataclasses.MISSING else _EXAMPLES[cls][key]
        values[key] = _convert(path, f"{prefix}.{key}", probe, value)
    return cls(**values)


_EXAMPLES: dict[type[Any], dict[str, Any]] = {
    FlightSpec: {
        "id": "",
        "date": "",
        "start_utc": "",
        "pattern": "",
        "airborne_s": 0.0,
        "wind_speed": 0.0,
        "wind_from_deg": 0.0,
    },
    StationSpec: {"id": "", "model": "", "position": (0.0, 0.0, 0.0), "rate_hz": 0.0},
}


def _preset(kind: str, table: dict[str, Any], name: str) -> Any:
    if name not in table:
        raise SimulationError(f"unknown {kind} preset {name!r}; choose one of {', '.join(table)}")
    return table[name]


def load_config(
    path: str | Path | None,
    *,
    quick: bool = False,
    seed: int | None = None,
    vehicle: str | None = None,
    sensors: str | None = None,
    fc_format: str | None = None,
    ros2_storage: str | None = None,
) -> SimConfig:
    """The default (or quick) configuration, with a vehicle and a sensor preset, then a TOML file's overrides.

    ``seed``, ``fc_format`` and ``ros2_storage``, when given, win over the file's values (they are command options).
    """
    base = quick_config() if quick else default_config()
    if vehicle is not None:
        base = dataclasses.replace(base, vehicle=_preset("vehicle", VEHICLE_PRESETS, vehicle))
    if sensors is not None:
        base = dataclasses.replace(base, rates=_preset("sensors", SENSOR_PRESETS, sensors))
    if path is not None:
        config_path = Path(path)
        try:
            table = tomllib.loads(config_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ManifestError(config_path, "", "simulator config file not found") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise ManifestError(config_path, "", f"is not valid TOML: {err}") from None
        base = _override(config_path, "", base, table)
    if seed is not None:
        base = dataclasses.replace(base, seed=seed)
    if fc_format is not None:
        base = dataclasses.replace(base, fc_format=fc_format)
    if ros2_storage is not None:
        base = dataclasses.replace(base, ros2_storage=ros2_storage)
    return base
