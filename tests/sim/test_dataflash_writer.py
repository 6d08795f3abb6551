from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from windscope.errors import SimulationError
from windscope.ingest.dataflash import read_messages
from windscope.sim.dataflash_writer import COPTER_FORMATS, DataFlashWriter, MessageFormat


def write_small_log(path: Path, seconds: float = 4.0, seed: int = 1) -> dict[str, int]:
    """A short Copter log with every format the simulator uses; returns the expected count per pymavlink key."""
    rng = np.random.default_rng(seed)
    imu_t = np.arange(int(seconds * 400), dtype=np.uint64) * 2500 + 100_000
    att_t = imu_t[::4] + 7
    gps_t = imu_t[::80] + 11
    n_imu, n_att, n_gps = len(imu_t), len(att_t), len(gps_t)
    with DataFlashWriter(path) as log:
        log.add_messages(
            "PARM",
            {
                "TimeUS": np.array([50, 50]),
                "Name": ["ATC_RAT_RLL_P", "MOT_PWM_MIN"],
                "Value": np.array([0.135, 1000.0]),
            },
        )
        log.add_messages("MSG", {"TimeUS": np.array([60]), "Message": ["ArduCopter V4.3.7 (windscope-sim)"]})
        log.add_messages(
            "MODE",
            {
                "TimeUS": np.array([90_000, 2_000_000]),
                "Mode": np.array([0, 5]),
                "ModeNum": np.array([0, 5]),
                "Rsn": np.array([1, 2]),
            },
        )
        for instance in range(2):
            log.add_messages(
                "IMU",
                {
                    "TimeUS": imu_t + instance,
                    "I": np.full(n_imu, instance),
                    "GyrX": rng.normal(0, 0.1, n_imu),
                    "GyrY": rng.normal(0, 0.1, n_imu),
                    "GyrZ": rng.normal(0, 0.1, n_imu),
                    "AccX": rng.normal(0, 0.3, n_imu),
                    "AccY": rng.normal(0, 0.3, n_imu),
                    "AccZ": rng.normal(-9.81, 0.3, n_imu),
                    "T": np.full(n_imu, 41.5),
                    "GHz": np.full(n_imu, 400),
                },
            )
        log.add_messages(
            "ATT",
            {
                "TimeUS": att_t,
                "Roll": np.round(rng.normal(0, 5, n_att), 2),
                "Pitch": np.round(rng.normal(0, 5, n_att), 2),
                "Yaw": np.round(rng.uniform(0, 359.99, n_att), 2),
                "DesYaw": np.full(n_att, 90.0),
            },
        )
        log.add_messages(
            "GPS",
            {
                "TimeUS": gps_t,
                "I": np.zeros(n_gps),
                "Status": np.full(n_gps, 3),
                "GWk": np.full(n_gps, 2300),
                "GMS": 345_600_000 + (gps_t.astype(np.int64) - 11) // 1000,
                "NSats": np.full(n_gps, 14),
                "HDop": np.full(n_gps, 0.7),
                "Lat": 47.3977419 + rng.normal(0, 1e-5, n_gps),
                "Lng": 8.5455939 + rng.normal(0, 1e-5, n_gps),
                "Alt": np.full(n_gps, 488.12),
                "Spd": np.full(n_gps, 3.0),
                "GCrs": np.full(n_gps, 90.0),
                "VZ": np.full(n_gps, -0.5),
            },
        )
        log.add_messages(
            "GPA",
            {"TimeUS": gps_t, "HAcc": np.full(n_gps, 0.8), "VAcc": np.full(n_gps, 1.2), "SAcc": np.full(n_gps, 0.3)},
        )
        log.add_messages(
            "BARO",
            {
                "TimeUS": att_t + 3,
                "Alt": rng.normal(10, 0.1, n_att),
                "Press": np.full(n_att, 95000.0),
                "Temp": np.full(n_att, 21.37),
            },
        )
        log.add_messages("RCOU", {"TimeUS": att_t + 5, **{f"C{i}": np.full(n_att, 1500 + i) for i in range(1, 5)}})
        log.add_messages("ESC", {"TimeUS": att_t + 9, "Instance": np.zeros(n_att), "RPM": np.full(n_att, 5400.0)})
    data_formats = [name for name in COPTER_FORMATS if name not in ("FMT", "UNIT", "MULT", "FMTU")]
    return {
        "FMT": 4 + len(data_formats),
        "PARM": 2,
        "MSG": 1,
        "MODE": 2,
        "IMU[0]": n_imu,
        "IMU[1]": n_imu,
        "ATT": n_att,
        "GPS[0]": n_gps,
        "GPA[0]": n_gps,
        "BARO[0]": n_att,
        "RCOU": n_att,
        "ESC[0]": n_att,
    }


def pymavlink_counts(path: Path) -> tuple[collections.Counter[str], mavutil.DFReader_binary]:
    log = mavutil.mavlink_connection(str(path))
    counts: collections.Counter[str] = collections.Counter()
    while (message := log.recv_match()) is not None:
        key = message.get_type()
        if message.fmt.instance_field is not None:
            key = f"{key}[{getattr(message, message.fmt.instance_field)}]"
        counts[key] += 1
    return counts, log


def test_pymavlink_opens_the_log_with_every_type_and_count(tmp_path: Path) -> None:
    path = tmp_path / "sim.bin"
    expected = write_small_log(path)
    counts, log = pymavlink_counts(path)
    assert {k: v for k, v in counts.items() if k not in ("UNIT", "MULT", "FMTU")} == expected
    assert counts["FMTU"] == expected["FMT"] - 4  # one per data format
    assert log.mav_type == mavutil.mavlink.MAV_TYPE_QUADROTOR
    # First GPS row: week 2300, GMS 345600100 at TimeUS 100011; pymavlink fixes leap seconds at 18.
    assert log.clock.timebase == pytest.approx(315964800 + 2300 * 604800 + 345600.1 - 18 - 0.100011, abs=1e-6)


def test_scaling_round_trips_exactly(tmp_path: Path) -> None:
    path = tmp_path / "scaled.bin"
    with DataFlashWriter(path) as log:
        log.add_messages(
            "ATT", {"TimeUS": np.array([1, 2]), "Roll": np.array([12.34, -0.01]), "Yaw": np.array([359.99, 0.0])}
        )
        log.add_messages("GPS", {"TimeUS": np.array([3]), "Lat": np.array([-35.3632621]), "Alt": np.array([584.09])})
    tables = read_messages(path)
    assert tables["ATT"].column("Roll").to_pylist() == [12.34, -0.01]
    assert tables["ATT"].column("Yaw").to_pylist() == [359.99, 0.0]
    assert tables["GPS[0]"].column("Lat").to_pylist() == [-35.3632621]
    assert tables["GPS[0]"].column("Alt").to_pylist() == [584.09]


def test_records_are_merged_in_stable_time_order(tmp_path: Path) -> None:
    path = tmp_path / "order.bin"
    with DataFlashWriter(path) as log:
        log.add_messages("MSG", {"TimeUS": np.array([30, 10]), "Message": ["late", "early"]})
        log.add_messages("MSG", {"TimeUS": np.array([10]), "Message": ["early, second call"]})
    assert read_messages(path)["MSG"].column("Message").to_pylist() == ["early", "early, second call", "late"]


def test_nothing_is_left_behind_on_an_exception(tmp_path: Path) -> None:
    path = tmp_path / "broken.bin"
    with pytest.raises(RuntimeError), DataFlashWriter(path) as log:
        log.add_messages("MSG", {"TimeUS": np.array([1]), "Message": ["hello"]})
        raise RuntimeError("simulated crash")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("name", "columns", "match"),
    [
        ("ATT", {"Roll": np.array([400.0])}, r"message ATT field Roll: value 400\.0 does not fit format 'c'"),
        ("GPS", {"Status": np.array([-1])}, r"message GPS field Status: value -1 does not fit format 'B'"),
        ("IMU", {"I": np.array([np.nan])}, r"message IMU field I: value nan does not fit"),
        ("MSG", {"Message": ["x" * 65]}, r"message MSG field Message: 'x+' is longer than 64 bytes"),
        ("ATT", {"Rol": np.array([1.0])}, r"message ATT has no fields \['Rol'\]"),
        ("XKF1", {"TimeUS": np.array([1])}, r"cannot add messages of type 'XKF1'"),
        ("FMT", {"Type": np.array([1])}, r"cannot add messages of type 'FMT'"),
        ("ATT", {"TimeUS": np.array([1, 2]), "Roll": np.array([1.0])}, r"message ATT columns have different lengths"),
        ("IMU", {"GyrX": np.zeros((2, 2))}, r"message IMU field GyrX: expected shape \(2,\), got \(2, 2\)"),
    ],
)
def test_bad_values_raise_simulation_errors(tmp_path: Path, name: str, columns: dict[str, object], match: str) -> None:
    log = DataFlashWriter(tmp_path / "bad.bin")
    with pytest.raises(SimulationError, match=match):
        log.add_messages(name, columns)  # type: ignore[arg-type]


def test_lifecycle_errors(tmp_path: Path) -> None:
    log = DataFlashWriter(tmp_path / "twice.bin")
    log.finalize()
    with pytest.raises(SimulationError, match=r"finalize\(\) called twice"):
        log.finalize()
    with pytest.raises(SimulationError, match=r"add_messages\('MSG'\) after finalize\(\)"):
        log.add_messages("MSG", {"Message": ["late"]})


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"format": "Qx", "labels": ("TimeUS", "X")}, r"message format TEST: unknown format characters \['x'\]"),
        ({"format": "Q", "labels": ("TimeUS", "X")}, r"1 format characters but 2 labels"),
        ({"format": "Qf", "labels": ("TimeUS", "X"), "units": "s"}, r"units must have one letter per field"),
        ({"format": "Z" * 4, "labels": tuple("ABCD")}, r"record of 259 bytes exceeds 255"),
    ],
)
def test_message_format_validation(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(SimulationError, match=match):
        MessageFormat(type_id=200, name="TEST", **kwargs)  # type: ignore[arg-type]
