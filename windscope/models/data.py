"""The learning sets of a model, read through :mod:`windscope.views` and the store's public readers.

Training and validation examples come from the materialised ``examples`` view (:func:`windscope.views.load_windows`).
When a config asks for other ``rotations`` or ``cells`` than the view was built with, the training set is rebuilt
in memory from the same flights' frames (:func:`windscope.views.windows_from_frames`, the stored rules), rotated
``rotations`` times and reduced on a ``cells`` x ``cells`` body-drag grid (``cells = 0``: every rotated window),
excluding every window of the stored validation set. The validation set is always the stored one, so that models
trained on differently built sets are compared on the same (rotated) validation examples, as the thesis does
(table 6.1). The stored views are never rewritten by training: other models' data stay as they were.

Targets are built per flight by :func:`windscope.models.targets.target_series` and taken at each example's T-1
row, rotated by the example's alpha.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import polars as pl
import pyarrow.compute as pc

from windscope.errors import WarehouseError
from windscope.models.config import ModelConfig
from windscope.models.targets import target_series
from windscope.physics import rotate_z
from windscope.schemas.campaign import CampaignFacts
from windscope.store.catalog import campaign_facts, open_warehouse
from windscope.store.layout import Warehouse
from windscope.store.tables import open_table

__all__ = ["LearningSet", "flights_with_views", "learning_sets", "read_flight", "views_info"]

Array = npt.NDArray[np.float64]
_VIEWS = ("state", "features", "examples")
_BODY_DRAG = ("drag_bx", "drag_by")


@dataclass(frozen=True)
class LearningSet:
    """Examples of one split: window arrays, target wind and the example rows.

    Attributes:
        windows: (examples, window, len(config.columns)), rotated by each example's alpha.
        wind: (examples, 2) the target wind (m/s, rotated like the window).
        examples: ``campaign, flight, start_utc_ns, target_utc_ns, rotation, alpha`` per example.
    """

    windows: Array
    wind: Array
    examples: pl.DataFrame

    @property
    def size(self) -> int:
        """Number of examples."""
        return int(self.windows.shape[0])


def _frame(table: Any) -> pl.DataFrame:
    frame = pl.from_arrow(table)
    assert isinstance(frame, pl.DataFrame)  # a Table always converts to a DataFrame
    return frame


def views_info(warehouse: str | Warehouse) -> dict[str, Any]:
    """The views' Delta versions and the parameters the latest ``examples`` were materialised with."""
    wh = open_warehouse(warehouse)
    versions: dict[str, int] = {}
    parameters: dict[str, Any] = {}
    for name in _VIEWS:
        dt = open_table(wh, name)
        if dt is None:
            raise WarehouseError(f"{wh.uri}: no {name} view yet; run `windscope views --warehouse {wh.uri}` first")
        versions[name] = int(dt.version())
        if name == "examples":
            for commit in dt.history(1):
                if "windscope.views" in commit:
                    parameters = json.loads(commit["windscope.views"])
    return {"warehouse": wh.uri, "table_versions": versions, "views": parameters}


def read_flight(warehouse: str | Warehouse, campaign: str, flight: str) -> tuple[pl.DataFrame, pl.DataFrame]:
    """One flight's ``state`` and ``features`` view rows, sorted by ``utc_ns``."""
    wh = open_warehouse(warehouse)
    out = []
    for name in ("state", "features"):
        dt = open_table(wh, name)
        if dt is None:
            raise WarehouseError(f"{wh.uri}: no {name} view yet; run `windscope views --warehouse {wh.uri}` first")
        where = (pc.field("campaign") == campaign) & (pc.field("flight") == flight)
        out.append(_frame(dt.to_pyarrow_dataset().to_table(filter=where)).sort("utc_ns"))
    return out[0], out[1]


def flights_with_views(warehouse: str | Warehouse) -> list[tuple[str, str]]:
    """Every (campaign, flight) with ``state`` rows."""
    wh = open_warehouse(warehouse)
    dt = open_table(wh, "state")
    if dt is None:
        raise WarehouseError(f"{wh.uri}: no state view yet; run `windscope views --warehouse {wh.uri}` first")
    return sorted({(p["campaign"], p["flight"]) for p in dt.partitions()})


def reference_station(facts: CampaignFacts, config: ModelConfig) -> str:
    """The station whose wind is the target: the config's, else the campaign's first (the views' reference)."""
    if config.reference is not None:
        return config.reference
    if not facts.stations:
        raise WarehouseError(f"campaign {facts.name} has no anemometer station; a model cannot learn from it")
    return facts.stations[0].id


def _targets(wh: Warehouse, config: ModelConfig, examples: pl.DataFrame, facts: dict[str, CampaignFacts]) -> Array:
    """The config's target wind at each example's T-1, rotated by its alpha."""
    out = np.full((examples.height, 2), np.nan)
    indexed = examples.with_row_index("i")
    for (c, f), group in indexed.group_by(["campaign", "flight"], maintain_order=True):
        state, _ = read_flight(wh, str(c), str(f))
        series = target_series(state, facts[str(c)], config.target, reference_station(facts[str(c)], config))
        utc = state["utc_ns"].to_numpy()
        at = np.searchsorted(utc, group["target_utc_ns"].to_numpy())
        at = np.clip(at, 0, max(utc.size - 1, 0))
        found = utc[at] == group["target_utc_ns"].to_numpy()
        values = np.where(found[:, None], series[at], np.nan)
        out[group["i"].to_numpy()] = values
    e, n = rotate_z(out[:, 0], out[:, 1], examples["alpha"].to_numpy())
    return np.column_stack([e, n])


def _grid_cells(points: Array, cells: int) -> npt.NDArray[np.int64]:
    """Row-major cell of each point on an even ``cells`` x ``cells`` grid spanning the points."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    width = np.where(hi > lo, hi - lo, 1.0)
    index = np.clip(((points - lo) / width * cells).astype(np.int64), 0, cells - 1)
    return np.asarray(index[:, 0] * cells + index[:, 1], dtype=np.int64)


def _rebuilt_training(
    wh: Warehouse,
    config: ModelConfig,
    columns: Sequence[str],
    learning: Sequence[tuple[str, str]],
    validation: pl.DataFrame,
    facts: dict[str, CampaignFacts],
    rotations: int,
    cells: int,
) -> tuple[Array, pl.DataFrame]:
    from windscope.views import reduce_grid, rotate_windows, windows_from_frames

    wanted = [*columns, *_BODY_DRAG]
    held = {(str(r[0]), str(r[1]), int(r[2])) for r in validation.select("campaign", "flight", "start_utc_ns").rows()}
    arrays, rows = [], []
    for c, f in learning:
        state, features = read_flight(wh, c, f)
        windows, where = windows_from_frames(
            state, features, wanted, config.window, reference=reference_station(facts[c], config)
        )
        keep = np.array([(c, f, int(s)) not in held for s in where["start_utc_ns"].to_list()], dtype=bool)
        arrays.append(windows[keep])
        rows.append(where.filter(pl.Series(keep)))
    pool = np.concatenate(arrays) if arrays else np.zeros((0, config.window, len(wanted)))
    frame = pl.concat(rows) if rows else pl.DataFrame()
    if pool.shape[0] == 0:
        raise WarehouseError(f"{wh.uri}: no training windows outside the validation set; ingest more flights")
    if cells == 0:
        index = np.repeat(np.arange(pool.shape[0]), rotations)
        rotation = np.tile(np.arange(rotations), pool.shape[0])
    else:
        cell = _grid_cells(pool[:, config.window - 2, -2:], cells)
        (index, rotation), _ = reduce_grid(cell, rotations, np.random.default_rng(config.seed))
    alpha = 2.0 * np.pi * rotation / rotations
    chosen = rotate_windows(pool[index][..., : len(columns)], columns, alpha, in_place=True)
    examples = frame[index.tolist()].with_columns(
        pl.Series("rotation", rotation, dtype=pl.Int16), pl.Series("alpha", alpha)
    )
    return chosen, examples


def learning_sets(warehouse: str | Warehouse, config: ModelConfig) -> tuple[LearningSet, LearningSet, dict[str, Any]]:
    """The training and validation sets of a config, and what they were built from (for config.json).

    Raises:
        WarehouseError: no views, a window length other than the views', or no examples.
    """
    from windscope.views import load_windows

    wh = open_warehouse(warehouse)
    info = views_info(wh)
    built = info["views"]
    if built.get("window", config.window) != config.window:
        raise WarehouseError(
            f"{wh.uri}: the examples view has windows of {built['window']} rows, the model wants {config.window}; "
            f"run `windscope views --warehouse {wh.uri} --window {config.window}` or train with --window "
            f"{built['window']}"
        )
    columns = list(config.columns)
    examples_dt = open_table(wh, "examples")
    assert examples_dt is not None  # views_info checked
    all_examples = _frame(examples_dt.to_pyarrow_dataset().to_table(columns=["campaign", "flight", "split"]))
    campaigns = sorted(set(all_examples["campaign"].to_list()))
    facts = {c: campaign_facts(wh, c) for c in campaigns}
    test_flights = sorted(
        {
            (str(c), str(f))
            for c, f in all_examples.filter(pl.col("split") == "test").select("campaign", "flight").rows()
        }
    )
    learning = sorted(
        {(str(c), str(f)) for c, f in all_examples.select("campaign", "flight").rows()} - set(test_flights)
    )
    val_windows, val_examples = load_windows(wh, columns, split="validation", window=config.window)
    rotations = built.get("rotations") if config.rotations is None else config.rotations
    cells = built.get("cells") if config.cells is None else config.cells
    if rotations == built.get("rotations") and cells == built.get("cells"):
        train_windows, train_examples = load_windows(wh, columns, split="train", window=config.window)
        how = "examples view"
    else:
        train_windows, train_examples = _rebuilt_training(
            wh, config, columns, learning, val_examples, facts, int(rotations or 1), int(cells or 0)
        )
        how = f"rebuilt in memory: {rotations} rotations, " + (f"{cells} cells" if cells else "no reduction")
    sets = []
    for windows, examples in ((train_windows, train_examples), (val_windows, val_examples)):
        wind = _targets(wh, config, examples, facts)
        ok = np.isfinite(wind).all(axis=1) & np.isfinite(windows).all(axis=(1, 2))
        keep = examples.select("campaign", "flight", "start_utc_ns", "target_utc_ns", "rotation", "alpha")
        sets.append(LearningSet(windows[ok], wind[ok], keep.filter(pl.Series(ok))))
    if sets[0].size == 0:
        raise WarehouseError(f"{wh.uri}: no training example has this model's inputs and target; check the views")
    info.update(
        training_set=how,
        rotations=rotations,
        cells=cells,
        test_flights=[f"{c}/{f}" for c, f in test_flights],
        learning_flights=[f"{c}/{f}" for c, f in learning],
        references={c: (reference_station(facts[c], config) if facts[c].stations else None) for c in campaigns},
        examples={"train": sets[0].size, "validation": sets[1].size},
    )
    return sets[0], sets[1], info
