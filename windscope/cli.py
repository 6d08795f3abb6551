"""The ``windscope`` command: thin wrappers over the package's functions.

Every command has ``--help``; long work shows progress; ``--json`` prints machine-readable results.
A :class:`~windscope.errors.WindscopeError` becomes one line on stderr and exit code 1, never a traceback.
"""

from __future__ import annotations

import errno
import json
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from windscope.errors import WindscopeError

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    help="Warehouse, feature views, wind observers and replay for multirotor wind-research campaigns.",
)
console = Console(stderr=True)
out = Console()


def _print_json(data: Any) -> None:
    sys.stdout.write(json.dumps(data, indent=2, default=str) + "\n")


@app.command()
def simulate(
    directory: Annotated[Path, typer.Argument(help="empty folder to write the campaign into")],
    seed: Annotated[int, typer.Option(help="random seed; the same seed writes the same files")] = 1,
    config: Annotated[Path | None, typer.Option(help="TOML file overriding simulator defaults")] = None,
    quick: Annotated[bool, typer.Option(help="three one-minute flights instead of the thesis campaign")] = False,
    vehicle: Annotated[
        str | None, typer.Option(help="vehicle preset: thesis, light (1.5 kg), soft (2.4 kg), heavy (6 kg), hex")
    ] = None,
    sensors: Annotated[
        str | None, typer.Option(help="logging-rate preset: thesis, slow (IMU 10 Hz, GNSS 1 Hz), fast (400/10 Hz)")
    ] = None,
    fc_format: Annotated[
        str | None, typer.Option(help="flight controller's log: dataflash (default) or ros2 (a rosbag2 bag)")
    ] = None,
    ros2_storage: Annotated[str | None, typer.Option(help="with --fc-format ros2: mcap (default) or sqlite3")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print a JSON summary")] = False,
) -> None:
    """Fly a simulated campaign and write its native raw logs, campaign.toml and truth/.

    Presets apply first, then the --config file's overrides, then --seed, --fc-format and --ros2-storage.
    """
    from windscope.sim.campaign import simulate_campaign
    from windscope.sim.config import load_config

    cfg = load_config(
        config, quick=quick, seed=seed, vehicle=vehicle, sensors=sensors, fc_format=fc_format, ros2_storage=ros2_storage
    )
    started = time.perf_counter()
    with console.status("simulating") as status:
        summary = simulate_campaign(directory, cfg, progress=status.update)
    elapsed = time.perf_counter() - started
    result = {
        "directory": str(summary.root),
        "flights": summary.flights,
        "airborne_min": round(summary.airborne_s / 60.0, 1),
        "files": summary.files,
        "bytes": summary.bytes,
        "seconds": round(elapsed, 1),
    }
    if as_json:
        _print_json(result)
    else:
        out.print(
            f"wrote {summary.flights} flights ({result['airborne_min']} min airborne), {summary.files} raw files, "
            f"{summary.bytes / 1e6:.1f} MB to {summary.root} in {elapsed:.1f} s"
        )


@app.command()
def info(
    file: Annotated[Path, typer.Argument(help="a raw log of any supported format")],
    strict: Annotated[bool, typer.Option(help="fail on the first damaged record instead of skipping it")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """What a raw log holds: format, streams, record counts and rates, time span, corruption."""
    from windscope.ingest.summary import summarize

    summary = summarize(file, strict=strict)
    if as_json:
        _print_json(summary)
        return
    out.print(f"[bold]{summary['file']}[/bold]: {summary['format']}, {summary['size_bytes']:,} bytes")
    if "utc_start" in summary:
        out.print(f"UTC {summary['utc_start']} .. {summary['utc_end']}  (clock: {summary['clock']['method']})")
    else:
        out.print("no absolute time in this file: set a clock override in campaign.toml")
    table = Table("stream", "rows", "rate Hz", "device clock s")
    for name, entry in summary["streams"].items():
        span = f"{entry.get('device_start_s', 0):.3f} .. {entry.get('device_end_s', 0):.3f}" if entry["rows"] else ""
        table.add_row(name, f"{entry['rows']:,}", str(entry.get("rate_hz") or ""), span)
    out.print(table)
    records = Table("record type", "count")
    for name, count in sorted(summary["records"].items()):
        records.add_row(name, f"{count:,}")
    out.print(records)
    report = summary["report"]
    problems = [f"truncated: {report['truncated']}"]
    problems += [f"dropped {n} ({reason})" for reason, n in report["dropped"].items()]
    problems += [f"corrupt bytes {a}..{b}" for a, b in report["corrupt_ranges"][:20]]
    problems += [f"warning: {w}" for w in report["warnings"]]
    out.print("report: " + "; ".join(problems))


@app.command()
def sync(
    campaign_dir: Annotated[Path | None, typer.Argument(help="campaign folder (with campaign.toml)")] = None,
    warehouse: Annotated[str | None, typer.Option(help="re-estimate and record the clocks of a warehouse")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print {flight: {device: model}} as JSON")] = False,
) -> None:
    """Estimate every device's clock model per flight (offset, drift, uncertainty, method)."""
    if (campaign_dir is None) == (warehouse is None):
        raise typer.BadParameter("give a campaign folder or --warehouse WH (one of the two)")
    with console.status("aligning clocks") as status:
        if warehouse is not None:
            from windscope.store.ingest import resync

            estimates = resync(warehouse, progress=status.update)
        else:
            from windscope.ingest.timebase import sync_campaign
            from windscope.schemas.manifest import load_campaign

            assert campaign_dir is not None
            found = sync_campaign(load_campaign(campaign_dir), progress=status.update)
            estimates = {f: {d: e.to_dict() for d, e in devices.items()} for f, devices in found.items()}
    if as_json:
        _print_json(estimates)
        return
    table = Table("flight", "device", "offset s", "drift ppm", "+- ms", "method", "verdict", "warnings")
    for flight, devices in estimates.items():
        for device, model in devices.items():
            table.add_row(
                flight,
                device,
                f"{model['offset_s']:.4f}",
                f"{model['drift_ppm']:+.2f}",
                f"{model['uncertainty_s'] * 1000:.1f}",
                model["method"],
                model.get("verdict", ""),
                "; ".join(model["warnings"]),
            )
    out.print(table)


@app.command()
def ingest(
    sources: Annotated[list[Path], typer.Argument(help="campaign folders, raw files or folders of raw files")],
    warehouse: Annotated[str, typer.Option(help="warehouse path or URL (created when missing)")],
    campaign: Annotated[str | None, typer.Option(help="campaign name (default: campaign.toml's)")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print the summary as JSON")] = False,
) -> None:
    """Archive raw logs losslessly and normalise them onto UTC; idempotent."""
    from windscope.store.ingest import ingest as run_ingest

    with console.status("ingesting") as status:
        summary = run_ingest(sources, warehouse, campaign=campaign, progress=status.update)
    if as_json:
        _print_json(summary.to_dict())
        return
    out.print(
        f"ingested {len(summary.flights_ingested)} flights ({summary.files_ingested} files), skipped "
        f"{len(summary.flights_skipped)} already stored; rows: "
        + ", ".join(f"{k} {v:,}" for k, v in summary.rows.items())
    )
    for warning in summary.warnings:
        out.print(f"[yellow]warning:[/yellow] {warning}", highlight=False)


@app.command()
def catalog(
    warehouse: Annotated[str, typer.Option(help="warehouse path or URL")],
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Campaigns, flights, devices, durations, rows, clock models and ingest warnings of a warehouse."""
    from windscope.store.catalog import catalog as read_catalog

    listing = read_catalog(warehouse)
    if as_json:
        _print_json(listing)
        return
    table = Table("campaign", "flight", "duration s", "device", "format", "rows", "clock", "warnings")
    for campaign_name, entry in listing["campaigns"].items():
        for flight_id, flight in entry["flights"].items():
            for device, info in flight["devices"].items():
                clock = info.get("clock") or {}
                table.add_row(
                    campaign_name,
                    flight_id,
                    f"{flight.get('duration_s') or 0:.0f}",
                    device,
                    info.get("format", ""),
                    f"{sum(info.get('rows', {}).values()):,}",
                    f"{clock.get('method', '')} {clock.get('offset_s', 0):.3f} s" if clock else "",
                    str(len(info.get("warnings", []))),
                )
    out.print(table)


@app.command()
def check(
    warehouse: Annotated[str, typer.Option(help="warehouse path or URL")],
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Verify every file of the warehouse against its seals, and every model folder against its SHA256SUMS; exit 1
    with the list when anything is wrong."""
    from windscope.store.check import check as run_check

    result = run_check(warehouse)
    if as_json:
        _print_json(result.to_dict())
    elif result.ok:
        out.print(f"ok: {result.files} files verified")
        if result.models:
            out.print(
                f"ok: {len(result.models)} model folders verified: {escape(', '.join(result.models))}",
                highlight=False,
                soft_wrap=True,
            )
        if result.unverified_models:
            out.print(
                f"[yellow]unverified:[/yellow] {escape(', '.join(result.unverified_models))} (no SHA256SUMS: "
                "written before model folders had checksums; `windscope evaluate` writes one)",
                highlight=False,
                soft_wrap=True,
            )
        if result.seal:
            out.print(f"last seal: sha256 {result.seal} (keep it elsewhere to notice a rewritten warehouse)")
        if result.leftovers:
            out.print(
                f"{len(result.leftovers)} leftovers of interrupted writes (the next ingest removes those of ingests):"
            )
            for leftover in result.leftovers:
                out.print(f"  {leftover}", highlight=False)
    else:
        for problem in result.problems:
            out.print(f"[red]problem:[/red] {escape(problem)}", highlight=False, soft_wrap=True)
    if not result.ok:
        raise typer.Exit(1)


@app.command()
def export(
    warehouse: Annotated[str, typer.Option(help="warehouse path or URL")],
    out_dir: Annotated[Path, typer.Option("--out", help="dataset folder to write")],
    flights: Annotated[list[str] | None, typer.Option("--flights", help="flight ids (default: all)")] = None,
    streams: Annotated[list[str] | None, typer.Option("--streams", help="streams (default: all)")] = None,
    version: Annotated[int | None, typer.Option(help="catalog table version to export (default: latest)")] = None,
    formats: Annotated[str, typer.Option("--format", help="comma-separated: parquet, csv, mcap")] = "parquet",
    overwrite: Annotated[bool, typer.Option(help="replace an earlier export in --out (nothing else)")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Write a self-describing, reproducible dataset folder for another team.

    --out must be new, empty, or hold an earlier export (with --overwrite); it may not be the home folder, /, or
    inside a warehouse or campaign folder. A killed export leaves the earlier one intact.
    """
    from windscope.store.export import export as run_export

    summary = run_export(
        warehouse,
        out_dir,
        flights=flights or None,
        streams=streams or None,
        version=version,
        formats=tuple(f.strip() for f in formats.split(",") if f.strip()),
        overwrite=overwrite,
    )
    if as_json:
        _print_json(summary.to_dict())
    else:
        out.print(f"wrote {len(summary.files)} files to {summary.out}")


@app.command()
def views(
    warehouse: Annotated[str, typer.Option(help="warehouse path or URL")],
    histogram: Annotated[Path | None, typer.Option(help="folder for the body-drag histograms (PNG + Parquet)")] = None,
    truth: Annotated[
        list[Path] | None, typer.Option(help="simulated campaign folder(s), for the columns against the truth")
    ] = None,
    rate_hz: Annotated[float, typer.Option(help="resampling rate (the anemometer's)")] = 4.0,
    cells: Annotated[int, typer.Option(help="cells per axis of the body-drag reduction grid")] = 300,
    rotations: Annotated[int, typer.Option(help="rotations per window, the original included")] = 10,
    window: Annotated[int, typer.Option(help="samples per example window")] = 10,
    seed: Annotated[int, typer.Option(help="seed of the reduction's random choices")] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Materialise the state, features and examples views (Delta tables) of every committed flight."""
    from windscope.schemas.manifest import load_campaign
    from windscope.views import materialise_views

    truth_dirs = {load_campaign(folder).name: folder for folder in truth or []}
    with console.status("views") as status:
        summary = materialise_views(
            warehouse,
            rate_hz=rate_hz,
            cells=cells,
            rotations=rotations,
            window=window,
            seed=seed,
            histogram_dir=histogram,
            truth_dirs=truth_dirs,
            progress=status.update,
        )
    result = summary.to_dict()
    if as_json:
        _print_json(result)
        return
    rows = ", ".join(f"{k} {v:,}" for k, v in result["rows"].items())
    out.print(f"views of {len(result['flights'])} flights in {result['seconds']['total']:.1f} s: {rows}")
    out.print("examples per split: " + ", ".join(f"{k} {v:,}" for k, v in result["splits"].items()))
    for name, rmse in result["drag_rmse"].items():
        out.print(
            f"{name} vs true drag, RMSE (N): " + ", ".join(f"{k} {v:.3f}" for k, v in rmse.items() if k != "samples")
        )
    for path in result["histograms"]:
        out.print(f"histogram: {path}", highlight=False)
    for warning in result["warnings"]:
        out.print(f"[yellow]warning:[/yellow] {warning}", highlight=False)


@app.command()
def evaluate(
    warehouse: Annotated[str, typer.Option(help="warehouse path or URL (with views)")],
    model: Annotated[Path, typer.Option(help="model folder (windscope train wrote it)")],
    report: Annotated[Path | None, typer.Option(help="report folder (default: MODEL/report)")] = None,
    truth: Annotated[
        Path | None, typer.Option(help="campaign folder with truth/wind.parquet, to score against the true wind")
    ] = None,
    no_predictions: Annotated[
        bool, typer.Option("--no-predictions", help="do not write the predictions table")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Score a model on the validation and test flights: metrics.json, an HTML report, the predictions table."""
    from windscope.models.evaluate import evaluate as run_evaluate

    with console.status("evaluating") as status:
        summary = run_evaluate(
            warehouse,
            model,
            report_dir=report,
            truth_dir=truth,
            predictions=not no_predictions,
            progress=status.update,
        )
    if as_json:
        _print_json(summary.to_dict())
        return
    _print_scores({summary.model: summary.metrics})
    test = summary.metrics["splits"].get("test") or {}
    covered = [
        f"{'station' if against == 'reference' else against} {100 * entry['coverage_2sigma']:.1f} %"
        for against, entry in test.items()
        if entry.get("coverage_2sigma") is not None
    ]
    out.print(
        "uncertainty: test flights within 2 sigma: " + ", ".join(covered) + " (calibrated normal: 95.4 %)"
        if covered
        else "uncertainty: none (no calibration could be fitted)",
        highlight=False,
    )
    out.print(f"metrics: {summary.metrics_file}", highlight=False)
    if summary.report:
        out.print(f"report: {summary.report}", highlight=False)
    if summary.predictions:
        out.print(f"predictions: {summary.predictions['rows']:,} rows of {len(summary.predictions['flights'])} flights")


def _print_scores(models: dict[str, dict[str, Any]], floor: dict[str, Any] | None = None) -> None:
    """The comparison table: test RMSE against the station and the truth, and the station floor on the same
    samples; then the campaign-wide floors (every airborne row)."""
    table = Table(
        title="RMSE (m/s) on the test flights",
        caption="floor: the reference station taken as the wind at the drone, on the same samples",
    )
    for column in ("model", "vs station", "vs truth", "floor", "vs floor", "validation"):
        table.add_column(column, justify="left" if column == "model" else "right")

    def number(value: Any) -> str:
        return "-" if value is None else f"{value:.3f}"

    for name, metrics in models.items():
        splits = metrics["splits"]
        test = splits.get("test", {})
        truth = (test.get("truth") or {}).get("rmse")
        station = ((metrics.get("floor") or {}).get("test") or {}).get(f"station:{_reference_of(metrics)}") or {}
        floor_rmse = (station.get("truth") or {}).get("rmse")
        table.add_row(
            name,
            number((test.get("reference") or {}).get("rmse")),
            number(truth),
            number(floor_rmse),
            "-" if truth is None or not floor_rmse else f"{truth / floor_rmse:.2f}x",
            number(((splits.get("validation") or {}).get("reference") or {}).get("rmse")),
        )
    out.print(table)
    labels = {"truth": "reference station vs truth", "stations": "station vs station"}
    for against, errors in (floor or {}).items():
        if isinstance(errors, dict) and errors.get("rmse") is not None:
            out.print(
                f"floor over every airborne row, {labels.get(against, against)}: RMSE {errors['rmse']:.3f} m/s "
                f"(E {errors['rmse_e']:.3f}, N {errors['rmse_n']:.3f}) over {errors['n']:,} samples"
            )


def _reference_of(metrics: dict[str, Any]) -> str | None:
    references = sorted(set((metrics.get("reference") or {}).values()))
    return references[0] if len(references) == 1 else None


def _campaign_floor(warehouse: str, campaign: Any, references: dict[str, str]) -> dict[str, Any]:
    """The experimental floor of a campaign from its views: airborne rows, reference station vs truth and vs the
    other station."""
    import polars as pl

    from windscope.models.metrics import experimental_floor
    from windscope.store.layout import Warehouse

    wh = Warehouse.at(warehouse)
    state = pl.scan_delta(wh.table_uri("state"))
    airborne = pl.scan_delta(wh.table_uri("features")).select("campaign", "flight", "utc_ns", "airborne")
    flying = state.join(airborne, on=["campaign", "flight", "utc_ns"]).filter(pl.col("airborne")).collect()
    reference = references.get(campaign.name, campaign.stations[0].id)
    others = [s.id for s in campaign.stations if s.id != reference]
    return experimental_floor(flying, reference, others[0] if others else None)


def _model_config(**values: Any) -> Any:
    """A ModelConfig from CLI options (None: the config's default)."""
    from windscope.models.config import ModelConfig

    return ModelConfig(**{k: v for k, v in values.items() if v is not None})


@app.command()
def train(
    warehouse: Annotated[str, typer.Option(help="warehouse path (with views)")],
    model: Annotated[str, typer.Option(help="gru | lstm | ann | gpr | constant_drag | polynomial")] = "gru",
    scope: Annotated[
        str | None, typer.Option(help="drag_airspeed | drag_windspeed | pure | hybrid (baselines: drag_airspeed)")
    ] = None,
    rpm: Annotated[bool, typer.Option("--rpm/--no-rpm", help="rotor speeds as inputs (else quasi-static drag)")] = True,
    rotations: Annotated[
        int | None, typer.Option(help="rotations of the training pool (default: as the views; else rebuilt in memory)")
    ] = None,
    cells: Annotated[
        int | None, typer.Option(help="reduction grid cells per axis (default: as the views; 0: no reduction)")
    ] = None,
    target: Annotated[str, typer.Option(help="station | convection | stations-weighted")] = "station",
    reference: Annotated[str | None, typer.Option(help="reference station id (default: the campaign's first)")] = None,
    epochs: Annotated[int | None, typer.Option(help="training epochs (thesis: 50)")] = None,
    batch: Annotated[int | None, typer.Option(help="mini-batch size (thesis: 30)")] = None,
    learning_rate: Annotated[float | None, typer.Option(help="Adam's initial learning rate (thesis: 1e-3)")] = None,
    seed: Annotated[int | None, typer.Option(help="seed of weights, batch order and GPR active set")] = None,
    threads: Annotated[int | None, typer.Option(help="torch CPU threads (fixed for reproducibility)")] = None,
    drag_area: Annotated[
        float | None, typer.Option(help="S C_D of constant_drag in m^2 (default 1; --fit-drag-area to fit it)")
    ] = None,
    fit_drag_area: Annotated[bool, typer.Option(help="constant_drag: fit S C_D on the training set")] = False,
    name: Annotated[str | None, typer.Option(help="model id (default: e.g. gru_hybrid_rpm)")] = None,
    out_dir: Annotated[Path | None, typer.Option("--out", help="model folder (default WAREHOUSE/models/<id>)")] = None,
    matrix: Annotated[bool, typer.Option(help="run the thesis comparison matrix instead of one model")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Train a wind observer on the views (or, with --matrix, the thesis' comparison); writes model folders.

    --rotations and --cells other than the materialised views' rebuild the training set in memory from the same
    flights (the stored views and the validation set stay as they are)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    if matrix:
        from windscope.models.matrix import run_matrix

        with console.status("comparison matrix") as status:
            result = run_matrix(warehouse, epochs=epochs, out=out_dir, progress=status.update)
        if as_json:
            _print_json(result)
        else:
            out.print(result["markdown"], highlight=False)
            out.print(f"comparison table: {result['paths']['markdown']}, {result['paths']['json']}", highlight=False)
        return
    from windscope.models.training import train_model

    kind_scope = scope or ("drag_airspeed" if model in ("constant_drag", "polynomial") else "hybrid")
    config = _model_config(
        kind=model,
        scope=kind_scope,
        rpm=rpm,
        rotations=rotations,
        cells=cells,
        target=target,
        reference=reference,
        epochs=epochs,
        batch=batch,
        learning_rate=learning_rate,
        seed=seed,
        threads=threads,
        name=name,
    )
    if model == "constant_drag":
        config = config.with_changes(drag_area=None if fit_drag_area else (drag_area or 1.0))
    columns = [
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("epoch {task.completed}/{task.total}"),
        TextColumn("{task.fields[loss]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    ]
    with Progress(*columns, console=console, transient=as_json) as bar:
        task = bar.add_task(f"training {config.id}", total=config.epochs, loss="")

        def on_epoch(record: Any) -> None:
            rmse = "-" if record.validation_rmse is None else f"{record.validation_rmse:.3f}"
            bar.update(task, completed=record.epoch, loss=f"loss {record.train_loss:.4f}  val RMSE {rmse} m/s")

        trained = train_model(
            warehouse, config, out=out_dir, on_epoch=on_epoch, on_stage=lambda s: bar.update(task, description=s)
        )
    summary = {
        "model": trained.id,
        "model_dir": str(trained.directory),
        "kind": config.kind,
        "scope": config.scope,
        "rpm": config.rpm,
        "target": config.target,
        "examples": trained.data.get("examples"),
        "training_set": trained.data.get("training_set"),
        **{k: trained.extra.get(k) for k in ("validation_rmse", "interrupted", "epochs_run", "seconds", "parameters")},
    }
    if as_json:
        _print_json(summary)
        return
    rmse = summary["validation_rmse"]
    stopped = " (interrupted: best epoch kept)" if summary["interrupted"] else ""
    out.print(
        f"trained {trained.id}{stopped}: validation RMSE {'-' if rmse is None else f'{rmse:.3f}'} m/s against the "
        f"reference on {summary['examples']['validation']:,} examples; model folder {trained.directory}",
        highlight=False,
    )
    out.print(f"next: windscope predict --warehouse {warehouse} --model {trained.directory}", highlight=False)


@app.command()
def predict(
    warehouse: Annotated[str, typer.Option(help="warehouse path (with views)")],
    model: Annotated[Path, typer.Option(help="model folder (from windscope train)")],
    campaign: Annotated[str | None, typer.Option(help="only this campaign's flights")] = None,
    flights: Annotated[list[str] | None, typer.Option(help="only these flights (flight or campaign/flight)")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Estimate the wind of ingested flights with a trained model into the warehouse's `predictions` table."""
    from windscope.models.predict import predict_flights

    with console.status("predicting") as status:
        summary = predict_flights(warehouse, model, campaign=campaign, flights=flights, progress=status.update)
    result = summary.to_dict()
    if as_json:
        _print_json(result)  # {"model", "flights", "rows", "splits", "table_version", "uncertainty"}
        return
    splits = ", ".join(f"{k} {v:,}" for k, v in result["splits"].items()) or "none"
    out.print(
        f"{result['model']}: {result['rows']:,} estimates of {len(result['flights'])} flights written to "
        f"predictions (rows per split: {splits}); uncertainty: {result['uncertainty']}",
        highlight=False,
    )


@app.command()
def models(
    warehouse: Annotated[str, typer.Option(help="warehouse path")],
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """List the trained models of a warehouse with their headline metrics."""
    from rich.table import Column

    from windscope.models.registry import list_models

    rows = list_models(warehouse)
    if as_json:
        _print_json(rows)
        return
    if not rows:
        out.print(f"no trained models in {warehouse}; train one with `windscope train --warehouse {warehouse}`")
        return

    def shown(value: Any) -> str:
        return "-" if value is None else f"{value:.3f}"

    # Model ids are copied into --model paths: never wrapped.
    table = Table(
        Column("model", no_wrap=True),
        "kind",
        "scope",
        "rpm",
        "target",
        "val RMSE",
        "test RMSE ref",
        "test RMSE truth",
        "files",
    )
    for r in rows:
        if r["files"] == "damaged":
            table.add_row(r["model"], *["-"] * 7, "[red]damaged[/red]")
            continue
        table.add_row(
            r["model"],
            str(r["kind"]),
            str(r["scope"]),
            "yes" if r["rpm"] else "no",
            str(r["target"]),
            shown(r["validation_rmse"]),
            shown(r["test_rmse_reference"]),
            shown(r["test_rmse_truth"]),
            r["files"] if r["files"] == "verified" else "[yellow]unverified[/yellow]",
        )
    out.print(table)
    out.print("RMSE in m/s; test figures appear once `windscope evaluate` wrote metrics.json", highlight=False)
    for r in rows:
        if r["files"] == "damaged":
            out.print(
                f"[red]damaged:[/red] {escape(r['path'])}: {escape(r['problem'])}; restore it from a backup or train "
                "it again",
                highlight=False,
                soft_wrap=True,
            )
    if any(r["files"] == "unverified" for r in rows):
        out.print(
            "unverified: no SHA256SUMS (written before model folders had checksums); `windscope evaluate` writes one",
            highlight=False,
        )


@app.command()
def identify(
    warehouse: Annotated[str, typer.Option(help="warehouse path (with views)")],
    flights: Annotated[
        list[str] | None, typer.Option(help="hover flight(s) for k (default: the calmest hover)")
    ] = None,
    campaign: Annotated[str | None, typer.Option(help="campaign (default: the only one)")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """System identification (thesis sec 3.4): thrust constant from a hover and S C_D, against campaign.toml."""
    from windscope.models.identification import identify as run_identify

    with console.status("identifying") as status:
        result = run_identify(warehouse, campaign=campaign, flights=flights, progress=status.update)
    document = result.to_dict()
    if as_json:
        _print_json(document)
        return
    k = result.thrust_constant
    if k is not None:
        against = "" if k.campaign_value is None else f"; campaign.toml {k.campaign_value:.4g}"
        sigmas = k.sigmas_from_campaign
        away = "" if sigmas is None else f" ({sigmas:+.1f} sigma)"
        out.print(
            f"thrust constant k = {k.value:.4g} +- {k.std:.2g} N s^2 per rotor from {', '.join(k.flights)}"
            f"{against}{away}",
            highlight=False,
        )
    area = result.drag_area
    if area is not None:
        out.print(
            f"S C_D = {area.value:.3f} +- {area.std:.3f} m^2 over {len(area.flights)} flights "
            "(constant-drag baseline default: 1 m^2; train it with --fit-drag-area)",
            highlight=False,
        )
    for warning in result.warnings:
        out.print(f"[yellow]warning:[/yellow] {warning}", highlight=False)


# The demo's observers: the thesis' best (hybrid GRU with rotor speeds, rotated and reduced as the views are) and
# the two physics baselines it is measured against.
_DEMO_MODELS = (("gru", "hybrid"), ("constant_drag", "drag_airspeed"), ("polynomial", "drag_airspeed"))


def _demo_models(
    warehouse: str, reports: Path, say: Any
) -> tuple[dict[str, dict[str, Any]], str | None, dict[str, float]]:
    """Train and evaluate the demo's observers; returns their metrics by id, the first one's report, timings."""
    from windscope.models.config import ModelConfig
    from windscope.models.evaluate import evaluate as run_evaluate
    from windscope.models.training import train_model

    models: dict[str, dict[str, Any]] = {}
    first_report: str | None = None
    timings = {"train_s": 0.0, "evaluate_s": 0.0}
    for kind, scope in _DEMO_MODELS:
        config = ModelConfig(kind=kind, scope=scope)

        def stage(text: str, name: str = config.id) -> None:
            say(f"{name}: {text}")

        started = time.perf_counter()
        trained = train_model(warehouse, config, on_stage=stage)
        timings["train_s"] += time.perf_counter() - started
        started = time.perf_counter()
        assert trained.directory is not None  # train_model saved it
        summary = run_evaluate(warehouse, trained.directory, report_dir=reports / config.id, progress=say)
        timings["evaluate_s"] += time.perf_counter() - started
        models[config.id] = summary.metrics
        first_report = first_report or summary.report
    return models, first_report, timings


@app.command()
def demo(
    out_dir: Annotated[Path, typer.Option("--out", help="folder for the campaign and its products")] = Path("demo-out"),
    quick: Annotated[bool, typer.Option(help="the three-flight quick campaign")] = False,
    seed: Annotated[int, typer.Option(help="simulation seed")] = 1,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """The main path on the embedded default: simulate, ingest and sync, feature views, train and evaluate the
    hybrid GRU and the physics baselines (reports), verify, export a dataset."""
    from windscope.replay import replay_held_out_flight
    from windscope.schemas.manifest import load_campaign
    from windscope.sim.campaign import simulate_campaign
    from windscope.sim.config import load_config
    from windscope.store.check import check as run_check
    from windscope.store.export import export as run_export
    from windscope.store.ingest import ingest as run_ingest
    from windscope.views import materialise_views

    campaign_dir = out_dir / "campaign"
    warehouse = str(out_dir / "warehouse")
    timings: dict[str, float] = {}
    with console.status("simulating") as status:
        started = time.perf_counter()
        if not (campaign_dir / "campaign.toml").exists():
            simulate_campaign(campaign_dir, load_config(None, quick=quick, seed=seed), progress=status.update)
        timings["simulate_s"] = time.perf_counter() - started
        started = time.perf_counter()
        summary = run_ingest([campaign_dir], warehouse, progress=status.update)
        timings["ingest_and_sync_s"] = time.perf_counter() - started
        started = time.perf_counter()
        views_summary = materialise_views(
            warehouse,
            histogram_dir=out_dir / "histograms",
            truth_dirs={load_campaign(campaign_dir).name: campaign_dir},
            progress=status.update,
        )
        timings["views_s"] = time.perf_counter() - started
        floor = _campaign_floor(warehouse, load_campaign(campaign_dir), views_summary.to_dict()["reference"])
        models, report, model_timings = _demo_models(warehouse, out_dir / "reports", status.update)
        timings |= model_timings
        status.update("replay")
        started = time.perf_counter()
        replayed = replay_held_out_flight(warehouse, load_campaign(campaign_dir).name, out_dir / "replay")
        timings["replay_s"] = time.perf_counter() - started
        status.update("verifying")
        verdict = run_check(warehouse)
        status.update("exporting")
        exported = run_export(warehouse, out_dir / "dataset", overwrite=True)  # the demo's own earlier export
    result = {
        "campaign": str(campaign_dir),
        "warehouse": warehouse,
        "dataset": str(exported.out),
        "flights_ingested": len(summary.flights_ingested),
        "flights_already_stored": len(summary.flights_skipped),
        "rows": summary.rows,
        "views": views_summary.to_dict(),
        "floor": floor,
        "models": models,
        "report": report,
        "replay": replayed.saved,
        "check_ok": verdict.ok,
        "seconds": {k: round(v, 1) for k, v in timings.items()},
    }
    if as_json:
        _print_json(result)
    else:
        out.print(
            f"campaign {campaign_dir}: {result['flights_ingested']} flights ingested "
            f"({result['flights_already_stored']} already stored) into {warehouse}; check "
            f"{'ok' if verdict.ok else 'FAILED'}; dataset in {exported.out}"
        )
        _print_scores(models, floor)
        out.print(f"report: {report}", highlight=False)
        out.print(f"next: windscope models --warehouse {warehouse}   (or: windscope catalog --warehouse {warehouse})")
        out.print(
            f"replay of {replayed.flights[0]}: rerun {replayed.saved}   (or: windscope replay --warehouse {warehouse} "
            f"--flight {replayed.flights[0].split('/', 1)[1]} --spawn)",
            highlight=False,
            soft_wrap=True,
        )
    if not verdict.ok:
        raise typer.Exit(1)


@app.command()
def replay(
    warehouse: Annotated[str, typer.Option(help="warehouse path or URL (with views)")],
    flight: Annotated[
        list[str] | None, typer.Option("--flight", "--flights", help="flight id; several overlay on flight time")
    ] = None,
    more_flights: Annotated[
        list[str] | None, typer.Argument(help="further flight ids to overlay (so that `--flights A B` works)")
    ] = None,
    campaign: Annotated[
        str | None, typer.Option(help="campaign of the flights (needed if an id is in several)")
    ] = None,
    model: Annotated[
        list[Path] | None, typer.Option(help="model folder whose predicted wind to show; repeat to compare models")
    ] = None,
    save: Annotated[Path | None, typer.Option(help="write the replay to this .rrd file")] = None,
    spawn: Annotated[bool, typer.Option(help="open the rerun viewer and stream into it")] = False,
    serve_web: Annotated[bool, typer.Option(help="serve a web viewer (until Ctrl-C)")] = False,
    mcap: Annotated[Path | None, typer.Option(help="also write the flight as MCAP with Foxglove schemas")] = None,
    serve: Annotated[
        bool, typer.Option(help="campaign browser: one .rrd per flight of --campaign, served by `rerun server`")
    ] = False,
    out_dir: Annotated[Path | None, typer.Option("--out", help="folder for the campaign browser's .rrd files")] = None,
    port: Annotated[int, typer.Option(help="port of the campaign browser's server (loopback only)")] = 51234,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Replay flights in rerun: 3D pose and wind arrows, wind, drag, rotor, attitude and speed plots, map, histogram."""
    import signal

    from windscope.errors import WarehouseError
    from windscope.replay import load_flight, model_id, serve_campaign, stop_server, write_campaign, write_mcap
    from windscope.replay import replay as run_replay

    models = [model_id(folder) for folder in model or []]
    flights = [*(flight or []), *(more_flights or [])]
    if serve:
        if campaign is None:
            raise WarehouseError("replay --serve: give the campaign to browse with --campaign C")
        folder = out_dir or Path(f"replay-{campaign}")
        with console.status(f"writing one .rrd per flight of {campaign} into {folder}"):
            written = write_campaign(warehouse, campaign, folder, models=models)
        process, url = serve_campaign(written.folder, campaign, port=port)
        result: dict[str, Any] = {"campaign": campaign, "folder": str(folder), "files": len(written.files), "url": url}
        if as_json:
            _print_json(result)
        else:
            out.print(f"{len(written.files)} flights of {campaign} in {folder}; serving them as dataset {campaign}")
            out.print(f"open: rerun {url}   (Ctrl-C stops the server)", highlight=False, soft_wrap=True)
        # SIGTERM (a service manager, `kill`) stops the server as Ctrl-C does.
        signal.signal(signal.SIGTERM, signal.default_int_handler)
        try:
            process.wait()
        except KeyboardInterrupt:
            pass
        finally:
            stop_server(process)
        return
    if not flights:
        raise WarehouseError(
            f"{warehouse}: give the flight to replay with --flight ID (`windscope catalog` lists them)"
        )
    summary = None
    if save is not None or spawn or serve_web:
        with console.status("replaying"):
            summary = run_replay(
                warehouse, flights, campaign=campaign, models=models, save=save, spawn=spawn, serve_web=serve_web
            )
    elif mcap is None:
        raise WarehouseError("replay: give --save FILE.rrd, --spawn, --serve-web or --mcap FILE")
    exported = None
    if mcap is not None:
        if len(flights) != 1:
            raise WarehouseError("replay --mcap: exports one flight; give a single --flight")
        exported = write_mcap(load_flight(warehouse, flights[0], campaign=campaign, models=models), mcap)
    result = {
        **(summary.to_dict() if summary else {}),
        "mcap": None if exported is None else {"path": exported.path, "channels": exported.channels},
    }
    if as_json:
        _print_json(result)
    else:
        if summary is not None:
            where = f"into {summary.saved}" if summary.saved else "to the viewer"
            out.print(
                f"replayed {', '.join(summary.flights)} ({summary.rows:,} rows) {where} in {summary.seconds:.1f} s"
            )
            for flight_id, missing in summary.missing.items():
                for item in missing:
                    out.print(f"[yellow]missing[/yellow] ({flight_id}): {item}", highlight=False)
            if summary.saved:
                out.print(f"open it: rerun {summary.saved}", highlight=False, soft_wrap=True)
        if exported is not None:
            out.print(
                f"MCAP: {exported.path} ({exported.messages:,} messages; Foxglove opens it)",
                highlight=False,
                soft_wrap=True,
            )
    if serve_web and summary is not None:
        console.print(f"web viewer: {summary.web_viewer}   (Ctrl-C stops it)", highlight=False, soft_wrap=True)
        try:
            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            pass


# Errors raised by the system or by the libraries that read tables, archives and raw bytes when an input is damaged
# or is not what it should be: (module, class name), looked up only in modules the command has already imported.
_INPUT_ERRORS = (
    ("pyarrow.lib", "ArrowException"),
    ("deltalake.exceptions", "DeltaError"),
    ("polars.exceptions", "PolarsError"),
    ("mcap.exceptions", "McapError"),
    ("mcap.stream_reader", "CRCValidationError"),
    ("google.protobuf.message", "DecodeError"),
    ("json", "JSONDecodeError"),
    ("struct", "error"),
)
_ADVICE_BY_ERRNO = {
    errno.ENOENT: "check the path",
    errno.EACCES: "check the file's permissions",
    errno.EPERM: "check the file's permissions",
    errno.ENOSPC: "free disk space and run the command again",
    errno.EROFS: "choose a writable folder",
}
_MESSAGE_LIMIT = 240


def _flat(text: str, limit: int | None = None) -> str:
    """One line (control characters become spaces), cut to ``limit`` characters when given."""
    line = " ".join("".join(c if c.isprintable() else " " for c in text).split())
    return line if limit is None or len(line) <= limit else line[: limit - 3] + "..."


def _option(argv: list[str], name: str) -> str | None:
    """The value of ``--name VALUE`` or ``--name=VALUE`` on the command line."""
    for index, word in enumerate(argv):
        if word == name and index + 1 < len(argv):
            return argv[index + 1]
        if word.startswith(name + "="):
            return word.split("=", 1)[1]
    return None


def _is_input_error(err: BaseException) -> bool:
    if isinstance(err, (OSError, EOFError, UnicodeError)):
        return True
    for module_name, class_name in _INPUT_ERRORS:
        kind = getattr(sys.modules.get(module_name), class_name, None)
        if isinstance(kind, type) and isinstance(err, kind):
            return True
    return False


def _input_error_line(err: BaseException, argv: list[str]) -> str:
    """``<what>, <where>, <what to do>`` for an error of the system or a library on a damaged or missing input."""
    warehouse = _option(argv, "--warehouse")
    if isinstance(err, OSError) and err.strerror:
        what = err.strerror
    else:  # a library's message can be long: it is cut, the place and the advice never are
        what = _flat(f"damaged or unexpected input ({type(err).__name__}: {err})", _MESSAGE_LIMIT)
    filename, second = getattr(err, "filename", None), getattr(err, "filename2", None)
    if filename is not None:
        where = f"in {filename}" + (f" -> {second}" if second is not None else "")
    elif warehouse is not None:
        where = f"in the warehouse {warehouse}"
    else:
        where = "in the files given to `windscope " + (argv[0] if argv else "") + "`"
    advice = _ADVICE_BY_ERRNO.get(getattr(err, "errno", None) or -1)
    if advice is None and warehouse is not None:
        advice = f"run `windscope check --warehouse {warehouse}` to find the damaged file, then re-ingest its flight"
    elif advice is None:
        advice = "check that the inputs are complete and of the expected kind"
    return _flat(f"{what}, {where}, {advice}")


def _print_error(line: str) -> None:
    console.print(f"[red]error:[/red] {escape(line)}", highlight=False, soft_wrap=True)


def main() -> None:
    """Console entry point: run the app; a windscope error, an OSError, or a library's error on a damaged or
    mismatched input becomes one line on stderr (``error: <what>, <where>, <what to do>``) and exit code 1."""
    argv = sys.argv[1:]
    try:
        # Outside standalone mode click returns the code of a `typer.Exit` instead of exiting with it.
        code = app(standalone_mode=False)
    except WindscopeError as err:
        _print_error(_flat(str(err)))
        raise SystemExit(1) from None
    except (typer.Exit, typer.Abort) as err:
        raise SystemExit(getattr(err, "exit_code", 1)) from None
    except typer.TyperException as err:  # usage errors: typer's own message, as in standalone mode
        show = getattr(err, "show", None)
        if callable(show):
            show()
        else:
            console.print(f"[red]error:[/red] {err}", highlight=False)
        raise SystemExit(getattr(err, "exit_code", 2)) from None
    except Exception as err:
        if not _is_input_error(err):
            raise  # a defect of windscope itself: the traceback is what a bug report needs
        _print_error(_input_error_line(err, argv))
        raise SystemExit(1) from None
    if isinstance(code, int) and code != 0:
        raise SystemExit(code)
