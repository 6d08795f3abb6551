"""The campaign time base: one clock model per (flight, device), estimated, explained and honest about itself.

Each device starts from the clock its own file gives (``ReadResult.clock``). That clock is a **prior**: what
the device's own time says, with its honest uncertainty:

- GPS week and ms in the flight controller's GPS rows (or PX4's GPS UTC): exact time, but the rows are logged
  after the receiver's latency, so the boot clock is late by a latency between 0 and
  ``GPS_ROW_LATENCY_S`` (a bounded, uniform prior);
- the RPM logger's RTC start time: whole seconds (the true start is on average half a second later) and
  an undisciplined RTC's error (the reader's ``uncertainty_s``, a Gaussian prior);
- NTP-disciplined logger stamps (5 ms), GNSS epochs (the receiver's time accuracy), a manual override (exact).

Where physics links two devices, the match is a **likelihood** for the correction to the prior:

- **Flight controller vs GNSS** (thesis sec 3.3): IMU specific force rotated to ENU by the logged attitude,
  minus gravity, integrated over the intervals between GNSS epochs, must equal the change of the rover's
  velocity over those intervals (an accelerometer bias is fitted alongside, each axis weighted by its noise).
- **RPM logger vs flight controller**: the rotors' thrusts over each counting window must explain the IMU's
  vertical specific force (their sum) and its roll, pitch and yaw accelerations (their differences), up to
  fitted gains. Thrust is ``k omega^2`` of the measured speeds: no map from the logged motor commands (RCOU,
  PWM through the ESC and the thrust curve, ``MOT_THST_EXPO``) is needed, so none is assumed. The offset and
  the logger's drift are fitted jointly.

Both matches slide the IMU by fractions of its sample period. Its samples are first seen through a Gaussian
of ``EDGE_SIGMA_SAMPLES`` periods (:class:`_Smoothed`): interpolated linearly, the IMU noise's share of the
cost would ripple with the sub-sample phase and, where the signal is weak (long hovers), place the minimum up
to a quarter of a period off with a curvature that does not show it.

**Combining them.** The match's cost (sum of squared normalised residuals) is scanned over the prior's
range only (four sigma of a Gaussian prior, the bounds of a bounded one), never over a fixed window, coarse
to fine (each candidate minimum refined ``REFINE`` times finer per level), many trials in one array pass. The
cost becomes a negative log-likelihood with the residual variance at the optimum and the effective number
of independent samples: the curvature of the cost at the optimum gives the naive precision, and the
spread of the score over contiguous batches of samples (batch means; neighbouring residuals are correlated)
gives the honest one (a sandwich ``H^-1 J H^-1``), never less than a block jackknife's. The prior's penalty
is added and the candidate minima (every separated local minimum of the coarse scan, each refined) are
compared:

- one minimum clearly best (the next separated one at least ``AMBIGUOUS_NLL`` log-likelihood units worse)
  and sharper than the prior: verdict ``ok``, the posterior estimate and sigma are used;
- rival minima: verdict ``ambiguous``; a cost too flat to sharpen the prior: verdict ``weak``. Both keep
  the prior (its centre and its sigma) and warn;
- nothing to match against: verdict ``prior``.

**Drift.** A crystal's error is bounded: a drift outside ``DRIFT_LIMIT_PPM`` is impossible, so it is rejected
(verdict ``rejected-drift``), the offset is refitted with the prior drift and :func:`pool_drifts` later
gives the device's pooled drift. A device's drift belongs to the device and one flight constrains it
poorly, so :func:`pool_drifts` combines the flights' drifts (inverse variance, with the spread between
flights added, flights more than 4 sigma off left out) and moves each flight's offset so that its best-known
moment (``pivot_ns``) keeps its UTC.

Manual overrides from ``campaign.toml`` replace any estimate. Raw stamps are never changed: the models only
say how to map them to UTC.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc

from windscope.errors import ClockSyncError
from windscope.ingest.clock import ClockModel
from windscope.ingest.common import Progress
from windscope.physics import GRAVITY, RPM_TO_RAD_S, rotation_matrix
from windscope.schemas import arrowcols
from windscope.schemas.manifest import Campaign, ClockOverride, Vehicle

__all__ = [
    "AMBIGUOUS_NLL",
    "DRIFT_LIMIT_PPM",
    "GPS_ROW_LATENCY_S",
    "ClockEstimate",
    "DeviceData",
    "pool_drifts",
    "sync_campaign",
    "sync_flight",
]

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

EXACT_METHODS = ("gnss-epoch",)
GPS_METHODS = ("gps-week-ms", "gps-utc-usec")
GPS_ROW_LATENCY_S = (0.0, 0.35)  # GPS rows are logged this much after their epoch, at most
PRIOR_EDGE_S = 0.01  # how softly a bounded prior ends (row jitter, millisecond stamps)
PRIOR_SPAN_SIGMAS = 4.0  # a Gaussian prior is searched this many sigmas either side
WHOLE_SECOND_METHODS = ("rtc-start",)  # stamps truncated to whole seconds: the truth is 0.5 s later on average
GNSS_LAG_STEP_S = 0.01  # coarse scan; refined to a fifth
GNSS_WINDOW_EPOCHS = 4
SLOW_KNOT_S = 20.0  # slowly varying errors (bias, attitude error, drag) are removed on knots this far apart
DRIFT_MIN_AIRBORNE_S = 120.0  # a shorter flight keeps its prior drift: it cannot tell
DRIFT_LIMIT_PPM = 200.0  # no crystal or resonator is off by more
DRIFT_PRIOR_PPM = 50.0  # what a crystal may be off by when a flight cannot tell
# What a match cannot see: it aligns the signals as the devices filtered them, not the clocks. The flight
# controller's accelerometer and attitude filters and the receiver's velocity filter each delay their signal
# by some milliseconds (a 20 Hz low-pass, ArduPilot's INS_ACCEL_FILTER default, by about 8 ms at its corner);
# the rotor counter's window edges and the ESC's speed loop do the same to the rotor speeds. Their unknown
# differences are added to the matches' sigmas.
FILTER_DELAY_S = 0.003
COUNTING_DELAY_S = 0.002
WEAK_SIGNAL_S = 0.01  # an offset less certain than this is reported as weakly constrained
WEAK_FRACTION = 0.5  # a match whose sigma is above this fraction of the prior's did not sharpen it
AMBIGUOUS_NLL = 3.0  # a separated minimum within this much negative log-likelihood of the best is a rival
AMBIGUOUS_WANDERS = 1.0  # ... or within this many of the cost's trial-to-trial wanders
MIN_CONTRAST = 0.05  # a best alignment that removes less of the mismatch than this is no match
CANDIDATES = 6  # coarse local minima refined and compared
BATCHES = 6  # contiguous batches of samples for the score's spread
JACKKNIFE_BLOCKS = 8
CHI2_1_MEDIAN = 0.4549  # the median of a chi-square variable with one degree of freedom
SEGMENTS = 4  # stretches of time whose sub-estimates are checked against each other
POOLED_METHODS = ("thrust-vs-specific-force",)
EDGE_SIGMA_SAMPLES = 0.75  # the IMU's samples are seen through a Gaussian this many sample periods wide
TRIALS_AT_ONCE = 32  # trials of a scan evaluated in one array pass
REFINE = 5  # a scan's levels, coarse to fine, each this many times finer than the one before
TABLE_STEPS = 8  # and tabulated this many points a sample period
TABLE_STEP_MIN_S = 0.0005  # ... but no finer (a 400 Hz IMU's own ripple is 250 times smaller than a 25 Hz one's)


@dataclass(frozen=True)
class DeviceData:
    """What the time base needs of one device in one flight: its stream tables and its own clock model."""

    streams: Mapping[str, pa.Table]
    clock: ClockModel | None


@dataclass(frozen=True)
class ClockEstimate:
    """The clock model chosen for a device, the model its file gave, and what to know about the choice."""

    device: str
    model: ClockModel
    initial: ClockModel | None
    warnings: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict[str, Any]:
        """The ``windscope sync --json`` entry: offset_s, drift_ppm, uncertainty_s, method, verdict and details."""
        return {
            "offset_s": self.model.offset_s,
            "drift_ppm": self.model.drift_ppm,
            "uncertainty_s": self.model.uncertainty_s,
            "drift_uncertainty_ppm": self.model.drift_uncertainty_ppm,
            "method": self.model.method,
            "verdict": self.model.verdict,
            "confidence": self.model.confidence,
            "d0_ns": self.model.d0_ns,
            "pivot_ns": self.model.pivot_ns,
            "note": self.model.note,
            "initial_offset_s": self.initial.offset_s if self.initial else None,
            "initial_method": self.initial.method if self.initial else None,
            "warnings": list(self.warnings),
        }


@dataclass(frozen=True)
class _Prior:
    """What a device's own clock says about the correction (s) to its offset: bounded (uniform) or Gaussian."""

    centre_s: float
    sigma_s: float
    low_s: float
    high_s: float
    bounded: bool
    source: str

    @staticmethod
    def uniform(low_s: float, high_s: float, source: str) -> _Prior:
        return _Prior(0.5 * (low_s + high_s), (high_s - low_s) / np.sqrt(12.0), low_s, high_s, True, source)

    @staticmethod
    def gaussian(centre_s: float, sigma_s: float, source: str) -> _Prior:
        span = PRIOR_SPAN_SIGMAS * sigma_s
        return _Prior(centre_s, sigma_s, centre_s - span, centre_s + span, False, source)

    def penalty(self, correction_s: float) -> float:
        """Negative log prior density, up to a constant."""
        if self.bounded:
            outside = max(self.low_s - correction_s, 0.0, correction_s - self.high_s)
            return 0.5 * (outside / PRIOR_EDGE_S) ** 2
        return 0.5 * ((correction_s - self.centre_s) / self.sigma_s) ** 2

    def search_range(self) -> tuple[float, float]:
        margin = 3.0 * PRIOR_EDGE_S if self.bounded else 0.0
        return self.low_s - margin, self.high_s + margin


def _offset_prior(clock: ClockModel) -> _Prior:
    """The prior on the correction to a device's own clock, from how that clock was found."""
    if clock.method in GPS_METHODS:
        low, high = GPS_ROW_LATENCY_S
        return _Prior.uniform(low, high, f"GPS time of logged rows, late by {low * 1000:.0f}-{high * 1000:.0f} ms")
    if clock.method in WHOLE_SECOND_METHODS:
        sigma = float(np.hypot(clock.uncertainty_s, 1.0 / np.sqrt(12.0)))
        return _Prior.gaussian(0.5, sigma, f"whole-second start time, +0.5 s +- {sigma:.1f} s")
    sigma = max(clock.uncertainty_s, PRIOR_EDGE_S) if np.isfinite(clock.uncertainty_s) else 1.0
    return _Prior.gaussian(0.0, sigma, f"{clock.method} +- {sigma * 1000:.0f} ms")


def _first_stamp(data: DeviceData) -> int:
    firsts = [int(t.column("device_ns")[0].as_py()) for t in data.streams.values() if t.num_rows]
    if not firsts:
        raise ClockSyncError("a device with no rows cannot be placed in time")
    return min(firsts)


def _manual(data: DeviceData, override: ClockOverride) -> ClockModel:
    return ClockModel(
        offset_ns=round(override.offset_s * 1e9),
        drift_ppm=override.drift_ppm,
        d0_ns=_first_stamp(data),
        uncertainty_s=0.0,
        method="manual",
        confidence=1.0,
        note=override.reason or "set by hand in campaign.toml",
        verdict="ok",
    )


def _confidence(uncertainty_s: float) -> float:
    return float(1.0 / (1.0 + (uncertainty_s / 0.005) ** 2))


def _column(table: pa.Table, name: str) -> Array:
    return np.asarray(arrowcols.to_numpy(table.column(name)), dtype=np.float64)


def _stamps(table: pa.Table) -> IntArray:
    return np.asarray(arrowcols.to_numpy(table.column("device_ns")), dtype=np.int64)


def _first_instance(imu: pa.Table) -> pa.Table:
    instances = arrowcols.to_numpy(imu.column("instance"))
    return imu.filter(arrowcols.from_numpy(instances == instances.min())) if len(instances) else imu


@dataclass(frozen=True)
class _Smoothed:
    """A sampled signal seen through a Gaussian ``EDGE_SIGMA_SAMPLES`` sample periods wide, tabulated finely.

    A match slides one device's samples against another's by fractions of a sample period. Interpolated
    linearly, the samples' noise weighs differently at each fraction: its share of the cost ripples with the
    sub-sample phase (least half-way between samples), and where the signal is weak (a long hover) that ripple,
    not the signal, places the minimum, up to a quarter of a sample period off, with a curvature that does not
    show it. Through the Gaussian the noise's share no longer depends on the phase (the ripple falls by
    ``exp(-2 pi^2 sigma^2 / period^2)``, 1.5e-5), and a symmetric kernel delays nothing. The smoothed function
    is tabulated once, ``TABLE_STEPS`` points a sample period, so that each trial of a scan is a linear
    interpolation of a function that is smooth at that scale.
    """

    start_s: float
    step_s: float
    table: Array  # (m, k): the running integral (or the value) of the smoothed signal at start + i * step
    rises: Array = field(init=False, repr=False)  # (m - 1, 2k): each point's values, then the rise to the next

    def __post_init__(self) -> None:
        # Each point with its rise to the next in one row: an interpolation gathers one row, not two.
        rises = np.concatenate([self.table[:-1], np.diff(self.table, axis=0)], axis=1)
        object.__setattr__(self, "rises", rises)

    @staticmethod
    def of(t_s: Array, values: Array, *, cumulative: bool) -> _Smoothed:
        """The running integral of ``values`` (n, k) sampled at ``t_s`` (``cumulative``), or its smoothed value."""
        period = float(np.median(np.diff(t_s)))
        step = max(period / TABLE_STEPS, TABLE_STEP_MIN_S)
        grid = np.arange(t_s[0], t_s[-1] + step, step)
        if cumulative:  # trapezoids: the running integral of the samples' piecewise-linear interpolant
            steps = 0.5 * (values[1:] + values[:-1]) * np.diff(t_s)[:, None]
            values = np.concatenate([np.zeros((1, values.shape[1])), np.cumsum(steps, axis=0)])
        sigma = EDGE_SIGMA_SAMPLES * period / step
        half = int(np.ceil(4.0 * sigma))
        kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
        kernel /= kernel.sum()
        table = np.stack(
            [
                np.convolve(np.pad(np.interp(grid, t_s, column), half, mode="edge"), kernel, "valid")
                for column in values.T
            ],
            -1,
        )
        return _Smoothed(float(grid[0]), step, table)

    def at(self, x: Array) -> Array:
        """The tabulated function at each time of ``x`` (held at the ends), (len(x), k)."""
        position = np.clip((x - self.start_s) / self.step_s, 0.0, len(self.table) - 1.0)
        index = np.minimum(position.astype(np.int64), len(self.table) - 2)
        rows = np.take(self.rises, index, axis=0)
        k = self.table.shape[1]
        return np.asarray(rows[:, :k] + rows[:, k:] * (position - index)[:, None], dtype=np.float64)

    def interval(self, start_s: Array, end_s: Array) -> Array:
        """The integral over each interval [start, end] (of a cumulative table)."""
        return self.at(end_s) - self.at(start_s)

    def beside(self, other: _Smoothed) -> _Smoothed:
        """One table with this one's columns and then ``other``'s (tabulated on the same grid), read at once."""
        return _Smoothed(self.start_s, self.step_s, np.concatenate([self.table, other.table], axis=1))


@dataclass
class _Inertial:
    """The flight controller's IMU: ENU acceleration, body specific force and rates, smoothed and tabulated.

    Times are seconds since the controller's first stamp, as its clock model maps them: the same for any offset
    of that model, so one table serves the match against GNSS and, after it, the RPM logger's.
    """

    t_s: Array
    acc_enu: _Smoothed  # running integral of ENU acceleration (gravity removed)
    rotor: _Smoothed  # running integral of body-z specific force, then the body angular rates (FLU)


def _epoch_ns(fc: DeviceData, clock: ClockModel) -> int:
    """The UTC of the controller's first stamp: where the times of its :class:`_Inertial` start."""
    return int(clock.to_utc(np.array([_first_stamp(fc)]))[0])


def _inertial(fc: DeviceData, clock: ClockModel) -> _Inertial:
    epoch_ns = _epoch_ns(fc, clock)
    imu = _first_instance(fc.streams["imu"])
    att = fc.streams["attitude"]
    t_imu = (clock.to_utc(_stamps(imu)) - epoch_ns) / 1e9
    t_att = (clock.to_utc(_stamps(att)) - epoch_ns) / 1e9
    roll = np.interp(t_imu, t_att, _column(att, "roll"))
    pitch = np.interp(t_imu, t_att, _column(att, "pitch"))
    yaw = np.interp(t_imu, t_att, np.unwrap(_column(att, "yaw")))
    specific = np.stack([_column(imu, "acc_x"), _column(imu, "acc_y"), _column(imu, "acc_z")], -1)
    rot = rotation_matrix(roll, pitch, yaw)
    acc_enu = np.einsum("nij,nj->ni", rot, specific) - np.array([0.0, 0.0, GRAVITY])
    gyro = np.stack([_column(imu, "gyr_x"), _column(imu, "gyr_y"), _column(imu, "gyr_z")], -1)
    force = _Smoothed.of(t_imu, specific[:, 2:3], cumulative=True)
    return _Inertial(
        t_imu, _Smoothed.of(t_imu, acc_enu, cumulative=True), force.beside(_Smoothed.of(t_imu, gyro, cumulative=False))
    )


Residuals = Callable[[Array], Array]
# Residuals of many trials at once: (L,) trial corrections (or (L, p) parameters) -> (L, samples, columns).
ManyResiduals = Callable[[Array], Array]


def _trial_costs(many: ManyResiduals, trials: Array) -> Array:
    """The total cost of each trial, evaluated ``TRIALS_AT_ONCE`` at a time (one array pass each, bounded memory)."""
    costs = []
    for first in range(0, len(trials), TRIALS_AT_ONCE):
        r = many(trials[first : first + TRIALS_AT_ONCE])
        costs.append((r * r).reshape(r.shape[0], -1).sum(axis=1))
    return np.asarray(np.concatenate(costs), dtype=np.float64)


def _row_costs(residuals: Residuals, theta: Array) -> Array:
    r = residuals(theta)
    return np.asarray((r * r).reshape(r.shape[0], -1).sum(axis=1), dtype=np.float64)


def _stencil(p: int) -> Array:
    """The 3^p points (in steps) around a minimum where a fit evaluates the cost, (3^p, p)."""
    return np.array(np.meshgrid(*[[-1.0, 0.0, 1.0]] * p, indexing="ij")).reshape(p, -1).T


def _quadratic_terms(unit: Array) -> Array:
    """The terms of a full quadratic at unit-step points (k, p): x^2, x, 1 (p = 1) or x^2, y^2, xy, x, y, 1."""
    if unit.shape[1] == 1:
        x = unit[:, 0]
        return np.stack([x * x, x, np.ones_like(x)], -1)
    x, y = unit[:, 0], unit[:, 1]
    return np.stack([x * x, y * y, x * y, x, y, np.ones_like(x)], -1)


# The least-squares fit of a quadratic on each stencil, once: fitting is then one product (no SVD per fit).
_QUADRATIC_FIT = {p: np.linalg.pinv(_quadratic_terms(_stencil(p))) for p in (1, 2)}


def _quadratic(steps: Array, costs: Array) -> tuple[Array, Array] | None:
    """Vertex (from the centre) and Hessian of a quadratic fitted to costs on the stencil of ``steps``, or None."""
    if len(steps) == 1:
        c2, c1, _ = _QUADRATIC_FIT[1] @ costs
        if c2 <= 0:
            return None
        return np.array([-c1 / (2 * c2) * steps[0]]), np.array([[2 * c2 / steps[0] ** 2]])
    a, b, c, d, e, _ = _QUADRATIC_FIT[2] @ costs
    unit_hessian = np.array([[2 * a, c], [c, 2 * b]])
    if np.linalg.det(unit_hessian) <= 0 or a <= 0:
        return None
    vertex = np.linalg.solve(unit_hessian, [-d, -e]) * steps
    return np.asarray(vertex, dtype=np.float64), unit_hessian / np.outer(steps, steps)


@dataclass(frozen=True)
class _Fit:
    """A refined minimum: parameters, their honest covariance, the cost there and its effective sample count."""

    theta: Array
    covariance: Array
    cost: float
    rows: int
    entries: int  # residual entries (rows x columns)
    n_eff: float

    @property
    def sigma(self) -> Array:
        return np.sqrt(np.diag(self.covariance))


def _curvature_fit(residuals: Residuals, theta: Array, steps: Array) -> _Fit | None:
    """The minimum near ``theta`` with a sandwich covariance (curvature and batch-mean score spread).

    A quadratic through the per-row costs on a 3^p stencil gives the vertex and the Hessian ``H`` of the
    total cost. The per-row scores (central differences) summed over contiguous batches give ``J``, the
    variance of the total score with the residuals' correlation inside a batch included; ``H^-1 J H^-1`` is
    then raised, if need be, to a block jackknife's spread (leave one block out, re-fit the vertex), and
    by the Birge ratio of independent sub-estimates of the first parameter (each residual column, in each
    of ``SEGMENTS`` stretches of time): where they disagree beyond their own sigmas, the model misses
    something the residuals' noise does not show, and the sigma grows by that factor.
    """
    p = len(theta)
    offsets = _stencil(p)
    points = theta + offsets * steps
    squares = []
    for pt in points:
        r = residuals(pt)
        squares.append((r * r).reshape(r.shape[0], -1))
    per_entry = np.stack(squares, -1)  # (samples, columns, stencil)
    rows = per_entry.sum(axis=1)  # (samples, stencil)
    fitted = _quadratic(steps, rows.sum(0))
    if fitted is None:
        return None
    vertex, hessian = fitted
    best = theta + vertex
    n = rows.shape[0]
    scores = np.empty((n, p))
    for k in range(p):
        plus = int(np.flatnonzero(np.all(offsets == np.eye(p)[k], axis=1))[0])
        minus = int(np.flatnonzero(np.all(offsets == -np.eye(p)[k], axis=1))[0])
        scores[:, k] = (rows[:, plus] - rows[:, minus]) / (2 * steps[k])
    # Move the scores to the vertex (each row's curvature is taken as the mean one) so that they sum to zero.
    scores -= scores.mean(axis=0)
    batches = np.stack([b.sum(axis=0) for b in np.array_split(scores, BATCHES)])
    spread = BATCHES / (BATCHES - 1) * batches.T @ batches
    h_inv = np.linalg.inv(hessian)
    sandwich = h_inv @ spread @ h_inv
    estimates = []
    for block in np.array_split(np.arange(n), JACKKNIFE_BLOCKS):
        keep = np.ones(n, dtype=bool)
        keep[block] = False
        left = _quadratic(steps, rows[keep].sum(0))
        estimates.append(theta + (left[0] if left is not None else vertex))
    # The jackknife's variance (n - 1) / n sum (x_i - mean)^2, with the spread taken as a median absolute
    # deviation: one block whose own quadratic is nearly flat (its vertex thrown far) must not decide alone.
    deviation = 1.4826 * np.median(np.abs(np.array(estimates) - np.median(estimates, axis=0)), axis=0)
    jackknife = (JACKKNIFE_BLOCKS - 1) * deviation**2
    inflate = max(1.0, float(np.max(jackknife / np.maximum(np.diag(sandwich), 1e-30))))
    covariance = sandwich * inflate
    covariance = covariance * _birge_ratio(per_entry, offsets, steps[0], hessian[0, 0], covariance[0, 0])
    cost = float(_row_costs(residuals, best).sum())
    entries = int(residuals(best).size)
    # The naive covariance treats every residual as independent: 2 v H^-1 with v the residual variance.
    naive = 2.0 * cost / entries * h_inv[0, 0]
    n_eff = n * naive / covariance[0, 0] if covariance[0, 0] > 0 else float(n)
    return _Fit(best, covariance, cost, n, entries, float(min(n_eff, n)))


def _birge_ratio(per_entry: Array, offsets: Array, step: float, curvature: float, variance: float) -> float:
    """How much sub-estimates (column x time segment) of the first parameter disagree beyond their sigmas (>= 1).

    Each group's vertex comes from the stencil's slice along the first parameter; its variance is the whole
    fit's scaled by the information it holds (its curvature against the total), so the ratio is a robust
    reduced chi-square of the groups about their median.
    """
    line = [int(np.flatnonzero(np.all(offsets == [d] + [0.0] * (offsets.shape[1] - 1), axis=1))[0]) for d in (-1, 0, 1)]
    # Each group's cost at -step, 0, +step: the parabola through them has curvature w and vertex v.
    groups = np.stack([segment.sum(axis=0) for segment in np.array_split(per_entry[:, :, line], SEGMENTS)])
    minus, centre, plus = (groups[..., i].ravel() for i in range(3))
    bend = minus - 2 * centre + plus
    curved = bend > 0
    if curved.sum() < 3 or variance <= 0:
        return 1.0
    v = -(plus - minus)[curved] * step / (2 * bend[curved])
    w = bend[curved] / step**2
    mean = float(np.median(v))
    # Each group's squared z; their median over that of chi-square with one degree of freedom (0.455), so that
    # a group with almost no curvature (a near-flat stretch, its vertex thrown far) cannot decide alone.
    z_square = w * (v - mean) ** 2 / (curvature * variance)
    return max(1.0, float(np.median(z_square)) / CHI2_1_MEDIAN)


@dataclass(frozen=True)
class _Match:
    """The outcome of a prior-bounded scan: the correction, its sigma and how far to trust it."""

    correction_s: float
    sigma_s: float
    verdict: str  # "ok", "weak" or "ambiguous"
    rival_nll: float  # how much worse the next separated minimum is (inf: none)
    rival_s: float | None
    n_eff: float
    fit: _Fit | None
    detail: str


def _scan(many: ManyResiduals, prior: _Prior, coarse_s: float, fine_s: float) -> _Match:
    """Scan a one-parameter match over the prior's range and weigh every separated minimum against the best."""
    low, high = prior.search_range()
    grid = np.arange(low, high + coarse_s / 2, coarse_s)
    coarse = _trial_costs(many, grid)
    interior = np.flatnonzero(
        (coarse <= np.concatenate([[np.inf], coarse[:-1]])) & (coarse <= np.concatenate([coarse[1:], [np.inf]]))
    )
    order = list(interior[np.argsort(coarse[interior])][:CANDIDATES])
    nearest = int(interior[np.argmin(np.abs(grid[interior] - prior.centre_s))])
    if nearest not in order:
        order.append(nearest)

    def wrapped(theta: Array) -> Array:
        return np.asarray(many(theta[:1])[0], dtype=np.float64)

    fits: list[_Fit] = []
    for index in order:
        # Coarse to fine: each level searches one step of the level before at a REFINE-times finer step.
        start, step = float(grid[index]), coarse_s
        while step > fine_s * (1 + 1e-9):
            finer = max(step / REFINE, fine_s)
            trials = start + np.arange(-step, step + finer / 2, finer)
            start, step = float(trials[int(np.argmin(_trial_costs(many, trials)))]), finer
        fit = _curvature_fit(wrapped, np.array([start]), np.array([fine_s]))
        if fit is not None and abs(fit.theta[0] - start) <= coarse_s:
            fits.append(fit)
    if not fits:
        return _Match(prior.centre_s, prior.sigma_s, "weak", 0.0, None, 0.0, None, "no curvature at any minimum")
    sharpest = min(fits, key=lambda f: f.cost)
    # Costs become negative log-likelihoods with the residual variance and the effective sample count.
    scale = 2.0 * sharpest.cost / sharpest.entries * sharpest.rows / sharpest.n_eff
    nll = [(f.cost - sharpest.cost) / scale + prior.penalty(float(f.theta[0])) for f in fits]
    best = int(np.argmin(nll))
    fit = fits[best]
    sigma_l = float(fit.sigma[0])
    separation = max(4.0 * sigma_l, 2.0 * coarse_s)
    rivals = [k for k, f in enumerate(fits) if abs(f.theta[0] - fit.theta[0]) > separation]
    rival = min(rivals, key=lambda k: nll[k]) if rivals else None
    rival_nll = nll[rival] - nll[best] if rival is not None else float("inf")
    rival_s = float(fits[rival].theta[0]) if rival is not None else None
    correction, sigma = float(fit.theta[0]), sigma_l
    if not prior.bounded:
        weight = 1.0 / sigma_l**2 + 1.0 / prior.sigma_s**2
        correction = (correction / sigma_l**2 + prior.centre_s / prior.sigma_s**2) / weight
        sigma = float(1.0 / np.sqrt(weight))
    # The likelihood trusts the residual model; the scan itself says how much the cost wanders from trial to
    # trial where nothing matches (its median absolute deviation over the prior's range). A true match is
    # deeper than the next separated minimum by more than that wander, and removes a share of the mismatch.
    typical = float(np.median(coarse))
    wander = 1.4826 * float(np.median(np.abs(coarse - typical)))
    contrast = 1.0 - fit.cost / typical
    margin = (fits[rival].cost - fit.cost) / wander if rival is not None and wander > 0 else float("inf")
    detail = f"n_eff {fit.n_eff:.0f} of {fit.rows}, contrast {contrast:.2f}"
    if rival is not None:
        detail += f", next minimum {rival_nll:.0f} log-likelihood and {margin:.1f} wanders worse"
    if sigma_l > WEAK_FRACTION * prior.sigma_s or contrast < MIN_CONTRAST:
        verdict = "weak"
    elif rival_nll < AMBIGUOUS_NLL or margin < AMBIGUOUS_WANDERS:
        verdict = "ambiguous"
    elif prior.bounded and prior.penalty(float(fit.theta[0])) > AMBIGUOUS_NLL:
        verdict, rival_s = "ambiguous", prior.centre_s  # the data's minimum lies beyond what the prior allows
    else:
        verdict = "ok"
    return _Match(correction, sigma, verdict, rival_nll, rival_s, fit.n_eff, fit, detail)


def _kept_prior(clock: ClockModel, prior: _Prior, verdict: str, why: str, **changes: Any) -> ClockModel:
    """The device's own clock moved to its prior's centre, with the prior's sigma: what is known without a match."""
    return clock.shifted(
        round(prior.centre_s * 1e9),
        uncertainty_s=float(np.hypot(prior.sigma_s, changes.pop("extra_sigma_s", 0.0))),
        confidence=_confidence(prior.sigma_s),
        verdict=verdict,
        note=f"{clock.note}; kept the prior ({prior.source}): {why}",
        **changes,
    )


def _slow_basis(t_s: Array, knot_s: float) -> Array:
    """Hat functions of time with knots every ``knot_s`` (a piecewise-linear, slowly varying term), (n, knots)."""
    knots = np.arange(t_s.min(), t_s.max() + knot_s, knot_s)
    if len(knots) < 2:
        return np.ones((len(t_s), 1))
    return np.clip(1.0 - np.abs(t_s[:, None] - knots[None, :]) / knot_s, 0.0, None)


def _lag_vs_gnss(fc: DeviceData, clock: ClockModel, inertial: _Inertial, gnss: pa.Table, prior: _Prior) -> _Match:
    """Correction (s) of the flight controller's clock from IMU vs GNSS velocity, scanned over the prior."""
    fixed = gnss.filter(pc.greater_equal(gnss.column("fix_type"), arrowcols.scalar(3, pa.int64())))
    epoch_ns = _epoch_ns(fc, clock)
    t_gnss = (np.asarray(arrowcols.to_numpy(fixed.column("utc_ns")), dtype=np.int64) - epoch_ns) / 1e9
    vel = np.stack([_column(fixed, f"vel_{a}") for a in "enu"], -1)
    inside = (t_gnss > inertial.t_s[0] + 1.0) & (t_gnss < inertial.t_s[-1] - 1.0) & np.all(np.isfinite(vel), axis=1)
    t_gnss, vel = t_gnss[inside], vel[inside]
    k = GNSS_WINDOW_EPOCHS
    if len(t_gnss) <= k + 10:
        raise ClockSyncError("fewer than a dozen GNSS epochs overlap the IMU")
    start, end = t_gnss[:-k], t_gnss[k:]
    dv = vel[k:] - vel[:-k]
    dt = end - start

    # A slowly varying acceleration error (accelerometer bias, the attitude estimate's slow error tilting
    # gravity) adds b(t) dt to each interval; it carries no timing, so it is fitted and removed per axis.
    slow = _slow_basis(0.5 * (start + end), SLOW_KNOT_S) * dt[:, None]
    # Least squares by the normal equations: hat functions are well conditioned, and an SVD of this size costs
    # a second of wall time where BLAS threads wait for a busy CPU. The ridge only settles a knot no interval
    # reaches.
    gram = slow.T @ slow
    slow_pinv = np.linalg.solve(gram + 1e-9 * np.trace(gram) / len(gram) * np.eye(len(gram)), slow.T)

    def unweighted(lags: Array) -> Array:
        # An IMU sample stamped t is truly at t + lag: GNSS interval [s, e] is [s - lag, e - lag] on its clock.
        shift = lags[:, None]
        moved = inertial.acc_enu.interval((start - shift).ravel(), (end - shift).ravel())
        residual = dv - moved.reshape(len(lags), len(dv), -1)
        return np.asarray(residual - slow @ (slow_pinv @ residual), dtype=np.float64)

    # Vertical GNSS velocity is noisier than horizontal: weight each axis by its own residual noise, measured
    # at the prior's centre so that every trial lag is judged on the same scale.
    scale = unweighted(np.array([prior.centre_s]))[0].std(axis=0)
    match = _scan(lambda lags: unweighted(lags) / scale, prior, GNSS_LAG_STEP_S, GNSS_LAG_STEP_S / 5)
    rms = float(np.sqrt(np.mean(unweighted(np.array([match.correction_s]))[0] ** 2)))
    detail = f"IMU vs GNSS velocity over {len(dv)} intervals of {k} epochs; residual {rms:.3f} m/s; {match.detail}"
    return _Match(
        match.correction_s, match.sigma_s, match.verdict, match.rival_nll, match.rival_s, match.n_eff, match.fit, detail
    )


def _rotor_response(inertial: _Inertial, t_end: Array, window_s: float) -> Array:
    """What the IMU saw over each counting window: mean body-z specific force and mean angular acceleration."""
    # Column 0: the window's integral of body-z force; columns 1-3: the change of the rates over the window.
    return (inertial.rotor.at(t_end) - inertial.rotor.at(t_end - window_s)) / window_s


def _drift_ppm_range(clock: ClockModel) -> tuple[float, float]:
    """The drift corrections (1/1) that keep the device's drift inside what a crystal can do, and a bit beyond."""
    reach = 1.25 * DRIFT_LIMIT_PPM
    return (-reach - clock.drift_ppm) * 1e-6, (reach - clock.drift_ppm) * 1e-6


def _refined(many: ManyResiduals, theta: Array, index: int, values: Array, step: float, finest: float) -> Array:
    """``theta`` with parameter ``index`` set to the best of ``values`` (``step`` apart), refined down to ``finest``."""
    while True:
        trial = np.repeat(theta[None], len(values), 0)
        trial[:, index] = values
        theta = trial[int(np.argmin(_trial_costs(many, trial)))]
        if step <= finest * (1 + 1e-9):
            return theta
        finer = max(step / REFINE, finest)
        values, step = theta[index] + np.arange(-step, step + finer / 2, finer), finer


def _rpm_fit(
    fc: DeviceData,
    fc_clock: ClockModel,
    inertial: _Inertial,
    logger: DeviceData,
    clock: ClockModel,
    vehicle: Vehicle,
) -> tuple[ClockModel, list[str]]:
    """Offset and drift of the RPM logger from its rotors' thrusts against the IMU's force and torques."""
    warnings: list[str] = []
    rotors = logger.streams["rotors"]
    names = [f"rpm_{i}" for i in range(1, vehicle.rotor_count + 1)]
    rpm = np.stack([_column(rotors, n) for n in names], -1)
    stamps = _stamps(rotors)
    thrusts = vehicle.thrust_constant * (np.nan_to_num(rpm) * RPM_TO_RAD_S) ** 2
    thrust_acc = thrusts.sum(axis=1) / vehicle.mass_kg
    window_s = float(np.median(np.diff(stamps))) / 1e9
    t_end = (clock.to_utc(stamps) - _epoch_ns(fc, fc_clock)) / 1e9
    flying = thrust_acc > 0.7 * GRAVITY
    if flying.sum() < 40:
        raise ClockSyncError("the rotors never carried the vehicle: no thrust signal to align the RPM logger")
    d_s = (stamps - clock.d0_ns) / 1e9
    airborne = d_s[flying]
    span = float(airborne[-1] - airborne[0])
    d_mid = 0.5 * (airborne[0] + airborne[-1])
    # Each response is a linear map of the window-mean thrusts (gains absorb the unknown inertia, arm length
    # and yaw-torque ratio); what the map cannot explain is the residual.
    design = np.concatenate([thrusts[flying], np.ones((int(flying.sum()), 1))], axis=1)
    pseudo_inverse = np.linalg.pinv(design)
    t_fly, d_fly = t_end[flying], d_s[flying] - d_mid

    def raw_residuals(lags: Array) -> Array:
        # lags: (L,) one correction per trial, or (L, samples) one per sample (a drift).
        moved = t_fly + np.reshape(lags, (len(lags), -1))
        response = _rotor_response(inertial, moved.ravel(), window_s).reshape(moved.shape[0], moved.shape[1], -1)
        return np.asarray(response - design @ (pseudo_inverse @ response), dtype=np.float64)

    prior = _offset_prior(clock)
    # Judge every trial lag on one scale: each response weighted by its own spread as the IMU saw it.
    scale = _rotor_response(inertial, t_fly + prior.centre_s, window_s).std(axis=0)
    # Rotor windows and IMU intervals are both window-long boxes: the cost's basin is about two windows wide.
    match = _scan(lambda lags: raw_residuals(lags) / scale, prior, window_s / 2, window_s / 50)
    fc_sigma = fc_clock.uncertainty_s  # the logger is placed against the controller's IMU: its error carries over
    if match.verdict != "ok":
        rival = f" (rival at {match.rival_s:+.3f} s)" if match.rival_s is not None else ""
        why = (
            f"thrust vs IMU {match.verdict}: best {match.correction_s:+.3f} s +- {match.sigma_s * 1000:.0f} ms"
            f"{rival}, {match.detail}"
        )
        warnings.append(f"{match.verdict} signal for the RPM logger: {why}; kept its start time")
        model = _kept_prior(
            clock,
            prior,
            match.verdict,
            why,
            extra_sigma_s=fc_sigma,
            method=clock.method,
            drift_uncertainty_ppm=DRIFT_PRIOR_PPM,
            pivot_ns=int(clock.d0_ns + round(d_mid * 1e9)),
        )
        return model, warnings
    verdict = "ok"
    lag0 = match.correction_s
    scale = raw_residuals(np.array([lag0]))[0].std(axis=0)
    fit_drift = span >= DRIFT_MIN_AIRBORNE_S
    fit: _Fit | None = match.fit
    slope, slope_var = 0.0, 0.0
    offset_var = match.sigma_s**2
    if fit_drift:

        def joint(thetas: Array) -> Array:  # (L, 2): correction at mid-flight, drift
            return np.asarray(raw_residuals(thetas[:, :1] + thetas[:, 1:] * d_fly) / scale, dtype=np.float64)

        theta = np.array([lag0, 0.0])
        # Drift over the crystal's range, coarse to fine; then the offset at that drift; then the drift again.
        theta = _refined(joint, theta, 1, np.arange(*_drift_ppm_range(clock), 25e-6), 25e-6, 1e-6)
        theta = _refined(joint, theta, 0, lag0 + np.arange(-0.01, 0.0101, 0.005), 0.005, 0.001)
        theta = _refined(joint, theta, 1, theta[1] + np.arange(-6e-6, 6.1e-6, 2e-6), 2e-6, 1e-6)
        joint_fit = _curvature_fit(
            lambda t: np.asarray(joint(t[None])[0], dtype=np.float64), theta, np.array([0.002, 2e-6])
        )
        drift_ppm = clock.drift_ppm + (joint_fit.theta[1] * 1e6 if joint_fit is not None else np.inf)
        if joint_fit is None or abs(drift_ppm) > DRIFT_LIMIT_PPM:
            shown = (
                "has no minimum in the cost"
                if joint_fit is None
                else f"{drift_ppm:+.0f} ppm is outside +-{DRIFT_LIMIT_PPM:.0f} ppm (no crystal is that far off)"
            )
            warnings.append(f"RPM logger drift {shown}: rejected; kept {clock.drift_ppm:g} ppm until the pooled drift")
            verdict, fit_drift = "rejected-drift", False
            # Data that prefer an impossible drift are not what the model says: something it does not hold
            # (a stretch matched at another lag) moves the constant-lag fit too, by an amount its curvature
            # cannot show (a heavy vehicle's square: 11 ms off, claiming 4.5). The offset is then no better
            # known than a weak signal's.
            offset_var = max(offset_var, WEAK_SIGNAL_S**2)
        else:
            fit = joint_fit
            lag0, slope = float(joint_fit.theta[0]), float(joint_fit.theta[1])
            offset_var = float(joint_fit.covariance[0, 0])
            slope_var = float(joint_fit.covariance[1, 1])
    # lag0 is the correction at mid-flight; the model's offset is at d0, a lever of d_mid on the drift's error
    # (the prior's when the drift was not fitted).
    offset = lag0 - slope * d_mid
    lever_var = d_mid**2 * (slope_var if fit_drift else (DRIFT_PRIOR_PPM * 1e-6) ** 2)
    offset_sigma = float(np.sqrt(max(offset_var + lever_var, 0.0) + fc_sigma**2 + COUNTING_DELAY_S**2))
    drift_ppm = clock.drift_ppm + slope * 1e6
    n_eff = f"n_eff {fit.n_eff:.0f} of {fit.rows}" if fit is not None else match.detail
    if fit_drift:
        note = (
            f"thrust vs IMU over {span:.0f} s airborne ({n_eff}; {match.detail}): offset and drift "
            f"{drift_ppm:+.1f} +- {np.sqrt(slope_var) * 1e6:.1f} ppm"
        )
    else:
        note = f"thrust vs IMU over {span:.0f} s airborne ({n_eff}; {match.detail})"
        if verdict == "ok":
            warnings.append(
                f"only {span:.0f} s airborne: too short to estimate the RPM logger's drift; kept {drift_ppm:g} ppm"
            )
    model = clock.shifted(
        round(offset * 1e9),
        drift_ppm=drift_ppm,
        method="thrust-vs-specific-force",
        uncertainty_s=offset_sigma,
        confidence=_confidence(offset_sigma),
        note=f"{note}; start time corrected by {offset:+.3f} s",
        drift_uncertainty_ppm=float(np.sqrt(slope_var)) * 1e6 if fit_drift else DRIFT_PRIOR_PPM,
        pivot_ns=int(clock.d0_ns + round(d_mid * 1e9)),
        verdict=verdict,
    )
    return model, warnings


def _role(data: DeviceData) -> str:
    streams = data.streams
    if "imu" in streams and "attitude" in streams and streams["imu"].num_rows and streams["attitude"].num_rows:
        return "flight_controller"
    if "gnss" in streams and data.clock is not None and data.clock.method in EXACT_METHODS:
        return "gnss_reference"
    rotors = streams.get("rotors")
    if rotors is not None and rotors.num_rows and rotors.column("rpm_1").null_count < rotors.num_rows:
        return "rotor_logger"
    return "other"


def _bounded_drift(data: DeviceData, clock: ClockModel, notes: list[str]) -> ClockModel:
    """A device clock whose own drift is physically impossible, re-anchored mid-log with no drift."""
    if abs(clock.drift_ppm) <= DRIFT_LIMIT_PPM:
        return clock
    stamps = np.concatenate([_stamps(t) for t in data.streams.values() if t.num_rows])
    middle = int(0.5 * (int(stamps.min()) + int(stamps.max())))
    moved = round(clock.drift_ppm * 1e-6 * (middle - clock.d0_ns))
    notes.append(
        f"the file's own clock drifts {clock.drift_ppm:+.0f} ppm, outside +-{DRIFT_LIMIT_PPM:.0f} ppm: "
        "rejected; kept its time mid-log with no drift"
    )
    return clock.shifted(moved, drift_ppm=0.0, drift_uncertainty_ppm=DRIFT_PRIOR_PPM, verdict="rejected-drift")


def _align_controller(
    device: str,
    data: DeviceData,
    clock: ClockModel,
    inertial: _Inertial,
    reference: DeviceData | None,
    notes: list[str],
) -> ClockModel:
    prior = _offset_prior(clock)
    if reference is None:
        notes.append(
            "no GNSS receiver with its own time in this flight: the GPS-row latency of the flight controller "
            f"is not measured; kept the prior ({prior.source})"
        )
        return _kept_prior(clock, prior, "prior", "no GNSS receiver to match")
    try:
        match = _lag_vs_gnss(data, clock, inertial, reference.streams["gnss"], prior)
    except ClockSyncError as err:
        notes.append(f"IMU vs GNSS velocity not possible: {err}; kept the prior ({prior.source})")
        return _kept_prior(clock, prior, "prior", str(err))
    if match.verdict != "ok":
        rival = f", rival at {match.rival_s * 1000:+.0f} ms" if match.rival_s is not None else ""
        why = f"IMU vs GNSS {match.verdict}: best {match.correction_s * 1000:+.0f} ms{rival}; {match.detail}"
        notes.append(f"{match.verdict} signal for {device}: {why}; kept the prior ({prior.source})")
        return _kept_prior(clock, prior, match.verdict, why)
    sigma = float(np.hypot(match.sigma_s, FILTER_DELAY_S))
    if sigma > WEAK_SIGNAL_S:
        notes.append(f"weak signal: offset uncertain by {sigma * 1000:.0f} ms ({match.detail})")
    return clock.shifted(
        round(match.correction_s * 1e9),
        method="imu-vs-gnss-velocity",
        uncertainty_s=sigma,
        confidence=_confidence(sigma),
        note=f"{match.detail}; GPS-row latency {match.correction_s * 1000:+.1f} ms",
        verdict=clock.verdict if clock.verdict == "rejected-drift" else "ok",
    )


def sync_flight(
    devices: Mapping[str, DeviceData],
    vehicle: Vehicle,
    overrides: Mapping[str, ClockOverride] | None = None,
) -> dict[str, ClockEstimate]:
    """Estimate the clock model of every device of one flight.

    Args:
        devices: device id -> its streams and the clock its file gave.
        vehicle: mass, thrust constant and rotor count, for thrust vs specific force.
        overrides: device id -> a clock model fixed by hand (campaign.toml ``clock_overrides``).

    Returns:
        device id -> :class:`ClockEstimate`, for every device; ``model.verdict`` says how far to trust it.

    Raises:
        ClockSyncError: a device has no time of its own, no override, and nothing to align it with.
    """
    overrides = overrides or {}
    chosen: dict[str, ClockModel] = {}
    notes: dict[str, list[str]] = {device: [] for device in devices}
    roles = {device: _role(data) for device, data in devices.items()}
    for device, data in devices.items():
        if device in overrides:
            chosen[device] = _manual(data, overrides[device])
        elif data.clock is not None:
            chosen[device] = _bounded_drift(data, data.clock, notes[device])
    references = [d for d, r in roles.items() if r == "gnss_reference"]
    # The controllers' IMU tables, built once: the alignment moves only a model's offset, which they do not see.
    inertials: dict[str, _Inertial] = {}
    for device in (d for d, r in roles.items() if r == "flight_controller"):
        if device in overrides or device not in chosen:
            continue
        reference = devices[references[0]] if references else None
        inertials[device] = _inertial(devices[device], chosen[device])
        chosen[device] = _align_controller(
            device, devices[device], chosen[device], inertials[device], reference, notes[device]
        )
    controllers = [d for d, r in roles.items() if r == "flight_controller" and d in chosen]
    for device in (d for d, r in roles.items() if r == "rotor_logger"):
        if device in overrides:
            continue
        if device not in chosen or not controllers:
            reason = "it has no start time" if device not in chosen else "no flight controller IMU in this flight"
            raise ClockSyncError(
                f"device {device!r} cannot be placed in time ({reason}); add clock_overrides.{device} "
                "(offset_s, drift_ppm) to this flight in campaign.toml"
            )
        fc = controllers[0]
        inertial = inertials[fc] if fc in inertials else _inertial(devices[fc], chosen[fc])
        chosen[device], extra = _rpm_fit(devices[fc], chosen[fc], inertial, devices[device], chosen[device], vehicle)
        notes[device] += extra
        if chosen[device].verdict == "ok" and chosen[device].uncertainty_s > WEAK_SIGNAL_S:
            notes[device].append(f"weak signal: offset uncertain by {chosen[device].uncertainty_s * 1000:.0f} ms")
    estimates: dict[str, ClockEstimate] = {}
    for device, data in devices.items():
        if device not in chosen:
            raise ClockSyncError(
                f"device {device!r} has no time of its own; add clock_overrides.{device} "
                "(offset_s, drift_ppm) to this flight in campaign.toml"
            )
        estimates[device] = ClockEstimate(device, chosen[device], data.clock, tuple(notes[device]))
    return estimates


def pool_drifts(flights: Mapping[str, Mapping[str, ClockEstimate]]) -> dict[str, dict[str, ClockEstimate]]:
    """Share each matched device's drift across the flights of a campaign.

    A crystal's frequency error belongs to the device and changes only a little with temperature, while a
    single flight constrains it poorly (a few minutes of 4 Hz rotor data). The drifts a device's flights
    measured (verdict ``ok``, inside the physical bound) are combined: an inverse-variance mean, flights more
    than 4 sigma away left out, and the spread between flights beyond their own sigmas (temperature) added
    to what each flight receives. Each flight's offset is moved so that its best-known moment (``pivot_ns``,
    mid-flight) keeps its UTC. A pooled drift outside the bound is never applied.
    """
    out = {flight: dict(devices) for flight, devices in flights.items()}
    by_device: dict[str, list[tuple[str, ClockModel]]] = {}
    # Flights in a fixed order, so that the sums do not depend on the order they came in: a campaign ingested in
    # two parts (a crash and a resume) pools to the same last bit as one ingest.
    for flight, devices in sorted(flights.items()):
        for device, estimate in devices.items():
            model = estimate.model
            if model.method in POOLED_METHODS and model.pivot_ns is not None and model.drift_uncertainty_ppm > 0:
                by_device.setdefault(device, []).append((flight, model))
    for device, entries in by_device.items():
        # Flights too short to measure a drift (or whose drift was rejected) receive the pooled one but do not vote.
        drifts = np.array([m.drift_ppm for _, m in entries])
        sigmas = np.array([m.drift_uncertainty_ppm for _, m in entries])
        voters = (sigmas < DRIFT_PRIOR_PPM) & (np.abs(drifts) <= DRIFT_LIMIT_PPM)
        voters &= np.array([m.verdict == "ok" for _, m in entries])
        if voters.sum() < (2 if voters.all() else 1):
            continue
        used = voters.copy()
        between = 0.0
        for _ in range(3):
            w = used / (sigmas**2 + between)
            pooled = float((w * drifts).sum() / w.sum())
            used = voters & (np.abs(drifts - pooled) <= 4 * np.sqrt(sigmas**2 + between))
            if not used.any():  # every flight disagrees with every other: keep them all rather than none
                used = voters.copy()
            between = _between_flights(drifts[used], sigmas[used])
        w = used / (sigmas**2 + between)
        pooled_sigma = float(1.0 / np.sqrt(w.sum()))
        if abs(pooled) > DRIFT_LIMIT_PPM:
            continue
        received = float(np.sqrt(pooled_sigma**2 + between))  # what one flight's drift is known to
        for (flight, model), alone, alone_sigma in zip(entries, drifts, sigmas, strict=True):
            assert model.pivot_ns is not None
            lever_s = (model.pivot_ns - model.d0_ns) / 1e9
            at_pivot = max(model.uncertainty_s**2 - (lever_s * alone_sigma * 1e-6) ** 2, 0.0)
            shift_ns = round((alone - pooled) * 1e-6 * lever_s * 1e9)
            sigma = float(np.sqrt(at_pivot + (lever_s * received * 1e-6) ** 2))
            note = (
                f"{model.note}; drift pooled over {int(used.sum())} flights of this device: {pooled:+.1f} +- "
                f"{received:.1f} ppm (this flight alone: {alone:+.1f} +- {alone_sigma:.1f})"
            )
            pooled_model = model.shifted(
                shift_ns,
                drift_ppm=pooled,
                drift_uncertainty_ppm=received,
                uncertainty_s=sigma,
                confidence=_confidence(sigma),
                note=note,
            )
            estimate = out[flight][device]
            remaining = tuple(w for w in estimate.warnings if "too short to estimate" not in w)
            out[flight][device] = ClockEstimate(device, pooled_model, estimate.initial, remaining)
    return out


def _between_flights(drifts: Array, sigmas: Array) -> float:
    """The variance of the true drift between flights beyond their own sigmas (DerSimonian-Laird)."""
    if len(drifts) < 3:
        return 0.0
    w = 1.0 / sigmas**2
    mean = float((w * drifts).sum() / w.sum())
    q = float((w * (drifts - mean) ** 2).sum())
    denominator = float(w.sum() - (w * w).sum() / w.sum())
    return max(0.0, (q - (len(drifts) - 1)) / denominator) if denominator > 0 else 0.0


def sync_campaign(campaign: Campaign, progress: Progress | None = None) -> dict[str, dict[str, ClockEstimate]]:
    """Read every raw file of a campaign folder and estimate all its clock models (nothing is written)."""
    from windscope.ingest.detect import read_campaign_file

    say = progress or (lambda _m: None)
    stations = {s.id: s for s in campaign.stations}
    out: dict[str, dict[str, ClockEstimate]] = {}
    for flight in campaign.flights:
        say(f"reading {flight.id}")
        devices: dict[str, DeviceData] = {}
        for device, path in flight.files.items():
            station = stations.get(device)
            offset = station.north_offset_deg if station is not None else 0.0
            result = read_campaign_file(Path(path), north_offset_deg=offset, timezone=campaign.site.timezone)
            devices[device] = DeviceData(result.streams, result.clock)
        say(f"aligning {flight.id}")
        try:
            out[flight.id] = sync_flight(devices, campaign.vehicle, flight.clock_overrides)
        except ClockSyncError as err:
            raise ClockSyncError(f"flight {flight.id}: {err}") from None
    return pool_drifts(out)
