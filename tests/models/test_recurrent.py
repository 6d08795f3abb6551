"""The GRU training step (models/recurrent.py) against autograd through ``nn.GRU``: the same loss, the same gradient in
every parameter, in one and two layers, and a network trained through it is an ordinary ``nn.GRU`` state_dict."""

from __future__ import annotations

import itertools

import pytest
import torch

from windscope.models.config import ModelConfig
from windscope.models.networks import RecurrentNet, build_network
from windscope.models.recurrent import GRUTrainingStep


def _autograd_loss_and_gradients(
    layers: list[torch.nn.GRU], head: torch.nn.Linear, x: torch.Tensor, y: torch.Tensor
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    state = x
    for layer in layers:
        state, _ = layer(state)
    loss = torch.nn.functional.mse_loss(head(state[:, -1]), y)
    parameters = [p for module in (*layers, head) for p in module.parameters()]
    return loss.detach(), list(torch.autograd.grad(loss, parameters))


@pytest.mark.parametrize(("dtype", "tolerance"), [(torch.float64, 1e-13), (torch.float32, 1e-6)])
@pytest.mark.parametrize("sizes", [(7, 5), (7, 6, 3)])
def test_loss_and_every_gradient_equal_autograd_through_nn_gru(
    dtype: torch.dtype, tolerance: float, sizes: tuple[int, ...]
) -> None:
    torch.manual_seed(0)
    layers = [torch.nn.GRU(a, b, batch_first=True).to(dtype) for a, b in itertools.pairwise(sizes)]
    head = torch.nn.Linear(sizes[-1], 2).to(dtype)
    x = torch.randn(4, 6, sizes[0], dtype=dtype)
    y = torch.randn(4, 2, dtype=dtype)
    expected_loss, expected = _autograd_loss_and_gradients(layers, head, x, y)
    loss = GRUTrainingStep(layers, head)(x, y)
    assert torch.allclose(loss, expected_loss, atol=tolerance, rtol=0)
    parameters = [p for module in (*layers, head) for p in module.parameters()]
    assert len(parameters) == len(expected)
    for parameter, theirs in zip(parameters, expected, strict=True):
        assert parameter.grad is not None and parameter.grad.shape == theirs.shape
        assert torch.allclose(parameter.grad, theirs, atol=tolerance, rtol=0)


def test_a_single_step_window_and_a_batch_of_one() -> None:
    torch.manual_seed(2)
    layers = [torch.nn.GRU(3, 4, batch_first=True).double(), torch.nn.GRU(4, 2, batch_first=True).double()]
    head = torch.nn.Linear(2, 2).double()
    for shape in ((1, 5, 3), (3, 1, 3)):
        x, y = torch.randn(*shape, dtype=torch.float64), torch.randn(shape[0], 2, dtype=torch.float64)
        expected_loss, expected = _autograd_loss_and_gradients(layers, head, x, y)
        assert torch.allclose(GRUTrainingStep(layers, head)(x, y), expected_loss, atol=1e-13, rtol=0)
        parameters = [p for module in (*layers, head) for p in module.parameters()]
        for parameter, theirs in zip(parameters, expected, strict=True):
            assert parameter.grad is not None
            assert torch.allclose(parameter.grad, theirs, atol=1e-13, rtol=0)


def test_the_same_batch_gives_bitwise_the_same_gradients() -> None:
    net = build_network(ModelConfig(kind="gru", hidden=(9, 4)))
    assert isinstance(net, RecurrentNet)
    step = GRUTrainingStep((net.first, net.second), net.head)  # type: ignore[arg-type]
    x, y = torch.randn(30, 10, 17), torch.randn(30, 2)
    step(x, y)
    first = [p.grad.clone() for p in net.parameters() if p.grad is not None]
    step(x, y)
    assert all(torch.equal(a, p.grad) for a, p in zip(first, net.parameters(), strict=True))


def test_only_the_layers_it_implements_are_taken() -> None:
    head = torch.nn.Linear(4, 2)
    for layer in (
        torch.nn.GRU(3, 4, num_layers=2, batch_first=True),
        torch.nn.GRU(3, 4),
        torch.nn.GRU(3, 4, bias=False, batch_first=True),
    ):
        with pytest.raises(ValueError, match="one-layer, unidirectional, batch-first"):
            GRUTrainingStep([layer], head)


def test_the_trained_weights_are_a_plain_nn_gru_state_dict() -> None:
    net = build_network(ModelConfig(kind="gru", hidden=(9, 4)))
    assert isinstance(net, RecurrentNet)
    step = GRUTrainingStep((net.first, net.second), net.head)  # type: ignore[arg-type]
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-2)
    x, y = torch.randn(30, 10, 17), torch.randn(30, 2)
    losses = []
    for _ in range(20):
        losses.append(float(step(x, y)))
        optimiser.step()
    assert losses[-1] < losses[0]
    again = build_network(ModelConfig(kind="gru", hidden=(9, 4)))
    again.load_state_dict(net.state_dict())
    assert set(net.state_dict()) >= {"first.weight_ih_l0", "first.weight_hh_l0", "second.bias_hh_l0", "head.weight"}
    with torch.no_grad():
        assert torch.equal(again(x), net(x))
