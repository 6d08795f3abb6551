"""Model folders carry SHA256SUMS: every file is verified by load_model and by check, a copy verifies elsewhere,
and coreutils' sha256sum reads the same list.

One small GRU (weights, normaliser, history, splits, calibration) and one polynomial baseline (parameters) are
trained into a copy of the quick warehouse and evaluated with the report inside the GRU's folder (metrics, report
page, figures). Each damage is made in place and undone before the next one.
"""

from __future__ import annotations

import json
import random
import shutil
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from windscope.models.config import ModelConfig, ModelConfigError
from windscope.models.evaluate import evaluate
from windscope.models.registry import UnverifiedModelWarning, list_models, load_model, rewrite_model_folder
from windscope.models.training import train_model
from windscope.store.check import check, check_models
from windscope.store.sums import SUMS

SHA256SUM = shutil.which("sha256sum")
WINDSCOPE = str(Path(sys.executable).with_name("windscope"))
FLIPS_PER_FILE = 50
_SEED = 12
CONFIGS = {
    "gru": ModelConfig(kind="gru", epochs=1, hidden=(8, 4)),
    "polynomial": ModelConfig(kind="polynomial", scope="drag_airspeed"),
}
GRU, POLYNOMIAL = (f"models/{c.id}" for c in CONFIGS.values())


@pytest.fixture(scope="module")
def warehouse(models_warehouse: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of the quick warehouse with an evaluated GRU and an evaluated polynomial baseline under models/."""
    root = tmp_path_factory.mktemp("sums") / "warehouse"
    shutil.copytree(models_warehouse, root)
    gru = train_model(root, CONFIGS["gru"])
    polynomial = train_model(root, CONFIGS["polynomial"])
    for model in (gru, polynomial):
        assert model.directory is not None
        evaluate(root, model.directory, predictions=False)
    return root


def _folder(warehouse: Path, kind: str) -> Path:
    return warehouse / "models" / CONFIGS[kind].id


def _kinds(warehouse: Path) -> dict[str, Path]:
    """One file of every kind a model folder holds, by its path relative to the models folder."""
    gru, polynomial = _folder(warehouse, "gru"), _folder(warehouse, "polynomial")
    figure = sorted((gru / "report").glob("*.png"))[0]
    files = [
        *(gru / name for name in ("weights.pt", "normaliser.json", "config.json", "history.json", "splits.parquet")),
        *(gru / name for name in ("calibration.json", "metrics.json", "MODEL_CARD.md", "report/index.html")),
        figure,
        polynomial / "parameters.json",
    ]
    return {path.relative_to(warehouse / "models").as_posix(): path for path in files}


def _sha256sum(folder: Path, *options: str) -> subprocess.CompletedProcess[str]:
    """coreutils' ``sha256sum --check SHA256SUMS`` in the folder."""
    assert SHA256SUM is not None, "coreutils' sha256sum is needed"
    return subprocess.run(
        [SHA256SUM, "--check", *options, SUMS], cwd=folder, capture_output=True, text=True, check=False
    )


@contextmanager
def _restored(path: Path) -> Iterator[bytes]:
    original = path.read_bytes()
    try:
        yield original
    finally:
        path.write_bytes(original)


def _refused(folder: Path, relative: str) -> None:
    """load_model refuses the folder and names the file."""
    with pytest.raises(ModelConfigError, match="changed after it was written") as raised:
        load_model(folder)
    message = str(raised.value)
    assert "\n" not in message and f"{folder}/{relative}:" in message, message


def _flagged(warehouse: Path, relative: str, *, whole: bool = True) -> None:
    """check (or its model folders' pass alone) fails and names the file first."""
    result = check(warehouse) if whole else check_models(warehouse)
    assert not result.ok and result.problems[0].startswith(f"model: models/{relative} "), result.problems


def test_a_fresh_folder_verifies_with_windscope_and_with_coreutils(warehouse: Path) -> None:
    for kind in ("gru", "polynomial"):
        folder = _folder(warehouse, kind)
        listed = {line.split("  ", 1)[1] for line in (folder / SUMS).read_text().splitlines()}
        present = {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()} - {SUMS}
        assert listed == present and "metrics.json" in listed
        done = _sha256sum(folder, "--strict")
        assert done.returncode == 0, done.stdout + done.stderr
        assert done.stdout.count(": OK") == len(listed)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_model(_folder(warehouse, "gru"))
    result = check(warehouse)
    assert result.ok, result.problems
    assert result.to_dict()["models"] == {"verified": [GRU, POLYNOMIAL], "unverified": []}
    assert {row["files"] for row in list_models(warehouse)} == {"verified"}


def test_every_flipped_bit_of_every_kind_of_file_is_found_by_load_model_and_check(warehouse: Path) -> None:
    rng = random.Random(_SEED)
    found: dict[str, int] = {}
    for relative, path in _kinds(warehouse).items():
        folder = path.parent if path.parent.name != "report" else path.parent.parent
        inside = path.relative_to(folder).as_posix()
        size = path.stat().st_size
        assert size >= FLIPS_PER_FILE, (relative, size)
        offsets = sorted(rng.sample(range(size), FLIPS_PER_FILE))
        with _restored(path) as original:
            for number, offset in enumerate(offsets):
                damaged = bytearray(original)
                damaged[offset] ^= 1 << rng.randrange(8)
                path.write_bytes(bytes(damaged))
                _refused(folder, inside)
                # check_models is the pass check runs on model folders; the whole check (0.4 s of CPU here) once
                # per file.
                _flagged(warehouse, relative, whole=number == 0)
                found[relative] = found.get(relative, 0) + 1
    print(f"\nflips found by both load_model and check: {found}")
    assert found == dict.fromkeys(_kinds(warehouse), FLIPS_PER_FILE)
    assert check(warehouse).ok


def test_flips_in_sha256sums_itself_are_found(warehouse: Path) -> None:
    folder = _folder(warehouse, "gru")
    path = folder / SUMS
    rng = random.Random(_SEED)
    with _restored(path) as original:
        for offset in rng.sample(range(len(original)), FLIPS_PER_FILE):
            damaged = bytearray(original)
            damaged[offset] ^= 1 << rng.randrange(8)
            path.write_bytes(bytes(damaged))
            with pytest.raises(ModelConfigError, match="changed after it was written"):
                load_model(folder)
            assert not check_models(warehouse).ok
    assert check_models(warehouse).ok


def test_truncated_deleted_and_added_files_are_found(warehouse: Path) -> None:
    for relative, path in _kinds(warehouse).items():
        folder = path.parent if path.parent.name != "report" else path.parent.parent
        inside = path.relative_to(folder).as_posix()
        with _restored(path) as original:
            path.write_bytes(original[: len(original) // 2])
            _refused(folder, inside)
            _flagged(warehouse, relative)
            path.unlink()
            _refused(folder, inside)
            _flagged(warehouse, relative)
        stray = path.with_name(f"{path.name}.extra")
        stray.write_bytes(b"not written by windscope")
        try:
            _refused(folder, f"{inside}.extra")
            _flagged(warehouse, f"{relative}.extra")
        finally:
            stray.unlink()
    assert check(warehouse).ok


def test_a_link_in_place_of_a_file_is_found(warehouse: Path, tmp_path: Path) -> None:
    folder = _folder(warehouse, "polynomial")
    path = folder / "parameters.json"
    elsewhere = tmp_path / "parameters.json"
    shutil.copy(path, elsewhere)
    with _restored(path):
        path.unlink()
        path.symlink_to(elsewhere)  # the same bytes, from outside the folder
        with pytest.raises(ModelConfigError, match=r"parameters\.json: is not a regular file"):
            load_model(folder)
        assert not check_models(warehouse).ok
        path.unlink()


def test_a_copy_elsewhere_loads_and_verifies(warehouse: Path, tmp_path: Path) -> None:
    copy = tmp_path / "somewhere" / "my-model"
    shutil.copytree(_folder(warehouse, "gru"), copy)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = load_model(copy)
    assert model.metrics() is not None and model.calibration is not None
    done = _sha256sum(copy, "--strict")
    assert done.returncode == 0, done.stdout
    (copy / "history.json").write_text("[]\n")
    assert _sha256sum(copy, "--quiet").returncode == 1
    _refused(copy, "history.json")


def test_a_folder_without_sums_loads_with_a_warning_until_evaluate_writes_them(warehouse: Path, tmp_path: Path) -> None:
    root = tmp_path / "warehouse"
    shutil.copytree(warehouse, root)
    folder = _folder(root, "polynomial")
    (folder / SUMS).unlink()  # what a folder written before model folders had checksums looks like
    with pytest.warns(UnverifiedModelWarning, match=f"no {SUMS}.*loaded unverified"):
        load_model(folder)
    result = check(root)
    assert result.ok and result.unverified_models == (POLYNOMIAL,)
    assert result.models == (GRU,)
    assert {row["path"]: row["files"] for row in list_models(root)}[str(folder)] == "unverified"
    with pytest.warns(UnverifiedModelWarning):
        evaluate(root, folder, report=False, predictions=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_model(folder)
    assert check(root).models == (GRU, POLYNOMIAL)


def test_a_failed_rewrite_leaves_the_folder_as_it_was(warehouse: Path) -> None:
    folder = _folder(warehouse, "polynomial")
    before = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}

    def half_written(copy: Path) -> None:
        (copy / "metrics.json").write_text("{}\n")
        raise KeyboardInterrupt  # stands for any interruption of the writer

    with pytest.raises(KeyboardInterrupt):
        rewrite_model_folder(folder, half_written)
    assert {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in folder.parent.iterdir() if p.name.startswith(".")) == []
    load_model(folder)


def test_a_rewrite_never_lists_a_file_changed_after_it_was_written(warehouse: Path) -> None:
    folder = _folder(warehouse, "polynomial")
    with _restored(folder / "metrics.json"):
        (folder / "metrics.json").write_text("{}\n")  # changed after the caller loaded and verified the model
        with pytest.raises(ModelConfigError, match=r"metrics\.json: differs from SHA256SUMS"):
            rewrite_model_folder(folder, lambda copy: None)
        _refused(folder, "metrics.json")
    assert sorted(p.name for p in folder.parent.iterdir() if p.name.startswith(".")) == []
    load_model(folder)


def test_check_names_a_model_left_renamed_aside_by_a_killed_swap(warehouse: Path, tmp_path: Path) -> None:
    root = tmp_path / "warehouse"
    shutil.copytree(warehouse, root)
    folder = _folder(root, "polynomial")
    aside = folder.with_name(f".{folder.name}.old-k1ll3d")
    folder.rename(aside)  # the state between the swap's two renames
    result = check(root)
    assert not result.ok
    hidden = f"models/{aside.name}"
    assert result.problems == (
        f"model: {POLYNOMIAL} is missing and {hidden} is its previous version, renamed aside by a model write "
        f"killed before it completed; rename {hidden} to {POLYNOMIAL}",
    )
    aside.rename(folder)
    staging = folder.with_name(f".{folder.name}.x7y8z9")
    shutil.copytree(folder, staging)  # a killed write's staging copy: harmless
    result = check(root)
    assert result.ok and any(staging.name in leftover for leftover in result.leftovers)


def test_the_commands_name_the_damaged_file_in_one_line(warehouse: Path) -> None:
    folder = _folder(warehouse, "gru")
    wh = str(warehouse)

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([WINDSCOPE, *args], capture_output=True, text=True, check=False, timeout=300)

    verified = run("check", "--warehouse", wh, "--json")
    assert verified.returncode == 0, verified.stdout + verified.stderr
    assert json.loads(verified.stdout)["models"]["verified"] == [GRU, POLYNOMIAL]
    assert f"ok: 2 model folders verified: {GRU}, {POLYNOMIAL}" in run("check", "--warehouse", wh).stdout
    with _restored(folder / "normaliser.json") as original:
        (folder / "normaliser.json").write_bytes(original.replace(b"0", b"1", 1))
        checked = run("check", "--warehouse", wh)
        assert checked.returncode == 1 and "Traceback" not in checked.stdout + checked.stderr
        assert checked.stdout.startswith(f"problem: model: {GRU}/normaliser.json differs from SHA256SUMS")
        predicted = run("predict", "--warehouse", wh, "--model", str(folder))
        assert predicted.returncode != 0 and "Traceback" not in predicted.stdout + predicted.stderr
        lines = (predicted.stdout + predicted.stderr).strip().splitlines()
        assert len(lines) == 1 and f"{folder}/normaliser.json: differs from SHA256SUMS" in lines[0], lines
        listed = run("models", "--warehouse", wh)
        assert listed.returncode == 0 and f"damaged: {folder}: normaliser.json: differs" in listed.stdout
    assert run("check", "--warehouse", wh).returncode == 0


_EVALUATE = """
import sys
from windscope.models.evaluate import evaluate
evaluate(sys.argv[1], sys.argv[2], predictions=False, progress=lambda line: print(line, flush=True))
print("done", flush=True)
"""


def test_an_evaluate_killed_at_any_moment_leaves_a_folder_that_verifies(warehouse: Path, tmp_path: Path) -> None:
    """SIGKILLed while it writes the report into the folder's copy, or while it swaps it in: the model folder is
    the old one or the new one, and either verifies (or, killed between the swap's renames, check says how to put
    the old one back)."""
    root = tmp_path / "warehouse"
    shutil.copytree(warehouse, root)
    folder = _folder(root, "polynomial")

    def started() -> tuple[subprocess.Popen[str], float]:
        """An evaluate child, once it started the report (the folder's copy is being written)."""
        child = subprocess.Popen(
            [sys.executable, "-c", _EVALUATE, str(root), str(folder)], stdout=subprocess.PIPE, text=True
        )
        assert child.stdout is not None
        while (line := child.stdout.readline()) and "writing the report" not in line:
            pass
        return child, time.monotonic()

    child, start = started()
    assert child.communicate(timeout=300)[0].strip().endswith("done")
    span = time.monotonic() - start  # from the report's start to the end, swap included
    outcomes: dict[str, int] = {}
    for fraction in (0.0, 0.1, 0.3, 0.5, 0.7, 0.85, 0.95, 1.0, 1.05):
        child, start = started()
        time.sleep(max(0.0, start + fraction * span - time.monotonic()))
        child.send_signal(signal.SIGKILL)
        child.communicate(timeout=120)
        result = check(root)
        if folder.is_dir():
            load_model(folder)
            assert result.ok, (fraction, result.problems)
            outcome = "finished" if child.returncode == 0 else "killed, folder verifies"
        else:
            assert result.problems[0].startswith(f"model: {POLYNOMIAL} is missing"), result.problems
            next(folder.parent.glob(f".{folder.name}.old-*")).rename(folder)
            outcome = "killed between the renames"
        for leftover in folder.parent.glob(f".{folder.name}.*"):
            shutil.rmtree(leftover)
        outcomes[outcome] = outcomes.get(outcome, 0) + 1
    print(f"\nevaluate SIGKILLed over the {span:.2f} s from its report's start to its end: {outcomes}")
    assert outcomes.get("killed, folder verifies", 0) >= 3
