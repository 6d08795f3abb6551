"""A saved replay read back: rerun verifies it, the entity paths are DESIGN.md's, rows per timeline and values match."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
from rrd import entity_paths, load, rows, verify

from windscope.physics import rotation_matrix
from windscope.replay import EntityPaths, blueprint_for, load_flight, quaternions_xyzw, replay
from windscope.store.catalog import campaign_facts, open_warehouse
from windscope.store.tables import read_table


@pytest.fixture(scope="module")
def simulated(quick_warehouse: str, quick_flights: list[str], tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rrd") / "flight.rrd"
    replay(quick_warehouse, [quick_flights[0]], save=path)
    return path


def test_rerun_verifies_the_file_and_no_partial_file_is_left(simulated: Path) -> None:
    done = verify(simulated)
    assert done.returncode == 0, done.stdout + done.stderr
    assert sorted(p.name for p in simulated.parent.iterdir()) == ["flight.rrd"]


def test_entity_paths_follow_the_contract(simulated: Path, quick_warehouse: str, quick_flights: list[str]) -> None:
    data = load_flight(quick_warehouse, quick_flights[0])
    stations = [s.id for s in data.stations if len(s.wind)]
    assert stations, "the quick campaign's first flight has station samples"
    paths = entity_paths(load(simulated))
    expected = {
        "world/drone",
        "world/drone/body",
        "world/trajectory",
        "world/drone/wind/truth",
        "plots/wind/east/truth",
        "plots/wind/north/truth",
        "plots/wind/speed/truth",
        "plots/wind/direction/truth",
        "plots/drag/global",
        "plots/drag/body",
        "plots/rotors",
        "plots/attitude",
        "plots/ground_speed",
        "map/track",
        "map/drone",
        "map/stations",
        "histogram/drag_body",
        "notes",
    }
    for station in stations:
        expected |= {f"world/stations/{station}", f"world/stations/{station}/wind", f"plots/wind/east/{station}"}
    assert expected <= paths, expected - paths
    assert all(p.split("/")[0] in {"world", "plots", "map", "histogram", "notes"} for p in paths)


def test_rows_per_timeline_match_the_warehouse(simulated: Path, quick_warehouse: str, quick_flights: list[str]) -> None:
    data = load_flight(quick_warehouse, quick_flights[0])
    store = load(simulated)
    station = next(s for s in data.stations if len(s.wind))
    for entity, expected in (
        ("world/drone", len(data.position)),
        ("world/drone/body", len(data.attitude)),
        ("plots/rotors", len(data.rotors)),
        ("plots/drag/body", len(data.drag_body)),
        (f"world/stations/{station.id}/wind", len(station.wind)),
        ("world/drone/wind/truth", len(data.winds_at_drone["truth"])),
        ("map/drone", len(data.track)),
    ):
        for timeline in ("utc", "flight_time"):
            assert rows(store, entity, timeline).num_rows == expected, (entity, timeline)
    utc = rows(store, "world/drone/body")
    assert pa.types.is_timestamp(utc.schema.field("utc").type)
    assert pa.types.is_duration(utc.schema.field("flight_time").type)
    # flight_time counts from the flight's first sample of any signal, utc is the warehouse's UTC.
    first = min(int(s.utc_ns[0]) for s in (data.position, data.attitude, data.rotors))
    assert utc["utc"].cast(pa.int64())[0].as_py() == int(data.attitude.utc_ns[0])
    assert utc["flight_time"].cast(pa.int64())[0].as_py() == int(data.attitude.utc_ns[0]) - first
    assert rows(store, "world/trajectory", None).num_rows == 1
    assert rows(store, "notes", None).num_rows == 1


def test_spot_values_are_the_warehouse_values(simulated: Path, quick_warehouse: str, quick_flights: list[str]) -> None:
    store = load(simulated)
    wh = open_warehouse(quick_warehouse)
    campaign = campaign_facts(wh, "quick-sim")
    flight = (campaign.name, quick_flights[0])
    station = campaign.stations[0].id
    wind_ref = read_table(wh, "wind_ref", flights=[flight])
    wind_ref = wind_ref.filter(pc.equal(wind_ref["source"], station)).sort_by("utc_ns")
    logged = rows(store, f"plots/wind/east/{station}")
    k = wind_ref.num_rows // 2
    assert logged["utc"].cast(pa.int64())[k].as_py() == wind_ref["utc_ns"][k].as_py()
    assert logged[f"/plots/wind/east/{station}:Scalars:scalars"][k].as_py() == [wind_ref["wind_e"][k].as_py()]
    arrows = rows(store, f"world/stations/{station}/wind")[f"/world/stations/{station}/wind:Arrows3D:vectors"]
    vector = arrows[k].as_py()[0]
    assert vector[:2] == pytest.approx([wind_ref["wind_e"][k].as_py(), wind_ref["wind_n"][k].as_py()], abs=1e-6)
    assert vector[2] == 0.0
    direction = rows(store, f"plots/wind/direction/{station}")[f"/plots/wind/direction/{station}:Scalars:scalars"]
    expected = (np.degrees(np.arctan2(-wind_ref["wind_e"][k].as_py(), -wind_ref["wind_n"][k].as_py())) + 360) % 360
    assert direction[k].as_py()[0] == pytest.approx(expected)
    data = load_flight(quick_warehouse, quick_flights[0])
    translation = rows(store, "world/drone")["/world/drone:Transform3D:translation"][k].as_py()[0]
    assert translation == pytest.approx(data.position.values[k].tolist(), abs=1e-5)  # float32 in rerun


def test_attitude_quaternions_turn_the_body_as_the_rotation_matrix_does() -> None:
    rng = np.random.default_rng(3)
    roll, pitch, yaw = rng.uniform(-0.6, 0.6, 50), rng.uniform(-0.6, 0.6, 50), rng.uniform(-np.pi, np.pi, 50)
    x, y, z, w = quaternions_xyzw(roll, pitch, yaw).T
    # Rotation matrix of a unit quaternion (w, x, y, z), column by column.
    from_quaternion = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], axis=-1),
            np.stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)], axis=-1),
            np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-1,
    )
    assert from_quaternion == pytest.approx(rotation_matrix(roll, pitch, yaw), abs=1e-12)


def test_overlaid_flights_share_the_flight_time_axis(
    quick_warehouse: str, quick_flights: list[str], tmp_path: Path
) -> None:
    first, second = quick_flights[:2]
    path = tmp_path / "overlay.rrd"
    summary = replay(quick_warehouse, [first, second], save=path)
    assert verify(path).returncode == 0
    store = load(path)
    paths = entity_paths(store)
    for flight in (first, second):
        assert {f"world/{flight}/drone", f"world/{flight}/drone/wind/truth", f"plots/wind/east/{flight}/truth"} <= paths
        assert f"map/{flight}/track" in paths and f"notes/{flight}" in paths
        times = rows(store, f"world/{flight}/drone/body", "flight_time")["flight_time"].cast(pa.int64()).to_numpy()
        assert 0 <= times[0] < 1_000_000_000 and times[-1] > 30_000_000_000  # each from its own start
    assert "world/drone" not in paths
    assert summary.flights == (f"quick-sim/{first}", f"quick-sim/{second}")
    data = [load_flight(quick_warehouse, f) for f in (first, second)]
    assert blueprint_for(data).time_panel.timeline == "flight_time"
    assert blueprint_for(data[:1]).time_panel.timeline == "utc"


def test_a_real_log_alone_replays_and_says_what_is_missing(
    real_warehouse: str, real_flight: str, tmp_path: Path
) -> None:
    path = tmp_path / "real.rrd"
    summary = replay(real_warehouse, [real_flight], save=path)
    assert verify(path).returncode == 0
    store = load(path)
    paths = entity_paths(store)
    assert {"world/drone", "world/drone/body", "world/trajectory", "map/track", "plots/rotors", "notes"} <= paths
    assert not any(p.startswith(("world/stations", "world/drone/wind", "plots/wind")) for p in paths)
    text = rows(store, "notes", None)["/notes:TextDocument:text"][0].as_py()[0]
    for missing in ("no RPM logger", "no ground anemometers", "truth", "no --model given"):
        assert missing in text
    assert "GNSS time" not in text  # the GPS rows give GNSS time
    assert any("no RPM logger" in m for m in summary.missing[real_flight])
    names = rows(store, "plots/rotors", None)["/plots/rotors:SeriesLines:names"][0].as_py()
    assert names == ["pwm_1", "pwm_2", "pwm_3", "pwm_4"]
    blueprint = blueprint_for([load_flight(real_warehouse, real_flight)])
    tabs = blueprint.root_container.contents[0].contents[1]
    assert tabs.active_tab == "notes"


def test_paths_of_one_flight_and_of_an_overlay() -> None:
    one, tagged = EntityPaths(), EntityPaths("f2")
    assert (one.drone, one.body, one.trajectory) == ("world/drone", "world/drone/body", "world/trajectory")
    assert (one.station("a"), one.station_wind("a")) == ("world/stations/a", "world/stations/a/wind")
    assert one.drone_wind("gru") == "world/drone/wind/gru" and one.wind_plot("east", "gru") == "plots/wind/east/gru"
    assert tagged.drone_wind("truth") == "world/f2/drone/wind/truth"
    assert tagged.wind_plot("north", "a") == "plots/wind/north/f2/a" and tagged.plot("rotors") == "plots/rotors/f2"
    assert (tagged.map("track"), tagged.histogram, tagged.notes) == (
        "map/f2/track",
        "histogram/drag_body/f2",
        "notes/f2",
    )
