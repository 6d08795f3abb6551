"""Evaluate a wind observer on a warehouse's views as the thesis does (CLI: ``windscope evaluate``).

The observer is a trained model (:func:`windscope.models.load_model`; the physics baselines are models too): see
:class:`Estimator`. Scores follow the ``examples`` view, so that every model is judged on the same samples:

- ``validation``: the validation examples (rotated windows of the learning flights, sec 6.3.3), gathered and
  rotated by :func:`windscope.views.load_windows` (eqs 6.6-6.10) and estimated with ``predict_windows``; each is
  compared with the reference station (and the truth) at its target row, rotated by the same alpha.
- ``test`` and ``test/<flight>``: the test examples (complete, unrotated test flights), each flight estimated whole
  with ``predict`` and scored at the examples' target rows.

``against`` is ``reference`` (the model's reference station, else the campaign's first) and, where the true wind
at the drone is known, ``truth``: from the ``state`` view when it was materialised with the simulator's truth,
or from ``truth_dir`` (any campaign folder following the truth contract of DESIGN.md: ``truth/wind.parquet``
with ``utc_ns, flight, wind_e, wind_n``), averaged onto the state grid as the views do.

Floors on the same test samples (the error of the ground truth the observers learn from): each station taken as
the wind at the drone (against truth), the convection model (eq 5.10: the reference station's wind shifted by the
drone's along-wind distance) and the inverse-distance weighting of every station (the ``--target`` choices of
:mod:`windscope.models.targets`; against truth and the reference), and, over every airborne row where two
stations both report, one station against the other.

Time-series statistics are over the test flights: RMSE versus a moving-average window (1 s to 300 s, both
signals averaged alike, fig 5.20), eq 7.1's moving-window RMSE, speed distributions with Weibull fits (fig 5.21)
and spectra. Every number the report shows is in ``metrics.json``.

Uncertainty (:mod:`windscope.models.uncertainty`): every split's ``reference`` and ``truth`` entries also hold how
often the station and the true wind lie within 1 and 2 sigma of the estimate (``coverage_1sigma``,
``coverage_2sigma``, with ``std_mean``, ``z_rms``, ``n_coverage``), and ``truth`` the same for the variant of sigma
with the station-to-drone discrepancy removed (``coverage_*_discrepancy_removed``, to show what it would do);
``uncertainty`` holds the calibration and the observed-versus-expected coverage curves. A model without a
calibration scores ``None`` there.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import polars as pl

from windscope.errors import CampaignError, WarehouseError
from windscope.ingest.common import Progress
from windscope.models.metrics import moving_average, weibull_fit, wind_errors
from windscope.models.targets import target_series
from windscope.models.uncertainty import COVERAGE_LEVELS, Calibration, coverage, coverage_curve
from windscope.physics import rotate_z
from windscope.schemas.campaign import CampaignFacts
from windscope.store.catalog import campaign_facts, open_warehouse
from windscope.store.layout import Warehouse
from windscope.store.tables import open_table
from windscope.views.examples import load_windows

__all__ = [
    "AVERAGING_WINDOWS_S",
    "GROUND_ESTIMATES",
    "METRICS_FILE",
    "MOVING_RMSE_SAMPLES",
    "TRUTH_COLUMNS",
    "Estimator",
    "EvaluateSummary",
    "Evaluation",
    "FlightSeries",
    "ModelInfo",
    "evaluate",
    "evaluate_estimator",
    "model_info",
    "read_truth_dir",
    "write_metrics",
]

METRICS_FILE = "metrics.json"
AVERAGING_WINDOWS_S = (1, 2, 5, 10, 20, 30, 60, 100, 200, 300)
MOVING_RMSE_SAMPLES = 800
# Columns a truth file must have (DESIGN.md's truth contract); station columns are optional.
TRUTH_COLUMNS = ("utc_ns", "flight", "wind_e", "wind_n")
# Ground-only estimates of the wind at the drone scored as floors (the non-station training targets).
GROUND_ESTIMATES = ("convection", "stations-weighted")

Array = npt.NDArray[np.float64]


class Estimator(Protocol):
    """What evaluation needs of an observer (a :class:`~windscope.models.registry.TrainedModel` is one)."""

    @property
    def columns(self) -> tuple[str, ...]:
        """The view columns of the window arrays :meth:`predict_windows` takes, in order."""
        ...

    @property
    def window(self) -> int:
        """Rows per window; the estimate is for row ``window - 2`` (T-1)."""
        ...

    def predict(self, state: pl.DataFrame, features: pl.DataFrame) -> pl.DataFrame:
        """``utc_ns, wind_e, wind_n`` (m/s, ENU, toward) for one flight's ``state`` and ``features`` rows."""
        ...

    def predict_windows(self, windows: npt.ArrayLike) -> Array:
        """Wind (east, north) at T-1 of each window of shape (examples, window, len(columns))."""
        ...

    @property
    def calibration(self) -> Calibration | None:
        """The uncertainty model (None: the estimates carry no uncertainty)."""
        ...

    def uncertainty(self, windows: npt.ArrayLike, estimate: npt.ArrayLike) -> Array | None:
        """One-sigma (east, north) of each window's estimate, or None without a calibration."""
        ...


@dataclass(frozen=True)
class ModelInfo:
    """The facts of an observer that ``metrics.json`` records."""

    id: str
    kind: str
    scope: str
    rpm: bool
    target: str = "station"
    reference: str | None = None


@dataclass(frozen=True)
class FlightSeries:
    """One test flight on the ``state`` grid: the estimate and what it is compared with, each of shape (rows, 2).

    ``ground`` holds the estimates of the wind at the drone made from the ground stations alone: ``station:<id>``
    for each station, ``convection`` (eq 5.10 from the reference station) and ``stations-weighted`` (every station
    by inverse distance) where the campaign has more than one station; NaN where unknown. ``scored`` marks the rows
    that are test examples' targets (the rows the metrics use); ``airborne`` the rows with the drone in the air.
    ``truth`` is None without a known true wind. ``std`` is the estimate's one-sigma (NaN without a calibration).
    """

    campaign: str
    flight: str
    utc_ns: npt.NDArray[np.int64]
    estimate: Array
    reference: Array
    truth: Array | None
    ground: Mapping[str, Array]
    scored: npt.NDArray[np.bool_]
    airborne: npt.NDArray[np.bool_]
    std: Array | None = None

    def signal(self, name: str) -> Array | None:
        """``estimate``, ``reference``, ``truth`` or a key of ``ground``."""
        if name in ("estimate", "reference", "truth"):
            value: Array | None = getattr(self, name)
            return value
        return self.ground.get(name)


@dataclass(frozen=True)
class Evaluation:
    """An evaluation: ``metrics`` is ``metrics.json``; the series and samples feed the report's figures."""

    metrics: dict[str, Any]
    test_series: tuple[FlightSeries, ...]
    validation: Mapping[str, Array]
    test: Mapping[str, Array]
    rate_hz: float


def read_truth_dir(folder: str | os.PathLike[str]) -> pl.DataFrame:
    """The true wind of a campaign folder (``truth/wind.parquet``, or ``wind.parquet`` in ``folder`` itself).

    Raises:
        CampaignError: no truth file there, or one that lacks a column of :data:`TRUTH_COLUMNS` (named).
    """
    base = Path(folder)
    path = next((p for p in (base / "truth" / "wind.parquet", base / "wind.parquet") if p.is_file()), None)
    if path is None:
        raise CampaignError(
            f"{base}: no truth/wind.parquet (nor wind.parquet) here; give a campaign folder that follows the truth "
            "contract (truth/wind.parquet with utc_ns, flight, wind_e, wind_n)"
        )
    try:
        names = pl.read_parquet_schema(path)
    except (OSError, pl.exceptions.PolarsError) as err:
        raise CampaignError(f"{path}: not a readable Parquet file ({err})") from None
    for column in TRUTH_COLUMNS:
        if column not in names:
            raise CampaignError(
                f"{path}: truth file lacks column '{column}' (needed: {', '.join(TRUTH_COLUMNS)}; see DESIGN.md)"
            )
    return pl.read_parquet(path, columns=list(TRUTH_COLUMNS)).with_columns(
        pl.col("utc_ns").cast(pl.Int64), pl.col("flight").cast(pl.String)
    )


def _truth_on_grid(truth: pl.DataFrame, flight: str, utc_ns: npt.NDArray[np.int64]) -> Array | None:
    """The mean true wind over each state interval ``[utc - T/2, utc + T/2)`` of one flight (the views' rule)."""
    rows = truth.filter(pl.col("flight") == flight)
    if rows.height == 0 or utc_ns.size < 2:
        return None
    period = int(np.median(np.diff(utc_ns)))
    t0 = int(utc_ns[0])
    binned = (
        rows.with_columns(((pl.col("utc_ns") - t0 + period // 2) // period).alias("k"))
        .group_by("k")
        .agg(pl.col("wind_e").mean(), pl.col("wind_n").mean())
    )
    grid = pl.DataFrame({"k": (utc_ns - t0 + period // 2) // period})
    joined = grid.join(binned, on="k", how="left", maintain_order="left")
    return np.column_stack([_values(joined, "wind_e"), _values(joined, "wind_n")])


def _values(frame: pl.DataFrame, name: str) -> Array:
    if name not in frame.columns:
        return np.full(frame.height, np.nan)
    return frame[name].cast(pl.Float64).fill_null(np.nan).to_numpy()


def _pair(frame: pl.DataFrame, e: str, n: str) -> Array:
    return np.column_stack([_values(frame, e), _values(frame, n)])


class _Views:
    """The ``state``, ``features`` and ``examples`` views, one flight's rows on demand."""

    def __init__(self, wh: Warehouse) -> None:
        tables = {name: open_table(wh, name) for name in ("state", "features", "examples")}
        missing = [name for name, dt in tables.items() if dt is None]
        if missing:
            raise WarehouseError(
                f"{wh.uri}: no {', '.join(missing)} view yet; run `windscope views --warehouse {wh.uri}` first"
            )
        self._datasets = {name: dt.to_pyarrow_dataset() for name, dt in tables.items() if dt is not None}
        self.examples = self._read("examples", None)

    def _read(self, name: str, key: tuple[str, str] | None) -> pl.DataFrame:
        import pyarrow.compute as pc

        where = None if key is None else (pc.field("campaign") == key[0]) & (pc.field("flight") == key[1])
        frame = pl.from_arrow(self._datasets[name].to_table(filter=where))
        assert isinstance(frame, pl.DataFrame)  # a Table always converts to a DataFrame
        return frame

    def flight(self, campaign: str, flight: str) -> tuple[pl.DataFrame, pl.DataFrame]:
        """One flight's ``state`` and ``features`` rows, sorted by time."""
        state = self._read("state", (campaign, flight)).sort("utc_ns")
        features = self._read("features", (campaign, flight)).sort("utc_ns")
        return state, features


def _reference(wh: Warehouse, facts: CampaignFacts, wanted: str | None) -> str:
    """The station evaluated against: the model's reference, else the campaign's first station."""
    if not facts.stations:
        raise WarehouseError(f"{wh.uri}: campaign {facts.name} has no station to evaluate against")
    reference = wanted or facts.stations[0].id
    if facts.station(reference) is None:
        raise WarehouseError(
            f"{wh.uri}: campaign {facts.name} has no station {reference!r}; "
            f"its stations: {', '.join(s.id for s in facts.stations)}"
        )
    return reference


def _ground_estimates(
    state: pl.DataFrame, facts: CampaignFacts, reference: str, stations: Mapping[str, Array]
) -> dict[str, Array]:
    """The wind at the drone as the ground stations alone tell it (the training targets of ``--target``)."""
    ground = {f"station:{k}": v for k, v in stations.items()}
    if reference in stations:
        ground["convection"] = target_series(state, facts, "convection", reference)
    if len(stations) > 1:
        ground["stations-weighted"] = target_series(state, facts, "stations-weighted", reference)
    return ground


def _turned(values: Array, at: npt.NDArray[np.int64], alpha: Array) -> Array:
    """Rows ``at`` of an (east, north) series (NaN for -1), rotated by each example's alpha (eqs 6.6-6.10)."""
    picked = (
        np.where((at >= 0)[:, None], values[np.clip(at, 0, None)], np.nan)
        if values.size
        else np.full((at.size, 2), np.nan)
    )
    e, n = rotate_z(picked[:, 0], picked[:, 1], alpha)
    return np.column_stack([e, n])


def _predict(estimator: Estimator, state: pl.DataFrame, features: pl.DataFrame) -> tuple[Array, Array]:
    """The estimate on every row of ``state`` and its one-sigma (NaN where none)."""
    estimates = estimator.predict(state, features)
    joined = state.select("utc_ns").join(estimates, on="utc_ns", how="left", maintain_order="left")
    return _pair(joined, "wind_e", "wind_n"), _pair(joined, "wind_e_std", "wind_n_std")


def _errors(estimate: Array, against: Array) -> dict[str, Any]:
    return wind_errors(estimate[:, 0], estimate[:, 1], against[:, 0], against[:, 1])


def _score(samples: Mapping[str, Array], calibration: Calibration | None) -> dict[str, dict[str, Any]]:
    """Errors of the estimate against the reference and, where any is known, the truth, with the coverage of each
    by the estimate's sigma (and of the truth by the variant with the station discrepancy removed)."""
    estimate = samples["estimate"]
    std = samples.get("std", np.full(estimate.shape, np.nan))
    scores = {"reference": _errors(estimate, samples["reference"]) | coverage(estimate, std, samples["reference"])}
    truth = samples.get("truth")
    if truth is not None and np.isfinite(truth).any():
        removed = None if calibration is None else coverage(estimate, calibration.discrepancy_removed(std), truth)
        scores["truth"] = (
            _errors(estimate, truth)
            | coverage(estimate, std, truth)
            | {
                f"coverage_{k}sigma_discrepancy_removed": None if removed is None else removed[f"coverage_{k}sigma"]
                for k in (1, 2)
            }
        )
    return scores


def _uncertainty(
    calibration: Calibration | None, validation: Mapping[str, Array], test: Mapping[str, Array]
) -> dict[str, Any]:
    """``metrics.json``'s ``uncertainty``: the calibration and the observed coverage at each normal level."""
    curves: dict[str, list[float | None]] = {}
    for split, samples in (("validation", validation), ("test", test)):
        if "estimate" not in samples:
            continue
        for against in ("reference", "truth"):
            values = samples.get(against)
            if values is not None and "std" in samples and np.isfinite(values).any():
                curve = coverage_curve(samples["estimate"], samples["std"], values)
                if any(v is not None for v in curve):
                    curves[f"{split}/{against}"] = curve
    return {
        "calibrated": calibration is not None,
        "calibration": None if calibration is None else calibration.to_dict(),
        "levels": list(COVERAGE_LEVELS),
        "curves": curves,
    }


def _concat(parts: Sequence[Mapping[str, Array]]) -> dict[str, Array]:
    names = {k for p in parts for k in p}
    return {k: np.concatenate([p[k] for p in parts if k in p]) if parts else np.zeros((0, 2)) for k in names}


def _averaging_curves(
    series: Sequence[FlightSeries], rate_hz: float, pairs: Mapping[str, tuple[str, str]]
) -> dict[str, list[float | None]]:
    """RMSE against each moving-average window (both signals averaged alike) over the scored rows of every flight.

    ``pairs`` maps a curve's name to two of :meth:`FlightSeries.signal`'s names (estimate, against).
    """
    curves: dict[str, list[float | None]] = {}
    for curve, (left, right) in pairs.items():
        values: list[float | None] = []
        for seconds in AVERAGING_WINDOWS_S:
            width = max(1, round(seconds * rate_hz))
            squared: list[Array] = []
            for s in series:
                a, b = s.signal(left), s.signal(right)
                if a is not None and b is not None:
                    d = _averaged(a, s.scored, width) - _averaged(b, s.scored, width)
                    squared.append(0.5 * np.sum(d[s.scored] ** 2, axis=1))
            values.append(_root_mean(squared))
        if any(v is not None for v in values):
            curves[curve] = values
    return curves


def _weibull(name: str, speeds: Array) -> dict[str, Any]:
    fit = weibull_fit(speeds)
    finite = speeds[np.isfinite(speeds)]
    return {
        "signal": name,
        "shape_k": None if fit is None else fit[0],
        "scale": None if fit is None else fit[1],
        "mean_speed": float(finite.mean()) if finite.size else None,
        "n": int(finite.size),
    }


def evaluate_estimator(
    warehouse: str | Warehouse,
    estimator: Estimator,
    model: ModelInfo,
    *,
    truth_dir: str | os.PathLike[str] | None = None,
    campaigns: Sequence[str] | None = None,
    progress: Progress | None = None,
) -> Evaluation:
    """Score an observer on the validation and test examples of a warehouse's views, with the floors.

    Args:
        warehouse: the warehouse (its views materialised).
        estimator: the observer.
        model: its id, kind, scope, rpm, target and reference station (None: each campaign's first station).
        truth_dir: a campaign folder with ``truth/wind.parquet`` (DESIGN.md's truth contract); None: the truth in
            the ``state`` view, if the views were materialised with it.
        campaigns: the campaigns to evaluate on (None: every campaign of the ``examples`` view).
        progress: called with a line of text per step.

    Returns:
        An :class:`Evaluation`; its ``metrics`` are ``metrics.json``.

    Raises:
        WarehouseError: no views, no examples of the campaigns, or a reference station the campaign lacks.
        CampaignError: a truth folder without a truth file, or a truth file lacking a column.
    """
    say = progress or (lambda _: None)
    started = time.perf_counter()
    wh = open_warehouse(warehouse)
    views = _Views(wh)
    examples = views.examples
    if campaigns is not None:
        examples = examples.filter(pl.col("campaign").is_in(list(campaigns)))
    if examples.height == 0:
        raise WarehouseError(f"{wh.uri}: the examples view has no examples to evaluate on; run `windscope views`")
    truth_file = None if truth_dir is None else read_truth_dir(truth_dir)
    facts: dict[str, CampaignFacts] = {}
    references: dict[str, str] = {}
    for name in sorted(set(examples["campaign"].to_list())):
        facts[name] = campaign_facts(wh, name)
        references[name] = _reference(wh, facts[name], model.reference)

    validation_parts: list[dict[str, Array]] = []
    test_parts: dict[str, dict[str, Array]] = {}
    series: list[FlightSeries] = []
    pair_series: dict[str, list[tuple[Array, Array, npt.NDArray[np.bool_]]]] = {}
    rates: list[float] = []
    say("validation examples")
    windows, validation_rows = load_windows(wh, estimator.columns, split="validation", window=estimator.window)
    validation_rows = validation_rows.with_row_index("i").filter(pl.col("campaign").is_in(list(facts)))
    validation_estimate = estimator.predict_windows(windows) if len(windows) else np.zeros((0, 2))
    sigma = estimator.uncertainty(windows, validation_estimate) if len(windows) else None
    validation_std = np.full_like(validation_estimate, np.nan) if sigma is None else sigma
    by_flight = examples.partition_by(["campaign", "flight"], as_dict=True, maintain_order=True)
    for key, rows in sorted(by_flight.items(), key=lambda item: (str(item[0][0]), str(item[0][1]))):
        campaign, flight = str(key[0]), str(key[1])
        say(f"evaluating {campaign}/{flight}")
        state, features = views.flight(campaign, flight)
        utc = state["utc_ns"].to_numpy()
        if utc.size > 1:
            rates.append(1e9 / float(np.median(np.diff(utc))))
        if truth_file is not None:
            truth = _truth_on_grid(truth_file, flight, utc)
            if truth is not None:
                state = state.with_columns(
                    pl.Series("wind_true_e", truth[:, 0]).fill_nan(None),
                    pl.Series("wind_true_n", truth[:, 1]).fill_nan(None),
                )
        reference = references[campaign]
        airborne = (
            state.select("utc_ns")
            .join(features.select("utc_ns", "airborne"), on="utc_ns", how="left", maintain_order="left")["airborne"]
            .fill_null(False)
            .to_numpy()
        )
        stations = {s.id: _pair(state, f"wind_e_{s.id}", f"wind_n_{s.id}") for s in facts[campaign].stations}
        stations = {k: v for k, v in stations.items() if np.isfinite(v).any()}
        for other, theirs in stations.items():
            mine = stations.get(reference)
            if other != reference and mine is not None:
                both = airborne & np.isfinite(mine).all(axis=1) & np.isfinite(theirs).all(axis=1)
                if both.any():
                    pair_series.setdefault(f"{reference}/{other}", []).append((mine, theirs, both))

        row_of = {int(t): i for i, t in enumerate(utc)}
        held = validation_rows.filter((pl.col("campaign") == campaign) & (pl.col("flight") == flight))
        if held.height:
            at = np.array([row_of.get(int(t), -1) for t in held["target_utc_ns"].to_numpy()], dtype=np.int64)
            alpha = held["alpha"].to_numpy()
            index = held["i"].to_numpy()
            validation_parts.append(
                {
                    "estimate": validation_estimate[index],
                    "std": validation_std[index],
                    "reference": _turned(_pair(state, f"wind_e_{reference}", f"wind_n_{reference}"), at, alpha),
                    "truth": _turned(_pair(state, "wind_true_e", "wind_true_n"), at, alpha),
                }
            )
        tests = rows.filter(pl.col("split") == "test")
        if tests.height:
            estimate, std = _predict(estimator, state, features)
            at = np.array([row_of.get(int(t), -1) for t in tests["target_utc_ns"].to_numpy()], dtype=np.int64)
            at = at[at >= 0]
            samples = {
                "estimate": estimate[at],
                "std": std[at],
                "reference": _pair(state, f"wind_e_{reference}", f"wind_n_{reference}")[at],
                "truth": _pair(state, "wind_true_e", "wind_true_n")[at],
            }
            ground = _ground_estimates(state, facts[campaign], reference, stations)
            scored = np.zeros(utc.size, dtype=bool)
            scored[at] = True
            truth_series = _pair(state, "wind_true_e", "wind_true_n")
            series.append(
                FlightSeries(
                    campaign=campaign,
                    flight=flight,
                    utc_ns=utc,
                    estimate=estimate,
                    reference=stations.get(reference, np.full((utc.size, 2), np.nan)),
                    truth=truth_series if np.isfinite(truth_series).any() else None,
                    ground=ground,
                    scored=scored,
                    airborne=airborne,
                    std=std,
                )
            )
            name = flight if flight not in test_parts else f"{campaign}/{flight}"
            test_parts[name] = {**samples, **{k: v[at] for k, v in ground.items()}}

    rate_hz = float(np.median(rates)) if rates else 4.0
    validation = _concat(validation_parts)
    test = _concat(list(test_parts.values()))
    splits: dict[str, Any] = {}
    if validation_parts:
        splits["validation"] = _score(validation, estimator.calibration)
    if test_parts:
        splits["test"] = _score(test, estimator.calibration)
        for flight, samples in test_parts.items():
            splits[f"test/{flight}"] = _score(samples, estimator.calibration)
    floor = _floors(test, test_parts, pair_series)
    curves = {"model/reference": ("estimate", "reference")}
    has_truth = any(s.truth is not None for s in series)
    if has_truth:
        curves |= {
            "model/truth": ("estimate", "truth"),
            "station/truth": ("reference", "truth"),
            "convection/truth": ("convection", "truth"),
            "stations-weighted/truth": ("stations-weighted", "truth"),
        }
    averaging: dict[str, Any] = {"window_s": list(AVERAGING_WINDOWS_S)}
    averaging["curves"] = _averaging_curves(series, rate_hz, curves)
    averaging["curves"] |= _pair_curves(pair_series, rate_hz)
    distributions = [_weibull("estimate", np.hypot(*test.get("estimate", np.zeros((0, 2))).T))]
    distributions.append(_weibull("reference", np.hypot(*test.get("reference", np.zeros((0, 2))).T)))
    if has_truth:
        distributions.append(_weibull("truth", np.hypot(*test["truth"].T)))
    metrics: dict[str, Any] = {
        "model": model.id,
        "kind": model.kind,
        "scope": model.scope,
        "rpm": model.rpm,
        "target": model.target,
        "reference": references,
        "truth": "none" if not has_truth else ("truth_dir" if truth_dir is not None else "views"),
        "warehouse": wh.uri,
        "rate_hz": rate_hz,
        "splits": splits,
        "floor": floor,
        "averaging": averaging,
        "weibull": {d["signal"]: d for d in distributions},
        "uncertainty": _uncertainty(estimator.calibration, validation, test),
        "seconds": round(time.perf_counter() - started, 2),
    }
    return Evaluation(metrics=metrics, test_series=tuple(series), validation=validation, test=test, rate_hz=rate_hz)


def _floors(
    test: Mapping[str, Array],
    test_parts: Mapping[str, Mapping[str, Array]],
    pairs: Mapping[str, Sequence[tuple[Array, Array, npt.NDArray[np.bool_]]]],
) -> dict[str, Any]:
    """The floors: on the test samples each station and the convection model taken as the wind at the drone
    (against truth, and against the reference station), and between two stations over the airborne rows where
    both report."""

    def on(samples: Mapping[str, Array]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name in sorted(k for k in samples if k.startswith("station:") or k in GROUND_ESTIMATES):
            # A station against the reference is the station pair floor; here each is the wind at the drone.
            towards = ("truth",) if name.startswith("station:") else ("reference", "truth")
            errors = {
                against: _errors(samples[name], samples[against])
                for against in towards
                if against in samples and np.isfinite(samples[against]).any()
            }
            if any(e["n"] for e in errors.values()):
                out[name] = errors
        return out

    floor: dict[str, Any] = {}
    if test_parts:
        floor["test"] = on(test)
        by_truth = {
            k.split(":", 1)[1]: v["truth"]["rmse"]
            for k, v in floor["test"].items()
            if k.startswith("station:") and "truth" in v and v["truth"]["rmse"] is not None
        }
        floor["best_station"] = min(by_truth, key=lambda k: by_truth[k]) if by_truth else None
        for flight, samples in test_parts.items():
            floor[f"test/{flight}"] = on(samples)
    stations = {}
    for name, flights in pairs.items():
        mine = np.concatenate([a[keep] for a, _, keep in flights])
        theirs = np.concatenate([b[keep] for _, b, keep in flights])
        stations[name] = _errors(mine, theirs)
    if stations:
        floor["stations"] = stations
    return floor


def _pair_curves(
    pairs: Mapping[str, Sequence[tuple[Array, Array, npt.NDArray[np.bool_]]]], rate_hz: float
) -> dict[str, list[float | None]]:
    """RMSE versus averaging window between two stations over the airborne rows where both report (fig 6.17)."""
    out: dict[str, list[float | None]] = {}
    for name, flights in pairs.items():
        values: list[float | None] = []
        for seconds in AVERAGING_WINDOWS_S:
            width = max(1, round(seconds * rate_hz))
            squared = []
            for a, b, keep in flights:
                d = _averaged(a, keep, width) - _averaged(b, keep, width)
                squared.append(0.5 * np.sum(d[keep] ** 2, axis=1))
            values.append(_root_mean(squared))
        out[f"stations {name}"] = values
    return out


def _averaged(values: Array, keep: npt.NDArray[np.bool_], width: int) -> Array:
    """Both axes' moving average over the kept rows only (others count as missing)."""
    return np.column_stack([moving_average(np.where(keep, values[:, j], np.nan), width) for j in (0, 1)])


def _root_mean(squared: Sequence[Array]) -> float | None:
    pooled = np.concatenate(list(squared)) if squared else np.zeros(0)
    pooled = pooled[np.isfinite(pooled)]
    return float(np.sqrt(pooled.mean())) if pooled.size else None


def write_metrics(model_dir: str | os.PathLike[str], metrics: Mapping[str, Any]) -> Path:
    """Write ``metrics.json`` into a model folder (atomically) and return its path."""
    from windscope.atomic import atomic_write_bytes

    path = Path(model_dir) / METRICS_FILE
    atomic_write_bytes(path, (json.dumps(metrics, indent=2, sort_keys=True) + "\n").encode("utf-8"))
    return path


@dataclass(frozen=True)
class EvaluateSummary:
    """What :func:`evaluate` wrote (``windscope evaluate --json``).

    Attributes:
        model: the model id.
        model_dir: its folder.
        metrics_file: ``metrics.json`` in the model folder.
        report: the report's ``index.html`` (None: no report asked for).
        predictions: :class:`~windscope.models.predict.PredictSummary` as a dict (None: not written).
        metrics: the content of ``metrics.json``.
    """

    model: str
    model_dir: str
    metrics_file: str
    report: str | None
    predictions: dict[str, Any] | None
    metrics: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        """JSON-able."""
        return asdict(self)


def model_info(config: Any) -> ModelInfo:
    """The :class:`ModelInfo` of a :class:`~windscope.models.config.ModelConfig`."""
    return ModelInfo(
        id=config.id,
        kind=config.kind,
        scope=config.scope,
        rpm=config.rpm,
        target=config.target,
        reference=config.reference,
    )


def evaluate(
    warehouse: str | os.PathLike[str],
    model_dir: str | os.PathLike[str],
    *,
    report_dir: str | os.PathLike[str] | None = None,
    truth_dir: str | os.PathLike[str] | None = None,
    report: bool = True,
    predictions: bool = True,
    progress: Progress | None = None,
) -> EvaluateSummary:
    """Evaluate a model folder (``windscope evaluate``): ``metrics.json`` into the folder, the HTML report, and
    the model's estimates of every flight with views into the ``predictions`` table.

    Args:
        warehouse: the warehouse (with views).
        model_dir: the model folder (``windscope train`` wrote it).
        report_dir: the report folder (None: ``<model_dir>/report``).
        truth_dir: a campaign folder following the truth contract (see :func:`evaluate_estimator`).
        report: write the HTML report.
        predictions: write the predictions table.
        progress: called with a line of text per step.

    Raises:
        ModelNotFoundError: no model folder there.
        WarehouseError, CampaignError: as :func:`evaluate_estimator`.
    """
    from windscope.models.predict import predict_flights
    from windscope.models.registry import load_model, rewrite_model_folder
    from windscope.models.report import REPORT_PAGE, write_report

    say = progress or (lambda _: None)
    model = load_model(model_dir)
    folder = Path(model_dir).expanduser().resolve()
    fitted = model.calibration is None
    if fitted:
        say("no calibration (a model trained before calibrations): fitting one on the validation set")
        model.calibration = _calibration_on_evaluate(os.fspath(warehouse), model)
    evaluation = evaluate_estimator(
        os.fspath(warehouse), model, model_info(model.config), truth_dir=truth_dir, progress=say
    )
    page_dir = Path(report_dir).expanduser().resolve() if report_dir is not None else folder / "report"
    inside = page_dir.is_relative_to(folder)
    page = None

    def add_to_folder(copy: Path) -> None:
        # Everything evaluate adds to the model folder changes in one swap, together with its SHA256SUMS.
        if fitted and model.calibration is not None:
            model.calibration.save(copy)
        write_metrics(copy, evaluation.metrics)
        if report and inside:
            say("writing the report")
            write_report(evaluation, copy / page_dir.relative_to(folder), history=model.history or None)

    rewrite_model_folder(folder, add_to_folder)
    metrics_file = folder / METRICS_FILE
    if report:
        if not inside:
            say("writing the report")
            write_report(evaluation, page_dir, history=model.history or None)
        page = page_dir / REPORT_PAGE
    written = None
    if predictions:
        # The test flights were estimated whole above: write those estimates rather than predicting them again.
        known = {
            (s.campaign, s.flight): pl.DataFrame(
                {
                    "utc_ns": s.utc_ns,
                    "wind_e": s.estimate[:, 0],
                    "wind_n": s.estimate[:, 1],
                    **({"wind_e_std": s.std[:, 0], "wind_n_std": s.std[:, 1]} if s.std is not None else {}),
                }
            ).fill_nan(None)
            for s in evaluation.test_series
        }
        written = predict_flights(os.fspath(warehouse), model, progress=say, known=known).to_dict()
    return EvaluateSummary(
        model=model.id,
        model_dir=str(folder),
        metrics_file=str(metrics_file),
        report=None if page is None else str(page),
        predictions=written,
        metrics=evaluation.metrics,
    )


def _calibration_on_evaluate(warehouse: str, model: Any) -> Calibration | None:
    """The calibration ``train_model`` would have fitted, for a model trained before calibrations existed: from
    the same validation set (:func:`~windscope.models.data.learning_sets` of this warehouse's views). None when
    the views cannot give it (the model then scores no coverage, and says so)."""
    from windscope.errors import WindscopeError
    from windscope.models.data import learning_sets
    from windscope.models.uncertainty import calibrate_model

    try:
        _, validation, _ = learning_sets(warehouse, model.config)
    except WindscopeError:
        return None
    return calibrate_model(
        model, validation.windows, validation.wind, validation.examples, warehouse, fitted_at="evaluate"
    )
