"""A GRU layer for training whose forward and backward loops run in TorchScript, not through autograd per step.

Why: at the thesis' mini-batch of 30, a training step of the 90/48-unit GRU is a few milliseconds of tiny matrix
products (30 x 90 by 90 x 270), and most of the time went to dispatching ~1,000 small autograd operations per step
(``nn.GRU``'s CPU kernel records every gate of every time step). Here one :class:`torch.autograd.Function` per layer
runs the whole window forward in a scripted loop, keeps the gate activations, and back-propagates through time by
hand: the recurrent products step by step, the weight gradients of all steps in one product each. The arithmetic is
``nn.GRU``'s (gate order r, z, n; ``n = tanh(W_in x + b_in + r * (W_hn h + b_hn))``, ``h' = (1 - z) n + z h``), on
``nn.GRU``'s own parameters, so the trained weights are an ordinary ``nn.GRU`` state_dict; the gradients agree
with autograd's to float rounding (tests/models/test_recurrent.py).

TorchScript is deprecated in torch 2.13; it is used because it is the one way in torch to run such a loop without
the Python interpreter between operations (``torch.compile`` gave no gain here and needs a minute to compile).
"""

from __future__ import annotations

import functools
import warnings
from typing import Any

import torch

__all__ = ["gru_layer"]


def _forward(
    x: torch.Tensor, w_ih: torch.Tensor, w_hh: torch.Tensor, b_ih: torch.Tensor, b_hh: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(batch, steps, features) -> outputs (batch, steps, H) and per step r|z, n and W_hn h + b_hn (steps, batch, .)."""
    batch, steps = x.shape[0], x.shape[1]
    hidden = w_hh.shape[1]
    # One product for the input side of every step; the recurrent side needs the previous state.
    gi = torch.addmm(b_ih, x.reshape(batch * steps, -1), w_ih.t()).view(batch, steps, 3 * hidden).transpose(0, 1)
    w_hh_t = w_hh.t().contiguous()  # a contiguous right operand: the small products are ~30 % faster
    h = x.new_zeros(batch, hidden)
    outs: list[torch.Tensor] = []
    rzs: list[torch.Tensor] = []
    ns: list[torch.Tensor] = []
    ghns: list[torch.Tensor] = []
    for t in range(steps):
        gh = torch.addmm(b_hh, h, w_hh_t)
        g = gi[t]
        rz = torch.sigmoid(g[:, : 2 * hidden] + gh[:, : 2 * hidden])
        ghn = gh[:, 2 * hidden :]
        n = torch.tanh(torch.addcmul(g[:, 2 * hidden :], rz[:, :hidden], ghn))
        h = torch.lerp(n, h, rz[:, hidden:])
        outs.append(h)
        rzs.append(rz)
        ns.append(n)
        ghns.append(ghn)
    return torch.stack(outs, 1), torch.stack(rzs), torch.stack(ns), torch.stack(ghns)


def _backward(
    d_out: torch.Tensor,
    x: torch.Tensor,
    w_ih: torch.Tensor,
    w_hh: torch.Tensor,
    out: torch.Tensor,
    rz: torch.Tensor,
    n: torch.Tensor,
    ghn: torch.Tensor,
    need_x: bool,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Gradients of x (empty unless ``need_x``), w_ih, w_hh, b_ih, b_hh from the outputs' gradient."""
    batch, steps, hidden = out.shape[0], out.shape[1], out.shape[2]
    d_h = torch.zeros_like(out[:, 0])
    zeros = torch.zeros_like(d_h)
    d_ghs: list[torch.Tensor] = []
    d_gis: list[torch.Tensor] = []
    for t in range(steps - 1, -1, -1):
        d_h = d_h + d_out[:, t]
        h_prev = out[:, t - 1] if t > 0 else zeros
        z = rz[t, :, hidden:]
        d_npre = torch.ops.aten.tanh_backward(d_h - d_h * z, n[t])
        d_rz = torch.ops.aten.sigmoid_backward(torch.cat([d_npre * ghn[t], d_h * (h_prev - n[t])], 1), rz[t])
        d_gh = torch.cat([d_rz, d_npre * rz[t, :, :hidden]], 1)
        d_ghs.append(d_gh)
        d_gis.append(torch.cat([d_rz, d_npre], 1))
        d_h = torch.addmm(d_h * z, d_gh, w_hh)
    d_ghs.reverse()
    d_gis.reverse()
    # The weight gradients of all steps at once: one (steps * batch)-row product each instead of one per step.
    flat_gh = torch.stack(d_ghs, 1).reshape(batch * steps, 3 * hidden)
    flat_gi = torch.stack(d_gis, 1).reshape(batch * steps, 3 * hidden)
    h_prevs = torch.cat([torch.zeros_like(out[:, :1]), out[:, :-1]], 1).reshape(batch * steps, hidden)
    d_x = flat_gi.mm(w_ih).view(x.shape) if need_x else torch.empty(0)
    return d_x, flat_gi.t().mm(x.reshape(batch * steps, -1)), flat_gh.t().mm(h_prevs), flat_gi.sum(0), flat_gh.sum(0)


@functools.cache
def _scripted() -> tuple[Any, Any]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # see the module docstring: TorchScript on purpose
        return torch.jit.script(_forward), torch.jit.script(_backward)


class _GRULayer(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: Any, x: torch.Tensor, w_ih: torch.Tensor, w_hh: torch.Tensor, b_ih: torch.Tensor, b_hh: torch.Tensor
    ) -> torch.Tensor:
        out, rz, n, ghn = _scripted()[0](x, w_ih, w_hh, b_ih, b_hh)
        ctx.save_for_backward(x, w_ih, w_hh, out, rz, n, ghn)
        return out  # type: ignore[no-any-return]

    @staticmethod
    def backward(ctx: Any, d_out: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        x, w_ih, w_hh, out, rz, n, ghn = ctx.saved_tensors
        need_x = bool(ctx.needs_input_grad[0])
        d_x, d_w_ih, d_w_hh, d_b_ih, d_b_hh = _scripted()[1](d_out.contiguous(), x, w_ih, w_hh, out, rz, n, ghn, need_x)
        return (d_x if need_x else None), d_w_ih, d_w_hh, d_b_ih, d_b_hh


def gru_layer(layer: torch.nn.GRU, x: torch.Tensor) -> torch.Tensor:
    """The outputs (batch, steps, hidden) of a one-layer, unidirectional, batch-first ``nn.GRU`` from a zero state,
    differentiable in its parameters (and in ``x`` when it requires a gradient)."""
    out: torch.Tensor = _GRULayer.apply(  # type: ignore[no-untyped-call]
        x, layer.weight_ih_l0, layer.weight_hh_l0, layer.bias_ih_l0, layer.bias_hh_l0
    )
    return out
