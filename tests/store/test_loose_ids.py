"""Loose logs under hostile names: flight ids made safe and unique; everything ingests, checks and exports."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

from windscope.store.check import check
from windscope.store.export import export
from windscope.store.ingest import ingest
from windscope.store.layout import Warehouse, original_name
from windscope.store.plan import loose_flight_id
from windscope.store.tables import read_table

_SAFE_ID = re.compile(r"[A-Za-z0-9._-]+")

# The real public logs, under names people and tools give them, and worse.
_REAL = {
    "arducopter-3.3-log171.bin": "2014-10-18 20-04-24.bin",
    "arduplane-truncated-64k.BIN": "plane a=b%41 ü.BIN",
    "px4-sample.ulg": "px4 fl\u00efght\x07\x1b[31m\t1.ulg",
    "ublox-mixed.ubx": "ublox %zz=\u00e9\x01.ubx",
}


def test_flight_ids_of_timeless_logs_are_safe_and_keep_distinct_files_apart() -> None:
    sha_a, sha_b = "a" * 64, "b" * 64
    for name in ("flight 1.bin", "a=b.bin", "x%y.bin", "2014-10-18 20-04-24.bin", "fl\u00efght\x00\x1b.bin", "...bin"):
        flight = loose_flight_id(Path(name), sha_a)
        assert _SAFE_ID.fullmatch(flight), flight
        assert flight.endswith(f"-{sha_a[:12]}")
    assert loose_flight_id(Path("2014-10-18 20-04-24.bin"), sha_a) == f"2014-10-18_20-04-24-{sha_a[:12]}"
    # Names that sanitise alike, or one name with other content, still give distinct ids.
    assert loose_flight_id(Path("a b.bin"), sha_a) != loose_flight_id(Path("a_b.bin"), sha_b)
    assert loose_flight_id(Path("log.bin"), sha_a) != loose_flight_id(Path("log.bin"), sha_b)


def _assert_catalog_is_clean(root: Path, names: set[str]) -> None:
    catalog = read_table(Warehouse.at(root), "catalog").to_pylist()
    assert {original_name(row["path"]) for row in catalog} == names
    for row in catalog:
        assert _SAFE_ID.fullmatch(row["flight"]), row["flight"]
        assert row["path"].isascii() and row["path"].isprintable(), row["path"]


def test_the_real_logs_under_hostile_names_ingest_check_and_export(real_data: Path, tmp_path: Path) -> None:
    folder = tmp_path / "logs"
    folder.mkdir()
    for source, name in _REAL.items():
        shutil.copyfile(real_data / source, folder / name)
    root = tmp_path / "wh"
    summary = ingest([folder], str(root))
    assert summary.files_ingested == len(_REAL)
    result = check(root)
    assert result.ok and result.leftovers == (), result
    _assert_catalog_is_clean(root, set(_REAL.values()))
    exported = export(str(root), tmp_path / "export", formats=("parquet", "csv"))
    assert exported.rows and sum(exported.rows.values()) > 0
    assert ingest([folder], str(root)).files_skipped == len(_REAL)


def test_timeless_logs_named_like_the_issue_ingest_as_distinct_flights(real_data: Path, tmp_path: Path) -> None:
    """Cut before its first GPS fix, an ArduCopter log has no absolute time: its flight id comes from its name."""
    log = (real_data / "arducopter-3.3-log171.bin").read_bytes()
    folder = tmp_path / "logs"
    folder.mkdir()
    names = {"flight 1.bin": 40_000, "a=b.bin": 44_000, "x%y.bin": 48_000, "x_y.bin": 46_000}
    for name, cut in names.items():
        (folder / name).write_bytes(log[:cut])
    root = tmp_path / "wh"
    ingest([folder], str(root))
    assert check(root).ok
    _assert_catalog_is_clean(root, set(names))
    flights = {row["flight"] for row in read_table(Warehouse.at(root), "catalog").to_pylist()}
    assert len(flights) == len(names)
    # Another ingest of a different file under a name already used is another flight, not a replacement.
    later = tmp_path / "later"
    later.mkdir()
    (later / "flight 1.bin").write_bytes(log[:42_000])
    ingest([later], str(root))
    assert len({row["flight"] for row in read_table(Warehouse.at(root), "catalog").to_pylist()}) == len(names) + 1
    assert check(root).ok
    export(str(root), tmp_path / "export")


def test_a_campaign_name_with_spaces_and_equals_signs_ingests_checks_and_exports(
    real_data: Path, tmp_path: Path
) -> None:
    """Delta percent-encodes partition folders in its log; the files must still be found (a raw FileNotFoundError
    before)."""
    root = tmp_path / "wh"
    ingest([real_data / "ublox-mixed.ubx"], str(root), campaign="my camp=1 %")
    result = check(root)
    assert result.ok and result.leftovers == (), result
    assert {row["campaign"] for row in read_table(Warehouse.at(root), "catalog").to_pylist()} == {"my camp=1 %"}
    export(str(root), tmp_path / "export")
