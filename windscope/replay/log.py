"""Logging one flight into a rerun recording: one ``_log_<signal>`` per signal, whole columns with ``send_columns``.

Every time-varying signal is sent as one chunk per entity with two timelines: ``utc`` (timestamp) and
``flight_time`` (duration since the flight's first sample, the common axis when flights are overlaid). Things that
do not change (the world's axes, the quadrotor shape, the trajectory, station positions, the GNSS track, the
histogram, the notes, the series' names and colours) are logged once with ``static=True``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from windscope.replay.blueprint import FLIGHT_TIME, UTC
from windscope.replay.data import SIGMA_COLUMNS, TRUTH, FlightData, Series, wind_direction_from
from windscope.replay.paths import EntityPaths

if TYPE_CHECKING:
    import rerun as rr

__all__ = ["STATION_COLOURS", "TRAJECTORY_COLOUR", "TRUTH_COLOUR", "log_flight", "quaternions_xyzw", "source_colours"]

Array = npt.NDArray[np.float64]

# Colours (RGB) per kind of source: stations in blues, truth in green, models in warm colours.
STATION_COLOURS = ((66, 135, 245), (0, 191, 255), (100, 149, 237), (135, 206, 250))
TRUTH_COLOUR = (46, 204, 113)
_MODEL_COLOURS = ((255, 140, 0), (231, 76, 60), (155, 89, 182), (241, 196, 15))
_AXIS_COLOURS = ((231, 76, 60), (46, 204, 113), (52, 152, 219))
_ROTOR_COLOURS = ((231, 76, 60), (46, 204, 113), (52, 152, 219), (241, 196, 15), (155, 89, 182), (26, 188, 156))
_DRONE_COLOUR = (236, 240, 241)
# Rotor discs: the front pair orange, the rear pair grey, so the heading reads at a glance.
_DISC_COLOURS = ((230, 126, 34), (230, 126, 34), (127, 140, 141), (127, 140, 141))
TRAJECTORY_COLOUR = (149, 165, 166)

# The drone is drawn at 1/25 of the scene's horizontal extent (at least its real size, about 0.5 m across), so that
# it stays visible next to a trajectory of tens to hundreds of metres.
_DRONE_SCALE = 1 / 25
_DRONE_MIN_ARM_M = 0.25
_ROTOR_RADIUS = 0.45  # of the arm length
_STATION_RADIUS_M = 0.6
_ARROW_RADIUS_M = 0.15


def quaternions_xyzw(roll: Array, pitch: Array, yaw: Array) -> Array:
    """Quaternions (x, y, z, w) of ``Rz(yaw) Ry(pitch) Rx(roll)``: the FLU body's attitude in ENU."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.column_stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def _times(series: Series, start_utc_ns: int) -> list[Any]:
    import rerun as rr

    return [
        rr.TimeColumn(UTC, timestamp=series.utc_ns.view("datetime64[ns]")),
        rr.TimeColumn(FLIGHT_TIME, duration=(series.utc_ns - start_utc_ns).view("timedelta64[ns]")),
    ]


class _Logger:
    """Sends one flight's columns to one recording under one set of entity paths."""

    def __init__(self, rec: rr.RecordingStream, data: FlightData, paths: EntityPaths) -> None:
        self.rec = rec
        self.data = data
        self.paths = paths
        self.rows = 0

    def send(self, entity: str, series: Series, columns: Any) -> None:
        import rerun as rr

        rr.send_columns(entity, indexes=_times(series, self.data.start_utc_ns), columns=columns, recording=self.rec)
        self.rows += len(series)

    def scalars(self, entity: str, series: Series, values: Array, names: Sequence[str], colours: Sequence[Any]) -> None:
        import rerun as rr

        if len(series) == 0:
            return
        self.rec.log(entity, rr.SeriesLines(names=self.named(names), colors=colours), static=True)
        self.send(entity, series, rr.Scalars.columns(scalars=values))

    def named(self, names: Sequence[str]) -> list[str]:
        return list(names) if self.paths.tag is None else [f"{self.paths.tag} {n}" for n in names]


def source_colours(data: FlightData) -> dict[str, tuple[int, int, int]]:
    """RGB colour of each wind source: stations in blues, models in warm colours, truth in green."""
    colours = {s.id: STATION_COLOURS[i % len(STATION_COLOURS)] for i, s in enumerate(data.stations)}
    models = [m for m in data.winds_at_drone if m != TRUTH]
    colours.update({m: _MODEL_COLOURS[i % len(_MODEL_COLOURS)] for i, m in enumerate(models)})
    colours[TRUTH] = TRUTH_COLOUR
    return colours


def _arm_length(data: FlightData) -> float:
    if len(data.position) == 0:
        return _DRONE_MIN_ARM_M
    horizontal = data.position.values[:, :2]
    extent = float(np.nanmax(np.ptp(horizontal[np.isfinite(horizontal).all(axis=1)], axis=0), initial=0.0))
    return max(_DRONE_MIN_ARM_M, extent * _DRONE_SCALE / 2)


def _log_scene(log: _Logger) -> None:
    import rerun as rr

    rec, paths, data = log.rec, log.paths, log.data
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    arm = _arm_length(data)
    tips = arm * np.array([[1, 1, 0], [1, -1, 0], [-1, -1, 0], [-1, 1, 0]]) / np.sqrt(2)  # front left, front right...
    rec.log(
        f"{paths.body}/frame",
        rr.LineStrips3D([[tips[0], tips[2]], [tips[1], tips[3]]], radii=arm * 0.06, colors=_DRONE_COLOUR),
        static=True,
    )
    rotor = arm * _ROTOR_RADIUS
    rec.log(
        f"{paths.body}/rotors",
        rr.Ellipsoids3D(
            centers=tips, half_sizes=[[rotor, rotor, rotor * 0.08]] * 4, colors=_DISC_COLOURS, fill_mode="solid"
        ),
        static=True,
    )
    rec.log(f"{paths.body}/nose", rr.Arrows3D(vectors=[[arm * 1.3, 0, 0]], colors=(231, 76, 60)), static=True)
    if len(data.position):
        keep = np.isfinite(data.position.values).all(axis=1)
        rec.log(
            paths.trajectory,
            rr.LineStrips3D([data.position.values[keep]], radii=arm * 0.03, colors=TRAJECTORY_COLOUR),
            static=True,
        )
    colours = source_colours(data)
    for station in data.stations:
        rec.log(station_path := paths.station(station.id), rr.Transform3D(translation=station.position), static=True)
        rec.log(
            station_path,
            rr.Points3D([[0, 0, 0]], radii=_STATION_RADIUS_M, colors=colours[station.id], labels=station.id),
            static=True,
        )


def _log_pose(log: _Logger) -> None:
    import rerun as rr

    data = log.data
    if len(data.position):
        log.send(log.paths.drone, data.position, rr.Transform3D.columns(translation=data.position.values))
    if len(data.attitude):
        roll, pitch, yaw = (data.attitude.values[:, j] for j in range(3))
        log.send(log.paths.body, data.attitude, rr.Transform3D.columns(quaternion=quaternions_xyzw(roll, pitch, yaw)))


def _arrows(wind: Series) -> Array:
    return np.column_stack([wind.values[:, 0], wind.values[:, 1], np.zeros(len(wind))])


def _log_wind_arrows(log: _Logger) -> None:
    import rerun as rr

    colours = source_colours(log.data)
    for station in log.data.stations:
        if len(station.wind):
            log.rec.log(
                log.paths.station_wind(station.id), rr.Arrows3D.from_fields(colors=colours[station.id]), static=True
            )
            log.send(
                log.paths.station_wind(station.id),
                station.wind,
                rr.Arrows3D.columns(vectors=_arrows(station.wind), radii=np.full(len(station.wind), _ARROW_RADIUS_M)),
            )
    for source, wind in log.data.winds_at_drone.items():
        log.rec.log(log.paths.drone_wind(source), rr.Arrows3D.from_fields(colors=colours[source]), static=True)
        log.send(
            log.paths.drone_wind(source),
            wind,
            rr.Arrows3D.columns(vectors=_arrows(wind), radii=np.full(len(wind), _ARROW_RADIUS_M)),
        )


def _log_wind_plots(log: _Logger) -> None:
    colours = source_colours(log.data)
    sources = [(s.id, s.wind) for s in log.data.stations] + list(log.data.winds_at_drone.items())
    for source, wind in sources:
        e, n = wind.values[:, 0], wind.values[:, 1]
        values = {"east": e, "north": n, "speed": np.hypot(e, n), "direction": wind_direction_from(e, n)}
        for plot, column in values.items():
            log.scalars(log.paths.wind_plot(plot, source), wind, column, [source], [colours[source]])
        if all(c in wind.names for c in SIGMA_COLUMNS) and np.isfinite(wind.column(SIGMA_COLUMNS[0])).any():
            _log_band(log, source, wind, colours[source])


def _log_band(log: _Logger, source: str, wind: Series, colour: tuple[int, int, int]) -> None:
    """A model's estimate +-2 sigma as two thin lines beside its east and north series (rerun has no filled band)."""
    faint = (*colour, 110)
    for plot, axis in (("east", 0), ("north", 1)):
        centre, sigma = wind.values[:, axis], wind.column(SIGMA_COLUMNS[axis])
        bounds = np.column_stack([centre - 2.0 * sigma, centre + 2.0 * sigma])
        names = [f"{source} -2 sigma", f"{source} +2 sigma"]
        log.scalars(log.paths.wind_plot(plot, f"{source}/band"), wind, bounds, names, [faint, faint])


def _log_vehicle_plots(log: _Logger) -> None:
    data = log.data
    log.scalars(
        log.paths.plot("drag/global"), data.drag_global, data.drag_global.values, ("e", "n", "u"), _AXIS_COLOURS
    )
    log.scalars(log.paths.plot("drag/body"), data.drag_body, data.drag_body.values, ("bx", "by", "bz"), _AXIS_COLOURS)
    rotors = data.rotors
    log.scalars(log.paths.plot("rotors"), rotors, rotors.values, rotors.names, _ROTOR_COLOURS[: len(rotors.names)])
    attitude = np.rad2deg(data.attitude.values)
    log.scalars(log.paths.plot("attitude"), data.attitude, attitude, ("roll", "pitch", "yaw"), _AXIS_COLOURS)
    speed = np.hypot(data.ground_speed.values[:, 0], data.ground_speed.values[:, 1])
    log.scalars(log.paths.plot("ground_speed"), data.ground_speed, speed, ("ground speed",), [_DRONE_COLOUR])


def _log_map(log: _Logger) -> None:
    import rerun as rr

    from windscope.physics import enu_to_geodetic

    data, paths = log.data, log.paths
    if len(data.track):
        lat_lon = data.track.values
        log.rec.log(
            paths.map("track"),
            rr.GeoLineStrings(lat_lon=[lat_lon], colors=TRAJECTORY_COLOUR, radii=rr.Radius.ui_points(1.5)),
            static=True,
        )
        log.rec.log(
            paths.map("drone"),
            rr.GeoPoints.from_fields(colors=_DRONE_COLOUR, radii=rr.Radius.ui_points(7.0)),
            static=True,
        )
        log.send(paths.map("drone"), data.track, rr.GeoPoints.columns(positions=lat_lon))
    if data.site is not None and data.stations:
        enu = np.array([s.position for s in data.stations], dtype=np.float64)
        lat, lon, _ = enu_to_geodetic(enu, data.site)
        colours = source_colours(data)
        log.rec.log(
            paths.map("stations"),
            rr.GeoPoints(
                lat_lon=np.column_stack([lat, lon]),
                colors=[colours[s.id] for s in data.stations],
                radii=rr.Radius.ui_points(9.0),
            ),
            static=True,
        )


def _log_histogram(log: _Logger) -> None:
    import rerun as rr

    histogram = log.data.histogram
    if histogram is None:
        return
    # Rows are drag_by from high to low and columns drag_bx from low to high, so the image reads like a plot.
    image = histogram.counts.T[::-1]
    # The colour map spans the counts (the default is the whole int64 range, which shows nothing).
    tensor = rr.Tensor(image, dim_names=("drag_by", "drag_bx"), value_range=(0, max(int(image.max()), 1)))
    log.rec.log(log.paths.histogram, tensor, static=True)


def _notes(log: _Logger, shown: Sequence[str]) -> str:
    data = log.data
    start = np.datetime64(data.start_utc_ns, "ns").astype("datetime64[s]")
    lines = [f"# {data.campaign} / {data.flight}", "", f"Starts {start} UTC; {log.rows:,} rows logged.", ""]
    lines += ["## Shown", "", *(f"- {s}" for s in shown), ""]
    lines += ["## Missing", "", *(f"- {m}" for m in data.missing or ("nothing: every signal is here",)), ""]
    if data.histogram is not None:
        h = data.histogram
        lines += [
            "## Body drag histogram",
            "",
            f"drag_bx {h.bx_edges[0]:.2f} to {h.bx_edges[-1]:.2f} N (left to right), "
            f"drag_by {h.by_edges[0]:.2f} to {h.by_edges[-1]:.2f} N (bottom to top), "
            f"{len(h.bx_edges) - 1} bins per axis, {int(h.counts.sum()):,} airborne state rows.",
            "",
        ]
    if data.notes:
        lines += ["## Ingest warnings", "", *(f"- {n}" for n in data.notes), ""]
    return "\n".join(lines)


def _shown(data: FlightData) -> list[str]:
    shown = []
    if len(data.position):
        shown.append(f"position and map track ({len(data.position):,} fixes)")
    if len(data.attitude):
        shown.append(f"attitude ({len(data.attitude):,} samples)")
    if len(data.rotors):
        shown.append(f"rotors: {', '.join(data.rotors.names)} ({len(data.rotors):,} samples)")
    shown += [f"station {s.id} wind ({len(s.wind):,} samples)" for s in data.stations if len(s.wind)]
    shown += [f"wind at the drone: {source} ({len(w):,} rows)" for source, w in data.winds_at_drone.items()]
    if data.histogram is not None:
        shown.append("global and body drag, body-drag histogram")
    return shown


def log_flight(rec: rr.RecordingStream, data: FlightData, paths: EntityPaths | None = None) -> int:
    """Log one flight into ``rec`` under ``paths`` (default: the single-flight contract paths).

    Returns:
        The number of time-indexed rows sent (static entities not counted).
    """
    import rerun as rr

    log = _Logger(rec, data, paths or EntityPaths())
    _log_scene(log)
    _log_pose(log)
    _log_wind_arrows(log)
    _log_wind_plots(log)
    _log_vehicle_plots(log)
    _log_map(log)
    _log_histogram(log)
    rec.log(log.paths.notes, rr.TextDocument(_notes(log, _shown(data)), media_type="text/markdown"), static=True)
    return log.rows
