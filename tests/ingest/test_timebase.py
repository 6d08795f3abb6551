"""The time base puts every device on UTC within 10 ms and 10 ppm of the simulator's true clocks."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from windscope.errors import ClockSyncError
from windscope.ingest.clock import ClockModel
from windscope.ingest.detect import read_any
from windscope.ingest.timebase import ClockEstimate, DeviceData, pool_drifts, sync_campaign, sync_flight
from windscope.schemas.manifest import ClockOverride, load_campaign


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
            assert {"offset_s", "drift_ppm", "uncertainty_s", "method"} <= set(model)
    failed = subprocess.run([windscope, "sync", str(tmp_path)], check=False, capture_output=True, text=True)
    assert failed.returncode == 1
    assert failed.stderr.strip().startswith("error:") and "Traceback" not in failed.stderr
