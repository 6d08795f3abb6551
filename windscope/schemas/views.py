"""Schemas of the feature views (``state``, ``features``, ``examples``) and of the body-drag histogram table.

Frames and units follow :mod:`windscope.schemas.streams`: SI units, ENU global frame, FLU body frame, wind as the
velocity the air moves toward. Every view row carries ``campaign`` and ``flight`` (the Delta partition columns).

``state`` has one column pair per anemometer station (``wind_e_<station>``, ``wind_n_<station>``) and a
``gap_wind_<station>`` flag, so its schema depends on the stations of the campaigns in the warehouse:
:func:`state_schema` builds it from the station ids. Values of an interval without samples of a source are null
and that source's ``gap_*`` flag is true; nothing is filled in.
"""

from __future__ import annotations

from collections.abc import Sequence

import pyarrow as pa

from windscope.schemas.streams import SCHEMA_VERSION, FieldSpec

__all__ = [
    "EXAMPLES_FIELDS",
    "FEATURES_FIELDS",
    "HISTOGRAM_FIELDS",
    "SPLITS",
    "STATE_GAP_SOURCES",
    "VIEWS",
    "examples_schema",
    "features_schema",
    "histogram_schema",
    "state_schema",
    "station_fields",
]

VIEWS = ("state", "features", "examples")
SPLITS = ("train", "validation", "test")
STATE_GAP_SOURCES = ("imu", "attitude", "gnss", "rpm", "truth")


def _f64(name: str, unit: str, frame: str, doc: str, nullable: bool = True) -> FieldSpec:
    return FieldSpec(name, pa.float64(), unit, frame, doc, nullable)


def _flag(name: str, doc: str) -> FieldSpec:
    return FieldSpec(name, pa.bool_(), doc=doc)


_KEYS = (
    FieldSpec("utc_ns", pa.int64(), "ns", "UTC", "centre of the resampling interval [utc_ns - T/2, utc_ns + T/2)"),
    FieldSpec("campaign", pa.string(), doc="campaign name"),
    FieldSpec("flight", pa.string(), doc="flight id"),
)

_STATE_FIXED = (
    *_KEYS,
    _f64("pos_e", "m", "ENU site", "east of the campaign origin, GNSS interpolated to utc_ns"),
    _f64("pos_n", "m", "ENU site", "north of the campaign origin, GNSS interpolated to utc_ns"),
    _f64("pos_u", "m", "ENU site", "above the campaign origin, GNSS interpolated to utc_ns"),
    _f64("vel_e", "m/s", "ENU", "ground velocity east, GNSS interpolated to utc_ns"),
    _f64("vel_n", "m/s", "ENU", "ground velocity north, GNSS interpolated to utc_ns"),
    _f64("vel_u", "m/s", "ENU", "ground velocity up, GNSS interpolated to utc_ns"),
    _f64("acc_e", "m/s^2", "ENU", "mean over the interval of the IMU specific force rotated to ENU, minus gravity"),
    _f64("acc_n", "m/s^2", "ENU", "mean over the interval of the IMU specific force rotated to ENU, minus gravity"),
    _f64("acc_u", "m/s^2", "ENU", "mean over the interval of the IMU specific force rotated to ENU, minus gravity"),
    _f64("roll", "rad", "FLU->ENU", "mean roll over the interval"),
    _f64("pitch", "rad", "FLU->ENU", "mean pitch over the interval (positive nose down)"),
    _f64("yaw", "rad", "FLU->ENU", "mean of the unwrapped yaw over the interval, wrapped to (-pi, pi]"),
    *(_f64(f"rpm_{i}", "rev/min", "", f"mean rotor {i} speed from the RPM logger") for i in range(1, 5)),
    _f64("wind_true_e", "m/s", "ENU", "simulator's true wind at the drone (simulated campaigns only)"),
    _f64("wind_true_n", "m/s", "ENU", "simulator's true wind at the drone (simulated campaigns only)"),
    _f64("wind_true_u", "m/s", "ENU", "simulator's true wind at the drone (simulated campaigns only)"),
    *(
        _f64(f"drag_true_{axis}", "N", frame, "simulator's true drag, same sign as drag_* (simulated campaigns only)")
        for axis, frame in (("e", "ENU"), ("n", "ENU"), ("u", "ENU"), ("bx", "FLU"), ("by", "FLU"), ("bz", "FLU"))
    ),
    *(
        _flag(f"gap_{source}", f"true: the interval has no {source} samples (its columns are null)")
        for source in STATE_GAP_SOURCES
    ),
)


def station_fields(station: str) -> tuple[FieldSpec, ...]:
    """The three ``state`` columns of one anemometer station."""
    return (
        _f64(f"wind_e_{station}", "m/s", "ENU", f"mean wind toward east at station {station}"),
        _f64(f"wind_n_{station}", "m/s", "ENU", f"mean wind toward north at station {station}"),
        _flag(f"gap_wind_{station}", f"true: the interval has no valid sample of station {station}"),
    )


FEATURES_FIELDS = (
    *_KEYS,
    _f64("thrust", "N", "", "rotor thrust k sum(omega_i^2) (eq 2.7)"),
    _f64("thrust_qs", "N", "", "quasi-static thrust m (g + acc_u) / (cos pitch cos roll) (eq 2.8)"),
    FieldSpec(
        "airborne",
        pa.bool_(),
        doc="rotor thrust at least half the weight (on the ground eq 2.3 does not hold); null without rotor speeds",
        nullable=True,
    ),
    _f64("drag_e", "N", "ENU", "drag R [0,0,F] - [0,0,m g] - m a with the rotor thrust (eq 2.3)"),
    _f64("drag_n", "N", "ENU", "drag with the rotor thrust (eq 2.3)"),
    _f64("drag_u", "N", "ENU", "drag with the rotor thrust (eq 2.3)"),
    _f64("drag_qs_e", "N", "ENU", "drag with the quasi-static thrust (eqs 2.3, 2.8)"),
    _f64("drag_qs_n", "N", "ENU", "drag with the quasi-static thrust (eqs 2.3, 2.8)"),
    _f64("drag_qs_u", "N", "ENU", "drag with the quasi-static thrust (zero by construction of eq 2.8)"),
    _f64("drag_bx", "N", "FLU", "rotor-thrust drag in the body frame R^T D (eq 6.5)"),
    _f64("drag_by", "N", "FLU", "rotor-thrust drag in the body frame R^T D (eq 6.5)"),
    _f64("drag_bz", "N", "FLU", "rotor-thrust drag in the body frame R^T D (eq 6.5)"),
    _f64("drag_qs_bx", "N", "FLU", "quasi-static drag in the body frame (eq 6.5)"),
    _f64("drag_qs_by", "N", "FLU", "quasi-static drag in the body frame (eq 6.5)"),
    _f64(
        "airspeed_cd_e", "m/s", "ENU", "constant-drag airspeed from the horizontal rotor drag, S C_D = 1 m^2 (eq 4.1)"
    ),
    _f64(
        "airspeed_cd_n", "m/s", "ENU", "constant-drag airspeed from the horizontal rotor drag, S C_D = 1 m^2 (eq 4.1)"
    ),
    _f64("wind_cd_e", "m/s", "ENU", "constant-drag wind vel - airspeed_cd (eqs 2.6, 4.1)"),
    _f64("wind_cd_n", "m/s", "ENU", "constant-drag wind vel - airspeed_cd (eqs 2.6, 4.1)"),
    *(
        _f64(f"{name}_err_{axis}", "N", "FLU" if axis.startswith("b") else "ENU", f"{name}_{axis} - drag_true_{axis}")
        for name, axes in (("drag", ("e", "n", "u", "bx", "by", "bz")), ("drag_qs", ("e", "n", "u")))
        for axis in axes
    ),
)

EXAMPLES_FIELDS = (
    FieldSpec("campaign", pa.string(), doc="campaign name"),
    FieldSpec("flight", pa.string(), doc="flight id; the window's rows are this flight's state/features rows"),
    FieldSpec("start_utc_ns", pa.int64(), "ns", "UTC", "utc_ns of the window's first state row"),
    FieldSpec("target_utc_ns", pa.int64(), "ns", "UTC", "utc_ns of the target row (T-1, the second-to-last row)"),
    FieldSpec("rotation", pa.int16(), doc="rotation index i = 0..k-1 (0: the original frame)"),
    _f64("alpha", "rad", "", "rotation about global z, 2 pi i / k (eqs 6.6-6.10)", nullable=False),
    FieldSpec("split", pa.string(), doc="train | validation | test"),
    FieldSpec(
        "cell", pa.int64(), doc="reduction grid cell over (drag_bx, drag_by), row-major; null for test", nullable=True
    ),
    _f64("drag_bx", "N", "FLU", "body drag at the target row (rotation invariant)", nullable=False),
    _f64("drag_by", "N", "FLU", "body drag at the target row (rotation invariant)", nullable=False),
    _f64(
        "target_e", "m/s", "ENU rotated", "reference station wind at the target row, rotated by alpha", nullable=False
    ),
    _f64(
        "target_n", "m/s", "ENU rotated", "reference station wind at the target row, rotated by alpha", nullable=False
    ),
    _f64("target_true_e", "m/s", "ENU rotated", "true wind at the drone at the target row, rotated by alpha"),
    _f64("target_true_n", "m/s", "ENU rotated", "true wind at the drone at the target row, rotated by alpha"),
)

HISTOGRAM_FIELDS = (
    FieldSpec("stage", pa.string(), doc="before: every rotated non-test example; after: the training set"),
    _f64("bx_lo", "N", "FLU", "lower edge of the bin in drag_bx", nullable=False),
    _f64("bx_hi", "N", "FLU", "upper edge of the bin in drag_bx", nullable=False),
    _f64("by_lo", "N", "FLU", "lower edge of the bin in drag_by", nullable=False),
    _f64("by_hi", "N", "FLU", "upper edge of the bin in drag_by", nullable=False),
    FieldSpec("count", pa.int64(), doc="examples in the bin (only non-empty bins are rows)"),
)


def _schema(view: str, doc: str, fields: Sequence[FieldSpec]) -> pa.Schema:
    metadata = {"windscope.view": view, "windscope.schema_version": SCHEMA_VERSION, "doc": doc}
    return pa.schema([f.arrow() for f in fields], metadata=metadata)


def state_schema(stations: Sequence[str]) -> pa.Schema:
    """The ``state`` view's schema for these anemometer stations (in this order)."""
    fields = [*_STATE_FIXED, *(f for station in stations for f in station_fields(station))]
    return _schema("state", "Every stream of a flight on one UTC grid at the anemometer rate.", fields)


def features_schema() -> pa.Schema:
    """The ``features`` view's schema (one row per ``state`` row)."""
    return _schema("features", "Thrust, drag and constant-drag wind from each state row.", FEATURES_FIELDS)


def examples_schema() -> pa.Schema:
    """The ``examples`` view's schema (one row per selected window and rotation)."""
    return _schema("examples", "Windows of state rows with rotation, grid reduction and split.", EXAMPLES_FIELDS)


def histogram_schema() -> pa.Schema:
    """The body-frame drag histogram table's schema."""
    return _schema("drag_body_histogram", "2-D histogram of (drag_bx, drag_by).", HISTOGRAM_FIELDS)
