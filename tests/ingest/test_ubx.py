from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pyubx2 import NMEA_PROTOCOL, UBX_PROTOCOL, UBXReader

from windscope.errors import CorruptFileError, FormatError, TruncatedFileError
from windscope.ingest import ubx
from windscope.schemas.streams import reader_schema
from windscope.sim.ubx_writer import write_nav_pvt

REAL = Path(__file__).resolve().parents[1] / "data" / "real" / "ublox-mixed.ubx"
N = 30
FRAME = 100
T0 = 1_626_890_531_250_000_000


def values(n: int = N, seed: int = 2) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    return {
        "lat_deg": np.round(47.3 + rng.normal(0, 1e-3, n), 7),
        "lon_deg": np.round(-8.5 + rng.normal(0, 1e-3, n), 7),
        "height_m": np.round(520 + rng.normal(0, 5, n), 3),
        "hmsl_m": np.round(470 + rng.normal(0, 5, n), 3),
        "vel_n": np.round(rng.normal(0, 3, n), 3),
        "vel_e": np.round(rng.normal(0, 3, n), 3),
        "vel_d": np.round(rng.normal(0, 1, n), 3),
        "h_acc_m": np.round(rng.uniform(0.01, 2, n), 3),
        "v_acc_m": np.round(rng.uniform(0.01, 3, n), 3),
        "s_acc_mps": np.round(rng.uniform(0.01, 0.5, n), 3),
        "fix_type": np.full(n, 3),
        "carr_soln": np.zeros(n, dtype=int),
        "num_sv": rng.integers(4, 30, n),
    }


def times(n: int = N) -> np.ndarray:
    return T0 + np.arange(n, dtype=np.int64) * 200_000_000 + 37


def write(path: Path, n: int = N, **overrides: Any) -> tuple[np.ndarray, dict[str, Any]]:
    v = values(n)
    stamps = overrides.pop("utc_ns", times(n))
    v.update(overrides)
    write_nav_pvt(path, stamps, **v)
    return stamps, v


def test_round_trip_values_schema_and_clock(tmp_path: Path) -> None:
    path = tmp_path / "gnss.ubx"
    stamps, v = write(path)
    result = ubx.read(path)
    table = result.streams["gnss"]
    assert table.schema == reader_schema("gnss")
    assert table.schema.metadata == reader_schema("gnss").metadata
    assert result.report.clean
    assert result.report.format == "ubx"
    assert result.report.records == {"NAV-PVT": N}
    got = table.to_pydict()
    np.testing.assert_array_equal(got["device_ns"], stamps)
    np.testing.assert_array_equal(got["utc_ns"], stamps)
    np.testing.assert_allclose(got["lat"], v["lat_deg"], atol=1e-9)
    np.testing.assert_allclose(got["lon"], v["lon_deg"], atol=1e-9)
    np.testing.assert_allclose(got["alt"], v["hmsl_m"], atol=1e-9)
    np.testing.assert_allclose(got["vel_e"], v["vel_e"], atol=1e-9)
    np.testing.assert_allclose(got["vel_n"], v["vel_n"], atol=1e-9)
    np.testing.assert_allclose(got["vel_u"], -v["vel_d"], atol=1e-9)
    np.testing.assert_allclose(got["h_acc"], v["h_acc_m"], atol=1e-9)
    np.testing.assert_allclose(got["v_acc"], v["v_acc_m"], atol=1e-9)
    np.testing.assert_allclose(got["s_acc"], v["s_acc_mps"], atol=1e-9)
    assert got["num_sv"] == v["num_sv"].tolist()
    assert set(got["instance"]) == {0}
    clock = result.clock
    assert clock is not None
    assert (clock.offset_ns, clock.drift_ppm, clock.d0_ns) == (0, 0.0, stamps[0])
    assert clock.method == "gnss-epoch"
    assert clock.confidence == 1.0
    assert clock.uncertainty_s == pytest.approx(25e-9)


def test_fix_type_is_mapped_to_the_canonical_codes(tmp_path: Path) -> None:
    ubx_fix = np.array([0, 1, 2, 3, 4, 5, 3, 3, 3, 2, 3])
    carrier = np.array([0, 0, 0, 0, 0, 0, 1, 2, 0, 0, 2])
    diff = np.array([0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1])
    expected = [0, 0, 2, 3, 3, 0, 5, 6, 4, 4, 6]
    n = ubx_fix.size
    path = tmp_path / "fix.ubx"
    write(path, n=n, fix_type=ubx_fix, carr_soln=carrier, diff_soln=diff)
    assert ubx.read(path).streams["gnss"]["fix_type"].to_pylist() == expected


def test_dead_reckoning_with_fix_ok_is_one(tmp_path: Path) -> None:
    # The writer clears gnssFixOk for fixType 1; set it by hand as a DR-capable receiver does.
    path = tmp_path / "dr.ubx"
    write(path, n=1, fix_type=np.array([1]))
    frame = np.frombuffer(path.read_bytes(), dtype=np.uint8).copy()
    frame[6 + 21] |= 0x01
    ck_a, ck_b = ubx.fletcher8(frame[None, 2:-2])
    frame[-2:] = (ck_a[0], ck_b[0])
    path.write_bytes(frame.tobytes())
    assert ubx.read(path, strict=True).streams["gnss"]["fix_type"].to_pylist() == [1]


def test_rows_are_sorted_by_device_time(tmp_path: Path) -> None:
    path = tmp_path / "unsorted.ubx"
    stamps = times()[::-1].copy()
    write(path, utc_ns=stamps)
    table = ubx.read(path).streams["gnss"]
    assert table["device_ns"].to_pylist() == sorted(stamps.tolist())


def test_real_mixed_log_matches_pyubx2(tmp_path: Path) -> None:
    result = ubx.read(REAL, strict=True)
    with REAL.open("rb") as stream:
        parsed = [p for _, p in UBXReader(stream, protfilter=UBX_PROTOCOL | NMEA_PROTOCOL)]
    pvt = [p for p in parsed if p.identity == "NAV-PVT"]
    nmea = [p for p in parsed if not hasattr(p, "msg_cls")]
    assert len(pvt) == 39
    got = result.streams["gnss"].to_pydict()
    assert got["lat"] == [p.lat for p in pvt]
    assert got["lon"] == [p.lon for p in pvt]
    assert got["alt"] == [p.hMSL / 1e3 for p in pvt]
    assert got["vel_n"] == [p.velN / 1e3 for p in pvt]
    assert got["vel_e"] == [p.velE / 1e3 for p in pvt]
    assert got["vel_u"] == [-p.velD / 1e3 for p in pvt]
    assert got["h_acc"] == [p.hAcc / 1e3 for p in pvt]
    assert got["num_sv"] == [p.numSV for p in pvt]
    assert got["fix_type"] == [3] * 39
    expected_ns = [
        int(
            np.datetime64(
                f"{p.year:04d}-{p.month:02d}-{p.day:02d}T{p.hour:02d}:{p.min:02d}:{p.second:02d}", "ns"
            ).astype(np.int64)
        )
        + p.nano
        for p in pvt
    ]
    assert got["device_ns"] == expected_ns
    report = result.report
    counted = {}
    for p in parsed:
        counted[p.identity] = counted.get(p.identity, 0) + 1
    assert report.records == counted
    assert report.dropped == {"nmea": len(nmea)} == {"nmea": 8}
    assert report.corrupt_ranges == []
    assert not report.truncated


def test_garbage_between_frames_is_a_corrupt_range_and_every_epoch_survives(tmp_path: Path) -> None:
    path = tmp_path / "gnss.ubx"
    write(path)
    raw = path.read_bytes()
    garbage = b"\x00\xb5\x62\x01garbage\xff" * 3
    path.write_bytes(raw[: 10 * FRAME] + garbage + raw[10 * FRAME :])
    result = ubx.read(path)
    assert result.streams["gnss"].num_rows == N
    assert result.report.corrupt_ranges == [(10 * FRAME, 10 * FRAME + len(garbage))]
    with pytest.raises(
        CorruptFileError, match=rf"at byte {10 * FRAME}: {len(garbage)} bytes that are neither a UBX frame nor"
    ):
        ubx.read(path, strict=True)


def test_flipped_payload_byte_drops_one_epoch_by_checksum(tmp_path: Path) -> None:
    path = tmp_path / "gnss.ubx"
    stamps, _ = write(path)
    raw = bytearray(path.read_bytes())
    raw[7 * FRAME + 40] ^= 0x10
    path.write_bytes(bytes(raw))
    result = ubx.read(path)
    table = result.streams["gnss"]
    assert table.num_rows == N - 1
    assert stamps[7] not in table["device_ns"].to_pylist()
    assert result.report.dropped == {"checksum": 1}
    assert result.report.corrupt_ranges == [(7 * FRAME, 8 * FRAME)]
    with pytest.raises(CorruptFileError, match=rf"gnss.ubx at byte {7 * FRAME}: UBX frame fails its checksum"):
        ubx.read(path, strict=True)


def test_damaged_length_running_past_the_end(tmp_path: Path) -> None:
    path = tmp_path / "gnss.ubx"
    write(path)
    raw = bytearray(path.read_bytes())
    raw[3 * FRAME + 5] = 0xFF  # length high byte: the frame now claims ~65 kB
    path.write_bytes(bytes(raw))
    result = ubx.read(path)
    assert result.streams["gnss"].num_rows == N - 1
    assert result.report.dropped == {"bad length": 1}
    assert result.report.corrupt_ranges == [(3 * FRAME, 4 * FRAME)]
    with pytest.raises(CorruptFileError, match=rf"at byte {3 * FRAME}: UBX frame length runs past the end"):
        ubx.read(path, strict=True)


@pytest.mark.parametrize("cut", [1, 2, 5, 6, 50, 99])
def test_truncation_keeps_every_complete_frame(tmp_path: Path, cut: int) -> None:
    path = tmp_path / "gnss.ubx"
    write(path)
    raw = path.read_bytes()
    end = (N - 1) * FRAME + cut
    path.write_bytes(raw[:end])
    result = ubx.read(path)
    assert result.streams["gnss"].num_rows == N - 1
    assert result.report.truncated
    assert result.report.dropped == {"truncated": 1}
    assert result.report.corrupt_ranges == []
    with pytest.raises(TruncatedFileError, match=rf"at byte {(N - 1) * FRAME}: the file ends inside a UBX frame"):
        ubx.read(path, strict=True)


def test_truncated_nmea_sentence(tmp_path: Path) -> None:
    path = tmp_path / "mixed.ubx"
    write(path, nmea_every=N)
    raw = path.read_bytes()
    path.write_bytes(raw[:-10])
    result = ubx.read(path)
    assert result.streams["gnss"].num_rows == N
    assert result.report.truncated
    with pytest.raises(TruncatedFileError, match="the file ends inside a NMEA sentence"):
        ubx.read(path, strict=True)


def test_nmea_is_counted_and_a_bad_nmea_checksum_is_damage(tmp_path: Path) -> None:
    path = tmp_path / "mixed.ubx"
    write(path, nmea_every=5)
    result = ubx.read(path)
    assert result.report.records == {"NAV-PVT": N, "GNGGA": N // 5}
    assert result.report.dropped == {"nmea": N // 5}
    raw = bytearray(path.read_bytes())
    start = raw.index(b"$GNGGA")
    raw[raw.index(b"*", start) - 3] ^= 0x01
    path.write_bytes(bytes(raw))
    damaged = ubx.read(path)
    assert damaged.streams["gnss"].num_rows == N
    assert damaged.report.dropped == {"nmea": N // 5 - 1, "nmea checksum": 1}
    assert damaged.report.corrupt_ranges == [(start, raw.index(b"\n", start) + 1)]
    with pytest.raises(CorruptFileError, match=rf"at byte {start}: NMEA sentence fails its checksum"):
        ubx.read(path, strict=True)


def test_epochs_without_valid_utc_are_dropped(tmp_path: Path) -> None:
    path = tmp_path / "cold.ubx"
    mask = np.ones(N, dtype=bool)
    mask[:4] = False
    stamps, _ = write(path, valid_utc=mask)
    result = ubx.read(path, strict=True)
    assert result.streams["gnss"]["device_ns"].to_pylist() == stamps[4:].tolist()
    assert result.report.dropped == {"no valid UTC": 4}


def test_no_timed_epoch_means_no_clock_and_a_warning(tmp_path: Path) -> None:
    path = tmp_path / "cold.ubx"
    write(path, valid_utc=np.zeros(N, dtype=bool))
    result = ubx.read(path)
    assert result.clock is None
    assert result.streams["gnss"].num_rows == 0
    assert result.streams["gnss"].schema == reader_schema("gnss")
    assert any("clock override" in w and "campaign.toml" in w for w in result.report.warnings)


def test_nav_pvt_of_another_length_is_counted(tmp_path: Path) -> None:
    payload = np.zeros(84, dtype=np.uint8)
    body = np.concatenate([np.array([0x01, 0x07, 84, 0], dtype=np.uint8), payload])
    ck_a, ck_b = ubx.fletcher8(body[None, :])
    frame = bytes([0xB5, 0x62]) + body.tobytes() + bytes([int(ck_a[0]), int(ck_b[0])])
    path = tmp_path / "old.ubx"
    path.write_bytes(frame)
    result = ubx.read(path, strict=True)
    assert result.streams["gnss"].num_rows == 0
    assert result.report.records == {"NAV-PVT": 1}
    assert result.report.dropped == {"NAV-PVT length": 1}


def test_missing_file_is_a_format_error(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match=r"missing.ubx: cannot read the file: No such file or directory \(check"):
        ubx.read(tmp_path / "missing.ubx")


def test_fletcher_matches_the_running_sum_definition() -> None:
    rng = np.random.default_rng(5)
    rows = rng.integers(0, 256, size=(20, 37), dtype=np.uint8)
    ck_a, ck_b = ubx.fletcher8(rows)
    for row, a_got, b_got in zip(rows, ck_a, ck_b, strict=True):
        a = b = 0
        for byte in row.tolist():
            a = (a + byte) & 0xFF
            b = (b + a) & 0xFF
        assert (a_got, b_got) == (a, b)
