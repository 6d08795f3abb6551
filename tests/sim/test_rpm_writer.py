from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from windscope.errors import SimulationError
from windscope.ingest import rpmlog
from windscope.sim.rpm_writer import write_rpm_log


def test_file_layout_and_rpm_quantisation(tmp_path: Path) -> None:
    path = tmp_path / "rpm.csv"
    write_rpm_log(path, 1_626_890_531, np.array([250, 500]), np.array([[0, 0, 0, 0], [396, 1, 2, 21]]))
    assert path.read_text().splitlines() == [
        "# windscope rotor-speed logger",
        "# rtc_start: 2021-07-21 18:02:11",
        "# window_ms: 250",
        "# pulses_per_rev: 21",
        "millis,rpm_1,rpm_2,rpm_3,rpm_4",
        "250,0.00,0.00,0.00,0.00",
        "500,4525.71,11.43,22.86,240.00",
    ]


def test_window_and_pulses_change_the_scale(tmp_path: Path) -> None:
    path = tmp_path / "rpm.csv"
    write_rpm_log(path, 0, np.array([100]), np.array([[7, 1]]), window_ms=100, pulses_per_rev=14)
    lines = path.read_text().splitlines()
    assert lines[1:5] == [
        "# rtc_start: 1970-01-01 00:00:00",
        "# window_ms: 100",
        "# pulses_per_rev: 14",
        "millis,rpm_1,rpm_2",
    ]
    assert lines[5] == "100,300.00,42.86"


def test_input_errors(tmp_path: Path) -> None:
    path = tmp_path / "rpm.csv"
    with pytest.raises(SimulationError, match=r"edge_counts has shape \(3,\), expected \(2, rotors\)"):
        write_rpm_log(path, 0, np.array([1, 2]), np.array([1, 2, 3]))
    with pytest.raises(SimulationError, match="edge counts cannot be negative"):
        write_rpm_log(path, 0, np.array([1]), np.array([[-1]]))
    with pytest.raises(SimulationError, match="9 rotors, the rotors stream holds 8"):
        write_rpm_log(path, 0, np.array([1]), np.zeros((1, 9), dtype=int))
    with pytest.raises(SimulationError, match="window_ms and pulses_per_rev must be positive"):
        write_rpm_log(path, 0, np.array([1]), np.array([[1]]), window_ms=0)
    assert not list(tmp_path.iterdir())


def test_a_log_without_rows_is_its_header_and_reads_back_empty(tmp_path: Path) -> None:
    path = tmp_path / "rpm.csv"
    write_rpm_log(path, 1_626_890_531, np.zeros(0, dtype=np.int64), np.zeros((0, 4), dtype=np.int64))
    assert path.read_text().splitlines()[-1] == "millis,rpm_1,rpm_2,rpm_3,rpm_4"
    result = rpmlog.read(path, strict=True)
    assert result.streams["rotors"].num_rows == 0
