"""The simulator's ROS 2 bags: genuine rosbag2 (rosbags reads them back) holding the flight controller's samples."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader

from windscope.errors import SimulationError
from windscope.ingest.clock import ClockModel
from windscope.ingest.dataflash import read_messages
from windscope.ingest.gpstime import gps_to_utc_ns
from windscope.physics import enu_flu_euler_from_ned_frd, euler_from_matrix, rotation_matrix, wrap_angle
from windscope.schemas.manifest import Flight, load_campaign
from windscope.sim.campaign import simulate_campaign
from windscope.sim.config import FC_FORMATS, load_config, quick_config
from windscope.sim.ros2_writer import (
    RC_OUT_TYPE,
    STORAGES,
    TOPICS,
    FlightControllerBag,
    ImuSamples,
    LogLines,
    MotorOutputs,
    NavSatFixes,
    PoseSamples,
    Stamps,
    quaternion_from_euler,
    write_flight_bag,
)


def _pairs(ros2: Path, dataflash: Path) -> list[tuple[Flight, Flight]]:
    """The flights of the ROS 2 campaign beside those of the DataFlash campaign of the same seed."""
    return list(zip(load_campaign(ros2).flights, load_campaign(dataflash).flights, strict=True))


def _messages(bag: Path) -> dict[str, list[tuple[int, Any]]]:
    """topic -> [(bag time, deserialised message)], as rosbags reads them."""
    out: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([bag]) as reader:
        for connection, timestamp, raw in reader.messages():
            out.setdefault(connection.topic, []).append((timestamp, reader.deserialize(raw, connection.msgtype)))
    return out


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _header_ns(messages: list[tuple[int, Any]]) -> np.ndarray:
    return np.array([_ns(m.header.stamp) for _, m in messages], dtype=np.int64)


def _rotation(q: np.ndarray) -> np.ndarray:
    """The rotation matrices (body to world) of quaternions (x, y, z, w), shape (n, 3, 3)."""
    x, y, z, w = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def _quaternions(orientations: list[Any]) -> np.ndarray:
    return np.array([[o.x, o.y, o.z, o.w] for o in orientations])


def test_the_manifest_lists_each_bag_and_rosbags_reads_every_topic(ros2_quick_campaign: Path) -> None:
    campaign = load_campaign(ros2_quick_campaign)
    for flight in campaign.flights:
        folder = flight.files["pixhawk"]  # the bag: a folder with metadata.yaml and one storage file
        storage = folder / f"{folder.name}.mcap"
        assert (folder / "metadata.yaml").is_file() and sorted(folder.iterdir()) == [folder / "metadata.yaml", storage]
        with AnyReader([folder]) as reader:
            types = {c.topic: c.msgtype for c in reader.connections}
            counts = {c.topic: c.msgcount for c in reader.connections}
            rc_out = next(c for c in reader.connections if c.msgtype == RC_OUT_TYPE)
            assert "uint16[] channels" in rc_out.msgdef.data  # the mavros type travels with the bag
        assert types == TOPICS
        # The DataFlash log's rates: IMU 25 Hz, attitude (pose, odometry) and motor outputs 10 Hz, GNSS 5 Hz.
        assert counts["/imu"] / counts["/pose"] == pytest.approx(2.5, rel=0.01)
        assert counts["/odom"] == counts["/pose"] and counts["/rc/out"] == pytest.approx(counts["/pose"], abs=1)
        assert counts["/pose"] / counts["/fix"] == pytest.approx(2.0, rel=0.02)
        assert counts["/rosout"] == 6
        # The storage file alone (no metadata.yaml) is a bag too, with the same messages.
        with Reader(storage) as bare:
            assert sum(c.msgcount for c in bare.connections) == sum(counts.values())


def test_the_bag_holds_the_samples_of_the_dataflash_log(ros2_quick_campaign: Path, quick_campaign: Path) -> None:
    """Same seed, same flights: the bag carries the DataFlash log's very samples, in REP 103 frames."""
    undulation = quick_config().geoid_undulation_m
    for ours, theirs in _pairs(ros2_quick_campaign, quick_campaign):
        bag = _messages(ours.files["pixhawk"])
        log = read_messages(theirs.files["pixhawk"])
        imu, att, gps, rcou = log["IMU[0]"], log["ATT"], log["GPS[0]"], log["RCOU"]

        def column(table: Any, name: str) -> np.ndarray:
            return np.asarray(table.column(name).to_numpy(), dtype=np.float64)

        # One shift from the boot clock to the header stamps, for every topic: the FC's real-time clock.
        shifts = {
            topic: _header_ns(bag[topic]) - np.asarray(table.column("TimeUS").to_numpy(), dtype=np.int64) * 1000
            for topic, table in (("/imu", imu), ("/pose", att), ("/odom", att), ("/fix", gps), ("/rc/out", rcou))
        }
        shift = shifts["/imu"][0]
        assert all(np.all(s == shift) for s in shifts.values())

        acc = np.array(
            [[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z] for _, m in bag["/imu"]]
        )
        gyr = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z] for _, m in bag["/imu"]])
        flu = np.array([1.0, -1.0, -1.0])  # DataFlash logs FRD
        assert np.allclose(acc, np.stack([column(imu, f"Acc{a}") for a in "XYZ"], 1) * flu, atol=1e-5)
        assert np.allclose(gyr, np.stack([column(imu, f"Gyr{a}") for a in "XYZ"], 1) * flu, atol=1e-6)
        assert all(m.orientation_covariance[0] == -1.0 for _, m in bag["/imu"])  # no orientation in /imu

        roll, pitch, yaw = enu_flu_euler_from_ned_frd(*(np.radians(column(att, k)) for k in ("Roll", "Pitch", "Yaw")))
        poses = _quaternions([m.pose.orientation for _, m in bag["/pose"]])
        assert np.array_equal(poses, _quaternions([m.pose.pose.orientation for _, m in bag["/odom"]]))
        angles = np.stack(euler_from_matrix(_rotation(poses)), 1)
        # DataFlash stores centidegrees: the bag's angles are those within half a centidegree.
        assert np.degrees(np.max(np.abs(wrap_angle(angles - np.stack([roll, pitch, yaw], 1))))) < 0.0051

        fixes = bag["/fix"]
        lat = np.array([m.latitude for _, m in fixes])
        height = np.array([m.altitude for _, m in fixes])
        status = np.array([m.status.status for _, m in fixes])
        has_fix = column(gps, "Status") >= 3
        assert np.allclose(lat, column(gps, "Lat"), atol=1e-7)
        assert np.allclose(height[has_fix], column(gps, "Alt")[has_fix] + undulation, atol=0.01)
        assert set(status[~has_fix]) == {-1} and set(status[column(gps, "Status") == 6]) == {2}

        pwm = np.array([m.channels for _, m in bag["/rc/out"]])
        assert np.array_equal(pwm, np.stack([column(rcou, f"C{i}") for i in range(1, 15)], 1))
        texts = [m.msg for _, m in bag["/rosout"]]
        assert texts == [str(t) for t in log["MSG"].column("Message").to_pylist()]


def test_odometry_velocity_is_in_the_body_frame_and_the_pose_is_the_truth(ros2_quick_campaign: Path) -> None:
    import pyarrow.parquet as pq

    truth = pq.read_table(ros2_quick_campaign / "truth" / "state.parquet").to_pandas()
    clocks = json.loads((ros2_quick_campaign / "truth" / "clocks.json").read_text(encoding="utf-8"))
    for flight in load_campaign(ros2_quick_campaign).flights:
        odom = _messages(flight.files["pixhawk"])["/odom"]
        entry = clocks[flight.id]["pixhawk"]
        stamps = _header_ns(odom)
        model = ClockModel(
            offset_ns=round(entry["offset_s"] * 1e9),
            drift_ppm=entry["drift_ppm"],
            d0_ns=int(stamps[0]),
            uncertainty_s=0.0,
            method="truth",
        )
        utc = model.to_utc(stamps)
        rows = truth[truth["flight"] == flight.id]
        t = rows["utc_ns"].to_numpy()
        rot = _rotation(_quaternions([m.pose.pose.orientation for _, m in odom]))
        body = np.array([[m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z] for _, m in odom])
        velocity = np.einsum("nij,nj->ni", rot, body)
        position = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for _, m in odom])
        inside = (utc > t[0]) & (utc < t[-1])
        for axis, i in (("e", 0), ("n", 1), ("u", 2)):
            true_vel = np.interp(utc[inside], t, rows[f"vel_{axis}"].to_numpy())
            true_pos = np.interp(utc[inside], t, rows[f"pos_{axis}"].to_numpy())
            # Errors of the GNSS the estimator follows: centimetres per second, decimetres.
            assert np.sqrt(np.mean((velocity[inside, i] - true_vel) ** 2)) < 0.1, axis
            assert np.sqrt(np.mean((position[inside, i] - true_pos) ** 2)) < 1.0, axis
        yaw = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
        true_yaw = np.interp(utc[inside], t, np.unwrap(rows["yaw"].to_numpy()))
        assert np.degrees(np.sqrt(np.mean(wrap_angle(yaw[inside] - true_yaw) ** 2))) < 1.0


def test_header_stamps_are_the_fc_clock_and_bag_times_the_recorders(
    ros2_quick_campaign: Path, quick_campaign: Path
) -> None:
    """The bag's clock maps each sample to the UTC the DataFlash log's clock maps it to; receipts come later."""
    ros_clocks = json.loads((ros2_quick_campaign / "truth" / "clocks.json").read_text(encoding="utf-8"))
    df_clocks = json.loads((quick_campaign / "truth" / "clocks.json").read_text(encoding="utf-8"))
    clocks = load_config(None, quick=True).clocks
    for ours, theirs in _pairs(ros2_quick_campaign, quick_campaign):
        bag = _messages(ours.files["pixhawk"])
        log = read_messages(theirs.files["pixhawk"])
        first_header = min(int(_header_ns(bag[t])[0]) for t in TOPICS if t != "/rosout")
        first_header = min(first_header, _ns(bag["/rosout"][0][1].stamp))
        first_boot = int(log["PARM"].column("TimeUS")[0].as_py()) * 1000

        def truth_model(entry: dict[str, float], d0: int) -> ClockModel:
            return ClockModel(
                offset_ns=round(entry["offset_s"] * 1e9),
                drift_ppm=entry["drift_ppm"],
                d0_ns=d0,
                uncertainty_s=0.0,
                method="truth",
            )

        ros = truth_model(ros_clocks[ours.id]["pixhawk"], first_header)
        boot = truth_model(df_clocks[theirs.id]["pixhawk"], first_boot)
        header = _header_ns(bag["/imu"])
        boot_ns = np.asarray(log["IMU[0]"].column("TimeUS").to_numpy(), dtype=np.int64) * 1000
        # Within 1 us: clocks.json's float seconds hold the boot clock's 1.6e9 s offset to about 0.2 us.
        assert np.max(np.abs(ros.to_utc(header) - boot.to_utc(boot_ns))) <= 1000
        # The RTC was set from the first fix and is late by that fix's latency (0.05-0.2 s, 2 ms jitter).
        latency = ros_clocks[ours.id]["pixhawk"]["gps_latency_s"]
        assert ros_clocks[ours.id]["pixhawk"]["offset_s"] == pytest.approx(latency, abs=0.01)
        # Receipts: true time plus the link's delay, on a recorder clock a few ms off.
        received = np.array([t for t, _ in bag["/imu"]], dtype=np.int64)
        late_s = (received - ros.to_utc(header)) / 1e9
        low, high = clocks.transport_delay_s
        assert low - clocks.ntp_offset_s <= late_s.min() and late_s.max() <= high + clocks.ntp_offset_s
        fix = bag["/fix"]
        gps = log["GPS[0]"]
        fixed = np.asarray(gps.column("GWk").to_numpy()) > 0
        epoch = gps_to_utc_ns(gps.column("GWk").to_numpy()[fixed], gps.column("GMS").to_numpy()[fixed])
        fix_late_s = (ros.to_utc(_header_ns(fix)[fixed]) - epoch) / 1e9  # a fix is stamped when the FC got it
        assert np.median(fix_late_s) == pytest.approx(latency, abs=0.005)


def test_the_other_devices_and_the_truth_are_those_of_the_dataflash_campaign(
    ros2_quick_campaign: Path, quick_campaign: Path
) -> None:
    for ours, theirs in _pairs(ros2_quick_campaign, quick_campaign):
        assert set(ours.files) == set(theirs.files)
        for device in set(ours.files) - {"pixhawk"}:
            assert ours.files[device].read_bytes() == theirs.files[device].read_bytes(), device
    for name in ("wind.parquet", "state.parquet", "faults.json"):
        written, expected = ros2_quick_campaign / "truth" / name, quick_campaign / "truth" / name
        assert written.read_bytes() == expected.read_bytes(), name


def _stamps(n: int, start_ns: int, period_ns: int) -> Stamps:
    header = start_ns + period_ns * np.arange(n, dtype=np.int64)
    return Stamps(header, header + 3_000_000)


def _small_bag(n: int = 12) -> FlightControllerBag:
    rng = np.random.default_rng(5)
    start = 1_643_400_000_000_000_000
    angles = rng.uniform(-0.5, 0.5, (3, n))
    return FlightControllerBag(
        imu=ImuSamples(_stamps(n, start, 40_000_000), rng.normal(0, 1, (n, 3)), rng.normal(0, 1, (n, 3)), 0.1, 0.01),
        pose=PoseSamples(
            _stamps(n, start + 1_000, 100_000_000),
            rng.normal(0, 5, (n, 3)),
            rng.normal(0, 2, (n, 3)),
            angles[0],
            angles[1],
            angles[2] * 6,
            rng.normal(0, 0.1, (n, 3)),
        ),
        fix=NavSatFixes(
            _stamps(n, start + 2_000, 200_000_000),
            np.full(n, 49.26),
            np.full(n, -123.24),
            np.full(n, 63.0),
            np.full(n, 2, dtype=np.int8),
        ),
        motors=MotorOutputs(_stamps(n, start + 3_000, 100_000_000), np.full((n, 4), 1500, dtype=np.uint16)),
        log=LogLines(_stamps(2, start, 1), ["one", "two"], np.array([20, 30], dtype=np.uint8)),
    )


def test_mcap_and_sqlite3_bags_hold_the_same_messages(tmp_path: Path) -> None:
    bag = _small_bag()
    read = {}
    for storage in STORAGES:
        path = write_flight_bag(tmp_path / storage / "bag", bag, storage=storage)
        assert path.name == f"bag{'.mcap' if storage == 'mcap' else '.db3'}" and path.is_file()
        with AnyReader([path.parent]) as reader:
            read[storage] = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
        assert not list(path.parent.parent.glob(".*partial"))  # nothing left of the staging folder
    assert read["mcap"] == read["sqlite3"] and len(read["mcap"]) == 12 * 5 + 2
    times = [t for _, t, _ in read["mcap"]]
    assert times == sorted(times)  # in the order the recorder received them


def test_quaternions_are_the_rotation_of_the_euler_angles() -> None:
    rng = np.random.default_rng(3)
    roll, pitch, yaw = rng.uniform(-1.5, 1.5, (3, 50))
    q = quaternion_from_euler(roll, pitch, yaw)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert np.allclose(_rotation(q), rotation_matrix(roll, pitch, yaw), atol=1e-12)


def test_writer_errors_say_what_and_where(tmp_path: Path) -> None:
    bag = _small_bag()
    write_flight_bag(tmp_path / "bag", bag)
    with pytest.raises(SimulationError, match=r"bag exists already; a bag is written into a new folder"):
        write_flight_bag(tmp_path / "bag", bag)
    with pytest.raises(SimulationError, match=r"unknown rosbag2 storage 'db'; choose one of mcap, sqlite3"):
        write_flight_bag(tmp_path / "other", bag, storage="db")
    short = FlightControllerBag(
        bag.imu, bag.pose, bag.fix, MotorOutputs(bag.motors.stamps, bag.motors.pwm[:-1]), bag.log
    )
    with pytest.raises(SimulationError, match=r"motors\.pwm has shape \(11,\), expected \(12,\)"):
        write_flight_bag(tmp_path / "other", short)
    assert not (tmp_path / "other").exists()
    with pytest.raises(SimulationError, match="a negative stamp cannot be written"):
        Stamps(np.array([-1]), np.array([0]))
    with pytest.raises(SimulationError, match="must be 1-D and of one length"):
        Stamps(np.array([1, 2]), np.array([0]))


def test_campaign_options_are_checked_before_anything_is_written(tmp_path: Path) -> None:
    assert FC_FORMATS == ("dataflash", "ros2")
    with pytest.raises(SimulationError, match=r"fc_format 'px4' is not one of dataflash, ros2"):
        simulate_campaign(tmp_path / "a", load_config(None, quick=True, fc_format="px4"))
    with pytest.raises(SimulationError, match=r"ros2_storage 'bag' is not one of mcap, sqlite3"):
        simulate_campaign(tmp_path / "b", load_config(None, quick=True, fc_format="ros2", ros2_storage="bag"))
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    path = tmp_path / "sim.toml"
    path.write_text('fc_format = "ros2"\nros2_storage = "sqlite3"\n')
    cfg = load_config(path, quick=True)
    assert (cfg.fc_format, cfg.ros2_storage) == ("ros2", "sqlite3")
    assert load_config(path, quick=True, fc_format="dataflash").fc_format == "dataflash"  # the option wins
