"""The ROS 2 bag reader on the two genuine rosbag2 bags and on bags written by rosbags' own writer: values against
what rosbags reads back, frames on a known rotation, both storages, split bags, bags without metadata.yaml, the
campaign mapping, unknown types, damaged bags and ingesting a bag into a warehouse."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbag_support import (
    PERIOD_NS,
    RECEIVE_LAG_NS,
    START_NS,
    Flight,
    split_bag,
    standard_messages,
    typestore,
    write_bag,
)
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from windscope.errors import (
    CorruptFileError,
    FormatError,
    ManifestError,
    ReaderOptionError,
    TruncatedFileError,
    UnknownFormatError,
)
from windscope.ingest import detect, read_any, read_campaign_file
from windscope.ingest.rosbag import bag_bytes, read
from windscope.physics import wrap_angle
from windscope.schemas.manifest import TopicMapping, load_campaign
from windscope.schemas.streams import reader_schema

REAL = Path(__file__).resolve().parents[1] / "data" / "real" / "ros2"
STORAGES = ("mcap", "sqlite3")


def _rosbags_messages(bag: Path, topic: str) -> list[tuple[int, Any]]:
    """(receive time, message) of a topic as rosbags itself reads them from the bag's storage file.

    (Through the folder, rosbags matches the file's topics to metadata.yaml's by their QoS profiles too, and finds
    no messages in the genuine talker bags, whose two QoS spellings differ.)
    """
    if bag.is_dir():
        (bag,) = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    with AnyReader([bag], default_typestore=typestore(px4=True)) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        return [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections=connections)]


def _receive_times(bag: Path, topic: str) -> list[int]:
    """The receive times of a topic's messages as rosbags' raw reader gives them (no decoding)."""
    from rosbags.rosbag2 import Reader

    if bag.is_dir():
        (bag,) = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    with Reader(bag) as reader:
        return [t for c, t, _ in reader.messages() if c.topic == topic]


# -- the genuine bags -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bag", [REAL / "talker-mcap", REAL / "talker-sqlite3", REAL / "talker-mcap" / "talker.mcap"], ids=str
)
def test_the_genuine_talker_bags_give_rosout_as_events_and_count_every_topic(bag: Path) -> None:
    assert detect(bag) == "rosbag2"
    result = read_any(bag)
    assert result.report.format == "rosbag2"
    # std_msgs/String has no stream: its messages are counted (and archived with the bag), never dropped.
    assert result.report.records == {"/parameter_events": 0, "/rosout": 10, "/topic": 10}
    assert result.report.dropped == {}
    events = result.streams["events"].to_pylist()
    assert [e["text"] for e in events] == [f"minimal_publisher: Publishing: 'Hello, world! {i}'" for i in range(10)]
    assert {e["kind"] for e in events} == {"message"} and {e["code"] for e in events} == {6}  # INFO = syslog 6
    expected = _receive_times(bag, "/rosout")
    # The Log's own stamp, a few hundred microseconds before the recorder received it.
    assert all(0 < received - e["device_ns"] < 10_000_000 for e, received in zip(events, expected, strict=True))
    assert result.clock is not None and result.clock.method == "ros-header-stamp"
    assert events[0]["utc_ns"] == events[0]["device_ns"]
    assert all(result.streams[s].num_rows == 0 for s in ("imu", "attitude", "gnss", "position", "rotors"))


def test_a_wrong_embedded_definition_gives_way_to_the_standard_one() -> None:
    # rosbag2's own SQLite3 test bag embeds "uint8 level" as the definition of rcl_interfaces/msg/Log.
    result = read(REAL / "talker-sqlite3" / "talker.db3")
    assert result.streams["events"].num_rows == 10
    assert result.report.warnings == [
        "/rosout: the bag's embedded rcl_interfaces/msg/Log definition does not decode its messages; "
        "the ROS 2 standard definition does and is used"
    ]


# -- bags written by rosbags -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("storage", STORAGES)
def test_standard_topics_read_back_the_values_rosbags_reads(tmp_path: Path, storage: str) -> None:
    flight = Flight()
    bag = write_bag(tmp_path / "bag", storage=storage, flight=flight)
    result = read(bag)
    streams = result.streams
    for stream, table in streams.items():
        assert table.schema == reader_schema(stream)

    imu = streams["imu"].to_pydict()
    messages = [m for _, m in _rosbags_messages(bag, "/imu")]
    assert imu["acc_x"] == [m.linear_acceleration.x for m in messages]
    assert imu["acc_z"] == [m.linear_acceleration.z for m in messages]
    assert imu["gyr_y"] == [m.angular_velocity.y for m in messages]
    assert imu["device_ns"] == [flight.stamp(i) for i in range(flight.n)]  # header stamps, not receive time

    gnss = streams["gnss"].to_pydict()
    fixes = [m for _, m in _rosbags_messages(bag, "/fix")]
    assert gnss["lat"] == [m.latitude for m in fixes]
    assert gnss["lon"] == [m.longitude for m in fixes]
    assert gnss["alt"] == [m.altitude for m in fixes]
    assert gnss["fix_type"] == [0] + [3] * (flight.n - 1)  # NavSatStatus -1 (no fix), then 0 (a fix)
    assert gnss["h_acc"][0] == pytest.approx(np.sqrt(0.25 + 0.36))
    assert gnss["v_acc"][0] == pytest.approx(1.0)

    # The attitude comes from the first pose topic by name (/odom), in the ENU/FLU convention of the schemas.
    attitude = streams["attitude"].to_pydict()
    assert attitude["roll"] == pytest.approx([flight.roll] * flight.n, abs=1e-12)
    assert attitude["pitch"] == pytest.approx([flight.pitch] * flight.n, abs=1e-12)
    assert attitude["yaw"] == pytest.approx([flight.yaw] * flight.n, abs=1e-12)

    events = streams["events"].to_pydict()
    assert events["text"] == [f"fc: message {i}" for i in range(flight.n)]
    assert events["code"] == [4 if i % 2 == 0 else 6 for i in range(flight.n)]  # WARN = syslog 4, INFO = 6

    assert result.report.records["/chatter"] == flight.n
    assert result.clock is not None and result.clock.method == "ros-header-stamp"
    # The bag has GNSS: the warehouse derives position from it, so the poses give none.
    assert streams["position"].num_rows == 0
    assert any("/odom: positions not used" in w for w in result.report.warnings)


def test_position_and_velocity_come_from_a_pose_and_its_twist_when_there_is_no_gnss(tmp_path: Path) -> None:
    flight = Flight()
    bag = write_bag(tmp_path / "bag", flight=flight, only={"/pose", "/velocity", "/imu"})
    position = read(bag).streams["position"].to_pydict()
    assert position["pos_e"] == [flight.position(i)[0] for i in range(flight.n)]
    assert position["pos_n"] == [flight.position(i)[1] for i in range(flight.n)]
    assert position["pos_u"] == [flight.position(i)[2] for i in range(flight.n)]
    assert position["vel_e"] == [flight.velocity(i)[0] for i in range(flight.n)]  # the twist stamped with the pose
    assert position["vel_u"] == [flight.velocity(i)[2] for i in range(flight.n)]


def test_an_odometry_twist_is_rotated_from_the_body_to_enu(tmp_path: Path) -> None:
    flight = Flight(roll=0.0, pitch=0.0, yaw=np.pi / 2)  # nose to the north: body forward is ENU north
    bag = write_bag(tmp_path / "bag", flight=flight, only={"/odom"})
    position = read(bag).streams["position"].to_pydict()
    forward, left, up = flight.velocity(3)
    assert position["vel_e"][3] == pytest.approx(-left)
    assert position["vel_n"][3] == pytest.approx(forward)
    assert position["vel_u"][3] == pytest.approx(up)


def test_px4_topics_are_converted_from_ned_frd_and_put_on_the_receive_time(tmp_path: Path) -> None:
    flight = Flight()
    bag = write_bag(tmp_path / "bag", flight=flight, px4=True, standard=False)
    topics = {"/fmu/out/vehicle_odometry": TopicMapping("pose")}
    result = read(bag, topics=topics)
    streams = result.streams
    received = [flight.stamp(i) + RECEIVE_LAG_NS for i in range(flight.n)]

    imu = streams["imu"].to_pydict()
    combined = [m for _, m in _rosbags_messages(bag, "/fmu/out/sensor_combined")]
    assert imu["device_ns"] == received  # PX4 stamps are boot time: the bag's receive time is used
    assert imu["acc_x"] == [float(m.accelerometer_m_s2[0]) for m in combined]
    assert imu["acc_y"] == [-float(m.accelerometer_m_s2[1]) for m in combined]
    assert imu["gyr_z"] == [-float(m.gyro_rad[2]) for m in combined]

    # The FRD-to-NED quaternion of NED Euler angles (roll, pitch, heading): ENU/FLU keeps the roll, negates the
    # pitch and turns the heading h into the yaw pi/2 - h.
    attitude = streams["attitude"].to_pydict()
    assert attitude["roll"][0] == pytest.approx(flight.roll, abs=1e-6)
    assert attitude["pitch"][0] == pytest.approx(-flight.pitch, abs=1e-6)
    assert attitude["yaw"][0] == pytest.approx(float(wrap_angle(np.pi / 2 - flight.yaw)), abs=1e-6)

    position = streams["position"].to_pydict()
    north, east, down = flight.position(5)
    assert (position["pos_e"][5], position["pos_n"][5], position["pos_u"][5]) == pytest.approx((east, north, -down))
    v_north, v_east, v_down = flight.velocity(5)
    assert (position["vel_e"][5], position["vel_n"][5], position["vel_u"][5]) == pytest.approx(
        (v_east, v_north, -v_down)
    )

    gnss = streams["gnss"].to_pydict()
    assert gnss["lat"] == [flight.fix(i)[0] for i in range(flight.n)]
    assert gnss["alt"] == pytest.approx([flight.fix(i)[2] for i in range(flight.n)])
    assert set(gnss["h_acc"]) == {0.5}

    rotors = streams["rotors"].to_pydict()
    assert rotors["pwm_1"][2] == pytest.approx(1000 + 1000 * (0.5 + 0.01 * 2), abs=1e-3)
    assert rotors["pwm_5"] == [None] * flight.n  # NaN controls: motors that do not exist
    assert result.clock is not None and result.clock.method == "bag-receive-time"
    assert "/fmu/out/vehicle_odometry" in result.clock.note


def test_px4_definitions_are_read_from_the_bag_itself(tmp_path: Path) -> None:
    # ROS 2's own type store has no px4_msgs: only the bag's embedded definitions can decode them.
    assert not any(name.startswith("px4_msgs/") for name in get_typestore(Stores.LATEST).fielddefs)
    result = read(write_bag(tmp_path / "bag", px4=True, standard=False))
    assert result.streams["imu"].num_rows == Flight().n
    assert {f"/fmu/out/{t}" for t in ("sensor_combined", "vehicle_odometry", "actuator_motors")} <= set(
        result.report.records
    )
    assert not any("definition" in w for w in result.report.warnings)


@pytest.mark.parametrize("storage", STORAGES)
def test_a_bag_reads_the_same_without_metadata_yaml_and_as_its_single_storage_file(
    tmp_path: Path, storage: str
) -> None:
    bag = write_bag(tmp_path / "bag", storage=storage)
    with_metadata = read(bag).streams
    (storage_file,) = [p for p in bag.iterdir() if p.name != "metadata.yaml"]
    single = read(storage_file).streams
    (bag / "metadata.yaml").unlink()
    assert detect(bag) == "rosbag2"
    without = read(bag).streams
    for stream, table in with_metadata.items():
        assert without[stream].equals(table), stream
        assert single[stream].equals(table), stream


@pytest.mark.parametrize("storage", STORAGES)
@pytest.mark.parametrize("keep_metadata", [True, False], ids=["metadata", "no-metadata"])
def test_a_split_bag_is_read_whole_in_order(tmp_path: Path, storage: str, keep_metadata: bool) -> None:
    flight = Flight(n=12)
    bag = split_bag(tmp_path / "bag", storage=storage, flight=flight, keep_metadata=keep_metadata)
    result = read(bag)
    assert result.report.records["/imu"] == 2 * flight.n
    assert result.streams["imu"]["device_ns"].to_pylist() == [START_NS + i * PERIOD_NS for i in range(2 * flight.n)]
    assert result.report.size_bytes == sum(p.stat().st_size for p in bag.iterdir() if p.suffix != ".yaml")


def test_a_split_listed_in_metadata_but_missing_is_reported_or_refused(tmp_path: Path) -> None:
    bag = split_bag(tmp_path / "bag", flight=Flight(n=6))
    (bag / "bag_1.mcap").unlink()
    result = read(bag)
    assert result.report.truncated and result.report.records["/imu"] == 6
    assert "lists bag_1.mcap, which is missing" in result.report.warnings[0]
    with pytest.raises(TruncatedFileError, match=r"metadata\.yaml: lists bag_1\.mcap, which is missing"):
        read(bag, strict=True)


# -- the campaign mapping ----------------------------------------------------------------------------------------------


def _vector_messages(n: int, east: float, north: float) -> list[object]:
    store = typestore()
    t = store.types
    return [
        t["geometry_msgs/msg/Vector3Stamped"](
            header=t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=(START_NS + i * PERIOD_NS) // 10**9, nanosec=0),
                frame_id="",
            ),
            vector=t["geometry_msgs/msg/Vector3"](x=east, y=north, z=0.25),
        )
        for i in range(n)
    ]


def test_a_mapped_anemometer_topic_becomes_wind_ref(tmp_path: Path) -> None:
    n = 5
    extra = {("/sonic", "geometry_msgs/msg/Vector3Stamped"): _vector_messages(n, 3.0, -4.0)}
    bag = write_bag(tmp_path / "bag", flight=Flight(n=n), only={"/imu"}, extra=extra)
    assert read(bag).streams["wind_ref"].num_rows == 0  # not a default: Vector3Stamped means many things
    wind = read(bag, topics={"/sonic": TopicMapping("wind_ref")}).streams["wind_ref"].to_pydict()
    assert wind["wind_e"] == [3.0] * n and wind["wind_n"] == [-4.0] * n and wind["wind_u"] == [0.25] * n
    assert wind["speed"] == [5.0] * n
    assert wind["direction"][0] == pytest.approx(np.degrees(np.arctan2(-3.0, 4.0)) % 360)  # from the north-west
    ned = read(bag, topics={"/sonic": TopicMapping("wind_ref", "ned")}).streams["wind_ref"].to_pydict()
    assert (ned["wind_e"][0], ned["wind_n"][0], ned["wind_u"][0]) == (-4.0, 3.0, -0.25)


def test_a_mapped_float_array_gives_rotor_speeds_and_none_drops_a_topic(tmp_path: Path) -> None:
    n = 4
    t = typestore().types
    layout = t["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    speeds = [
        t["std_msgs/msg/Float32MultiArray"](
            layout=layout, data=np.array([5000.0 + i, 5100, 5200, 5300], dtype=np.float32)
        )
        for i in range(n)
    ]
    bag = write_bag(
        tmp_path / "bag",
        flight=Flight(n=n),
        only={"/imu"},
        extra={("/motor_speeds", "std_msgs/msg/Float32MultiArray"): speeds},
    )
    result = read(bag, topics={"/motor_speeds": TopicMapping("rotors"), "/imu": TopicMapping("none")})
    rotors = result.streams["rotors"].to_pydict()
    assert rotors["rpm_1"] == [5000.0 + i for i in range(n)] and rotors["rpm_4"] == [5300.0] * n
    assert rotors["rpm_5"] == [None] * n
    assert result.streams["imu"].num_rows == 0 and result.report.records["/imu"] == n
    assert result.clock is not None and result.clock.method == "bag-receive-time"  # arrays have no header


def test_a_mapping_a_type_cannot_follow_is_refused_and_a_missing_topic_is_said(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "bag", flight=Flight(n=3), only={"/imu"})
    with pytest.raises(ReaderOptionError, match=r"/imu: a sensor_msgs/msg/Imu topic cannot be the 'gnss' stream"):
        read(bag, topics={"/imu": TopicMapping("gnss")})
    result = read(bag, topics={"/nowhere": TopicMapping("imu")})
    assert "the topics mapping names /nowhere, which this bag does not hold" in result.report.warnings


def _campaign(folder: Path, topics: str) -> Path:
    (folder / "campaign.toml").write_text(
        "[campaign]\nname = 'ros'\n[site]\nlat = 49.26\nlon = -123.25\nalt = 80.0\n"
        "[vehicle]\nmass_kg = 3.2\nthrust_constant = 3.4e-5\nrotor_count = 4\nspin = [1, 1, -1, -1]\n"
        "[[flights]]\nid = 'f1'\nfiles = { fc = 'raw/bag' }\n" + topics
    )
    return folder / "campaign.toml"


def test_campaign_toml_topics_parse_and_reach_the_reader(tmp_path: Path) -> None:
    extra = {("/sonic", "geometry_msgs/msg/Vector3Stamped"): _vector_messages(3, 1.0, 0.0)}
    bag = write_bag(tmp_path / "raw" / "bag", flight=Flight(n=3), only={"/imu"}, extra=extra)
    campaign = load_campaign(_campaign(tmp_path, "[topics]\n'/sonic' = { stream = 'wind_ref', frame = 'enu' }\n"))
    assert campaign.topics == {"/sonic": TopicMapping("wind_ref", "enu")}
    result = read_campaign_file(bag, topics=campaign.topics)
    assert result.streams["wind_ref"]["wind_e"].to_pylist() == [1.0] * 3
    with pytest.raises(ManifestError, match=r"key 'topics\./sonic\.stream': 'wind' is not one of imu, attitude"):
        load_campaign(_campaign(tmp_path, "[topics]\n'/sonic' = { stream = 'wind' }\n"))
    with pytest.raises(ManifestError, match=r"key 'topics\./sonic\.frame': 'flu' must be 'enu' or 'ned'"):
        load_campaign(_campaign(tmp_path, "[topics]\n'/sonic' = { stream = 'wind_ref', frame = 'flu' }\n"))
    with pytest.raises(ManifestError, match=r"key 'topics\./sonic\.rate': is not a topic option"):
        load_campaign(_campaign(tmp_path, "[topics]\n'/sonic' = { stream = 'wind_ref', rate = 4 }\n"))


# -- unknown types, damage ---------------------------------------------------------------------------------------------


def test_messages_of_a_type_without_definition_are_counted_and_said_not_dropped(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "custom.mcap"
    with open(path, "wb") as handle:
        writer = Writer(handle)
        writer.start(profile="ros2", library="a recorder")
        schema = writer.register_schema("acme_msgs/msg/Secret", "ros2msg", b"")
        channel = writer.register_channel("/secret", "cdr", schema)
        for i in range(7):
            writer.add_message(channel, log_time=START_NS + i, data=b"\x00\x01\x00\x00" + bytes(8), publish_time=0)
        writer.finish()
    result = read(path)
    assert result.report.records == {"/secret": 7}
    assert result.report.dropped == {}
    assert result.report.warnings == [
        "/secret: 7 messages of type acme_msgs/msg/Secret (cdr) have no usable definition: "
        "kept in the archive, not decoded"
    ]


def test_a_truncated_mcap_keeps_every_chunk_before_the_cut_and_strict_refuses_it(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "bag", flight=Flight(n=8000), only={"/imu"})  # rosbags closes a chunk per MiB
    storage_file = bag / "bag.mcap"
    data = storage_file.read_bytes()
    storage_file.write_bytes(data[: len(data) * 3 // 4])
    result = read(bag)
    assert result.report.truncated
    ((start, end),) = result.report.corrupt_ranges
    assert end == len(data) * 3 // 4 and 0 < start < end
    imu = result.streams["imu"]["device_ns"].to_pylist()
    assert 0 < len(imu) < 8000 and imu == [START_NS + i * PERIOD_NS for i in range(len(imu))]
    assert f"bag.mcap: the file ends inside a record at byte {start}; the messages before it are kept" in (
        result.report.warnings
    )
    with pytest.raises(
        TruncatedFileError, match=rf"{storage_file} at byte {start}: the file ends inside a record"
    ) as e:
        read(bag, strict=True)
    assert "\n" not in str(e.value)


def test_a_truncated_sqlite3_bag_is_said_unreadable_in_one_line(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "bag", storage="sqlite3", flight=Flight(n=200), only={"/imu"})
    storage_file = bag / "bag.db3"
    data = storage_file.read_bytes()
    storage_file.write_bytes(data[: len(data) // 2])
    result = read(bag)
    assert result.report.corrupt_ranges == [(0, len(data) // 2)] and result.streams["imu"].num_rows == 0
    assert "none of its messages are read" in result.report.warnings[0]
    with pytest.raises(
        CorruptFileError, match=r"bag\.db3 at byte 0: not a readable rosbag2 SQLite3 file .*copy it"
    ) as e:
        read(bag, strict=True)
    assert "\n" not in str(e.value)


def test_a_damaged_metadata_yaml_or_a_folder_without_bag_is_a_one_line_error(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "bag", flight=Flight(n=2), only={"/imu"})
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    with pytest.raises(FormatError, match=r"metadata\.yaml: not readable YAML: .*\(restore the bag's metadata\.yaml\)"):
        read(bag)
    (bag / "metadata.yaml").write_text("something: else\n")
    with pytest.raises(FormatError, match=r"metadata\.yaml: no rosbag2_bagfile_information table"):
        read(bag)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(UnknownFormatError, match=r"empty: a folder, not a raw log"):
        detect(empty)
    with pytest.raises(FormatError, match=r"empty: a folder with no \.mcap or \.db3 storage file"):
        read(empty)
    other = tmp_path / "other.db3"
    import sqlite3

    with sqlite3.connect(other) as database:
        database.execute("CREATE TABLE t (x INTEGER)")
    with pytest.raises(UnknownFormatError, match=r"other\.db3 at byte 0: an SQLite database without rosbag2's"):
        detect(other)


# -- in the warehouse --------------------------------------------------------------------------------------------------


def test_a_bag_is_one_raw_source_with_a_stable_hash(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "bag", flight=Flight(n=3), only={"/imu"})
    first = bag_bytes(bag)
    copy = tmp_path / "copy" / "bag"
    shutil.copytree(bag, copy)
    assert bag_bytes(copy) == first  # times, owners and modes are not part of it
    import io
    import tarfile

    with tarfile.open(fileobj=io.BytesIO(first)) as archive:
        assert sorted(archive.getnames()) == ["bag/bag.mcap", "bag/metadata.yaml"]
        member = archive.extractfile("bag/bag.mcap")
        assert member is not None and member.read() == (bag / "bag.mcap").read_bytes()


def test_a_campaign_with_a_bag_folder_ingests_and_its_archive_is_not_taken_for_a_recording(tmp_path: Path) -> None:
    from windscope.store.ingest import ingest

    flight = Flight(n=60)
    extra = {("/sonic", "geometry_msgs/msg/Vector3Stamped"): _vector_messages(flight.n, 2.0, 1.0)}
    write_bag(tmp_path / "campaign" / "raw" / "bag", flight=flight, extra=extra)
    _campaign(tmp_path / "campaign", "[topics]\n'/sonic' = { stream = 'wind_ref' }\n")
    summary = ingest([tmp_path / "campaign"], str(tmp_path / "wh"))
    assert summary.flights_ingested == ("ros/f1",)
    assert summary.rows["imu"] == flight.n and summary.rows["events"] == flight.n
    assert summary.rows["wind_ref"] == flight.n  # the campaign's [topics] mapping reached the reader
    assert summary.rows["position"] == flight.n - 1  # from the GNSS fixes (the first has none)
    again = ingest([tmp_path / "campaign"], str(tmp_path / "wh"))
    assert again.flights_skipped == ("ros/f1",)
    (archive,) = (tmp_path / "wh" / "archive" / "ros").glob("*.mcap")
    with pytest.raises(UnknownFormatError, match=r"a windscope archive or export .*not a raw log"):
        detect(archive)


@pytest.mark.parametrize(
    "frames",
    [("a", "abcd"), ("ab", "abc")],
    ids=["lengths-differ: two layouts", "same length, other string: decoded message by message"],
)
def test_numbers_read_as_columns_equal_rosbags_whatever_the_frame_ids(tmp_path: Path, frames: tuple[str, str]) -> None:
    flight = Flight(n=8)
    store = typestore()
    messages = []
    for i in range(flight.n):
        imu = standard_messages(store, flight, i)[("/imu", "sensor_msgs/msg/Imu")]
        imu.header.frame_id = frames[i % 2]
        messages.append(imu)
    bag = write_bag(tmp_path / "bag", flight=flight, only=set(), extra={("/imu", "sensor_msgs/msg/Imu"): messages})
    imu = read(bag).streams["imu"].to_pydict()
    expected = [m for _, m in _rosbags_messages(bag, "/imu")]
    assert imu["acc_y"] == [m.linear_acceleration.y for m in expected]
    assert imu["gyr_z"] == [m.angular_velocity.z for m in expected]
    assert imu["device_ns"] == [flight.stamp(i) for i in range(flight.n)]


def test_a_file_that_is_no_storage_is_refused_alone_and_reported_as_a_split(tmp_path: Path) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")
    with pytest.raises(FormatError, match=r"notes\.mcap at byte 0: neither MCAP nor SQLite3 content"):
        read(text)
    bag = split_bag(tmp_path / "bag", flight=Flight(n=4))
    (bag / "bag_1.mcap").write_bytes(b"\0" * 64)  # a split zeroed by a failing card
    result = read(bag)
    assert result.streams["imu"].num_rows == 4 and result.report.corrupt_ranges == [(0, 64)]
    assert "bag_1.mcap: neither MCAP nor SQLite3 content at byte 0; none of its messages are read" in (
        result.report.warnings
    )


def test_mavros_servo_outputs_are_rotor_pwm_from_the_embedded_definition(tmp_path: Path) -> None:
    n = 5
    t = typestore().types
    outputs = [
        t["mavros_msgs/msg/RCOut"](
            header=t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=(START_NS + i * PERIOD_NS) // 10**9, nanosec=i),
                frame_id="",
            ),
            channels=np.array([1100 + i, 1200, 1300, 1400, 0, 0], dtype=np.uint16),
        )
        for i in range(n)
    ]
    bag = write_bag(
        tmp_path / "bag", flight=Flight(n=n), only=set(), extra={("/rc/out", "mavros_msgs/msg/RCOut"): outputs}
    )
    rotors = read(bag).streams["rotors"].to_pydict()
    assert rotors["pwm_1"] == [1100.0 + i for i in range(n)] and rotors["pwm_4"] == [1400.0] * n
    assert rotors["pwm_5"] == [0.0] * n and rotors["pwm_7"] == [None] * n
    assert rotors["device_ns"] == [(START_NS + i * PERIOD_NS) // 10**9 * 10**9 + i for i in range(n)]


@pytest.mark.parametrize("storage", STORAGES)
@pytest.mark.parametrize("mode", ["FILE", "MESSAGE"])
def test_a_bag_compressed_by_rosbag2_is_read(tmp_path: Path, storage: str, mode: str) -> None:
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    flight, store = Flight(n=5), typestore()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    writer = Writer(tmp_path / "bag", version=9, storage_plugin=plugin)
    writer.set_compression(CompressionMode[mode], CompressionFormat.ZSTD)
    writer.open()
    connection = writer.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=store)
    for i in range(flight.n):
        message = standard_messages(store, flight, i)[("/imu", "sensor_msgs/msg/Imu")]
        writer.write(connection, flight.stamp(i), store.serialize_cdr(message, "sensor_msgs/msg/Imu"))
    writer.close()
    assert detect(tmp_path / "bag") == "rosbag2"
    imu = read(tmp_path / "bag").streams["imu"].to_pydict()
    assert imu["acc_x"] == [flight.acc(i)[0] for i in range(flight.n)]
