"""ROS 2 bags for the reader's tests, written by ``rosbags``' own rosbag2 writer (a genuine implementation).

:func:`write_bag` writes a bag of the standard topics (and, with ``px4=True``, PX4's ``px4_msgs`` topics with their
definitions embedded) from :class:`Flight`'s known values; :func:`split_bag` makes a split bag of two of them.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore
from ruamel.yaml import YAML

START_NS = 1_754_999_000_000_000_000  # 2025-08-12T11:43:20Z
PERIOD_NS = 20_000_000
RECEIVE_LAG_NS = 3_000_000  # the recorder receives every message this long after its header stamp

# px4_msgs definitions as PX4 v1.15 ships them (msg/*.msg), only the fields the reader needs and their neighbours.
PX4_DEFINITIONS = {
    "px4_msgs/msg/SensorCombined": """uint64 timestamp
float32[3] gyro_rad
uint32 gyro_integral_dt
int32 accelerometer_timestamp_relative
float32[3] accelerometer_m_s2
uint32 accelerometer_integral_dt
uint8 accelerometer_clipping
uint8 gyro_clipping
uint8 accel_calibration_count
uint8 gyro_calibration_count
""",
    "px4_msgs/msg/VehicleOdometry": """uint64 timestamp
uint64 timestamp_sample
uint8 POSE_FRAME_UNKNOWN = 0
uint8 POSE_FRAME_NED = 1
uint8 POSE_FRAME_FRD = 2
uint8 pose_frame
float32[3] position
float32[4] q
uint8 VELOCITY_FRAME_UNKNOWN = 0
uint8 VELOCITY_FRAME_NED = 1
uint8 VELOCITY_FRAME_FRD = 2
uint8 VELOCITY_FRAME_BODY_FRD = 3
uint8 velocity_frame
float32[3] velocity
float32[3] angular_velocity
float32[3] position_variance
float32[3] orientation_variance
float32[3] velocity_variance
uint8 reset_counter
int8 quality
""",
    "px4_msgs/msg/VehicleGlobalPosition": """uint64 timestamp
uint64 timestamp_sample
float64 lat
float64 lon
float32 alt
float32 alt_ellipsoid
bool lat_lon_valid
bool alt_valid
float32 delta_alt
float32 delta_terrain
uint8 lat_lon_reset_counter
uint8 alt_reset_counter
uint8 terrain_reset_counter
float32 eph
float32 epv
float32 terrain_alt
bool terrain_alt_valid
bool dead_reckoning
""",
    "px4_msgs/msg/ActuatorMotors": """uint64 timestamp
uint64 timestamp_sample
uint8 ACTUATOR_FUNCTION_MOTOR1 = 101
uint8 NUM_CONTROLS = 12
uint16 reversible_flags
float32[12] control
""",
}


# mavros' servo outputs (mavros_msgs/msg/RCOut.msg): not a ROS 2 core type, so a bag must embed it.
RC_OUT_DEFINITION = """std_msgs/Header header
uint16[] channels
"""


def typestore(px4: bool = False) -> Typestore:
    """The latest ROS 2 types and mavros' RCOut, and PX4's when asked."""
    store = get_typestore(Stores.LATEST)
    store.register(get_types_from_msg(RC_OUT_DEFINITION, "mavros_msgs/msg/RCOut"))
    if px4:
        for name, text in PX4_DEFINITIONS.items():
            store.register(get_types_from_msg(text, name))
    return store


def quaternion_wxyz(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """The quaternion of ``Rz(yaw) Ry(pitch) Rx(roll)`` (w, x, y, z)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return (
        float(cr * cp * cy + sr * sp * sy),
        float(sr * cp * cy - cr * sp * sy),
        float(cr * sp * cy + sr * cp * sy),
        float(cr * cp * sy - sr * sp * cy),
    )


@dataclass(frozen=True)
class Flight:
    """Known values, one per message index ``i`` of every topic."""

    n: int = 40
    roll: float = 0.1
    pitch: float = -0.2
    yaw: float = 2.5

    def stamp(self, i: int) -> int:
        return START_NS + i * PERIOD_NS

    def acc(self, i: int) -> tuple[float, float, float]:
        return (0.1 * i, -0.05 * i, 9.81 + 0.01 * i)

    def gyr(self, i: int) -> tuple[float, float, float]:
        return (0.01 * i, 0.02, -0.03 * i)

    def position(self, i: int) -> tuple[float, float, float]:
        return (1.0 + 0.5 * i, -2.0 + 0.25 * i, 10.0 + 0.1 * i)

    def velocity(self, i: int) -> tuple[float, float, float]:
        return (0.5 + 0.01 * i, 0.25, 0.1)

    def fix(self, i: int) -> tuple[float, float, float]:
        return (49.2606 + 1e-6 * i, -123.246 - 2e-6 * i, 80.0 + 0.1 * i)


def _header(store: Typestore, stamp_ns: int, frame: str) -> Any:
    time = store.types["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    return store.types["std_msgs/msg/Header"](stamp=time, frame_id=frame)


def _vector(store: Typestore, xyz: tuple[float, float, float]) -> Any:
    return store.types["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2])


def _pose(store: Typestore, flight: Flight, i: int) -> Any:
    w, x, y, z = quaternion_wxyz(flight.roll, flight.pitch, flight.yaw)
    t = store.types
    return t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](*flight.position(i)),
        orientation=t["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
    )


def standard_messages(store: Typestore, flight: Flight, i: int) -> dict[tuple[str, str], Any]:
    """(topic, type) -> the ``i``-th message of every standard topic."""
    t = store.types
    stamp = flight.stamp(i)
    zeros9 = np.zeros(9)
    imu = t["sensor_msgs/msg/Imu"](
        header=_header(store, stamp, "base_link"),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.array([-1.0, *np.zeros(8)]),
        angular_velocity=_vector(store, flight.gyr(i)),
        angular_velocity_covariance=zeros9,
        linear_acceleration=_vector(store, flight.acc(i)),
        linear_acceleration_covariance=zeros9,
    )
    pose = t["geometry_msgs/msg/PoseStamped"](header=_header(store, stamp, "map"), pose=_pose(store, flight, i))
    twist = t["geometry_msgs/msg/Twist"](linear=_vector(store, flight.velocity(i)), angular=_vector(store, (0, 0, 0)))
    odom = t["nav_msgs/msg/Odometry"](
        header=_header(store, stamp, "odom"),
        child_frame_id="base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(store, flight, i), covariance=np.zeros(36)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
    )
    lat, lon, alt = flight.fix(i)
    fix = t["sensor_msgs/msg/NavSatFix"](
        header=_header(store, stamp, "gps"),
        status=t["sensor_msgs/msg/NavSatStatus"](status=0 if i else -1, service=1),
        latitude=lat,
        longitude=lon,
        altitude=alt,
        position_covariance=np.array([0.25, 0, 0, 0, 0.36, 0, 0, 0, 1.0]),
        position_covariance_type=2,
    )
    twist_stamped = t["geometry_msgs/msg/TwistStamped"](header=_header(store, stamp, "map"), twist=twist)
    log = t["rcl_interfaces/msg/Log"](
        stamp=_header(store, stamp, "").stamp,
        level=20 if i % 2 else 30,
        name="fc",
        msg=f"message {i}",
        file="fc.cpp",
        function="step",
        line=i,
    )
    text = t["std_msgs/msg/String"](data=f"hello {i}")
    return {
        ("/imu", "sensor_msgs/msg/Imu"): imu,
        ("/pose", "geometry_msgs/msg/PoseStamped"): pose,
        ("/odom", "nav_msgs/msg/Odometry"): odom,
        ("/fix", "sensor_msgs/msg/NavSatFix"): fix,
        ("/velocity", "geometry_msgs/msg/TwistStamped"): twist_stamped,
        ("/rosout", "rcl_interfaces/msg/Log"): log,
        ("/chatter", "std_msgs/msg/String"): text,
    }


def ned_quaternion(flight: Flight) -> tuple[float, float, float, float]:
    """The FRD-to-NED quaternion of the flight's attitude given as NED Euler angles (roll, pitch, heading)."""
    return quaternion_wxyz(flight.roll, flight.pitch, flight.yaw)


def px4_messages(store: Typestore, flight: Flight, i: int) -> dict[tuple[str, str], Any]:
    """(topic, type) -> the ``i``-th message of every PX4 topic (NED/FRD; microsecond boot-time stamps)."""
    t = store.types
    boot_us = 1_000_000 + i * 20_000
    combined = t["px4_msgs/msg/SensorCombined"](
        timestamp=boot_us,
        gyro_rad=np.array(flight.gyr(i), dtype=np.float32),
        gyro_integral_dt=4000,
        accelerometer_timestamp_relative=0,
        accelerometer_m_s2=np.array(flight.acc(i), dtype=np.float32),
        accelerometer_integral_dt=4000,
        accelerometer_clipping=0,
        gyro_clipping=0,
        accel_calibration_count=1,
        gyro_calibration_count=1,
    )
    f3 = np.zeros(3, dtype=np.float32)
    odometry = t["px4_msgs/msg/VehicleOdometry"](
        timestamp=boot_us,
        timestamp_sample=boot_us,
        pose_frame=1,
        position=np.array(flight.position(i), dtype=np.float32),
        q=np.array(ned_quaternion(flight), dtype=np.float32),
        velocity_frame=1,
        velocity=np.array(flight.velocity(i), dtype=np.float32),
        angular_velocity=f3,
        position_variance=f3,
        orientation_variance=f3,
        velocity_variance=f3,
        reset_counter=0,
        quality=100,
    )
    lat, lon, alt = flight.fix(i)
    global_position = t["px4_msgs/msg/VehicleGlobalPosition"](
        timestamp=boot_us,
        timestamp_sample=boot_us,
        lat=lat,
        lon=lon,
        alt=alt,
        alt_ellipsoid=alt + 30,
        lat_lon_valid=True,
        alt_valid=True,
        delta_alt=0.0,
        delta_terrain=0.0,
        lat_lon_reset_counter=0,
        alt_reset_counter=0,
        terrain_reset_counter=0,
        eph=0.5,
        epv=0.8,
        terrain_alt=0.0,
        terrain_alt_valid=False,
        dead_reckoning=False,
    )
    controls = np.full(12, np.nan, dtype=np.float32)
    controls[:4] = [0.5 + 0.01 * i, 0.52, 0.54, 0.56]
    motors = t["px4_msgs/msg/ActuatorMotors"](
        timestamp=boot_us, timestamp_sample=boot_us, reversible_flags=0, control=controls
    )
    return {
        ("/fmu/out/sensor_combined", "px4_msgs/msg/SensorCombined"): combined,
        ("/fmu/out/vehicle_odometry", "px4_msgs/msg/VehicleOdometry"): odometry,
        ("/fmu/out/vehicle_global_position", "px4_msgs/msg/VehicleGlobalPosition"): global_position,
        ("/fmu/out/actuator_motors", "px4_msgs/msg/ActuatorMotors"): motors,
    }


def write_bag(
    folder: Path,
    *,
    storage: str = "mcap",
    flight: Flight | None = None,
    px4: bool = False,
    standard: bool = True,
    first: int = 0,
    extra: dict[tuple[str, str], list[Any]] | None = None,
    only: set[str] | None = None,
) -> Path:
    """Write a rosbag2 bag of messages ``first .. first + n - 1`` of each topic (``only`` those topics when given)
    and of ``extra`` (lists of messages per topic); returns the bag folder.

    Every message is received (the bag's time) :data:`RECEIVE_LAG_NS` after its header stamp; PX4 topics at the
    same index are received at the same time.
    """
    flight = flight or Flight()
    store = typestore(px4)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(folder, version=9, storage_plugin=plugin) as writer:
        connections: dict[tuple[str, str], Any] = {}
        for i in range(first, first + flight.n):
            messages: dict[tuple[str, str], Any] = {}
            if standard:
                messages.update(standard_messages(store, flight, i))
            if px4:
                messages.update(px4_messages(store, flight, i))
            if only is not None:
                messages = {key: m for key, m in messages.items() if key[0] in only}
            for key, values in (extra or {}).items():
                messages[key] = values[i - first]
            for (topic, msgtype), message in messages.items():
                if (topic, msgtype) not in connections:
                    connections[(topic, msgtype)] = writer.add_connection(topic, msgtype, typestore=store)
                data = store.serialize_cdr(message, msgtype)
                writer.write(connections[(topic, msgtype)], flight.stamp(i) + RECEIVE_LAG_NS, data)
    return folder


def split_bag(folder: Path, *, storage: str = "mcap", flight: Flight | None = None, keep_metadata: bool = True) -> Path:
    """A bag split in two storage files (messages 0..n-1 and n..2n-1), as rosbag2's ``--max-bag-size`` leaves it."""
    flight = flight or Flight()
    parts = [
        write_bag(folder.with_name(f"{folder.name}_part{k}"), storage=storage, flight=flight, first=k * flight.n)
        for k in range(2)
    ]
    folder.mkdir()
    suffix = ".mcap" if storage == "mcap" else ".db3"
    names = [f"{folder.name}_{k}{suffix}" for k in range(2)]
    for part, name in zip(parts, names, strict=True):
        (storage_file,) = [p for p in part.iterdir() if p.suffix == suffix]
        shutil.move(storage_file, folder / name)
    if keep_metadata:
        yaml = YAML(typ="safe")
        documents = [yaml.load((part / "metadata.yaml").read_text()) for part in parts]
        info = documents[0]["rosbag2_bagfile_information"]
        info["relative_file_paths"] = names
        info["message_count"] = sum(d["rosbag2_bagfile_information"]["message_count"] for d in documents)
        info["files"] = [
            {**d["rosbag2_bagfile_information"]["files"][0], "path": name}
            for d, name in zip(documents, names, strict=True)
        ]
        with open(folder / "metadata.yaml", "w", encoding="utf-8") as handle:
            yaml.dump(documents[0], handle)
    for part in parts:
        shutil.rmtree(part)
    return folder
