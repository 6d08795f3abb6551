"""Entity paths of a replay (DESIGN.md contract), shared by the logging and the blueprint.

One flight uses the contract's paths as they are: ``world/drone`` (its position), ``world/drone/body`` (its attitude
and quadrotor shape), ``world/trajectory``, ``world/stations/<id>`` and ``world/stations/<id>/wind``,
``world/drone/wind/<source>`` (a model id or ``truth``), ``plots/...`` for time series, ``map/...`` for GNSS,
``histogram/drag_body`` and ``notes``. The attitude sits one level below the position so that the wind arrows under
``world/drone/wind/`` are drawn at the drone but in the ENU frame, not turned with the body.

Several flights overlaid: each flight's world, map, histogram and notes entities sit under ``<root>/<flight>/...``
and its time series under ``plots/<plot>/<flight>/...``, so one view of a plot holds every flight.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["WIND_PLOTS", "EntityPaths"]

# Wind plots per source: (path part, title, unit).
WIND_PLOTS = (
    ("east", "wind east", "m/s"),
    ("north", "wind north", "m/s"),
    ("speed", "wind speed", "m/s"),
    ("direction", "wind direction (from)", "deg"),
)


@dataclass(frozen=True)
class EntityPaths:
    """The entity paths of one flight; ``tag`` is None for a single flight, the flight id in an overlay."""

    tag: str | None = None

    def _world(self, rest: str) -> str:
        return f"world/{rest}" if self.tag is None else f"world/{self.tag}/{rest}"

    def _under(self, root: str) -> str:
        return root if self.tag is None else f"{root}/{self.tag}"

    @property
    def drone(self) -> str:
        """Translation of the drone (ENU position)."""
        return self._world("drone")

    @property
    def body(self) -> str:
        """Rotation of the drone (attitude); the quadrotor shape is drawn below it."""
        return f"{self.drone}/body"

    @property
    def trajectory(self) -> str:
        """The flight path as one line strip."""
        return self._world("trajectory")

    def station(self, station: str) -> str:
        """A station's marker (placed by a static translation)."""
        return self._world(f"stations/{station}")

    def station_wind(self, station: str) -> str:
        """A station's measured wind as an arrow at the station."""
        return f"{self.station(station)}/wind"

    def drone_wind(self, source: str) -> str:
        """A wind estimate (model id) or the true wind as an arrow at the drone."""
        return f"{self.drone}/wind/{source}"

    def wind_plot(self, plot: str, source: str) -> str:
        """One source's series in a wind plot (``east``, ``north``, ``speed``, ``direction``)."""
        return f"{self._under(f'plots/wind/{plot}')}/{source}"

    def plot(self, name: str) -> str:
        """A multi-series plot: ``drag/global``, ``drag/body``, ``rotors``, ``attitude``, ``ground_speed``."""
        return self._under(f"plots/{name}")

    def map(self, name: str) -> str:
        """A map layer: ``track``, ``drone``, ``stations``."""
        return f"map/{name}" if self.tag is None else f"map/{self.tag}/{name}"

    @property
    def histogram(self) -> str:
        """The flight's body-frame drag histogram."""
        return self._under("histogram/drag_body")

    @property
    def notes(self) -> str:
        """What the flight has and what it lacks, as a text document."""
        return self._under("notes")
