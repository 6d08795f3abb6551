"""What a replay shows of one flight, read from the warehouse into numpy columns (no rerun here).

Sources, all through the store's public readers:

- raw streams (``position``, ``attitude``, ``gnss``, ``rotors``, ``wind_ref``) at their own rates: the pose, the
  map track, rotor speeds (or motor outputs when there is no RPM logger), attitude, ground speed, station winds;
- the ``state`` view (truth at the drone, when the warehouse was viewed with ``--truth``) and the ``features`` view
  (global and body drag, the body-drag histogram), on the state grid;
- the ``predictions`` table (DESIGN.md contract: ``campaign, flight, model, utc_ns, wind_e, wind_n, split`` and the
  one-sigma ``wind_e_std, wind_n_std``): the estimated wind of each requested model, with its uncertainty (NaN for
  a model without a calibration).

Whatever a flight lacks is listed in :attr:`FlightData.missing`, in words, so the viewer can say it.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc

from windscope.errors import WarehouseError
from windscope.schemas.campaign import CampaignFacts
from windscope.store.catalog import campaign_facts, catalog, committed_flights, open_warehouse
from windscope.store.layout import Warehouse
from windscope.store.tables import open_table, read_table

__all__ = [
    "SIGMA_COLUMNS",
    "TRUTH",
    "FlightData",
    "Histogram",
    "Series",
    "Station",
    "load_flight",
    "model_id",
    "wind_direction_from",
]

TRUTH = "truth"
# A model's one-sigma columns in its wind series (windscope.models.uncertainty), shown as a +-2 sigma band.
SIGMA_COLUMNS = ("wind_e_std", "wind_n_std")
# Clock methods that put a device on GNSS time (windscope.ingest readers); without one, utc is a logger's clock.
_GNSS_TIME_METHODS = ("gps-week-ms", "gnss-epoch", "gps-utc-usec")
_MIN_FIX = 2
_ROTORS = 8
# One flight has a few thousand state rows: 40 bins per axis keep most occupied bins above one count.
_HISTOGRAM_BINS = 40

Array = npt.NDArray[np.float64]
Times = npt.NDArray[np.int64]


@dataclass(frozen=True)
class Series:
    """Columns sampled at the same UTC stamps: ``values[:, j]`` is ``names[j]`` (NaN where the source had none)."""

    utc_ns: Times
    values: Array
    names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.utc_ns)

    def column(self, name: str) -> Array:
        """One column by name."""
        return self.values[:, self.names.index(name)]


@dataclass(frozen=True)
class Station:
    """A ground anemometer: its ENU position (m, from the site origin) and its wind samples (``wind_e, wind_n``)."""

    id: str
    position: tuple[float, float, float]
    wind: Series


@dataclass(frozen=True)
class Histogram:
    """Counts of the flight's airborne state rows per (drag_bx, drag_by) bin; ``counts[i, j]``: bx bin i, by bin j."""

    counts: npt.NDArray[np.int64]
    bx_edges: Array
    by_edges: Array


@dataclass(frozen=True)
class FlightData:
    """Everything a replay logs of one flight. Empty series (length 0) mean the flight has none of that signal."""

    campaign: str
    flight: str
    start_utc_ns: int
    end_utc_ns: int
    position: Series
    attitude: Series
    track: Series
    ground_speed: Series
    rotors: Series
    stations: tuple[Station, ...]
    drag_global: Series
    drag_body: Series
    winds_at_drone: dict[str, Series]
    histogram: Histogram | None
    site: tuple[float, float, float] | None
    missing: tuple[str, ...]
    notes: tuple[str, ...] = field(default=())

    @property
    def duration_ns(self) -> int:
        """From the first to the last sample of any series."""
        return self.end_utc_ns - self.start_utc_ns

    @property
    def rows(self) -> int:
        """Rows of every series together (what a replay sends)."""
        series = [self.position, self.attitude, self.track, self.ground_speed, self.rotors, self.drag_global]
        series += [self.drag_body, *self.winds_at_drone.values(), *(s.wind for s in self.stations)]
        return sum(len(s) for s in series)


def wind_direction_from(wind_e: Array, wind_n: Array) -> Array:
    """Meteorological direction (deg clockwise from true North, in [0, 360)) the wind comes from; NaN when calm."""
    direction = np.mod(np.rad2deg(np.arctan2(-wind_e, -wind_n)), 360.0)
    return np.where(np.hypot(wind_e, wind_n) > 0, direction, np.nan)


def model_id(model_dir: str | Path) -> str:
    """The id of a model folder: the ``id`` of its ``config.json`` (the id its predictions are stored under).

    Raises:
        WarehouseError: no readable ``config.json`` with an id there.
    """
    config = Path(model_dir) / "config.json"
    try:
        document = json.loads(config.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise WarehouseError(f"{config}: no config.json; give a model folder written by `windscope train`") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise WarehouseError(f"{config}: cannot be read ({err}); retrain or give another model folder") from None
    identity = document.get("id") if isinstance(document, dict) else None
    if not isinstance(identity, str) or not identity:
        raise WarehouseError(f"{config}: no model id (key 'id'); give a model folder written by `windscope train`")
    return identity


def _empty(names: Sequence[str]) -> Series:
    return Series(np.empty(0, np.int64), np.empty((0, len(names))), tuple(names))


def _series(table: pa.Table, names: Sequence[str]) -> Series:
    if table.num_rows == 0:
        return _empty(names)
    table = table.sort_by("utc_ns")
    values = np.column_stack([table[n].to_numpy(zero_copy_only=False).astype(np.float64) for n in names])
    return Series(table["utc_ns"].to_numpy().astype(np.int64), values, tuple(names))


def _of_source(table: pa.Table, source: str) -> pa.Table:
    return table.filter(pc.equal(table["source"], source))


def _best_gnss_source(position: pa.Table) -> str | None:
    """The position source with the best median horizontal accuracy (the one the ``state`` view uses)."""
    sources: list[str] = sorted(set(position["source"].to_pylist()))
    if not sources:
        return None

    def accuracy(source: str) -> float:
        h_acc = _of_source(position, source)["h_acc"].to_numpy(zero_copy_only=False).astype(np.float64)
        known = h_acc[np.isfinite(h_acc)]
        return float(np.median(known)) if known.size else float("inf")

    best: str = min(sources, key=lambda s: (accuracy(s), -_of_source(position, s).num_rows, s))
    return best


def _view_rows(wh: Warehouse, view: str, campaign: str, flight: str) -> pa.Table | None:
    dt = open_table(wh, view)
    if dt is None:
        return None
    where = (pc.field("campaign") == campaign) & (pc.field("flight") == flight)
    return dt.to_pyarrow_dataset().to_table(filter=where).sort_by("utc_ns")


def _has_values(table: pa.Table, names: Sequence[str]) -> bool:
    return (
        table.num_rows > 0 and all(n in table.schema.names for n in names) and table[names[0]].null_count < len(table)
    )


def _rotors(rotors: pa.Table, missing: list[str]) -> Series:
    for prefix in ("rpm", "pwm"):
        for source in sorted(set(rotors["source"].to_pylist())):
            rows = _of_source(rotors, source)
            names = [f"{prefix}_{i}" for i in range(1, _ROTORS + 1) if rows[f"{prefix}_{i}"].null_count < rows.num_rows]
            if names:
                if prefix == "pwm":
                    missing.append("rotor speeds: no RPM logger; the rotors plot shows motor outputs (PWM, us)")
                return _series(rows, names)
    missing.append("rotor speeds: no RPM logger and no motor outputs")
    return _empty(["rpm_1"])


def _station_winds(facts: CampaignFacts, wind_ref: pa.Table, missing: list[str]) -> tuple[Station, ...]:
    if not facts.stations:
        missing.append("stations: the campaign has no ground anemometers")
        return ()
    stations = []
    for station in facts.stations:
        wind = _series(_of_source(wind_ref, station.id), ["wind_e", "wind_n"])
        if len(wind) == 0:
            missing.append(f"station {station.id}: no wind samples in this flight")
        stations.append(Station(station.id, station.position, wind))
    return tuple(stations)


def _histogram(drag_body: Series, airborne: npt.NDArray[np.bool_]) -> Histogram | None:
    """Airborne rows only: on the ground the rotor thrust does not balance the weight and eq 2.3 gives no drag."""
    bx, by = drag_body.column("drag_bx"), drag_body.column("drag_by")
    keep = airborne & np.isfinite(bx) & np.isfinite(by)
    if not keep.any():
        return None
    counts, bx_edges, by_edges = np.histogram2d(bx[keep], by[keep], bins=_HISTOGRAM_BINS)
    return Histogram(counts.astype(np.int64), bx_edges, by_edges)


def _airborne(features: pa.Table) -> npt.NDArray[np.bool_]:
    """The features view's airborne flag per row, in time order (null, without rotor speeds, is not airborne)."""
    flags = features.sort_by("utc_ns")["airborne"].fill_null(False)
    return np.asarray(flags.to_numpy(zero_copy_only=False), dtype=np.bool_)


def _predictions(wh: Warehouse, campaign: str, flight: str, models: Sequence[str]) -> dict[str, Series]:
    if not models:
        return {}
    # The models' table is read only when models are asked for: a replay without them needs nothing of models/.
    from windscope.store.predictions import read_predictions

    out = {}
    for model in models:
        series = _series(read_predictions(wh, campaign, flight, model), ["wind_e", "wind_n", *SIGMA_COLUMNS])
        if len(series) == 0:
            raise WarehouseError(
                f"{wh.uri}: model {model!r} has no predictions for flight {campaign}/{flight}; run `windscope predict "
                f"--warehouse {wh.uri} --model DIR --flights {flight}` first"
            )
        out[model] = series
    return out


def _clock_notes(wh: Warehouse, campaign: str, flight: str) -> tuple[list[str], list[str]]:
    """Missing GNSS time and the ingest warnings of the flight's devices."""
    devices = catalog(wh)["campaigns"][campaign]["flights"][flight]["devices"]
    methods = {device: (facts["clock"] or {}).get("method", "none") for device, facts in devices.items()}
    missing = []
    if not any(method in _GNSS_TIME_METHODS for method in methods.values()):
        clocks = ", ".join(f"{device} {method}" for device, method in sorted(methods.items()))
        missing.append(f"GNSS time: no device logged it; the utc timeline follows the devices' own clocks ({clocks})")
    notes = [f"{device}: {w}" for device, facts in sorted(devices.items()) for w in facts["warnings"]]
    return missing, notes


def resolve_flight(wh: Warehouse, flight: str, campaign: str | None) -> tuple[str, str]:
    """The (campaign, flight) pair a flight id names.

    Raises:
        WarehouseError: the flight is not in the warehouse, or it is in several campaigns and none was given.
    """
    known = committed_flights(wh)
    matches = sorted(c for c, f in known if f == flight and (campaign is None or c == campaign))
    if not matches:
        listed = ", ".join(sorted(f for c, f in known if campaign is None or c == campaign)[:8]) or "none"
        raise WarehouseError(
            f"{wh.uri}: no flight {flight!r}{'' if campaign is None else f' in campaign {campaign!r}'}; flights here "
            f"include {listed} (`windscope catalog --warehouse {wh.uri}` lists them all)"
        )
    if len(matches) > 1:
        raise WarehouseError(
            f"{wh.uri}: flight {flight!r} is in campaigns {', '.join(matches)}; choose one with --campaign"
        )
    return matches[0], flight


def load_flight(
    warehouse: str | Warehouse, flight: str, *, campaign: str | None = None, models: Sequence[str] = ()
) -> FlightData:
    """Read what a replay shows of one flight.

    Args:
        warehouse: the warehouse.
        flight: the flight id.
        campaign: its campaign (needed only when several campaigns have a flight of that id).
        models: model ids whose predictions to show (each must have predictions for this flight).

    Raises:
        WarehouseError: no such warehouse or flight, no views yet, or a model without predictions for the flight.
    """
    wh = open_warehouse(warehouse)
    campaign, flight = resolve_flight(wh, flight, campaign)
    facts = campaign_facts(wh, campaign)
    state = _view_rows(wh, "state", campaign, flight)
    features = _view_rows(wh, "features", campaign, flight)
    if state is None or features is None or state.num_rows == 0:
        raise WarehouseError(
            f"{wh.uri}: flight {campaign}/{flight} has no views yet; run `windscope views --warehouse {wh.uri}` first"
        )
    streams = {
        name: read_table(wh, name, flights=[(campaign, flight)])
        for name in ("position", "attitude", "gnss", "rotors", "wind_ref")
    }
    missing, notes = _clock_notes(wh, campaign, flight)

    source = _best_gnss_source(streams["position"])
    if source is None:
        missing.append("position: no GNSS fix, so no trajectory, map or ground speed")
        position = _empty(["pos_e", "pos_n", "pos_u"])
        track = _empty(["lat", "lon"])
        ground = _empty(["vel_e", "vel_n"])
    else:
        rows = _of_source(streams["position"], source)
        position = _series(rows, ["pos_e", "pos_n", "pos_u"])
        ground = _series(rows.filter(pc.is_valid(rows["vel_e"])), ["vel_e", "vel_n"])
        gnss = _of_source(streams["gnss"], source)
        track = _series(gnss.filter(pc.greater_equal(gnss["fix_type"], _MIN_FIX)), ["lat", "lon"])
    attitude = _series(streams["attitude"], ["roll", "pitch", "yaw"])
    if len(attitude) == 0:
        missing.append("attitude: none logged, so the drone is drawn level")
    rotors = _rotors(streams["rotors"], missing)
    stations = _station_winds(facts, streams["wind_ref"], missing)

    drag_global = _series(features, ["drag_e", "drag_n", "drag_u"])
    drag_body = _series(features, ["drag_bx", "drag_by", "drag_bz"])
    if features["drag_e"].null_count == features.num_rows:
        missing.append("drag: needs rotor speeds (RPM) and attitude; the drag plots and histogram are empty")
    winds = {}
    if _has_values(state, ["wind_true_e", "wind_true_n"]):
        winds[TRUTH] = _series(state.filter(pc.is_valid(state["wind_true_e"])), ["wind_true_e", "wind_true_n"])
    else:
        missing.append("truth: not a simulated flight, or views were built without --truth")
    winds.update(_predictions(wh, campaign, flight, models))
    if not models:
        missing.append("estimated wind: no --model given (`windscope predict` writes the predictions to show)")

    spans = [(int(s.utc_ns[0]), int(s.utc_ns[-1])) for s in (position, attitude, rotors) if len(s)]
    spans.append((int(state["utc_ns"][0].as_py()), int(state["utc_ns"][-1].as_py())))
    site = None if facts.site is None else (facts.site.lat, facts.site.lon, facts.site.alt)
    return FlightData(
        campaign=campaign,
        flight=flight,
        start_utc_ns=min(start for start, _ in spans),
        end_utc_ns=max(end for _, end in spans),
        position=position,
        attitude=attitude,
        track=track,
        ground_speed=ground,
        rotors=rotors,
        stations=stations,
        drag_global=drag_global,
        drag_body=drag_body,
        winds_at_drone=winds,
        histogram=_histogram(drag_body, _airborne(features)),
        site=site,
        missing=tuple(missing),
        notes=tuple(notes),
    )
