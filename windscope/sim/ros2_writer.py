"""Write a simulated flight's flight-controller data as a rosbag2 bag, as a companion computer records it.

The bag is written with ``rosbags``' own writer (a genuine rosbag2 implementation), in MCAP storage by default or
SQLite3, format version 9, messages typed from the ROS 2 Humble type store (these types are the same in later
releases) and mavros' ``RCOut``, whose definition every bag embeds. Frames follow REP 103: the world frame ``map``
is East-North-Up with its origin at the campaign's site, the body frame ``base_link`` is Forward-Left-Up.

=========  ==============================  ==========================================================================
topic      type                            holds
=========  ==============================  ==========================================================================
/imu       sensor_msgs/msg/Imu             specific force and angular rate (FLU); no orientation (its covariance
                                           starts with -1, the message's "no estimate" mark)
/pose      geometry_msgs/msg/PoseStamped   the estimator's position (ENU metres from the site) and attitude
/odom      nav_msgs/msg/Odometry           the same pose, and the velocity in the body frame (child ``base_link``,
                                           as the message defines its twist)
/fix       sensor_msgs/msg/NavSatFix       GNSS fixes as the flight controller got them (height above the WGS 84
                                           ellipsoid, covariance unknown)
/rc/out    mavros_msgs/msg/RCOut           motor outputs, PWM microseconds (the definition is embedded in the bag)
/rosout    rcl_interfaces/msg/Log          the flight controller's text messages
=========  ==============================  ==========================================================================

Every message carries two times: its header stamp, on the flight controller's clock (:attr:`Stamps.header_ns`),
and the time the recorder received it, on the recording computer's clock (:attr:`Stamps.received_ns`), which the
bag stores as the message's time. The bag appears whole or not at all: it is written beside its place and moved
there when complete.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
import numpy.typing as npt
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from windscope.errors import SimulationError
from windscope.physics import rotation_matrix, to_body

__all__ = [
    "BAG_VERSION",
    "RC_OUT_DEFINITION",
    "RC_OUT_TYPE",
    "STORAGES",
    "TOPICS",
    "FlightControllerBag",
    "ImuSamples",
    "LogLines",
    "MotorOutputs",
    "NavSatFixes",
    "PoseSamples",
    "Stamps",
    "quaternion_from_euler",
    "write_flight_bag",
]

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

BAG_VERSION: Final[Literal[9]] = 9
STORAGES: dict[str, StoragePlugin] = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
_SUFFIX = {"mcap": ".mcap", "sqlite3": ".db3"}

RC_OUT_TYPE = "mavros_msgs/msg/RCOut"
#: mavros' RCOut (mavros_msgs/msg/RCOut.msg): what ``/mavros/rc/out`` publishes of the autopilot's servo outputs.
RC_OUT_DEFINITION = """\
# RAW Servo out state

std_msgs/Header header
uint16[] channels
"""

#: topic -> message type, in the order the connections are added.
TOPICS: dict[str, str] = {
    "/imu": "sensor_msgs/msg/Imu",
    "/pose": "geometry_msgs/msg/PoseStamped",
    "/odom": "nav_msgs/msg/Odometry",
    "/fix": "sensor_msgs/msg/NavSatFix",
    "/rc/out": RC_OUT_TYPE,
    "/rosout": "rcl_interfaces/msg/Log",
}

WORLD_FRAME = "map"
BODY_FRAME = "base_link"
GNSS_FRAME = "gps"
NODE_NAME = "ardupilot"

# sensor_msgs/NavSatStatus service bits: GPS only. NavSatFix's covariance type: unknown.
_SERVICE_GPS = 1
_COVARIANCE_TYPE_UNKNOWN = 0


@dataclass(frozen=True)
class Stamps:
    """The two times of a topic's messages, ns: the header stamp (the flight controller's clock) and the receipt
    (the recorder's clock, stored as the bag's message time)."""

    header_ns: IntArray
    received_ns: IntArray

    def __post_init__(self) -> None:
        if self.header_ns.shape != self.received_ns.shape or self.header_ns.ndim != 1:
            raise SimulationError(
                f"stamps: header {self.header_ns.shape} and receipt {self.received_ns.shape} times must be 1-D "
                "and of one length"
            )
        if len(self.header_ns) and (self.header_ns.min() < 0 or self.received_ns.min() < 0):
            raise SimulationError("stamps: ROS time starts at the Unix epoch; a negative stamp cannot be written")

    def __len__(self) -> int:
        return len(self.header_ns)


@dataclass(frozen=True)
class ImuSamples:
    """Inertial samples in the FLU body frame, with the white-noise sigmas their covariances state."""

    stamps: Stamps
    acc: Array  # (n, 3) specific force, m/s^2
    gyr: Array  # (n, 3) angular rate, rad/s
    acc_sigma: float
    gyr_sigma: float


@dataclass(frozen=True)
class PoseSamples:
    """The estimator's state: position and velocity in ENU, attitude as ENU/FLU Z-Y-X Euler angles, body rates."""

    stamps: Stamps
    position: Array  # (n, 3) m from the site origin
    velocity: Array  # (n, 3) m/s, ENU
    roll: Array
    pitch: Array
    yaw: Array
    rates: Array  # (n, 3) rad/s, FLU body


@dataclass(frozen=True)
class NavSatFixes:
    """GNSS fixes: latitude and longitude (deg), height above the ellipsoid (m) and NavSatStatus codes."""

    stamps: Stamps
    lat: Array
    lon: Array
    height: Array
    status: npt.NDArray[np.int8]  # -1 no fix, 0 fix, 1 SBAS, 2 ground-based augmentation (RTK)


@dataclass(frozen=True)
class MotorOutputs:
    """Servo outputs (PWM microseconds), one column per output channel."""

    stamps: Stamps
    pwm: npt.NDArray[np.uint16]  # (n, channels)


@dataclass(frozen=True)
class LogLines:
    """Text messages with their rcl_interfaces/Log levels (10 debug, 20 info, 30 warn, 40 error, 50 fatal)."""

    stamps: Stamps
    texts: Sequence[str]
    levels: npt.NDArray[np.uint8]


@dataclass(frozen=True)
class FlightControllerBag:
    """Everything the flight controller published during one flight."""

    imu: ImuSamples
    pose: PoseSamples
    fix: NavSatFixes
    motors: MotorOutputs
    log: LogLines


def quaternion_from_euler(roll: Array, pitch: Array, yaw: Array) -> Array:
    """Quaternions ``(x, y, z, w)`` of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (body FLU to world ENU), shape (n, 4)."""
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )


def _typestore() -> Typestore:
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(RC_OUT_DEFINITION, RC_OUT_TYPE))
    return store


class _Messages:
    """Builds messages with the type store's own classes and serialises them to CDR (little-endian, as rosbag2)."""

    def __init__(self, store: Typestore) -> None:
        self.store = store
        self.types = store.types
        self.time = store.types["builtin_interfaces/msg/Time"]
        self.header = store.types["std_msgs/msg/Header"]

    def stamp(self, ns: int) -> Any:
        return self.time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def header_at(self, ns: int, frame: str) -> Any:
        return self.header(stamp=self.stamp(ns), frame_id=frame)

    def serialise(self, messages: list[Any], msgtype: str) -> list[bytes]:
        return [bytes(self.store.serialize_cdr(m, msgtype)) for m in messages]


def _diagonal(sigma: float, size: int = 3) -> Array:
    return np.asarray(np.diag(np.full(size, sigma * sigma)).ravel(), dtype=np.float64)


def _imu(build: _Messages, imu: ImuSamples) -> list[bytes]:
    t = build.types
    imu_type, vector, quaternion = (
        t["sensor_msgs/msg/Imu"],
        t["geometry_msgs/msg/Vector3"],
        t["geometry_msgs/msg/Quaternion"],
    )
    no_orientation = np.zeros(9)
    no_orientation[0] = -1.0
    acc_cov, gyr_cov = _diagonal(imu.acc_sigma), _diagonal(imu.gyr_sigma)
    unknown = quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
    messages = [
        imu_type(
            header=build.header_at(stamp, BODY_FRAME),
            orientation=unknown,
            orientation_covariance=no_orientation,
            angular_velocity=vector(x=g[0], y=g[1], z=g[2]),
            angular_velocity_covariance=gyr_cov,
            linear_acceleration=vector(x=a[0], y=a[1], z=a[2]),
            linear_acceleration_covariance=acc_cov,
        )
        for stamp, a, g in zip(imu.stamps.header_ns.tolist(), imu.acc.tolist(), imu.gyr.tolist(), strict=True)
    ]
    return build.serialise(messages, "sensor_msgs/msg/Imu")


def _poses(build: _Messages, pose: PoseSamples) -> tuple[list[bytes], list[bytes]]:
    t = build.types
    point, quaternion, vector = (
        t["geometry_msgs/msg/Point"],
        t["geometry_msgs/msg/Quaternion"],
        t["geometry_msgs/msg/Vector3"],
    )
    pose_type, twist_type = t["geometry_msgs/msg/Pose"], t["geometry_msgs/msg/Twist"]
    stamped, odometry = t["geometry_msgs/msg/PoseStamped"], t["nav_msgs/msg/Odometry"]
    with_covariance, twist_covariance = (
        t["geometry_msgs/msg/PoseWithCovariance"],
        t["geometry_msgs/msg/TwistWithCovariance"],
    )
    q = quaternion_from_euler(pose.roll, pose.pitch, pose.yaw)
    # Odometry's twist is in the child frame: the ENU velocity turned into the body frame by the same attitude.
    velocity_body = to_body(rotation_matrix(pose.roll, pose.pitch, pose.yaw), pose.velocity)
    unknown = np.zeros(36)
    poses, odoms = [], []
    for stamp, p, r, v, w in zip(
        pose.stamps.header_ns.tolist(),
        pose.position.tolist(),
        q.tolist(),
        velocity_body.tolist(),
        pose.rates.tolist(),
        strict=True,
    ):
        here = pose_type(position=point(x=p[0], y=p[1], z=p[2]), orientation=quaternion(x=r[0], y=r[1], z=r[2], w=r[3]))
        poses.append(stamped(header=build.header_at(stamp, WORLD_FRAME), pose=here))
        odoms.append(
            odometry(
                header=build.header_at(stamp, WORLD_FRAME),
                child_frame_id=BODY_FRAME,
                pose=with_covariance(pose=here, covariance=unknown),
                twist=twist_covariance(
                    twist=twist_type(linear=vector(x=v[0], y=v[1], z=v[2]), angular=vector(x=w[0], y=w[1], z=w[2])),
                    covariance=unknown,
                ),
            )
        )
    return build.serialise(poses, "geometry_msgs/msg/PoseStamped"), build.serialise(odoms, "nav_msgs/msg/Odometry")


def _fixes(build: _Messages, fix: NavSatFixes) -> list[bytes]:
    t = build.types
    fix_type, status_type = t["sensor_msgs/msg/NavSatFix"], t["sensor_msgs/msg/NavSatStatus"]
    unknown_covariance = np.zeros(9)
    messages = [
        fix_type(
            header=build.header_at(stamp, GNSS_FRAME),
            status=status_type(status=status, service=_SERVICE_GPS),
            latitude=lat,
            longitude=lon,
            altitude=height,
            position_covariance=unknown_covariance,
            position_covariance_type=_COVARIANCE_TYPE_UNKNOWN,
        )
        for stamp, lat, lon, height, status in zip(
            fix.stamps.header_ns.tolist(),
            fix.lat.tolist(),
            fix.lon.tolist(),
            fix.height.tolist(),
            fix.status.tolist(),
            strict=True,
        )
    ]
    return build.serialise(messages, "sensor_msgs/msg/NavSatFix")


def _motors(build: _Messages, motors: MotorOutputs) -> list[bytes]:
    rc_out = build.types[RC_OUT_TYPE]
    messages = [
        rc_out(header=build.header_at(stamp, ""), channels=channels)
        for stamp, channels in zip(motors.stamps.header_ns.tolist(), motors.pwm.astype(np.uint16), strict=True)
    ]
    return build.serialise(messages, RC_OUT_TYPE)


def _log(build: _Messages, log: LogLines) -> list[bytes]:
    log_type = build.types["rcl_interfaces/msg/Log"]
    messages = [
        log_type(stamp=build.stamp(stamp), level=level, name=NODE_NAME, msg=text, file="", function="", line=0)
        for stamp, text, level in zip(log.stamps.header_ns.tolist(), log.texts, log.levels.tolist(), strict=True)
    ]
    return build.serialise(messages, "rcl_interfaces/msg/Log")


def _check_shapes(bag: FlightControllerBag) -> None:
    n_imu, n_pose = len(bag.imu.stamps), len(bag.pose.stamps)
    shapes = {
        "imu.acc": (bag.imu.acc.shape, (n_imu, 3)),
        "imu.gyr": (bag.imu.gyr.shape, (n_imu, 3)),
        "pose.position": (bag.pose.position.shape, (n_pose, 3)),
        "pose.velocity": (bag.pose.velocity.shape, (n_pose, 3)),
        "pose.rates": (bag.pose.rates.shape, (n_pose, 3)),
        "pose.roll": (bag.pose.roll.shape, (n_pose,)),
        "pose.pitch": (bag.pose.pitch.shape, (n_pose,)),
        "pose.yaw": (bag.pose.yaw.shape, (n_pose,)),
        "fix.lat": (bag.fix.lat.shape, (len(bag.fix.stamps),)),
        "fix.lon": (bag.fix.lon.shape, (len(bag.fix.stamps),)),
        "fix.height": (bag.fix.height.shape, (len(bag.fix.stamps),)),
        "fix.status": (bag.fix.status.shape, (len(bag.fix.stamps),)),
        "motors.pwm": (bag.motors.pwm.shape[:1], (len(bag.motors.stamps),)),
        "log.levels": (bag.log.levels.shape, (len(bag.log.stamps),)),
    }
    for name, (shape, expected) in shapes.items():
        if shape != expected:
            raise SimulationError(f"flight-controller bag: {name} has shape {shape}, expected {expected}")
    if len(bag.log.texts) != len(bag.log.stamps):
        raise SimulationError(f"flight-controller bag: {len(bag.log.texts)} log texts for {len(bag.log.stamps)} stamps")


def write_flight_bag(path: str | Path, bag: FlightControllerBag, *, storage: str = "mcap") -> Path:
    """Write ``bag`` as a rosbag2 bag folder at ``path`` (``metadata.yaml`` and one storage file).

    Messages are written in the order the recorder received them, as ``ros2 bag record`` writes them.

    Args:
        path: the bag folder to create; it must not exist.
        bag: the flight controller's messages.
        storage: ``"mcap"`` or ``"sqlite3"``.

    Returns:
        The storage file (``<path>/<name>.mcap`` or ``.db3``): a bag readable without its ``metadata.yaml``.

    Raises:
        SimulationError: an unknown storage, a folder already at ``path``, or arrays of mismatched shapes.
    """
    folder = Path(path)
    if storage not in STORAGES:
        raise SimulationError(f"{folder}: unknown rosbag2 storage {storage!r}; choose one of {', '.join(STORAGES)}")
    if folder.exists():
        raise SimulationError(f"{folder} exists already; a bag is written into a new folder")
    _check_shapes(bag)
    build = _Messages(_typestore())
    poses, odoms = _poses(build, bag.pose)
    payloads = {
        "/imu": (bag.imu.stamps, _imu(build, bag.imu)),
        "/pose": (bag.pose.stamps, poses),
        "/odom": (bag.pose.stamps, odoms),
        "/fix": (bag.fix.stamps, _fixes(build, bag.fix)),
        "/rc/out": (bag.motors.stamps, _motors(build, bag.motors)),
        "/rosout": (bag.log.stamps, _log(build, bag.log)),
    }
    # Written one level down in a hidden sibling, then moved: the folder's name is the storage file's stem.
    staging = folder.parent / f".{folder.name}.partial"
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    try:
        with Writer(staging / folder.name, version=BAG_VERSION, storage_plugin=STORAGES[storage]) as writer:
            connections = [
                writer.add_connection(topic, msgtype, typestore=build.store) for topic, msgtype in TOPICS.items()
            ]
            times = np.concatenate([payloads[topic][0].received_ns for topic in TOPICS])
            which = np.concatenate([np.full(len(payloads[topic][0]), i) for i, topic in enumerate(TOPICS)])
            index = np.concatenate([np.arange(len(payloads[topic][0])) for topic in TOPICS])
            data = [payloads[topic][1] for topic in TOPICS]
            for k in np.argsort(times, kind="stable").tolist():
                writer.write(connections[which[k]], int(times[k]), data[which[k]][index[k]])
        os.replace(staging / folder.name, folder)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return folder / f"{folder.name}{_SUFFIX[storage]}"
