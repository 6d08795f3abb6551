"""check, catalog and export; the tables read the same through polars and DuckDB, the export without windscope."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import duckdb
import duckdb_extension_delta
import polars as pl
import pytest

from windscope.errors import WarehouseError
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
