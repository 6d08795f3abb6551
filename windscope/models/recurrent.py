"""Training steps of the GRU network without autograd: forward, loss and back-propagation through time in TorchScript.

Why: at the thesis' mini-batch of 30, a training step of the 90/48-unit GRU is a few milliseconds of tiny matrix
products (30 x 90 by 90 x 270), and most of the time goes to dispatching small operations (``nn.GRU``'s CPU kernel
records every gate of every time step for autograd: ~1,000 operations per step; autograd's own bookkeeping around a
hand-written layer still cost a fifth of a step). Here one scripted function computes a mini-batch's loss and its
gradient in every parameter: both GRU layers forward over the window, the linear head and the mean squared error,
then back through the head and through time. Inside the time loops only what depends on the state is computed
(forward: the recurrent product and four gate operations; backward: the recurrent product and two element-wise
operations), into buffers through per-step views made once; everything else (the input products, the gates' local
derivatives, the weight gradients of all steps) is one operation over all steps at once. At the first step the state
is zero, so its recurrent product is exactly the bias and is skipped, as is the gradient of that zero state.

The two halves of a mini-batch are computed on two threads (15 windows cost ~0.7x the CPU of 30: the small products
and the dispatching do not halve) and their gradients summed in a fixed order, so that the result is the same
whichever thread ran what and on any number of cores.

The arithmetic is ``nn.GRU``'s (gate order r, z, n; ``n = tanh(W_in x + b_in + r * (W_hn h + b_hn))``,
``h' = (1 - z) n + z h``), on ``nn.GRU``'s and ``nn.Linear``'s own parameters, so the trained weights are an ordinary
state_dict; the loss and every gradient agree with autograd's through ``nn.GRU`` to float rounding
(tests/models/test_recurrent.py). Prediction and export use the plain modules.

TorchScript is deprecated in torch 2.13; it is used because it is the one way in torch to run such a loop without
the Python interpreter between operations (``torch.compile`` gave no gain here and needs a minute to compile).
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

__all__ = ["GRUTrainingStep"]


def _layer_forward(
    x: torch.Tensor, w_ih: torch.Tensor, w_hh: torch.Tensor, b_ih: torch.Tensor, b_hh: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Time-major inputs (steps, batch, features) -> the states (steps, batch, H) and per step r|z, n, W_hn h + b_hn."""
    steps, batch = x.shape[0], x.shape[1]
    hidden = w_hh.shape[1]
    # The input side of every step in one product. The recurrent biases of r and z join the input biases there (they
    # add to the same pre-activations); b_hn stays with W_hn h, which r multiplies.
    bias = torch.cat([b_ih[: 2 * hidden] + b_hh[: 2 * hidden], b_ih[2 * hidden :]])
    gi = torch.addmm(bias, x.reshape(steps * batch, -1), w_ih.t()).view(steps, batch, 3 * hidden)
    # What each step's recurrent product is added to: the r and z pre-activations, and b_hn.
    g = torch.cat([gi[:, :, : 2 * hidden], b_hh[2 * hidden :].expand(steps, batch, hidden)], 2)
    w_hh_t = w_hh.t().contiguous()  # a contiguous right operand: the small products are ~30 % faster
    # Every step writes into these buffers, through per-step views made once (``unbind``): in the loop, indexing a
    # list is free where slicing a tensor is an operation of its own. The products are in place: TorchScript's
    # optimiser would split a functional ``addmm`` into a product and a separate addition.
    h = torch.empty(steps, batch, hidden, dtype=x.dtype)
    rz = torch.empty(steps, batch, 2 * hidden, dtype=x.dtype)
    n = torch.empty(steps, batch, hidden, dtype=x.dtype)
    g_t, g_rz, g_n, x_n = (
        g.unbind(0),
        g[:, :, : 2 * hidden].unbind(0),
        g[:, :, 2 * hidden :].unbind(0),
        gi[:, :, 2 * hidden :].unbind(0),
    )
    h_t, rz_t, r_t, z_t, n_t = (
        h.unbind(0),
        rz.unbind(0),
        rz[:, :, :hidden].unbind(0),
        rz[:, :, hidden:].unbind(0),
        n.unbind(0),
    )
    for t in range(steps):
        if t > 0:  # the state is zero before the first step: its recurrent product is zero
            g_t[t].addmm_(h_t[t - 1], w_hh_t)
        torch.sigmoid(g_rz[t], out=rz_t[t])
        torch.tanh(torch.addcmul(x_n[t], r_t[t], g_n[t]), out=n_t[t])
        if t > 0:
            torch.lerp(n_t[t], h_t[t - 1], z_t[t], out=h_t[t])
        else:
            torch.addcmul(n_t[0], n_t[0], z_t[0], value=-1, out=h_t[0])  # from a zero state: (1 - z) n
    return h, rz, n, g[:, :, 2 * hidden :]


def _layer_backward(
    d_last: torch.Tensor,
    d_seq: torch.Tensor,
    x: torch.Tensor,
    w_ih: torch.Tensor,
    w_hh: torch.Tensor,
    h: torch.Tensor,
    rz: torch.Tensor,
    n: torch.Tensor,
    ghn: torch.Tensor,
    need_x: bool,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Gradients of x (time-major; empty unless ``need_x``), w_ih, w_hh, b_ih, b_hh.

    ``d_last`` is the gradient of the last state; ``d_seq`` that of every state (steps, batch, H), or empty when only
    the last state is used (the top layer).
    """
    steps, batch, hidden = h.shape[0], h.shape[1], h.shape[2]
    r = rz[:, :, :hidden]
    z = rz[:, :, hidden:]
    h_prev = torch.cat([torch.zeros_like(h[:1]), h[:-1]])
    # Each step's gate gradients are its state's gradient d_h times factors that do not depend on d_h, so all steps'
    # factors are computed at once: d(n pre-activation) = d_h (1 - z)(1 - n^2); d(r pre) = that ghn r(1 - r);
    # d(z pre) = d_h (h_prev - n) z(1 - z); d(W_hn h + b_hn) = d(n pre) r.
    d_n_pre = torch.ops.aten.tanh_backward(1 - z, n)
    d_r_pre = torch.ops.aten.sigmoid_backward(d_n_pre * ghn, r)
    d_z_pre = torch.ops.aten.sigmoid_backward(h_prev - n, z)
    per_gh = torch.cat([d_r_pre, d_z_pre, d_n_pre * r], 2).view(steps, batch, 3, hidden)
    d_gh = torch.empty_like(per_gh)
    d_h = torch.empty_like(h)
    d_h[-1] = d_last
    d_h_t, d_h_wide, per_gh_t, d_gh_t = d_h.unbind(0), d_h.unsqueeze(2).unbind(0), per_gh.unbind(0), d_gh.unbind(0)
    d_gh_flat, z_t = d_gh.view(steps, batch, 3 * hidden).unbind(0), z.unbind(0)
    has_seq = d_seq.numel() > 0
    d_seq_t = d_seq.unbind(0) if has_seq else d_h_t
    for t in range(steps - 1, -1, -1):
        torch.mul(d_h_wide[t], per_gh_t[t], out=d_gh_t[t])
        if t > 0:  # the state before the first step is a constant zero: its gradient is not needed
            if has_seq:
                torch.addcmul(d_seq_t[t - 1], d_h_t[t], z_t[t], out=d_h_t[t - 1])
            else:
                torch.mul(d_h_t[t], z_t[t], out=d_h_t[t - 1])
            d_h_t[t - 1].addmm_(d_gh_flat[t], w_hh)
    # The input side's gradients: r and z as on the recurrent side, n without the factor r.
    flat_gh = d_gh.view(steps * batch, 3 * hidden)
    flat_gi = torch.cat([d_gh.view(steps, batch, 3 * hidden)[:, :, : 2 * hidden], d_h * d_n_pre], 2)
    flat_gi = flat_gi.view(steps * batch, 3 * hidden)
    d_x = flat_gi.mm(w_ih).view(x.shape) if need_x else torch.empty(0)
    return (
        d_x,
        flat_gi.t().mm(x.reshape(steps * batch, -1)),
        flat_gh.t().mm(h_prev.view(steps * batch, hidden)),
        flat_gi.sum(0),
        flat_gh.sum(0),
    )


def _loss_and_gradients(x: torch.Tensor, y: torch.Tensor, params: list[torch.Tensor], count: int) -> list[torch.Tensor]:
    """The squared error of GRU layers and a linear head on the last state, summed and divided by ``count``, then its
    gradient in each parameter.

    ``x`` is batch-first (batch, steps, features), ``y`` (batch, outputs); ``params`` are 4 per GRU layer
    (``weight_ih, weight_hh, bias_ih, bias_hh``), then the head's weight and bias, and the gradients come in that order.
    With ``count`` the number of elements of a whole mini-batch's ``y``, this is the share of (x, y), a part of that
    mini-batch, in its mean squared error and gradients.
    """
    layers = (len(params) - 2) // 4
    head_w, head_b = params[-2], params[-1]
    inputs: list[torch.Tensor] = [x.transpose(0, 1).contiguous()]  # time-major: each step's rows contiguous
    saved: list[list[torch.Tensor]] = []
    for i in range(layers):
        h, rz, n, ghn = _layer_forward(
            inputs[i], params[4 * i], params[4 * i + 1], params[4 * i + 2], params[4 * i + 3]
        )
        saved.append([h, rz, n, ghn])
        inputs.append(h)
    last = inputs[-1][-1]
    error = torch.addmm(head_b, last, head_w.t()) - y
    d_prediction = error * (2.0 / count)
    grads: list[torch.Tensor] = [(error * error).sum() / count]
    grads.extend([torch.empty(0)] * (4 * layers))
    d_last = d_prediction.mm(head_w)
    d_seq = torch.empty(0)
    for i in range(layers - 1, -1, -1):
        h, rz, n, ghn = saved[i]
        d_seq, d_w_ih, d_w_hh, d_b_ih, d_b_hh = _layer_backward(
            d_last if i == layers - 1 else d_seq[-1],
            d_seq,
            inputs[i],
            params[4 * i],
            params[4 * i + 1],
            h,
            rz,
            n,
            ghn,
            i > 0,
        )
        grads[4 * i + 1], grads[4 * i + 2], grads[4 * i + 3], grads[4 * i + 4] = d_w_ih, d_w_hh, d_b_ih, d_b_hh
    grads.append(d_prediction.t().mm(last))
    grads.append(d_prediction.sum(0))
    return grads


def _mini_batch(x: torch.Tensor, y: torch.Tensor, params: list[torch.Tensor]) -> list[torch.Tensor]:
    """The mean squared error of a mini-batch and its gradients (as :func:`_loss_and_gradients`), computed as two
    halves of the batch, the second on another thread (``torch.jit.fork``), and summed in a fixed order: the result
    does not depend on which thread ran what, nor on how many cores there are."""
    count = y.numel()
    half = (x.shape[0] + 1) // 2
    if half == x.shape[0]:  # a batch of one
        return _loss_and_gradients(x, y, params, count)
    second = torch.jit.fork(_loss_and_gradients, x[half:], y[half:], params, count)  # type: ignore[no-untyped-call]
    first = _loss_and_gradients(x[:half], y[:half], params, count)
    rest = torch.jit.wait(second)  # type: ignore[no-untyped-call]
    return [first[i] + rest[i] for i in range(len(first))]


@functools.cache
def _scripted() -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # see the module docstring: TorchScript on purpose
        return torch.jit.script(_mini_batch)


class GRUTrainingStep:
    """The mean-squared-error loss of a mini-batch and its gradients, for one-layer, unidirectional, batch-first
    ``nn.GRU`` layers applied in turn from zero states and a linear head on the last step's state."""

    def __init__(self, layers: Sequence[nn.GRU], head: nn.Linear) -> None:
        for layer in layers:
            if layer.num_layers != 1 or layer.bidirectional or not layer.batch_first or not layer.bias:
                raise ValueError("GRUTrainingStep takes one-layer, unidirectional, batch-first GRUs with biases")
        names = ("weight_ih_l0", "weight_hh_l0", "bias_ih_l0", "bias_hh_l0")
        self.parameters = [
            *(layer.get_parameter(name) for layer in layers for name in names),
            head.get_parameter("weight"),
            head.get_parameter("bias"),
        ]

    def __call__(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Set every parameter's ``.grad`` to the gradient of the loss of (x, y) and return that loss (a 0-d tensor).

        Args:
            x: inputs (batch, steps, features).
            y: targets (batch, outputs).
        """
        loss, *grads = _scripted()(x, y, [p.detach() for p in self.parameters])
        for parameter, grad in zip(self.parameters, grads, strict=True):
            parameter.grad = grad
        return loss  # type: ignore[no-any-return]
