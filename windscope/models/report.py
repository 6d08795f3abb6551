"""The evaluation report: one self-contained folder with ``index.html`` and its PNG figures.

Every number in the HTML comes from ``metrics.json`` (the evaluation's ``metrics``): each table cell that shows one
carries ``data-metric``, the JSON list of keys leading to it, and ``data-scale`` when it is shown scaled (NRMSE in
per cent), so that a reader (or a test) can check the page against the file. Figures are PNGs next to the page,
referenced by relative paths, so the folder can be moved or served as it is.
"""

from __future__ import annotations

import html
import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from windscope.atomic import atomic_write_text
from windscope.models.evaluate import Evaluation

__all__ = ["REPORT_PAGE", "write_report"]

REPORT_PAGE = "index.html"

_ERROR_COLUMNS = (
    ("rmse_e", "RMSE E (m/s)", 1.0, 3),
    ("rmse_n", "RMSE N (m/s)", 1.0, 3),
    ("rmse", "RMSE (m/s)", 1.0, 3),
    ("nrmse", "NRMSE (%)", 100.0, 1),
    ("rmse_speed", "speed RMSE (m/s)", 1.0, 3),
    ("rmse_dir_deg", "direction RMSE (deg)", 1.0, 1),
    ("n", "samples", 1.0, 0),
)
_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1250px; color: #222; }
h1 { font-size: 1.6em; } h2 { margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th { background: #f0f0f0; } td.name { text-align: left; font-family: monospace; }
figure { margin: 1.5em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 0.9em; color: #555; } .note { color: #555; font-size: 0.9em; }
"""


def _cell(value: Any, keys: Sequence[str], scale: float = 1.0, digits: int = 3) -> str:
    """A table cell showing ``value`` (scaled, rounded), tagged with where it is in metrics.json."""
    where = html.escape(json.dumps(list(keys)), quote=True)
    if value is None:
        return f'<td data-metric="{where}">&ndash;</td>'
    scaled = f' data-scale="{scale:g}"' if scale != 1.0 else ""
    text = f"{value * scale:.{digits}f}" if digits else f"{round(value * scale):d}"
    return f'<td data-metric="{where}"{scaled}>{text}</td>'


def _name(text: str) -> str:
    return f'<td class="name">{html.escape(text)}</td>'


def _errors_table(rows: Sequence[tuple[str, str, Mapping[str, Any], list[str]]], first: str = "split") -> str:
    """A thesis-style table: one row per (what, against), the error columns of :func:`wind_errors`."""
    head = "".join(f"<th>{html.escape(label)}</th>" for _, label, _, _ in _ERROR_COLUMNS)
    body = []
    for what, against, errors, keys in rows:
        cells = "".join(
            _cell(errors.get(field), [*keys, field], scale, digits) for field, _, scale, digits in _ERROR_COLUMNS
        )
        body.append(f"<tr>{_name(what)}{_name(against)}{cells}</tr>")
    return f"<table><tr><th>{html.escape(first)}</th><th>against</th>{head}</tr>{''.join(body)}</table>"


def _splits_rows(metrics: Mapping[str, Any]) -> list[tuple[str, str, Mapping[str, Any], list[str]]]:
    rows = []
    for split, by_against in metrics["splits"].items():
        for against, errors in by_against.items():
            rows.append((split, against, errors, ["splits", split, against]))
    return rows


def _floor_rows(metrics: Mapping[str, Any]) -> list[tuple[str, str, Mapping[str, Any], list[str]]]:
    rows = []
    floor = metrics.get("floor", {})
    for scope, entries in floor.items():
        if not scope.startswith("test") or not isinstance(entries, Mapping):
            continue
        for name, by_against in entries.items():
            for against, errors in by_against.items():
                rows.append((f"{scope}: {name}", against, errors, ["floor", scope, name, against]))
    for name, errors in (floor.get("stations") or {}).items():
        rows.append(
            (
                f"airborne rows: station {name.split('/')[0]}",
                f"station {name.split('/')[1]}",
                errors,
                ["floor", "stations", name],
            )
        )
    return rows


def _averaging_table(metrics: Mapping[str, Any]) -> str:
    averaging = metrics["averaging"]
    windows = averaging["window_s"]
    head = "".join(f"<th>{w} s</th>" for w in windows)
    body = []
    for name, values in averaging["curves"].items():
        cells = "".join(_cell(v, ["averaging", "curves", name, str(i)]) for i, v in enumerate(values))
        body.append(f"<tr>{_name(name)}{cells}</tr>")
    return f"<table><tr><th>RMSE (m/s) of</th>{head}</tr>{''.join(body)}</table>"


def _weibull_table(metrics: Mapping[str, Any]) -> str:
    body = []
    for name, fit in metrics["weibull"].items():
        keys = ["weibull", name]
        body.append(
            f"<tr>{_name(name)}{_cell(fit['shape_k'], [*keys, 'shape_k'], digits=2)}"
            f"{_cell(fit['scale'], [*keys, 'scale'], digits=2)}{_cell(fit['mean_speed'], [*keys, 'mean_speed'])}"
            f"{_cell(fit['n'], [*keys, 'n'], digits=0)}</tr>"
        )
    return (
        "<table><tr><th>signal</th><th>shape k</th><th>scale &lambda; (m/s)</th><th>mean speed (m/s)</th>"
        f"<th>samples</th></tr>{''.join(body)}</table>"
    )


_COVERAGE_COLUMNS = (
    ("coverage_1sigma", "within 1 sigma (%)", 100.0, 1),
    ("coverage_2sigma", "within 2 sigma (%)", 100.0, 1),
    ("std_mean", "mean sigma (m/s)", 1.0, 3),
    ("z_rms", "RMS error / sigma", 1.0, 2),
    ("coverage_1sigma_discrepancy_removed", "within 1 sigma, discrepancy removed (%)", 100.0, 1),
    ("coverage_2sigma_discrepancy_removed", "within 2 sigma, discrepancy removed (%)", 100.0, 1),
    ("n_coverage", "axis values", 1.0, 0),
)


def _coverage_table(metrics: Mapping[str, Any]) -> str:
    """Per split and against: how often the station (its sigma) and the truth (the wind sigma) are covered."""
    head = "".join(f"<th>{html.escape(label)}</th>" for _, label, _, _ in _COVERAGE_COLUMNS)
    body = []
    for split, by_against in metrics["splits"].items():
        for against, errors in by_against.items():
            cells = "".join(
                _cell(errors.get(name), ["splits", split, against, name], scale, digits)
                if name in errors
                else "<td>&ndash;</td>"
                for name, _, scale, digits in _COVERAGE_COLUMNS
            )
            body.append(f"<tr>{_name(split)}{_name(against)}{cells}</tr>")
    return f"<table><tr><th>split</th><th>against</th>{head}</tr>{''.join(body)}</table>"


def _calibration_note(metrics: Mapping[str, Any]) -> str:
    """What the uncertainty is and how it was fitted, from metrics.json's ``uncertainty``."""
    calibration = (metrics.get("uncertainty") or {}).get("calibration")
    if calibration is None:
        return (
            "<p class='note'>This model has no calibration: its estimates carry no uncertainty (the validation set "
            "could not give one).</p>"
        )
    d = calibration["discrepancy"]
    taken = (
        f"The station-to-drone discrepancy estimated from {html.escape(str(d['pair']))} ({d['std_e']:.3f} / "
        f"{d['std_n']:.3f} m/s E/N) is not taken out: a model that learned the station is about as far from the "
        "true wind as from the station; the last column shows the coverage if it were"
        if d["method"] != "none"
        else "One station only: no station-to-drone discrepancy estimate"
    )
    return (
        "<p class='note'>One-sigma per axis fitted at "
        f"{html.escape(calibration['fitted_at'])} on {calibration['examples']} validation residuals "
        f"({calibration['flights']} flights) against the {html.escape(calibration['against'])} target, as a function "
        f"of <code>{html.escape(calibration['conditioner'])}</code> (chosen on held-out flights), the same sigma "
        f"against the station and the true wind. {taken}. A calibrated normal sigma covers 68.3 % within 1 sigma "
        "and 95.4 % within 2.</p>"
    )


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text)


def _figures(evaluation: Evaluation, folder: Path, history: Any) -> list[tuple[str, str, str]]:
    """Draw every figure into ``folder``; returns (file name, title, caption) in page order."""
    from windscope.models import plots

    metrics = evaluation.metrics
    figures: list[tuple[Path | None, str, str]] = [
        (
            plots.plot_split_errors(metrics, folder / "split_errors.png"),
            "Errors per split",
            "RMSE per axis, NRMSE, and wind speed and direction errors on validation and on each test flight.",
        ),
        (
            plots.plot_scatter(evaluation, folder / "scatter.png"),
            "Estimate against reference",
            "Each validation (rotated) and test sample; the dashed line is a perfect estimate.",
        ),
    ]
    for s in evaluation.test_series:
        figures.append(
            (
                plots.plot_time_series(s, folder / f"series_{_slug(s.flight)}.png"),
                f"Test flight {s.flight}",
                "East and north wind on the state grid while airborne; the band is the estimate +-2 sigma (wind at the "
                "drone).",
            )
        )
        figures.append(
            (
                plots.plot_speed_direction(s, folder / f"speed_direction_{_slug(s.flight)}.png"),
                f"Test flight {s.flight}: magnitude and direction",
                "Direction shown only where the speed is at least 0.5 m/s.",
            )
        )
    figures += [
        (
            plots.plot_calibration(metrics, folder / "calibration.png"),
            "Calibration of the uncertainty",
            "Observed coverage of the estimate's normal intervals against the expected (validation dotted, test "
            "solid).",
        ),
        (
            plots.plot_averaging(metrics, folder / "averaging.png"),
            "RMSE versus averaging window",
            "Both signals averaged over the same centred window before comparing (thesis fig 5.20, 6.17).",
        ),
        (
            plots.plot_moving_rmse(evaluation.test_series, folder / "moving_rmse.png"),
            "Moving-window RMSE",
            "Eq 7.1 along each test flight.",
        ),
        (
            plots.plot_speed_histograms(evaluation, folder / "speed_histogram.png"),
            "Wind-speed distributions",
            "Test samples, with maximum-likelihood Weibull fits (thesis fig 5.21).",
        ),
        (
            plots.plot_spectra(evaluation.test_series, evaluation.rate_hz, folder / "spectra.png"),
            "Spectra",
            "Welch power spectral density over the test flights' scored rows.",
        ),
    ]
    if history is not None:
        figures.append(
            (
                plots.plot_history(history, folder / "history.png"),
                "Training history",
                "Per-epoch values of the model folder's history.json.",
            )
        )
    return [(path.name, title, caption) for path, title, caption in figures if path is not None]


def write_report(evaluation: Evaluation, folder: str | Path, *, history: Any = None) -> Path:
    """Write the report (``index.html`` and its PNGs) into ``folder``; returns the page's path.

    Args:
        evaluation: what :func:`~windscope.models.evaluate.evaluate_estimator` returned.
        folder: the report folder (created; files of an earlier report of the same name are replaced).
        history: the model folder's ``history.json`` content, or None (baselines have none).
    """
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    metrics = evaluation.metrics
    figures = _figures(evaluation, out, history)
    reference = ", ".join(f"{c}: {s}" for c, s in metrics["reference"].items())
    floor = metrics.get("floor", {})
    best = floor.get("best_station")
    facts = [
        ("model", metrics["model"]),
        ("kind / scope", f"{metrics['kind']} / {metrics['scope']}"),
        ("rotor speeds", "yes" if metrics["rpm"] else "no"),
        ("training target", metrics["target"]),
        ("reference station", reference),
        (
            "true wind at the drone",
            {"views": "from the state view", "truth_dir": "from --truth"}.get(
                metrics["truth"], "not known (real campaign): scored against the reference only"
            ),
        ),
        ("best station as the wind at the drone", best or "none (the true wind is not known)"),
    ]
    rows = "".join(f"<tr><th>{html.escape(k)}</th><td class='name'>{html.escape(str(v))}</td></tr>" for k, v in facts)
    sections = [
        f"<h1>Wind observer {html.escape(metrics['model'])}</h1>",
        f"<table>{rows}</table>",
        "<h2>Errors (thesis-style table)</h2>",
        "<p class='note'>validation: rotated windows of the learning flights; test: complete, unrotated test "
        "flights. Direction errors only where the true speed is at least 0.5 m/s.</p>",
        _errors_table(_splits_rows(metrics)),
        "<h2>Uncertainty</h2>",
        _calibration_note(metrics),
        _coverage_table(metrics),
        "<h2>Floors</h2>",
        "<p class='note'>On the same test samples: each station, and the convection model (eq 5.10: the reference "
        "station shifted by the drone's along-wind distance), taken as the wind at the drone; and two stations "
        "against each other where both report.</p>",
        _errors_table(_floor_rows(metrics), first="samples: wind at the drone taken from"),
        "<h2>Averaging</h2>",
        _averaging_table(metrics),
        "<h2>Wind-speed distribution</h2>",
        _weibull_table(metrics),
        "<h2>Figures</h2>",
    ]
    for name, title, caption in figures:
        sections.append(
            f"<figure><img src='{html.escape(name)}' alt='{html.escape(title)}'>"
            f"<figcaption><b>{html.escape(title)}.</b> {html.escape(caption)}</figcaption></figure>"
        )
    page = (
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>windscope: {html.escape(metrics['model'])}</title><style>{_STYLE}</style></head>"
        f"<body>{''.join(sections)}</body></html>\n"
    )
    path = out / REPORT_PAGE
    atomic_write_text(path, page)
    return path
