"""Gaussian-process regression observer: rational-quadratic kernel, constant mean, a 2,000-point active set.

Why neither scikit-learn nor gpytorch: the thesis' GPR (MATLAB ``fitrgp`` with a subset-of-data active set) is an
exact GP on 2,000 points, i.e. one 2,000 x 2,000 Cholesky factorisation per likelihood evaluation, which torch
(already a dependency) does in tens of milliseconds. scikit-learn is not installed and would add ~40 MB and a
second numerical stack for one model; gpytorch adds a dependency whose value is in approximations and GPU batching
we do not need. Writing the rational-quadratic marginal likelihood in torch is about 40 lines, is deterministic on
CPU, and saves as a plain state_dict like the networks.

The model: ``y = m + f(x) + eps``, ``f ~ GP(0, s^2 (1 + |x - x'|^2 / (2 a l^2))^-a)``, one constant mean ``m`` per
output axis, shared kernel and noise for both axes (the two outputs are fitted jointly: the summed log marginal
likelihood). Inputs are the encoded, z-scored features of the target row T-1 (MATLAB's ``fitrgp`` regresses a
feature vector, not a sequence). Hyper-parameters (log l, log a, log s, log noise, m) are fitted by Adam on the
exact log marginal likelihood of the active set, chosen at random (seeded) from the training set.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch

from windscope.models.config import ModelConfig
from windscope.models.encoding import Normaliser, encode_inputs, encoded_names
from windscope.models.networks import WEIGHTS, deterministic

__all__ = ["GPREstimator", "fit_gpr"]

Array = npt.NDArray[np.float64]
_JITTER = 1e-6
_PREDICT_BATCH = 8192


def _rq(x: torch.Tensor, z: torch.Tensor, params: dict[str, torch.Tensor]) -> torch.Tensor:
    length, alpha, scale = params["log_length"].exp(), params["log_alpha"].exp(), params["log_scale"].exp()
    squared = torch.cdist(x, z).pow(2)
    return scale**2 * (1.0 + squared / (2.0 * alpha * length**2)).pow(-alpha)


class GPREstimator:
    """A fitted GP: its active set, hyper-parameters and the weights ``K^-1 (y - m)``."""

    def __init__(self, config: ModelConfig, normaliser: Normaliser, state: dict[str, torch.Tensor]) -> None:
        self.config = config
        self.normaliser = normaliser
        self.state = state

    def _features(self, windows: npt.ArrayLike) -> torch.Tensor:
        encoded = self.normaliser.inputs(encode_inputs(windows, self.config))
        return torch.from_numpy(encoded[:, self.config.window - 2, :])

    def outputs(self, windows: npt.ArrayLike) -> Array:
        """(examples, 2) outputs in m/s; NaN where an input is missing."""
        x = self._features(windows)
        finite = torch.isfinite(x).all(dim=1)
        result = np.full((x.shape[0], 2), np.nan)
        rows = torch.nonzero(finite).flatten()
        with torch.inference_mode():
            for start in range(0, rows.numel(), _PREDICT_BATCH):
                chosen = rows[start : start + _PREDICT_BATCH]
                k = _rq(x[chosen], self.state["active"], self.state)
                result[chosen.numpy()] = (k @ self.state["weights"] + self.state["mean"]).numpy()
        ok = finite.numpy()
        result[ok] = self.normaliser.restore(result[ok])
        return result

    def save(self, folder: Path) -> None:
        """``weights.pt`` (active set, weights, hyper-parameters; a plain tensor dict) and ``normaliser.json``."""
        torch.save(self.state, folder / WEIGHTS)
        self.normaliser.save(folder / "normaliser.json")

    @classmethod
    def load(cls, folder: Path, config: ModelConfig) -> GPREstimator:
        """The estimator saved by :meth:`save`."""
        state = torch.load(folder / WEIGHTS, map_location="cpu", weights_only=True)
        return cls(config, Normaliser.load(folder / "normaliser.json"), state)

    def hyperparameters(self) -> dict[str, float]:
        """Length scale, alpha, signal scale and noise (in z-scored output units)."""
        return {
            name.removeprefix("log_"): float(self.state[name].exp())
            for name in ("log_length", "log_alpha", "log_scale", "log_noise")
        }


def fit_gpr(config: ModelConfig, train_windows: Array, train_outputs: Array) -> GPREstimator:
    """Fit the GP on a seeded random active set of ``config.active_set`` training examples."""
    deterministic(config.threads)
    normaliser = Normaliser.fit(encoded_names(config), encode_inputs(train_windows, config), train_outputs)
    rng = np.random.default_rng(config.seed)
    chosen = np.sort(rng.choice(train_windows.shape[0], min(config.active_set, train_windows.shape[0]), replace=False))
    estimator = GPREstimator(config, normaliser, {})
    x = estimator._features(train_windows[chosen])
    y = torch.from_numpy(normaliser.outputs(train_outputs[chosen]))
    params = {
        name: torch.tensor(value, dtype=torch.float64, requires_grad=True)
        for name, value in (
            ("log_length", float(np.log(np.sqrt(x.shape[1])))),
            ("log_alpha", 0.0),
            ("log_scale", 0.0),
            ("log_noise", float(np.log(0.3))),
        )
    }
    mean = torch.zeros(2, dtype=torch.float64, requires_grad=True)
    optimiser = torch.optim.Adam([*params.values(), mean], lr=0.05)
    eye = torch.eye(x.shape[0], dtype=torch.float64)

    def factor() -> torch.Tensor:
        noise = params["log_noise"].exp() ** 2 + _JITTER
        return torch.linalg.cholesky(_rq(x, x, params) + noise * eye)  # type: ignore[no-any-return]

    for _ in range(config.gpr_steps):
        optimiser.zero_grad()
        chol = factor()
        residual = y - mean
        solved = torch.cholesky_solve(residual, chol)
        # Negative log marginal likelihood summed over both outputs (constants dropped).
        loss = 0.5 * (residual * solved).sum() + 2.0 * torch.log(torch.diagonal(chol)).sum()
        loss.backward()  # type: ignore[no-untyped-call]
        optimiser.step()
    with torch.no_grad():
        chol = factor()
        weights = torch.cholesky_solve(y - mean, chol)
    state = {name: p.detach().clone() for name, p in params.items()}
    state.update(active=x.clone(), weights=weights, mean=mean.detach().clone())
    return GPREstimator(config, normaliser, state)
