"""The simulator writes genuine raw logs, consistent truth and the thesis-shaped campaign."""

from __future__ import annotations

import dataclasses
import datetime as dt
import hashlib
import json
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from pymavlink import mavutil
from pyubx2 import NMEA_PROTOCOL, UBX_PROTOCOL, VALCKSUM, UBXReader

from windscope.errors import ManifestError, SimulationError
from windscope.physics import GRAVITY, RPM_TO_RAD_S, drag_global, rotation_matrix, thrust_from_rpm
from windscope.schemas.manifest import load_campaign
from windscope.sim.campaign import simulate_campaign
from windscope.sim.config import SENSOR_PRESETS, VEHICLE_PRESETS, default_config, load_config, quick_config
from windscope.sim.vehicle import VehicleParams, body_drag


def _pymavlink_messages(path: Path) -> tuple[Counter[str], list[dict[str, object]]]:
    log = mavutil.mavlink_connection(str(path))
    counts: Counter[str] = Counter()
    gps: list[dict[str, object]] = []
    while (msg := log.recv_match()) is not None:
        counts[msg.get_type()] += 1
        if msg.get_type() == "GPS":
            gps.append(msg.to_dict())
    return counts, gps


def test_dataflash_opens_in_pymavlink_with_every_type_and_gps_time(quick_campaign: Path) -> None:
    campaign = load_campaign(quick_campaign)
    cfg = quick_config()
    for flight, spec in zip(campaign.flights, cfg.flights, strict=True):
        counts, gps = _pymavlink_messages(flight.files["pixhawk"])
        for name in ("FMT", "UNIT", "MULT", "FMTU", "PARM", "MSG", "MODE", "IMU", "ATT", "GPS", "BARO", "RCOU"):
            assert counts[name] > 0, name
        span_s = (int(gps[-1]["TimeUS"]) - int(gps[0]["TimeUS"])) / 1e6  # type: ignore[call-overload]
        # Rates as configured: IMU 25 Hz, ATT/BARO/RCOU 10 Hz, GPS 5 Hz over the log's span.
        assert counts["IMU"] / counts["GPS"] == pytest.approx(5.0, rel=0.02)
        assert counts["ATT"] / counts["GPS"] == pytest.approx(2.0, rel=0.02)
        assert counts["GPS"] == pytest.approx(span_s * 5.0, abs=3)
        assert counts["MODE"] == 4
        first_fix = next(g for g in gps if int(g["GWk"]) > 0)  # type: ignore[call-overload]
        gps_unix = 315964800 + int(first_fix["GWk"]) * 604800 + int(first_fix["GMS"]) / 1000 - 18  # type: ignore[call-overload]
        start = dt.datetime.fromisoformat(f"{spec.date}T{spec.start_utc}+00:00").timestamp()
        assert start + 2.5 < gps_unix < start + 4.5  # first fix three seconds after the log starts


def test_pymavlink_knows_the_vehicle(quick_campaign: Path) -> None:
    path = load_campaign(quick_campaign).flights[0].files["pixhawk"]
    log = mavutil.mavlink_connection(str(path))
    while log.recv_match() is not None:
        pass
    assert log.mav_type == mavutil.mavlink.MAV_TYPE_QUADROTOR


def test_every_ubx_message_parses_with_valid_checksums(quick_campaign: Path) -> None:
    for flight in load_campaign(quick_campaign).flights:
        with open(flight.files["rover"], "rb") as stream:
            reader = UBXReader(stream, protfilter=UBX_PROTOCOL | NMEA_PROTOCOL, validate=VALCKSUM, quitonerror=2)
            kinds = Counter(parsed.identity for _raw, parsed in reader)
        assert set(kinds) == {"NAV-PVT", "GNGGA"}
        assert kinds["GNGGA"] == kinds["NAV-PVT"] // 5


def _gill_checksum_ok(line: bytes) -> bool:
    body = line[line.index(b"\x02") + 1 : line.index(b"\x03")]
    value = 0
    for byte in body:
        value ^= byte
    return f"{value:02X}".encode() == line[line.index(b"\x03") + 1 : line.index(b"\x03") + 3]


def test_gill_checksums_are_right_except_the_deliberate_ones(quick_campaign: Path) -> None:
    faults = json.loads((quick_campaign / "truth" / "faults.json").read_text())
    assert len(faults) == 5  # sonic_a in three flights, sonic_b in two
    for relative, fault in faults.items():
        lines = (quick_campaign / relative).read_bytes().split(b"\r\n")[:-1]
        assert len(lines) == fault["lines"]
        bad = [i for i, line in enumerate(lines) if not _gill_checksum_ok(line)]
        assert bad == fault["bad_checksum_lines"]


def test_inverse_equations_of_motion_recover_the_true_drag(quick_campaign: Path) -> None:
    state = pq.read_table(quick_campaign / "truth" / "state.parquet").to_pandas()
    wind = pq.read_table(quick_campaign / "truth" / "wind.parquet").to_pandas()
    air = state["airborne"].to_numpy()
    rot = rotation_matrix(state["roll"], state["pitch"], state["yaw"])
    rpm = state[[f"rpm_{i}" for i in range(1, 5)]].to_numpy()
    thrust = thrust_from_rpm(rpm, 3.41e-5)
    acc = state[["acc_e", "acc_n", "acc_u"]].to_numpy()
    drag = drag_global(rot, thrust, acc, 3.2)
    true_drag = wind[["drag_e", "drag_n", "drag_u"]].to_numpy()
    assert air.sum() > 1000
    np.testing.assert_allclose(drag[air], true_drag[air], rtol=0, atol=1e-9)
    # On the ground the ground reaction is not drag: the equations must not be applied there.
    assert np.abs(drag[~air] - true_drag[~air])[:, 2].max() > GRAVITY


def test_drag_is_not_a_constant_coefficient(quick_campaign: Path) -> None:
    wind = pq.read_table(quick_campaign / "truth" / "wind.parquet").to_pandas()
    fast = wind[wind["airborne"] & (np.hypot(wind["airspeed_bx"], wind["airspeed_by"]) > 2.0)]
    v = fast[["airspeed_bx", "airspeed_by"]].to_numpy()
    d = fast[["drag_bx", "drag_by"]].to_numpy()
    speed = np.linalg.norm(v, axis=1)
    coefficient = np.linalg.norm(d, axis=1) / speed**2  # what a constant drag law would hold fixed
    assert coefficient.max() / coefficient.min() > 1.5


def test_aerodynamics_depend_on_direction_speed_and_tilt() -> None:
    params = VehicleParams()
    hover_omega = 4 * 4600 * RPM_TO_RAD_S
    along_x = body_drag(params, np.array([[5.0, 0.0, 0.0]]), np.array([hover_omega]))[0]
    along_y = body_drag(params, np.array([[0.0, 5.0, 0.0]]), np.array([hover_omega]))[0]
    assert along_y[1] > along_x[0] * 1.05  # anisotropic body
    slow = body_drag(params, np.array([[1.0, 0.0, 0.0]]), np.array([hover_omega]))[0]
    assert slow[0] / 1.0**2 > 1.5 * along_x[0] / 5.0**2  # rotor drag is linear: D/V^2 falls with speed
    level = body_drag(params, np.array([[4.0, 0.0, 0.0]]), np.array([hover_omega]))[0]
    tilted = body_drag(params, np.array([[4.0 * np.cos(0.3), 0.0, 4.0 * np.sin(0.3)]]), np.array([hover_omega]))[0]
    assert level[2] < 0  # translational lift
    assert abs(tilted[2] - level[2]) > 0.3  # normal force with the angle of attack


def test_stations_and_drone_feel_different_gusts(quick_campaign: Path) -> None:
    wind = pq.read_table(quick_campaign / "truth" / "wind.parquet").to_pandas()
    both = wind[wind["wind_e_sonic_b"].notna()]
    diff = both[["wind_e_sonic_a", "wind_n_sonic_a"]].to_numpy() - both[["wind_e_sonic_b", "wind_n_sonic_b"]].to_numpy()
    rmse = float(np.sqrt(np.mean(diff**2)))
    assert 0.1 < rmse < 1.0  # 4 m/s mean wind, 10 m apart: related, not equal
    air = wind[wind["airborne"]]
    drone = air[["wind_e", "wind_n"]].to_numpy() - air[["wind_e_sonic_a", "wind_n_sonic_a"]].to_numpy()
    assert float(np.sqrt(np.mean(drone**2))) > 0.1


def test_truth_clocks_are_within_the_configured_bounds(quick_campaign: Path) -> None:
    clocks = json.loads((quick_campaign / "truth" / "clocks.json").read_text())
    campaign = load_campaign(quick_campaign)
    assert set(clocks) == {f.id for f in campaign.flights}
    for flight in campaign.flights:
        entry = clocks[flight.id]
        assert set(entry) == set(flight.files)
        assert abs(entry["pixhawk"]["drift_ppm"]) <= 50 + 6  # the device's drift plus a temperature change
        assert 0.05 <= entry["pixhawk"]["gps_latency_s"] <= 0.2
        assert abs(entry["rpm"]["drift_ppm"]) <= 50 + 6
        assert entry["rover"] == {"offset_s": 0.0, "drift_ppm": 0.0}
        for station in ("sonic_a", "sonic_b"):
            if station in entry:
                assert abs(entry[station]["offset_s"]) <= 0.005


def test_drift_is_a_property_of_the_device(quick_campaign: Path) -> None:
    clocks = json.loads((quick_campaign / "truth" / "clocks.json").read_text())
    for device in ("pixhawk", "rpm"):
        drifts = [entry[device]["drift_ppm"] for entry in clocks.values()]
        assert np.std(drifts) < 5.0


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_same_seed_same_bytes_other_seed_other_bytes(quick_campaign: Path, tmp_path: Path) -> None:
    simulate_campaign(tmp_path / "again", quick_config(seed=1))
    assert _digest(tmp_path / "again") == _digest(quick_campaign)
    simulate_campaign(tmp_path / "other", quick_config(seed=2))
    other = _digest(tmp_path / "other")
    assert all(other[k] != v for k, v in _digest(quick_campaign).items() if k.endswith((".BIN", ".ubx", ".parquet")))


def test_default_campaign_is_thesis_shaped() -> None:
    cfg = default_config()
    assert len(cfg.flights) == 18
    assert len({f.date for f in cfg.flights}) == 7
    assert sum(f.airborne_s for f in cfg.flights) / 60 == pytest.approx(151, abs=3)
    assert {f.pattern for f in cfg.flights} == {"hover", "circle", "square"}
    assert max(f.speed_mps for f in cfg.flights) == 6.0
    winds = [f.wind_speed for f in cfg.flights]
    assert min(winds) == 0.5 and max(winds) >= 5.0
    sonic_b = next(s for s in cfg.stations if s.id == "sonic_b")
    assert sonic_b.position[0] == -10.0 and sonic_b.position[1] == 0.0  # 10 m due west
    assert sum(f.date >= sonic_b.since for f in cfg.flights) == 8  # the later (2022) days


def test_config_overrides_and_their_errors(tmp_path: Path) -> None:
    path = tmp_path / "sim.toml"
    path.write_text("[rates]\nimu = 50.0\n[vehicle]\nmass_kg = 2.5\n")
    cfg = load_config(path, quick=True)
    assert cfg.rates.imu == 50.0 and cfg.vehicle.mass_kg == 2.5
    path.write_text("[rates]\nimuu = 50.0\n")
    with pytest.raises(ManifestError, match=r"sim\.toml: key 'rates\.imuu': unknown key"):
        load_config(path)
    path.write_text("[rates]\nimu = 'fast'\n")
    with pytest.raises(ManifestError, match=r"key 'rates\.imu': expected a value like 25\.0"):
        load_config(path)
    path.write_text('[[flights]]\nid = "x"\n')
    with pytest.raises(ManifestError, match=r"key 'flights\[0\]\.date': is required but missing"):
        load_config(path)
    with pytest.raises(ManifestError, match="simulator config file not found"):
        load_config(tmp_path / "missing.toml")


def test_config_with_higher_imu_rate_changes_the_log(tmp_path: Path) -> None:
    path = tmp_path / "sim.toml"
    path.write_text(
        'test_flights = []\n[rates]\nimu = 50.0\n[[flights]]\nid = "t1"\ndate = "2022-01-28"\nstart_utc = "20:00:00"\n'
        'pattern = "hover"\nairborne_s = 60.0\nwind_speed = 2.0\nwind_from_deg = 90.0\n'
    )
    simulate_campaign(tmp_path / "c", load_config(path, quick=True))
    counts, _ = _pymavlink_messages(load_campaign(tmp_path / "c").flights[0].files["pixhawk"])
    assert counts["IMU"] / counts["GPS"] == pytest.approx(10.0, rel=0.02)


def test_refuses_to_overwrite_and_too_short_flights(quick_campaign: Path, tmp_path: Path) -> None:
    with pytest.raises(SimulationError, match="already holds a campaign"):
        simulate_campaign(quick_campaign, quick_config())
    path = tmp_path / "sim.toml"
    path.write_text(
        '[[flights]]\nid = "t1"\ndate = "2022-01-28"\nstart_utc = "20:00:00"\n'
        'pattern = "hover"\nairborne_s = 20.0\nwind_speed = 2.0\nwind_from_deg = 90.0\n'
    )
    with pytest.raises(SimulationError, match="test_flights names 2021-09-12_f1, which is not a flight"):
        simulate_campaign(tmp_path / "c", load_config(path, quick=True))
    path.write_text("test_flights = []\n" + path.read_text())
    with pytest.raises(SimulationError, match="too short for take-off"):
        simulate_campaign(tmp_path / "c", load_config(path, quick=True))


def _one_flight(tmp_path: Path, pattern: str, *, vehicle: str | None = None, sensors: str | None = None) -> Path:
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / "sim.toml"
    path.write_text(
        'test_flights = []\n[[flights]]\nid = "t1"\ndate = "2022-01-28"\nstart_utc = "20:00:00"\n'
        f'pattern = "{pattern}"\nairborne_s = 75.0\nwind_speed = 2.0\nwind_from_deg = 90.0\nspeed_mps = 3.0\n'
    )
    root = tmp_path / "c"
    simulate_campaign(root, load_config(path, quick=True, vehicle=vehicle, sensors=sensors))
    return root


def test_hex_preset_flies_six_rotors_and_says_so(tmp_path: Path) -> None:
    root = _one_flight(tmp_path, "figure8", vehicle="hex", sensors="slow")
    campaign = load_campaign(root)
    assert campaign.vehicle.rotor_count == 6 and campaign.vehicle.mass_kg == 4.5
    flight = campaign.flights[0]
    header = next(line for line in flight.files["rpm"].read_text().splitlines() if not line.startswith("#"))
    assert header.count("rpm") == 6
    log = mavutil.mavlink_connection(str(flight.files["pixhawk"]))
    params, counts = {}, Counter()
    while (msg := log.recv_match()) is not None:
        counts[msg.get_type()] += 1
        if msg.get_type() == "PARM":
            params[msg.Name] = msg.Value
    assert params["FRAME_CLASS"] == 2.0 and params["GPS_RATE_MS"] == 1000.0
    assert counts["IMU"] / counts["GPS"] == pytest.approx(10.0, rel=0.03)  # the slow sensors: 10 Hz IMU, 1 Hz GNSS
    state = pq.read_table(root / "truth" / "state.parquet").to_pandas()
    airborne = state[state["airborne"]]
    hover = float(np.sqrt(4.5 * GRAVITY / (6 * 3.0e-5))) / RPM_TO_RAD_S
    assert airborne[[f"rpm_{i}" for i in range(1, 7)]].median().median() == pytest.approx(hover, rel=0.1)


def test_rcou_follows_thrust_on_the_thrust_curve_and_speed_by_default() -> None:
    speed, thrust = VehicleParams(), VEHICLE_PRESETS["heavy"]
    omega = np.array([0.0, 0.25, 0.5, 1.0]) * thrust.rpm_max * RPM_TO_RAD_S
    assert speed.pwm(omega * speed.rpm_max / thrust.rpm_max).tolist() == [1000.0, 1300.0, 1500.0, 1900.0]
    pwm = thrust.pwm(omega)
    throttle = (pwm[1:] - 1100.0) / 800.0
    expo = thrust.thrust_expo
    assert (1 - expo) * throttle + expo * throttle**2 == pytest.approx([0.25**2, 0.5**2, 1.0])
    linear = dataclasses.replace(thrust, thrust_expo=0.0).pwm(omega)
    assert (linear[1:] - 1100.0) / 800.0 == pytest.approx([0.25**2, 0.5**2, 1.0])


def test_rotor_noise_is_felt_per_rotor(tmp_path: Path) -> None:
    spreads = []
    for noise in (0.0, 60.0):
        folder = tmp_path / f"noise{noise:g}"
        folder.mkdir()
        path = folder / "sim.toml"
        path.write_text(
            f'test_flights = []\n[vehicle]\nrotor_noise_rpm = {noise}\n[[flights]]\nid = "t1"\n'
            'date = "2022-01-28"\nstart_utc = "20:00:00"\npattern = "steady"\nairborne_s = 75.0\n'
            "wind_speed = 2.0\nwind_from_deg = 90.0\n"
        )
        simulate_campaign(folder / "c", load_config(path, quick=True))
        state = pq.read_table(folder / "c" / "truth" / "state.parquet").to_pandas()
        pair = (state["rpm_1"] - state["rpm_2"])[state["airborne"]]
        # Two rotors of the same spin on one diagonal: independent noise shows in their fast difference.
        spreads.append(float((pair - pair.rolling(20, center=True).mean()).std()))
    assert spreads[1] > 2 * spreads[0]


def test_steady_pattern_holds_one_altitude(tmp_path: Path) -> None:
    root = _one_flight(tmp_path, "steady")
    state = pq.read_table(root / "truth" / "state.parquet").to_pandas()
    height = state.loc[state["airborne"], "pos_u"]
    middle = height.iloc[len(height) // 3 : 2 * len(height) // 3]
    assert float(middle.max() - middle.min()) < 0.3


def test_unknown_preset_names_the_choices() -> None:
    with pytest.raises(SimulationError, match=r"unknown vehicle preset 'blimp'; choose one of thesis, light"):
        load_config(None, vehicle="blimp")
    with pytest.raises(SimulationError, match=r"unknown sensors preset 'x'; choose one of thesis, slow, fast"):
        load_config(None, sensors="x")
    assert set(SENSOR_PRESETS) == {"thesis", "slow", "fast"}
