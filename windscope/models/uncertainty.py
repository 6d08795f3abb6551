"""How sure a wind observer is: a one-sigma uncertainty of ``wind_e`` and ``wind_n`` for every estimate.

Every model kind gets the same honest treatment, because every one of them learned from a reference station and
not from the wind at the drone, and a real user has no truth to calibrate against:

1. **Residuals against what the user has.** The calibration is fitted on the validation examples (rotated windows
   of the learning flights, never the test flights): ``r = estimate - target`` per axis, the target being what the
   model learned from (the reference station's wind by default).
2. **Sigma as a function of a conditioner.** ``sigma(c)`` is half the 95.45 % quantile of ``|r|`` in equal-count
   bins of a conditioner ``c``, interpolated linearly between the bins' medians and held constant beyond them: for
   normal errors that is their standard deviation; for the observers' real residuals, which are not normal (a
   physics baseline's are a bias along the airspeed plus noise: few small, few large), it is the sigma that makes
   +-2 sigma the 95 % interval users read it as, where the RMS left +-2 sigma covering 98.3 % of the true wind
   (constant drag, seed 1) and +-1 sigma 57 %. The
   conditioners: ``none`` (one sigma per axis), ``ground_speed`` (|p_dot| at T-1: a fast square leaves larger
   errors than a hover), ``estimate_speed`` (|V_w| estimated), ``airspeed`` (|p_dot - V_w| estimated: the drag
   the drone feels, which the examples' grid reduction spreads evenly, so that the validation set over-represents
   high airspeeds and one sigma for all would overstate a hover's error) and, for the GPR, ``gp_std`` (its own
   predictive standard deviation, recalibrated by the bins) and ``gp_raw`` (that standard deviation as it is).
   Which one is used is chosen on held-out flights: a two-fold split of the validation flights (fit on one half,
   score the Gaussian negative log-likelihood of the other, and back), so a conditioner is kept only if it improves
   that score by at least 0.01 nats per value over one constant sigma on flights it was not fitted on; every
   candidate's score is saved.
3. **The station is not the drone.** A residual against the station is ``(estimate - wind at the drone) + (wind
   at the drone - station)``. Were the two terms independent, the residual variance would overstate the error
   against the wind at the drone by the station-to-drone discrepancy's variance, and taking that out would be
   right. It is estimated (:func:`station_discrepancy`: where the campaign has a second station, from the two
   stations' disagreement over the airborne rows, scaled from their separation to the drone's median distance
   from the reference by Kolmogorov's r^(2/3) structure function) and recorded, but **not** taken out: the terms
   are not independent, and the data say so without any truth: a hybrid GRU's validation sigma against the
   station (0.25 m/s on the default campaign) is *smaller* than that discrepancy (0.33 m/s), which independence
   would forbid unless the estimate were 30 % too large. A model that learned the station follows it, with the
   drone's own information, so its error against the true wind is about (or below) its error against the
   station, and a sigma with the discrepancy
   removed covered the true wind at only 66-83 % (GRU) and 58-73 % (GPR) within 2 sigma on the simulated test
   flights, where the station-calibrated sigma covers 95-99 % (benchmarks/RESULTS.md). The sigma (``std``, what
   ``predictions`` carries) is therefore the station-calibrated one, for the station's reading and for the wind at
   the drone alike; :meth:`Calibration.discrepancy_removed` gives the other variant, which ``evaluate`` scores
   beside it.

Validation windows come from the learning flights, rotated and grid-reduced, so they over-represent rare, high
drag conditions: a baseline's validation residuals are larger than on whole flights (constant drag, seed 1: 1.15 vs
0.65 m/s RMS against the station). The airspeed conditioner takes part of that out; the rest leaves the sigma
conservative on whole flights: ``benchmarks/bench_uncertainty.py`` measured the true wind within 2 sigma on the
complete test flights at 95-99.5 % over simulator seeds and vehicles (hovers near 99 %, the fast square 94-99 %),
and a user sees the same without truth, against the station on held-out flights.

``calibration.json`` in the model folder holds the fit (:meth:`Calibration.to_dict`); a model trained before
calibrations existed has none until ``windscope evaluate`` fits one from the validation set (``fitted_at``
``evaluate``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from statistics import NormalDist
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from windscope.errors import WindscopeError
from windscope.models.config import TRIANGLE

if TYPE_CHECKING:
    import polars as pl

    from windscope.models.registry import TrainedModel
    from windscope.schemas.campaign import CampaignFacts

__all__ = [
    "CALIBRATION",
    "CONDITIONERS",
    "COVERAGE_LEVELS",
    "MIN_WIND_FRACTION",
    "Calibration",
    "CalibrationError",
    "Discrepancy",
    "calibrate_model",
    "conditioner_values",
    "coverage",
    "coverage_curve",
    "fit_calibration",
    "load_calibration",
    "normal_coverage",
    "station_discrepancy",
]

Array = npt.NDArray[np.float64]
CALIBRATION = "calibration.json"
CALIBRATION_VERSION = 1
CONDITIONERS = ("none", "ground_speed", "estimate_speed", "airspeed", "gp_std", "gp_raw")
# The variant with the station discrepancy removed never claims the model more than twice as sure as its residuals.
MIN_WIND_FRACTION = 0.5
# Bins of the conditioner: enough residuals per bin that each bin's sigma is known to ~5 % (1/sqrt(2 n)).
_MIN_PER_BIN = 200
_MAX_BINS = 8
# A conditioner must beat one constant sigma by this much held-out negative log-likelihood per axis value (nats: a
# 1 % likelihood gain) to be kept; smaller gains are within what the two folds' difference makes by chance.
_MIN_GAIN_NLL = 0.01
# Two-sided normal probabilities of the calibration curve (observed vs expected coverage).
COVERAGE_LEVELS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.6827, 0.7, 0.8, 0.9, 0.95, 0.9545, 0.99)
_TWO_SIGMA_LEVEL = math.erf(2.0 / math.sqrt(2.0))
# Kolmogorov's inertial-range structure function: the variance of a wind difference grows as r^(2/3).
_STRUCTURE_EXPONENT = 2.0 / 3.0


class CalibrationError(WindscopeError):
    """A calibration cannot be fitted (too few residuals) or a calibration.json cannot be read."""


def normal_coverage(k: float) -> float:
    """The probability that a normal variable is within ``k`` standard deviations of its mean."""
    return math.erf(k / math.sqrt(2.0))


@dataclass(frozen=True)
class Discrepancy:
    """The station-to-drone discrepancy taken out of the station sigma (m/s per axis; 0 when unknown).

    Attributes:
        std_e, std_n: its one-sigma per axis at the drone's median distance from the reference station.
        method: how it was found (``none``: one station only, nothing taken out).
        pair: ``reference/other`` stations compared; None without.
        separation_m: their horizontal distance.
        drone_distance_m: the drone's median horizontal distance from the reference station on the rows used.
        scale: (drone_distance / separation)^(2/3), applied to the pair's difference variance.
        rows: airborne rows where both stations reported.
    """

    std_e: float = 0.0
    std_n: float = 0.0
    method: str = "none"
    pair: str | None = None
    separation_m: float | None = None
    drone_distance_m: float | None = None
    scale: float | None = None
    rows: int = 0


@dataclass(frozen=True)
class Calibration:
    """A fitted uncertainty model: per-axis sigma over a conditioner, and the station-to-drone discrepancy (recorded,
    not taken out; see the module docstring). ``calibration.json`` of a model folder.

    Attributes:
        conditioner: one of :data:`CONDITIONERS`.
        knots: the conditioner's value at each bin (its median there; empty for ``none`` and ``gp_raw``).
        sigma_e, sigma_n: half the 95.45 % quantile of the residuals' magnitude in each bin (one value for
            ``none``; for ``gp_raw`` a factor on the GP's own standard deviation, 1.0: as it is).
        discrepancy: see :class:`Discrepancy`.
        against: what the residuals were measured against (the model's training target).
        fitted_at: ``train`` or ``evaluate`` (a model trained before calibrations existed).
        examples: validation residuals used.
        flights: validation flights they came from.
        selection: per candidate conditioner, its held-out score (``nll``, ``coverage_1sigma``,
            ``coverage_2sigma`` on the other half of the flights).
    """

    conditioner: str
    knots: tuple[float, ...]
    sigma_e: tuple[float, ...]
    sigma_n: tuple[float, ...]
    discrepancy: Discrepancy = field(default_factory=Discrepancy)
    against: str = "station"
    fitted_at: str = "train"
    examples: int = 0
    flights: int = 0
    selection: dict[str, dict[str, float | None]] = field(default_factory=dict)

    def std(self, drivers: Mapping[str, Array]) -> Array:
        """(n, 2) one-sigma of each estimate (of the station's reading, and of the wind at the drone).

        Args:
            drivers: :func:`conditioner_values` of the estimates.
        """
        if self.conditioner == "none":
            n = len(next(iter(drivers.values()))) if drivers else 0
            return np.tile([self.sigma_e[0], self.sigma_n[0]], (n, 1)).astype(np.float64)
        if self.conditioner == "gp_raw":
            own = drivers["gp_raw"]
            return np.column_stack([own[:, 0] * self.sigma_e[0], own[:, 1] * self.sigma_n[0]])
        c = drivers[self.conditioner]
        return np.column_stack([np.interp(c, self.knots, self.sigma_e), np.interp(c, self.knots, self.sigma_n)])

    def discrepancy_removed(self, std: npt.ArrayLike) -> Array:
        """(n, 2) the variant of :meth:`std` with the station-to-drone discrepancy's variance taken out (never below
        :data:`MIN_WIND_FRACTION` of it): right only if model error and discrepancy were independent."""
        station = np.asarray(std, dtype=np.float64)
        taken = np.array([self.discrepancy.std_e, self.discrepancy.std_n]) ** 2
        return np.asarray(np.sqrt(np.maximum(station**2 - taken, (MIN_WIND_FRACTION * station) ** 2)), dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (``calibration.json``), with a version."""
        return {"version": CALIBRATION_VERSION, **asdict(self)}

    @classmethod
    def from_dict(cls, document: Mapping[str, Any], where: str = CALIBRATION) -> Calibration:
        """The calibration :meth:`to_dict` wrote.

        Raises:
            CalibrationError: another version, or a key missing or unknown.
        """
        if document.get("version") != CALIBRATION_VERSION:
            raise CalibrationError(
                f"{where}: calibration version {document.get('version')!r}, this windscope reads "
                f"{CALIBRATION_VERSION}; run `windscope evaluate` on the model to fit it again"
            )
        values = {k: v for k, v in document.items() if k != "version"}
        try:
            values["discrepancy"] = Discrepancy(**values.get("discrepancy", {}))
            for name in ("knots", "sigma_e", "sigma_n"):
                values[name] = tuple(float(v) for v in values[name])
            calibration = cls(**values)
        except (TypeError, KeyError, ValueError) as err:
            raise CalibrationError(f"{where}: not a windscope calibration ({err}); run `windscope evaluate`") from None
        if calibration.conditioner not in CONDITIONERS:
            raise CalibrationError(f"{where}: unknown conditioner {calibration.conditioner!r}")
        return calibration

    def save(self, folder: Path) -> Path:
        """Write ``calibration.json`` into ``folder`` (atomically); returns its path."""
        from windscope.atomic import atomic_write_text

        path = folder / CALIBRATION
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")
        return path


def load_calibration(folder: Path) -> Calibration | None:
    """The model folder's ``calibration.json``, or None when it has none (a model trained before calibrations).

    Raises:
        CalibrationError: a calibration.json that cannot be read.
    """
    path = folder / CALIBRATION
    if not path.is_file():
        return None
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise CalibrationError(
            f"{path}: not readable as JSON ({err}); run `windscope evaluate` to fit it again"
        ) from None
    return Calibration.from_dict(document, str(path))


def conditioner_values(model: TrainedModel, windows: Array, estimate: Array) -> dict[str, Array]:
    """Every conditioner's value for each window (the GPR's own standard deviation only for a GPR).

    Args:
        model: the model that made the estimates.
        windows: (n, window, len(model.columns)) raw windows.
        estimate: (n, 2) its wind estimates of them.

    Returns:
        ``ground_speed``, ``estimate_speed``, ``airspeed`` (n,) and, for a GPR, ``gp_raw`` (n, 2, m/s per axis) and
        ``gp_std`` (their mean, n).
    """
    at = windows[:, model.window - 2, :] if len(windows) else np.zeros((0, len(model.columns)))
    velocity = np.column_stack([at[:, model.columns.index(c)] for c in TRIANGLE])
    values = {
        "ground_speed": np.hypot(velocity[:, 0], velocity[:, 1]),
        "estimate_speed": np.hypot(estimate[:, 0], estimate[:, 1]),
        "airspeed": np.hypot(velocity[:, 0] - estimate[:, 0], velocity[:, 1] - estimate[:, 1]),
    }
    own = getattr(model.estimator, "predictive_std", None)
    if own is not None:
        gp = np.asarray(own(windows), dtype=np.float64) if len(windows) else np.zeros((0, 2))
        values["gp_raw"] = gp
        values["gp_std"] = gp.mean(axis=1)
    return values


def _sigma(residual: Array) -> float:
    """Half the two-sigma (95.45 %) quantile of ``|residual|``: the standard deviation of normal errors."""
    return float(np.quantile(np.abs(residual), _TWO_SIGMA_LEVEL)) / 2.0


def _binned(c: Array, residual: Array) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """Knots (bin medians) and the per-axis :func:`_sigma` of equal-count bins of ``c``."""
    bins = max(1, min(_MAX_BINS, c.size // _MIN_PER_BIN))
    order = np.argsort(c, kind="stable")
    knots, sigma_e, sigma_n = [], [], []
    for part in np.array_split(order, bins):
        knots.append(float(np.median(c[part])))
        sigma_e.append(_sigma(residual[part, 0]))
        sigma_n.append(_sigma(residual[part, 1]))
    return tuple(knots), tuple(sigma_e), tuple(sigma_n)


def _fit_one(name: str, drivers: Mapping[str, Array], residual: Array) -> Calibration:
    if name == "none":
        return Calibration("none", (), (_sigma(residual[:, 0]),), (_sigma(residual[:, 1]),))
    if name == "gp_raw":
        return Calibration("gp_raw", (), (1.0,), (1.0,))
    knots, sigma_e, sigma_n = _binned(drivers[name], residual)
    return Calibration(name, knots, sigma_e, sigma_n)


def _score(calibration: Calibration, drivers: Mapping[str, Array], residual: Array) -> dict[str, float | None]:
    """Mean Gaussian negative log-likelihood per axis value (constant dropped) and the 1- and 2-sigma coverage."""
    std = np.maximum(calibration.std(drivers), 1e-9)
    z = residual / std
    return {
        "nll": float(np.mean(np.log(std) + 0.5 * z**2)),
        "coverage_1sigma": float(np.mean(np.abs(z) <= 1.0)),
        "coverage_2sigma": float(np.mean(np.abs(z) <= 2.0)),
    }


def _folds(groups: Sequence[str]) -> npt.NDArray[np.bool_]:
    """Membership of fold A: alternate distinct groups (flights) in sorted order; one group: its first half."""
    names = sorted(set(groups))
    if len(names) >= 2:
        first = set(names[0::2])
        return np.array([g in first for g in groups], dtype=bool)
    fold = np.zeros(len(groups), dtype=bool)
    fold[: len(groups) // 2] = True
    return fold


def _subset(drivers: Mapping[str, Array], keep: npt.NDArray[np.bool_]) -> dict[str, Array]:
    return {k: v[keep] for k, v in drivers.items()}


def fit_calibration(
    drivers: Mapping[str, Array],
    residual: npt.ArrayLike,
    groups: Sequence[str],
    *,
    discrepancy: Discrepancy | None = None,
    against: str = "station",
    fitted_at: str = "train",
) -> Calibration:
    """Fit the uncertainty model on validation residuals, choosing the conditioner on held-out flights.

    Args:
        drivers: :func:`conditioner_values` of the validation estimates.
        residual: (n, 2) estimate minus target.
        groups: each residual's flight (``campaign/flight``): the two folds never share a flight.
        discrepancy: the station-to-drone discrepancy (:func:`station_discrepancy`); None: not known.
        against: what the targets are (recorded).
        fitted_at: ``train`` or ``evaluate`` (recorded).

    Raises:
        CalibrationError: fewer than 20 finite residuals.
    """
    r = np.asarray(residual, dtype=np.float64)
    finite = np.asarray(np.isfinite(r).all(axis=1), dtype=np.bool_)
    for values in drivers.values():
        finite = finite & np.asarray(np.isfinite(values).reshape(len(values), -1).all(axis=1), dtype=np.bool_)
    if finite.sum() < 20:
        raise CalibrationError(
            f"only {int(finite.sum())} finite validation residuals; a calibration needs at least 20 (train with more "
            "validation examples)"
        )
    r = r[finite]
    kept = _subset(drivers, finite)
    group_list = [g for g, ok in zip(groups, finite, strict=True) if ok]
    fold = _folds(group_list)
    candidates = [c for c in CONDITIONERS if c == "none" or c in kept]
    selection: dict[str, dict[str, float | None]] = {}
    for name in candidates:
        scores = []
        if fold.any() and (~fold).any():
            for train_side in (fold, ~fold):
                fitted = _fit_one(name, _subset(kept, train_side), r[train_side])
                scores.append(_score(fitted, _subset(kept, ~train_side), r[~train_side]))
        selection[name] = {
            key: (float(np.mean([s[key] for s in scores if s[key] is not None])) if scores else None)
            for key in ("nll", "coverage_1sigma", "coverage_2sigma")
        }
    scored = {k: v["nll"] for k, v in selection.items() if v["nll"] is not None}
    chosen = min(scored, key=lambda k: scored[k]) if scored else "none"
    if "none" in scored and scored[chosen] > scored["none"] - _MIN_GAIN_NLL:
        chosen = "none"
    final = _fit_one(chosen, kept, r)
    return Calibration(
        conditioner=final.conditioner,
        knots=final.knots,
        sigma_e=final.sigma_e,
        sigma_n=final.sigma_n,
        discrepancy=discrepancy or Discrepancy(),
        against=against,
        fitted_at=fitted_at,
        examples=int(r.shape[0]),
        flights=len(set(group_list)),
        selection=selection,
    )


def station_discrepancy(
    flights: Sequence[tuple[pl.DataFrame, pl.DataFrame]], facts: CampaignFacts, reference: str
) -> Discrepancy:
    """The station-to-drone discrepancy of one campaign's learning flights, from its two stations' disagreement.

    Over the airborne rows where the reference and another station both report: the per-axis variance of their
    difference, scaled by (drone distance / station separation)^(2/3) to the drone's median horizontal distance
    from the reference (Kolmogorov's structure function). With several other stations, the nearest one to the
    reference is used.

    Args:
        flights: ``(state, features)`` frames of the learning flights.
        facts: the campaign's facts (station positions).
        reference: the station the model learned from.

    Returns:
        The discrepancy; ``method`` ``none`` (zero) when no other station reported with the reference.
    """
    ref = facts.station(reference)
    others = [s for s in facts.stations if s.id != reference]
    if ref is None or not others:
        return Discrepancy()
    here = np.asarray(ref.position[:2], dtype=np.float64)
    other = min(others, key=lambda s: float(np.hypot(*(np.asarray(s.position[:2]) - here))))
    separation = float(np.hypot(*(np.asarray(other.position[:2], dtype=np.float64) - here)))
    differences, distances = [], []
    for state, features in flights:
        needed = [f"wind_{a}_{s}" for s in (reference, other.id) for a in ("e", "n")]
        if any(c not in state.columns for c in needed) or separation <= 0:
            continue
        joined = state.join(features.select("utc_ns", "airborne"), on="utc_ns", how="left")
        frame = joined.filter(joined["airborne"].fill_null(False)).fill_nan(None).drop_nulls(needed)
        if frame.height == 0:
            continue
        differences.append(
            np.column_stack(
                [frame[f"wind_{a}_{reference}"].to_numpy() - frame[f"wind_{a}_{other.id}"].to_numpy() for a in "en"]
            )
        )
        distances.append(np.hypot(frame["pos_e"].to_numpy() - here[0], frame["pos_n"].to_numpy() - here[1]))
    if not differences:
        return Discrepancy()
    d = np.concatenate(differences)
    distance = float(np.median(np.concatenate(distances)))
    scale = (distance / separation) ** _STRUCTURE_EXPONENT
    variance = d.var(axis=0) * scale
    return Discrepancy(
        std_e=float(np.sqrt(variance[0])),
        std_n=float(np.sqrt(variance[1])),
        method="two stations, r^(2/3) to the drone's distance",
        pair=f"{reference}/{other.id}",
        separation_m=separation,
        drone_distance_m=distance,
        scale=float(scale),
        rows=int(d.shape[0]),
    )


def _standardised_errors(estimate: npt.ArrayLike, std: npt.ArrayLike, against: npt.ArrayLike) -> tuple[Array, Array]:
    """``|estimate - against| / std`` and ``std`` over the samples where all three are finite and ``std`` > 0."""
    e, s, t = (np.asarray(a, dtype=np.float64) for a in (estimate, std, against))
    ok = np.isfinite(e) & np.isfinite(s) & np.isfinite(t) & (s > 0)
    return np.abs(e[ok] - t[ok]) / s[ok], s[ok]


def coverage(estimate: npt.ArrayLike, std: npt.ArrayLike, against: npt.ArrayLike) -> dict[str, Any]:
    """How often ``against`` lies within 1 and 2 sigma of the estimate, both axes pooled (finite samples only).

    Returns:
        ``coverage_1sigma``, ``coverage_2sigma`` (fractions; a calibrated normal gives 0.683 and 0.954),
        ``std_mean`` (m/s, the mean sigma: how sharp), ``z_rms`` (RMS of error / sigma: 1 when calibrated) and
        ``n_coverage`` (axis values counted); None values without samples.
    """
    z, sigma = _standardised_errors(estimate, std, against)
    if not z.size:
        return {"coverage_1sigma": None, "coverage_2sigma": None, "std_mean": None, "z_rms": None, "n_coverage": 0}
    return {
        "coverage_1sigma": float(np.mean(z <= 1.0)),
        "coverage_2sigma": float(np.mean(z <= 2.0)),
        "std_mean": float(np.mean(sigma)),
        "z_rms": float(np.sqrt(np.mean(z**2))),
        "n_coverage": int(z.size),
    }


def coverage_curve(estimate: npt.ArrayLike, std: npt.ArrayLike, against: npt.ArrayLike) -> list[float | None]:
    """Observed coverage at each of :data:`COVERAGE_LEVELS`' normal intervals (the calibration plot's points)."""
    z, _ = _standardised_errors(estimate, std, against)
    if not z.size:
        return [None for _ in COVERAGE_LEVELS]
    # The two-sided interval holding probability p reaches the normal's (1 + p) / 2 quantile.
    return [float(np.mean(z <= NormalDist().inv_cdf((1.0 + p) / 2.0))) for p in COVERAGE_LEVELS]


def _learning_discrepancy(warehouse: str, model: TrainedModel) -> Discrepancy:
    """:func:`station_discrepancy` of the learning flights of the model's campaign with the most paired rows."""
    from windscope.models.data import read_flight
    from windscope.store.catalog import campaign_facts, open_warehouse

    wh = open_warehouse(warehouse)
    by_campaign: dict[str, list[str]] = {}
    for name in model.data.get("learning_flights") or []:
        campaign, flight = name.split("/", 1)
        by_campaign.setdefault(campaign, []).append(flight)
    best = Discrepancy()
    for campaign, flights in sorted(by_campaign.items()):
        reference = (model.data.get("references") or {}).get(campaign) or model.config.reference
        if reference is None:
            continue
        frames = [read_flight(wh, campaign, f) for f in flights]
        found = station_discrepancy(frames, campaign_facts(wh, campaign), reference)
        if found.rows > best.rows:
            best = found
    return best


def calibrate_model(
    model: TrainedModel,
    windows: Array,
    target: Array,
    examples: pl.DataFrame,
    warehouse: str | None,
    *,
    fitted_at: str = "train",
) -> Calibration | None:
    """Fit a model's calibration on its validation set (``train_model`` calls it; ``evaluate`` for older models).

    Args:
        model: the trained model.
        windows: the validation windows; target: their targets (m/s; what the model learned from).
        examples: their ``campaign, flight`` rows (the folds never split a flight).
        warehouse: where the learning flights' views are, for the station-to-drone discrepancy (None: not taken
            out).
        fitted_at: recorded in the calibration.

    Returns:
        The calibration, or None with fewer than 20 usable validation residuals (the model then says it has none).
    """
    if len(windows) < 20:
        return None
    estimate = model.predict_windows(windows)
    drivers = conditioner_values(model, windows, estimate)
    groups = [f"{c}/{f}" for c, f in examples.select("campaign", "flight").rows()]
    discrepancy = _learning_discrepancy(warehouse, model) if warehouse is not None else None
    try:
        return fit_calibration(
            drivers,
            estimate - target,
            groups,
            discrepancy=discrepancy,
            against=model.config.target,
            fitted_at=fitted_at,
        )
    except CalibrationError:
        return None
