"""Batched inference of the networks and the GP: chunks of examples on every core, GRU and LSTM by hand-written passes.

Chunks are fixed slices of the input; each is encoded, scaled and computed on one thread running torch with one
thread, and written into its rows of the result. As many threads as the process has cores take the chunks in turn
(:func:`run_chunks`). A chunk's result does not depend on the number of threads, so the outputs are the same for any
thread count. Python threads share the chunks, not torch's OpenMP threads: an OpenMP team waits at every operation
for its slowest member, which on a shared machine made two threads 30x slower than one (benchmarks/RESULTS.md,
run 5); here a thread that is descheduled takes fewer chunks.

The GRU (:func:`network_forward`): ``nn.GRU``'s CPU kernel computes step 0's recurrent product (its state is zero), adds
the biases of both sides separately and runs a dozen operations per step. Here one TorchScript function runs a chunk
units by batch: a layer's state is (H, batch), so each gate is a contiguous block of rows and every elementwise
operation (sigmoid of r and z, tanh of n, the update ``(1 - z) n + z h`` as one ``lerp``) runs on contiguous memory; on
column slices of one (batch, 3H) block, as the pass first did, the same operations measured 2.3x slower. Each step takes
two products, the input side ``W_i x_t`` and the recurrent side ``W_h h`` (none at step 0), and they add the biases
themselves: every operand has a row of ones below it and the weights a column of biases (for r and z both sides' sum,
``b_in`` on the input side, ``b_hn`` on the recurrent side, so that it stays inside ``r * (...)``; in bfloat16 they are
rounded with the weights), and a layer's states are written with their row of ones where the next step and the next
layer read them. The input side step by step measured faster than one product for all steps (a step's gates stay in
cache). It is ``nn.GRU``'s arithmetic (gates r, z, n; ``n = tanh(W_in x + b_in + r * (W_hn h + b_hn))``) on its own
parameters: the outputs agree with the module's to float32 rounding (tests/models/test_inference.py). Side by side with
the batch-by-units pass on the loaded machine it took 1.6x less CPU per example on one thread (float32, two runs:
15.0-15.6 against 23.4-27.1 µs) and 1.8-1.9x less wall time on two; the pass now costs about what its products and gate
arithmetic cost measured alone (benchmarks/bench_recurrent_floor.py). In bfloat16 it is no faster than in float32 here:
converting each step's operands costs what the AMX products save (benchmarks/RESULTS.md, "GRU and LSTM passes units by
batch").

The LSTM is computed the same way, units by batch, its gate rows reordered to i, f, o, g (the three sigmoids one block);
as all four gates add both sides, each layer takes one product per step, on ``[x_t; 1; h]``, and one block of rows per
step holds both layers' operands next to each other. It replaced ``nn.LSTM``, whose oneDNN kernel had been faster than a
first hand-written loop on column slices (16 against 28 µs per window): side by side, in two runs, it took 1.12-1.17x
less CPU per example on one thread (20.2 against 22.3-24.7 µs) and 1.06-1.3x less wall time on two. Both are bound by
the products: ~1.3 MFLOP per window, ~12 µs at the ~110 GFLOP/s float32 products reach here. The ANN is a scripted pass
of its three products.

The GP (:func:`gp_forward`) computes a chunk's kernel :data:`GP_BLOCK` examples at a time (a 64 x 2,000 float32 block is
512 KB, within a core's L2 cache) through its product, ``exp(-alpha log(.))`` and the product with the weights, in one
TorchScript call: a whole chunk's block would make each of those passes from memory.

Precision (:data:`PRECISIONS`, per model kind; the first is the default): for the GRU ``float32`` (the module's
arithmetic) or ``bfloat16``: the operands of the products after the first layer's input side are rounded to
bfloat16 (products accumulate in float32; the gates, the state and the inputs stay float32), for the AMX units of
recent Intel CPUs. For the GP ``float32`` (default) or ``float64``. What each costs in accuracy, in m/s on the default
campaign's validation and test windows, and what it gains, is in benchmarks/RESULTS.md ("batched inference") and
``benchmarks/bench_models.py``.

TorchScript is deprecated in torch 2.13; it is used, as in :mod:`windscope.models.recurrent`, because it is the one
way in torch to run such a loop without the Python interpreter (and its lock) between operations.
"""

from __future__ import annotations

import functools
import os
import threading
import warnings
from collections.abc import Callable
from typing import Any

import torch
from torch import nn

from windscope.models.config import ModelConfigError

__all__ = [
    "CHUNKS",
    "GP_BLOCK",
    "PRECISIONS",
    "available_cores",
    "check_precision",
    "chunk_size",
    "gp_forward",
    "network_forward",
    "run_chunks",
]

# The precisions each kind computes in; the first is its default (the choice: benchmarks/RESULTS.md).
PRECISIONS = {"gru": ("float32", "bfloat16"), "lstm": ("float32",), "ann": ("float32",), "gpr": ("float32", "float64")}
# Windows (GPR: examples) per chunk, by model kind: a chunk's gate blocks stay in a core's L2 cache while the
# per-operation overhead is spread over enough rows (measured: benchmarks/RESULTS.md, "batched inference").
CHUNKS = {"gru": 256, "lstm": 256, "ann": 1024, "gpr": 1024}
# GP examples per kernel block inside a chunk: a 64 x 2,000 float32 block (512 KB) stays in a core's L2 cache through
# its product, logarithm, scaling, exponential and the product with the weights; a chunk of 1,024 spreads the
# encoding's per-call cost over enough examples (benchmarks/RESULTS.md, "GPR inference in cache-sized blocks").
GP_BLOCK = 64
# bfloat16 products pay on AMX only for larger blocks (the GRU: 1,024 windows; 256 were no faster than float32).
BFLOAT16_CHUNK = 1024


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity), at least 1."""
    return max(1, len(os.sched_getaffinity(0)))


def check_precision(kind: str, precision: str) -> None:
    """Raise a one-line :class:`ModelConfigError` unless model kind ``kind`` computes in ``precision``."""
    allowed = PRECISIONS[kind]
    if precision not in allowed:
        raise ModelConfigError(
            f"precision {precision!r} is not available for {kind} inference; choose from {', '.join(allowed)}"
        )


def chunk_size(kind: str, precision: str) -> int:
    """Examples per chunk for a model kind in a precision."""
    return BFLOAT16_CHUNK if precision == "bfloat16" else CHUNKS[kind]


def run_chunks(count: int, chunk: int, work: Callable[[int, int], None], workers: int) -> None:
    """Call ``work(start, stop)`` for each consecutive slice of ``range(count)`` of ``chunk`` items.

    Up to ``workers`` threads (the calling one included) take the slices in turn, each running torch with one thread;
    the slices do not depend on ``workers``. The first exception raised by ``work`` is raised here.
    """
    starts = list(range(0, count, chunk))
    threads = max(1, min(workers, len(starts)))
    lock = threading.Lock()
    position = [0]
    failures: list[BaseException] = []

    def take_slices() -> None:
        # Per thread: a torch thread count set here applies to the calling thread only (OpenMP's per-thread value).
        torch.set_num_threads(1)
        while True:
            with lock:
                if failures or position[0] == len(starts):
                    return
                start = starts[position[0]]
                position[0] += 1
            try:
                work(start, min(start + chunk, count))
            except BaseException as err:  # handed to the caller, whichever thread raised it
                with lock:
                    failures.append(err)
                return

    previous = torch.get_num_threads()
    helpers = [threading.Thread(target=take_slices, daemon=True) for _ in range(threads - 1)]
    try:
        for helper in helpers:
            helper.start()
        take_slices()
    finally:
        for helper in helpers:
            helper.join()
        torch.set_num_threads(previous)
    if failures:
        raise failures[0]


def _product(a: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``a @ w`` in float32; with bfloat16 weights the operands are rounded to bfloat16 (float32 accumulation)."""
    if w.dtype == torch.bfloat16:
        return torch.mm(a.to(torch.bfloat16), w).float()
    return torch.mm(a, w)


def _units_product(w: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """``w @ a`` in float32 (weights on the left: the GRU's units-by-batch layout); with bfloat16 weights the
    operands are rounded to bfloat16 (float32 accumulation)."""
    if w.dtype == torch.bfloat16:
        return torch.mm(w, a.to(torch.bfloat16)).float()
    return torch.mm(w, a)


def _gru_layer(
    inputs: torch.Tensor, w_in: torch.Tensor, w_rec: torch.Tensor, b_hn: torch.Tensor, states: torch.Tensor
) -> torch.Tensor:
    """One GRU layer over a chunk from a zero state, units by batch; returns the last step's state (H, batch).

    ``inputs`` (steps, K + 1, batch) holds each step's inputs above a row of ones; step t's state is written into
    ``states[t, :H]`` of ``states`` (steps, H + 1, batch, last row ones), so that ``states[t]`` is both the next
    step's recurrent operand and the next layer's input. ``w_in`` (3H, K + 1) is ``W_i`` (rows r, z, n) with the
    biases ``b_ir + b_hr, b_iz + b_hz, b_in`` as its last column, ``w_rec`` (3H, H + 1) ``W_h`` with ``0, 0, b_hn``:
    the row of ones adds the biases in the products, and every gate is a contiguous block of rows.
    """
    steps = inputs.shape[0]
    hidden = w_rec.shape[0] // 3
    given = _units_product(w_in, inputs[0])
    rz = given[: 2 * hidden].sigmoid_()
    # h = 0 at step 0: no recurrent product, and W_hn h + b_hn is b_hn.
    n = torch.addcmul(given[2 * hidden :], rz[:hidden], b_hn).tanh_()
    h = torch.sub(n, rz[hidden:] * n, out=states[0, :hidden])
    for t in range(1, steps):
        given = _units_product(w_in, inputs[t])
        pre = _units_product(w_rec, states[t - 1])
        rz = pre[: 2 * hidden].add_(given[: 2 * hidden]).sigmoid_()
        n = pre[2 * hidden :].mul_(rz[:hidden]).add_(given[2 * hidden :]).tanh_()
        h = torch.lerp(n, h, rz[hidden:], out=states[t, :hidden])
    return h


def _with_ones_row(rows: int, steps: int, batch: int) -> torch.Tensor:
    """An uninitialised (steps, rows + 1, batch) block whose last row of every step is ones."""
    block = torch.empty(steps, rows + 1, batch)
    block[:, rows] = 1.0
    return block


def _gru_network(x: torch.Tensor, weights: list[torch.Tensor]) -> torch.Tensor:
    batch, steps, features = x.shape[0], x.shape[1], x.shape[2]
    inputs = _with_ones_row(features, steps, batch)
    inputs[:, :features] = x.permute(1, 2, 0)
    first = _with_ones_row(weights[1].shape[0] // 3, steps, batch)
    _gru_layer(inputs, weights[0], weights[1], weights[2], first)
    second = _with_ones_row(weights[4].shape[0] // 3, steps, batch)
    last = _gru_layer(first, weights[3], weights[4], weights[5], second)
    return torch.addmm(weights[7], last.t(), weights[6])


def _lstm_update(pre: torch.Tensor, cell: torch.Tensor, state: torch.Tensor) -> None:
    """One LSTM step of one layer from its pre-activations ``pre`` (rows i, f, o, g): ``cell`` in place, the new
    state into ``state``."""
    hidden = cell.shape[0]
    gates = pre[: 3 * hidden].sigmoid_()
    cell.mul_(gates[hidden : 2 * hidden]).addcmul_(gates[:hidden], pre[3 * hidden :].tanh_())
    torch.mul(torch.tanh(cell), gates[2 * hidden :], out=state)


def _lstm_network(x: torch.Tensor, weights: list[torch.Tensor]) -> torch.Tensor:
    """Both LSTM layers over a chunk from zero states, units by batch, one product per layer and step.

    ``weights[0]`` (4H1, K + 1 + H1) is ``[W_i | b_i + b_h | W_h]`` of the first layer, rows i, f, o, g; ``weights[1]``
    (4H2, H1 + 1 + H2) the second's. One block of rows per step holds both layers' operands next to each other:
    block t + 1 is ``[x_{t+1}; 1; h1_t; 1; h2_{t-1}]``, so layer 1's operand at step t + 1 is its first K + 1 + H1
    rows and layer 2's at step t its rows from K + 1 on, and each layer writes its state where both read it.
    """
    batch, steps, features = x.shape[0], x.shape[1], x.shape[2]
    w_first, w_second = weights[0], weights[1]
    first, second = w_first.shape[0] // 4, w_second.shape[0] // 4
    inputs, first_end = features + 1, features + 1 + first  # layer 1's operand: rows [0, first_end)
    blocks = torch.empty(steps + 2, first_end + 1 + second, batch)
    blocks[:steps, :features] = x.permute(1, 2, 0)
    blocks[:, features] = 1.0
    blocks[:, first_end] = 1.0
    first_cell = torch.zeros(first, batch)
    second_cell = torch.zeros(second, batch)
    # Step 0 from zero states: only each layer's input side (and bias).
    _lstm_update(torch.mm(w_first[:, :inputs], blocks[0, :inputs]), first_cell, blocks[1, inputs:first_end])
    pre = torch.mm(w_second[:, : first + 1], blocks[1, inputs : first_end + 1])
    _lstm_update(pre, second_cell, blocks[2, first_end + 1 :])
    for t in range(1, steps):
        _lstm_update(torch.mm(w_first, blocks[t, :first_end]), first_cell, blocks[t + 1, inputs:first_end])
        _lstm_update(torch.mm(w_second, blocks[t + 1, inputs:]), second_cell, blocks[t + 2, first_end + 1 :])
    return torch.addmm(weights[3], blocks[steps + 1, first_end + 1 :].t(), weights[2])


def _dense_network(x: torch.Tensor, weights: list[torch.Tensor]) -> torch.Tensor:
    # The bias added to the product in place (the module's values: b + xW), then tanh in place: no temporaries.
    h = _product(x.reshape(x.shape[0], -1), weights[0]).add_(weights[1]).tanh_()
    h = _product(h, weights[2]).add_(weights[3]).tanh_()
    return torch.addmm(weights[5], h, weights[4])


def _gp_mean(
    scaled: torch.Tensor,
    out: torch.Tensor,
    operand: torch.Tensor,
    weights: torch.Tensor,
    mean: torch.Tensor,
    inverse: float,
    alpha: float,
    block: int,
) -> None:
    """The GP's predictive mean of ``scaled`` inputs (examples, features) into ``out``: see :func:`gp_forward`."""
    x = scaled.to(operand.dtype)
    # The sum is finite unless an input is NaN or infinite (or the sum overflows): one check, and the per-example
    # test only for a chunk that fails it. An example with a gap is computed on zeros and then set to NaN, so that
    # it cannot touch the others.
    complete = bool(torch.isfinite(x.sum()))
    missing = torch.zeros(0, dtype=torch.bool)
    if not complete:
        missing = ~torch.isfinite(x).all(dim=1, keepdim=True)
        x = x.masked_fill(missing, 0.0)
    augmented = torch.cat([x, (x * x).sum(dim=1, keepdim=True).mul_(inverse).add_(1.0), torch.ones_like(x[:, :1])], 1)
    result = torch.empty(weights.shape[0], x.shape[0], dtype=x.dtype)
    kernel_block = torch.empty(block, operand.shape[1], dtype=x.dtype)
    for start in range(0, x.shape[0], block):
        stop = min(start + block, x.shape[0])
        kernel = torch.mm(augmented[start:stop], operand, out=kernel_block[: stop - start])
        kernel.log_().mul_(-alpha).exp_()
        # weights (2, N) @ kernel^T: the kernel read as a transposed operand runs the two-column product 4x faster
        # than kernel @ weights (N x 2) on this CPU's BLAS.
        torch.mm(weights, kernel.t(), out=result[:, start:stop])
    out.copy_(result.t() + mean)
    if not complete:
        out.masked_fill_(missing, float("nan"))


def gp_forward(
    operand: torch.Tensor, weights: torch.Tensor, mean: torch.Tensor, inverse: float, alpha: float
) -> Callable[[torch.Tensor, torch.Tensor], None]:
    """A function writing the GP's predictive mean ``mean + k(x, active) @ W`` of scaled inputs ``x`` (examples,
    features; any float dtype) into ``out`` (examples, 2; NaN for an example with a NaN or infinite input).

    The rational-quadratic kernel's constants, in the dtype to compute in: ``operand`` (features + 2, N) is
    ``[-2 c active, 1, c |active|^2]^T`` with ``c = inverse = 1 / (2 alpha l^2)``, so that ``[x, 1 + c |x|^2, 1] @
    operand`` is the kernel's base ``1 + c d^2`` in one product; ``weights`` (2, N) is ``W = K^-1 (y - m)`` times the
    signal variance, transposed, and ``mean`` (2) the constant mean, both in the units wanted out (the estimator
    folds the outputs' scaling in: :meth:`~windscope.models.gpr.GPREstimator.outputs`). The examples are computed
    :data:`GP_BLOCK` at a time, each block's ``exp(-alpha log(base))`` in place while it is in the cache, all in one
    TorchScript call (no interpreter, and no Python lock for another thread to wait on, between operations). Each
    output row depends on its own input row only.
    """
    scripted = _scripted("gpr")

    def forward(x: torch.Tensor, out: torch.Tensor) -> None:
        with torch.inference_mode():
            scripted(x, out, operand, weights, mean, inverse, alpha, GP_BLOCK)

    return forward


@functools.cache
def _scripted(name: str) -> Any:
    function = {"gru": _gru_network, "lstm": _lstm_network, "ann": _dense_network, "gpr": _gp_mean}[name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # see the module docstring: TorchScript on purpose
        return torch.jit.script(function)


def _gru_weights(layer: nn.GRU, input_dtype: torch.dtype, recurrent_dtype: torch.dtype) -> list[torch.Tensor]:
    """``w_in``, ``w_rec`` and ``b_hn`` of :func:`_gru_layer` from an ``nn.GRU`` layer's parameters."""
    hidden = layer.hidden_size
    p = {name: value.detach() for name, value in layer.named_parameters()}
    w_ih, w_hh, b_ih, b_hh = p["weight_ih_l0"], p["weight_hh_l0"], p["bias_ih_l0"], p["bias_hh_l0"]
    input_bias = torch.cat([b_ih[: 2 * hidden] + b_hh[: 2 * hidden], b_ih[2 * hidden :]])
    recurrent_bias = torch.cat([torch.zeros(2 * hidden), b_hh[2 * hidden :]])
    w_in = torch.cat([w_ih, input_bias.unsqueeze(1)], 1)
    w_rec = torch.cat([w_hh, recurrent_bias.unsqueeze(1)], 1)
    return [w_in.to(input_dtype), w_rec.to(recurrent_dtype), b_hh[2 * hidden :].unsqueeze(1).clone()]


def _lstm_weights(layer: nn.LSTM) -> torch.Tensor:
    """``[W_i | b_i + b_h | W_h]`` of an ``nn.LSTM`` layer with the gate rows reordered from i, f, g, o to i, f, o, g
    (the three sigmoids in one block)."""
    hidden = layer.hidden_size
    p = {name: value.detach() for name, value in layer.named_parameters()}
    bias = (p["bias_ih_l0"] + p["bias_hh_l0"]).unsqueeze(1)
    joined = torch.cat([p["weight_ih_l0"], bias, p["weight_hh_l0"]], 1)
    return torch.cat([joined[: 2 * hidden], joined[3 * hidden :], joined[2 * hidden : 3 * hidden]])


def network_forward(net: nn.Module, precision: str = "float32") -> Callable[[torch.Tensor], torch.Tensor]:
    """A function from scaled float32 inputs (batch, window, features) to the network's (batch, 2) float32 outputs.

    ``net`` is a :class:`~windscope.models.networks.RecurrentNet` (GRU or LSTM) or a
    :class:`~windscope.models.networks.DenseNet`. Its weights are read now (rearranged for the products), so a later
    change to ``net`` needs a new call.
    """
    from windscope.models.networks import DenseNet, RecurrentNet

    cell = getattr(net, "first", None)
    kind = "ann" if isinstance(net, DenseNet) else "lstm" if isinstance(cell, nn.LSTM) else "gru"
    check_precision(kind, precision)
    product_dtype = torch.bfloat16 if precision == "bfloat16" else torch.float32
    f32 = torch.float32
    with torch.no_grad():
        if isinstance(net, RecurrentNet) and isinstance(net.first, nn.GRU) and isinstance(net.second, nn.GRU):
            # The first layer's input side stays float32 in every precision: a small product (K = the features),
            # and rounding the measured inputs themselves would cost the most accuracy.
            weights = [
                *_gru_weights(net.first, f32, product_dtype),
                *_gru_weights(net.second, product_dtype, product_dtype),
                net.head.weight.detach().t().contiguous(),
                net.head.bias.detach().clone(),
            ]
        elif isinstance(net, RecurrentNet) and isinstance(net.first, nn.LSTM) and isinstance(net.second, nn.LSTM):
            weights = [
                _lstm_weights(net.first),
                _lstm_weights(net.second),
                net.head.weight.detach().t().contiguous(),
                net.head.bias.detach().clone(),
            ]
        elif isinstance(net, DenseNet):
            weights = []
            for linear in (m for m in net.layers if isinstance(m, nn.Linear)):
                weights += [linear.weight.detach().t().contiguous(), linear.bias.detach().clone()]
        else:
            raise TypeError(f"no batched forward for {type(net).__name__}")
    scripted = _scripted(kind)

    def forward(x: torch.Tensor) -> torch.Tensor:
        with torch.inference_mode():
            return scripted(x, weights)  # type: ignore[no-any-return]

    return forward
