from __future__ import annotations

import functools
import operator
import re
import time
from pathlib import Path

import numpy as np
import pytest

from windscope.errors import SimulationError
from windscope.sim.gill_writer import checksum_hex, write_windmaster, write_windsonic

T0 = 1_626_890_531_250_000_000
LINE = re.compile(rb"^(\S+) \x02([^\x03]*)\x03([0-9A-F]{2})\r$")


def xor(body: bytes) -> int:
    return functools.reduce(operator.xor, body, 0)


def split(path: Path) -> list[tuple[bytes, bytes, int]]:
    raw = path.read_bytes()
    assert raw.endswith(b"\r\n")
    out = []
    for line in raw.split(b"\n")[:-1]:
        match = LINE.match(line)
        assert match, line
        out.append((match.group(1), match.group(2), int(match.group(3), 16)))
    return out


def test_checksums_match_the_manuals_examples() -> None:
    bodies = np.array(["Q,229,002.74,M,00,", "Q,349,000.05,M,00,", "Q,+000.05,+000.00,M,00,"])
    assert checksum_hex(bodies).tolist() == ["16", "15", "35"]


def test_every_checksum_is_right_except_the_ones_marked_bad(tmp_path: Path) -> None:
    n = 200
    rng = np.random.default_rng(3)
    bad = rng.random(n) < 0.1
    path = tmp_path / "sonic.txt"
    write_windsonic(
        path,
        T0 + np.arange(n) * 250_000_000,
        rng.uniform(0, 30, n),
        rng.uniform(0, 360, n),
        np.zeros(n, int),
        bad_checksum=bad,
    )
    lines = split(path)
    wrong = np.array([xor(body) != stated for _, body, stated in lines])
    np.testing.assert_array_equal(wrong, bad)


def test_windsonic_polar_fields_and_stamps(tmp_path: Path) -> None:
    stamps = T0 + np.array([0, 250_000_000, 500_400_000])
    path = tmp_path / "sonic.txt"
    write_windsonic(path, stamps, [2.744, 0.004, 12.5], [229.4, np.nan, 359.6], [0, 1, 51])
    lines = split(path)
    assert [stamp for stamp, _, _ in lines] == [
        b"2021-07-21T18:02:11.250Z",
        b"2021-07-21T18:02:11.500Z",
        b"2021-07-21T18:02:11.750Z",
    ]
    assert [body for _, body, _ in lines] == [b"Q,229,002.74,M,00,", b"Q,,000.00,M,01,", b"Q,000,012.50,M,51,"]


def test_windsonic_uv_follows_the_project_sign_convention(tmp_path: Path) -> None:
    path = tmp_path / "uv.txt"
    # Wind from the north mark blows toward the south: U < 0; wind from the east blows west: V > 0.
    write_windsonic(path, T0 + np.arange(2), [3.0, 2.0], [0.0, 90.0], ["00", "00"], mode="uv", unit_id="A")
    assert [body for _, body, _ in split(path)] == [b"A,-003.00,+000.00,M,00,", b"A,+000.00,+002.00,M,00,"]


def test_windmaster_layouts(tmp_path: Path) -> None:
    stamps = T0 + np.arange(2) * 50_000_000
    args = (stamps, [1.0, 0.0], [-1.0, 0.0], [0.25, -0.031], [340.12, 341.0], [21.5, -3.25], [0, 11])
    uvw, polar = tmp_path / "uvw.txt", tmp_path / "polar.txt"
    write_windmaster(uvw, *args)
    write_windmaster(polar, *args, mode="polar")
    assert [body for _, body, _ in split(uvw)] == [
        b"Q,+001.00,-001.00,+000.25,M,+340.12,+021.50,00,",
        b"Q,+000.00,+000.00,-000.03,M,+341.00,-003.25,11,",
    ]
    # U = 1 (toward north), V = -1 (toward east): the air moves north-east, so it comes from 225 deg.
    assert [body for _, body, _ in split(polar)] == [
        b"Q,225,001.41,+000.25,M,+340.12,+021.50,00,",
        b"Q,,000.00,-000.03,M,+341.00,-003.25,11,",
    ]


def test_without_stamp_prefix(tmp_path: Path) -> None:
    path = tmp_path / "bare.txt"
    write_windsonic(path, T0 + np.arange(1), [1.0], [10.0], [0], stamp_prefix=False)
    assert (
        path.read_bytes()
        == b"\x02Q,010,001.00,M,00,\x03" + checksum_hex(np.array(["Q,010,001.00,M,00,"]))[0].encode() + b"\r\n"
    )


def test_a_36k_line_file_is_fast(tmp_path: Path) -> None:
    n = 36_000
    rng = np.random.default_rng(0)
    started = time.perf_counter()
    write_windmaster(
        tmp_path / "day.txt",
        T0 + np.arange(n) * 50_000_000,
        *rng.normal(0, 3, (3, n)),
        np.full(n, 340.0),
        np.full(n, 20.0),
        np.zeros(n, int),
    )
    assert time.perf_counter() - started < 1.0
    assert (tmp_path / "day.txt").read_bytes().count(b"\n") == n


def test_value_too_wide_for_its_field(tmp_path: Path) -> None:
    with pytest.raises(SimulationError, match=r"'speed' value 1000\.0 at line 2 does not fit the field \(999\.99"):
        write_windsonic(tmp_path / "x.txt", T0 + np.arange(2), [1.0, 1000.0], [0.0, 0.0], [0, 0])
    with pytest.raises(SimulationError, match=r"'w' value -1234\.5 at line 1 does not fit the field \(\+999\.99"):
        write_windmaster(tmp_path / "x.txt", T0 + np.arange(1), [0.0], [0.0], [-1234.5], [340.0], [20.0], [0])
    assert not list(tmp_path.iterdir())


def test_shape_mode_and_status_are_checked(tmp_path: Path) -> None:
    stamps = T0 + np.arange(2)
    with pytest.raises(SimulationError, match=r"'speed' has shape \(3,\), expected \(2,\) like stamps_ns"):
        write_windsonic(tmp_path / "x.txt", stamps, [1.0, 2.0, 3.0], [0.0, 0.0], [0, 0])
    with pytest.raises(SimulationError, match="mode must be 'polar' or 'uv', got 'xyz'"):
        write_windsonic(tmp_path / "x.txt", stamps, [1.0, 2.0], [0.0, 0.0], [0, 0], mode="xyz")  # type: ignore[arg-type]
    with pytest.raises(SimulationError, match="mode must be 'uvw' or 'polar', got 'uv'"):
        write_windmaster(tmp_path / "x.txt", stamps, *np.zeros((5, 2)), [0, 0], mode="uv")  # type: ignore[arg-type]
    with pytest.raises(SimulationError, match="every status must be two characters"):
        write_windsonic(tmp_path / "x.txt", stamps, [1.0, 2.0], [0.0, 0.0], [0, 100])
    with pytest.raises(SimulationError, match=r"'status' has shape \(1,\), expected \(2,\)"):
        write_windsonic(tmp_path / "x.txt", stamps, [1.0, 2.0], [0.0, 0.0], [0])
    with pytest.raises(SimulationError, match=r"'bad_checksum' has shape \(3,\), expected \(2,\)"):
        write_windsonic(tmp_path / "x.txt", stamps, [1.0, 2.0], [0.0, 0.0], [0, 0], bad_checksum=[True] * 3)
