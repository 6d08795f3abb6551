"""Model configs: ids, inputs per scope, checks with one-line errors, JSON round trip."""

from __future__ import annotations

import pytest

from windscope.models.config import ModelConfig, ModelConfigError, input_columns, raw_columns


def test_ids_name_the_model_and_its_data_choices() -> None:
    assert ModelConfig(kind="gru").id == "gru_hybrid_rpm"
    assert ModelConfig(kind="lstm", scope="pure", rpm=False).id == "lstm_pure_norpm"
    assert ModelConfig(kind="constant_drag", scope="drag_airspeed").id == "constant_drag"
    assert ModelConfig(kind="constant_drag", scope="drag_airspeed", drag_area=None, rpm=False).id == (
        "constant_drag_fitted_norpm"
    )
    assert (
        ModelConfig(kind="gru", rotations=1, cells=0, target="convection").id == "gru_hybrid_rpm_rot1_cells0_convection"
    )
    assert ModelConfig(kind="gru", name="mine").id == "mine"


def test_scopes_follow_the_thesis_table() -> None:
    assert input_columns("drag_airspeed", True) == ("drag_e", "drag_n", "drag_u", "roll", "pitch", "yaw")
    assert input_columns("drag_airspeed", False) == ("drag_qs_e", "drag_qs_n", "roll", "pitch", "yaw")
    assert "rpm_1" in input_columns("pure", True) and "rpm_1" not in input_columns("pure", False)
    assert not any(c.startswith("drag") for c in input_columns("pure", True))
    hybrid = input_columns("hybrid", True)
    assert {"drag_e", "vel_e", "acc_e", "rpm_4", "yaw"} <= set(hybrid)
    # The wind triangle needs the horizontal ground velocity even when it is not an input.
    assert raw_columns("drag_airspeed", True)[-2:] == ("vel_e", "vel_n")
    assert raw_columns("hybrid", True) == hybrid


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"kind": "transformer"}, "model kind 'transformer' unknown"),
        ({"kind": "gru", "scope": "everything"}, "scope 'everything' unknown"),
        ({"kind": "polynomial", "scope": "hybrid"}, "polynomial is a drag->airspeed model"),
        ({"kind": "gru", "target": "truth"}, "target 'truth' unknown"),
        ({"kind": "gru", "window": 1}, "window out of range"),
        ({"kind": "gru", "cells": -1}, "cells must be 0"),
        ({"kind": "constant_drag", "scope": "drag_airspeed", "drag_area": 0.0}, "drag_area"),
    ],
)
def test_impossible_configs_are_refused(changes: dict[str, object], message: str) -> None:
    with pytest.raises(ModelConfigError, match=message):
        ModelConfig(**changes)  # type: ignore[arg-type]


def test_json_round_trip_and_unknown_keys() -> None:
    config = ModelConfig(kind="lstm", scope="drag_windspeed", rpm=False, hidden=(20, 10), epochs=3, seed=7)
    assert ModelConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ModelConfigError, match=r"x\.json: unknown key"):
        ModelConfig.from_dict({**config.to_dict(), "dropout": 0.1}, "x.json")
    with pytest.raises(ModelConfigError, match="key 'kind' missing"):
        ModelConfig.from_dict({"scope": "hybrid"}, "x.json")
