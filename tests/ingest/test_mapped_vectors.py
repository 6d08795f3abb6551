"""Mapped CSV with vector cells: lists, nested lists, quaternions and rotation matrices in one cell each.

The CSV is shaped like the public learning-for-control wind-tunnel datasets: positions and velocities as
``"[x, y, z]"``, the attitude both as a 4-element quaternion and as a nested 3x3 list, rotor commands as a 4-element
list, and the time in seconds since the start of the run.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from windscope.errors import FormatError, ManifestError
from windscope.ingest import mapped
from windscope.physics import enu_flu_euler_from_ned_frd, rotation_matrix

START_NS = 1_714_564_800_000_000_000  # 2024-05-01T12:00:00Z
RATE_HZ = 50


def quaternion(roll: npt.ArrayLike, pitch: npt.ArrayLike, yaw: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """w, x, y, z of the Z-Y-X rotation ``Rz(yaw) Ry(pitch) Rx(roll)`` (the ``R`` of physics.rotation_matrix)."""
    r, p, y = (np.asarray(a, dtype=np.float64) / 2 for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def _cell(values: npt.ArrayLike) -> str:
    """A vector cell as the datasets write it (Python's list repr, quoted for the CSV)."""
    return '"' + repr(np.asarray(values).tolist()) + '"'


def _dataset(folder: Path, rows: int = 25, seed: int = 3) -> dict[str, npt.NDArray[np.float64]]:
    """A wind-tunnel style CSV and the values it was written from."""
    rng = np.random.default_rng(seed)
    truth = {
        "t": np.arange(rows) / RATE_HZ,
        "p": rng.normal(0.0, 2.0, (rows, 3)),
        "v": rng.normal(0.0, 1.0, (rows, 3)),
        "roll": rng.uniform(-0.6, 0.6, rows),
        "pitch": rng.uniform(-0.6, 0.6, rows),
        "yaw": rng.uniform(-3.0, 3.0, rows),
        "rpm": rng.uniform(3000.0, 9000.0, (rows, 4)),
    }
    q = quaternion(truth["roll"], truth["pitch"], truth["yaw"])
    matrices = rotation_matrix(truth["roll"], truth["pitch"], truth["yaw"])
    lines = ["t,p,v,q,R,rotor_cmd"]
    for k in range(rows):
        cells = [truth["p"][k], truth["v"][k], q[k], matrices[k], truth["rpm"][k]]
        lines.append(f"{float(truth['t'][k])!r}," + ",".join(_cell(c) for c in cells))
    (folder / "flight.csv").write_text("\n".join(lines) + "\n")
    return truth


_TIME = '[time]\ncolumn = "t"\nformat = "elapsed_s"\nstart = "2024-05-01T12:00:00Z"\n'


def _mapping(folder: Path, name: str, stream: str, columns: str, extra: str = "") -> Path:
    path = folder / f"{name}.toml"
    path.write_text(f'file = "flight.csv"\nstream = "{stream}"\n{_TIME}{extra}[columns]\n{columns}')
    return path


def test_a_learning_dataset_csv_maps_in_a_few_lines(tmp_path: Path) -> None:
    truth = _dataset(tmp_path)
    position = _mapping(
        tmp_path,
        "position",
        "position",
        "".join(
            f'{kind}_{axis} = {{ column = "{column}", index = {i} }}\n'
            for kind, column in (("pos", "p"), ("vel", "v"))
            for i, axis in enumerate("enu")
        ),
    )
    table = mapped.read(position, strict=True).streams["position"]
    assert table["device_ns"].to_pylist() == [START_NS + k * 20_000_000 for k in range(len(truth["t"]))]
    for axis, name in enumerate("enu"):
        assert np.array_equal(table[f"pos_{name}"].to_numpy(), truth["p"][:, axis])  # repr round-trips exactly
        assert np.array_equal(table[f"vel_{name}"].to_numpy(), truth["v"][:, axis])

    rotors = _mapping(
        tmp_path,
        "rotors",
        "rotors",
        "".join(f'rpm_{i + 1} = {{ column = "rotor_cmd", index = {i} }}\n' for i in range(4)),
    )
    rpm = mapped.read(rotors, strict=True).streams["rotors"]
    assert np.array_equal(np.column_stack([rpm[f"rpm_{i}"].to_numpy() for i in range(1, 5)]), truth["rpm"])

    from_quaternion = mapped.read(_mapping(tmp_path, "att_q", "attitude", 'quaternion = { column = "q" }\n'))
    from_matrix = mapped.read(_mapping(tmp_path, "att_r", "attitude", 'rotation_matrix = { column = "R" }\n'))
    for result in (from_quaternion, from_matrix):
        attitude = result.streams["attitude"]
        assert result.report.clean and attitude.num_rows == len(truth["t"])
        for name in ("roll", "pitch", "yaw"):
            np.testing.assert_allclose(attitude[name].to_numpy(), truth[name], atol=1e-12)


def test_a_nested_index_picks_row_and_column(tmp_path: Path) -> None:
    truth = _dataset(tmp_path, rows=5)
    path = _mapping(
        tmp_path,
        "pos",
        "position",
        'pos_e = { column = "R", index = [0, 2] }\npos_n = { value = 0 }\npos_u = { column = "R", index = [2, 1] }\n',
    )
    table = mapped.read(path, strict=True).streams["position"]
    matrices = rotation_matrix(truth["roll"], truth["pitch"], truth["yaw"])
    assert np.array_equal(table["pos_e"].to_numpy(), matrices[:, 0, 2])
    assert np.array_equal(table["pos_u"].to_numpy(), matrices[:, 2, 1])


def _attitude_csv(folder: Path, cells: list[str]) -> None:
    (folder / "flight.csv").write_text("t,q\n" + "".join(f'{k * 0.1:.1f},"{cell}"\n' for k, cell in enumerate(cells)))


@pytest.mark.parametrize(
    ("order", "cell"),
    [
        ("wxyz", f"[{math.cos(math.pi / 4)}, 0, 0, {math.sin(math.pi / 4)}]"),
        ("xyzw", f"[0, 0, {math.sin(math.pi / 4)}, {math.cos(math.pi / 4)}]"),
    ],
)
def test_quaternion_orders_on_a_known_rotation(tmp_path: Path, order: str, cell: str) -> None:
    # A quarter turn about z, counter-clockwise seen from above: an ENU yaw of +90 degrees, a NED heading of +90.
    _attitude_csv(tmp_path, [cell, "[2, 0, 0, 0]" if order == "wxyz" else "[0, 0, 0, 2]"])
    enu = mapped.read(_mapping(tmp_path, "a", "attitude", f'quaternion = {{ column = "q", order = "{order}" }}\n'))
    row, identity = enu.streams["attitude"].to_pylist()
    assert (row["roll"], row["pitch"], row["yaw"]) == pytest.approx((0.0, 0.0, math.pi / 2))
    assert (identity["roll"], identity["pitch"], identity["yaw"]) == pytest.approx((0.0, 0.0, 0.0))  # not normalised
    ned = '[frame]\nglobal = "NED"\nbody = "FRD"\n'
    heading_east, heading_north = (
        mapped.read(_mapping(tmp_path, "b", "attitude", f'quaternion = {{ column = "q", order = "{order}" }}\n', ned))
        .streams["attitude"]
        .to_pylist()
    )
    assert heading_east["yaw"] == pytest.approx(0.0, abs=1e-12)  # facing east is ENU yaw 0
    assert heading_north["yaw"] == pytest.approx(math.pi / 2)


def test_ned_frd_quaternions_and_matrices_agree_with_the_euler_conversion(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    roll, pitch, heading = rng.uniform(-0.7, 0.7, 12), rng.uniform(-0.7, 0.7, 12), rng.uniform(-3.1, 3.1, 12)
    # In NED/FRD the Z-Y-X rotation has the same form: R = Rz(heading) Ry(pitch) Rx(roll).
    q, matrices = quaternion(roll, pitch, heading), rotation_matrix(roll, pitch, heading)
    lines = ["t,q,R"] + [f"{k},{_cell(q[k])},{_cell(matrices[k])}" for k in range(12)]
    (tmp_path / "flight.csv").write_text("\n".join(lines) + "\n")
    ned = '[frame]\nglobal = "NED"\nbody = "FRD"\n'
    expected = enu_flu_euler_from_ned_frd(roll, pitch, heading)
    for columns in ('quaternion = { column = "q" }\n', 'rotation_matrix = { column = "R" }\n'):
        table = mapped.read(_mapping(tmp_path, "a", "attitude", columns, ned), strict=True).streams["attitude"]
        for name, angle in zip(("roll", "pitch", "yaw"), expected, strict=True):
            np.testing.assert_allclose(table[name].to_numpy(), angle, atol=1e-12)


def test_bad_cells_are_counted_and_strict_names_file_line_column_and_cell(tmp_path: Path) -> None:
    _attitude_csv(tmp_path, ["[1, 0, 0, 0]", "[1.0, 0.0, 0.0]", "[1, 0, x, 0]", "[[1, 0], [0, 0]]", "", "[1,0,0,0]"])
    path = _mapping(tmp_path, "a", "attitude", 'quaternion = { column = "q" }\n')
    result = mapped.read(path)
    assert result.streams["attitude"].num_rows == 2
    assert result.report.dropped == {"bad value in q": 4}
    message = (
        r"flight\.csv line 3: bad value in column 'q': '\[1\.0, 0\.0, 0\.0\]' is not a list of 4 numbers "
        r"\(a quaternion\) \(fix the row, or read without strict to drop it; check how a\.toml maps the column"
    )
    with pytest.raises(FormatError, match=message):
        mapped.read(path, strict=True)


def test_a_column_whose_every_cell_is_of_the_wrong_shape_fails_the_read(tmp_path: Path) -> None:
    _dataset(tmp_path, rows=4)
    path = _mapping(tmp_path, "a", "attitude", 'quaternion = { column = "p" }\n')  # positions, 3 numbers
    with pytest.raises(
        FormatError,
        match=r"flight\.csv line 2: bad value in column 'p': .* is not a list of 4 numbers "
        r"\(a quaternion\) \(not one cell of the column can be read; check how a\.toml maps",
    ):
        mapped.read(path)
    path = _mapping(
        tmp_path, "b", "position", 'pos_e = { column = "p", index = 3 }\npos_n = { value = 0 }\npos_u = { value = 0 }\n'
    )
    with pytest.raises(FormatError, match=r"'p': .* is not a list of numbers with an element at index 3"):
        mapped.read(path)
    path = _mapping(
        tmp_path,
        "c",
        "position",
        'pos_e = { column = "p", index = [0, 1] }\npos_n = { value = 0 }\npos_u = { value = 0 }\n',
    )
    with pytest.raises(FormatError, match=r"is not a list of lists of numbers with an element at index \[0, 1\]"):
        mapped.read(path)


def test_elapsed_time_with_a_toml_date_time_start_and_a_zone(tmp_path: Path) -> None:
    (tmp_path / "flight.csv").write_text("t,v\n0,[1]\n0.25,[2]\n1.000000001,[3]\n")
    (tmp_path / "a.toml").write_text(
        'file = "flight.csv"\nstream = "position"\n[time]\ncolumn = "t"\nformat = "elapsed_s"\n'
        'start = 2024-05-01T14:00:00\ntimezone = "+02:00"\n'
        '[columns]\npos_e = { column = "v", index = 0 }\npos_n = { value = 0 }\npos_u = { value = 0 }\n'
    )
    table = mapped.read(tmp_path / "a.toml", strict=True).streams["position"]
    assert table["device_ns"].to_pylist() == [START_NS, START_NS + 250_000_000, START_NS + 1_000_000_001]
    assert table["pos_e"].to_pylist() == [1.0, 2.0, 3.0]


@pytest.mark.parametrize(
    ("columns", "time", "message"),
    [
        ("pos_e = { value = 1, index = 0 }\n", _TIME, r"key 'columns.pos_e.index': an index picks an element"),
        ('pos_e = { column = "p", index = -1 }\n', _TIME, r"key 'columns.pos_e.index': -1 is not an element index"),
        ('pos_e = { column = "p", index = [0, 1, 2] }\n', _TIME, r"\[0, 1, 2\] is not an element index"),
        ('quaternion = { column = "q" }\n', _TIME, r"key 'columns.quaternion': a quaternion gives the attitude stream"),
        (
            'pos_e = "p"\n',
            '[time]\ncolumn = "t"\nformat = "elapsed_s"\n',
            r"key 'time.start': format 'elapsed_s' counts",
        ),
        ('pos_e = "p"\n', _TIME.replace("elapsed_s", "unix_s"), r"key 'time.start': a start is only used with"),
        ('pos_e = "p"\n', _TIME.replace("2024-05-01T12:00:00Z", "noon"), r"key 'time.start': 'noon' is not a date"),
    ],
)
def test_mapping_errors_of_vector_cells_and_elapsed_time(tmp_path: Path, columns: str, time: str, message: str) -> None:
    _dataset(tmp_path, rows=2)
    path = tmp_path / "m.toml"
    path.write_text(
        f'file = "flight.csv"\nstream = "position"\n{time}[columns]\n{columns}pos_n = {{ value = 0 }}\n'
        "pos_u = { value = 0 }\n"
    )
    with pytest.raises(ManifestError, match=message):
        mapped.read(path)


@pytest.mark.parametrize(
    ("columns", "message"),
    [
        ('quaternion = { column = "q", order = "zyxw" }\n', r"key 'columns.quaternion.order': 'zyxw' is not one of"),
        ('quaternion = "q"\nroll = "t"\n', r"key 'columns.quaternion': map either it or roll, not both"),
        ('quaternion = "q"\nrotation_matrix = "R"\n', r"key 'columns.rotation_matrix': the attitude is already given"),
        ('rotation_matrix = { column = "R", order = "wxyz" }\n', r"unknown keys \['order'\]"),
        ('quaternion = { order = "wxyz" }\n', r"key 'columns.quaternion': give the column that holds it"),
    ],
)
def test_attitude_mapping_errors(tmp_path: Path, columns: str, message: str) -> None:
    _dataset(tmp_path, rows=2)
    with pytest.raises(ManifestError, match=message):
        mapped.read(_mapping(tmp_path, "a", "attitude", columns))


_NUMBERS = st.floats(allow_nan=False, allow_infinity=False, width=64)
_SPACE = st.sampled_from(["", " ", "  ", "\t"])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    rows=st.lists(st.tuples(st.lists(_NUMBERS, min_size=4, max_size=4), _SPACE, _SPACE), min_size=1, max_size=12),
    garbage=st.lists(st.text(alphabet="[]0123456789.,-e x", max_size=14), max_size=6),
)
def test_vector_cells_fuzz(tmp_path: Path, rows: list[tuple[list[float], str, str]], garbage: list[str]) -> None:
    # Well-formed cells with any spacing read back exactly; anything else is a counted bad row, never a crash.
    lines = ["t,v"]
    for k, (values, inner, outer) in enumerate(rows):
        cell = outer + "[" + inner + ("," + inner).join(repr(x) for x in values) + inner + "]" + outer
        lines.append(f'{k},"{cell}"')
    lines += [f'{len(rows) + k},"{cell}"' for k, cell in enumerate(garbage)]
    (tmp_path / "flight.csv").write_text("\n".join(lines) + "\n")
    columns = "".join(
        f'{name} = {{ column = "v", index = {i} }}\n' for i, name in enumerate(("pos_e", "pos_n", "pos_u"))
    )
    result = mapped.read(_mapping(tmp_path, "fuzz", "position", columns))
    table = result.streams["position"].to_pylist()
    kept_values = [[row["pos_e"], row["pos_n"], row["pos_u"]] for row in table[: len(rows)]]
    assert kept_values == [values[:3] for values, _, _ in rows]
    assert result.report.records == {"csv row": len(rows) + len(garbage)}
    assert len(table) + sum(result.report.dropped.values()) == len(rows) + len(garbage)
