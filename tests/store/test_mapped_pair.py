"""A mapped CSV and its mapping are one raw source: ingested once, archived together, read back from the archive."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from windscope.errors import FormatError
from windscope.ingest import mapped
from windscope.ingest.common import MAPPING_SUFFIX, RawSource
from windscope.ingest.mapped_source import bundle_bytes, is_bundle
from windscope.store.archive import read_attachments
from windscope.store.check import check
from windscope.store.ingest import ingest
from windscope.store.layout import Warehouse, original_name
from windscope.store.tables import read_table

CSV = """timestamp,u,v
2024-05-01T12:00:00.000,1.0,2.0
2024-05-01T12:00:00.500,1.5,2.5
2024-05-01T12:00:01.000,2.0,1.0
"""

MAPPING = """file = "{csv}"
stream = "wind_ref"
[time]
column = "timestamp"
timezone = "+02:00"
[columns]
wind_e = {{ column = "u", unit = "m/s" }}
wind_n = {{ column = "v", unit = "knots" }}
status = {{ value = 0 }}
"""


def _pair(folder: Path, sibling: bool) -> tuple[Path, Path]:
    """A CSV and its mapping: named ``<csv>.mapping.toml`` beside it, or any name with ``file`` pointing at it."""
    folder.mkdir(parents=True, exist_ok=True)
    csv = folder / "station.csv"
    csv.write_text(CSV)
    mapping = folder / ("station.csv" + MAPPING_SUFFIX if sibling else "station-east.toml")
    mapping.write_text(MAPPING.format(csv=csv.name))
    return csv, mapping


def _archived(root: Path) -> dict[str, bytes]:
    wh = Warehouse.at(root)
    out: dict[str, bytes] = {}
    for row in read_table(wh, "catalog").to_pylist():
        for name, data, _ in read_attachments(wh.fs, wh.path(wh.archive_key(row["campaign"], row["flight"]))):
            out[original_name(name)] = data
    return out


# A CSV alone is a mapped CSV only with a sibling mapping; a mapping of any other name is given itself.
@pytest.mark.parametrize(
    ("sibling", "given"),
    [
        (True, "folder"),
        (True, "both"),
        (True, "mapping"),
        (True, "csv"),
        (False, "folder"),
        (False, "both"),
        (False, "mapping"),
    ],
)
def test_the_pair_is_ingested_once_and_archived_whole(tmp_path: Path, sibling: bool, given: str) -> None:
    csv, mapping = _pair(tmp_path / "raw", sibling)
    sources = {"folder": [tmp_path / "raw"], "both": [csv, mapping], "mapping": [mapping], "csv": [csv]}[given]
    root = tmp_path / "wh"
    summary = ingest(sources, str(root))
    assert summary.files_ingested == 1
    wind = read_table(Warehouse.at(root), "wind_ref")
    assert wind.num_rows == 3, "every CSV row once: the CSV and its mapping are not two sources"
    assert check(root).ok
    # The archive keeps the mapping with the CSV, as one tar whose files `tar -xf` gives back byte for byte.
    ((name, bundle),) = _archived(root).items()
    assert name.endswith(mapping.name) and is_bundle(bundle)
    out = tmp_path / "extracted"
    out.mkdir()
    (out / "bundle.tar").write_bytes(bundle)
    subprocess.run(["tar", "-xf", "bundle.tar"], cwd=out, check=True)
    assert (out / mapping.name).read_bytes() == mapping.read_bytes()
    assert (out / csv.name).read_bytes() == csv.read_bytes()
    # Ingesting the pair again, by the other file, finds it stored.
    again = ingest([mapping if given == "csv" else (csv if sibling else mapping)], str(root))
    assert again.files_ingested == 0 and again.files_skipped == 1


def test_the_bundle_decodes_alone_as_the_files_do(tmp_path: Path) -> None:
    csv, mapping = _pair(tmp_path / "raw", sibling=False)
    bundle = bundle_bytes(mapping)
    assert bundle == bundle_bytes(mapping), "the same pair always gives the same bytes (and sha256)"
    from_files = mapped.read(mapping).streams["wind_ref"]
    # Decoded from the bundle with neither file on disk any more: the archive alone suffices.
    csv.unlink()
    mapping.unlink()
    from_bundle = mapped.read(RawSource(mapping, bundle)).streams["wind_ref"]
    assert from_bundle.equals(from_files, check_metadata=True)


def test_a_bundle_is_told_from_a_csv_and_a_damaged_one_is_an_error(tmp_path: Path) -> None:
    csv, mapping = _pair(tmp_path / "raw", sibling=True)
    assert not is_bundle(csv.read_bytes()) and not is_bundle(mapping.read_bytes())
    bundle = bundle_bytes(mapping)
    for cut in (1024, 1500, 2100, 2600):  # inside each header and file of the tar
        with pytest.raises(FormatError, match=r"station\.csv\.mapping\.toml at byte 0: a .*mapped-CSV bundle"):
            mapped.read(RawSource(mapping, bundle[:cut]))


def test_one_csv_read_through_two_mappings_gives_each_stream_once(tmp_path: Path) -> None:
    """One stream per mapping: a CSV mapped twice is two sources, and the CSV is not a third (nor a warning)."""
    csv, east = _pair(tmp_path / "raw", sibling=False)
    west = east.with_name("station-west.toml")
    west.write_text(MAPPING.format(csv=csv.name).replace('"u"', '"v"'))
    summary = ingest([tmp_path / "raw"], str(tmp_path / "wh"))
    assert summary.files_ingested == 2 and not [w for w in summary.warnings if "not ingested" in w]
    wind = read_table(Warehouse.at(tmp_path / "wh"), "wind_ref")
    assert wind.num_rows == 6 and sorted(set(wind["source"].to_pylist())) == ["mapped_csv", "mapped_csv_2"]
