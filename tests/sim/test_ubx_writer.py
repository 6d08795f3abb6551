from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pyubx2 import NMEA_PROTOCOL, UBX_PROTOCOL, UBXReader

from windscope.errors import SimulationError
from windscope.ingest.gpstime import utc_to_gps_ns
from windscope.sim.ubx_writer import write_nav_pvt

N = 40
T0 = 1_626_890_531_123_456_789  # 2021-07-21T18:02:11.123456789Z


def epochs(n: int = N, seed: int = 1) -> tuple[np.ndarray, dict[str, Any]]:
    rng = np.random.default_rng(seed)
    times = T0 + np.arange(n, dtype=np.int64) * 200_000_000 + rng.integers(0, 1000, n)
    values = {
        "lat_deg": 47.3 + rng.normal(0, 1e-3, n),
        "lon_deg": -8.5 + rng.normal(0, 1e-3, n),
        "height_m": 520 + rng.normal(0, 5, n),
        "hmsl_m": 470 + rng.normal(0, 5, n),
        "vel_n": rng.normal(0, 3, n),
        "vel_e": rng.normal(0, 3, n),
        "vel_d": rng.normal(0, 1, n),
        "h_acc_m": rng.uniform(0.01, 2, n),
        "v_acc_m": rng.uniform(0.01, 3, n),
        "s_acc_mps": rng.uniform(0.01, 0.5, n),
        "fix_type": rng.integers(0, 6, n),
        "carr_soln": rng.integers(0, 3, n),
        "num_sv": rng.integers(4, 30, n),
        "t_acc_ns": rng.uniform(10, 50, n),
        "p_dop": rng.uniform(0.8, 3, n),
    }
    return times, values


def parse(path: Path) -> list[Any]:
    with path.open("rb") as stream:
        # validate=1 makes pyubx2 raise on any bad checksum.
        return [parsed for _, parsed in UBXReader(stream, protfilter=UBX_PROTOCOL | NMEA_PROTOCOL, validate=1)]


def test_pyubx2_parses_every_frame_with_inputs_within_resolution(tmp_path: Path) -> None:
    times, v = epochs()
    path = tmp_path / "gnss.ubx"
    write_nav_pvt(path, times, **v)
    messages = parse(path)
    assert [m.identity for m in messages] == ["NAV-PVT"] * N
    got = {name: np.array([getattr(m, name) for m in messages]) for name in vars(messages[0]) if name[0] != "_"}
    np.testing.assert_allclose(got["lat"], v["lat_deg"], atol=0.5e-7 + 1e-12)
    np.testing.assert_allclose(got["lon"], v["lon_deg"], atol=0.5e-7 + 1e-12)
    for field, name, scale in [
        ("height", "height_m", 1e3),
        ("hMSL", "hmsl_m", 1e3),
        ("hAcc", "h_acc_m", 1e3),
        ("vAcc", "v_acc_m", 1e3),
        ("velN", "vel_n", 1e3),
        ("velE", "vel_e", 1e3),
        ("velD", "vel_d", 1e3),
        ("sAcc", "s_acc_mps", 1e3),
        ("tAcc", "t_acc_ns", 1.0),
    ]:
        np.testing.assert_allclose(got[field], v[name] * scale, atol=0.5 + 1e-9, err_msg=field)
    np.testing.assert_allclose(got["pDOP"], v["p_dop"], atol=0.005 + 1e-9)
    np.testing.assert_allclose(got["gSpeed"], np.hypot(v["vel_n"], v["vel_e"]) * 1e3, atol=0.5 + 1e-9)
    heading = np.degrees(np.arctan2(v["vel_e"], v["vel_n"])) % 360
    np.testing.assert_allclose(got["headMot"], heading, atol=0.5e-5 + 1e-9)
    np.testing.assert_array_equal(got["fixType"], v["fix_type"])
    np.testing.assert_array_equal(got["carrSoln"], v["carr_soln"])
    np.testing.assert_array_equal(got["diffSoln"], v["carr_soln"] > 0)
    np.testing.assert_array_equal(got["gnssFixOk"], (v["fix_type"] >= 2) & (v["fix_type"] <= 4))
    np.testing.assert_array_equal(got["numSV"], v["num_sv"])
    assert set(got["validDate"]) == set(got["validTime"]) == set(got["fullyResolved"]) == {1}


def test_utc_fields_round_to_the_second_and_nano_holds_the_signed_remainder(tmp_path: Path) -> None:
    times, v = epochs()
    path = tmp_path / "gnss.ubx"
    write_nav_pvt(path, times, **v)
    messages = parse(path)
    nano = np.array([m.nano for m in messages])
    assert nano.min() < 0 < nano.max()
    assert np.all(np.abs(nano) <= 500_000_000)
    whole = np.array(
        [
            np.datetime64(f"{m.year:04d}-{m.month:02d}-{m.day:02d}T{m.hour:02d}:{m.min:02d}:{m.second:02d}", "ns")
            for m in messages
        ]
    ).astype(np.int64)
    np.testing.assert_array_equal(whole + nano, times)
    itow = np.frombuffer(path.read_bytes(), dtype=np.uint8).reshape(N, 100)[:, 6:10].copy().view("<u4").ravel()
    expected = ((utc_to_gps_ns(times) + 500_000) // 1_000_000) % (604_800 * 1000)
    np.testing.assert_array_equal(itow, expected)


def test_nmea_every_interleaves_gga_with_valid_checksums(tmp_path: Path) -> None:
    times, v = epochs()
    path = tmp_path / "mixed.ubx"
    write_nav_pvt(path, times, nmea_every=4, **v)
    messages = parse(path)
    identities = [m.identity for m in messages]
    assert identities.count("NAV-PVT") == N
    assert identities.count("GNGGA") == N // 4
    assert identities[:5] == ["NAV-PVT"] * 4 + ["GNGGA"]
    gga = [m for m in messages if m.identity == "GNGGA"]
    np.testing.assert_allclose([m.lat for m in gga], v["lat_deg"][3::4], atol=1e-6)
    np.testing.assert_allclose([m.lon for m in gga], v["lon_deg"][3::4], atol=1e-6)


def test_invalid_utc_epochs_clear_the_validity_bits(tmp_path: Path) -> None:
    times, v = epochs()
    mask = np.ones(N, dtype=bool)
    mask[:3] = False
    path = tmp_path / "cold.ubx"
    write_nav_pvt(path, times, valid_utc=mask, **v)
    messages = parse(path)
    assert [m.validDate for m in messages[:4]] == [0, 0, 0, 1]
    assert [m.validTime for m in messages[:4]] == [0, 0, 0, 1]


def test_out_of_range_field_names_the_field(tmp_path: Path) -> None:
    times, v = epochs()
    v["num_sv"][5] = 300
    with pytest.raises(SimulationError, match=r"NAV-PVT field 'numSV' \(from 'num_sv'\) is out of range at epoch 5"):
        write_nav_pvt(tmp_path / "x.ubx", times, **v)
    assert not list(tmp_path.iterdir())


def test_non_finite_value_is_out_of_range(tmp_path: Path) -> None:
    times, v = epochs()
    v["vel_e"][2] = np.nan
    with pytest.raises(SimulationError, match="'velE' \\(from 'vel_e'\\) is out of range at epoch 2"):
        write_nav_pvt(tmp_path / "x.ubx", times, **v)


def test_wrong_length_array_is_refused(tmp_path: Path) -> None:
    times, v = epochs()
    v["lat_deg"] = v["lat_deg"][:-1]
    with pytest.raises(SimulationError, match=r"'lat_deg' has shape \(39,\), expected \(40,\)"):
        write_nav_pvt(tmp_path / "x.ubx", times, **v)


def test_fix_type_and_carrier_solution_are_checked(tmp_path: Path) -> None:
    times, v = epochs()
    bad_fix = dict(v, fix_type=np.full(N, 6))
    with pytest.raises(SimulationError, match=r"'fix_type' must be a UBX fixType 0\.\.5"):
        write_nav_pvt(tmp_path / "x.ubx", times, **bad_fix)
    bad_carrier = dict(v, carr_soln=np.full(N, 3))
    with pytest.raises(SimulationError, match="'carr_soln' must be 0"):
        write_nav_pvt(tmp_path / "x.ubx", times, **bad_carrier)


def test_negative_nmea_every_is_refused(tmp_path: Path) -> None:
    times, v = epochs()
    with pytest.raises(SimulationError, match="nmea_every must be >= 0, got -1"):
        write_nav_pvt(tmp_path / "x.ubx", times, nmea_every=-1, **v)
