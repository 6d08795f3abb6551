from __future__ import annotations

import functools
import operator
from pathlib import Path

import numpy as np
import pytest

from windscope.errors import CorruptFileError, FormatError, ReaderOptionError, TruncatedFileError
from windscope.ingest import common, gill
from windscope.schemas.streams import reader_schema
from windscope.sim.gill_writer import write_windmaster, write_windsonic

T0 = 1_626_890_531_250_000_000
N = 120


def framed(body: str) -> str:
    return f"\x02{body}\x03{functools.reduce(operator.xor, body.encode(), 0):02X}"


def nmea(body: str) -> str:
    return f"${body}*{functools.reduce(operator.xor, body.encode(), 0):02X}"


def stamps(n: int = N, step_ns: int = 250_000_000) -> np.ndarray:
    return T0 + np.arange(n, dtype=np.int64) * step_ns


def sonic(seed: int = 4) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return np.round(rng.uniform(0.5, 25, N), 2), np.round(rng.uniform(0, 359, N))


def test_windsonic_polar_round_trip_with_north_offset(tmp_path: Path) -> None:
    speed, direction = sonic()
    path = tmp_path / "sonic.txt"
    write_windsonic(path, stamps(), speed, direction, np.zeros(N, int))
    result = gill.read(path, north_offset_deg=30.0, strict=True)
    table = result.streams["wind_ref"]
    assert table.schema == reader_schema("wind_ref")
    assert result.report.clean
    assert result.report.records == {"windsonic-polar": N}
    got = table.to_pydict()
    assert got["device_ns"] == got["utc_ns"] == stamps().tolist()
    true_dir = (direction + 30.0) % 360
    np.testing.assert_allclose(got["direction"], true_dir, atol=1e-9)
    np.testing.assert_allclose(got["speed"], speed, atol=1e-12)
    np.testing.assert_allclose(got["wind_e"], -speed * np.sin(np.radians(true_dir)), atol=1e-9)
    np.testing.assert_allclose(got["wind_n"], -speed * np.cos(np.radians(true_dir)), atol=1e-9)
    assert set(got["wind_u"]) == set(got["speed_of_sound"]) == set(got["sonic_temperature"]) == {None}
    assert set(got["status"]) == {0}
    clock = result.clock
    assert clock is not None
    assert (clock.offset_ns, clock.drift_ppm, clock.d0_ns, clock.method) == (0, 0.0, T0, "logger-stamp")
    assert (clock.uncertainty_s, clock.confidence) == (0.005, 0.9)


def test_windsonic_uv_matches_the_polar_reading(tmp_path: Path) -> None:
    speed, direction = sonic()
    polar, uv = tmp_path / "polar.txt", tmp_path / "uv.txt"
    write_windsonic(polar, stamps(), speed, direction, np.zeros(N, int))
    write_windsonic(uv, stamps(), speed, direction, np.zeros(N, int), mode="uv")
    a = gill.read(polar, north_offset_deg=-100.0).streams["wind_ref"].to_pydict()
    b = gill.read(uv, north_offset_deg=-100.0)
    assert b.report.records == {"windsonic-uv": N}
    got = b.streams["wind_ref"].to_pydict()
    for column in ("wind_e", "wind_n", "speed"):
        np.testing.assert_allclose(got[column], a[column], atol=0.01, err_msg=column)
    np.testing.assert_allclose(np.cos(np.radians(np.subtract(got["direction"], a["direction"]))), 1.0, atol=1e-3)


@pytest.mark.parametrize("mode", ["uvw", "polar"])
def test_windmaster_round_trip(tmp_path: Path, mode: str) -> None:
    rng = np.random.default_rng(6)
    u, v, w = np.round(rng.normal(0, 4, (3, N)), 2)
    sos, temp = np.round(rng.uniform(330, 350, N), 2), np.round(rng.uniform(-5, 30, N), 2)
    path = tmp_path / "master.txt"
    write_windmaster(path, stamps(step_ns=50_000_000), u, v, w, sos, temp, np.zeros(N, int), mode=mode)  # type: ignore[arg-type]
    result = gill.read(path, strict=True)
    assert result.report.records == {f"windmaster-{mode}": N}
    got = result.streams["wind_ref"].to_pydict()
    # Polar output keeps whole degrees: up to 0.5 deg of the horizontal speed, plus the 0.01 m/s rounding.
    tolerance = 1e-9 if mode == "uvw" else np.radians(0.5) * np.hypot(u, v) + 0.006
    assert np.all(np.abs(np.subtract(got["wind_n"], u)) <= tolerance)
    assert np.all(np.abs(np.subtract(got["wind_e"], -v)) <= tolerance)
    np.testing.assert_allclose(got["wind_u"], w, atol=1e-9)
    np.testing.assert_allclose(got["speed_of_sound"], sos, atol=1e-9)
    np.testing.assert_allclose(got["sonic_temperature"], temp, atol=1e-9)
    np.testing.assert_allclose(got["speed"], np.hypot(u, v), atol=0.006)


def test_bad_checksums_and_fault_statuses_are_counted_not_rows(tmp_path: Path) -> None:
    speed, direction = sonic()
    status = np.zeros(N, int)
    status[[3, 4]] = 1
    status[10] = 51
    bad = np.zeros(N, bool)
    bad[[7, 8, 9]] = True
    path = tmp_path / "sonic.txt"
    write_windsonic(path, stamps(), speed, direction, status, bad_checksum=bad)
    result = gill.read(path)
    assert result.report.dropped == {"checksum": 3, "status 01": 2, "status 51": 1}
    assert result.streams["wind_ref"].num_rows == N - 6
    with pytest.raises(CorruptFileError, match=r"sonic.txt line 8: the sentence checksum does not match"):
        gill.read(path, strict=True)


def test_status_is_not_damage_in_strict_mode(tmp_path: Path) -> None:
    path = tmp_path / "sonic.txt"
    write_windsonic(path, stamps(3), [1.0, 2.0, 3.0], [1.0, 2.0, 3.0], ["00", "0B", "00"])
    result = gill.read(path, strict=True)
    assert result.report.dropped == {"status 0B": 1}


def test_malformed_and_truncated_lines(tmp_path: Path) -> None:
    speed, direction = sonic()
    path = tmp_path / "sonic.txt"
    write_windsonic(path, stamps(), speed, direction, np.zeros(N, int))
    lines = path.read_bytes().split(b"\r\n")[:-1]
    lines.insert(5, b"2021-07-21T18:02:12.500Z garbage from a reconnect")
    lines.insert(9, b"2021-07-21T18:02:13.500Z " + framed("Q,12,34,56,78,").encode())
    damaged = b"\r\n".join(lines) + b"\r\n\r\n" + lines[-1][:30]
    path.write_bytes(damaged)
    result = gill.read(path)
    assert result.report.dropped == {"malformed": 2, "truncated": 1}
    assert result.report.truncated
    assert result.streams["wind_ref"].num_rows == N
    with pytest.raises(FormatError, match=r"sonic.txt line 6: the line is not a Gill sentence of this file's layout"):
        gill.read(path, strict=True)
    path.write_bytes(b"\r\n".join(lines[:5] + lines[6:9] + lines[10:]) + b"\r\n" + lines[-1][:30])
    with pytest.raises(TruncatedFileError, match=rf"line {N + 1}: the last line is cut off"):
        gill.read(path, strict=True)


def test_stamp_variants_are_accepted(tmp_path: Path) -> None:
    body = framed("Q,229,002.74,M,00,")
    path = tmp_path / "stamps.txt"
    path.write_text(
        f"2021-07-21T18:02:11.250Z {body}\r\n"
        f"2021-07-21 18:02:11.5\t{body}\r\n"
        f"2021-07-21T18:02:11.750123456789,{body}\r\n"
        f"2021-07-21T18:02:12Z {body}\n",
        encoding="latin-1",
    )
    result = gill.read(path, strict=True)
    assert result.streams["wind_ref"]["device_ns"].to_pylist() == [
        T0,
        T0 + 250_000_000,
        T0 + 500_123_456,
        T0 + 750_000_000,
    ]


def test_impossible_stamp_is_malformed(tmp_path: Path) -> None:
    body = framed("Q,229,002.74,M,00,")
    path = tmp_path / "stamps.txt"
    path.write_text(f"2021-07-21T18:02:11Z {body}\n2021-13-21T18:02:11Z {body}\n", encoding="latin-1")
    assert gill.read(path).report.dropped == {"malformed": 1}
    with pytest.raises(FormatError, match=r"line 2: the time stamp is not in a form windscope reads: '2021-13-21T18"):
        gill.read(path, strict=True)


@pytest.mark.parametrize(
    ("stamp", "utc"),
    [
        ("2021-07-21T18:02:11.25Z", "2021-07-21T18:02:11.250"),
        ("2021-07-21T18:02:11.250000+00:00", "2021-07-21T18:02:11.250"),  # datetime.isoformat()
        ("2021-07-21 20:02:11.25+02:00", "2021-07-21T18:02:11.250"),
        ("2021-07-21T13:02:11.25-0500", "2021-07-21T18:02:11.250"),
        ("2021-07-21T13:02:11.25-05", "2021-07-21T18:02:11.250"),
        ("2021-07-22T01:02:11.25+07:00", "2021-07-21T18:02:11.250"),  # the offset moves the date back
        ("2021-07-20T23:02:11.25-19", None),  # no offset of 19 h exists: malformed
        ("2021-07-21 18:02:11.250000000001", "2021-07-21T18:02:11.250"),
        ("1626890531.25", "2021-07-21T18:02:11.250"),
    ],
)
def test_each_stamp_form_in_a_gill_line(tmp_path: Path, stamp: str, utc: str | None) -> None:
    body = framed("Q,229,002.74,M,00,")
    path = tmp_path / "stamps.txt"
    path.write_text(f"2021-07-21T18:02:11Z {body}\r\n{stamp} {body}\r\n", encoding="latin-1")
    result = gill.read(path)
    stamps = result.streams["wind_ref"]["device_ns"].to_numpy()
    if utc is None:
        assert result.report.dropped == {"malformed": 1} and stamps.size == 1
    else:
        assert stamps[1] == np.datetime64(utc, "ns").astype(np.int64) == result.streams["wind_ref"]["utc_ns"][1].as_py()


def test_stamps_without_an_offset_take_the_campaign_zone(tmp_path: Path) -> None:
    body = framed("Q,229,002.74,M,00,")
    path = tmp_path / "local.txt"
    path.write_text(f"2021-07-21 20:02:11.25 {body}\n2021-07-21T20:02:11.5Z {body}\n", encoding="latin-1")
    berlin = gill.read(path, timezone="Europe/Berlin").streams["wind_ref"]["device_ns"].to_pylist()
    assert berlin == [T0, T0 + 7_200_000_000_000 + 250_000_000]  # summer time +02:00; Z stays UTC
    assert gill.read(path).streams["wind_ref"]["device_ns"].to_pylist()[0] == T0 + 7_200_000_000_000
    with pytest.raises(ReaderOptionError, match=r"local\.txt: option timezone of the gill reader: unknown time zone"):
        gill.read(path, timezone="Europe/Atlantis")


def test_stamps_in_a_form_not_understood_quote_the_line_and_name_the_forms(tmp_path: Path) -> None:
    body = framed("Q,229,002.74,M,00,")
    path = tmp_path / "us.txt"
    path.write_text(f"07/21/2021 18:02:11 {body}\n07/21/2021 18:02:12 {body}\n", encoding="latin-1")
    message = (
        r"us\.txt line 1: the time stamp is not in a form windscope reads: '07/21/2021 18:02:11 \\x02Q,229.*' "
        r"\(accepted: ISO 8601 such as 2025-08-12T12:00:00\.003Z, .* or Unix seconds such as 1754999999\.25\)"
    )
    for strict in (False, True):
        with pytest.raises(FormatError, match=message):
            gill.read(path, strict=strict)
    # With a rate the lines are read as an unstamped log would be, and the unreadable stamps count as damage.
    assert gill.read(path, rate_hz=1.0).report.dropped == {"malformed": 2}


def test_unstamped_log_needs_a_rate(tmp_path: Path) -> None:
    speed, direction = sonic()
    path = tmp_path / "bare.txt"
    write_windsonic(path, stamps(), speed, direction, np.zeros(N, int), stamp_prefix=False)
    with pytest.raises(FormatError, match=r"bare.txt line 1: the lines carry no time stamps.*pass rate_hz="):
        gill.read(path)
    result = gill.read(path, rate_hz=4.0)
    assert result.clock is None
    assert any("clock override" in w for w in result.report.warnings)
    got = result.streams["wind_ref"].to_pydict()
    assert got["device_ns"] == got["utc_ns"] == (np.arange(N) * 250_000_000).tolist()


def test_nmea_mwv_and_unit_conversion(tmp_path: Path) -> None:
    path = tmp_path / "mwv.txt"
    path.write_text(
        "\n".join(
            [
                f"2021-07-21T18:02:11.250Z {nmea('IIMWV,120,R,002.10,M,A')}",
                f"2021-07-21T18:02:11.500Z {nmea('IIMWV,090,R,010.00,N,A')}",
                f"2021-07-21T18:02:11.750Z {nmea('IIMWV,090,T,036.00,K,A')}",
                f"2021-07-21T18:02:12.000Z {nmea('IIMWV,090,R,001.00,M,V')}",
            ]
        )
        + "\n"
    )
    result = gill.read(path, north_offset_deg=90.0)
    assert result.report.records == {"windsonic-nmea": 4}
    assert result.report.dropped == {"status V": 1}
    got = result.streams["wind_ref"].to_pydict()
    np.testing.assert_allclose(got["speed"], [2.1, 10 * 1852 / 3600, 10.0])
    np.testing.assert_allclose(got["direction"], [210.0, 180.0, 90.0])
    np.testing.assert_allclose(got["wind_n"], [2.1 * np.cos(np.radians(30)), 10 * 1852 / 3600, 0.0], atol=1e-9)
    np.testing.assert_allclose(got["wind_e"], [2.1 * np.sin(np.radians(30)), 0.0, -10.0], atol=1e-9)


def test_calm_polar_sample_has_no_direction(tmp_path: Path) -> None:
    path = tmp_path / "calm.txt"
    write_windsonic(path, stamps(2), [0.01, 1.0], [np.nan, 0.0], [0, 0])
    got = gill.read(path, strict=True).streams["wind_ref"].to_pydict()
    assert got["direction"] == [None, 0.0]
    assert got["wind_e"][0] == got["wind_n"][0] == 0.0
    assert got["speed"] == [0.01, 1.0]


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match=r"nope.txt: cannot read the file: No such file or directory"):
        gill.read(tmp_path / "nope.txt")


def test_a_long_file_keeps_every_line(tmp_path: Path) -> None:
    n = 100_000
    rng = np.random.default_rng(1)
    path = tmp_path / "day.txt"
    write_windsonic(path, stamps(n), rng.uniform(0, 20, n), rng.uniform(0, 359, n), np.zeros(n, int))
    table = gill.read(path, strict=True).streams["wind_ref"]
    assert table.num_rows == n and np.array_equal(table["device_ns"].to_numpy(), stamps(n))


def _read_in_blocks(path: Path, block_bytes: int, monkeypatch: pytest.MonkeyPatch, **options: object) -> object:
    with monkeypatch.context() as patch:
        patch.setattr(gill, "line_blocks", functools.partial(common.line_blocks, block_bytes=block_bytes))
        try:
            result = gill.read(path, **options)  # type: ignore[arg-type]
        except FormatError as err:
            return str(err)
    return result.streams["wind_ref"], result.report.to_dict(), result.clock


@pytest.mark.parametrize("cut", [0, 1, 12])
def test_blocks_of_any_size_read_the_same(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, cut: int) -> None:
    # Damage of every kind spread over many blocks: the file-wide facts (stamped, the layout) and the first damaged
    # line must come out as from one block.
    path = tmp_path / "sonic.txt"
    speed, direction = sonic()
    status = np.where(np.arange(N) % 17 == 5, 1, 0)
    write_windsonic(path, stamps(), speed, direction, status, bad_checksum=np.arange(N) % 13 == 7)
    lines = path.read_bytes().split(b"\n")
    lines[3] = b"2021-07-21T18:02:11.999Z garbage"
    lines[40] = b"   "
    lines[41] = b"\xff\xfe not ascii"
    lines[77] = b"2021-13-21T18:02:11Z " + lines[77].split(b" ", 1)[1]  # a sentence behind an impossible stamp
    data = b"\n".join(lines)
    # cut 1: the last line has lost only its newline and stays whole; cut 12: it has lost its end.
    path.write_bytes(data[: len(data) - cut])
    for options in ({}, {"strict": True}):
        expected = _read_in_blocks(path, 1 << 20, monkeypatch, **options)
        for block_bytes in (1, 7, 64, 1000):
            got = _read_in_blocks(path, block_bytes, monkeypatch, **options)
            if isinstance(expected, str):
                assert got == expected, block_bytes
            else:
                assert isinstance(got, tuple) and got[0].equals(expected[0]) and got[1:] == expected[1:], block_bytes
    table, report, _ = _read_in_blocks(path, 1 << 20, monkeypatch)  # type: ignore[misc]
    assert report["dropped"]["malformed"] == 3 and report["truncated"] == (cut == 12)
    assert table.num_rows == N - 1 - sum(report["dropped"].values())  # the blank line holds no record
