"""What a wind observer is: its kind, scope, inputs and training settings, as one frozen, JSON-able config.

The four scopes of the thesis (eqs 2.9-2.12, SCIENCE.md), each with and without rotor speeds:

| scope | inputs per window row | output |
|---|---|---|
| ``drag_airspeed`` | drag, attitude | airspeed V_a, then the wind triangle V_w = p_dot - V_a |
| ``drag_windspeed`` | drag, attitude, ground velocity | V_w |
| ``pure`` | attitude, ground velocity, acceleration, rotor speeds | V_w |
| ``hybrid`` | drag, attitude, ground velocity, acceleration, rotor speeds | V_w |

With rotor speeds the drag is the ``features`` view's ``drag_e, drag_n, drag_u`` (rotor thrust, eq 2.7); without, it
is ``drag_qs_e, drag_qs_n`` (quasi-static thrust, eq 2.8; its vertical component is zero by construction, so it is
left out) and the rotor speeds are not inputs. Yaw enters the networks as its cosine and sine, so that the wrap at
+-pi is not a jump of 2 pi in an input; every other column enters as stored, z-score normalised.

The physics baselines (``constant_drag``, ``polynomial``) are drag->airspeed models by construction; ``rpm`` picks
the drag they read in the same way.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from windscope.errors import WindscopeError

__all__ = [
    "BASELINE_KINDS",
    "KINDS",
    "NETWORK_KINDS",
    "SCOPES",
    "TARGETS",
    "ModelConfig",
    "ModelConfigError",
    "input_columns",
    "raw_columns",
]

NETWORK_KINDS = ("gru", "lstm", "ann")
BASELINE_KINDS = ("constant_drag", "polynomial")
KINDS = (*NETWORK_KINDS, "gpr", *BASELINE_KINDS)
SCOPES = ("drag_airspeed", "drag_windspeed", "pure", "hybrid")
TARGETS = ("station", "convection", "stations-weighted")

_DRAG_RPM = ("drag_e", "drag_n", "drag_u")
_DRAG_QS = ("drag_qs_e", "drag_qs_n")
_ATTITUDE = ("roll", "pitch", "yaw")
_VELOCITY = ("vel_e", "vel_n", "vel_u")
_ACCELERATION = ("acc_e", "acc_n", "acc_u")
_ROTORS = ("rpm_1", "rpm_2", "rpm_3", "rpm_4")
# The wind triangle (eq 2.6) needs the horizontal ground velocity even where it is not a model input.
TRIANGLE = ("vel_e", "vel_n")


# Keys of config.json computed from the fields (written for readers, ignored when read back).
_DERIVED = ("id", "columns", "inputs")


class ModelConfigError(WindscopeError):
    """A model configuration asks for something that does not exist (unknown kind, scope, target or value)."""


def input_columns(scope: str, rpm: bool) -> tuple[str, ...]:
    """The ``state``/``features`` columns a scope's model reads at each window row (before yaw's encoding)."""
    drag = _DRAG_RPM if rpm else _DRAG_QS
    rotors = _ROTORS if rpm else ()
    by_scope = {
        "drag_airspeed": (*drag, *_ATTITUDE),
        "drag_windspeed": (*drag, *_ATTITUDE, *_VELOCITY),
        "pure": (*_ATTITUDE, *_VELOCITY, *_ACCELERATION, *rotors),
        "hybrid": (*drag, *_ATTITUDE, *_VELOCITY, *_ACCELERATION, *rotors),
    }
    if scope not in by_scope:
        raise ModelConfigError(f"scope {scope!r} unknown; choose from {', '.join(SCOPES)}")
    return by_scope[scope]


def raw_columns(scope: str, rpm: bool) -> tuple[str, ...]:
    """The columns of the window arrays a model of this scope takes: its inputs, then the triangle's velocity."""
    inputs = input_columns(scope, rpm)
    return (*inputs, *(c for c in TRIANGLE if c not in inputs))


@dataclass(frozen=True)
class ModelConfig:
    """Everything that defines one trained observer; ``config.json`` of a model folder.

    Defaults are the thesis' (secs 5.4, 6.4): two recurrent layers of 90 and 48 units (dense for the ANN), L2 1e-4,
    Adam at 1e-3 multiplied by 0.2 every 10 epochs, 50 epochs, mini-batch 30, MSE loss, z-score normalisation.

    Attributes:
        kind: ``gru``, ``lstm``, ``ann``, ``gpr``, ``constant_drag`` or ``polynomial``.
        scope: one of :data:`SCOPES` (baselines: ``drag_airspeed``).
        rpm: rotor speeds available (drag from rotor thrust) or not (quasi-static thrust).
        window: rows per example; the estimate is for row ``window - 2`` (T-1).
        target: what the model learns: ``station`` (the reference station's wind), ``convection`` (that wind
            shifted by the drone's along-wind distance, eq 5.10) or ``stations-weighted`` (every station,
            weighted by inverse horizontal distance to the drone).
        reference: the station whose wind is the target (None: the campaign's first station, as the views use;
            the 2-axis WindSonic in the thesis' campaign).
        rotations: rotations per window of the training pool (None: as the examples view was materialised).
        cells: cells per axis of the reduction grid (None: as materialised; 0: no reduction, every window).
        hidden: units of the two hidden layers.
        l2: L2 penalty on every weight (Adam's coupled weight decay, as MATLAB's L2Regularization).
        learning_rate, lr_drop, lr_every: Adam's initial rate, the factor and the epochs between drops.
        epochs, batch: training epochs and mini-batch size.
        seed: seed of the weight initialisation, batch order and GPR active set.
        threads: torch CPU threads (fixed, so that results do not depend on the machine's core count).
        active_set: GPR training points (the thesis' 2,000).
        gpr_steps: Adam steps fitting the GPR kernel's hyper-parameters by the marginal likelihood.
        drag_area: S C_D of the constant-drag baseline in m^2 (None: fitted on the training set).
        name: the model id (folder name); empty: :meth:`default_name`.
    """

    kind: str
    scope: str = "hybrid"
    rpm: bool = True
    window: int = 10
    target: str = "station"
    reference: str | None = None
    rotations: int | None = None
    cells: int | None = None
    hidden: tuple[int, int] = (90, 48)
    l2: float = 1e-4
    learning_rate: float = 1e-3
    lr_drop: float = 0.2
    lr_every: int = 10
    epochs: int = 50
    batch: int = 30
    seed: int = 0
    threads: int = 1
    active_set: int = 2000
    gpr_steps: int = 100
    drag_area: float | None = 1.0
    name: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ModelConfigError(f"model kind {self.kind!r} unknown; choose from {', '.join(KINDS)}")
        if self.kind in BASELINE_KINDS and self.scope != "drag_airspeed":
            raise ModelConfigError(
                f"{self.kind} is a drag->airspeed model; give scope drag_airspeed (got {self.scope!r})"
            )
        input_columns(self.scope, self.rpm)
        if self.target not in TARGETS:
            raise ModelConfigError(f"target {self.target!r} unknown; choose from {', '.join(TARGETS)}")
        for name, value in (("window", self.window - 1), ("epochs", self.epochs), ("batch", self.batch)):
            if value < 1:
                raise ModelConfigError(f"{name} out of range ({getattr(self, name)}); window >= 2, epochs, batch >= 1")
        if self.rotations is not None and self.rotations < 1:
            raise ModelConfigError(f"rotations must be at least 1 (got {self.rotations})")
        if self.cells is not None and self.cells < 0:
            raise ModelConfigError(f"cells must be 0 (no reduction) or positive (got {self.cells})")
        if self.drag_area is not None and not self.drag_area > 0:
            raise ModelConfigError(f"drag_area (S C_D) must be positive (got {self.drag_area})")
        if self.threads < 1 or self.active_set < 10:
            raise ModelConfigError("threads must be >= 1 and active_set >= 10")

    @property
    def id(self) -> str:
        """The model id: ``name`` or :meth:`default_name`."""
        return self.name or self.default_name()

    def default_name(self) -> str:
        """``gru_hybrid_rpm``-style ids; baselines ``constant_drag`` / ``polynomial`` (``_norpm``, ``_fitted``);
        non-default data choices are appended (``_rot1``, ``_cells0``, ``_convection``, ``_ref-<station>``)."""
        if self.kind in BASELINE_KINDS:
            base = self.kind + ("_fitted" if self.kind == "constant_drag" and self.drag_area is None else "")
            base += "" if self.rpm else "_norpm"
        else:
            base = f"{self.kind}_{self.scope}_{'rpm' if self.rpm else 'norpm'}"
        if self.rotations is not None:
            base += f"_rot{self.rotations}"
        if self.cells is not None:
            base += f"_cells{self.cells}"
        if self.target != "station":
            base += f"_{self.target}"
        if self.reference is not None:
            base += f"_ref-{self.reference}"
        return base

    @property
    def inputs(self) -> tuple[str, ...]:
        """The model's input columns (see :func:`input_columns`)."""
        return input_columns(self.scope, self.rpm)

    @property
    def columns(self) -> tuple[str, ...]:
        """The columns of the window arrays :meth:`TrainedModel.predict_windows` takes, in this order."""
        return raw_columns(self.scope, self.rpm)

    def with_changes(self, **changes: Any) -> ModelConfig:
        """A copy with some fields changed (checked again)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (``config.json``), with the id and, for readers without windscope, the window columns and the
        model inputs (both derived from scope and rpm)."""
        document = asdict(self)
        document["hidden"] = list(self.hidden)
        document["id"] = self.id
        document["columns"] = list(self.columns)
        document["inputs"] = list(self.inputs)
        return document

    @classmethod
    def from_dict(cls, document: dict[str, Any], where: str = "config.json") -> ModelConfig:
        """A config from :meth:`to_dict`'s output; unknown keys are an error naming the file."""
        known = {f.name for f in fields(cls)}
        values = {k: v for k, v in document.items() if k not in _DERIVED}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ModelConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; written by a newer windscope?")
        if "kind" not in values:
            raise ModelConfigError(f"{where}: key 'kind' missing; not a windscope model config")
        if "hidden" in values:
            values["hidden"] = tuple(int(h) for h in values["hidden"])
        try:
            return cls(**values)
        except TypeError as err:
            raise ModelConfigError(f"{where}: {err}") from None
