"""ROS 2 bag reading: windscope's reader against rosbags' own raw deserialisation, on the same bag, in one run.

Target (issue 15): windscope's ``ingest.rosbag.read`` reads at least 0.5x the messages per second of rosbags'
raw deserialisation (``rosbags.rosbag2.Reader`` and ``Typestore.deserialize_cdr`` of every message, nothing more),
in MCAP and in SQLite3 storage.

The bag is a flight controller's as ``windscope.sim.ros2_writer`` writes it: /imu at 200 Hz, /pose, /odom and /rc/out
at 50 Hz, /fix at 5 Hz, a few /rosout lines, for ten minutes (``--quick``: one minute); both sides decode every
message. windscope's figure is the whole read: messages to canonical Arrow streams with the clock model and report.

Usage: ``.venv/bin/python benchmarks/bench_rosbag.py [--quick] [--repeats N] [--minutes M]``. Appends a dated
section to ``benchmarks/RESULTS.md`` (``--json FILE``: hands it to ``run.py`` instead).
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from common import Figure, Timing, judged, load_average, parse_arguments, publish, timed
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from windscope.ingest import rosbag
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

RATIO_TARGET = 0.5
IMU_HZ, POSE_HZ, FIX_HZ = 200, 50, 5
START_NS = 1_643_400_000_000_000_000  # 2022-01-28, a flight of the simulated campaign's days


def _stamps(seconds: float, rate_hz: int, phase_ns: int, rng: np.random.Generator) -> Stamps:
    header = START_NS + phase_ns + np.arange(int(seconds * rate_hz), dtype=np.int64) * (1_000_000_000 // rate_hz)
    delay = np.maximum.accumulate(header + rng.integers(2_000_000, 20_000_000, len(header)))
    return Stamps(header, delay)


def build_bag(folder: Path, minutes: float, storage: str, seed: int = 7) -> Path:
    """A flight controller's bag of ``minutes`` with every topic the reader maps; returns its storage file."""
    rng = np.random.default_rng(seed)
    seconds = minutes * 60.0
    imu = _stamps(seconds, IMU_HZ, 0, rng)
    pose = _stamps(seconds, POSE_HZ, 1_000_000, rng)
    fix = _stamps(seconds, FIX_HZ, 2_000_000, rng)
    n_imu, n_pose, n_fix = len(imu), len(pose), len(fix)
    heading = np.cumsum(rng.normal(0, 0.01, n_pose))
    bag = FlightControllerBag(
        imu=ImuSamples(
            imu,
            rng.normal([0, 0, 9.81], 0.5, (n_imu, 3)),
            rng.normal(0, 0.1, (n_imu, 3)),
            acc_sigma=0.15,
            gyr_sigma=0.01,
        ),
        pose=PoseSamples(
            pose,
            np.cumsum(rng.normal(0, 0.05, (n_pose, 3)), axis=0),
            rng.normal(0, 2.0, (n_pose, 3)),
            rng.normal(0, 0.05, n_pose),
            rng.normal(0, 0.05, n_pose),
            np.angle(np.exp(1j * heading)),
            rng.normal(0, 0.1, (n_pose, 3)),
        ),
        fix=NavSatFixes(
            fix,
            49.2606 + rng.normal(0, 1e-5, n_fix),
            -123.246 + rng.normal(0, 1e-5, n_fix),
            63.0 + rng.normal(0, 0.2, n_fix),
            np.full(n_fix, 2, dtype=np.int8),
        ),
        motors=MotorOutputs(
            _stamps(seconds, POSE_HZ, 3_000_000, rng), rng.integers(1100, 1900, (n_pose, 8)).astype(np.uint16)
        ),
        log=LogLines(
            Stamps(np.array([START_NS, START_NS + 5_000_000_000]), np.array([START_NS + 1, START_NS + 5_000_000_001])),
            ["ArduCopter V4.3.7 (c9a5b39f)", "EKF3 IMU0 is using GPS"],
            np.array([20, 20], dtype=np.uint8),
        ),
    )
    return write_flight_bag(folder / f"bench_{storage}", bag, storage=storage)


def rosbags_deserialise(path: Path) -> int:
    """Every message of the bag read and deserialised by rosbags (its type store plus the bag's definitions)."""
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    count = 0
    with Reader(path) as reader:
        types = {}
        for connection in reader.connections:
            types.update(get_types_from_msg(connection.msgdef.data, connection.msgtype))
        typestore.register(types)
        for connection, _timestamp, raw in reader.messages():
            typestore.deserialize_cdr(raw, connection.msgtype)
            count += 1
    return count


def windscope_read(path: Path) -> int:
    """The bag read into canonical streams; the messages it went through."""
    return sum(rosbag.read(path).report.records.values())


@dataclass(frozen=True)
class Measured:
    """One storage's figures: messages, and the median seconds of each reader."""

    storage: str
    size_bytes: int
    messages: int
    windscope: Timing
    rosbags: Timing

    @property
    def windscope_rate(self) -> float:
        return self.messages / self.windscope.median

    @property
    def rosbags_rate(self) -> float:
        return self.messages / self.rosbags.median

    @property
    def ratio(self) -> float:
        return self.windscope_rate / self.rosbags_rate


def measure(path: Path, storage: str, repeats: int) -> Measured:
    """Both readers on one bag, alternating run by run so that a change of load weighs on both alike."""
    messages = windscope_read(path)
    deserialised = rosbags_deserialise(path)
    if deserialised != messages:
        raise SystemExit(f"{path}: windscope went through {messages} messages, rosbags {deserialised}")
    ours: list[float] = []
    theirs: list[float] = []
    for _ in range(repeats):
        ours += timed(lambda: windscope_read(path), 1).runs
        theirs += timed(lambda: rosbags_deserialise(path), 1).runs
    return Measured(storage, path.stat().st_size, messages, Timing(tuple(ours)), Timing(tuple(theirs)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, help="length of the flight in the bag (default 10, quick 1)")
    args = parse_arguments(parser, repeats=5, quick_repeats=2)
    minutes = args.minutes if args.minutes is not None else (1.0 if args.quick else 10.0)
    load_at_start = load_average()
    results: list[Measured] = []
    with tempfile.TemporaryDirectory() as tmp:
        for storage in STORAGES:
            path = build_bag(Path(tmp), minutes, storage)
            results.append(measure(path, storage, args.repeats))
    figures: list[Figure] = []
    for m in results:
        name = f"ROS 2 bag ({m.storage}, {minutes:g} min, {m.messages:,} messages)"
        figures += [
            judged(
                f"{name}: windscope over rosbags' raw deserialisation",
                m.ratio,
                "x",
                op=">=",
                target=RATIO_TARGET,
                quick=args.quick,
            ),
            judged(f"{name}: windscope rosbag.read", m.windscope_rate, "msg/s"),
            judged(f"{name}: rosbags Reader + deserialize_cdr", m.rosbags_rate, "msg/s"),
        ]
    lines = [
        "| storage | MB | messages | windscope msg/s | rosbags msg/s | ratio (target >= 0.5x) | windscope runs | "
        "rosbags runs |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m in results:
        lines.append(
            f"| {m.storage} | {m.size_bytes / 1e6:.1f} | {m.messages:,} | {m.windscope_rate:,.0f} | "
            f"{m.rosbags_rate:,.0f} | {m.ratio:.2f}x | {m.windscope.spread()} | {m.rosbags.spread()} |"
        )
    notes = [
        f"Median of {args.repeats} runs each, the two readers alternating on the same bag file.",
        "windscope: `windscope.ingest.rosbag.read(storage file)`: every message to the canonical streams (imu, "
        "attitude, gnss, rotors, events), clock model and report.",
        "rosbags: `rosbags.rosbag2.Reader(storage file)` and `Typestore.deserialize_cdr` of every message, the bag's "
        "embedded definitions registered first; nothing is done with the messages.",
        f"Bag: `windscope.sim.ros2_writer.write_flight_bag`, /imu {IMU_HZ} Hz, /pose, /odom and /rc/out (8 channels) "
        f"{POSE_HZ} Hz, /fix "
        f"{FIX_HZ} Hz, 2 /rosout lines, seed 7. Each topic's messages share one byte layout (one frame id, fixed-size "
        "fields), as a flight controller's topics do: the case the reader decodes column-wise from the CDR bytes; "
        "other messages go through rosbags' deserialiser.",
    ]
    shortfalls = [m for m in results if m.ratio < RATIO_TARGET]
    for m in shortfalls:
        notes.append(
            f"{m.storage}: below the 0.5x target by {RATIO_TARGET - m.ratio:.2f}x "
            f"(windscope would need {RATIO_TARGET * m.rosbags_rate:,.0f} msg/s, it read {m.windscope_rate:,.0f})."
        )
    command = "`.venv/bin/python benchmarks/bench_rosbag.py" + (" --quick" if args.quick else "") + "`"
    notes.append(f"Command: {command}.")
    details = "\n".join([*lines, "", *(f"- {n}" for n in notes)])
    publish(args, "ROS 2 bag reading", figures, details, load_at_start)


if __name__ == "__main__":
    main()
