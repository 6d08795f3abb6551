"""check, catalog and export; the tables read the same through polars and DuckDB, the export without windscope."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import duckdb
import duckdb_extension_delta
import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader
from polars.testing import assert_frame_equal

from windscope.errors import WarehouseError
from windscope.schemas.mcap import MESSAGES, message_class
from windscope.store.catalog import catalog
from windscope.store.check import check
from windscope.store.export import export
from windscope.store.ingest import IngestSummary
from windscope.store.layout import Warehouse
from windscope.store.tables import read_table

DELTA_EXTENSION = next(Path(duckdb_extension_delta.__file__).parent.glob("extensions/*/delta.duckdb_extension"))


def _flip_byte(path: Path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


def test_check_passes_on_a_fresh_warehouse(quick_warehouse: tuple[Path, IngestSummary]) -> None:
    result = check(quick_warehouse[0])
    assert result.ok, result.problems
    assert result.files > 20


def test_check_finds_an_altered_table_file(quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path) -> None:
    root = Path(shutil.copytree(quick_warehouse[0], tmp_path / "wh"))
    victim = sorted((root / "tables" / "imu").rglob("*.parquet"))[0]
    _flip_byte(victim, victim.stat().st_size // 2)
    result = check(root)
    assert not result.ok
    assert any(p.startswith("altered: ") and victim.name in p for p in result.problems)


def test_check_finds_an_altered_attachment(quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path) -> None:
    root = Path(shutil.copytree(quick_warehouse[0], tmp_path / "wh"))
    archive = root / "archive" / "quick-sim" / "2021-09-12_f1.mcap"
    data = archive.read_bytes()
    # attachments are stored uncompressed: change one byte inside the GPS receiver's raw file
    _flip_byte(archive, data.index(b"\xb5\x62\x01\x07") + 10)
    problems = check(root).problems
    assert any("altered: archive" in p for p in problems)
    assert any("attachment 'raw/2021-09-12/2021-09-12_f1/rover_180000.ubx'" in p for p in problems)


def test_check_finds_missing_and_orphaned_files(quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path) -> None:
    root = Path(shutil.copytree(quick_warehouse[0], tmp_path / "wh"))
    victim = sorted((root / "tables" / "gnss").rglob("*.parquet"))[0]
    victim.unlink()
    (root / "tables" / "gnss" / "stray.parquet").write_bytes(b"x")
    (root / "archive" / "quick-sim" / "old.mcap").write_bytes(b"x")
    problems = check(root).problems
    assert any(p.startswith("missing: ") and victim.name in p for p in problems)
    assert any(p.startswith("orphaned: ") and "stray.parquet is in no commit of table gnss" in p for p in problems)
    assert any("old.mcap belongs to no flight in the catalog" in p for p in problems)


def test_commands_on_a_missing_warehouse_say_how_to_make_one(tmp_path: Path) -> None:
    for command in (catalog, check):
        with pytest.raises(WarehouseError, match=r"no windscope warehouse here \(no catalog table\).*windscope ingest"):
            command(tmp_path / "none")
    with pytest.raises(WarehouseError, match="no windscope warehouse here"):
        export(tmp_path / "none", tmp_path / "out")


def test_catalog_lists_flights_devices_rows_and_clocks(quick_warehouse: tuple[Path, IngestSummary]) -> None:
    listing = catalog(quick_warehouse[0])
    json.dumps(listing)
    flight = listing["campaigns"]["quick-sim"]["flights"]["2022-01-28_f1"]
    assert set(flight["devices"]) == {"pixhawk", "rover", "rpm", "sonic_a", "sonic_b"}
    assert 55 < flight["duration_s"] < 120
    assert flight["devices"]["rover"]["clock"]["method"] == "gnss-epoch"
    assert (
        flight["rows"]["imu"]
        == read_table(Warehouse.at(quick_warehouse[0]), "imu", flights=[("quick-sim", "2022-01-28_f1")]).num_rows
    )


def test_polars_and_duckdb_read_the_same_rows(quick_warehouse: tuple[Path, IngestSummary]) -> None:
    wh = Warehouse.at(quick_warehouse[0])
    ours = read_table(wh, "wind_ref").to_pandas().sort_values(["flight", "source", "device_ns"], ignore_index=True)
    through_polars = (
        pl.scan_delta(wh.table_uri("wind_ref")).sort(["flight", "source", "device_ns"]).collect().to_pandas()
    )
    connection = duckdb.connect(config={"allow_unsigned_extensions": "true"})
    connection.execute(f"LOAD '{DELTA_EXTENSION}'")
    through_duckdb = connection.execute(
        f"SELECT * FROM delta_scan('{wh.table_uri('wind_ref')}') ORDER BY flight, source, device_ns"
    ).df()
    for other in (through_polars, through_duckdb):
        assert len(other) == len(ours)
        for column in ours.columns:
            assert other[column].astype(str).tolist() == ours[column].astype(str).tolist(), column


def test_export_is_reproducible_and_loads_without_windscope(
    quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    first = export(quick_warehouse[0], tmp_path / "a", formats=("parquet", "csv", "mcap"))
    export(quick_warehouse[0], tmp_path / "b", formats=("parquet", "csv", "mcap"))
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    for relative in files:
        assert (tmp_path / "a" / relative).read_bytes() == (tmp_path / "b" / relative).read_bytes(), relative
    assert {"schema.json", "datacard.md", "manifest.json", "data/imu.parquet", "data/imu.csv"} <= {
        p.as_posix() for p in files
    }
    script = f"""
import sys, json
sys.modules['windscope'] = None
import duckdb, pandas as pd
root = {str(tmp_path / "a")!r}
manifest = json.load(open(root + '/manifest.json'))
rows = {{e['path']: e['rows'] for e in manifest['files'] if e['rows'] is not None}}
imu = pd.read_parquet(root + '/data/imu.parquet')
n = duckdb.sql(f"SELECT count(*) FROM '{{root}}/data/wind_ref.parquet'").fetchone()[0]
print(json.dumps([len(imu), rows['data/imu.parquet'], n, rows['data/wind_ref.parquet']]))
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    counts = json.loads(done.stdout)
    assert counts[0] == counts[1] == first.rows["imu"]
    assert counts[2] == counts[3] == first.rows["wind_ref"]
    assert "## Time base" in (tmp_path / "a" / "datacard.md").read_text()
    fields = json.loads((tmp_path / "a" / "schema.json").read_text())["streams"]["imu"]["fields"]
    assert {f["name"]: f["unit"] for f in fields}["acc_x"] == "m/s^2"


def test_export_of_chosen_flights_and_streams(quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path) -> None:
    summary = export(quick_warehouse[0], tmp_path / "x", flights=["2022-01-28_f2"], streams=["gnss"])
    assert list(summary.rows) == ["gnss"]
    table = pl.read_parquet(tmp_path / "x" / "data" / "gnss.parquet")
    assert table["flight"].unique().to_list() == ["2022-01-28_f2"]


def test_export_errors_name_the_bad_choice(quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path) -> None:
    root = quick_warehouse[0]
    with pytest.raises(WarehouseError, match=r"flight\(s\) nope not in the catalog"):
        export(root, tmp_path / "o", flights=["nope"])
    with pytest.raises(WarehouseError, match=r"export format\(s\) xlsx unknown"):
        export(root, tmp_path / "o", formats=("xlsx",))
    with pytest.raises(WarehouseError, match=r"stream\(s\) wind unknown"):
        export(root, tmp_path / "o", streams=["wind"])
    with pytest.raises(WarehouseError, match="catalog version 99 does not exist"):
        export(root, tmp_path / "o", version=99)


def _sorted_frame(table: pa.Table) -> pl.DataFrame:
    keys = [k for k in ("campaign", "flight", "source", "utc_ns", "device_ns") if k in table.column_names]
    return pl.from_arrow(table).sort(keys, maintain_order=True)  # type: ignore[return-value]


def test_every_exported_format_holds_the_warehouse_values(
    quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    wh = Warehouse.at(quick_warehouse[0])
    out = tmp_path / "ds"
    summary = export(wh, out, formats=("parquet", "csv", "mcap"))
    assert {"imu", "gnss", "wind_ref", "rotors"} <= set(summary.rows)
    for stream in summary.rows:
        stored = read_table(wh, stream)
        parquet = pq.read_table(out / "data" / f"{stream}.parquet")
        assert parquet.schema.equals(stored.schema), stream
        assert_frame_equal(_sorted_frame(parquet), _sorted_frame(stored), check_exact=True)
        # Empty strings stay strings and NaN stays NaN: only an empty field is a null.
        csv = pacsv.read_csv(
            out / "data" / f"{stream}.csv",
            convert_options=pacsv.ConvertOptions(
                column_types=stored.schema, null_values=[""], strings_can_be_null=True, quoted_strings_can_be_null=False
            ),
        )
        assert csv.column_names == stored.column_names, stream
        assert_frame_equal(_sorted_frame(csv), _sorted_frame(stored.cast(csv.schema)), check_exact=True)
    catalog_rows = read_table(wh, "catalog").to_pylist()
    imu = read_table(wh, "imu")
    for campaign, flight in {(row["campaign"], row["flight"]) for row in catalog_rows}:
        exported = out / "archive" / campaign / f"{flight}.mcap"
        assert exported.read_bytes() == (quick_warehouse[0] / wh.archive_key(campaign, flight)).read_bytes()
        with exported.open("rb") as handle:
            reader = make_reader(handle)
            attachments = {a.name: hashlib.sha256(a.data).hexdigest() for a in reader.iter_attachments()}
            imu_messages: dict[str, list[object]] = {}
            for _, channel, message in reader.iter_messages():
                if channel.topic.endswith("/imu"):
                    imu_messages.setdefault(channel.metadata["device"], []).append(message)
        # Every raw file of the flight, byte-exact (names are the ingest's business, the bytes are ours to check).
        assert sorted(attachments.values()) == sorted(
            row["sha256"] for row in catalog_rows if (row["campaign"], row["flight"]) == (campaign, flight)
        )
        assert imu_messages, flight
        for device, messages in imu_messages.items():
            decoded = [message_class("Imu").FromString(m.data) for m in messages]  # type: ignore[attr-defined]
            assert [m.log_time for m in messages] == [d.utc_ns for d in decoded]  # type: ignore[attr-defined]
            ours = pa.table({name: [getattr(d, name) for d in decoded] for name, _ in MESSAGES["Imu"]})
            rows = imu.filter(
                pa.compute.and_(pa.compute.equal(imu["flight"], flight), pa.compute.equal(imu["source"], device))
            )
            order = [("utc_ns", "ascending"), ("instance", "ascending")]
            rows, ours = rows.sort_by(order), ours.sort_by(order)
            assert rows.num_rows == ours.num_rows, (flight, device)
            for name, _ in MESSAGES["Imu"]:
                stored_values = rows[name].cast(ours.schema.field(name).type).to_numpy(zero_copy_only=False)
                np.testing.assert_array_equal(ours[name].to_numpy(), stored_values, err_msg=f"{flight} {device} {name}")


def _files_of(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_export_refuses_the_warehouse_and_other_folders_it_must_not_replace(
    quick_warehouse: tuple[Path, IngestSummary], quick_campaign: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = Path(shutil.copytree(quick_warehouse[0], tmp_path / "wh"))
    before = _files_of(root)
    with pytest.raises(WarehouseError, match=r"refusing to export into the warehouse at .*choose an --out folder"):
        export(root, root)
    with pytest.raises(WarehouseError, match=r"refusing to export into the warehouse"):
        export(root, root / "tables" / "dataset")
    with pytest.raises(WarehouseError, match=r"refusing to export to a folder that holds the warehouse"):
        export(root, tmp_path)
    assert _files_of(root) == before and check(root).ok
    with pytest.raises(WarehouseError, match=r"refusing to export into the campaign folder .*campaign\.toml"):
        export(root, quick_campaign / "dataset")
    with pytest.raises(WarehouseError, match=r"refusing to export to the file-system root"):
        export(root, Path("/"))
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    with pytest.raises(WarehouseError, match=r"refusing to export to the home folder; choose a new or empty folder"):
        export(root, Path("~"))
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "todo.txt").write_text("keep me")
    with pytest.raises(WarehouseError, match=r"not empty and holds no windscope export \(manifest\.json\)"):
        export(root, notes, overwrite=True)
    assert (notes / "todo.txt").read_text() == "keep me"


def test_an_earlier_export_is_replaced_only_with_overwrite(
    quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    export(quick_warehouse[0], out, streams=["gnss"])
    first = _files_of(out)
    with pytest.raises(WarehouseError, match=r"holds an earlier windscope export; pass --overwrite to replace it"):
        export(quick_warehouse[0], out, streams=["imu"])
    assert _files_of(out) == first
    export(quick_warehouse[0], out, streams=["imu"], overwrite=True)
    assert "data/imu.parquet" in _files_of(out) and "data/gnss.parquet" not in _files_of(out)
    (out / "data" / "mine.txt").write_text("added by hand")
    with pytest.raises(WarehouseError, match=r"holds 1 file\(s\) that are not part of the earlier export \(first: "):
        export(quick_warehouse[0], out, overwrite=True)
    assert (out / "data" / "mine.txt").is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]  # no staging folder is left behind


_KILLED_EXPORT = """
import os, signal, sys
import pyarrow.parquet as pq
from windscope.store.export import export

real_write_table = pq.write_table
written = 0

def write_then_die(*args, **kwargs):
    global written
    real_write_table(*args, **kwargs)
    written += 1
    if written == 2:
        os.kill(os.getpid(), signal.SIGKILL)

pq.write_table = write_then_die
export(sys.argv[1], sys.argv[2], formats=("parquet", "csv", "mcap"), overwrite=True)
"""


def test_a_killed_export_leaves_the_earlier_one_intact(
    quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    export(quick_warehouse[0], out, streams=["gnss"])
    earlier = _files_of(out)
    killed = subprocess.run(
        [sys.executable, "-c", _KILLED_EXPORT, str(quick_warehouse[0]), str(out)],
        check=False,
        capture_output=True,
        timeout=300,
    )
    assert killed.returncode == -9, killed.stderr
    assert _files_of(out) == earlier
    manifest = json.loads((out / "manifest.json").read_text())
    for entry in manifest["files"]:
        assert hashlib.sha256((out / entry["path"]).read_bytes()).hexdigest() == entry["sha256"]
    leftovers = [p for p in tmp_path.iterdir() if p.name != "ds"]
    assert len(leftovers) == 1 and leftovers[0].name.startswith(".ds.export-")  # the killed run's staging folder
    export(quick_warehouse[0], out, overwrite=True)
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]  # the next export removes it


def test_an_earlier_export_renamed_aside_by_a_killed_swap_comes_back(
    quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    export(quick_warehouse[0], out, streams=["gnss"])
    earlier = _files_of(out)
    # Where no atomic exchange exists, the swap renames the earlier export aside first; a process id that cannot
    # exist stands for the killed run.
    os.rename(out, tmp_path / f".ds.export-{2**31 - 1}-x-replaced")
    with pytest.raises(WarehouseError, match="holds an earlier windscope export"):
        export(quick_warehouse[0], out, streams=["imu"])
    assert _files_of(out) == earlier
