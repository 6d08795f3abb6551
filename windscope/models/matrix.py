"""The thesis' comparison (CLI: ``windscope train --matrix``): every model in every scope, with and without rotor
speeds, the physics baselines, and the GRU and LSTM also trained without rotation and without reduction.

Each model is trained into its own folder (``WAREHOUSE/models/<id>``) and measured on the stored validation set
(rotated and reduced, the same examples for every model) and on the complete test flights, against the reference
station and, on simulated campaigns, against the true wind at the drone (evaluation only; nothing is chosen by it).
One table is written as Markdown and JSON (``comparison.md``, ``comparison.json``).

Runtime on 2 cores is dominated by the recurrent networks; ``epochs`` shortens every network's training.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import polars as pl

from windscope.models.config import NETWORK_KINDS, SCOPES, ModelConfig
from windscope.models.data import LearningSet, learning_sets
from windscope.models.metrics import wind_errors
from windscope.models.registry import TrainedModel, models_dir
from windscope.models.training import train_model

__all__ = ["matrix_configs", "run_matrix"]

Array = npt.NDArray[np.float64]


def matrix_configs(epochs: int | None = None) -> list[ModelConfig]:
    """The comparison's configs: 4 models x 4 scopes x +-RPM, 3 baselines x +-RPM, GRU/LSTM training-set variants."""
    configs = [
        ModelConfig(kind=kind, scope=scope, rpm=rpm)
        for kind in ("gru", "lstm", "ann", "gpr")
        for scope in SCOPES
        for rpm in (True, False)
    ]
    for rpm in (True, False):
        configs += [
            ModelConfig(kind="constant_drag", scope="drag_airspeed", rpm=rpm),
            ModelConfig(kind="constant_drag", scope="drag_airspeed", rpm=rpm, drag_area=None),
            ModelConfig(kind="polynomial", scope="drag_airspeed", rpm=rpm),
        ]
    for kind in ("gru", "lstm"):
        configs += [
            ModelConfig(kind=kind, scope="hybrid", rotations=1),
            ModelConfig(kind=kind, scope="hybrid", rotations=1, cells=0),
        ]
    if epochs is not None:
        configs = [c.with_changes(epochs=epochs) if c.kind in NETWORK_KINDS else c for c in configs]
    return configs


def _errors(model: TrainedModel, windows: Array, examples: pl.DataFrame) -> dict[str, Any]:
    wind = model.predict_windows(windows)
    out = {"reference": wind_errors(wind[:, 0], wind[:, 1], examples["target_e"], examples["target_n"])}
    if examples["target_true_e"].is_not_null().any():
        out["truth"] = wind_errors(wind[:, 0], wind[:, 1], examples["target_true_e"], examples["target_true_n"])
    return out


def _cell(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def _markdown(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| model | kind | scope | RPM | training set | val RMSE ref | val RMSE truth | test RMSE ref | "
        "test RMSE truth | test NRMSE truth | fit s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        v, t = r["validation"], r["test"]
        lines.append(
            f"| {r['model']} | {r['kind']} | {r['scope']} | {'yes' if r['rpm'] else 'no'} | {r['training_set']} | "
            f"{_cell(v['reference']['rmse'])} | {_cell((v.get('truth') or {}).get('rmse'))} | "
            f"{_cell(t['reference']['rmse'])} | {_cell((t.get('truth') or {}).get('rmse'))} | "
            f"{_cell((t.get('truth') or {}).get('nrmse'))} | {r['fit_s']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def run_matrix(
    warehouse: str | os.PathLike[str],
    *,
    epochs: int | None = None,
    out: str | os.PathLike[str] | None = None,
    configs: list[ModelConfig] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Train and measure every config of :func:`matrix_configs`; write ``comparison.md`` and ``comparison.json``.

    Args:
        warehouse: the warehouse (with views).
        epochs: epochs of every network (None: the thesis' 50).
        out: folder of the two table files (None: ``WAREHOUSE/models``).
        configs: the configs to run (None: :func:`matrix_configs`).
        progress: called with a line per model.

    Returns:
        ``{"rows": [...], "markdown": str, "paths": {"markdown", "json"}, "seconds": float}``.
    """
    from windscope.views import load_windows

    say = progress or (lambda _text: None)
    started = time.perf_counter()
    chosen = configs if configs is not None else matrix_configs(epochs)
    cache: dict[tuple[str, ...], dict[str, tuple[Array, pl.DataFrame]]] = {}
    learning: dict[tuple[Any, ...], tuple[LearningSet, LearningSet, dict[str, Any]]] = {}
    rows = []
    for i, config in enumerate(chosen, 1):
        say(f"[{i}/{len(chosen)}] {config.id}")
        # Configs that differ only in the model read the same examples: read them once.
        key = (config.columns, config.window, config.rotations, config.cells, config.target, config.reference)
        if key not in learning:
            learning[key] = learning_sets(os.fspath(warehouse), config)
        model = train_model(warehouse, config, sets=learning[key])
        if config.columns not in cache:
            cache[config.columns] = {
                split: load_windows(os.fspath(warehouse), list(config.columns), split=split, window=config.window)
                for split in ("validation", "test")
            }
        measured = {split: _errors(model, *cache[config.columns][split]) for split in ("validation", "test")}
        rows.append(
            {
                "model": model.id,
                "kind": config.kind,
                "scope": config.scope,
                "rpm": config.rpm,
                "training_set": model.data.get("training_set"),
                "train_examples": (model.data.get("examples") or {}).get("train"),
                "epochs": len(model.history) or None,
                "fit_s": (model.extra.get("seconds") or {}).get("fit", 0.0),
                **measured,
            }
        )
    folder = Path(out) if out is not None else models_dir(warehouse)
    folder.mkdir(parents=True, exist_ok=True)
    markdown = _markdown(rows)
    paths = {"markdown": str(folder / "comparison.md"), "json": str(folder / "comparison.json")}
    Path(paths["markdown"]).write_text(markdown, encoding="utf-8")
    seconds = round(time.perf_counter() - started, 1)
    document = {"rows": rows, "epochs": epochs, "seconds": seconds}
    Path(paths["json"]).write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    return {"rows": rows, "markdown": markdown, "paths": paths, "seconds": seconds}
