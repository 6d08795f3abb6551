"""From window arrays of view columns to model inputs: yaw as cosine and sine, then z-score normalisation.

A window array has shape (examples, window, columns) in the order of :attr:`ModelConfig.columns`; its first
``len(config.inputs)`` columns are the model's inputs. The :class:`Normaliser` is fitted on the training set only
and saved beside the weights (``normaliser.json``), so a model folder maps raw view columns to estimates alone.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from windscope.models.config import ModelConfig, ModelConfigError

__all__ = ["Normaliser", "encode_inputs", "encode_rows", "encoded_names", "scale_rows_into"]

Array = npt.NDArray[np.float64]
# A column whose training spread is below this is constant; it is centred but not scaled (no division by ~0).
_MIN_STD = 1e-9


def encoded_names(config: ModelConfig) -> list[str]:
    """Names of the encoded input features: the inputs with ``yaw`` replaced by ``cos_yaw, sin_yaw``."""
    names: list[str] = []
    for name in config.inputs:
        names.extend(("cos_yaw", "sin_yaw") if name == "yaw" else (name,))
    return names


def encode_inputs(windows: npt.ArrayLike, config: ModelConfig) -> Array:
    """The model's input features of window arrays (examples, window, len(config.columns)), before scaling."""
    raw = np.asarray(windows, dtype=np.float64)
    if raw.ndim != 3 or raw.shape[2] != len(config.columns) or raw.shape[1] != config.window:
        raise ModelConfigError(
            f"windows of shape {raw.shape} given; this model takes (examples, {config.window}, "
            f"{len(config.columns)}) with columns {', '.join(config.columns)}"
        )
    return encode_rows(raw, config)


def encode_rows(rows: npt.NDArray[np.float64], config: ModelConfig) -> Array:
    """The input features of arrays whose last axis is ``config.columns`` (any leading shape), before scaling.

    A fresh array: callers may scale it in place.
    """
    # One gather of the input columns (yaw twice), then cos and sin in place: a single pass over the rows.
    source = [j for j, name in enumerate(config.inputs) for _ in range(2 if name == "yaw" else 1)]
    out = rows[..., source]
    if "yaw" in config.inputs:
        at = source.index(config.inputs.index("yaw"))
        out[..., at] = np.cos(out[..., at])
        out[..., at + 1] = np.sin(out[..., at + 1])
    return out


def scale_rows_into(
    rows: npt.NDArray[np.float64], config: ModelConfig, normaliser: Normaliser, out: npt.NDArray[np.floating[Any]]
) -> None:
    """Write the scaled input features of ``rows`` (examples, ..., ``config.columns``) into ``out`` (examples, ...,
    encoded features; float32 or float64, C-contiguous).

    The values of ``normaliser.inputs(encode_rows(rows, config))`` rounded to ``out``'s dtype, bit for bit (the
    same float64 cosine, sine, subtraction and division per element), with fewer passes and loops: each example's
    rows are one line of ``rows`` (a window: 10 x 16 values) gathered in one ``take``, the mean and the spread are
    repeated along such a line, so that numpy's loops run over whole examples rather than 17 features at a time,
    and the division writes ``out`` directly (numpy rounds each float64 quotient), with no float32 copy. The
    float64 division and numpy's (scalar) cosine and sine are most of what is left: faster forms of either (a
    reciprocal, torch's vectorised cosine) would change the last bits.
    """
    count, features = rows.shape[0], len(normaliser.input_mean)
    per_example = math.prod(rows.shape[1:-1])  # rows per example: the window's, or 1
    source = [j for j, name in enumerate(config.inputs) for _ in range(2 if name == "yaw" else 1)]
    lines = (np.arange(per_example)[:, None] * rows.shape[-1] + np.asarray(source)).ravel()
    encoded = np.take(rows.reshape(count, -1), lines, axis=1)
    if "yaw" in config.inputs:
        at = source.index(config.inputs.index("yaw"))
        by_feature = encoded.reshape(count, per_example, features)
        np.cos(by_feature[..., at], out=by_feature[..., at])
        np.sin(by_feature[..., at + 1], out=by_feature[..., at + 1])
    np.subtract(encoded, np.tile(normaliser.input_mean, per_example), out=encoded)
    # One line per example of ``out`` too: a ValueError, not a silent copy, for an ``out`` not C-contiguous.
    np.divide(encoded, np.tile(normaliser.input_std, per_example), out=out.reshape(count, -1, copy=False))


@dataclass(frozen=True)
class Normaliser:
    """Z-score normalisation of the encoded inputs (per feature) and of the two outputs.

    Attributes:
        names: the encoded feature names (:func:`encoded_names`).
        input_mean, input_std: per feature, over every row of every training window.
        output_mean, output_std: per output axis, over the training targets.
    """

    names: tuple[str, ...]
    input_mean: Array
    input_std: Array
    output_mean: Array
    output_std: Array

    @classmethod
    def fit(cls, names: list[str], inputs: Array, outputs: Array) -> Normaliser:
        """Fitted on training inputs (examples, window, features) and outputs (examples, 2)."""
        flat = inputs.reshape(-1, inputs.shape[-1])
        std = flat.std(axis=0)
        out_std = outputs.std(axis=0)
        return cls(
            names=tuple(names),
            input_mean=flat.mean(axis=0),
            input_std=np.where(std > _MIN_STD, std, 1.0),
            output_mean=outputs.mean(axis=0),
            output_std=np.where(out_std > _MIN_STD, out_std, 1.0),
        )

    def inputs(self, encoded: Array) -> Array:
        """Scaled inputs."""
        return (encoded - self.input_mean) / self.input_std

    def outputs(self, values: Array) -> Array:
        """Scaled outputs (training targets)."""
        return (values - self.output_mean) / self.output_std

    def restore(self, scaled: Array) -> Array:
        """Outputs in m/s from scaled outputs."""
        return scaled * self.output_std + self.output_mean

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (``normaliser.json``)."""
        return {
            "names": list(self.names),
            "input_mean": self.input_mean.tolist(),
            "input_std": self.input_std.tolist(),
            "output_mean": self.output_mean.tolist(),
            "output_std": self.output_std.tolist(),
            "how": "scaled = (value - mean) / std; features are encoded inputs (yaw as cos_yaw, sin_yaw)",
        }

    def save(self, path: Path) -> None:
        """Write ``normaliser.json``."""
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")

    @classmethod
    def load(cls, path: Path) -> Normaliser:
        """Read ``normaliser.json``."""
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
            return cls(
                names=tuple(d["names"]),
                input_mean=np.asarray(d["input_mean"], dtype=np.float64),
                input_std=np.asarray(d["input_std"], dtype=np.float64),
                output_mean=np.asarray(d["output_mean"], dtype=np.float64),
                output_std=np.asarray(d["output_std"], dtype=np.float64),
            )
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ModelConfigError(f"{path}: normaliser cannot be read ({err}); train the model again") from None
