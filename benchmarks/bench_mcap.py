"""MCAP archives: windscope's columnar protobuf encoding against protobuf objects; archive write and read rates.

Measures, on a simulated campaign ingested into a fresh warehouse:

- messages/s of :func:`windscope.schemas.mcap.encode_rows` and of building and serialising one protobuf object per
  row (the same bytes, checked), on the campaign's IMU rows repeated to ``--rows`` rows;
- archive write: every flight's archive written again with :func:`windscope.store.archive.write_archive` from the
  warehouse's stored tables and the archive's own attachments (zstd chunks, raw files attached);
- archive read: every message of every archive, once as raw records (``mcap`` reader, decompression included) and
  once decoded to protobuf objects (``mcap_protobuf``'s decoder).

Usage: ``.venv/bin/python benchmarks/bench_mcap.py [--quick] [--rows N] [--campaign DIR] [--repeats N]`` (default:
the default campaign, seed 1; ``--quick``: the quick campaign and 20,000 rows). Appends a dated section to
``benchmarks/RESULTS.md`` (``--json FILE``: hands it to ``run.py`` instead).
"""

from __future__ import annotations

import argparse
import hashlib
import io
import tempfile
from collections.abc import Callable
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.fs as pafs
from common import Timing, judged, load_average, parse_arguments, publish, timed
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from windscope.schemas.mcap import MESSAGES, encode_rows, message_class
from windscope.schemas.streams import reader_schema
from windscope.sim.campaign import simulate_campaign
from windscope.sim.config import load_config
from windscope.store.archive import RawFile, read_attachments, write_archive
from windscope.store.ingest import ingest
from windscope.store.layout import Warehouse
from windscope.store.tables import read_table

_ARCHIVED_STREAMS = ("imu", "rotors", "wind_ref", "gnss", "attitude", "position")


def _encoding_rates(imu: pa.Table, rows: int, repeats: int) -> tuple[Timing, Timing, bool]:
    """Columnar encoding and one-object-per-row encoding of ``rows`` IMU rows, and whether they agree."""
    imu = pa.concat_tables([imu] * (rows // imu.num_rows + 1)).slice(0, rows)
    columnar = timed(lambda: encode_rows("Imu", imu), repeats)
    encoded, _ = encode_rows("Imu", imu)
    cls = message_class("Imu")
    names = [name for name, _ in MESSAGES["Imu"]]
    columns = {name: imu[name].to_pylist() for name in names}

    def one_object_per_row() -> list[bytes]:
        return [
            cls(
                **{name: columns[name][i] if columns[name][i] is not None else float("nan") for name in names}
            ).SerializeToString(deterministic=True)
            for i in range(imu.num_rows)
        ]

    objects_timing = timed(one_object_per_row, repeats)
    objects = one_object_per_row()
    same = all(cls.FromString(encoded[i].tobytes()) == cls.FromString(objects[i]) for i in range(0, len(objects), 997))
    return columnar, objects_timing, same


def _archive_writer(wh: Warehouse, campaign: str, flight: str, out: Path) -> Callable[[], tuple[str, int]]:
    """A call that writes ``flight``'s archive to ``out`` from the stored tables, as the ingest wrote it."""
    stored = wh.path(wh.archive_key(campaign, flight))
    raw = [
        RawFile(name, meta.get("device", ""), meta.get("format", ""), meta.get("sha256", ""), data)
        for name, data, meta in read_attachments(wh.fs, stored)
    ]
    with wh.fs.open_input_file(stored) as handle:
        facts = next(
            dict(m.metadata) for m in make_reader(io.BytesIO(handle.read())).iter_metadata() if m.name == "windscope"
        )
    streams: dict[str, dict[str, pa.Table]] = {}
    for stream in _ARCHIVED_STREAMS:
        table = read_table(wh, stream, flights=[(campaign, flight)])
        for source in pc.unique(table["source"]).to_pylist():
            part = table.filter(pc.equal(table["source"], source)).drop_columns(["campaign", "flight", "source"])
            streams.setdefault(source, {})[stream] = part.cast(reader_schema(stream))
    positions = {d: t["position"] for d, t in streams.items() if "position" in t}
    pose_device = max(positions, key=lambda d: positions[d].num_rows, default=None)
    attitude_device = next((d for d in sorted(streams) if "attitude" in streams[d]), None)
    stations = frozenset(d for d, t in streams.items() if "wind_ref" in t)
    channel_streams = {d: {s: t for s, t in ts.items() if s != "position"} for d, ts in streams.items()}
    fs = pafs.LocalFileSystem()

    def write() -> tuple[str, int]:
        return write_archive(
            fs,
            str(out),
            raw,
            channel_streams,
            position=positions[pose_device] if pose_device else reader_schema("position").empty_table(),
            pose_attitude=streams[attitude_device]["attitude"] if attitude_device else None,
            facts=facts,
            stations=stations,
        )

    return write


def _count_raw(paths: list[Path]) -> int:
    count = 0
    for path in paths:
        with path.open("rb") as handle:
            for _ in make_reader(handle).iter_messages():
                count += 1
    return count


def _count_decoded(paths: list[Path]) -> int:
    count = 0
    for path in paths:
        with path.open("rb") as handle:
            for _ in make_reader(handle, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                count += 1
    return count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, help="IMU rows for the encoding comparison (default 200,000; quick 20,000)")
    parser.add_argument("--campaign", type=Path, help="an existing campaign folder (default: simulate one)")
    args = parse_arguments(parser, repeats=5, quick_repeats=2)
    rows = args.rows or (20_000 if args.quick else 200_000)
    with tempfile.TemporaryDirectory() as scratch:
        campaign = args.campaign
        if campaign is None:
            campaign = Path(scratch) / "campaign"
            print(f"simulating the {'quick' if args.quick else 'default'} campaign (seed 1)...")
            simulate_campaign(campaign, load_config(None, quick=args.quick, seed=1))
        warehouse = Warehouse.at(Path(scratch) / "warehouse")
        print("ingesting...")
        summary = ingest([campaign], str(Path(scratch) / "warehouse"))
        load_at_start = load_average()
        columnar, objects, same = _encoding_rates(read_table(warehouse, "imu"), rows, args.repeats)
        archives = sorted((Path(scratch) / "warehouse" / "archive").rglob("*.mcap"))
        rewritten_dir = Path(scratch) / "rewritten"
        rewritten_dir.mkdir()
        writers = [
            _archive_writer(warehouse, path.parent.name, path.stem, rewritten_dir / f"{path.parent.name}-{path.name}")
            for path in archives
        ]
        write = timed(lambda: [w() for w in writers], args.repeats)
        rewritten = sorted(rewritten_dir.glob("*.mcap"))
        identical = [hashlib.sha256(a.read_bytes()).digest() for a in archives] == [
            hashlib.sha256(b.read_bytes()).digest() for b in rewritten
        ]
        messages = _count_raw(archives)
        read_raw = timed(lambda: _count_raw(archives), args.repeats)
        read_decoded = timed(lambda: _count_decoded(archives), args.repeats)
        archive_mb = sum(p.stat().st_size for p in archives) / 1e6
        attached_mb = sum(p.stat().st_size for p in (campaign / "raw").rglob("*") if p.is_file()) / 1e6
    name = "quick campaign" if args.quick else "default campaign"
    if args.campaign is not None:
        name = f"campaign {args.campaign}"
    figures = [
        judged(f"MCAP encoding windscope.Imu, columnar numpy ({rows:,} rows)", rows / columnar.median, "msg/s"),
        judged(
            f"MCAP encoding windscope.Imu, one protobuf object per row ({rows:,} rows)", rows / objects.median, "msg/s"
        ),
        judged(f"MCAP archive write, {name} ({messages:,} messages)", messages / write.median, "msg/s"),
        judged(f"MCAP archive read, raw records, {name}", messages / read_raw.median, "msg/s"),
        judged(f"MCAP archive read, decoded to protobuf objects, {name}", messages / read_decoded.median, "msg/s"),
    ]
    details = "\n".join(
        [
            f"- Input: {len(summary.flights_ingested)} flights ingested; {len(archives)} archives, {archive_mb:.1f} MB "
            f"(zstd chunks, {attached_mb:.1f} MB of raw files attached), {messages:,} messages.",
            f"- Encoding: columnar {columnar.spread()}, objects {objects.spread()}; decoded values equal on every "
            f"997th row: {same}.",
            f"- Archive write (every archive, from stored tables, raw files attached, written atomically): "
            f"{write.spread()}; rewritten archives byte-identical to the ingested ones: {identical}.",
            f"- Archive read: raw {read_raw.spread()}, decoded {read_decoded.spread()}.",
            "- The issue sets no target for these figures.",
            f"- Command: `.venv/bin/python benchmarks/bench_mcap.py{' --quick' if args.quick else ''}`.",
        ]
    )
    publish(args, "MCAP archive", figures, details, load_at_start)


if __name__ == "__main__":
    main()
