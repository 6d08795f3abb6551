"""Replays: flights of a warehouse into a rerun recording (.rrd file, spawned viewer or web viewer), and the campaign
browser (one .rrd per flight in a folder, served by rerun's own catalog server).

``windscope replay --warehouse WH --flight ID`` is :func:`replay`; ``--campaign C --serve`` is
:func:`write_campaign` then :func:`serve_campaign`.
"""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from windscope.errors import WarehouseError
from windscope.replay.blueprint import replay_blueprint
from windscope.replay.data import FlightData, load_flight
from windscope.replay.log import log_flight
from windscope.replay.paths import EntityPaths
from windscope.store.catalog import committed_flights, open_warehouse

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

__all__ = [
    "APPLICATION_ID",
    "CampaignFolder",
    "ReplaySummary",
    "blueprint_for",
    "models_with_predictions",
    "record_flights",
    "replay",
    "replay_held_out_flight",
    "serve_campaign",
    "stop_server",
    "write_campaign",
]

APPLICATION_ID = "windscope"
SERVER_PORT = 51234
WEB_PORT = 9090  # rerun's own default for its web viewer
_SERVER_START_S = 30.0
_SERVER_STOP_S = 10.0
_METRES_PER_DEGREE = 111_320.0
_EQUATOR_M_PER_PX_AT_ZOOM0 = 156_543.03  # web-Mercator tiles of 256 px
_MAP_SPAN_PX = 150
_MAP_MIN_EXTENT_M = 20.0


@dataclass(frozen=True)
class ReplaySummary:
    """What a replay logged and where it went."""

    flights: tuple[str, ...]
    rows: int
    missing: dict[str, tuple[str, ...]]
    saved: str | None
    seconds: float
    web_viewer: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (``windscope replay --json``)."""
        return {
            "flights": list(self.flights),
            "rows": self.rows,
            "missing": {k: list(v) for k, v in self.missing.items()},
            "saved": self.saved,
            "web_viewer": self.web_viewer,
            "seconds": round(self.seconds, 3),
        }


def _recording_id(flights: Sequence[FlightData]) -> str:
    return "+".join(f.flight for f in flights)


def record_flights(rec: rr.RecordingStream, flights: Sequence[FlightData]) -> int:
    """Log flights into a recording (one: the contract's entity paths; several: overlaid, each under its id).

    Returns:
        Time-indexed rows sent.
    """
    if len(flights) == 1:
        return log_flight(rec, flights[0], EntityPaths())
    return sum(log_flight(rec, f, EntityPaths(f.flight)) for f in flights)


def blueprint_for(flights: Sequence[FlightData]) -> rrb.Blueprint:
    """The blueprint of a replay of these flights; the notes tab opens first when no flight has any wind to show."""
    paths = [EntityPaths()] if len(flights) == 1 else [EntityPaths(f.flight) for f in flights]
    no_wind = not any(f.winds_at_drone or any(len(s.wind) for s in f.stations) for f in flights)
    duration_s = max(f.duration_ns for f in flights) / 1e9
    return replay_blueprint(paths, duration_s, map_zoom=_map_zoom(flights), notes_first=no_wind)


def _map_zoom(flights: Sequence[FlightData]) -> float | None:
    """The web-map zoom at which the widest track spans about :data:`_MAP_SPAN_PX` pixels."""
    tracks = [f.track.values for f in flights if len(f.track)]
    if not tracks:
        return None
    lat_lon = np.concatenate(tracks)
    lat = float(np.mean(lat_lon[:, 0]))
    north_m = np.ptp(lat_lon[:, 0]) * _METRES_PER_DEGREE
    east_m = np.ptp(lat_lon[:, 1]) * _METRES_PER_DEGREE * np.cos(np.deg2rad(lat))
    extent_m = max(float(north_m), float(east_m), _MAP_MIN_EXTENT_M)
    return float(np.log2(_EQUATOR_M_PER_PX_AT_ZOOM0 * np.cos(np.deg2rad(lat)) * _MAP_SPAN_PX / extent_m))


def replay(
    warehouse: str,
    flights: Sequence[str],
    *,
    campaign: str | None = None,
    models: Sequence[str] = (),
    save: str | Path | None = None,
    spawn: bool = False,
    serve_web: bool = False,
) -> ReplaySummary:
    """Replay flights of a warehouse in rerun: to an .rrd file (``save``), a spawned viewer or a web viewer.

    Args:
        warehouse: the warehouse.
        flights: one flight id, or several to overlay on a common ``flight_time`` axis.
        campaign: the flights' campaign when a flight id is in several.
        models: model ids whose predicted wind to show (their predictions must exist for each flight).
        save: write this .rrd file (written whole, then moved into place).
        spawn: open a native viewer and stream into it.
        serve_web: serve the recording over gRPC with a web viewer (returns at once; the caller keeps the process).

    Raises:
        WarehouseError: no flight given, a flight or model unknown, no views yet.
    """
    import rerun as rr

    if not flights:
        raise WarehouseError(f"{warehouse}: no flight to replay; give --flight ID (`windscope catalog` lists them)")
    if sum((save is not None, spawn, serve_web)) != 1:
        raise WarehouseError("replay: give exactly one of --save FILE.rrd, --spawn or --serve-web")
    started = time.perf_counter()
    data = [load_flight(warehouse, f, campaign=campaign, models=models) for f in flights]
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=_recording_id(data))
    blueprint = blueprint_for(data)
    partial = None
    if save is not None:
        target = Path(save)
        target.parent.mkdir(parents=True, exist_ok=True)
        partial = target.with_name(target.name + ".partial")
        rec.save(partial, default_blueprint=blueprint)
    elif spawn:
        rec.spawn(default_blueprint=blueprint)
    else:
        rr.serve_web_viewer(web_port=WEB_PORT, connect_to=rec.serve_grpc(default_blueprint=blueprint))
    rows = record_flights(rec, data)
    rec.flush()
    if save is not None and partial is not None:
        rec.disconnect()  # closes the file sink: its footer is written
        partial.replace(save)
    return ReplaySummary(
        flights=tuple(f"{d.campaign}/{d.flight}" for d in data),
        rows=rows,
        missing={d.flight: d.missing for d in data},
        saved=None if save is None else str(save),
        seconds=time.perf_counter() - started,
        web_viewer=f"http://localhost:{WEB_PORT}" if serve_web else None,
    )


def models_with_predictions(warehouse: str, campaign: str, flight: str) -> list[str]:
    """The ids of the models that have predictions for a flight (sorted); none when nothing was predicted."""
    from windscope.store.predictions import read_predictions

    return sorted(set(read_predictions(warehouse, campaign, flight)["model"].to_pylist()))


def replay_held_out_flight(warehouse: str, campaign: str, folder: str | Path) -> ReplaySummary:
    """Replay the held-out test flight with the most models predicted for it (else the campaign's first flight).

    The demo's replay step: ``FOLDER/<flight>.rrd``, with every model that has predictions for that flight.

    Raises:
        WarehouseError: the campaign has no flights here.
    """
    from windscope.store.catalog import campaign_facts

    wh = open_warehouse(warehouse)
    stored = sorted(f for c, f in committed_flights(wh) if c == campaign)
    if not stored:
        raise WarehouseError(f"{wh.uri}: no flights of campaign {campaign!r} to replay")
    candidates = [f for f in campaign_facts(wh, campaign).test_flights if f in stored] or stored[:1]
    predicted = {f: models_with_predictions(warehouse, campaign, f) for f in candidates}
    flight = max(candidates, key=lambda f: len(predicted[f]))  # the first of the best, in campaign order
    return replay(warehouse, [flight], campaign=campaign, models=predicted[flight], save=Path(folder) / f"{flight}.rrd")


@dataclass(frozen=True)
class CampaignFolder:
    """One campaign written as one .rrd per flight (the same blueprint in each)."""

    campaign: str
    folder: Path
    files: tuple[Path, ...]
    rows: int


def write_campaign(warehouse: str, campaign: str, folder: str | Path, *, models: Sequence[str] = ()) -> CampaignFolder:
    """Write every flight of a campaign as ``FOLDER/<flight>.rrd`` (recording id = flight id).

    Raises:
        WarehouseError: the campaign has no flights here, or a flight cannot be replayed.
    """
    wh = open_warehouse(warehouse)
    flights = sorted(f for c, f in committed_flights(wh) if c == campaign)
    if not flights:
        campaigns = ", ".join(sorted({c for c, _ in committed_flights(wh)})) or "none"
        raise WarehouseError(f"{wh.uri}: no campaign {campaign!r} here; campaigns: {campaigns}")
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    files, rows = [], 0
    for flight in flights:
        summary = replay(warehouse, [flight], campaign=campaign, models=models, save=out / f"{flight}.rrd")
        files.append(out / f"{flight}.rrd")
        rows += summary.rows
    return CampaignFolder(campaign, out, tuple(files), rows)


def _rerun_command() -> list[str]:
    """The ``rerun`` executable installed beside this Python (the SDK's own CLI), else ``python -m rerun``."""
    beside = Path(sys.executable).with_name("rerun")
    found = str(beside) if beside.is_file() else shutil.which("rerun")
    return [found] if found else [sys.executable, "-m", "rerun"]


def serve_campaign(
    folder: str | Path, campaign: str, *, host: str = "127.0.0.1", port: int = SERVER_PORT
) -> tuple[subprocess.Popen[bytes], str]:
    """Start ``rerun server -d CAMPAIGN=FOLDER`` and wait until it accepts connections.

    Returns:
        The server process (stop it with :func:`stop_server`) and the catalog URL to open (``rerun URL``).

    Raises:
        WarehouseError: the port is taken, or the server exited or did not answer within 30 s (the message carries
            its output).
    """
    import socket
    import tempfile

    # Another program on the port would answer the readiness probe below while the server itself failed to bind.
    with socket.socket() as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as servers bind: past connections do not count
        try:
            probe.bind((host, port))
        except OSError as err:
            raise WarehouseError(
                f"{host}:{port}: the port is taken ({err.strerror}); choose another with --port"
            ) from None
    command = [*_rerun_command(), "server", "--host", host, "--port", str(port), "-d", f"{campaign}={folder}"]
    # The server logs every request: its output goes to an unnamed file (a pipe nobody reads would fill and stall
    # it). Leaving the block closes this process's handle only; the server keeps its own.
    with tempfile.TemporaryFile() as log:
        # A session of its own: `rerun` is a wrapper that runs the server binary as its child, and stop_server ends
        # both through the group (ending the wrapper alone would leave the binary serving).
        process = subprocess.Popen(
            command, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True
        )
        deadline = time.monotonic() + _SERVER_START_S
        while time.monotonic() < deadline:
            if process.poll() is not None:
                stop_server(process)
                log.seek(0)
                output = log.read().decode("utf-8", "replace")
                raise WarehouseError(
                    f"{folder}: `{' '.join(command)}` exited with code {process.returncode}: {output.strip()[-400:]}; "
                    "is the port in use? choose another with --port"
                )
            try:
                with socket.create_connection((host, port), timeout=0.5):
                    return process, f"rerun+http://{host}:{port}"
            except OSError:
                time.sleep(0.1)
        stop_server(process)
    raise WarehouseError(f"{folder}: the rerun server did not answer on {host}:{port} within {_SERVER_START_S:.0f} s")


def stop_server(process: subprocess.Popen[bytes], timeout_s: float = _SERVER_STOP_S) -> None:
    """Stop a server started by :func:`serve_campaign`: SIGTERM to its process group, SIGKILL after ``timeout_s``."""
    import os
    import signal

    def group_alive() -> bool:
        process.poll()  # reaps the wrapper once it exits: a zombie would still count as a member of the group
        try:
            os.killpg(process.pid, 0)
        except ProcessLookupError:
            return False
        return True

    def signal_group(sig: signal.Signals) -> None:
        with contextlib.suppress(ProcessLookupError):  # it may end between the check and the signal
            os.killpg(process.pid, sig)

    deadline = time.monotonic() + timeout_s
    if group_alive():
        signal_group(signal.SIGTERM)
    while group_alive():
        if time.monotonic() > deadline:
            signal_group(signal.SIGKILL)
            deadline = float("inf")
        time.sleep(0.1)
    process.wait()
