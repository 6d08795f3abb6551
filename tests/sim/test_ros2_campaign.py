"""A campaign whose flight controller is a ROS 2 bag goes through ingest, sync, views, train, evaluate and replay like
its DataFlash twin, and its figures agree with the simulator's truth.

Both campaigns come from one seed: the same flights, sensors and truth, the flight controller's very samples written
once as a DataFlash log and once as a bag (windscope.sim.ros2_writer). So the two warehouses must tell the same
story: the same rows, the same state to within the clocks' estimation error, models that score alike.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest

from windscope.ingest.clock import ClockModel
from windscope.ingest.timebase import sync_campaign
from windscope.models.config import ModelConfig
from windscope.models.evaluate import evaluate
from windscope.models.training import train_model
from windscope.replay import replay
from windscope.schemas.manifest import load_campaign
from windscope.sim.campaign import simulate_campaign
from windscope.sim.config import default_config, quick_config
from windscope.store.catalog import open_warehouse
from windscope.store.check import check
from windscope.store.ingest import IngestSummary, ingest
from windscope.store.tables import read_table
from windscope.views import ViewsSummary, materialise_views

_CELLS = 40  # the quick campaign is small: a coarse reduction grid keeps examples in every split


@dataclass(frozen=True)
class Pipeline:
    """A campaign ingested (and synchronised) and its views materialised with its truth."""

    campaign: Path
    warehouse: str
    ingested: IngestSummary
    views: ViewsSummary

    def table(self, name: str) -> pl.DataFrame:
        """A warehouse table (stream, view or bookkeeping table), whole."""
        return pl.from_arrow(read_table(open_warehouse(self.warehouse), name))  # type: ignore[return-value]

    def view(self, name: str) -> pl.DataFrame:
        return pl.read_delta(str(Path(self.warehouse) / "tables" / name))


def _pipeline(campaign: Path, root: Path, cells: int = _CELLS) -> Pipeline:
    warehouse = str(root / "warehouse")
    ingested = ingest([campaign], warehouse)
    views = materialise_views(warehouse, cells=cells, truth_dirs={load_campaign(campaign).name: campaign})
    return Pipeline(campaign, warehouse, ingested, views)


@pytest.fixture(scope="module")
def ros2(ros2_quick_campaign: Path, tmp_path_factory: pytest.TempPathFactory) -> Pipeline:
    return _pipeline(ros2_quick_campaign, tmp_path_factory.mktemp("ros2-pipeline"))


@pytest.fixture(scope="module")
def dataflash(quick_campaign: Path, tmp_path_factory: pytest.TempPathFactory) -> Pipeline:
    return _pipeline(quick_campaign, tmp_path_factory.mktemp("dataflash-pipeline"))


def _catalog_rows(pipeline: Pipeline, device: str) -> pl.DataFrame:
    return pipeline.table("catalog").filter(pl.col("device") == device).sort("flight")


def test_ingest_takes_each_bag_as_the_flight_controller(ros2: Pipeline, dataflash: Pipeline) -> None:
    bags, logs = _catalog_rows(ros2, "pixhawk"), _catalog_rows(dataflash, "pixhawk")
    assert set(bags["format"]) == {"rosbag2"} and set(logs["format"]) == {"dataflash"}
    assert bags.height == 3 and ros2.ingested.files_ingested == dataflash.ingested.files_ingested
    # The flight controller's samples are all there: as many IMU, attitude, GNSS and rotor rows as the DataFlash log
    # gave, and the report counts each topic's messages.
    for stream in ("imu", "attitude", "gnss", "rotors", "wind_ref"):
        assert ros2.ingested.rows[stream] == dataflash.ingested.rows[stream], stream
    records = sum(json.loads(report)["records"]["/rc/out"] for report in bags["report"])
    assert records == dataflash.table("rotors").filter(pl.col("source") == "pixhawk").height
    # The motor outputs (mavros_msgs/RCOut, the definition embedded in the bag) are the PWM of DataFlash's RCOU.
    pwm = [f"pwm_{i}" for i in range(1, 5)]
    ours, theirs = (
        p.table("rotors").filter(pl.col("source") == "pixhawk").sort("flight", "device_ns").select(pwm)
        for p in (ros2, dataflash)
    )
    assert ours.equals(theirs)
    for pipeline in (ros2, dataflash):
        verdict = check(pipeline.warehouse)
        assert verdict.ok, verdict.problems


def _clock_errors_s(pipeline: Pipeline, device: str) -> list[tuple[float, float, str]]:
    """Per flight: the error of the recorded clock model against the truth mid-flight (s), its sigma, its method."""
    truth = json.loads((pipeline.campaign / "truth" / "clocks.json").read_text(encoding="utf-8"))
    spans = pl.read_parquet(pipeline.campaign / "truth" / "state.parquet", columns=["flight", "utc_ns"])
    middles = dict(spans.group_by("flight").agg(pl.col("utc_ns").median().cast(pl.Int64)).iter_rows())
    out = []
    for row in pipeline.table("clocks").filter(pl.col("device") == device).sort("flight").iter_rows(named=True):
        model = ClockModel(
            offset_ns=row["offset_ns"], drift_ppm=row["drift_ppm"], d0_ns=row["d0_ns"], uncertainty_s=0.0, method=""
        )
        true = truth[row["flight"]][device]
        exact = ClockModel(
            offset_ns=round(true["offset_s"] * 1e9),
            drift_ppm=true["drift_ppm"],
            d0_ns=row["d0_ns"],
            uncertainty_s=0.0,
            method="truth",
        )
        middle = exact.to_device(np.array([middles[row["flight"]]], dtype=np.int64))
        out.append((float((model.to_utc(middle) - exact.to_utc(middle))[0]) / 1e9, row["uncertainty_s"], row["method"]))
    return out


def test_clocks_are_recovered_as_well_as_from_the_dataflash_log(ros2: Pipeline, dataflash: Pipeline) -> None:
    for device in ("pixhawk", "rpm"):
        ours, theirs = _clock_errors_s(ros2, device), _clock_errors_s(dataflash, device)
        assert len(ours) == 3
        for (error, sigma, method), (their_error, _, _) in zip(ours, theirs, strict=True):
            # The bag's header stamps are the FC's RTC, set from a GPS fix: late by its latency (50-200 ms); the
            # IMU-vs-GNSS match finds it. Honest (2 sigma) and within 20 ms, as the DataFlash path is within 10.
            assert method == {"pixhawk": "imu-vs-gnss-velocity", "rpm": "thrust-vs-specific-force"}[device]
            assert abs(error) <= 2.0 * sigma and abs(error) < 0.02, (device, error, sigma)
            assert abs(their_error) < 0.01


def _joined(ros2: Pipeline, dataflash: Pipeline, view: str) -> pl.DataFrame:
    ours, theirs = ros2.view(view), dataflash.view(view)
    assert ours.height == theirs.height  # one grid: the reference station's phase, the same in both campaigns
    joined = ours.join(theirs, on=["campaign", "flight", "utc_ns"], suffix="_df")
    assert joined.height == ours.height
    return joined


def _rms(values: Any) -> float:
    array = np.asarray(values, dtype=np.float64)
    array = array[np.isfinite(array)]
    assert array.size > 500
    return float(np.sqrt(np.mean(array**2)))


def test_the_state_is_the_dataflash_state_and_near_the_truth(ros2: Pipeline, dataflash: Pipeline) -> None:
    state = _joined(ros2, dataflash, "state").filter(pl.col("wind_true_e").is_not_null())
    for angle in ("roll", "pitch", "yaw"):
        difference = np.angle(np.exp(1j * (state[angle].to_numpy() - state[f"{angle}_df"].to_numpy())))
        assert np.degrees(_rms(difference)) < 0.02, angle  # centidegrees in DataFlash, 10 ms of clock between
    for column in ("vel_e", "vel_n", "vel_u", "pos_e", "pos_n", "pos_u"):
        # Both take the rover's GNSS (the bag's fixes state no accuracy): the same values.
        assert np.nanmax(np.abs(state[column].to_numpy() - state[f"{column}_df"].to_numpy())) < 1e-9, column
    for column in ("acc_e", "acc_n", "acc_u"):
        assert _rms(state[column].to_numpy() - state[f"{column}_df"].to_numpy()) < 0.03, column
    assert _rms(state["rpm_1"].to_numpy() - state["rpm_1_df"].to_numpy()) < 5.0
    # The drag the views derive from the bag is as close to the simulator's true drag as the DataFlash path's.
    ours, theirs = ros2.views.drag_rmse["drag"], dataflash.views.drag_rmse["drag"]
    for axis in ("e", "n", "bx", "by"):
        assert ours[axis] < 1.03 * theirs[axis] + 0.005, (axis, ours[axis], theirs[axis])


def _train_and_evaluate(pipeline: Pipeline, out: Path) -> dict[str, Any]:
    # A small GRU for a few epochs: what is compared is the two paths, not the model's skill.
    config = ModelConfig(kind="gru", scope="hybrid", rpm=True, hidden=(24, 12), epochs=3, seed=0, threads=1)
    train_model(pipeline.warehouse, config, out=out)
    return evaluate(pipeline.warehouse, out, truth_dir=pipeline.campaign, report=False).metrics


def test_a_gru_trains_evaluates_and_replays_like_on_the_dataflash_log(
    ros2: Pipeline, dataflash: Pipeline, tmp_path: Path
) -> None:
    ours = _train_and_evaluate(ros2, tmp_path / "ros2-model")
    theirs = _train_and_evaluate(dataflash, tmp_path / "dataflash-model")
    for split in ("validation", "test"):
        score, their_score = ours["splits"][split]["truth"], theirs["splits"][split]["truth"]
        assert score["n"] == their_score["n"] > 50
        # Inputs equal to a few thousandths: the same seed trains the same network to the same score.
        assert np.isfinite(score["rmse"]) and abs(score["rmse"] - their_score["rmse"]) < 0.03 * their_score["rmse"]
    test_flight = load_campaign(ros2.campaign).test_flights[0]
    replayed = replay(ros2.warehouse, [test_flight], models=[ours["model"]], save=tmp_path / "f.rrd")
    assert Path(str(replayed.saved)).stat().st_size > 100_000 and replayed.rows > 5000
    assert not [m for m in replayed.missing[test_flight] if "attitude" in m or "imu" in m or "model" in m]


@pytest.mark.slow
def test_the_thesis_campaign_from_sqlite3_bags_scores_like_the_dataflash_one(
    default_campaign: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """The 18 flights of the thesis-shaped campaign, the flight controllers as SQLite3 bags, through the pipeline."""
    root = tmp_path_factory.mktemp("thesis-ros2")
    simulate_campaign(root / "campaign", replace(default_config(seed=1), fc_format="ros2", ros2_storage="sqlite3"))
    ros2 = _pipeline(root / "campaign", root, cells=300)
    dataflash = _pipeline(default_campaign, tmp_path_factory.mktemp("thesis-dataflash"), cells=300)
    assert set(_catalog_rows(ros2, "pixhawk")["format"]) == {"rosbag2"}
    assert ros2.ingested.rows["imu"] == dataflash.ingested.rows["imu"]
    errors = _clock_errors_s(ros2, "pixhawk")
    covered = [abs(e) <= 2.0 * s for e, s, _ in errors]
    assert len(errors) == 18 and sum(covered) >= 16 and max(abs(e) for e, _, _ in errors) < 0.03, errors
    state = _joined(ros2, dataflash, "state").filter(pl.col("wind_true_e").is_not_null())
    for angle in ("roll", "pitch", "yaw"):
        difference = np.angle(np.exp(1j * (state[angle].to_numpy() - state[f"{angle}_df"].to_numpy())))
        assert np.degrees(_rms(difference)) < 0.2, angle
    ours, theirs = ros2.views.drag_rmse["drag"], dataflash.views.drag_rmse["drag"]
    for axis in ("e", "n", "bx", "by"):
        assert ours[axis] < 1.03 * theirs[axis] + 0.005, (axis, ours[axis], theirs[axis])
    config_gru = ModelConfig(kind="gru", scope="hybrid", rpm=True, epochs=5, seed=0, threads=1)
    scores = {}
    for name, pipeline in (("ros2", ros2), ("dataflash", dataflash)):
        folder = root / f"{name}-model"
        train_model(pipeline.warehouse, config_gru, out=folder)
        scores[name] = evaluate(pipeline.warehouse, folder, truth_dir=pipeline.campaign, report=False).metrics
    ours_test, theirs_test = scores["ros2"]["splits"]["test"]["truth"], scores["dataflash"]["splits"]["test"]["truth"]
    # Five epochs on 18 flights: inputs a few milliseconds apart (the clocks) train to different networks, so the
    # claim is one-sided: the bag's campaign scores no worse than the DataFlash one (here 0.23 vs 0.26 m/s).
    assert ours_test["rmse"] < 1.1 * theirs_test["rmse"], (ours_test, theirs_test)


@pytest.mark.slow
def test_a_late_flight_controller_clock_is_found_or_honestly_unknown(tmp_path: Path) -> None:
    quick = quick_config(seed=1)
    config = replace(
        quick,
        flights=quick.flights[:1],
        fc_format="ros2",
        clocks=replace(quick.clocks, gps_latency_s=(0.27, 0.28)),
    )
    simulate_campaign(tmp_path / "campaign", config)
    flight = quick.flights[0].id
    estimate = sync_campaign(load_campaign(tmp_path / "campaign"))[flight]["pixhawk"].model
    truth = json.loads((tmp_path / "campaign" / "truth" / "clocks.json").read_text(encoding="utf-8"))
    error = estimate.offset_s - truth[flight]["pixhawk"]["offset_s"]
    assert abs(error) <= 2.0 * estimate.uncertainty_s, (error, estimate.uncertainty_s, estimate.verdict)
    # The header-stamp prior is wide enough (0 +- 0.5 s) for the physics match to reach a clock 270 ms late: it is
    # found, not merely covered by a wide sigma (measured: -12 ms, sigma 13 ms, with a weak-signal warning).
    assert estimate.verdict == "ok" and abs(error) < 0.03, (error, estimate.uncertainty_s, estimate.verdict)
