"""Baselines, targets and identification against hand-made data and the simulator's truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest

from windscope.models.baselines import fit_baseline, fit_drag_area
from windscope.models.config import ModelConfig, ModelConfigError
from windscope.models.identification import identify
from windscope.models.targets import target_series
from windscope.physics import AIR_DENSITY
from windscope.schemas.campaign import CampaignFacts
from windscope.schemas.manifest import Site, Station, Vehicle
from windscope.sim.config import VehicleParams


def _facts(stations: tuple[Station, ...]) -> CampaignFacts:
    return CampaignFacts(
        name="c",
        licence="",
        description="",
        site=Site(0.0, 0.0, 0.0),
        vehicle=Vehicle(name="v", mass_kg=3.2, thrust_constant=3.41e-5, rotor_count=4, spin=(1, 1, -1, -1)),
        stations=stations,
        flights={},
        test_flights=(),
        source="campaign.toml",
    )


def test_fit_drag_area_recovers_the_law() -> None:
    rng = np.random.default_rng(0)
    air = rng.normal(0.0, 3.0, (2000, 2))
    speed = np.hypot(air[:, 0], air[:, 1])
    drag = 0.5 * AIR_DENSITY * 0.4 * speed[:, None] * air  # S C_D = 0.4 m^2
    area, std = fit_drag_area(drag[:, 0], drag[:, 1], air[:, 0] + rng.normal(0, 0.1, 2000), air[:, 1])
    assert area == pytest.approx(0.4, rel=0.01) and 0 < std < 0.01
    with pytest.raises(ModelConfigError, match="fewer than 3"):
        fit_drag_area(drag[:2, 0], drag[:2, 1], air[:2, 0], air[:2, 1])


def test_polynomial_baseline_recovers_a_cubic() -> None:
    config = ModelConfig(kind="polynomial", scope="drag_airspeed")
    drag = np.linspace(-3, 3, 200)
    windows = np.zeros((200, 10, len(config.columns)))
    windows[:, 8, 0] = drag
    windows[:, 8, 1] = -drag
    airspeed = np.column_stack([0.1 * drag**3 + drag, 2.0 * drag])
    fitted = fit_baseline(config, windows, airspeed)
    np.testing.assert_allclose(fitted.outputs(windows), airspeed, atol=1e-9)
    np.testing.assert_allclose(fitted.parameters["poly_e"], [0.1, 0.0, 1.0, 0.0], atol=1e-9)


def test_convection_shifts_the_station_by_the_along_wind_distance() -> None:
    # Wind 2 m/s toward east with a gust pattern; the drone 6 m upwind (west) of the station: gusts reach the
    # drone 3 s before the station, so the wind at the drone now is the station's 3 s later.
    t = np.arange(0, 200, 0.25)
    gust = 2.0 + 0.5 * np.sin(2 * np.pi * t / 20.0)
    state = pl.DataFrame(
        {
            "utc_ns": (t * 1e9).astype(np.int64),
            "pos_e": np.full(t.size, -6.0),
            "pos_n": np.zeros(t.size),
            "wind_e_a": gust,
            "wind_n_a": np.zeros(t.size),
        }
    )
    facts = _facts((Station("a", "sonic", (0.0, 0.0, 2.0)),))
    out = target_series(state, facts, "convection", "a")
    inside = (t > 40) & (t < 160)
    expected = 2.0 + 0.5 * np.sin(2 * np.pi * (t + 3.0) / 20.0)
    np.testing.assert_allclose(out[inside, 0], expected[inside], atol=0.01)
    np.testing.assert_array_equal(target_series(state, facts, "station", "a")[:, 0], gust)


def test_stations_weighted_by_inverse_distance() -> None:
    state = pl.DataFrame(
        {
            "utc_ns": [0, 250_000_000],
            "pos_e": [1.0, 1.0],
            "pos_n": [0.0, 0.0],
            "wind_e_a": [1.0, 1.0],
            "wind_n_a": [0.0, 0.0],
            "wind_e_b": [4.0, None],
            "wind_n_b": [0.0, None],
        }
    )
    facts = _facts((Station("a", "s", (0.0, 0.0, 2.0)), Station("b", "s", (4.0, 0.0, 2.0))))
    out = target_series(state, facts, "stations-weighted", "a")
    # 1 m from a (weight 1), 3 m from b (weight 1/3): (1 + 4/3) / (4/3) = 1.75; b missing: a alone.
    np.testing.assert_allclose(out[:, 0], [1.75, 1.0])


def test_identify_finds_the_simulators_thrust_constant(models_warehouse: Path) -> None:
    result = identify(models_warehouse)
    k = result.thrust_constant
    assert k is not None and k.flights == ("2021-09-12_f1",)  # the quick campaign's only hover
    truth = VehicleParams().thrust_constant
    # Statistical uncertainty only; the sim's translational lift biases a windy hover's k up by ~0.1-0.3 %.
    assert abs(k.value - truth) < max(3 * k.std, 0.004 * truth)
    assert k.campaign_value == truth and k.std > 0
    area = result.drag_area
    assert area is not None and area.std > 0 and 0.2 < area.value < 1.0


@pytest.mark.slow
def test_identify_on_the_default_campaign_against_the_truth(default_campaign: Path, tmp_path: Path) -> None:
    """k within three of its uncertainties of the simulator's value; S C_D near the truth's best constant-drag fit
    (the reference station is not the wind at the drone, which biases it by ~15 %: its uncertainty is statistical)."""
    from windscope.store.ingest import ingest
    from windscope.views import materialise_views

    warehouse = str(tmp_path / "warehouse")
    ingest([default_campaign], warehouse)
    materialise_views(warehouse)
    result = identify(warehouse)
    k = result.thrust_constant
    assert k is not None
    assert abs(k.value - VehicleParams().thrust_constant) < 3 * k.std
    truth = pl.read_parquet(default_campaign / "truth" / "wind.parquet").filter(pl.col("airborne"))
    true_area, _ = fit_drag_area(*(truth[c].to_numpy() for c in ("drag_e", "drag_n", "airspeed_e", "airspeed_n")))
    assert result.drag_area is not None
    assert result.drag_area.value == pytest.approx(true_area, rel=0.25)
