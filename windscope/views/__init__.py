"""Feature views: ``state`` resampling, physics ``features``, learning ``examples``, histograms, materialising.

The per-flight builders work on in-memory polars frames, without a warehouse, so the streaming estimator, the
models and the replay build exactly what the stored views hold::

    state = flight_state(streams, campaign=c, flight=f, stations=station_ids)
    features = flight_features(state, mass_kg=mass, thrust_constant=k)
    windows, rows = windows_from_frames(state, features, columns, window=10)

:func:`materialise_views` writes all three views of a warehouse to Delta; :func:`load_windows` reads a split back
(rotated), :func:`read_flight_views` one flight's stored ``state`` and ``features``.
``views`` reads the warehouse only through :mod:`windscope.store`'s readers; ``store`` never imports ``views``.
"""

from windscope.views.examples import (
    ROTATED_PAIRS,
    choose_test_flights,
    grid_cells,
    load_windows,
    read_flight_views,
    reduce_grid,
    rotate_windows,
    windows_from_frames,
)
from windscope.views.features import flight_features
from windscope.views.histograms import write_histograms
from windscope.views.materialise import ViewsSummary, materialise_views
from windscope.views.state import STATE_STREAMS, TRUTH_COLUMNS, flight_state, position_source, read_truth

__all__ = [
    "ROTATED_PAIRS",
    "STATE_STREAMS",
    "TRUTH_COLUMNS",
    "ViewsSummary",
    "choose_test_flights",
    "flight_features",
    "flight_state",
    "grid_cells",
    "load_windows",
    "materialise_views",
    "position_source",
    "read_flight_views",
    "read_truth",
    "reduce_grid",
    "rotate_windows",
    "windows_from_frames",
    "write_histograms",
]
