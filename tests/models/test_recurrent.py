"""The training GRU layer (models/recurrent.py) against ``nn.GRU``: same outputs, same gradients, and a network
trained through it is an ordinary ``nn.GRU`` state_dict."""

from __future__ import annotations

import pytest
import torch

from windscope.models.config import ModelConfig
from windscope.models.networks import build_network
from windscope.models.recurrent import gru_layer


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_outputs_and_every_gradient_equal_autograd_through_nn_gru(dtype: torch.dtype) -> None:
    torch.manual_seed(0)
    layer = torch.nn.GRU(7, 5, batch_first=True).to(dtype)
    x = torch.randn(4, 6, 7, dtype=dtype, requires_grad=True)
    expected, _ = layer(x)
    mine = gru_layer(layer, x)
    tolerance = 1e-12 if dtype == torch.float64 else 1e-5
    assert torch.allclose(mine, expected, atol=tolerance, rtol=0)
    upstream = torch.randn_like(expected)
    wrt = [x, *layer.parameters()]
    for theirs, ours in zip(
        torch.autograd.grad(expected, wrt, upstream), torch.autograd.grad(mine, wrt, upstream), strict=True
    ):
        assert torch.allclose(ours, theirs, atol=tolerance, rtol=0)


def test_gradcheck_in_double_precision() -> None:
    torch.manual_seed(1)
    layer = torch.nn.GRU(3, 4, batch_first=True).double()
    x = torch.randn(2, 5, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda inputs: gru_layer(layer, inputs), (x,))


def _graph_names(node: object) -> set[str]:
    names, stack = set(), [node]
    while stack:
        current = stack.pop()
        if current is not None:
            names.add(type(current).__name__)
            stack.extend(child for child, _ in current.next_functions)  # type: ignore[attr-defined]
    return names


def test_the_network_uses_it_only_for_training_steps_and_both_paths_agree() -> None:
    net = build_network(ModelConfig(kind="gru", hidden=(9, 4)))
    x = torch.randn(3, 10, 17)
    net.train()
    trained_path = net(x)
    assert "_GRULayerBackward" in _graph_names(trained_path.grad_fn)
    net.eval()
    with torch.no_grad():
        plain = net(x)
    assert torch.allclose(trained_path.detach(), plain, atol=1e-6, rtol=0)
    assert set(net.state_dict()) >= {"first.weight_ih_l0", "first.weight_hh_l0", "second.bias_hh_l0"}
