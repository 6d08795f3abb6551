"""Every command turns damaged, missing or mismatched inputs into one line on stderr and exit code 1.

The line is ``error: <what>, <where>, <what to do>``; never a traceback. The commands run in this process
through the console entry point :func:`windscope.cli.main`, as the installed ``windscope`` script runs them.
"""

from __future__ import annotations

import shutil
import sys
from collections.abc import Iterator
from pathlib import Path

import polars as pl
import pytest

from windscope.cli import main
from windscope.store.ingest import ingest


@pytest.fixture(scope="module")
def warehouse(quick_campaign: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    root = tmp_path_factory.mktemp("cli-errors") / "warehouse"
    ingest([quick_campaign], str(root))
    yield root


def _run(args: list[str], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> tuple[int, str]:
    """Exit code and stderr of one command (stdout is checked for tracebacks, then dropped)."""
    monkeypatch.setattr(sys, "argv", ["windscope", *args])
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:
        main()
    captured = capsys.readouterr()
    assert "Traceback" not in captured.out + captured.err, args
    return int(stop.value.code or 0), captured.err


def _assert_one_line(args: list[str], err: str, code: int, *expected: str) -> None:
    assert code == 1, (args, err)
    assert err.count("\n") == 1 and err.startswith("error: "), (args, err)
    for text in expected:
        assert text in err, (args, err)


def _damaged_copy(warehouse: Path, tmp_path: Path, how: str) -> Path:
    root = Path(shutil.copytree(warehouse, tmp_path / f"wh-{how}"))
    victim = sorted((root / "tables" / "imu").rglob("*.parquet"))[0]
    data = bytearray(victim.read_bytes())
    if how == "truncated":
        victim.write_bytes(bytes(data[: len(data) // 2]))
    else:
        for offset in (len(data) - 12, len(data) - 30, len(data) // 2):
            data[offset] ^= 0x5A
        victim.write_bytes(bytes(data))
    return root


@pytest.mark.parametrize("how", ["truncated", "bit-flipped"])
def test_damaged_table_files_reach_the_user_as_one_line(
    warehouse: Path, tmp_path: Path, how: str, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    root = str(_damaged_copy(warehouse, tmp_path, how))
    for args in (
        ["export", "--warehouse", root, "--out", str(tmp_path / "out")],
        ["views", "--warehouse", root],
        ["sync", "--warehouse", root],
    ):
        code, err = _run(args, capsys, monkeypatch)
        _assert_one_line(args, err, code, f"in the warehouse {root}", f"windscope check --warehouse {root}")
    code, _ = _run(["check", "--warehouse", root], capsys, monkeypatch)
    assert code == 1  # check names the altered file itself (tests/store/test_check_export.py)


def test_a_damaged_delta_log_reaches_the_user_as_one_line(
    warehouse: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    root = Path(shutil.copytree(warehouse, tmp_path / "wh"))
    entry = sorted((root / "catalog" / "_delta_log").glob("*.json"))[0]
    entry.write_text("{not json\n")
    for args in (
        ["catalog", "--warehouse", str(root)],
        ["export", "--warehouse", str(root), "--out", str(tmp_path / "o")],
    ):
        code, err = _run(args, capsys, monkeypatch)
        _assert_one_line(args, err, code, str(root))


def test_a_truth_file_without_a_column_is_one_line(
    warehouse: Path,
    quick_campaign: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    root = Path(shutil.copytree(warehouse, tmp_path / "wh"))
    campaign = Path(shutil.copytree(quick_campaign, tmp_path / "campaign"))
    truth = campaign / "truth" / "wind.parquet"
    pl.read_parquet(truth).drop("wind_n").write_parquet(truth)
    args = ["views", "--warehouse", str(root), "--truth", str(campaign)]
    code, err = _run(args, capsys, monkeypatch)
    _assert_one_line(args, err, code, f"{truth}: the truth file lacks column(s) wind_n", "leave out --truth")


def test_missing_and_unwritable_paths_are_one_line(
    warehouse: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    cases = [
        (["info", str(tmp_path / "none.bin")], [str(tmp_path / "none.bin")]),
        (["simulate", "/proc/windscope-campaign", "--quick"], ["/proc/windscope-campaign", "check the path"]),
        (["ingest", str(tmp_path / "none"), "--warehouse", str(tmp_path / "wh")], [str(tmp_path / "none")]),
        (
            ["export", "--warehouse", str(warehouse), "--out", "/proc/windscope-export"],
            ["/proc/windscope-export: cannot write an export here", "choose a writable --out"],
        ),
    ]
    for args, expected in cases:
        code, err = _run(args, capsys, monkeypatch)
        _assert_one_line(args, err, code, *expected)
