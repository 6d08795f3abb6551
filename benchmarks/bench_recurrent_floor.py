"""Why the GRU's and LSTM's batched inference cannot reach 1.3 µs per example here: a floor, measured (issue 13).

The target (1.3e-6 s per example) was met by the ANN and the physics baselines; the recurrent networks stay about
5x above it. This script measures the two kinds of work one example of the thesis' recurrent network (two layers of
90 and 48 units over a 10-row window) cannot avoid, each alone, on this machine's CPU:

* the **products**: the input side of each layer for every row, and the recurrent side for rows 1-9 (row 0 starts
  from a zero state), in the shapes :func:`windscope.models.inference.network_forward` uses for a chunk (units by
  batch), in float32 and in bfloat16 (oneDNN's AMX kernels where the CPU has them; the pass' own bfloat16 path also
  converts each step's operands, which is not counted here);
* the **gate arithmetic**: the elementwise part of every step (GRU: sigmoid of r and z, ``tanh(W_in x + r * (W_hn
  h + b_hn))``, the ``lerp``; LSTM: three sigmoids, two tanh, the cell update), each gate in its own contiguous
  float32 block, in place, as the batched pass does it.

Both are timed as process CPU per example on one torch thread (time spent waiting for a core is not counted), beside the
real batched pass of a GRU and an LSTM built with windscope's own network class and random weights (the weights do
not change the work). The floor on all cores is (cheapest products + gate arithmetic) / cores: a lower bound, since
it leaves out everything else the pass does (encoding, scaling, the head, memory traffic between the two).

Usage: ``.venv/bin/python benchmarks/bench_recurrent_floor.py [--quick] [--repeats N]``.
Appends a dated section to ``benchmarks/RESULTS.md`` (``--json FILE``: hands it to ``run.py`` instead).
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time
from collections.abc import Callable

import torch
from common import Figure, judged, load_average, parse_arguments, publish

from windscope.models.config import ModelConfig
from windscope.models.encoding import encoded_names
from windscope.models.inference import available_cores, chunk_size, network_forward
from windscope.models.networks import RecurrentNet

TARGET_US = 1.3
WINDOW = 10


def _cpu_per_example(action: Callable[[], object], examples: int, repeats: int, rounds: int) -> float:
    """Median over ``repeats`` of the process CPU time of ``rounds`` calls, per example, in µs."""
    runs = []
    for _ in range(repeats):
        started = time.process_time()
        for _ in range(rounds):
            action()
        runs.append((time.process_time() - started) / rounds / examples * 1e6)
    return statistics.median(runs)


def _products(batch: int, features: int, hidden: tuple[int, int], dtype: torch.dtype) -> Callable[[], object]:
    """The products of one chunk in the batched GRU pass' shapes, units by batch: per step and layer the input side
    ``(3H, K + 1) @ (K + 1, batch)`` and, from step 1 on, the recurrent side ``(3H, H + 1) @ (H + 1, batch)`` (the
    row of ones carries the biases). An LSTM's are 4/3 of these, so they are its lower bound too."""
    first, second = hidden
    operands = []
    for inputs, units in ((features, first), (first, second)):
        operands.append(
            (
                torch.randn(3 * units, inputs + 1).to(dtype),
                torch.randn(inputs + 1, batch).to(dtype),
                torch.randn(3 * units, units + 1).to(dtype),
                torch.randn(units + 1, batch).to(dtype),
            )
        )

    def run() -> None:
        for w_in, x, w_rec, h in operands:
            torch.mm(w_in, x)
            for _ in range(1, WINDOW):
                torch.mm(w_in, x)
                torch.mm(w_rec, h)

    return run


def _blocks(batch: int, units: int, inputs: int, outputs: int) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """``inputs`` random and ``outputs`` empty float32 blocks of (batch, units), each contiguous."""
    return [torch.randn(batch, units) for _ in range(inputs)], [torch.empty(batch, units) for _ in range(outputs)]


def _gru_gates(batch: int, hidden: tuple[int, int]) -> Callable[[], object]:
    """The GRU's elementwise work per step, both layers, each gate in its own contiguous float32 block, in place
    (contiguous blocks measured 2.3x cheaper than column slices of one block, so this is the cheaper arrangement)."""
    blocks = [_blocks(batch, h, 4, 3) for h in hidden]

    def run() -> None:
        for (r_pre, z_pre, hn_pre, in_n), (r, z, n) in blocks:
            state = torch.zeros_like(r)
            for _ in range(WINDOW):
                torch.sigmoid(r_pre, out=r)
                torch.sigmoid(z_pre, out=z)
                torch.mul(hn_pre, r, out=n)
                n.add_(in_n).tanh_()
                state = torch.lerp(n, state, z)

    return run


def _lstm_gates(batch: int, hidden: tuple[int, int]) -> Callable[[], object]:
    """The LSTM's elementwise work per step, both layers: sigmoid of i, f, o, tanh of g and of the cell, each gate
    in its own contiguous float32 block, as for the GRU."""
    blocks = [_blocks(batch, h, 4, 5) for h in hidden]

    def run() -> None:
        for (i_pre, f_pre, g_pre, o_pre), (i, f, g, o, out) in blocks:
            cell = torch.zeros_like(i)
            for _ in range(WINDOW):
                torch.sigmoid(i_pre, out=i)
                torch.sigmoid(f_pre, out=f)
                torch.tanh(g_pre, out=g)
                torch.sigmoid(o_pre, out=o)
                cell = torch.addcmul(cell.mul_(f), i, g)
                torch.tanh(cell, out=out).mul_(o)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    args = parse_arguments(parser, repeats=7, quick_repeats=1)
    load_at_start = load_average()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    rounds = 1 if args.quick else 10
    config = ModelConfig(kind="gru")
    features = len(encoded_names(config))
    # Each case in the chunk the batched pass uses for it (bfloat16 pays only in larger blocks); --quick: 64.
    fp32, bf16 = (64, 64) if args.quick else (chunk_size("gru", "float32"), chunk_size("gru", "bfloat16"))
    cases: dict[str, tuple[int, Callable[[], object]]] = {
        "products, float32": (fp32, _products(fp32, features, config.hidden, torch.float32)),
        "products, bfloat16": (bf16, _products(bf16, features, config.hidden, torch.bfloat16)),
        "GRU gate arithmetic": (fp32, _gru_gates(fp32, config.hidden)),
        "LSTM gate arithmetic": (fp32, _lstm_gates(fp32, config.hidden)),
    }
    windows = torch.randn(fp32, WINDOW, features)
    for cell in ("gru", "lstm"):
        forward = network_forward(RecurrentNet(cell, features, config.hidden).eval())
        cases[f"whole batched pass, {cell.upper()}, float32"] = (fp32, functools.partial(forward, windows))
    measured: dict[str, float] = {}
    for name, (batch, action) in cases.items():
        action()  # first call: TorchScript compilation, oneDNN kernel selection
        measured[name] = _cpu_per_example(action, batch, args.repeats, rounds)

    cores = available_cores()
    products = min(measured["products, float32"], measured["products, bfloat16"])
    figures: list[Figure] = [
        judged(f"{name}, CPU per example, 1 thread", value, "µs") for name, value in measured.items()
    ]
    for cell in ("GRU", "LSTM"):
        # The LSTM's recurrent products are 4 gates to the GRU's 3: the GRU's products are its lower bound too.
        floor = (products + measured[f"{cell} gate arithmetic"]) / cores
        figures.append(
            judged(
                f"{cell} floor on {cores} cores: (cheapest products + gate arithmetic) / cores",
                floor,
                "µs",
                op="<=",
                target=TARGET_US,
                quick=args.quick,
            )
        )
    details = (
        f"- Input: random windows of {WINDOW} rows x {features} encoded features (the hybrid scope with RPM), "
        f"{fp32} windows per chunk ({bf16} for the bfloat16 products); layers of {config.hidden[0]} and "
        f"{config.hidden[1]} units; median of {args.repeats} runs of {rounds} chunks, process CPU time on one torch "
        "thread.\n"
        f"- The gate arithmetic alone, on {cores} cores: GRU {measured['GRU gate arithmetic'] / cores:.2f} µs, "
        f"LSTM {measured['LSTM gate arithmetic'] / cores:.2f} µs per example, against the {TARGET_US} µs target. "
        "A floor above the target means that no arrangement of this arithmetic reaches it on this CPU.\n"
        "- Command: `.venv/bin/python benchmarks/bench_recurrent_floor.py`."
    )
    publish(args, "Recurrent inference floor (issue 13)", figures, details, load_at_start)


if __name__ == "__main__":
    main()
