"""The Foxglove MCAP export: read back with the mcap reader, converted by `rerun mcap convert`."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from rrd import RERUN, entity_paths, load, verify

from windscope.replay import load_flight, write_mcap


@pytest.fixture(scope="module")
def exported(quick_warehouse: str, quick_flights: list[str], tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("mcap") / "flight.mcap"
    write_mcap(load_flight(quick_warehouse, quick_flights[0]), path)
    return path


def test_the_mcap_reader_finds_foxglove_schemas_and_typed_plots(
    exported: Path, quick_warehouse: str, quick_flights: list[str]
) -> None:
    data = load_flight(quick_warehouse, quick_flights[0])
    station = next(s for s in data.stations if len(s.wind))
    with exported.open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        counts = {summary.channels[k].topic: v for k, v in summary.statistics.channel_message_counts.items()}
        decoded = {}
        previous = 0
        for _, channel, message, proto in reader.iter_decoded_messages(log_time_order=False):
            assert message.log_time >= previous  # written in log-time order, for players that stream
            previous = message.log_time
            decoded.setdefault(channel.topic, (message.log_time, proto))
    assert schemas["/drone/pose"] == "foxglove.PoseInFrame" and schemas["/tf"] == "foxglove.FrameTransform"
    assert schemas["/gnss"] == "foxglove.LocationFix"
    assert schemas["/wind/truth/arrow"] == "foxglove.SceneUpdate"
    assert schemas[f"/stations/{station.id}/wind/arrow"] == "foxglove.SceneUpdate"
    assert schemas["/wind/truth"] == "windscope.replay.Wind" and schemas["/drag"] == "windscope.replay.Drag"
    assert {schemas[t] for t in ("/attitude", "/rotors", "/ground_speed")} == {
        "windscope.replay.Attitude",
        "windscope.replay.Rotors",
        "windscope.replay.GroundSpeed",
    }
    assert counts["/drone/pose"] == len(data.position) and counts["/wind/truth"] == len(data.winds_at_drone["truth"])
    assert counts[f"/stations/{station.id}/wind"] == len(station.wind)
    # The first station arrow: at the station, as long as the wind speed, pointing where the air moves.
    stamp, update = decoded[f"/stations/{station.id}/wind/arrow"]
    (entity,) = update.entities
    (arrow,) = entity.arrows
    e, n = station.wind.values[0]
    assert stamp == int(station.wind.utc_ns[0]) and entity.frame_id == "site_enu"
    assert arrow.shaft_length + arrow.head_length == pytest.approx(np.hypot(e, n))
    assert (arrow.pose.position.x, arrow.pose.position.y) == pytest.approx(station.position[:2])
    heading = 2 * np.arctan2(arrow.pose.orientation.z, arrow.pose.orientation.w)
    assert np.cos(heading) * np.hypot(e, n) == pytest.approx(e) and np.sin(heading) * np.hypot(e, n) == pytest.approx(n)
    _, wind = decoded["/wind/truth"]
    first = data.winds_at_drone["truth"]
    assert (wind.utc_ns, wind.wind_e, wind.wind_n) == (int(first.utc_ns[0]), *first.values[0])
    assert wind.speed == pytest.approx(np.hypot(*first.values[0]))


def test_rerun_converts_the_mcap(exported: Path, tmp_path: Path) -> None:
    converted = tmp_path / "converted.rrd"
    done = subprocess.run(
        [RERUN, "mcap", "convert", str(exported), "-o", str(converted)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert verify(converted).returncode == 0
    paths = entity_paths(load(converted))
    assert {"drone/pose", "tf", "gnss", "wind/truth", "wind/truth/arrow", "drag", "attitude", "rotors"} <= paths
