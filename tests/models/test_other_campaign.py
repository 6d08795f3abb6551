"""A model trained on one campaign predicts the flights of another that has no anemometer at all (split none).

The other campaign is simulated (another seed, so that its raw files are new to the warehouse), then its stations
and anemometer logs are removed. Slow (about 30 s on a loaded machine): it simulates, ingests and rebuilds views.
"""

from __future__ import annotations

import dataclasses
import re
import shutil
from pathlib import Path

import pytest
from models_support import QUICK_CAMPAIGN, QUICK_CELLS

from windscope.models.config import ModelConfig
from windscope.models.predict import predict_flights
from windscope.models.training import train_model
from windscope.sim.campaign import simulate_campaign
from windscope.sim.config import quick_config
from windscope.store.ingest import ingest
from windscope.store.predictions import read_predictions
from windscope.views import materialise_views

FLIGHT = "2022-01-28_f2"


def _without_anemometers(out: Path) -> Path:
    """One quick-campaign flight (seed 2) as campaign ``no-anemometer``: no stations, no anemometer files."""
    config = quick_config(seed=2)
    flights = tuple(f for f in config.flights if f.id == FLIGHT)
    simulate_campaign(out, dataclasses.replace(config, campaign="no-anemometer", flights=flights, test_flights=()))
    text = (out / "campaign.toml").read_text()
    text = re.sub(r"\[\[stations\]\]\n(?:[^\[\n][^\n]*\n)*\n?", "", text)
    text = re.sub(r', sonic_[ab] = "[^"]*"', "", text)
    (out / "campaign.toml").write_text(text)
    for path in out.rglob("sonic_*"):
        path.unlink()
    shutil.rmtree(out / "truth")  # nothing about the other campaign's wind is known
    return out


@pytest.mark.slow
def test_a_model_predicts_a_campaign_without_anemometer(
    quick_campaign: Path, writable_warehouse: Path, tmp_path: Path
) -> None:
    model = train_model(writable_warehouse, ModelConfig(kind="ann", epochs=2, hidden=(16, 8)), out=tmp_path / "ann")
    other = _without_anemometers(tmp_path / "other")
    ingest([other], str(writable_warehouse))
    materialise_views(str(writable_warehouse), cells=QUICK_CELLS, truth_dirs={QUICK_CAMPAIGN: quick_campaign})
    summary = predict_flights(writable_warehouse, model, campaign="no-anemometer")
    assert summary.flights == [f"no-anemometer/{FLIGHT}"]
    assert summary.splits == {"none": summary.rows} and summary.rows > 100
    rows = read_predictions(writable_warehouse, "no-anemometer", FLIGHT, model.id)
    assert rows.num_rows == summary.rows
