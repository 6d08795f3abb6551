"""Replay of flights in rerun: 3D pose and wind arrows, synchronised time series, map and body-drag histogram.

rerun is imported only inside the functions that log or build the blueprint, so importing this package is cheap.
:func:`replay` is the front door (``windscope replay``); :func:`load_flight` reads what a replay shows without rerun;
:func:`write_campaign` and :func:`serve_campaign` make the campaign browser; :func:`write_mcap` the Foxglove export.
"""

from windscope.replay.blueprint import FLIGHT_TIME, UTC, replay_blueprint
from windscope.replay.data import TRUTH, FlightData, Series, Station, load_flight, model_id, wind_direction_from
from windscope.replay.foxglove import McapSummary, write_mcap
from windscope.replay.log import log_flight, quaternions_xyzw
from windscope.replay.paths import EntityPaths
from windscope.replay.record import (
    APPLICATION_ID,
    CampaignFolder,
    ReplaySummary,
    blueprint_for,
    models_with_predictions,
    record_flights,
    replay,
    replay_held_out_flight,
    serve_campaign,
    stop_server,
    write_campaign,
)

__all__ = [
    "APPLICATION_ID",
    "FLIGHT_TIME",
    "TRUTH",
    "UTC",
    "CampaignFolder",
    "EntityPaths",
    "FlightData",
    "McapSummary",
    "ReplaySummary",
    "Series",
    "Station",
    "blueprint_for",
    "load_flight",
    "log_flight",
    "model_id",
    "models_with_predictions",
    "quaternions_xyzw",
    "record_flights",
    "replay",
    "replay_blueprint",
    "replay_held_out_flight",
    "serve_campaign",
    "stop_server",
    "wind_direction_from",
    "write_campaign",
    "write_mcap",
]
