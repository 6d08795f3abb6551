"""Batched inference paths against their plain definitions: the GPR's blocked predictive mean against the kernel of
training, and the networks' missing-input handling after the one-pass scaling."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from windscope.models.config import ModelConfig
from windscope.models.data import learning_sets
from windscope.models.gpr import GPREstimator, _rq, fit_gpr
from windscope.models.training import fit


def _exact_gpr_outputs(estimator: GPREstimator, windows: np.ndarray) -> np.ndarray:
    """m + k(x, active) @ K^-1 (y - m) in float64 with the training kernel, scaled back to m/s."""
    x = estimator._features(windows)
    s = estimator.state
    with torch.no_grad():
        scaled = (_rq(x, s["active"], s) @ s["weights"] + s["mean"]).numpy()
    return estimator.normaliser.restore(scaled)


def test_gpr_blocked_mean_equals_the_training_kernels_mean(models_warehouse: Path) -> None:
    config = ModelConfig(kind="gpr", active_set=300, gpr_steps=30)
    train, validation, _ = learning_sets(models_warehouse, config)
    estimator = fit_gpr(config, train.windows, train.wind)
    fast = estimator.outputs(validation.windows)
    exact = _exact_gpr_outputs(estimator, validation.windows)
    assert validation.size > 256  # more than one block
    np.testing.assert_allclose(fast, exact, atol=1e-9, rtol=0)
    assert np.abs(exact).max() > 0.1  # the comparison is not between two zeros


def test_gpr_and_network_give_nan_only_for_windows_with_a_missing_input(models_warehouse: Path) -> None:
    for config in (ModelConfig(kind="gpr", active_set=100, gpr_steps=5), ModelConfig(kind="ann", epochs=1)):
        train, validation, _ = learning_sets(models_warehouse, config)
        estimator = fit(config, train, validation)[0]
        windows = validation.windows[:50].copy()
        expected = estimator.outputs(windows)
        windows[7, config.window - 2, 0] = np.nan  # the T-1 row: every model reads it
        windows[9, config.window - 2, 3] = np.inf
        out = estimator.outputs(windows)
        assert np.isnan(out[[7, 9]]).all()
        others = np.setdiff1d(np.arange(50), [7, 9])
        # Products blocked differently (two rows fewer) may round differently in the last bits.
        np.testing.assert_allclose(out[others], expected[others], atol=1e-9, rtol=0)
