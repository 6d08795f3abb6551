"""Real-time use on board (the thesis' future work): one state sample in, the current wind estimate out.

:class:`StreamingEstimator` keeps the last ``window`` samples in a ring buffer. A sample is a mapping of view
column names to values; it needs the model's columns (:attr:`TrainedModel.columns`), or, when the estimator knows
the vehicle (``mass_kg`` and, with rotor speeds, ``thrust_constant``), the raw state columns from which it computes
the drag the same way the ``features`` view does (eqs 2.3, 2.7, 2.8). Each :meth:`StreamingEstimator.update`
returns the estimate for the second-to-last sample received (T-1, as in training: one sample, 0.25 s at 4 Hz, of
latency), or None until ``window`` samples have arrived; a sample with a missing value restarts the window, as
a gap does in the views. The estimate comes with its one-sigma per axis (:class:`WindEstimate`: the wind at the
drone's, from the model's calibration; NaN for a model without one), as ``predict`` gives it.

:func:`export_torchscript` writes a GRU/LSTM/ANN with its encoding, normalisation and wind triangle as one
TorchScript module (no windscope needed to run it: ``torch.jit.load(path)(windows)``, windows of shape
(n, window, columns) in the order of ``config.json``'s ``columns``). torch 2.13 deprecates TorchScript in favour of
``torch.export``; it is kept here because a TorchScript file runs in libtorch's C++ runtime on a companion computer
without Python, which is the on-board use the thesis proposes, and because it needs no new dependency.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import torch
from torch import nn
from torch.jit._trace import TracerWarning

from windscope.errors import WindscopeError
from windscope.models.config import NETWORK_KINDS, TRIANGLE
from windscope.models.registry import TrainedModel
from windscope.physics import drag_global, rotation_matrix, thrust_from_rpm, thrust_quasi_static

__all__ = ["StreamingError", "StreamingEstimator", "WindEstimate", "export_torchscript"]

Array = npt.NDArray[np.float64]
_ROTORS = ("rpm_1", "rpm_2", "rpm_3", "rpm_4")


class StreamingError(WindscopeError):
    """A streamed sample lacks what the model needs, or the model cannot be exported."""


class WindEstimate(NamedTuple):
    """One streamed estimate: the wind (east, north; m/s, ENU, toward) and its one-sigma per axis (NaN: the model
    has no calibration)."""

    wind_e: float
    wind_n: float
    wind_e_std: float
    wind_n_std: float


class StreamingEstimator:
    """Wind estimates from a stream of state samples, one at a time.

    Args:
        model: a trained model (any kind).
        mass_kg: the vehicle mass, to compute drag from raw state samples (None: samples carry the drag columns).
        thrust_constant: k per rotor (N s^2), for the rotor-thrust drag of models with rotor speeds.
    """

    def __init__(
        self, model: TrainedModel, *, mass_kg: float | None = None, thrust_constant: float | None = None
    ) -> None:
        self.model = model
        self.mass_kg = mass_kg
        self.thrust_constant = thrust_constant
        self._columns = model.columns
        window = model.window
        # A ring of twice the window: each sample is written at p and p + window, so the last ``window`` samples are
        # always one contiguous slice (no shifting, no allocation per update).
        self._ring = torch.full((1, 2 * window, len(self._columns)), float("nan"), dtype=torch.float32)
        self._ring_values = self._ring.numpy()[0]
        self._position = 0
        self._filled = 0
        # One thread: a single window is too small to share, and a second thread only adds wake-up jitter.
        torch.set_num_threads(1)
        self._network = _network_forward(model)

    def reset(self) -> None:
        """Forget the samples received (a new flight, or after a gap)."""
        self._filled = 0

    def _drag(self, sample: Mapping[str, float]) -> dict[str, float]:
        if self.mass_kg is None:
            return {}
        R = rotation_matrix(np.array([sample["roll"]]), np.array([sample["pitch"]]), np.array([sample["yaw"]]))
        acc = np.array([[sample["acc_e"], sample["acc_n"], sample["acc_u"]]])
        if self.model.config.rpm:
            if self.thrust_constant is None:
                raise StreamingError("a model with rotor speeds needs thrust_constant to compute drag from raw samples")
            thrust = thrust_from_rpm(np.array([[sample[c] for c in _ROTORS]]), self.thrust_constant)
            d = drag_global(R, thrust, acc, self.mass_kg)[0]
            return {"drag_e": float(d[0]), "drag_n": float(d[1]), "drag_u": float(d[2])}
        thrust = thrust_quasi_static(acc[:, 2], np.array([sample["roll"]]), np.array([sample["pitch"]]), self.mass_kg)
        d = drag_global(R, thrust, acc, self.mass_kg)[0]
        return {"drag_qs_e": float(d[0]), "drag_qs_n": float(d[1])}

    def update(self, sample: Mapping[str, float]) -> WindEstimate | None:
        """Take the next sample; returns the wind at the previous sample with its one-sigma, or None.

        Raises:
            StreamingError: the sample lacks a column the model needs (and it cannot be computed).
        """
        try:
            values = [sample[c] for c in self._columns]
        except KeyError:
            try:
                merged = {**sample, **self._drag(sample)}
                values = [merged[c] for c in self._columns]
            except KeyError as err:
                raise StreamingError(
                    f"sample lacks {err.args[0]!r}; model {self.model.id} needs {', '.join(self._columns)} "
                    "(or the raw state and mass_kg/thrust_constant to compute the drag)"
                ) from None
        row = np.asarray(values, dtype=np.float64)  # None (a null of the views) becomes NaN
        if not np.isfinite(row).all():
            self.reset()
            return None
        window = self.model.window
        at = self._position
        self._ring_values[at] = row
        self._ring_values[at + window] = row
        self._position = (at + 1) % window
        self._filled = min(self._filled + 1, window)
        if self._filled < window:
            return None
        latest = self._ring[:, at + 1 : at + 1 + window]
        if self._network is not None:
            with torch.inference_mode():
                out = self._network(latest)[0].tolist()
            wind = np.array([out])
        else:
            wind = self.model.predict_windows(latest.double().numpy())
        sigma = self.model.uncertainty(self._ring_values[at + 1 : at + 1 + window][None], wind)
        std = (float("nan"), float("nan")) if sigma is None else (float(sigma[0, 0]), float(sigma[0, 1]))
        return WindEstimate(float(wind[0, 0]), float(wind[0, 1]), *std)


class _Exported(nn.Module):
    """Raw windows -> wind: yaw as cos/sin, z-score, the network, outputs scaled back, the triangle if needed."""

    source: torch.Tensor
    input_mean: torch.Tensor
    input_std: torch.Tensor
    output_mean: torch.Tensor
    output_std: torch.Tensor

    def __init__(self, model: TrainedModel) -> None:
        super().__init__()
        from windscope.models.networks import NetworkEstimator

        estimator = model.estimator
        assert isinstance(estimator, NetworkEstimator)  # only networks are exported
        config = model.config
        self.net = estimator.net
        n = estimator.normaliser
        inputs = config.inputs
        # The encoded features as one gather of view columns (yaw twice, then cos and sin of its two copies).
        source = [config.columns.index(c) for c in inputs for _ in range(2 if c == "yaw" else 1)]
        self.register_buffer("source", torch.tensor(source, dtype=torch.long))
        self.has_yaw = "yaw" in inputs
        self.yaw_at = source.index(config.columns.index("yaw")) if self.has_yaw else 0
        self.register_buffer("input_mean", torch.tensor(n.input_mean, dtype=torch.float32))
        self.register_buffer("input_std", torch.tensor(n.input_std, dtype=torch.float32))
        self.register_buffer("output_mean", torch.tensor(n.output_mean, dtype=torch.float32))
        self.register_buffer("output_std", torch.tensor(n.output_std, dtype=torch.float32))
        self.airspeed = config.scope == "drag_airspeed"
        self.velocity_index = [config.columns.index(c) for c in TRIANGLE]
        self.target_row = config.window - 2

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        """(n, window, columns) float32 -> (n, 2) wind east, north in m/s."""
        x = windows.index_select(2, self.source)
        if self.has_yaw:
            y = self.yaw_at
            x = torch.cat(
                [x[..., :y], torch.cos(x[..., y : y + 1]), torch.sin(x[..., y + 1 : y + 2]), x[..., y + 2 :]], -1
            )
        x = (x - self.input_mean) / self.input_std
        out = self.net(x) * self.output_std + self.output_mean
        if self.airspeed:
            at = windows[:, self.target_row, :]
            out = torch.stack([at[:, self.velocity_index[0]], at[:, self.velocity_index[1]]], dim=1) - out
        return out  # type: ignore[no-any-return]


def _network_forward(model: TrainedModel) -> torch.jit.ScriptModule | None:
    if model.config.kind not in NETWORK_KINDS:
        return None
    exported = _Exported(model).eval()
    example = torch.zeros((1, model.window, len(model.columns)), dtype=torch.float32)
    # The tracer warns that nn.GRU's input-size checks become constants: they are, for this model's fixed shapes.
    with torch.inference_mode(), warnings.catch_warnings():
        warnings.simplefilter("ignore", TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)  # see the module docstring: TorchScript on purpose
        return torch.jit.trace(exported, example, check_trace=False)  # type: ignore[no-untyped-call,no-any-return]


def export_torchscript(model: TrainedModel, path: str | os.PathLike[str]) -> Path:
    """Write the model (GRU, LSTM or ANN) as a TorchScript file that maps raw windows to wind.

    Raises:
        StreamingError: the model is not a network (GPR and baselines have no TorchScript form here).
    """
    module = _network_forward(model)
    if module is None:
        raise StreamingError(f"model {model.id} is a {model.config.kind}; only gru, lstm and ann export to TorchScript")
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    module.save(str(target))
    return target
