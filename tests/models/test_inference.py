"""Batched inference paths against their plain definitions: the hand-written GRU and LSTM passes against ``nn.GRU`` and
``nn.LSTM``, the chunked ANN against its module, the GP's chunked predictive mean against the kernel of training;
outputs that do not depend on the thread count; missing inputs; the precision settings."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest
import torch

from windscope.models.config import ModelConfig, ModelConfigError
from windscope.models.data import LearningSet, learning_sets
from windscope.models.gpr import GPREstimator, _rq, fit_gpr
from windscope.models.inference import CHUNKS, GP_BLOCK, PRECISIONS, network_forward, run_chunks
from windscope.models.networks import NetworkEstimator, RecurrentNet
from windscope.models.registry import Estimator
from windscope.models.training import fit


@cache
def _trained(warehouse: Path, kind: str) -> tuple[Estimator, LearningSet]:
    """A briefly trained estimator of the quick campaign and its validation set (trained once per kind)."""
    if kind == "gpr":
        config = ModelConfig(kind="gpr", active_set=300, gpr_steps=30)
    else:
        config = ModelConfig(kind=kind, epochs=1)
    train, validation, _ = learning_sets(warehouse, config)
    return fit(config, train, validation)[0], validation


def _windows(validation: LearningSet, at_least: int) -> np.ndarray:
    """Validation windows repeated to more than ``at_least`` (several chunks), with the last chunk a partial one."""
    repeats = at_least // validation.size + 1
    return np.concatenate([validation.windows] * repeats)[: at_least + 37]


def _module_outputs(estimator: NetworkEstimator, windows: np.ndarray) -> np.ndarray:
    """The network module itself (nn.GRU, nn.LSTM, nn.Sequential) on the whole array, scaled back to m/s."""
    with torch.inference_mode():
        scaled = estimator.net(estimator.scaled_inputs(windows)).double().numpy()
    return estimator.normaliser.restore(scaled)


@pytest.mark.parametrize("kind", ["gru", "lstm", "ann"])
def test_network_fast_path_equals_the_module_to_float32_rounding(models_warehouse: Path, kind: str) -> None:
    estimator, validation = _trained(models_warehouse, kind)
    assert isinstance(estimator, NetworkEstimator) and estimator.precision == "float32"
    windows = _windows(validation, 2 * CHUNKS[kind])
    fast = estimator.outputs(windows)
    exact = _module_outputs(estimator, windows)
    assert np.isfinite(fast).all()
    # float32 outputs of a few m/s: rounding is ~1e-6 m/s; a wrong gate or bias would be off by ~0.1.
    np.testing.assert_allclose(fast, exact, atol=2e-5, rtol=0)
    assert np.abs(exact - exact.mean(axis=0)).max() > 0.1  # the outputs vary: not a comparison of constants


@pytest.mark.parametrize("cell", ["gru", "lstm"])
@pytest.mark.parametrize(("features", "hidden", "steps", "batch"), [(17, (90, 48), 10, 1), (3, (5, 7), 4, 33)])
def test_recurrent_pass_equals_the_module_in_other_shapes_and_with_large_biases(
    cell: str, features: int, hidden: tuple[int, int], steps: int, batch: int
) -> None:
    torch.manual_seed(3)
    net = RecurrentNet(cell, features, hidden).eval()
    with torch.no_grad():
        for name, value in net.named_parameters():
            if "bias" in name:
                value.uniform_(-2.0, 2.0)  # the biases visibly move the outputs (the GRU's b_hn inside r * (...))
    x = torch.randn(batch, steps, features)
    with torch.inference_mode():
        exact = net(x)
        without_biases = RecurrentNet(cell, features, hidden).eval()
        without_biases.load_state_dict(net.state_dict())
        for name, value in without_biases.named_parameters():
            if "bias" in name:
                value.zero_()
        assert (without_biases(x) - exact).abs().max() > 0.05
    torch.testing.assert_close(network_forward(net)(x), exact, atol=1e-5, rtol=0)


@pytest.mark.parametrize("kind", ["gru", "lstm", "ann", "gpr"])
def test_outputs_do_not_depend_on_the_thread_count(models_warehouse: Path, kind: str) -> None:
    estimator, validation = _trained(models_warehouse, kind)
    assert isinstance(estimator, NetworkEstimator | GPREstimator)
    windows = _windows(validation, 3 * CHUNKS[kind])
    runs = []
    for workers in (1, 2, 3, 1):
        estimator.workers = workers
        runs.append(estimator.outputs(windows))
    estimator.workers = None
    for other in runs[1:]:
        np.testing.assert_array_equal(other, runs[0])


def test_gru_bfloat16_is_close_to_float32_but_not_equal(models_warehouse: Path) -> None:
    estimator, validation = _trained(models_warehouse, "gru")
    assert isinstance(estimator, NetworkEstimator)
    windows = _windows(validation, 1100)
    single = estimator.outputs(windows)
    estimator.precision = "bfloat16"
    try:
        half = estimator.outputs(windows)
    finally:
        estimator.precision = "float32"
    difference = np.abs(half - single)
    assert difference.max() > 1e-6  # the products really were rounded to bfloat16
    assert difference.max() < 0.05  # m/s: small against the model's error (~0.2 m/s)


def _exact_gpr_outputs(estimator: GPREstimator, windows: np.ndarray) -> np.ndarray:
    """m + k(x, active) @ K^-1 (y - m) in float64 with the training kernel, scaled back to m/s."""
    x = estimator._features(windows)
    s = estimator.state
    with torch.no_grad():
        scaled = (_rq(x, s["active"], s) @ s["weights"] + s["mean"]).numpy()
    return estimator.normaliser.restore(scaled)


def test_gpr_mean_equals_the_training_kernels_mean(models_warehouse: Path) -> None:
    config = ModelConfig(kind="gpr", active_set=300, gpr_steps=30)
    train, validation, _ = learning_sets(models_warehouse, config)
    estimator = fit_gpr(config, train.windows, train.wind)
    assert estimator.precision == "float32"
    windows = _windows(validation, 2 * CHUNKS["gpr"])  # three chunks, the last one ending in a partial kernel block
    assert windows.shape[0] % CHUNKS["gpr"] % GP_BLOCK != 0
    exact = _exact_gpr_outputs(estimator, windows)
    assert np.abs(exact).max() > 0.1  # the comparison is not between two zeros
    single = estimator.outputs(windows)
    np.testing.assert_allclose(single, exact, atol=1e-2, rtol=0)
    estimator.precision = "float64"
    double = estimator.outputs(windows)
    np.testing.assert_allclose(double, exact, atol=1e-9, rtol=0)
    assert np.abs(single - double).max() > 1e-9  # float32 really computed in float32


@pytest.mark.parametrize("kind", ["gru", "lstm", "ann", "gpr"])
def test_nan_only_for_windows_with_a_missing_input_and_the_others_unchanged(models_warehouse: Path, kind: str) -> None:
    estimator, validation = _trained(models_warehouse, kind)
    window = estimator.config.window
    windows = validation.windows[:50].copy()
    expected = estimator.outputs(windows)
    windows[7, window - 2, 0] = np.nan  # the T-1 row: every model reads it
    windows[9, window - 2, 3] = np.inf
    out = estimator.outputs(windows)
    assert np.isnan(out[[7, 9]]).all()
    others = np.setdiff1d(np.arange(50), [7, 9])
    # A window with a gap is computed on zeros and discarded: every other row's arithmetic stays the same.
    np.testing.assert_array_equal(out[others], expected[others])


def test_an_unknown_precision_is_a_one_line_error(models_warehouse: Path) -> None:
    for kind, wrong in (("gru", "float16"), ("lstm", "bfloat16"), ("gpr", "bfloat16")):
        estimator, validation = _trained(models_warehouse, kind)
        assert isinstance(estimator, NetworkEstimator | GPREstimator)
        estimator.precision = wrong
        try:
            with pytest.raises(ModelConfigError, match=f"precision '{wrong}' is not available for {kind} inference"):
                estimator.outputs(validation.windows[:3])
        finally:
            estimator.precision = PRECISIONS[kind][0]


def test_run_chunks_covers_every_slice_once_and_raises_the_first_failure() -> None:
    seen: list[tuple[int, int]] = []
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        run_chunks(1000, 64, lambda a, b: seen.append((a, b)), workers=3)
        assert torch.get_num_threads() == 2  # the caller's torch threads are given back
    finally:
        torch.set_num_threads(before)
    assert sorted(seen) == [(a, min(a + 64, 1000)) for a in range(0, 1000, 64)]

    def fail(start: int, stop: int) -> None:
        if start == 128:
            raise ValueError("chunk 128")

    with pytest.raises(ValueError, match="chunk 128"):
        run_chunks(1000, 64, fail, workers=2)
    run_chunks(0, 64, lambda a, b: seen.append((-1, -1)), workers=2)
    assert (-1, -1) not in seen
