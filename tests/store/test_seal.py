"""The warehouse's seals: every file of every kind is covered, and any changed bit is found by ``check``.

One warehouse (the quick campaign, its views and a model's predictions) is built per module; each damage is
applied to it in place and undone right after its check, so the many flips cost one check each.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow as pa
import pytest
from deltalake import DeltaTable

from windscope.store import commit as commit_module
from windscope.store.check import check
from windscope.store.ingest import IngestSummary, ingest
from windscope.store.layout import Warehouse
from windscope.store.predictions import write_predictions
from windscope.store.seal import read_chain, seal
from windscope.store.tables import read_table, write_partition
from windscope.views.materialise import materialise_views

_FLIPS = 50


@pytest.fixture(scope="module")
def sealed(quick_campaign: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A one-flight warehouse with every kind of writer's output: ingest, views, predictions.

    One flight keeps each of the many checks below short; the writers and kinds of files are those of any size.
    """
    folder = tmp_path_factory.mktemp("sealed")
    campaign = Path(shutil.copytree(quick_campaign, folder / "campaign"))
    manifest = campaign / "campaign.toml"
    text = manifest.read_text()
    manifest.write_text(text[: text.index("[[flights]]", text.index("[[flights]]") + 1)])
    root = folder / "wh"
    ingest([campaign], str(root))
    materialise_views(str(root))
    row = read_table(Warehouse.at(root), "catalog").to_pylist()[0]
    n = 8
    write_predictions(
        str(root),
        pa.table(
            {
                "campaign": [row["campaign"]] * n,
                "flight": [row["flight"]] * n,
                "model": ["seal-test"] * n,
                "utc_ns": [row["start_utc_ns"] + i * 250_000_000 for i in range(n)],
                "wind_e": [1.0] * n,
                "wind_n": [-0.5] * n,
                "split": ["none"] * n,
            }
        ),
    )
    return root


def _first(root: Path, pattern: str) -> Path:
    found = sorted(root.glob(pattern))
    assert found, pattern
    return found[-1] if "_delta_log" in pattern or "seals" in pattern else found[0]


# One file of every kind a warehouse holds (the last Delta log entry and the last seal: the newest are the ones
# that nothing after them vouches for).
_KINDS = {
    "catalog parquet": "catalog/**/*.parquet",
    "files parquet": "files/**/*.parquet",
    "stream data file": "tables/imu/**/*.parquet",
    "view file": "tables/state/**/*.parquet",
    "predictions file": "tables/predictions/**/*.parquet",
    "catalog Delta log entry": "catalog/_delta_log/*.json",
    "campaign facts": "campaigns/*.json",
    "archive with attachments": "archive/*/*.mcap",
    "last seal": "seals/*.json",
}


@pytest.fixture
def intact(sealed: Path) -> Iterator[Path]:
    """The module's warehouse, checked to be unchanged after each test that damages it."""
    yield sealed
    after = check(sealed)
    assert after.ok and after.leftovers == (), after


def test_a_fresh_warehouse_with_views_and_predictions_is_sealed_whole(sealed: Path) -> None:
    result = check(sealed)
    assert result.ok and result.leftovers == (), result
    chain = read_chain(Warehouse.at(sealed))
    assert chain.damage is None and result.seal == chain.head
    sealed_keys = set(chain.files)
    every_file = {
        p.relative_to(sealed).as_posix() for p in sealed.rglob("*") if p.is_file() and not p.name.startswith(".")
    }
    every_file -= {k for k in every_file if k.startswith("seals/")}
    assert every_file == sealed_keys
    assert {w for s in chain.seals for w in [s.writer]} == {"ingest", "views", "predict"}


@pytest.mark.parametrize("kind", sorted(_KINDS))
def test_every_flipped_bit_of_every_kind_of_file_is_found(intact: Path, kind: str) -> None:
    victim = _first(intact, _KINDS[kind])
    original = victim.read_bytes()
    offsets = sorted({round(i * (len(original) - 1) / (_FLIPS - 1)) for i in range(_FLIPS)})
    assert len(offsets) == _FLIPS
    missed = []
    try:
        for index, offset in enumerate(offsets):
            damaged = bytearray(original)
            damaged[offset] ^= 1 << (index % 8)
            victim.write_bytes(bytes(damaged))
            result = check(intact)
            if result.ok or str(victim) not in result.problems[0]:
                missed.append((offset, result.problems[:1]))
    finally:
        victim.write_bytes(original)
    assert missed == [], f"{kind} {victim}: {len(missed)} of {len(offsets)} flips not found first: {missed[:3]}"


def test_the_edits_of_the_issue_are_found(intact: Path) -> None:
    facts = intact / "campaigns" / "quick-sim.json"
    original_facts = facts.read_text()
    log = _first(intact, "tables/gnss/_delta_log/*.json")
    original_log = log.read_text()
    try:
        document = json.loads(original_facts)
        document["vehicle"]["mass_kg"] += 0.1
        facts.write_text(json.dumps(document, indent=2, sort_keys=True))
        problems = check(intact).problems
        assert problems[0].startswith(f"altered: {facts} ") and "restore it from a backup" in problems[0]
        facts.write_text(original_facts)
        records = '\\"numRecords\\":'  # inside the add action's JSON-encoded stats
        assert records in original_log
        log.write_text(original_log.replace(records, f"{records}1", 1))  # 460 rows become 1460
        problems = check(intact).problems
        assert problems[0].startswith(f"altered: {log} "), problems
    finally:
        facts.write_text(original_facts)
        log.write_text(original_log)


@pytest.mark.parametrize("kind", sorted(_KINDS))
def test_a_truncated_or_emptied_file_is_a_problem_not_a_traceback(intact: Path, kind: str) -> None:
    victim = _first(intact, _KINDS[kind])
    original = victim.read_bytes()
    try:
        for damaged in (original[: len(original) // 2], b"", b"\xff" * len(original)):
            victim.write_bytes(damaged)
            result = check(intact)
            assert not result.ok and str(victim) in result.problems[0], (len(damaged), result.problems[:2])
    finally:
        victim.write_bytes(original)


def test_a_changed_earlier_seal_breaks_the_chain_at_it(intact: Path) -> None:
    first = intact / "seals" / "00000001.json"
    original = first.read_bytes()
    try:
        for offset in (0, len(original) // 3, len(original) // 2, len(original) - 2):
            first.write_bytes(original[:offset] + bytes([original[offset] ^ 4]) + original[offset + 1 :])
            problems = check(intact).problems
            assert problems[0].startswith(f"altered: {first}: seal 1 is damaged"), problems[:2]
    finally:
        first.write_bytes(original)


def test_a_removed_delta_log_or_seal_is_found(sealed: Path, tmp_path: Path) -> None:
    root = Path(shutil.copytree(sealed, tmp_path / "wh"))
    shutil.rmtree(root / "catalog" / "_delta_log")
    problems = check(root).problems
    assert problems[0].startswith(f"missing: {root}/catalog/_delta_log/0"), problems[:2]
    root = Path(shutil.copytree(sealed, tmp_path / "wh2"))
    (root / "seals" / "00000002.json").unlink()
    problems = check(root).problems
    assert problems[0].startswith(f"altered: {root}/seals/00000003.json: seal 2 is missing"), problems[:2]


def test_a_file_added_by_hand_is_unsealed(intact: Path) -> None:
    stray = intact / "campaigns" / "quick-sim.json.bak"
    stray.write_text("{}")
    try:
        problems = check(intact).problems
        assert problems == (
            f"unsealed: {stray} is in no seal (not written by windscope, or written after the last seal); delete it",
        ), problems
    finally:
        stray.unlink()


def test_a_catalog_commit_killed_before_its_seal_is_a_leftover_the_next_ingest_seals(
    quick_campaign: Path, quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    root = Path(shutil.copytree(quick_warehouse[0], tmp_path / "wh"))
    chain = read_chain(Warehouse.at(root))
    # What a kill right after the last flight's catalog commit leaves: the seal before it, which names that commit.
    (root / "seals" / f"{chain.seals[-1].sequence:08d}.json").unlink()
    result = check(root)
    assert result.ok, result.problems
    assert [x for x in result.leftovers if x.startswith("unsealed commit: ")] == [
        f"unsealed commit: {sorted((root / 'catalog' / '_delta_log').glob('*.json'))[-1]} is the catalog commit of an "
        "ingest killed before its seal; the next `windscope ingest` into this warehouse seals it"
    ]
    assert ingest([quick_campaign], str(root)).flights_ingested == ()
    after = check(root)
    assert after.ok and after.leftovers == (), after
    assert read_chain(Warehouse.at(root)).seals[-1].writer == "repair"


def test_a_catalog_commit_no_seal_announced_is_a_problem(
    quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    root = Path(shutil.copytree(quick_warehouse[0], tmp_path / "wh"))
    chain = read_chain(Warehouse.at(root))
    for entry in chain.seals[-2:]:  # the seal that announced the last catalog commit goes too
        (root / "seals" / f"{entry.sequence:08d}.json").unlink()
    result = check(root)
    assert not result.ok
    assert result.problems[0].startswith(f"unsealed: {root}/archive/"), result.problems


def test_a_warehouse_without_seals_is_reported(sealed: Path, tmp_path: Path) -> None:
    root = Path(shutil.copytree(sealed, tmp_path / "wh"))
    shutil.rmtree(root / "seals")
    result = check(root)
    assert result.problems == (
        f"unsealed: {root} has no seals (written before windscope sealed its files), so its files cannot be "
        "verified; ingest the raw files into a new warehouse",
    )


def test_a_delta_checkpoint_and_the_log_clean_up_after_it_pass_once_sealed_by_the_next_writer(
    quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    root = Path(shutil.copytree(quick_warehouse[0], tmp_path / "wh"))  # three flights: three imu commits
    wh = Warehouse.at(root)
    DeltaTable(wh.table_uri("imu")).create_checkpoint()  # what Delta does itself every 100 commits
    problems = check(root).problems
    assert problems and all("tables/imu/_delta_log/" in p for p in problems), problems
    seal(wh, "ingest", tables=("imu",))
    assert check(root).ok
    # Delta's own clean-up then removes the log entries the checkpoint covers once they pass their retention.
    log = root / "tables" / "imu" / "_delta_log"
    expired = time.time() - 40 * 86_400
    for entry in log.glob("*.json"):
        os.utime(entry, (expired, expired))
    assert len(list(log.glob("*.json"))) == 3
    DeltaTable(wh.table_uri("imu")).cleanup_metadata()
    assert len(list(log.glob("*.json"))) == 1
    seal(wh, "ingest", tables=("imu",))  # the next writer of the table records the removal
    result = check(root)
    assert result.ok and result.leftovers == (), result


def test_seals_from_another_process_and_a_warehouse_made_again_keep_the_chain_whole(
    quick_campaign: Path, tmp_path: Path
) -> None:
    root = tmp_path / "wh"
    ingest([quick_campaign], str(root))
    shutil.rmtree(root)  # made again at the same place: what this process knew of its seals no longer holds
    ingest([quick_campaign], str(root))
    assert check(root).ok
    wh = Warehouse.at(root)
    # Another process seals in between: this one's knowledge of the chain is one seal short.
    (root / "campaigns" / "extra.json").write_text("{}")
    other = "from windscope.store.layout import Warehouse; from windscope.store.seal import seal; import sys; "
    other += "assert seal(Warehouse.at(sys.argv[1]), 'other', keys=('campaigns/extra.json',))"
    subprocess.run([sys.executable, "-c", other, str(root)], check=True)
    (root / "campaigns" / "extra.json").write_text('{"changed": true}')
    latest = seal(wh, "this", keys=("campaigns/extra.json",))
    assert latest is not None and latest.previous == read_chain(wh).seals[-2].sha256
    assert check(root).ok


class _Killed(BaseException):
    """Stands for a SIGKILL at one exact moment (nothing below catches a BaseException)."""


def test_a_rewrite_killed_between_its_rename_and_its_seal_is_sealed_by_the_next_ingest(
    quick_campaign: Path, quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    campaign = Path(shutil.copytree(quick_campaign, tmp_path / "campaign"))
    log = next((campaign / "raw").rglob("*.BIN"))
    log.write_bytes(log.read_bytes()[: int(log.stat().st_size * 0.9)])  # a new version of a committed flight
    root = Path(shutil.copytree(quick_warehouse[0], tmp_path / "wh"))
    real_seal = commit_module.seal

    def killed_after_the_rename(wh: Warehouse, writer: str, **kwargs: Any) -> object:
        # The seal after the catalog commit: the rewritten archive is in place, the seal not written.
        if kwargs.get("tables") == ("catalog",) and any(str(k).endswith(".mcap.next") for k in kwargs.get("keys", ())):
            raise _Killed
        return real_seal(wh, writer, **kwargs)

    monkeypatch.setattr(commit_module, "seal", killed_after_the_rename)
    with pytest.raises(_Killed):
        ingest([campaign], str(root))
    monkeypatch.undo()
    assert not list(root.rglob("*.mcap.next")), "the archive was renamed into place"
    result = check(root)
    assert result.ok, result.problems
    assert any("renamed into place but not sealed yet" in leftover for leftover in result.leftovers)
    ingest([campaign], str(root))
    after = check(root)
    assert after.ok and after.leftovers == (), after


def test_a_data_file_of_a_sealed_commit_that_appeared_after_its_seal_is_found(
    quick_warehouse: tuple[Path, IngestSummary], tmp_path: Path
) -> None:
    root = Path(shutil.copytree(quick_warehouse[0], tmp_path / "wh"))
    wh = Warehouse.at(root)
    imu = read_table(wh, "imu", flights=[("quick-sim", "2021-09-12_f1")])
    ghost = imu.set_column(1, "flight", pa.array(["ghost"] * imu.num_rows))
    write_partition(wh, "imu", ghost, "quick-sim", "ghost")
    data = next((root / "tables" / "imu" / "campaign=quick-sim" / "flight=ghost").glob("*.parquet"))
    aside = data.with_name("aside")
    data.rename(aside)
    seal(wh, "ingest", tables=("imu",))  # its commit is sealed while the file it adds is not there
    aside.rename(data)
    problems = check(root).problems
    assert problems == (
        f"unsealed: {data} is a data file its sealed Delta commit was sealed without; restore it from a backup, or "
        "ingest the raw files into a new warehouse",
    ), problems
