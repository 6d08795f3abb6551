"""Foreign MCAP recordings (not windscope's own): Foxglove protobuf and JSON channels, and ROS 2 channels in an MCAP
of another profile, detected by content and read through the bag reader's mapping; windscope's own MCAP is refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Odometry_pb2 import Odometry
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.writer import CompressionType, Writer
from mcap_protobuf.writer import Writer as ProtobufWriter
from rosbag_support import PERIOD_NS, START_NS, Flight, quaternion_wxyz, standard_messages, typestore

from windscope.errors import FormatError, UnknownFormatError
from windscope.ingest import detect, read_any
from windscope.ingest.rosbag import read

N = 10


def _timestamp(i: int) -> Timestamp:
    stamp = START_NS + i * PERIOD_NS
    return Timestamp(seconds=stamp // 10**9, nanos=stamp % 10**9)


def _foxglove_protobuf(path: Path, flight: Flight) -> Path:
    w, x, y, z = quaternion_wxyz(flight.roll, flight.pitch, flight.yaw)
    with open(path, "wb") as handle, ProtobufWriter(handle) as writer:
        for i in range(N):
            log_time = START_NS + i * PERIOD_NS + 1_000_000
            pose = PoseInFrame(timestamp=_timestamp(i), frame_id="map")
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = flight.position(i)
            pose.pose.orientation.w, pose.pose.orientation.x = w, x
            pose.pose.orientation.y, pose.pose.orientation.z = y, z
            writer.write_message("/drone/pose", pose, log_time=log_time, publish_time=log_time)
            lat, lon, alt = flight.fix(i)
            fix = LocationFix(timestamp=_timestamp(i), latitude=lat, longitude=lon, altitude=alt)
            fix.position_covariance.extend([4.0, 0, 0, 0, 5.0, 0, 0, 0, 9.0])
            fix.position_covariance_type = LocationFix.PositionCovarianceType.DIAGONAL_KNOWN
            writer.write_message("/gps", fix, log_time=log_time, publish_time=log_time)
            log = Log(timestamp=_timestamp(i), level=Log.Level.ERROR, message=f"low battery {i}", name="power")
            writer.write_message("/log", log, log_time=log_time, publish_time=log_time)
    return path


def test_a_foxglove_protobuf_recording_is_detected_and_mapped(tmp_path: Path) -> None:
    flight = Flight(n=N)
    path = _foxglove_protobuf(tmp_path / "flight.mcap", flight)
    assert detect(path) == "mcap"
    result = read_any(path)
    assert result.report.format == "mcap"
    assert result.report.records == {"/drone/pose": N, "/gps": N, "/log": N}
    streams = result.streams
    attitude = streams["attitude"].to_pydict()
    assert attitude["roll"] == pytest.approx([flight.roll] * N, abs=1e-12)
    assert attitude["pitch"] == pytest.approx([flight.pitch] * N, abs=1e-12)
    assert attitude["yaw"] == pytest.approx([flight.yaw] * N, abs=1e-12)
    assert attitude["device_ns"] == [START_NS + i * PERIOD_NS for i in range(N)]  # the message's own timestamp
    gnss = streams["gnss"].to_pydict()
    assert gnss["lat"] == [flight.fix(i)[0] for i in range(N)]
    assert gnss["h_acc"] == [3.0] * N and gnss["v_acc"] == [3.0] * N
    assert gnss["fix_type"] == [3] * N
    events = streams["events"].to_pydict()
    assert events["text"] == [f"power: low battery {i}" for i in range(N)]
    assert events["code"] == [3] * N  # foxglove ERROR = syslog 3
    assert streams["position"].num_rows == 0  # GNSS present: the pose gives attitude only
    assert result.clock is not None and result.clock.method == "ros-header-stamp"


def test_a_foxglove_odometry_gives_position_and_body_velocity_in_enu(tmp_path: Path) -> None:
    path = tmp_path / "odometry.mcap"
    w, x, y, z = quaternion_wxyz(0.0, 0.0, np.pi)  # nose to the west: body forward is ENU west
    with open(path, "wb") as handle, ProtobufWriter(handle) as writer:
        for i in range(N):
            odometry = Odometry(timestamp=_timestamp(i), frame_id="odom", body_frame_id="base_link")
            odometry.pose.position.x = float(i)
            odometry.pose.orientation.w, odometry.pose.orientation.x = w, x
            odometry.pose.orientation.y, odometry.pose.orientation.z = y, z
            odometry.linear_velocity.x, odometry.linear_velocity.y = 2.0, 0.5
            writer.write_message("/odometry", odometry, log_time=START_NS + i, publish_time=START_NS + i)
    position = read(path).streams["position"].to_pydict()
    assert position["pos_e"] == [float(i) for i in range(N)]
    assert position["vel_e"][0] == pytest.approx(-2.0) and position["vel_n"][0] == pytest.approx(-0.5)


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE])
def test_ros2_channels_in_an_mcap_of_another_profile_use_its_embedded_definitions(
    tmp_path: Path, compression: CompressionType
) -> None:
    # As a Foxglove or custom recorder writes ROS 2 data: ros2msg schemas, CDR messages, no rosbag2 profile.
    flight = Flight(n=N)
    store = typestore()
    path = tmp_path / "recorder.mcap"
    with open(path, "wb") as handle:
        writer = Writer(handle, compression=compression)
        writer.start(profile="", library="a recorder")
        channels: dict[str, int] = {}
        for i in range(N):
            for (topic, msgtype), message in standard_messages(store, flight, i).items():
                if topic not in ("/imu", "/fix"):
                    continue
                if topic not in channels:
                    definition, _ = store.generate_msgdef(msgtype, ros_version=2)
                    schema = writer.register_schema(msgtype, "ros2msg", definition.encode())
                    channels[topic] = writer.register_channel(topic, "cdr", schema)
                data = bytes(store.serialize_cdr(message, msgtype))
                writer.add_message(channels[topic], log_time=flight.stamp(i), data=data, publish_time=flight.stamp(i))
        writer.finish()
    assert detect(path) == "mcap"
    streams = read(path).streams
    assert streams["imu"]["acc_x"].to_pylist() == [flight.acc(i)[0] for i in range(N)]
    assert streams["gnss"]["lon"].to_pylist() == [flight.fix(i)[1] for i in range(N)]


def test_foxglove_json_channels_are_read_alike(tmp_path: Path) -> None:
    path = tmp_path / "json.mcap"
    with open(path, "wb") as handle:
        writer = Writer(handle)
        writer.start(profile="", library="a web recorder")
        schema = writer.register_schema("foxglove.LocationFix", "jsonschema", b'{"type": "object"}')
        channel = writer.register_channel("/fix", "json", schema)
        for i in range(N):
            stamp = START_NS + i * PERIOD_NS
            document = {
                "timestamp": {"sec": stamp // 10**9, "nsec": stamp % 10**9},
                "latitude": 47.0 + i * 1e-6,
                "longitude": 8.0,
                "altitude": 500.0,
                "position_covariance": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 4.0],
                "position_covariance_type": 2,
            }
            writer.add_message(channel, log_time=stamp, data=json.dumps(document).encode(), publish_time=stamp)
        writer.finish()
    gnss = read(path).streams["gnss"].to_pydict()
    assert gnss["lat"] == [47.0 + i * 1e-6 for i in range(N)]
    assert gnss["device_ns"] == [START_NS + i * PERIOD_NS for i in range(N)]
    assert gnss["h_acc"] == [pytest.approx(np.sqrt(2.0))] * N


def test_windscope_own_mcap_is_not_taken_for_a_recording(tmp_path: Path) -> None:
    path = tmp_path / "archive.mcap"
    with open(path, "wb") as handle:
        writer = Writer(handle)
        writer.start(profile="", library="windscope")
        writer.add_metadata("windscope", {"campaign": "c", "flight": "f"})
        writer.finish()
    with pytest.raises(UnknownFormatError, match=r"archive\.mcap at byte 0: a windscope archive or export"):
        detect(path)
    with pytest.raises(FormatError, match=r"archive\.mcap at byte 0: a windscope archive, not a raw recording"):
        read(path)


def test_a_cut_foreign_mcap_keeps_its_complete_records(tmp_path: Path) -> None:
    path = _foxglove_protobuf(tmp_path / "flight.mcap", Flight(n=N))
    data = path.read_bytes()
    # Without a chunk index or footer, and cut inside the data: the records before the cut are still read.
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) - 200])
    result = read(cut)
    assert result.report.truncated or result.report.corrupt_ranges
    assert "\n" not in "".join(result.report.warnings)
