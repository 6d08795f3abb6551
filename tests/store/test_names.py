"""Attachment names: unique and reversible, so two raw files never share one name in an archive."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from windscope.store.archive import read_attachments
from windscope.store.check import check
from windscope.store.ingest import ingest
from windscope.store.layout import Warehouse, attachment_name, original_name
from windscope.store.tables import read_table

# Two anemometer logs of one simulated flight: their times overlap, so loose ingest puts them in one flight.
_FLIGHT = "raw/2022-01-28/2022-01-28_f1"
_STATIONS = ("sonic_a_2022-01-28_200000.txt", "sonic_b_2022-01-28_200000.txt")

_TRICKY = [
    "a b.txt",
    "a_b.txt",
    "a%20b.txt",
    "a+b.txt",
    "a=b.txt",
    "x%y.bin",
    "x%25y.bin",
    "é.bin",
    "e\u0301.bin",  # the same letter, decomposed
    "bad\nname\x1b[31m.txt",
    "back\\slash.txt",
    "dir/sonic.txt",
    "other/sonic.txt",
    "..",
    "../up.txt",
    "%2E%2E",
    "not-utf8-\udcff.bin",  # a byte that is not UTF-8, as Python gives it in a file name
]


def test_attachment_names_are_safe_distinct_and_give_the_path_back() -> None:
    names = [attachment_name(path) for path in _TRICKY]
    assert len(set(names)) == len(_TRICKY), names
    for path, name in zip(_TRICKY, names, strict=True):
        assert original_name(name) == path
        assert name.isascii() and name.isprintable(), name
        assert all(part not in ("", ".", "..") for part in name.split("/")), name
    assert attachment_name("raw/2021-09-12/f1/00000008.BIN") == "raw/2021-09-12/f1/00000008.BIN"
    assert attachment_name("a b.txt") == "a%20b.txt"


def _attachments(root: Path) -> dict[str, bytes]:
    """Every attachment of every archive of a warehouse, by its original path."""
    wh = Warehouse.at(root)
    out: dict[str, bytes] = {}
    for row in read_table(wh, "catalog").to_pylist():
        archive = wh.path(wh.archive_key(row["campaign"], row["flight"]))
        for name, data, _ in read_attachments(wh.fs, archive):
            out[original_name(name)] = data
    return out


@pytest.mark.parametrize(
    ("layout", "as_folder"),
    [
        (("a/sonic.txt", "b/sonic.txt"), False),  # two loose files given one by one
        (("a/sonic.txt", "b/sonic.txt"), True),
        (("a b.txt", "a_b.txt"), True),  # names the old sanitising mapped to one
        (("a b.txt", "a_b.txt"), False),
    ],
)
def test_same_named_and_alike_named_raw_files_keep_their_own_attachment(
    quick_campaign: Path, tmp_path: Path, layout: tuple[str, str], as_folder: bool
) -> None:
    folder = tmp_path / "loose"
    originals = {}
    for relative, station in zip(layout, _STATIONS, strict=True):
        target = folder / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(quick_campaign / _FLIGHT / station, target)
        originals[relative] = target.read_bytes()
    sources = [folder] if as_folder else [folder / relative for relative in layout]
    summary = ingest(sources, str(tmp_path / "wh"))
    assert summary.files_ingested == 2
    result = check(tmp_path / "wh")
    assert result.ok and result.leftovers == (), result
    assert _attachments(tmp_path / "wh") == originals
    catalog = read_table(Warehouse.at(tmp_path / "wh"), "catalog")
    assert len(set(catalog["flight"].to_pylist())) == 1, "the two anemometers overlap in time: one flight"
    assert sorted(original_name(p) for p in catalog["path"].to_pylist()) == sorted(layout)
