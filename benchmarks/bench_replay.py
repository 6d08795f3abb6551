"""Replay of a 10-minute flight with every stream: read from the warehouse and logged to an .rrd, against bare
rerun ``send_columns`` of comparable columns, side by side in the same run.

Target (issue 14): the replay (warehouse reads, every signal, blueprint, .rrd written) under 1.5 s; bare
``send_columns`` of comparable columns takes about 0.5 s on this machine.

Input: one simulated flight, 10 minutes airborne (``--quick``: 1 minute), circle pattern, both anemometer stations,
RPM logger, the thesis' sensor rates; ingested, viewed with its truth, and a constant-drag estimate (eq 4.1, from
the features view) written to the ``predictions`` table as one model, so the replay shows every source. None of
that is timed.

Bare baseline: the same flight's series loaded once (not timed), then one ``rr.send_columns`` of ``Scalars`` per
entity the replay sends, with the same rows and widths and the same two timelines, into an .rrd file; no warehouse
reads, no blueprint, no static entities.

Usage: ``.venv/bin/python benchmarks/bench_replay.py [--quick] [--repeats N]``. Appends a dated section to
``benchmarks/RESULTS.md`` (``--json FILE``: hands it to ``run.py``).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from common import Timing, judged, load_average, parse_arguments, publish

from windscope.replay import FlightData, load_flight, replay
from windscope.schemas.manifest import load_campaign
from windscope.sim.campaign import simulate_campaign
from windscope.sim.config import FlightSpec, SimConfig, quick_config
from windscope.store.catalog import open_warehouse
from windscope.store.ingest import ingest
from windscope.store.predictions import write_predictions
from windscope.store.tables import open_table
from windscope.views import materialise_views

TARGET_S = 1.5
FLIGHT = "2022-01-28_f1"
MODEL = "constant_drag_view"


def flight_campaign(minutes: float) -> SimConfig:
    """The quick campaign's settings with one circle flight of ``minutes`` airborne on a day with both stations."""
    flight = FlightSpec(
        FLIGHT, "2022-01-28", "20:00:00", "circle", minutes * 60.0, 4.0, 90.0, speed_mps=3.0, radius_m=8.0
    )
    return dataclasses.replace(quick_config(seed=1), campaign="replay-bench", flights=(flight,), test_flights=())


def constant_drag_predictions(warehouse: str, campaign: str) -> pa.Table:
    """The features view's constant-drag wind (S C_D = 1 m^2) of the flight as predictions rows of one model."""
    wh = open_warehouse(warehouse)
    where = (pc.field("campaign") == campaign) & (pc.field("flight") == FLIGHT)
    features = open_table(wh, "features")
    assert features is not None
    rows = features.to_pyarrow_dataset().to_table(columns=["utc_ns", "wind_cd_e", "wind_cd_n"], filter=where)
    rows = rows.filter(pc.is_valid(rows["wind_cd_e"]))
    n = rows.num_rows
    return pa.table(
        {
            "campaign": [campaign] * n,
            "flight": [FLIGHT] * n,
            "model": [MODEL] * n,
            "utc_ns": rows["utc_ns"],
            "wind_e": rows["wind_cd_e"],
            "wind_n": rows["wind_cd_n"],
            "split": ["none"] * n,
        }
    )


def comparable_sends(data: FlightData) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(entity, utc_ns, values) of every time-indexed send of the replay, with the replay's rows and widths."""
    sends = [("world/drone", data.position.utc_ns, data.position.values)]
    sends.append(("world/drone/body", data.attitude.utc_ns, np.zeros((len(data.attitude), 4))))
    for station in data.stations:
        if len(station.wind):
            sends.append((f"world/stations/{station.id}/wind", station.wind.utc_ns, station.wind.values))
    for source, wind in data.winds_at_drone.items():
        sends.append((f"world/drone/wind/{source}", wind.utc_ns, wind.values))
    sources = [(s.id, s.wind) for s in data.stations if len(s.wind)] + list(data.winds_at_drone.items())
    for source, wind in sources:
        for plot in ("east", "north", "speed", "direction"):
            sends.append((f"plots/wind/{plot}/{source}", wind.utc_ns, wind.values[:, :1]))
    for entity, series in (
        ("plots/drag/global", data.drag_global),
        ("plots/drag/body", data.drag_body),
        ("plots/rotors", data.rotors),
        ("plots/attitude", data.attitude),
        ("plots/ground_speed", data.ground_speed),
        ("map/drone", data.track),
    ):
        sends.append((entity, series.utc_ns, series.values))
    return sends


def bare_send_columns(sends: list[tuple[str, np.ndarray, np.ndarray]], start_ns: int, path: Path) -> int:
    """One ``Scalars`` send_columns per entity into an .rrd; returns the rows sent."""
    import rerun as rr

    rec = rr.RecordingStream("windscope-bench", recording_id="bare")
    rec.save(path)
    for entity, utc_ns, values in sends:
        times = [
            rr.TimeColumn("utc", timestamp=utc_ns.view("datetime64[ns]")),
            rr.TimeColumn("flight_time", duration=(utc_ns - start_ns).view("timedelta64[ns]")),
        ]
        rr.send_columns(entity, indexes=times, columns=rr.Scalars.columns(scalars=values), recording=rec)
    rec.flush()
    rec.disconnect()
    return sum(len(t) for _, t, _ in sends)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    args = parse_arguments(parser, repeats=5, quick_repeats=1)
    minutes = 1.0 if args.quick else 10.0
    with tempfile.TemporaryDirectory() as scratch_name:
        scratch = Path(scratch_name)
        campaign_dir = scratch / "campaign"
        print(f"simulating one {minutes:g}-minute flight, ingesting, views with truth, one model's predictions...")
        simulate_campaign(campaign_dir, flight_campaign(minutes))
        campaign = load_campaign(campaign_dir).name
        warehouse = str(scratch / "warehouse")
        ingest([campaign_dir], warehouse)
        materialise_views(warehouse, truth_dirs={campaign: campaign_dir})
        write_predictions(warehouse, constant_drag_predictions(warehouse, campaign))
        # One untimed replay first: rerun's and pyarrow's one-time set-up (thread pools, kernels) is not the replay's.
        replay(warehouse, [FLIGHT], models=[MODEL], save=scratch / "warm.rrd")
        data = load_flight(warehouse, FLIGHT, models=[MODEL])
        sends = comparable_sends(data)
        load_at_start = load_average()
        replays, bares, loads = [], [], []
        for repeat in range(args.repeats):
            started = time.perf_counter()
            load_flight(warehouse, FLIGHT, models=[MODEL])
            loads.append(time.perf_counter() - started)
            started = time.perf_counter()
            summary = replay(warehouse, [FLIGHT], models=[MODEL], save=scratch / f"replay{repeat}.rrd")
            replays.append(time.perf_counter() - started)
            started = time.perf_counter()
            bare_rows = bare_send_columns(sends, data.start_utc_ns, scratch / f"bare{repeat}.rrd")
            bares.append(time.perf_counter() - started)
            print(f"run {repeat + 1}: replay {replays[-1]:.3f} s, bare send_columns {bares[-1]:.3f} s")
        replay_size = (scratch / "replay0.rrd").stat().st_size
        bare_size = (scratch / "bare0.rrd").stat().st_size
    replay_t, bare_t, load_t = Timing(tuple(replays)), Timing(tuple(bares)), Timing(tuple(loads))
    quick = args.quick
    name = f"{minutes:g}-minute flight"
    figures = [
        judged(f"replay of a {name}, warehouse to .rrd", replay_t.median, "s", op="<", target=TARGET_S, quick=quick),
        judged(f"bare send_columns of comparable columns ({name})", bare_t.median, "s"),
        judged(f"replay over bare send_columns ({name})", replay_t.median / bare_t.median, "x"),
        judged(f"warehouse reads of the replay ({name})", load_t.median, "s"),
    ]
    details = "\n".join(
        [
            f"- Input: flight {FLIGHT}, {minutes:g} min airborne ({data.duration_ns / 1e9:.0f} s logged), stations "
            f"{', '.join(s.id for s in data.stations)}, sources at the drone {', '.join(data.winds_at_drone)}; "
            f"{summary.rows:,} time-indexed rows in {len(sends)} entities (plus static ones), "
            f".rrd {replay_size / 1e6:.1f} MB.",
            f"- Replay (`windscope.replay.replay(..., save=FILE)`: warehouse reads, every signal, blueprint, file "
            f"written and closed): {replay_t.spread()}.",
            f"- Of which warehouse reads (`load_flight`, timed apart): {load_t.spread()}.",
            f"- Bare: one `rr.send_columns` of `Scalars` per entity, {bare_rows:,} rows, same widths and two "
            f"timelines, into an .rrd ({bare_size / 1e6:.1f} MB), arrays prepared before timing: {bare_t.spread()}.",
            "- Replay and bare alternate within each run, so both see the same load.",
            f"- Command: `.venv/bin/python benchmarks/bench_replay.py{' --quick' if quick else ''}`.",
        ]
    )
    if quick:
        details += "\n- --quick: the target is for a 10-minute flight and is not judged on this input."
    publish(args, "Replay", figures, details, load_at_start)


if __name__ == "__main__":
    main()
