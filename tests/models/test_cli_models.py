"""The train, predict, models and identify commands: JSON contracts and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

WINDSCOPE = str(Path(sys.executable).with_name("windscope"))


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([WINDSCOPE, *args], capture_output=True, text=True, check=False, timeout=300)


def test_train_predict_models_identify(writable_warehouse: Path) -> None:
    wh = str(writable_warehouse)
    trained = _run("train", "--warehouse", wh, "--model", "ann", "--epochs", "1", "--json")
    assert trained.returncode == 0, trained.stderr
    result = json.loads(trained.stdout)
    assert result["model"] == "ann_hybrid_rpm"
    assert Path(result["model_dir"]) == writable_warehouse / "models" / "ann_hybrid_rpm"
    assert result["examples"]["train"] > 0 and result["validation_rmse"] > 0

    predicted = _run("predict", "--warehouse", wh, "--model", result["model_dir"], "--json")
    assert predicted.returncode == 0, predicted.stderr
    summary = json.loads(predicted.stdout)
    assert summary["model"] == "ann_hybrid_rpm" and summary["rows"] > 0 and len(summary["flights"]) == 3

    listed = _run("models", "--warehouse", wh, "--json")
    assert [m["model"] for m in json.loads(listed.stdout)] == ["ann_hybrid_rpm"]
    table = _run("models", "--warehouse", wh)
    assert "ann_hybrid_rpm" in table.stdout

    identified = _run("identify", "--warehouse", wh, "--json")
    assert identified.returncode == 0, identified.stderr
    found = json.loads(identified.stdout)
    assert found["thrust_constant"]["campaign_value"] == 3.41e-05
    human = _run("identify", "--warehouse", wh)
    assert "thrust constant k =" in human.stdout and "campaign.toml" in human.stdout


def test_errors_are_one_line(tmp_path: Path, writable_warehouse: Path) -> None:
    missing = _run("predict", "--warehouse", str(writable_warehouse), "--model", str(tmp_path / "none"))
    assert missing.returncode == 1 and "no model here" in missing.stderr and "Traceback" not in missing.stderr
    wrong = _run("train", "--warehouse", str(writable_warehouse), "--model", "svm")
    assert wrong.returncode == 1 and "model kind 'svm' unknown" in wrong.stderr
    empty = _run("models", "--warehouse", str(tmp_path))
    assert empty.returncode == 0 and "no trained models" in empty.stdout
