"""The ULog reader's values against pyulog's, field by field, on the real PX4 sample log.

Each canonical column is rebuilt here from pyulog's own arrays with the documented conversion (FRD to FLU: y and z
negated; NED/FRD Euler angles to ENU/FLU: roll kept, pitch negated, yaw = pi/2 - heading; stamps in ns) and
compared with the reader's column, row for row.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from pyulog import ULog

from windscope.ingest import ulog
from windscope.ingest.report import ReadResult
from windscope.physics import enu_flu_euler_from_ned_frd

REAL = Path(__file__).resolve().parents[1] / "data" / "real" / "px4-sample.ulg"


@pytest.fixture(scope="module")
def ours() -> ReadResult:
    return ulog.read(REAL)


@pytest.fixture(scope="module")
def reference() -> ULog:
    return ULog(str(REAL))


def _topic(reference: ULog, name: str) -> dict[str, npt.NDArray[Any]]:
    found = [d for d in reference.data_list if d.name == name]
    assert len(found) == 1, name  # the sample log has one instance of each mapped topic
    data: dict[str, npt.NDArray[Any]] = found[0].data
    return data


def _column(result: ReadResult, stream: str, name: str) -> npt.NDArray[Any]:
    return np.asarray(result.streams[stream].column(name).to_numpy(zero_copy_only=False))


def test_imu_fields_equal_pyulog(ours: ReadResult, reference: ULog) -> None:
    data = _topic(reference, "sensor_combined")
    np.testing.assert_array_equal(_column(ours, "imu", "device_ns"), data["timestamp"].astype(np.int64) * 1000)
    for axis, sign in enumerate((1.0, -1.0, -1.0)):
        for ours_name, theirs in ((f"acc_{'xyz'[axis]}", "accelerometer_m_s2"), (f"gyr_{'xyz'[axis]}", "gyro_rad")):
            expected = sign * data[f"{theirs}[{axis}]"].astype(np.float64)
            np.testing.assert_array_equal(_column(ours, "imu", ours_name), expected, err_msg=ours_name)


def test_attitude_fields_equal_pyulog(ours: ReadResult, reference: ULog) -> None:
    data = _topic(reference, "vehicle_attitude")
    np.testing.assert_array_equal(_column(ours, "attitude", "device_ns"), data["timestamp"].astype(np.int64) * 1000)
    w, x, y, z = (data[f"q[{i}]"].astype(np.float64) for i in range(4))
    norm = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    # Z-Y-X Euler angles of the FRD body in NED, by the textbook formulas (not the reader's rotation matrix).
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    heading = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    expected = enu_flu_euler_from_ned_frd(roll, pitch, heading)
    for name, values in zip(("roll", "pitch"), expected[:2], strict=True):
        np.testing.assert_allclose(_column(ours, "attitude", name), values, rtol=0, atol=1e-9, err_msg=name)
    yaw_error = np.angle(np.exp(1j * (_column(ours, "attitude", "yaw") - expected[2])))
    assert float(np.max(np.abs(yaw_error))) < 1e-9


def test_rotor_outputs_equal_pyulog(ours: ReadResult, reference: ULog) -> None:
    data = _topic(reference, "actuator_outputs")
    np.testing.assert_array_equal(_column(ours, "rotors", "device_ns"), data["timestamp"].astype(np.int64) * 1000)
    compared = 0
    for i in range(1, 9):
        if f"output[{i - 1}]" in data:
            expected = data[f"output[{i - 1}]"].astype(np.float64)
            np.testing.assert_array_equal(_column(ours, "rotors", f"pwm_{i}"), expected, err_msg=f"pwm_{i}")
            compared += 1
    assert compared == 8


def test_parameters_and_messages_equal_pyulog(ours: ReadResult, reference: ULog) -> None:
    params = ours.streams["params"].to_pylist()
    initial = {row["name"]: row["value"] for row in params[: len(reference.initial_parameters)]}
    assert initial == {name: float(value) for name, value in reference.initial_parameters.items()}
    changed = [(row["device_ns"], row["name"], row["value"]) for row in params[len(reference.initial_parameters) :]]
    assert sorted(changed) == sorted((t * 1000, n, float(v)) for t, n, v in reference.changed_parameters)
    messages = [row for row in ours.streams["events"].to_pylist() if row["kind"] == "message"]
    assert [(row["device_ns"], row["text"]) for row in messages] == [
        (m.timestamp * 1000, m.message) for m in reference.logged_messages
    ]
