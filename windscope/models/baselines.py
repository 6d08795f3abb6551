"""The physics baselines, usable through the same interface as the learned observers.

- ``constant_drag`` (eq 4.1): ``|V_a| = sqrt(2 |D| / (rho S C_D))`` along the horizontal drag, S C_D = 1 m^2 as the
  thesis, or fitted (``drag_area=None``) by least squares of the airspeed on the training set.
- ``polynomial`` (sec 5.4.1): two independent third-order least-squares fits, ``D_e -> V_ae`` and ``D_n -> V_an``.

Both read the drag at the target row T-1 of each window (rotor thrust with ``rpm``, quasi-static without) and
return the airspeed; the wind follows from the triangle V_w = p_dot - V_a. Fitting uses the training targets
(the reference station's wind), never the simulator's truth.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from windscope.models.config import ModelConfig, ModelConfigError
from windscope.physics import AIR_DENSITY, airspeed_constant_drag

__all__ = ["PARAMETERS", "BaselineEstimator", "fit_baseline", "fit_drag_area"]

Array = npt.NDArray[np.float64]
PARAMETERS = "parameters.json"
_POLY_ORDER = 3


def _drag(windows: npt.ArrayLike, config: ModelConfig) -> tuple[Array, Array]:
    raw = np.asarray(windows, dtype=np.float64)
    row = raw[:, config.window - 2, :]
    return row[:, 0], row[:, 1]  # the scope's drag east and north come first (see config.input_columns)


def fit_drag_area(drag_e: Array, drag_n: Array, air_e: Array, air_n: Array) -> tuple[float, float]:
    """Least-squares S C_D of the constant-drag law, and its one-sigma uncertainty (m^2).

    The law is ``V_a = c sqrt(|D|) D/|D|`` with ``c = sqrt(2 / (rho S C_D))``; ``c`` is linear, so its least-squares
    value and standard error are closed-form, and S C_D's uncertainty follows by first-order propagation.
    """
    magnitude = np.hypot(drag_e, drag_n)
    ok = np.isfinite(magnitude) & np.isfinite(air_e) & np.isfinite(air_n) & (magnitude > 0)
    if ok.sum() < 3:
        raise ModelConfigError("fewer than 3 usable examples to fit S C_D; give a fixed drag area instead")
    root = np.sqrt(magnitude[ok])
    u = np.stack([drag_e[ok] / magnitude[ok] * root, drag_n[ok] / magnitude[ok] * root], axis=1)
    v = np.stack([air_e[ok], air_n[ok]], axis=1)
    norm = float(np.sum(u * u))
    c = float(np.sum(u * v)) / norm
    if not c > 0:
        raise ModelConfigError(
            "the fitted drag law has a non-positive coefficient; the drag does not follow the airspeed"
        )
    residual = v - c * u
    sigma2 = float(np.sum(residual**2)) / max(v.size - 1, 1)
    c_err = math.sqrt(sigma2 / norm)
    area = 2.0 / (AIR_DENSITY * c**2)
    return area, 4.0 / (AIR_DENSITY * c**3) * c_err


class BaselineEstimator:
    """A constant-drag or polynomial baseline with its parameters."""

    def __init__(self, config: ModelConfig, parameters: dict[str, Any]) -> None:
        self.config = config
        self.parameters = parameters

    def outputs(self, windows: npt.ArrayLike) -> Array:
        """(examples, 2) airspeed in m/s at T-1; NaN where the drag is missing."""
        d_e, d_n = _drag(windows, self.config)
        if self.config.kind == "constant_drag":
            air_e, air_n = airspeed_constant_drag(d_e, d_n, s_cd=float(self.parameters["drag_area"]))
        else:
            air_e = np.polyval(self.parameters["poly_e"], d_e)
            air_n = np.polyval(self.parameters["poly_n"], d_n)
        out = np.stack([air_e, air_n], axis=1)
        out[~(np.isfinite(d_e) & np.isfinite(d_n))] = np.nan
        return out

    def save(self, folder: Path) -> None:
        """``parameters.json``."""
        (folder / PARAMETERS).write_text(json.dumps(self.parameters, indent=2) + "\n", encoding="utf-8")

    @classmethod
    def load(cls, folder: Path, config: ModelConfig) -> BaselineEstimator:
        """The baseline saved by :meth:`save`."""
        path = folder / PARAMETERS
        try:
            return cls(config, json.loads(path.read_text(encoding="utf-8")))
        except (OSError, ValueError) as err:
            raise ModelConfigError(f"{path}: baseline parameters cannot be read ({err}); train it again") from None


def fit_baseline(config: ModelConfig, train_windows: Array, train_airspeed: Array) -> BaselineEstimator:
    """Fit (or, for a fixed S C_D, just record) a baseline on training windows and airspeed targets."""
    d_e, d_n = _drag(train_windows, config)
    if config.kind == "constant_drag":
        if config.drag_area is not None:
            return BaselineEstimator(config, {"drag_area": config.drag_area, "fitted": False})
        area, error = fit_drag_area(d_e, d_n, train_airspeed[:, 0], train_airspeed[:, 1])
        return BaselineEstimator(config, {"drag_area": area, "drag_area_std": error, "fitted": True})
    parameters: dict[str, Any] = {"order": _POLY_ORDER}
    for axis, d, v in (("e", d_e, train_airspeed[:, 0]), ("n", d_n, train_airspeed[:, 1])):
        ok = np.isfinite(d) & np.isfinite(v)
        parameters[f"poly_{axis}"] = np.polyfit(d[ok], v[ok], _POLY_ORDER).tolist()
    return BaselineEstimator(config, parameters)
