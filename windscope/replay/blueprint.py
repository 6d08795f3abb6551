"""The replay's viewer layout, built by one pure function of the flights' entity paths.

3D scene large on the left with the map, the body-drag histogram and the notes in tabs below it; the time series
beside it on the right (wind east and north always in view; speed and direction, drag, rotors, attitude and ground
speed in tabs). The time panel opens on ``utc`` for one flight and on ``flight_time`` when flights are overlaid.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from windscope.replay.paths import WIND_PLOTS, EntityPaths

if TYPE_CHECKING:
    import rerun.blueprint as rrb

__all__ = ["FLIGHT_TIME", "UTC", "replay_blueprint"]

UTC = "utc"
FLIGHT_TIME = "flight_time"

_MARGIN = 0.02  # of the flight's duration, on either side of the plots' x range

# (plot path, tab title) of the multi-series plots, grouped as they share a tab strip.
_PLOT_TABS = (
    (("drag/global", "drag, global ENU (N)"), ("drag/body", "drag, body FLU (N)")),
    (("rotors", "rotors"), ("attitude", "attitude (deg)"), ("ground_speed", "ground speed (m/s)")),
)


def replay_blueprint(
    flights: Sequence[EntityPaths], duration_s: float, *, map_zoom: float | None = None, notes_first: bool = False
) -> rrb.Blueprint:
    """The viewer layout for these flights (one: the contract's paths; several: overlaid on ``flight_time``).

    Args:
        flights: the entity paths of each flight, in order.
        duration_s: the longest flight's duration: the plots show that much time up to the cursor.
        map_zoom: web-map zoom level that fits the tracks (None: the viewer's own choice).
        notes_first: open the notes tab (what the flight lacks) instead of the map, for flights with little data.
    """
    import rerun as rr
    import rerun.blueprint as rrb

    # Every plot's x axis spans a flight's duration up to the time cursor (relative bounds work on both timelines),
    # so all plots show the same stretch of time and follow the cursor together.
    whole = rr.TimeRange(
        start=rr.TimeRangeBoundary.cursor_relative(seconds=-duration_s * (1 + _MARGIN)),
        end=rr.TimeRangeBoundary.cursor_relative(seconds=duration_s * _MARGIN),
    )

    def plot(origin: str, name: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=origin, name=name, axis_x=rrb.TimeAxis(view_range=whole))

    wind = {part: plot(f"plots/wind/{part}", f"{title} ({unit})") for part, title, unit in WIND_PLOTS}
    plots = [rrb.Tabs(*(plot(f"plots/{path}", title) for path, title in group)) for group in _PLOT_TABS]
    series = rrb.Vertical(
        wind["east"], wind["north"], rrb.Tabs(wind["speed"], wind["direction"]), *plots, name="time series"
    )
    notes_titles = [_titled("notes", f) for f in flights]
    notes = [rrb.TextDocumentView(origin=f.notes, name=t) for f, t in zip(flights, notes_titles, strict=True)]
    below = rrb.Tabs(
        rrb.MapView(origin="map", name="map", zoom=map_zoom),
        *(rrb.TensorView(origin=f.histogram, name=_titled("body drag histogram", f)) for f in flights),
        *notes,
        active_tab=notes_titles[0] if notes_first else 0,
    )
    scene = rrb.Vertical(rrb.Spatial3DView(origin="world", name="3D"), below, row_shares=[3, 2])
    overlay = len(flights) > 1
    return rrb.Blueprint(
        rrb.Horizontal(scene, series, column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=FLIGHT_TIME if overlay else UTC, play_state="following"),
    )


def _titled(title: str, flight: EntityPaths) -> str:
    return title if flight.tag is None else f"{title} {flight.tag}"
