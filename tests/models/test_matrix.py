"""The comparison matrix: the thesis' configs, and one table in Markdown and JSON."""

from __future__ import annotations

import json
from pathlib import Path

from windscope.models.config import ModelConfig
from windscope.models.matrix import matrix_configs, run_matrix


def test_the_matrix_covers_the_thesis_comparison() -> None:
    configs = matrix_configs(epochs=3)
    ids = [c.id for c in configs]
    assert len(ids) == len(set(ids)) == 4 * 4 * 2 + 3 * 2 + 2 * 2
    assert {"gru_hybrid_rpm", "gpr_pure_norpm", "constant_drag", "constant_drag_fitted_norpm", "polynomial"} <= set(ids)
    assert {"lstm_hybrid_rpm_rot1", "gru_hybrid_rpm_rot1_cells0"} <= set(ids)
    assert all(c.epochs == 3 for c in configs if c.kind in ("gru", "lstm", "ann"))


def test_a_small_matrix_writes_one_table(writable_warehouse: Path, tmp_path: Path) -> None:
    configs = [
        ModelConfig(kind="polynomial", scope="drag_airspeed"),
        ModelConfig(kind="ann", epochs=1, hidden=(8, 4)),
        ModelConfig(kind="ann", epochs=1, hidden=(8, 4), rotations=1, name="ann_unrotated"),
    ]
    result = run_matrix(writable_warehouse, configs=configs, out=tmp_path)
    assert [r["model"] for r in result["rows"]] == ["polynomial", "ann_hybrid_rpm", "ann_unrotated"]
    assert result["rows"][2]["training_set"].startswith("rebuilt in memory: 1 rotations")
    for row in result["rows"]:
        assert row["validation"]["reference"]["rmse"] > 0 and row["test"]["truth"]["rmse"] > 0
    markdown = (tmp_path / "comparison.md").read_text()
    assert markdown.count("\n") == 2 + len(configs) and "| ann_unrotated |" in markdown
    assert json.loads((tmp_path / "comparison.json").read_text())["rows"][0]["model"] == "polynomial"
