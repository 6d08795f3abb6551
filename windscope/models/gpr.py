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
from windscope.models.encoding import Normaliser, encode_inputs, encode_rows, encoded_names
from windscope.models.networks import WEIGHTS, deterministic

__all__ = ["GPREstimator", "fit_gpr"]

Array = npt.NDArray[np.float64]
_JITTER = 1e-6
_PREDICT_BATCH = 256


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
        self._mean_terms: dict[str, torch.Tensor] | None = None

    def _features(self, windows: npt.ArrayLike) -> torch.Tensor:
        raw = np.asarray(windows, dtype=np.float64)
        if raw.ndim != 3 or raw.shape[1:] != (self.config.window, len(self.config.columns)):
            encode_inputs(raw, self.config)  # raises the shape error
        # Only the target row T-1 is regressed: encode that row alone, not the whole window.
        encoded = encode_rows(raw[:, self.config.window - 2, :], self.config)
        encoded -= self.normaliser.input_mean
        encoded /= self.normaliser.input_std
        return torch.from_numpy(encoded)

    def _predictor(self) -> dict[str, torch.Tensor]:
        """The predictive mean's constants, once: the active set (transposed), its squared norms, the weights
        scaled by the signal variance and the kernel's scalars."""
        if self._mean_terms is None:
            s = self.state
            active = s["active"]
            self._mean_terms = {
                "active_t": active.t().contiguous(),
                "active_sq": (active * active).sum(dim=1),
                "weights": s["weights"] * s["log_scale"].exp() ** 2,
                "mean": s["mean"],
                "inv_two_alpha_l2": 1.0 / (2.0 * s["log_alpha"].exp() * s["log_length"].exp() ** 2),
                "alpha": s["log_alpha"].exp(),
            }
        return self._mean_terms

    def outputs(self, windows: npt.ArrayLike) -> Array:
        """(examples, 2) outputs in m/s; NaN where an input is missing.

        The predictive mean ``m + k(x, active) @ weights`` for blocks of :data:`_PREDICT_BATCH` examples (a 256 x
        2,000 block stays in the cache): squared distances as one matrix product (``|x|^2 + |a|^2 - 2 x a^T``) and
        the kernel as ``exp(-alpha log1p(d^2 / (2 alpha l^2)))``, both in place, instead of ``cdist`` and a
        tensor power. Float64 throughout: the weights ``K^-1 (y - m)`` sum to ~1e4 in magnitude, so a float32
        product would be off by ~1e-3 m/s. Equal to the training kernel's mean to ~1e-12
        (tests/models/test_inference.py).
        """
        x = self._features(windows)
        finite = torch.isfinite(x).all(dim=1)
        result = np.full((x.shape[0], 2), np.nan)
        rows = torch.nonzero(finite).flatten()
        terms = self._predictor()
        with torch.inference_mode():
            complete = x[rows] if rows.numel() != x.shape[0] else x
            parts = []
            for start in range(0, complete.shape[0], _PREDICT_BATCH):
                block = complete[start : start + _PREDICT_BATCH]
                squared = torch.addmm(terms["active_sq"], block, terms["active_t"], alpha=-2.0)
                squared.add_((block * block).sum(dim=1, keepdim=True)).clamp_(min=0.0)
                kernel = squared.mul_(terms["inv_two_alpha_l2"]).log1p_().mul_(-terms["alpha"]).exp_()
                parts.append(torch.addmm(terms["mean"], kernel, terms["weights"]))
            if parts:
                result[rows.numpy()] = torch.cat(parts).numpy()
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
