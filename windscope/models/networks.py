"""The thesis' neural observers in torch: GRU and LSTM (two recurrent layers, linear head) and the ANN.

Training (secs 5.4, 6.4): MSE on z-scored outputs, Adam with coupled L2 weight decay (MATLAB's
``L2Regularization``), learning rate multiplied by ``lr_drop`` every ``lr_every`` epochs, mini-batches in a seeded
random order. After every epoch the validation RMSE (m/s) is measured and the weights of the best epoch are kept;
Ctrl-C (KeyboardInterrupt) ends training after the current batch and keeps those best weights. Runs are
deterministic on CPU: fixed seed, fixed thread count and ``torch.use_deterministic_algorithms``. The GRU's
loss and gradients come from :mod:`windscope.models.recurrent` (``nn.GRU``'s arithmetic, forward and back-propagation
through time in TorchScript without autograd, each mini-batch as two halves on two threads); prediction, export and
the saved weights are plain ``nn.GRU``. The validation pass of each epoch runs on another thread, on a copy of that
epoch's weights, while the next epoch trains (the same figures, the same choice of the best epoch).

The ANN sees the whole window flattened (window x features inputs) through dense layers of 90 and 48 units with
tanh, so that it has the same information as the recurrent networks.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from windscope.models.config import ModelConfig
from windscope.models.encoding import Normaliser, encode_inputs, encoded_names, scale_rows_into

__all__ = ["WEIGHTS", "DenseNet", "EpochRecord", "NetworkEstimator", "RecurrentNet", "build_network", "fit_network"]

Array = npt.NDArray[np.float64]
WEIGHTS = "weights.pt"


@dataclass(frozen=True)
class EpochRecord:
    """One epoch of training (``history.json`` holds one per epoch).

    Attributes:
        epoch: 1-based epoch number.
        epochs: epochs planned.
        train_loss: mean MSE of the epoch's batches on z-scored outputs.
        validation_rmse: RMSE of the validation outputs in m/s (both axes); None without validation examples.
        learning_rate: the rate used in this epoch.
        seconds: wall time since training started.
        best: whether these are the weights kept so far.
    """

    epoch: int
    epochs: int
    train_loss: float
    validation_rmse: float | None
    learning_rate: float
    seconds: float
    best: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-able."""
        return asdict(self)


class RecurrentNet(nn.Module):
    """Two recurrent layers (GRU or LSTM) and a linear head on the last step's hidden state."""

    def __init__(self, cell: str, features: int, hidden: tuple[int, int]) -> None:
        super().__init__()
        layer = nn.GRU if cell == "gru" else nn.LSTM
        self.first = layer(features, hidden[0], batch_first=True)
        self.second = layer(hidden[0], hidden[1], batch_first=True)
        self.head = nn.Linear(hidden[1], 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(batch, window, features) -> (batch, 2)."""
        y, _ = self.first(x)
        y, _ = self.second(y)
        return self.head(y[:, -1])  # type: ignore[no-any-return]


class DenseNet(nn.Module):
    """The ANN: the flattened window through two tanh dense layers and a linear head."""

    def __init__(self, features: int, window: int, hidden: tuple[int, int]) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Flatten(),
            nn.Linear(features * window, hidden[0]),
            nn.Tanh(),
            nn.Linear(hidden[0], hidden[1]),
            nn.Tanh(),
            nn.Linear(hidden[1], 2),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(batch, window, features) -> (batch, 2)."""
        return self.layers(x)  # type: ignore[no-any-return]


def build_network(config: ModelConfig) -> nn.Module:
    """An untrained network of the config's kind, initialised from its seed."""
    torch.manual_seed(config.seed)
    features = len(encoded_names(config))
    if config.kind == "ann":
        return DenseNet(features, config.window, config.hidden)
    return RecurrentNet(config.kind, features, config.hidden)


def deterministic(threads: int) -> None:
    """Fix torch's CPU thread count and ask for deterministic kernels (same seed, same weights)."""
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)


class NetworkEstimator:
    """A trained network with its normaliser: window arrays in, outputs (wind or airspeed, m/s) out."""

    def __init__(
        self,
        config: ModelConfig,
        net: nn.Module,
        normaliser: Normaliser,
        precision: str = "float32",
        workers: int | None = None,
    ) -> None:
        """``precision`` and ``workers`` set how :meth:`outputs` computes (attributes, changeable later): the
        products in ``float32`` (``nn.GRU``'s arithmetic) or ``bfloat16`` (:mod:`windscope.models.inference`), on
        ``workers`` threads (None: every core of the process; the outputs do not depend on it)."""
        self.config = config
        self.net = net.eval()
        self.normaliser = normaliser
        self.precision = precision
        self.workers = workers

    def scaled_inputs(self, windows: npt.ArrayLike) -> torch.Tensor:
        """The network's float32 input tensor of window arrays."""
        encoded = encode_inputs(windows, self.config)
        # In place on the fresh encoded array: the same arithmetic as Normaliser.inputs without two temporaries.
        encoded -= self.normaliser.input_mean
        encoded /= self.normaliser.input_std
        return torch.from_numpy(encoded.astype(np.float32))

    def outputs(self, windows: npt.ArrayLike) -> Array:
        """(examples, 2) outputs in m/s; NaN where a window has a missing input.

        Chunks of windows are encoded, scaled and run through :func:`~windscope.models.inference.network_forward`
        on :attr:`workers` threads, each chunk written into its rows of the result (nothing concatenated).
        """
        from windscope.models.inference import available_cores, chunk_size, network_forward, run_chunks

        raw = np.asarray(windows, dtype=np.float64)
        if raw.ndim != 3 or raw.shape[1:] != (self.config.window, len(self.config.columns)):
            encode_inputs(raw, self.config)  # raises the shape error
        forward = network_forward(self.net, self.precision)
        result = np.empty((raw.shape[0], 2))
        shape = (self.config.window, len(self.normaliser.names))
        output_mean, output_std = self.normaliser.output_mean, self.normaliser.output_std

        def run(start: int, stop: int) -> None:
            # Scaled straight into the float32 input: scaled_inputs' values without its float64 to float32 copy.
            x = torch.empty(stop - start, *shape)
            scale_rows_into(raw[start:stop], self.config, self.normaliser, x.numpy())
            # The chunk's sum is finite when all its (z-scored, small) inputs are: one reduction, and the per-window
            # test (a window's sum) only for a chunk that fails it.
            complete = bool(torch.isfinite(x.sum()))
            if not complete:
                finite = torch.isfinite(x.sum(dim=(1, 2)))
                x[~finite] = 0.0  # computed and then discarded: a gap in one window must not touch the others
            # Normaliser.restore's arithmetic (float64) written into the result's rows.
            out = result[start:stop]
            np.multiply(forward(x).numpy(), output_std, out=out)
            out += output_mean
            if not complete:
                out[~finite.numpy()] = np.nan

        chunk = chunk_size(self.config.kind, self.precision)
        run_chunks(raw.shape[0], chunk, run, self.workers or available_cores())
        return result

    def save(self, folder: Path) -> None:
        """``weights.pt`` (a plain state_dict, loadable with ``weights_only=True``) and ``normaliser.json``."""
        torch.save(self.net.state_dict(), folder / WEIGHTS)
        self.normaliser.save(folder / "normaliser.json")

    @classmethod
    def load(cls, folder: Path, config: ModelConfig) -> NetworkEstimator:
        """The estimator saved by :meth:`save`."""
        net = build_network(config)
        net.load_state_dict(torch.load(folder / WEIGHTS, map_location="cpu", weights_only=True))
        return cls(config, net, Normaliser.load(folder / "normaliser.json"))


def _rmse(
    forward: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, y: Array, normaliser: Normaliser, chunk: int
) -> float | None:
    """The RMSE in m/s of a network's outputs on scaled inputs ``x`` against ``y``, ``chunk`` examples at a time."""
    if x.shape[0] == 0:
        return None
    scaled = np.concatenate([forward(x[i : i + chunk]).double().numpy() for i in range(0, x.shape[0], chunk)])
    return float(np.sqrt(np.mean((normaliser.restore(scaled) - y) ** 2)))


def _gradients(
    net: nn.Module, optimiser: torch.optim.Optimizer
) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """A function that sets the parameters' gradients of the mini-batch loss (MSE) and returns that loss."""
    if isinstance(net, RecurrentNet) and isinstance(net.first, nn.GRU) and isinstance(net.second, nn.GRU):
        from windscope.models.recurrent import GRUTrainingStep

        return GRUTrainingStep((net.first, net.second), net.head)
    loss_fn = nn.MSELoss()

    def through_autograd(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        optimiser.zero_grad()
        loss = loss_fn(net(x), y)
        loss.backward()
        return loss.detach()  # type: ignore[no-any-return]

    return through_autograd


def fit_network(
    config: ModelConfig,
    train_windows: Array,
    train_outputs: Array,
    validation_windows: Array,
    validation_outputs: Array,
    on_epoch: Callable[[EpochRecord], None] | None = None,
) -> tuple[NetworkEstimator, list[EpochRecord], bool]:
    """Train a GRU, LSTM or ANN.

    Args:
        config: the model config (kind, hyper-parameters, seed, threads).
        train_windows, validation_windows: window arrays (examples, window, len(config.columns)), finite.
        train_outputs, validation_outputs: (examples, 2) targets in m/s (wind, or airspeed for drag->airspeed).
        on_epoch: called after every epoch.

    Returns:
        The estimator with the best epoch's weights, the history, and whether Ctrl-C ended training early.
    """
    from windscope.models.inference import chunk_size, network_forward

    deterministic(config.threads)
    names = encoded_names(config)
    normaliser = Normaliser.fit(names, encode_inputs(train_windows, config), train_outputs)
    net = build_network(config)
    estimator = NetworkEstimator(config, net, normaliser)
    x = estimator.scaled_inputs(train_windows)
    y = torch.from_numpy(normaliser.outputs(train_outputs).astype(np.float32))
    xv = estimator.scaled_inputs(validation_windows)
    # The fused CPU kernel updates all parameters in one pass: a third of the per-step optimiser time.
    optimiser = torch.optim.Adam(net.parameters(), lr=config.learning_rate, weight_decay=config.l2, fused=True)
    schedule = torch.optim.lr_scheduler.StepLR(optimiser, step_size=config.lr_every, gamma=config.lr_drop)
    gradients = _gradients(net, optimiser)
    order = torch.Generator().manual_seed(config.seed)
    history: list[EpochRecord] = []
    best_score = math.inf
    best_state = copy.deepcopy(net.state_dict())
    started = time.perf_counter()
    interrupted = False
    # An epoch's validation pass runs on this thread while the next epoch trains, on that epoch's weights (copied
    # when it ends); its record (and ``on_epoch``) follows once the pass is done. The figures and the choice of the
    # best epoch are those of validating before training on.
    validating = ThreadPoolExecutor(max_workers=1, thread_name_prefix="validation")
    pending: tuple[int, float, float, dict[str, torch.Tensor], Future[float | None]] | None = None

    def record_pending(report: bool) -> None:
        nonlocal pending, best_score, best_state
        assert pending is not None
        epoch, train_loss, rate, state, validation = pending
        rmse = validation.result()
        pending = None
        score = rmse if rmse is not None else train_loss
        best = score < best_score
        if best:
            best_score, best_state = score, state
        record = EpochRecord(
            epoch, config.epochs, train_loss, rmse, rate, round(time.perf_counter() - started, 3), best
        )
        history.append(record)
        if report and on_epoch is not None:
            on_epoch(record)

    try:
        for epoch in range(1, config.epochs + 1):
            net.train()
            permutation = torch.randperm(x.shape[0], generator=order)
            # The epoch's order gathered once: every mini-batch is then a contiguous slice, not a gather per step.
            x_epoch, y_epoch = x[permutation], y[permutation]
            losses: list[torch.Tensor] = []
            rate = float(optimiser.param_groups[0]["lr"])
            for start in range(0, x.shape[0], config.batch):
                losses.append(gradients(x_epoch[start : start + config.batch], y_epoch[start : start + config.batch]))
                optimiser.step()
            schedule.step()
            net.eval()
            train_loss = float(torch.stack(losses).double().mean()) if losses else 0.0
            if pending is not None:
                record_pending(report=True)
            state = copy.deepcopy(net.state_dict())
            forward = network_forward(copy.deepcopy(net))  # this epoch's weights, whatever training does next
            pending = (
                epoch,
                train_loss,
                rate,
                state,
                validating.submit(
                    _rmse, forward, xv, validation_outputs, normaliser, chunk_size(config.kind, "float32")
                ),
            )
        record_pending(report=True)
    except KeyboardInterrupt:
        interrupted = True
        if pending is not None:  # an epoch trained in full before Ctrl-C: its validation is kept, as it was
            record_pending(report=False)
    finally:
        validating.shutdown(wait=True)
    net.load_state_dict(best_state)
    return NetworkEstimator(config, net, normaliser), history, interrupted
