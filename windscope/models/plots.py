"""The evaluation report's figures (matplotlib, Agg backend), each written as one PNG.

Every function takes an :class:`~windscope.models.evaluate.Evaluation` (or its ``metrics``) and a path, draws
one figure, writes it and returns the path. Colours are fixed per signal so that every figure reads alike:
the estimate, the reference station, the true wind at the drone, the convection model, the other station.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from windscope.models.evaluate import AVERAGING_WINDOWS_S, MOVING_RMSE_SAMPLES, Evaluation, FlightSeries
from windscope.models.metrics import DIRECTION_MIN_SPEED, moving_window_rmse, power_spectrum, weibull_pdf

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "COLOURS",
    "plot_averaging",
    "plot_calibration",
    "plot_history",
    "plot_moving_rmse",
    "plot_scatter",
    "plot_spectra",
    "plot_speed_direction",
    "plot_speed_histograms",
    "plot_split_errors",
    "plot_time_series",
]

Array = npt.NDArray[np.float64]

COLOURS = {
    "estimate": "#1f77b4",
    "reference": "#ff7f0e",
    "truth": "#2ca02c",
    "convection": "#9467bd",
    "station": "#8c564b",
}
_DPI = 100
# Averaging curves by what is compared with the truth or the reference: "model/...", "station/...", ...
_CURVE_COLOURS = {
    "model": COLOURS["estimate"],
    "station": COLOURS["reference"],
    "convection": COLOURS["convection"],
    "stations-weighted": "#e377c2",
    "stations": COLOURS["station"],
}
# Per-epoch fields of history.json that are bookkeeping, not learning curves.
_NOT_PLOTTED = ("epoch", "epochs", "seconds", "learning_rate", "best")


def _figure(rows: int, columns: int, size: tuple[float, float]) -> tuple[Figure, Any]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(rows, columns, figsize=size, squeeze=False)


def _save(figure: Figure, path: Path) -> Path:
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    figure.tight_layout()
    figure.savefig(path, dpi=_DPI)
    plt.close(figure)
    return path


def _minutes(series: FlightSeries) -> Array:
    return np.asarray((series.utc_ns - series.utc_ns[0]) / 60e9, dtype=np.float64)


def _split_names(metrics: Mapping[str, Any]) -> list[str]:
    return [s for s in metrics["splits"] if s == "validation"] + [s for s in metrics["splits"] if s.startswith("test")]


def plot_split_errors(metrics: Mapping[str, Any], path: Path) -> Path:
    """Per-axis RMSE, NRMSE, and magnitude and direction errors of every split, against reference and truth."""
    splits = _split_names(metrics)
    against = [a for a in ("reference", "truth") if any(a in metrics["splits"][s] for s in splits)]
    figure, axes = _figure(1, 3, (15, 4.2))
    x = np.arange(len(splits))
    width = 0.8 / (2 * max(1, len(against)))
    twin = axes[0, 2].twinx()
    for i, name in enumerate(against):
        colour = COLOURS[name]
        for j, (axis, shade) in enumerate((("rmse_e", 1.0), ("rmse_n", 0.55))):
            values = [(metrics["splits"][s].get(name) or {}).get(axis) or 0.0 for s in splits]
            offset = (2 * i + j - len(against) + 0.5) * width
            label = f"{'E' if axis == 'rmse_e' else 'N'} vs {name}"
            axes[0, 0].bar(x + offset, values, width, color=colour, alpha=shade, label=label)
        nrmse = [100 * ((metrics["splits"][s].get(name) or {}).get("nrmse") or 0.0) for s in splits]
        axes[0, 1].bar(x + (i - (len(against) - 1) / 2) * 2 * width, nrmse, 2 * width, color=colour, label=name)
        speed = [(metrics["splits"][s].get(name) or {}).get("rmse_speed") or 0.0 for s in splits]
        direction = [(metrics["splits"][s].get(name) or {}).get("rmse_dir_deg") or 0.0 for s in splits]
        offset = (i - (len(against) - 1) / 2) * 2 * width
        axes[0, 2].bar(x + offset, speed, 2 * width, color=colour, label=f"speed vs {name}")
        twin.plot(x + offset, direction, "D", color=colour, markeredgecolor="black", label=f"direction vs {name}")
    for ax, title, unit in (
        (axes[0, 0], "RMSE per axis", "m/s"),
        (axes[0, 1], "NRMSE", "%"),
        (axes[0, 2], "wind speed (bars) and direction (diamonds)", "m/s"),
    ):
        ax.set_xticks(x, [s.replace("test/", "") for s in splits], fontsize=8, rotation=20, ha="right")
        ax.set_title(title)
        ax.set_ylabel(unit)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    twin.set_ylabel("direction RMSE (deg)")
    return _save(figure, path)


def plot_scatter(evaluation: Evaluation, path: Path) -> Path:
    """Estimate against the reference station (and the truth) per axis, validation and test samples."""
    against = [a for a in ("reference", "truth") if np.isfinite(evaluation.test.get(a, np.zeros((0, 2)))).any()]
    figure, axes = _figure(len(against) or 1, 2, (10, 4.6 * max(1, len(against))))
    for row, name in enumerate(against):
        for column, axis in enumerate(("east", "north")):
            ax = axes[row, column]
            for split, samples, marker in (("validation", evaluation.validation, "."), ("test", evaluation.test, "x")):
                if name not in samples or "estimate" not in samples:
                    continue
                ax.plot(samples[name][:, column], samples["estimate"][:, column], marker, ms=2, alpha=0.3, label=split)
            limits = _limits([evaluation.test.get(name), evaluation.test.get("estimate")], column)
            ax.plot(limits, limits, "k--", lw=1)
            ax.set_xlim(limits)
            ax.set_ylim(limits)
            ax.set_xlabel(f"{name} wind {axis} (m/s)")
            ax.set_ylabel(f"estimate {axis} (m/s)")
            ax.set_aspect("equal")
            ax.legend(fontsize=8, markerscale=4)
            ax.grid(alpha=0.3)
    return _save(figure, path)


def _limits(arrays: Sequence[Array | None], column: int) -> tuple[float, float]:
    values = np.concatenate([a[:, column] for a in arrays if a is not None and a.size])
    values = values[np.isfinite(values)]
    if not values.size:
        return -1.0, 1.0
    low, high = float(values.min()), float(values.max())
    pad = 0.05 * (high - low or 1.0)
    return low - pad, high + pad


def _signals(series: FlightSeries) -> list[tuple[str, Array, str]]:
    out = [("estimate", series.estimate, COLOURS["estimate"]), ("reference", series.reference, COLOURS["reference"])]
    if series.truth is not None:
        out.append(("truth", series.truth, COLOURS["truth"]))
    return out


def plot_time_series(series: FlightSeries, path: Path) -> Path:
    """One test flight: east and north wind of the estimate, the reference station and the truth."""
    figure, axes = _figure(2, 1, (12, 6))
    t = _minutes(series)
    for row, axis in enumerate(("east", "north")):
        ax: Axes = axes[row, 0]
        if series.std is not None and np.isfinite(series.std[:, row]).any():
            centre = np.where(series.airborne, series.estimate[:, row], np.nan)
            spread = 2.0 * series.std[:, row]
            ax.fill_between(
                t,
                centre - spread,
                centre + spread,
                color=COLOURS["estimate"],
                alpha=0.18,
                lw=0,
                label="estimate +-2 sigma",
            )
        for name, values, colour in _signals(series):
            shown = np.where(series.airborne, values[:, row], np.nan)
            ax.plot(t, shown, color=colour, lw=1.0 if name == "estimate" else 0.8, label=name)
        ax.set_ylabel(f"wind {axis} (m/s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[0, 0].set_title(f"{series.campaign} / {series.flight}: test flight (airborne rows)")
    axes[1, 0].set_xlabel("minutes since the flight's first state row")
    return _save(figure, path)


def plot_speed_direction(series: FlightSeries, path: Path) -> Path:
    """One test flight: wind speed and the direction the wind comes from (where the speed is at least 0.5 m/s)."""
    figure, axes = _figure(2, 1, (12, 6))
    t = _minutes(series)
    for name, values, colour in _signals(series):
        speed = np.hypot(values[:, 0], values[:, 1])
        direction = np.rad2deg(np.arctan2(-values[:, 0], -values[:, 1])) % 360.0
        airborne = series.airborne
        axes[0, 0].plot(t, np.where(airborne, speed, np.nan), color=colour, lw=0.9, label=name)
        directed = np.where(airborne & (speed >= DIRECTION_MIN_SPEED), direction, np.nan)
        axes[1, 0].plot(t, directed, ".", ms=1.5, color=colour, label=name)
    axes[0, 0].set_ylabel("wind speed (m/s)")
    axes[1, 0].set_ylabel("wind from (deg)")
    axes[1, 0].set_xlabel("minutes since the flight's first state row")
    axes[0, 0].set_title(f"{series.campaign} / {series.flight}: magnitude and direction")
    for ax in axes[:, 0]:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right", markerscale=5)
    return _save(figure, path)


def plot_averaging(metrics: Mapping[str, Any], path: Path) -> Path:
    """RMSE against the moving-average window (fig 5.20, 6.17): model, stations, convection."""
    figure, axes = _figure(1, 1, (8, 5))
    ax = axes[0, 0]
    windows = metrics["averaging"]["window_s"]
    for name, values in metrics["averaging"]["curves"].items():
        kind = name.split("/")[0].split(" ")[0]
        colour = _CURVE_COLOURS.get(kind)
        style = "--" if name.endswith("/truth") and kind == "model" else "-"
        shown = [np.nan if v is None else v for v in values]
        ax.plot(windows, shown, style, marker="o", ms=3, color=colour, label=name)
    ax.set_xscale("log")
    ax.set_xlabel("moving-average window (s)")
    ax.set_ylabel("RMSE (m/s)")
    ax.set_title("RMSE versus averaging window (test flights; stations: every airborne row)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_xlim(min(AVERAGING_WINDOWS_S) * 0.8, max(AVERAGING_WINDOWS_S) * 1.25)
    return _save(figure, path)


def plot_calibration(metrics: Mapping[str, Any], path: Path) -> Path | None:
    """Observed against expected coverage of the estimate's normal intervals (a calibrated sigma lies on the
    diagonal; below it the sigma is too small). None when the model has no calibration."""
    uncertainty = metrics.get("uncertainty") or {}
    curves = uncertainty.get("curves") or {}
    if not curves:
        return None
    figure, axes = _figure(1, 1, (6.5, 6))
    ax = axes[0, 0]
    levels = np.asarray(uncertainty["levels"], dtype=np.float64)
    for name, values in curves.items():
        split, against = name.split("/", 1)
        shown = np.array([np.nan if v is None else v for v in values], dtype=np.float64)
        style = "-" if split == "test" else ":"
        ax.plot(100 * levels, 100 * shown, style, marker="o", ms=3, color=COLOURS.get(against), label=name)
    ax.plot([0, 100], [0, 100], "k--", lw=1, label="calibrated")
    for k, level in ((1, 68.27), (2, 95.45)):
        ax.axvline(level, color="#999", lw=0.6)
        ax.text(level, 2, f" {k} sigma", fontsize=8, color="#555")
    ax.set_xlim(0, 100)
    ax.set_ylim(0, 100)
    ax.set_aspect("equal")
    ax.set_xlabel("expected coverage of the normal interval (%)")
    ax.set_ylabel("observed coverage (%)")
    ax.set_title("calibration of sigma against the station and the true wind", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    return _save(figure, path)


def moving_rmse_width(series: Sequence[FlightSeries]) -> int:
    """Eq 7.1's window: 800 samples, or half the longest flight when flights are shorter than that."""
    longest = max((s.utc_ns.size for s in series), default=0)
    return MOVING_RMSE_SAMPLES if longest >= 2 * MOVING_RMSE_SAMPLES else max(2, longest // 2)


def plot_moving_rmse(series: Sequence[FlightSeries], path: Path) -> Path:
    """Eq 7.1: RMSE over a moving window of samples along each test flight."""
    width = moving_rmse_width(series)
    figure, axes = _figure(len(series) or 1, 1, (12, 3.2 * max(1, len(series))))
    for row, s in enumerate(series):
        ax = axes[row, 0]
        t = _minutes(s)
        keep = s.scored[:, None]
        pairs = [("model vs reference", s.estimate, s.reference, COLOURS["estimate"], "-")]
        if s.truth is not None:
            pairs.append(("model vs truth", s.estimate, s.truth, COLOURS["estimate"], "--"))
            pairs.append(("reference station vs truth", s.reference, s.truth, COLOURS["reference"], "-"))
        for label, a, b, colour, style in pairs:
            a_kept, b_kept = np.where(keep, a, np.nan), np.where(keep, b, np.nan)
            rmse = moving_window_rmse(a_kept[:, 0], a_kept[:, 1], b_kept[:, 0], b_kept[:, 1], width)
            ax.plot(t, rmse, style, color=colour, label=label)
        ax.set_title(f"{s.flight}: moving-window RMSE over {width} samples (eq 7.1)", fontsize=10)
        ax.set_ylabel("RMSE (m/s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("minutes since the flight's first state row (window start)")
    return _save(figure, path)


def plot_speed_histograms(evaluation: Evaluation, path: Path) -> Path:
    """Wind-speed distributions on the test samples with their Weibull fits (fig 5.21)."""
    figure, axes = _figure(1, 1, (8, 5))
    ax = axes[0, 0]
    fits = evaluation.metrics["weibull"]
    speeds = {n: np.hypot(*evaluation.test[n].T) for n in fits if n in evaluation.test}
    finite = np.concatenate([v[np.isfinite(v)] for v in speeds.values()]) if speeds else np.zeros(0)
    top = float(finite.max()) if finite.size else 1.0
    bins = np.linspace(0.0, top * 1.05 or 1.0, 40)
    grid = np.linspace(0.0, bins[-1], 200)
    for name, values in speeds.items():
        colour = COLOURS[name]
        ax.hist(values[np.isfinite(values)], bins=bins, density=True, alpha=0.35, color=colour, label=name)
        fit = fits[name]
        if fit["shape_k"] is not None:
            label = f"Weibull {name}: k {fit['shape_k']:.2f}, lambda {fit['scale']:.2f} m/s"
            ax.plot(grid, weibull_pdf(grid, fit["shape_k"], fit["scale"]), color=colour, lw=2, label=label)
    ax.set_xlabel("wind speed (m/s)")
    ax.set_ylabel("probability density (s/m)")
    ax.set_title("wind speed on the test samples")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(figure, path)


def plot_spectra(series: Sequence[FlightSeries], rate_hz: float, path: Path) -> Path:
    """Power spectral density of east and north wind over the test flights' scored rows (Welch)."""
    figure, axes = _figure(1, 2, (12, 4.5))
    longest = max((int(s.scored.sum()) for s in series), default=0)
    segment = int(min(256, max(16, 2 ** int(np.log2(max(longest // 4, 16))))))
    names = ["estimate", "reference"] + (["truth"] if any(s.truth is not None for s in series) else [])
    for column, axis in enumerate(("east", "north")):
        ax = axes[0, column]
        for name in names:
            parts = []
            for s in series:
                values: Array | None = getattr(s, name)
                if values is not None:
                    parts += [np.where(s.scored, values[:, column], np.nan), np.array([np.nan])]
            freq, density = power_spectrum(np.concatenate(parts) if parts else np.zeros(0), rate_hz, segment)
            if freq.size > 1:
                ax.loglog(freq[1:], density[1:], color=COLOURS[name], label=name)
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylabel("PSD ((m/s)^2/Hz)")
        ax.set_title(f"wind {axis}: spectrum (segments of {segment} samples)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    return _save(figure, path)


def plot_history(history: Any, path: Path) -> Path | None:
    """Training history: every numeric per-epoch series of ``history.json`` (loss and validation RMSE).

    Accepts a list of per-epoch records or a mapping of per-epoch lists (or one holding ``epochs``); returns
    None when there is nothing to draw.
    """
    records = history.get("epochs", history) if isinstance(history, Mapping) else history
    if isinstance(records, Mapping):
        columns = {k: list(v) for k, v in records.items() if isinstance(v, list)}
    elif isinstance(records, list) and records and all(isinstance(r, Mapping) for r in records):
        columns = {k: [r.get(k) for r in records] for k in records[0]}
    else:
        return None
    numeric = {
        k: np.array([np.nan if v is None else v for v in values], dtype=np.float64)
        for k, values in columns.items()
        if k not in _NOT_PLOTTED
        and values
        and all(v is None or (isinstance(v, int | float) and not isinstance(v, bool)) for v in values)
    }
    numeric = {k: v for k, v in numeric.items() if np.isfinite(v).any()}
    if not numeric:
        return None
    epochs = np.asarray(columns.get("epoch") or range(1, len(next(iter(numeric.values()))) + 1), dtype=np.float64)
    figure, axes = _figure(1, 1, (8, 4.5))
    ax = axes[0, 0]
    for name, values in numeric.items():
        ax.plot(epochs[: values.size], values, marker="o", ms=3, label=name)
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_title("training history")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return _save(figure, path)
