"""The time base puts every device on UTC within 10 ms and 10 ppm of the simulator's true clocks."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from windscope.errors import ClockSyncError
from windscope.ingest.clock import VERDICTS, ClockModel
from windscope.ingest.detect import read_any
from windscope.ingest.timebase import ClockEstimate, DeviceData, pool_drifts, sync_campaign, sync_flight
from windscope.physics import GRAVITY
from windscope.schemas.manifest import ClockOverride, Vehicle, load_campaign


def _errors(root: Path) -> dict[str, tuple[float, float]]:
    """Worst |offset error| (s) and |drift error| (ppm) per device over all flights."""
    truth = json.loads((root / "truth" / "clocks.json").read_text())
    estimates = sync_campaign(load_campaign(root))
    worst: dict[str, tuple[float, float]] = {}
    for flight, devices in estimates.items():
        for device, estimate in devices.items():
            true = truth[flight][device]
            offset = abs(estimate.model.offset_s - true["offset_s"])
            drift = abs(estimate.model.drift_ppm - true["drift_ppm"])
            old = worst.get(device, (0.0, 0.0))
            worst[device] = (max(old[0], offset), max(old[1], drift))
    return worst


def test_every_device_within_10_ms_and_10_ppm_on_the_default_campaign(default_campaign: Path) -> None:
    worst = _errors(default_campaign)
    assert set(worst) == {"pixhawk", "rover", "rpm", "sonic_a", "sonic_b"}
    for device, (offset, drift) in worst.items():
        assert offset < 0.010, f"{device}: offset off by {offset * 1000:.1f} ms"
        assert drift < 10.0, f"{device}: drift off by {drift:.1f} ppm"


def _flight_devices(root: Path, index: int = 0) -> dict[str, DeviceData]:
    flight = load_campaign(root).flights[index]
    return {d: DeviceData(*read_any(p)[::2]) for d, p in flight.files.items()}


def test_methods_and_the_gps_latency_correction(quick_campaign: Path) -> None:
    campaign = load_campaign(quick_campaign)
    truth = json.loads((quick_campaign / "truth" / "clocks.json").read_text())
    flight = campaign.flights[0]
    estimates = sync_flight(_flight_devices(quick_campaign), campaign.vehicle)
    methods = {d: e.model.method for d, e in estimates.items()}
    assert methods == {
        "pixhawk": "imu-vs-gnss-velocity",
        "rover": "gnss-epoch",
        "rpm": "thrust-vs-specific-force",
        "sonic_a": "logger-stamp",
    }
    pixhawk = estimates["pixhawk"]
    assert pixhawk.initial is not None and pixhawk.initial.method == "gps-week-ms"
    # GPS week/ms alone is off by the receiver latency; the IMU-vs-velocity match removes most of it.
    initial_error = abs(pixhawk.initial.offset_s - truth[flight.id]["pixhawk"]["offset_s"])
    final_error = abs(pixhawk.model.offset_s - truth[flight.id]["pixhawk"]["offset_s"])
    assert initial_error > 0.04 and final_error < 0.015
    # The RPM logger's RTC was seconds off; a one-minute flight cannot tell its drift and says so.
    rpm = estimates["rpm"]
    assert rpm.initial is not None and abs(rpm.initial.offset_s - rpm.model.offset_s) > 0.2
    assert any("too short to estimate" in w for w in rpm.warnings)
    assert 0.0 <= rpm.model.confidence <= 1.0


def test_manual_override_replaces_the_estimate(quick_campaign: Path) -> None:
    campaign = load_campaign(quick_campaign)
    devices = _flight_devices(quick_campaign)
    override = {"rpm": ClockOverride(offset_s=1631469600.5, drift_ppm=12.0, reason="aligned by hand")}
    estimate = sync_flight(devices, campaign.vehicle, override)["rpm"]
    assert estimate.model.method == "manual"
    assert estimate.model.offset_s == pytest.approx(1631469600.5)
    assert estimate.model.drift_ppm == 12.0 and estimate.model.note == "aligned by hand"


def test_a_device_without_time_needs_an_override(quick_campaign: Path, tmp_path: Path) -> None:
    campaign = load_campaign(quick_campaign)
    source = campaign.flights[0].files["rpm"]
    lines = source.read_text().splitlines()
    bare = tmp_path / "rpm_no_rtc.csv"
    bare.write_text("\n".join(line for line in lines if not line.startswith("#")) + "\n")
    devices = _flight_devices(quick_campaign)
    devices["rpm"] = DeviceData(*read_any(bare)[::2])
    assert devices["rpm"].clock is None
    with pytest.raises(ClockSyncError, match=r"device 'rpm' cannot be placed in time .*add clock_overrides\.rpm"):
        sync_flight(devices, campaign.vehicle)
    devices.pop("rpm")
    devices["loose"] = DeviceData(devices["rover"].streams, None)  # a receiver log without its time
    with pytest.raises(ClockSyncError, match=r"device 'loose' has no time of its own; add clock_overrides\.loose"):
        sync_flight(devices, campaign.vehicle)


def test_pooling_shares_a_device_drift_and_keeps_the_pivot_time() -> None:
    def estimate(drift: float, sigma: float, pivot_s: float) -> ClockEstimate:
        model = ClockModel(
            offset_ns=1_000_000_000_000,
            drift_ppm=drift,
            d0_ns=0,
            uncertainty_s=0.002,
            method="thrust-vs-specific-force",
            drift_uncertainty_ppm=sigma,
            pivot_ns=int(pivot_s * 1e9),
        )
        return ClockEstimate("rpm", model, None, ())

    flights = {
        "a": {"rpm": estimate(10.0, 5.0, 200)},
        "b": {"rpm": estimate(20.0, 5.0, 300)},
        "c": {"rpm": estimate(0.0, 50.0, 30)},
    }
    pooled = pool_drifts(flights)
    for flight, devices in pooled.items():
        model, before = devices["rpm"].model, flights[flight]["rpm"].model
        assert model.drift_ppm == pytest.approx(15.0)  # the short flight "c" receives but does not vote
        pivot = np.array([before.pivot_ns])
        assert abs(int(model.to_utc(pivot)[0]) - int(before.to_utc(pivot)[0])) <= 1
    assert pooled["a"]["rpm"].model.drift_uncertainty_ppm == pytest.approx(5.0 / np.sqrt(2))


def test_sync_cli_prints_the_contract(quick_campaign: Path, tmp_path: Path) -> None:
    windscope = shutil.which("windscope", path=str(Path(sys.executable).parent))
    assert windscope is not None
    done = subprocess.run(
        [windscope, "sync", str(quick_campaign), "--json"], capture_output=True, text=True, check=True
    )
    result = json.loads(done.stdout)
    assert set(result) == {f.id for f in load_campaign(quick_campaign).flights}
    for devices in result.values():
        for model in devices.values():
            assert {"offset_s", "drift_ppm", "uncertainty_s", "method", "verdict"} <= set(model)
            assert model["verdict"] in VERDICTS
    failed = subprocess.run([windscope, "sync", str(tmp_path)], check=False, capture_output=True, text=True)
    assert failed.returncode == 1
    assert failed.stderr.strip().startswith("error:") and "Traceback" not in failed.stderr


Motion = Callable[[np.ndarray], np.ndarray]


def _synthetic_flight(
    rng: np.random.Generator,
    vertical_speed: Motion,
    acceleration: Motion,
    latency_s: float,
    imu_hz: float = 25.0,
    imu_noise: float = 0.1,
) -> dict[str, DeviceData]:
    """A level flight controller (IMU, 10 Hz attitude) and a 5 Hz GNSS receiver, moving only vertically.

    The flight controller's clock is GPS time of its GPS rows, which are logged ``latency_s`` after their epoch.
    """
    epoch = 1_650_000_000_000_000_000
    t_imu = np.arange(0.0, 300.0, 1.0 / imu_hz)
    t_att = np.arange(0.0, 300.0, 0.1)
    t_gnss = np.arange(1.0, 299.0, 0.2)
    specific = np.zeros((len(t_imu), 3))
    specific[:, 2] = GRAVITY + acceleration(t_imu) + rng.normal(0.0, imu_noise, len(t_imu))
    imu = pa.table(
        {
            "device_ns": pa.array(np.rint(t_imu * 1e9).astype(np.int64)),
            "instance": pa.array(np.zeros(len(t_imu), dtype=np.int64)),
            **{f"acc_{a}": pa.array(specific[:, i]) for i, a in enumerate("xyz")},
            **{f"gyr_{a}": pa.array(np.zeros(len(t_imu))) for a in "xyz"},
        }
    )
    attitude = pa.table(
        {
            "device_ns": pa.array(np.rint(t_att * 1e9).astype(np.int64)),
            **{name: pa.array(np.zeros(len(t_att))) for name in ("roll", "pitch", "yaw")},
        }
    )
    gnss = pa.table(
        {
            "utc_ns": pa.array(epoch + np.rint(t_gnss * 1e9).astype(np.int64)),
            "fix_type": pa.array(np.full(len(t_gnss), 3, dtype=np.int64)),
            "vel_e": pa.array(rng.normal(0.0, 0.03, len(t_gnss))),
            "vel_n": pa.array(rng.normal(0.0, 0.03, len(t_gnss))),
            "vel_u": pa.array(vertical_speed(t_gnss) + rng.normal(0.0, 0.03, len(t_gnss))),
        }
    )
    # GPS rows are logged latency_s after their epoch, so GPS week/ms places the boot clock that much early.
    gps_time = ClockModel(
        offset_ns=epoch - round(latency_s * 1e9), drift_ppm=0.0, d0_ns=0, uncertainty_s=0.2, method="gps-week-ms"
    )
    rover = ClockModel(offset_ns=0, drift_ppm=0.0, d0_ns=epoch, uncertainty_s=1e-8, method="gnss-epoch")
    devices = {
        "fc": DeviceData({"imu": imu, "attitude": attitude}, gps_time),
        "gnss": DeviceData({"gnss": gnss}, rover),
    }
    return devices


VEHICLE = Vehicle(name="test", mass_kg=3.0, thrust_constant=3e-5, rotor_count=4, spin=(1, 1, -1, -1))


def test_rich_motion_is_matched_with_an_honest_sigma() -> None:
    rng = np.random.default_rng(4)
    speed, acceleration = _band_limited(rng, 0.3, 1.5)  # band-limited random vertical motion: one clear minimum
    devices = _synthetic_flight(rng, speed, acceleration, 0.12)
    model = sync_flight(devices, VEHICLE)["fc"].model
    assert model.verdict == "ok" and model.method == "imu-vs-gnss-velocity"
    error = model.offset_s - (1_650_000_000.0)
    assert abs(error) < 0.005 and abs(error) <= 3 * model.uncertainty_s
    assert 0 < model.uncertainty_s < 0.005


def _band_limited(rng: np.random.Generator, amplitude: float, top_hz: float) -> tuple[Motion, Motion]:
    """Random vertical speed (m/s) of 30 waves up to ``top_hz`` and its acceleration."""
    freqs = rng.uniform(0.05, top_hz, 30)
    phases = rng.uniform(0, 2 * np.pi, 30)

    def speed(t: np.ndarray) -> np.ndarray:
        return amplitude * np.sin(2 * np.pi * freqs[None, :] * t[:, None] + phases).sum(1) / np.sqrt(30)

    def acceleration(t: np.ndarray) -> np.ndarray:
        waves = 2 * np.pi * freqs[None, :] * np.cos(2 * np.pi * freqs[None, :] * t[:, None] + phases)
        return amplitude * waves.sum(1) / np.sqrt(30)

    return speed, acceleration


@pytest.mark.parametrize("seed", range(8))
def test_a_noisy_imu_whose_samples_fall_on_the_gnss_epochs_is_matched_without_bias(seed: int) -> None:
    # Weak motion, a noisy IMU, and IMU samples exactly on the GNSS epochs: interpolated linearly, the noise's
    # share of the cost is largest at the true lag and least half a sample (20 ms) either side, so the match
    # before the smoothing landed up to 60 ms off (or lost the signal) and claimed 4 ms where it was 9 ms off.
    rng = np.random.default_rng(100 + seed)
    speed, acceleration = _band_limited(rng, 0.2, 1.0)
    model = sync_flight(_synthetic_flight(rng, speed, acceleration, 0.12, imu_noise=0.5), VEHICLE)["fc"].model
    error = model.offset_s - 1_650_000_000.0
    assert model.verdict == "ok"
    assert abs(error) < 0.007 and abs(error) <= 2 * model.uncertainty_s, (
        f"{error * 1000:+.1f} ms off, claims {model.uncertainty_s * 1000:.1f} ms"
    )


def test_periodic_motion_with_rival_minima_keeps_the_prior_and_warns() -> None:
    # A pure 0.15 s oscillation: the IMU (at 400 Hz, so that its integral is exact) matches GNSS equally well
    # every 150 ms, twice inside the 0-350 ms prior.
    omega = 2 * np.pi / 0.15
    rng = np.random.default_rng(5)
    devices = _synthetic_flight(
        rng, lambda t: 0.05 * np.sin(omega * t), lambda t: 0.05 * omega * np.cos(omega * t), 0.12, imu_hz=400.0
    )
    estimate = sync_flight(devices, VEHICLE)["fc"]
    assert estimate.model.verdict == "ambiguous"
    assert estimate.model.method == "gps-week-ms"  # the prior, not a match
    assert estimate.model.uncertainty_s == pytest.approx(0.35 / np.sqrt(12))
    assert any("ambiguous signal" in w for w in estimate.warnings)


def test_no_motion_is_weak_and_keeps_the_prior() -> None:
    rng = np.random.default_rng(6)
    devices = _synthetic_flight(rng, np.zeros_like, np.zeros_like, 0.12)
    estimate = sync_flight(devices, VEHICLE)["fc"]
    assert estimate.model.verdict == "weak"
    # The prior's centre: GPS time plus half the latency bound, sigma of a uniform over it.
    assert estimate.model.offset_s == pytest.approx(1_650_000_000.0 - 0.12 + 0.175, abs=1e-6)
    assert any("weak signal" in w for w in estimate.warnings)


def test_an_impossible_drift_is_rejected(quick_campaign: Path) -> None:
    campaign = load_campaign(quick_campaign)
    devices = _flight_devices(quick_campaign)
    fc = devices["pixhawk"]
    assert fc.clock is not None
    devices["pixhawk"] = DeviceData(fc.streams, fc.clock.shifted(0, drift_ppm=900.0))
    estimate = sync_flight(devices, campaign.vehicle)["pixhawk"]
    assert estimate.model.drift_ppm == 0.0 and estimate.model.verdict == "rejected-drift"
    assert any("outside +-200 ppm" in w for w in estimate.warnings)

    # A pooled drift comes only from flights inside the bound.
    def measured(drift: float) -> ClockEstimate:
        model = ClockModel(
            offset_ns=0,
            drift_ppm=drift,
            d0_ns=0,
            uncertainty_s=0.002,
            method="thrust-vs-specific-force",
            drift_uncertainty_ppm=5.0,
            pivot_ns=100_000_000_000,
        )
        return ClockEstimate("rpm", model, None, ())

    pooled = pool_drifts({"a": {"rpm": measured(20.0)}, "b": {"rpm": measured(30.0)}, "c": {"rpm": measured(450.0)}})
    assert {round(p["rpm"].model.drift_ppm, 6) for p in pooled.values()} == {25.0}


def test_a_start_time_far_from_the_truth_is_never_matched_to_a_distant_peak(quick_campaign: Path) -> None:
    campaign = load_campaign(quick_campaign)
    truth = json.loads((quick_campaign / "truth" / "clocks.json").read_text())
    flight = campaign.flights[1]  # the circle
    devices = _flight_devices(quick_campaign, 1)
    rpm = devices["rpm"]
    assert rpm.clock is not None
    for shift_s, found in ((3.0, True), (40.0, False)):
        devices["rpm"] = DeviceData(rpm.streams, rpm.clock.shifted(round(shift_s * 1e9)))
        estimate = sync_flight(devices, campaign.vehicle)["rpm"]
        error = estimate.model.offset_s - truth[flight.id]["rpm"]["offset_s"]
        if found:  # inside the RTC's prior: the search reaches it
            assert estimate.model.verdict == "ok" and abs(error) < 0.02
        else:  # 40 s off is beyond any RTC error: nothing is matched and nothing is claimed
            assert estimate.model.verdict in ("weak", "ambiguous") and estimate.warnings
            assert abs(error) > 1.0 and estimate.model.uncertainty_s > 1.0


def test_without_a_receiver_the_controller_keeps_its_prior(quick_campaign: Path) -> None:
    campaign = load_campaign(quick_campaign)
    truth = json.loads((quick_campaign / "truth" / "clocks.json").read_text())
    devices = _flight_devices(quick_campaign)
    devices.pop("rover")
    estimates = sync_flight(devices, campaign.vehicle)
    pixhawk = estimates["pixhawk"]
    assert pixhawk.model.verdict == "prior" and pixhawk.model.method == "gps-week-ms"
    assert pixhawk.model.uncertainty_s == pytest.approx(0.35 / np.sqrt(12))
    assert any("no GNSS receiver" in w for w in pixhawk.warnings)
    error = pixhawk.model.offset_s - truth[campaign.flights[0].id]["pixhawk"]["offset_s"]
    assert abs(error) <= 2 * pixhawk.model.uncertainty_s
    # The RPM logger is placed against that controller: its sigma carries the controller's.
    assert estimates["rpm"].model.uncertainty_s >= pixhawk.model.uncertainty_s
