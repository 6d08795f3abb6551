"""The ``windscope`` command: thin wrappers over the package's functions.

Every command has ``--help``; long work shows progress; ``--json`` prints machine-readable results.
A :class:`~windscope.errors.WindscopeError` becomes one line on stderr and exit code 1, never a traceback.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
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
    as_json: Annotated[bool, typer.Option("--json", help="print a JSON summary")] = False,
) -> None:
    """Fly a simulated campaign and write its native raw logs, campaign.toml and truth/."""
    from windscope.sim.campaign import simulate_campaign
    from windscope.sim.config import load_config

    cfg = load_config(config, quick=quick, seed=seed)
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
def demo(
    out_dir: Annotated[Path, typer.Option("--out", help="folder for the campaign and its products")] = Path("demo-out"),
    quick: Annotated[bool, typer.Option(help="the three-flight quick campaign")] = False,
    seed: Annotated[int, typer.Option(help="simulation seed")] = 1,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Run every stage that exists on the embedded default: simulate a campaign, then describe its files."""
    from windscope.ingest.summary import summarize
    from windscope.schemas.manifest import load_campaign
    from windscope.sim.campaign import simulate_campaign
    from windscope.sim.config import load_config

    campaign_dir = out_dir / "campaign"
    if not (campaign_dir / "campaign.toml").exists():
        with console.status("simulating") as status:
            simulate_campaign(campaign_dir, load_config(None, quick=quick, seed=seed), progress=status.update)
    campaign = load_campaign(campaign_dir)
    files: dict[str, Any] = {}
    table = Table("flight", "device", "format", "rows", "dropped")
    for flight in campaign.flights:
        for device, path in flight.files.items():
            summary = summarize(path)
            rows = sum(s["rows"] for s in summary["streams"].values())
            dropped = sum(summary["report"]["dropped"].values())
            files[str(path)] = {"flight": flight.id, "device": device, "format": summary["format"], "rows": rows}
            table.add_row(flight.id, device, summary["format"], f"{rows:,}", str(dropped))
    result = {"campaign": str(campaign_dir), "flights": len(campaign.flights), "files": files}
    if as_json:
        _print_json(result)
    else:
        out.print(table)
        out.print(f"campaign {campaign.name}: {len(campaign.flights)} flights under {campaign_dir}")


def main() -> None:
    """Console entry point: run the app and turn windscope errors into one line and exit code 1."""
    try:
        app(standalone_mode=False)
    except WindscopeError as err:
        console.print(f"[red]error:[/red] {err}", highlight=False, soft_wrap=True)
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
