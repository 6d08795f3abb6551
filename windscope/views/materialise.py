"""Writing the feature views of a warehouse to Delta (CLI: ``windscope views --warehouse WH``).

Each view is a Delta table ``WH/tables/<view>/`` partitioned by campaign and flight, holding committed flights only
(those in the catalog). :func:`materialise_views` rewrites all three; the commit metadata records the catalog
version and the parameters they were built from. Flights are processed one at a time, in one pass: a flight's
streams are read once, its ``state`` (:mod:`windscope.views.state`), ``features`` (:mod:`windscope.views.features`)
and candidate windows (:mod:`windscope.views.examples`) are built in memory, and its rows are committed a few
flights per commit (the first commit of a view replaces the table, the rest append; the last carries
``"final": true``). Memory is bounded by a few flights, not by the campaign; a run is complete when the last
commit of each view lands. The ``examples`` are split, rotated and reduced once every flight's windows are known.

Simulated campaigns: ``truth_dirs`` maps a campaign name to its folder (or its ``truth/`` folder); the warehouse
does not record where a campaign folder was. With it, ``state`` gets the true wind at the drone and the true drag,
and ``features`` the errors of each drag estimate.

The warehouse is read only through :mod:`windscope.store`'s readers (catalog, campaign facts, tables); nothing here
touches the ingest pipeline.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as pads
from deltalake import CommitProperties, write_deltalake

from windscope.errors import CampaignError, WarehouseError
from windscope.ingest.common import Progress
from windscope.schemas.views import SPLITS, examples_schema, features_schema, state_schema
from windscope.store.catalog import campaign_facts, committed_flights, open_warehouse
from windscope.store.layout import CATALOG, PARTITION_COLUMNS, Warehouse
from windscope.store.seal import seal
from windscope.store.tables import committed_versions, open_committed, open_table
from windscope.views._frames import Array, as_frame, column
from windscope.views.examples import FlightWindows, build_examples, flight_windows, split_test_flights
from windscope.views.features import flight_features
from windscope.views.histograms import write_histograms
from windscope.views.state import STATE_STREAMS, flight_state, read_truth

__all__ = ["ViewsSummary", "materialise_views"]


# deltalake's partitioned writer keeps every open partition in memory until the commit (several MB each).
_FLIGHTS_PER_COMMIT = 12


@dataclass(frozen=True)
class ViewsSummary:
    """What :func:`materialise_views` wrote.

    Attributes:
        warehouse: the warehouse URI.
        flights: ``campaign/flight`` of every flight in the views.
        rows: rows per view.
        splits: examples per split.
        test_flights: the test flights per campaign, and whether they were named or chosen.
        reference: the reference station (target) per campaign.
        table_versions: the Delta version of each view just written.
        windows: candidate windows, windows kept as examples, and those not kept by reason.
        drag_rmse: RMSE against the simulator's true drag over airborne rows, per estimate and axis, with the
            number of samples (simulated campaigns only).
        histograms: files written to ``histogram_dir``.
        warnings: what to know about the result.
        seconds: wall time per stage (state: reading and resampling the streams and writing ``state``; features:
            the physics, the windows and writing ``features``; examples: splits, reduction and writing them).
    """

    warehouse: str
    flights: tuple[str, ...]
    rows: dict[str, int]
    splits: dict[str, int]
    test_flights: dict[str, dict[str, Any]]
    reference: dict[str, str | None]
    table_versions: dict[str, int]
    windows: dict[str, int]
    drag_rmse: dict[str, dict[str, float]]
    histograms: tuple[str, ...]
    warnings: tuple[str, ...]
    seconds: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (``windscope views --json``)."""
        return asdict(self)


@dataclass(frozen=True)
class _Campaign:
    """What the views need of a campaign: its facts and, for a simulated one, where its truth is."""

    name: str
    stations: tuple[str, ...]
    mass: float
    thrust_constant: float
    test_flights: tuple[str, ...]
    truth: Path | None

    @property
    def reference(self) -> str | None:
        """The station whose wind is the target: the campaign's first."""
        return self.stations[0] if self.stations else None


def _truth_file(folder: Path) -> Path:
    for candidate in (folder / "wind.parquet", folder / "truth" / "wind.parquet"):
        if candidate.is_file():
            return candidate
    raise CampaignError(
        f"{folder}: no wind.parquet here nor in {folder / 'truth'}; give the simulated campaign's folder "
        "(the one with campaign.toml and truth/)"
    )


def _campaigns(
    wh: Warehouse, names: set[str], truth_dirs: Mapping[str, str | os.PathLike[str]]
) -> dict[str, _Campaign]:
    unknown = sorted(set(truth_dirs) - names)
    if unknown:
        raise WarehouseError(
            f"{wh.uri}: truth given for campaign(s) {', '.join(unknown)} that are not in the warehouse; "
            f"campaigns here: {', '.join(sorted(names)) or 'none'}"
        )
    out = {}
    for name in sorted(names):
        facts = campaign_facts(wh, name)
        out[name] = _Campaign(
            name=name,
            stations=tuple(s.id for s in facts.stations),
            mass=facts.vehicle.mass_kg,
            thrust_constant=facts.vehicle.thrust_constant,
            test_flights=facts.test_flights,
            truth=_truth_file(Path(truth_dirs[name])) if name in truth_dirs else None,
        )
    return out


class _Streams:
    """The stream tables opened once; one flight's rows read on demand."""

    def __init__(self, warehouse: Warehouse) -> None:
        self._datasets: dict[str, pads.Dataset] = {}
        versions = committed_versions(warehouse)  # the versions the catalog vouches for, not a rewrite in progress
        for name in STATE_STREAMS:
            dt = open_committed(warehouse, name, versions)
            if dt is not None:
                self._datasets[name] = dt.to_pyarrow_dataset()

    def flight(self, campaign: str, flight: str) -> dict[str, pl.DataFrame]:
        """Stream name -> this flight's rows of the columns the state is made of (absent tables are left out)."""
        where = (pc.field("campaign") == campaign) & (pc.field("flight") == flight)
        return {
            name: as_frame(dataset.to_table(columns=list(STATE_STREAMS[name]), filter=where))
            for name, dataset in self._datasets.items()
        }


class _ViewWriter:
    """Replaces one view by flights' rows, committed ``_FLIGHTS_PER_COMMIT`` flights at a time.

    A full chunk is committed only when the next flight arrives, so that the last commit of a run is always the
    one marked final. The commit metadata says which part of how many flights each commit is.
    """

    def __init__(self, wh: Warehouse, name: str, schema: pa.Schema, metadata: Mapping[str, str]) -> None:
        self._wh, self._name, self._schema, self._metadata = wh, name, schema, metadata
        self._chunk: list[pa.RecordBatch] = []
        self._pending = 0
        self._flights = 0
        self._part = 0

    def add(self, frame: pl.DataFrame) -> None:
        """Queue one flight's rows."""
        if self._pending == _FLIGHTS_PER_COMMIT:
            self._commit(final=False)
        table: pa.Table = frame.select(self._schema.names).to_arrow().cast(self._schema)
        self._chunk.extend(table.to_batches())
        self._pending += 1
        self._flights += 1

    def close(self) -> int:
        """Commit what is queued (an empty table when no flight came); returns the table version that completes it."""
        self._commit(final=True)
        dt = open_table(self._wh, self._name)
        assert dt is not None  # just written
        return int(dt.version())

    def _commit(self, final: bool) -> None:
        self._part += 1
        part = {"part": self._part, "flights": self._flights, "final": final}
        write_deltalake(
            self._wh.table_uri(self._name),
            pa.Table.from_batches(self._chunk, schema=self._schema),
            partition_by=PARTITION_COLUMNS,
            mode="overwrite" if self._part == 1 else "append",
            schema_mode="overwrite" if self._part == 1 else None,
            storage_options=self._wh.storage_options or None,
            commit_properties=CommitProperties(
                custom_metadata={**self._metadata, "windscope.views_part": json.dumps(part)}
            ),
        )
        seal(self._wh, "views", tables=(self._name,))
        self._chunk.clear()
        self._pending = 0


def _per_flight(table: pa.Table) -> Iterator[pl.DataFrame]:
    for _, rows in as_frame(table).group_by(["campaign", "flight"], maintain_order=True):
        yield rows


def _rmse(errors: dict[str, list[Array]]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for key, parts in errors.items():
        values = np.concatenate(parts) if parts else np.zeros(0)
        values = values[np.isfinite(values)]
        if values.size:
            estimate, axis = key.rsplit("_err_", 1)
            out.setdefault(estimate, {})[axis] = round(float(np.sqrt(np.mean(values**2))), 4)
            out[estimate]["samples"] = float(values.size)
    return out


def _dropped(windows: Sequence[FlightWindows]) -> dict[str, int]:
    dropped: dict[str, int] = {}
    for w in windows:
        for reason, n in w.dropped.items():
            dropped[reason] = dropped.get(reason, 0) + n
    return dict(sorted(dropped.items()))


def materialise_views(
    warehouse: str | Warehouse,
    *,
    rate_hz: float = 4.0,
    cells: int = 300,
    rotations: int = 10,
    window: int = 10,
    seed: int = 0,
    histogram_dir: str | os.PathLike[str] | None = None,
    truth_dirs: Mapping[str, str | os.PathLike[str]] | None = None,
    progress: Progress | None = None,
) -> ViewsSummary:
    """Write the ``state``, ``features`` and ``examples`` views of a warehouse's committed flights.

    Backs ``windscope views --warehouse WH [--histogram]``.

    Args:
        warehouse: the warehouse location (or a :class:`Warehouse`).
        rate_hz: the resampling rate (the anemometer rate, 4 Hz in the thesis).
        cells: cells per axis of the (drag_bx, drag_by) reduction grid.
        rotations: rotations per window (k, including the original).
        window: rows per example (n); the target is row n-1 (T-1).
        seed: seed of the reduction's random choices.
        histogram_dir: where to write the body-drag histograms (PNG and Parquet); None: none.
        truth_dirs: campaign name -> simulated campaign folder (or its truth/ folder), for the "against truth"
            columns.
        progress: called with a line of text per step.

    Returns:
        A :class:`ViewsSummary`.

    Raises:
        WarehouseError: no warehouse there, a parameter out of range, truth for an unknown campaign, or damaged
            campaign facts.
        CampaignError: a truth folder without wind.parquet.
    """
    say = progress or (lambda _: None)
    for name, value, low in (("rate_hz", rate_hz, 0.0), ("cells", cells, 0), ("rotations", rotations, 0)):
        if not value > low:
            raise WarehouseError(f"views: {name} must be positive (got {value})")
    if window < 2:
        raise WarehouseError(f"views: window must be at least 2 rows so that T-1 exists (got {window})")
    wh = open_warehouse(warehouse)
    clock = time.perf_counter()
    seconds = {"state": 0.0, "features": 0.0}
    flights = sorted(committed_flights(wh))
    campaigns = _campaigns(wh, {c for c, _ in flights}, truth_dirs or {})
    stations = sorted({s for c in campaigns.values() for s in c.stations})
    catalog_dt = open_table(wh, CATALOG)
    metadata = {
        "windscope.views": json.dumps(
            {
                "catalog_version": None if catalog_dt is None else int(catalog_dt.version()),
                "rate_hz": rate_hz,
                "cells": cells,
                "rotations": rotations,
                "window": window,
                "seed": seed,
                "truth": sorted(c for c, v in campaigns.items() if v.truth is not None),
            },
            sort_keys=True,
        )
    }
    warnings: list[str] = []
    streams = _Streams(wh)
    rows = {"state": 0, "features": 0}
    written: list[str] = []
    windows: list[FlightWindows] = []
    errors: dict[str, list[Array]] = {}
    error_columns = [name for name in features_schema().names if "_err_" in name]
    state_writer = _ViewWriter(wh, "state", state_schema(stations), metadata)
    features_writer = _ViewWriter(wh, "features", features_schema(), metadata)
    for c, f in flights:
        started = time.perf_counter()
        say(f"state {c}/{f}")
        campaign = campaigns[c]
        truth = None if campaign.truth is None else read_truth(campaign.truth, f)
        state = flight_state(
            streams.flight(c, f),
            campaign=c,
            flight=f,
            stations=campaign.stations,
            station_columns=stations,
            rate_hz=rate_hz,
            truth=truth,
        )
        if state is None:
            warnings.append(f"{c}/{f}: no attitude or IMU samples; the flight has no state rows")
            seconds["state"] += time.perf_counter() - started
            continue
        rows["state"] += state.height
        written.append(f"{c}/{f}")
        state_writer.add(state)
        between = time.perf_counter()
        seconds["state"] += between - started
        say(f"features {c}/{f}")
        features = flight_features(state, mass_kg=campaign.mass, thrust_constant=campaign.thrust_constant)
        rows["features"] += features.height
        airborne = features["airborne"].fill_null(False).to_numpy()
        for name in error_columns:
            errors.setdefault(name, []).append(column(features, name)[airborne])
        windows.append(flight_windows(state, features, campaign.reference, window))
        features_writer.add(features)
        seconds["features"] += time.perf_counter() - between
    started = time.perf_counter()
    versions = {"state": state_writer.close()}
    between = time.perf_counter()
    seconds["state"] += between - started
    versions["features"] = features_writer.close()
    seconds["features"] += time.perf_counter() - between

    started = time.perf_counter()
    test: set[tuple[str, str]] = set()
    test_flights: dict[str, dict[str, Any]] = {}
    for name, campaign in campaigns.items():
        choice = split_test_flights(name, campaign.test_flights, windows)
        warnings.extend(choice.warnings)
        test_flights[name] = {"flights": list(choice.flights), "how": choice.how}
        test |= {(name, f) for f in choice.flights}
    say("examples")
    examples = build_examples(windows, test, rotations=rotations, cells=cells, seed=seed)
    examples_writer = _ViewWriter(wh, "examples", examples_schema(), metadata)
    for flight_rows in _per_flight(examples.table):
        examples_writer.add(flight_rows)
    versions["examples"] = examples_writer.close()
    seconds["examples"] = time.perf_counter() - started
    histograms: tuple[str, ...] = ()
    if histogram_dir is not None:
        say("histograms")
        histograms = write_histograms(
            Path(histogram_dir), examples.pool_drag, rotations, examples.train_drag, examples.grid_edges
        )
    splits = {s: int(pc.sum(pc.equal(examples.table["split"], s)).as_py() or 0) for s in SPLITS}
    dropped = _dropped(windows)
    candidates = sum(w.candidates for w in windows)
    seconds["total"] = time.perf_counter() - clock
    return ViewsSummary(
        warehouse=wh.uri,
        flights=tuple(written),
        rows={**rows, "examples": examples.table.num_rows},
        splits=splits,
        test_flights=test_flights,
        reference={name: c.reference for name, c in campaigns.items()},
        table_versions=versions,
        windows={"candidates": candidates, "kept": candidates - sum(dropped.values()), **dropped},
        drag_rmse=_rmse(errors),
        histograms=histograms,
        warnings=tuple(warnings),
        seconds={stage: round(s, 3) for stage, s in seconds.items()},
    )
