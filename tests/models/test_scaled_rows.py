"""Scaling window arrays straight into the network's input (:func:`scale_rows_into`, the batched inference path)
against the encoder and the normaliser it stands for: the same values bit for bit, for every scope, with missing
inputs."""

from __future__ import annotations

import numpy as np
import pytest

from windscope.models.config import SCOPES, ModelConfig
from windscope.models.encoding import Normaliser, encode_rows, encoded_names, scale_rows_into


def _windows_and_normaliser(config: ModelConfig, count: int) -> tuple[np.ndarray, Normaliser]:
    """Windows of the config's columns on unlike scales (yaw an angle), two values missing, and a normaliser
    fitted on them before."""
    rng = np.random.default_rng(7)
    columns = len(config.columns)
    windows = rng.normal(size=(count, config.window, columns)) * rng.uniform(0.01, 300.0, size=columns)
    if "yaw" in config.columns:
        windows[..., config.columns.index("yaw")] = rng.uniform(-np.pi, np.pi, size=(count, config.window))
    normaliser = Normaliser.fit(encoded_names(config), encode_rows(windows, config), rng.normal(size=(count, 2)))
    windows[3, 1, 0] = np.nan
    windows[count - 1, config.window - 2, len(config.inputs) - 1] = np.inf
    return windows, normaliser


@pytest.mark.parametrize("scope", SCOPES)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_scaled_windows_are_the_encoders_and_normalisers_values_bit_for_bit(scope: str, dtype: type) -> None:
    config = ModelConfig(kind="ann", scope=scope)
    windows, normaliser = _windows_and_normaliser(config, 301)
    with np.errstate(invalid="ignore"):  # cos and sin of an infinite yaw: NaN in both
        expected = normaliser.inputs(encode_rows(windows, config)).astype(dtype)
        out = np.empty(expected.shape, dtype=dtype)
        scale_rows_into(windows, config, normaliser, out)
    np.testing.assert_array_equal(out, expected)
    assert np.isnan(out[3]).any() and np.isfinite(out[4]).all()


@pytest.mark.parametrize("scope", SCOPES)
def test_scaled_target_rows_of_a_strided_view_are_the_same_values(scope: str) -> None:
    config = ModelConfig(kind="gpr", scope=scope)
    windows, normaliser = _windows_and_normaliser(config, 301)
    rows = windows[:, config.window - 2, :]  # one row per example, a strided view
    with np.errstate(invalid="ignore"):
        expected = normaliser.inputs(encode_rows(rows, config))
        out = np.empty(expected.shape)
        scale_rows_into(rows, config, normaliser, out)
    np.testing.assert_array_equal(out, expected)


def test_an_output_that_is_not_one_block_is_refused_not_left_unwritten() -> None:
    config = ModelConfig(kind="ann")
    windows, normaliser = _windows_and_normaliser(config, 20)
    scattered = np.empty((len(encoded_names(config)), config.window, 20), dtype=np.float32).T
    with pytest.raises(ValueError), np.errstate(invalid="ignore"):
        scale_rows_into(windows, config, normaliser, scattered)
