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

    def __init__(
        self,
        config: ModelConfig,
        normaliser: Normaliser,
        state: dict[str, torch.Tensor],
        precision: str = "float32",
        workers: int | None = None,
    ) -> None:
        """``precision`` (``float32``, the default, or ``float64``) and ``workers`` (threads; None: every core of the
        process; the outputs do not depend on it) set how :meth:`outputs` computes; attributes, changeable later."""
        self.config = config
        self.normaliser = normaliser
        self.state = state
        self.precision = precision
        self.workers = workers
        self._mean_terms: dict[torch.dtype, tuple[torch.Tensor, torch.Tensor, torch.Tensor, float, float]] = {}
        self._covariance_inverse: torch.Tensor | None = None  # (K + noise I)^-1, for the predictive variance

    def _features(self, windows: npt.ArrayLike) -> torch.Tensor:
        raw = np.asarray(windows, dtype=np.float64)
        if raw.ndim != 3 or raw.shape[1:] != (self.config.window, len(self.config.columns)):
            encode_inputs(raw, self.config)  # raises the shape error
        # Only the target row T-1 is regressed: encode that row alone, not the whole window.
        encoded = encode_rows(raw[:, self.config.window - 2, :], self.config)
        encoded -= self.normaliser.input_mean
        encoded /= self.normaliser.input_std
        return torch.from_numpy(encoded)

    def _predictor(self, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float, float]:
        """The predictive mean's constants in ``dtype``, once: the active set as the right operand of the squared
        distances' product, the weights scaled by the signal variance and by the outputs' scale (transposed:
        2 x N), the mean in m/s, ``1 / (2 alpha l^2)`` and alpha. The normaliser's ``restore`` is folded into the
        weights and the mean, so the product gives m/s."""
        if dtype not in self._mean_terms:
            s = self.state
            active = s["active"]
            alpha = float(s["log_alpha"].exp())
            inverse = float(1.0 / (2.0 * s["log_alpha"].exp() * s["log_length"].exp() ** 2))
            # [x, 1 + c |x|^2, 1] @ this = 1 + c (|x|^2 + |a|^2 - 2 x.a) = 1 + c d^2: the kernel's base in one product.
            operand = torch.cat(
                [
                    -2.0 * inverse * active,
                    torch.ones_like(active[:, :1]),
                    inverse * (active * active).sum(1, keepdim=True),
                ],
                dim=1,
            )
            output_std = torch.from_numpy(self.normaliser.output_std)
            self._mean_terms[dtype] = (
                operand.t().contiguous().to(dtype),
                (s["weights"] * s["log_scale"].exp() ** 2 * output_std).t().contiguous().to(dtype),
                torch.from_numpy(self.normaliser.restore(s["mean"].numpy())).to(dtype),
                inverse,
                alpha,
            )
        return self._mean_terms[dtype]

    def outputs(self, windows: npt.ArrayLike) -> Array:
        """(examples, 2) outputs in m/s; NaN where an input is missing.

        The predictive mean ``m + k(x, active) @ weights``, scaled back to m/s, for chunks of examples on
        :attr:`workers` threads (:func:`~windscope.models.inference.run_chunks`; each thread encodes its own chunks),
        each chunk by :func:`~windscope.models.inference.gp_forward` in cache-sized blocks: the kernel's base ``1 +
        d^2 / (2 alpha l^2)`` as one matrix product, then ``exp(-alpha log(base))`` in place, then one product with
        the weights. Only the mean: the variance is :meth:`predictive_std`'s. In :attr:`precision`: ``float64``
        equals the training kernel's mean to ~1e-12; ``float32`` (default: about half the CPU time) differs from it
        by 4.5e-4 m/s RMS, 1.9e-3 at most on the default campaign's validation and test windows, the weights
        ``K^-1 (y - m)`` summing to ~1e4 in magnitude: negligible against the model's error of tenths of a m/s
        (tests/models/test_inference.py; benchmarks/RESULTS.md).
        """
        from windscope.models.inference import available_cores, check_precision, chunk_size, gp_forward, run_chunks

        check_precision("gpr", self.precision)
        raw = np.asarray(windows, dtype=np.float64)
        if raw.ndim != 3 or raw.shape[1:] != (self.config.window, len(self.config.columns)):
            encode_inputs(raw, self.config)  # raises the shape error
        dtype = torch.float64 if self.precision == "float64" else torch.float32
        forward = gp_forward(*self._predictor(dtype))
        result = np.empty((raw.shape[0], 2))
        rows = torch.from_numpy(result)

        def run(start: int, stop: int) -> None:
            forward(self._features(raw[start:stop]), rows[start:stop])

        run_chunks(raw.shape[0], chunk_size("gpr", self.precision), run, self.workers or available_cores())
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

    def predictive_std(self, windows: npt.ArrayLike) -> Array:
        """(examples, 2) the GP's own one-sigma of each output in m/s (latent variance plus noise); NaN where an
        input is missing. Used by :mod:`windscope.models.uncertainty`, which recalibrates it on validation data.
        """
        x = self._features(windows)
        finite = torch.isfinite(x).all(dim=1)
        result = np.full((x.shape[0], 2), np.nan)
        s = self.state
        kernel = {k: s[k] for k in ("log_length", "log_alpha", "log_scale")}
        noise = s["log_noise"].exp() ** 2 + _JITTER
        with torch.inference_mode():
            if self._covariance_inverse is None:
                eye = torch.eye(s["active"].shape[0], dtype=torch.float64)
                chol = torch.linalg.cholesky(_rq(s["active"], s["active"], kernel) + noise * eye)
                self._covariance_inverse = torch.cholesky_inverse(chol)
            rows = torch.nonzero(finite).flatten()
            parts = []
            for start in range(0, rows.numel(), _PREDICT_BATCH):
                k = _rq(x[rows[start : start + _PREDICT_BATCH]], s["active"], kernel)
                latent = s["log_scale"].exp() ** 2 - ((k @ self._covariance_inverse) * k).sum(dim=1)
                parts.append((latent.clamp(min=0.0) + noise).sqrt())
            if parts:
                result[rows.numpy()] = torch.cat(parts).numpy()[:, None] * self.normaliser.output_std
        return result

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
