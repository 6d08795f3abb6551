"""Trained observers on disk: the model folder, loading it back, and listing a warehouse's models.

A model folder (DESIGN.md "Model folder") holds ``config.json`` (the :class:`ModelConfig` and the data it learned
from: warehouse, view versions and parameters, flights, examples), the weights (``weights.pt``: a plain
``state_dict`` of tensors, loaded with ``torch.load(..., weights_only=True)``; baselines: ``parameters.json``),
``normaliser.json`` (networks and GPR), ``history.json`` (one record per epoch), ``splits.parquet`` (which T-1 rows
of which flights were training or validation targets), ``calibration.json`` (the uncertainty model of
:mod:`windscope.models.uncertainty`; models trained before it existed have none until ``windscope evaluate`` fits
one), ``MODEL_CARD.md``, once ``windscope evaluate`` ran, ``metrics.json`` and (by default) ``report/``, and
``SHA256SUMS``.

``SHA256SUMS`` (:mod:`windscope.store.sums`) lists the sha256 of every other file of the folder, subfolders
included, in the format of ``sha256sum -c``: the folder carries its own checksums, so a copy of it verifies
wherever it goes, with or without windscope, and deleting an old model folder touches nothing else.
:func:`load_model` verifies it before it reads any file and refuses a folder that differs (a changed, truncated,
missing or added file); ``windscope check`` verifies every model folder of a warehouse. A folder written before
model folders had checksums has no ``SHA256SUMS``: it loads, with a :class:`UnverifiedModelWarning` (a warning
rather than a refusal, so that earlier models keep working; ``windscope models`` and ``check`` show it as
unverified), until ``windscope evaluate`` rewrites it with one.

Folders are written whole: into a sibling temporary folder first, then renamed into place. Later writers
(``windscope evaluate``) go through :func:`rewrite_model_folder`, which changes a copy and swaps it in the same way,
so that the folder and its ``SHA256SUMS`` always change together.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import polars as pl

from windscope.errors import WindscopeError
from windscope.models.config import BASELINE_KINDS, NETWORK_KINDS, TRIANGLE, ModelConfig, ModelConfigError
from windscope.models.uncertainty import CALIBRATION, Calibration, conditioner_values, load_calibration
from windscope.store.sums import SUMS, SumProblem, verify_sums, write_sums

__all__ = [
    "MODELS_DIR",
    "Estimator",
    "ModelNotFoundError",
    "TrainedModel",
    "UnverifiedModelWarning",
    "list_models",
    "load_model",
    "models_dir",
    "rewrite_model_folder",
]

Array = npt.NDArray[np.float64]
MODELS_DIR = "models"
CONFIG = "config.json"
HISTORY = "history.json"
SPLITS = "splits.parquet"
METRICS = "metrics.json"
CARD = "MODEL_CARD.md"


class ModelNotFoundError(WindscopeError):
    """No model folder (no ``config.json``) where one was expected."""


class UnverifiedModelWarning(UserWarning):
    """A model folder without ``SHA256SUMS`` (written before model folders had checksums) was loaded unverified."""


class Estimator(Protocol):
    """What every observer implements: window arrays in, the scope's output (wind or airspeed, m/s) out."""

    def outputs(self, windows: npt.ArrayLike) -> Array: ...

    def save(self, folder: Path) -> None: ...


def models_dir(warehouse: str | os.PathLike[str]) -> Path:
    """``WAREHOUSE/models`` (local warehouses)."""
    return Path(os.fspath(warehouse)).expanduser().resolve() / MODELS_DIR


@dataclass
class TrainedModel:
    """A trained observer: config, estimator, and what it was trained on.

    Use :meth:`predict` for a whole flight's ``state``/``features`` frames, :meth:`predict_windows` for window
    arrays (columns :attr:`columns`), :meth:`streaming` for one sample at a time.

    Attributes:
        config: the model's config.
        estimator: the fitted network, GP or baseline.
        data: what it learned from (``config.json``'s ``data``).
        history: the epoch records (networks).
        directory: the folder it was loaded from or saved to.
        extra: other facts recorded at training (interrupted, seconds, fitted parameters).
        calibration: the uncertainty model (None: a model trained before calibrations, not yet evaluated).
    """

    config: ModelConfig
    estimator: Estimator
    data: dict[str, Any] = field(default_factory=dict)
    history: list[dict[str, Any]] = field(default_factory=list)
    directory: Path | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    calibration: Calibration | None = None

    @property
    def id(self) -> str:
        """The model id (folder name)."""
        return self.config.id

    @property
    def columns(self) -> tuple[str, ...]:
        """The view columns of the window arrays :meth:`predict_windows` takes, in order."""
        return self.config.columns

    @property
    def window(self) -> int:
        """Rows per window; the estimate is for row ``window - 2`` (T-1)."""
        return self.config.window

    def predict_windows(self, windows: npt.ArrayLike) -> Array:
        """Wind (east, north; m/s, ENU) at T-1 of each window of shape (examples, window, len(columns)).

        NaN rows where a window has a missing input. Drag->airspeed models go through the wind triangle with the
        ground velocity at T-1.
        """
        raw = np.asarray(windows, dtype=np.float64)
        out = self.estimator.outputs(raw)
        if self.config.scope == "drag_airspeed":
            at = raw[:, self.window - 2, :]
            velocity = np.column_stack([at[:, self.columns.index(c)] for c in TRIANGLE])
            out = velocity - out
        return out

    def uncertainty(self, windows: npt.ArrayLike, estimate: npt.ArrayLike) -> Array | None:
        """One-sigma (east, north; m/s) of each estimate (see :mod:`windscope.models.uncertainty`); NaN where the
        estimate is; None without a calibration.

        Args:
            windows: the windows estimated, (n, window, len(columns)).
            estimate: their estimates (:meth:`predict_windows`).
        """
        if self.calibration is None:
            return None
        raw = np.asarray(windows, dtype=np.float64)
        wind = np.asarray(estimate, dtype=np.float64)
        drivers = conditioner_values(self, raw, wind)
        missing = ~np.isfinite(wind).all(axis=1)
        std = self.calibration.std(drivers)
        std[missing] = np.nan
        return std

    def predict(self, state: pl.DataFrame, features: pl.DataFrame) -> pl.DataFrame:
        """The wind estimate of one flight at every ``state`` row, from its ``state`` and ``features`` frames.

        Row ``r``'s estimate comes from the window of rows ``r - window + 2 .. r + 1`` (T-1 is row ``r``). It is
        null where that window has a missing input, reaches past the flight, or has a row known to be on the ground
        (``airborne`` false; a flight without rotor speeds has null ``airborne`` and is not filtered).

        Returns:
            ``utc_ns, wind_e, wind_n`` (m/s, ENU) and their one-sigma ``wind_e_std, wind_n_std`` (null without a
            calibration), one row per state row, in time order.
        """
        from numpy.lib.stride_tricks import sliding_window_view

        joined = state.sort("utc_ns").join(
            features.drop("campaign", "flight", strict=False), on="utc_ns", how="left", suffix="_features"
        )
        missing = [c for c in self.columns if c not in joined.columns]
        if missing:
            raise ModelConfigError(
                f"model {self.id}: column(s) {', '.join(missing)} missing from the flight's views; a model "
                f"{'with' if self.config.rpm else 'without'} rotor speeds needs {', '.join(self.columns)}"
            )
        n = joined.height
        values = (
            np.column_stack([joined[c].cast(pl.Float64).fill_null(np.nan).to_numpy() for c in self.columns])
            if n
            else np.zeros((0, len(self.columns)))
        )
        grounded = (
            (~joined["airborne"].fill_null(True)).to_numpy() if "airborne" in joined.columns else np.zeros(n, bool)
        )
        values[grounded] = np.nan
        estimate = np.full((n, 2), np.nan)
        std = np.full((n, 2), np.nan)
        if n >= self.window:
            windows = sliding_window_view(values, (self.window, len(self.columns)))[:, 0]
            rows = slice(self.window - 2, n - 1)
            estimate[rows] = self.predict_windows(windows)
            sigma = self.uncertainty(windows, estimate[rows])
            if sigma is not None:
                std[rows] = sigma
        return pl.DataFrame(
            {
                "utc_ns": joined["utc_ns"],
                "wind_e": estimate[:, 0],
                "wind_n": estimate[:, 1],
                "wind_e_std": std[:, 0],
                "wind_n_std": std[:, 1],
            }
        ).fill_nan(None)

    def streaming(self) -> Any:
        """A :class:`~windscope.models.streaming.StreamingEstimator` of this model."""
        from windscope.models.streaming import StreamingEstimator

        return StreamingEstimator(self)

    def save(self, folder: str | os.PathLike[str], splits: pl.DataFrame | None = None) -> Path:
        """Write the model folder whole (temporary sibling, then rename); returns its path."""
        target = Path(folder).expanduser().resolve()
        target.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
        try:
            self.estimator.save(staging)
            document = {**self.config.to_dict(), "data": self.data, "training": self.extra}
            (staging / CONFIG).write_text(json.dumps(document, indent=2, default=str) + "\n", encoding="utf-8")
            (staging / HISTORY).write_text(json.dumps(self.history, indent=2) + "\n", encoding="utf-8")
            if splits is not None:
                splits.write_parquet(staging / SPLITS)
            if self.calibration is not None:
                self.calibration.save(staging)
            (staging / CARD).write_text(model_card(self), encoding="utf-8")
            write_sums(staging)
            _swap_into_place(staging, target)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        self.directory = target
        return target

    def splits(self) -> pl.DataFrame:
        """``campaign, flight, target_utc_ns, split`` of every training and validation example (empty if none)."""
        path = None if self.directory is None else self.directory / SPLITS
        if path is None or not path.is_file():
            return pl.DataFrame(
                schema={"campaign": pl.String, "flight": pl.String, "target_utc_ns": pl.Int64, "split": pl.String}
            )
        return pl.read_parquet(path)

    def metrics(self) -> dict[str, Any] | None:
        """``metrics.json`` (written by ``windscope evaluate``), or None."""
        path = None if self.directory is None else self.directory / METRICS
        if path is None or not path.is_file():
            return None
        return dict(json.loads(path.read_text(encoding="utf-8")))


def _swap_into_place(staging: Path, target: Path) -> None:
    """Rename a complete folder over ``target``: the old one goes aside first, and is removed after."""
    if not target.exists():
        staging.rename(target)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
    old.rmdir()  # a fresh name to rename to: two writers of one model must not share it
    target.rename(old)
    staging.rename(target)
    shutil.rmtree(old, ignore_errors=True)


def rewrite_model_folder(model_dir: str | os.PathLike[str], write: Callable[[Path], None]) -> Path:
    """Add or replace files of a model folder as one change: the folder is copied to a sibling temporary folder,
    ``write`` changes the copy, ``SHA256SUMS`` is written for it, and it is swapped in (as :meth:`TrainedModel.save`
    does). Killed at any moment, the folder is the old one or the new one, each with its own ``SHA256SUMS``.

    Args:
        model_dir: the model folder.
        write: called with the copy's path; writes the new files into it (never into ``model_dir``).

    Raises:
        ModelConfigError: the copy differs from the folder's ``SHA256SUMS`` (verified on the copy, so that a file
            changed after the caller loaded the model is not listed as if windscope had written it).
    """
    target = Path(model_dir).expanduser().resolve()
    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        shutil.copytree(target, staging, symlinks=True, dirs_exist_ok=True)
        problems = verify_sums(staging)
        if problems:
            raise _differs(target, problems)
        write(staging)
        write_sums(staging)
        _swap_into_place(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return target


def _folder_state(folder: Path) -> tuple[str, list[SumProblem]]:
    """``("verified" | "unverified" | "damaged", problems)`` of a model folder against its ``SHA256SUMS``
    (``unverified``: it has none)."""
    problems = verify_sums(folder)
    if problems is None:
        return "unverified", []
    return ("damaged" if problems else "verified"), problems


def _verified(folder: Path) -> None:
    """Refuse a model folder that differs from its ``SHA256SUMS``; warn about one without."""
    state, problems = _folder_state(folder)
    if state == "unverified":
        warnings.warn(
            f"{folder}: no {SUMS} (a model folder written before windscope checksummed them), so its files are "
            "loaded unverified; `windscope evaluate` on it writes one",
            UnverifiedModelWarning,
            stacklevel=3,
        )
    elif problems:
        raise _differs(folder, problems)


def _differs(folder: Path, problems: list[SumProblem]) -> ModelConfigError:
    """The one-line error of a model folder that differs from its ``SHA256SUMS``: the first difference."""
    first = problems[0]
    more = f" (and {len(problems) - 1} more difference(s))" if len(problems) > 1 else ""
    return ModelConfigError(
        f"{folder / first.path}: {first.what}{more}; the model folder changed after it was written: restore it "
        f"from a backup or train the model again (`sha256sum -c {SUMS}` in the folder lists every difference)"
    )


def _estimator(folder: Path, config: ModelConfig) -> Estimator:
    if config.kind in NETWORK_KINDS:
        from windscope.models.networks import NetworkEstimator

        return NetworkEstimator.load(folder, config)
    if config.kind == "gpr":
        from windscope.models.gpr import GPREstimator

        return GPREstimator.load(folder, config)
    assert config.kind in BASELINE_KINDS  # ModelConfig checked the kind
    from windscope.models.baselines import BaselineEstimator

    return BaselineEstimator.load(folder, config)


def load_model(model_dir: str | os.PathLike[str]) -> TrainedModel:
    """A model folder written by ``windscope train`` (or :meth:`TrainedModel.save`).

    The folder is verified against its ``SHA256SUMS`` before any of its files is read (a folder without one
    loads with an :class:`UnverifiedModelWarning`).

    Raises:
        ModelNotFoundError: no ``config.json`` there.
        ModelConfigError: a file of the folder differs from its ``SHA256SUMS`` (changed, truncated, missing or
            added), or a damaged config, normaliser or parameters file in a folder without one.
    """
    folder = Path(model_dir).expanduser().resolve()
    path = folder / CONFIG
    if not path.is_file() and not (folder / SUMS).is_file():
        raise ModelNotFoundError(
            f"{folder}: no model here (no {CONFIG}); `windscope models --warehouse WH` lists trained models"
        )
    _verified(folder)
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise ModelConfigError(f"{path}: not readable as JSON ({err}); train the model again") from None
    data = document.pop("data", {})
    extra = document.pop("training", {})
    config = ModelConfig.from_dict(document, str(path))
    history_path = folder / HISTORY
    history = json.loads(history_path.read_text(encoding="utf-8")) if history_path.is_file() else []
    return TrainedModel(config, _estimator(folder, config), data, history, folder, extra, load_calibration(folder))


def list_models(warehouse: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Every model folder under ``WAREHOUSE/models``: id, kind, scope, rpm, target, path, headline metrics, and
    ``files``: ``verified``, ``unverified`` (no ``SHA256SUMS``) or ``damaged`` (``problem`` says how; its other
    fields are then None: nothing is read from a damaged folder).

    Headline metrics come from ``metrics.json`` when ``windscope evaluate`` wrote it: the test RMSE against the
    reference station and against the truth; else the best validation RMSE of training.
    """
    root = models_dir(warehouse)
    rows = []
    for folder in sorted(root.iterdir() if root.is_dir() else []):
        if folder.name.startswith(".") or not ((folder / CONFIG).is_file() or (folder / SUMS).is_file()):
            continue
        state, problems = _folder_state(folder)
        if state == "damaged":
            rows.append(_damaged_row(folder, problems[0]))
            continue
        document = json.loads((folder / CONFIG).read_text(encoding="utf-8"))
        row: dict[str, Any] = {
            "model": document.get("id", folder.name),
            "kind": document.get("kind"),
            "scope": document.get("scope"),
            "rpm": document.get("rpm"),
            "target": document.get("target"),
            "path": str(folder),
            "validation_rmse": (document.get("training") or {}).get("validation_rmse"),
            "test_rmse_reference": None,
            "test_rmse_truth": None,
            "test_coverage_2sigma_truth": None,
            "calibrated": (folder / CALIBRATION).is_file(),
            "files": state,
            "problem": None,
        }
        metrics_path = folder / METRICS
        if metrics_path.is_file():
            test = (json.loads(metrics_path.read_text(encoding="utf-8")).get("splits") or {}).get("test") or {}
            row["test_rmse_reference"] = (test.get("reference") or {}).get("rmse")
            row["test_rmse_truth"] = (test.get("truth") or {}).get("rmse")
            row["test_coverage_2sigma_truth"] = (test.get("truth") or {}).get("coverage_2sigma")
        rows.append(row)
    return rows


def _damaged_row(folder: Path, first: SumProblem) -> dict[str, Any]:
    """A :func:`list_models` row of a folder that differs from its ``SHA256SUMS``."""
    unread = ("kind", "scope", "rpm", "target", "validation_rmse", "test_rmse_reference", "test_rmse_truth")
    return {
        **dict.fromkeys((*unread, "test_coverage_2sigma_truth", "calibrated"), None),
        "model": folder.name,
        "path": str(folder),
        "files": "damaged",
        "problem": f"{first.path}: {first.what}",
    }


def model_card(model: TrainedModel) -> str:
    """``MODEL_CARD.md``: what the model is, what it learned from, how well, and how to use it without the CLI."""
    c = model.config
    data = model.data
    references = ", ".join(f"{k}: {v}" for k, v in (data.get("references") or {}).items()) or str(c.reference)
    examples = data.get("examples") or {}
    layers = f"({c.hidden[0]} then {c.hidden[1]} units) -> Linear({c.hidden[1]}, 2) on the last step"
    architecture = {
        "gru": f"two nn.GRU layers {layers} (state_dict keys first.*, second.*, head.*)",
        "lstm": f"two nn.LSTM layers {layers} (state_dict keys first.*, second.*, head.*)",
        "ann": f"flattened window -> Linear({c.hidden[0]}) -> tanh -> Linear({c.hidden[1]}) -> tanh -> Linear(2) "
        "(state_dict keys layers.*)",
        "gpr": "rational-quadratic GP on the T-1 row; weights.pt holds the active set, K^-1 (y - m) and the "
        "log hyper-parameters",
        "constant_drag": "|V_a| = sqrt(2 |D| / (rho S C_D)) along the drag (parameters.json: drag_area)",
        "polynomial": "third-order polynomials D_e -> V_ae, D_n -> V_an (parameters.json: poly_e, poly_n)",
    }[c.kind]
    lines = [
        f"# {c.id}",
        "",
        f"Wind observer **{c.kind}**, scope **{c.scope}**, {'with' if c.rpm else 'without'} rotor speeds; "
        f"target: **{c.target}** (reference station per campaign: {references}). Seed {c.seed}.",
        "",
        "## Inputs",
        f"Windows of {c.window} consecutive rows of the `state`/`features` views (4 Hz), columns in this order: "
        f"`{', '.join(c.columns)}`. The estimate is the horizontal wind (east, north; m/s, ENU, toward) at the "
        f"second-to-last row (T-1).",
        "",
        "## Data",
        f"- warehouse: `{data.get('warehouse')}`",
        f"- view versions: {json.dumps(data.get('table_versions'))}; views built with {json.dumps(data.get('views'))}",
        f"- training set: {data.get('training_set')} ({examples.get('train')} examples); "
        f"validation: {examples.get('validation')} examples",
        f"- test flights (never trained on): {', '.join(data.get('test_flights') or []) or 'none'}",
        "",
        "## Metrics",
    ]
    validation = model.extra.get("validation_rmse")
    lines.append(
        f"- validation RMSE against the training target ({c.target}): {validation:.3f} m/s"
        if validation is not None
        else "- none yet"
    )
    lines.append("- `metrics.json` (after `windscope evaluate`) holds the test-flight and truth figures.")
    lines += ["", "## Uncertainty", _calibration_card(model.calibration)]
    lines += [
        "",
        "## Use without the windscope CLI",
        "```python",
        "from windscope.models import load_model",
        f"model = load_model('{c.id}')            # this folder",
        "wind = model.predict(state, features)     # one flight -> utc_ns, wind_e, wind_n, wind_e_std, wind_n_std",
        "wind_en = model.predict_windows(windows)  # array (n, window, columns) -> (n, 2)",
        "```",
        f"Without windscope at all: the model is {architecture}. `config.json` lists the window `columns` and the "
        "model `inputs`; weights are plain tensors (`torch.load('weights.pt', weights_only=True)`). Inputs are the "
        "`inputs` columns with yaw replaced by its cosine and sine, scaled by `normaliser.json`; outputs are scaled "
        "back by its output mean and std (drag->airspeed models give the airspeed; wind = ground velocity - "
        "airspeed). Networks also export to TorchScript (`windscope.models.streaming.export_torchscript`).",
        "",
        f"`{SUMS}` lists the sha256 of every other file of this folder: `sha256sum --check {SUMS}` in the folder "
        "verifies them (`load_model` does before it reads any).",
        "",
    ]
    return "\n".join(lines)


def _calibration_card(calibration: Calibration | None) -> str:
    """The model card's uncertainty paragraph."""
    if calibration is None:
        return (
            "No calibration: this model's estimates carry no uncertainty yet (`windscope evaluate` fits one from the "
            "validation set and writes `calibration.json`)."
        )
    d = calibration.discrepancy
    taken = (
        f"the station-to-drone discrepancy ({d.std_e:.3f} / {d.std_n:.3f} m/s E/N from {d.pair}) is recorded, not "
        "taken out (a model that learned the station is about as far from the true wind as from the station)"
        if d.method != "none"
        else "one station only: no station-to-drone discrepancy estimate"
    )
    return (
        f"`calibration.json` (fitted at {calibration.fitted_at} on {calibration.examples} validation residuals of "
        f"{calibration.flights} flights against the {calibration.against} target): one-sigma per axis as a function "
        f"of `{calibration.conditioner}` (chosen on held-out flights, scores in `selection`); {taken}. "
        "`predict` returns it as `wind_e_std, wind_n_std`."
    )
