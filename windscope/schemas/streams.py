"""Canonical stream schemas: the columns every reader produces, with units and frames as field metadata.

Conventions fixed here, once, for every stream:

- Time: ``utc_ns`` is int64 nanoseconds since the Unix epoch, UTC (leap seconds removed from GPS time);
  ``device_ns`` is the source's own clock as logged (DataFlash TimeUS, the logger's stamp, Arduino
  millis), in nanoseconds. ``utc_ns`` is always the device clock passed through the clock model recorded
  for that (flight, device) in the ``clocks`` table; the raw ``device_ns`` is never altered.
- Global frame: East-North-Up (ENU). Body frame: Forward-Left-Up (FLU). Sources in NED/FRD (ArduPilot,
  PX4, u-blox velocities) are converted at ingest: x stays, y and z change sign in the body frame;
  north/east swap and down becomes up in the global frame.
- Attitude: ``R = Rz(yaw) Ry(pitch) Rx(roll)`` maps FLU body vectors to ENU. ``yaw`` is measured
  counter-clockwise from East (ENU); from an ArduPilot heading h (clockwise from North) it is pi/2 - h.
  ``pitch`` is positive nose-down in FLU (the FRD pitch with its sign changed); ``roll`` is unchanged.
- Wind: the velocity of the air (the direction the air moves toward), m/s, ENU. Direction columns use
  the meteorological convention (degrees clockwise from true North the wind comes from).
- Every stored table also carries ``campaign``, ``flight`` and ``source`` (the device id of
  ``campaign.toml``); readers leave those three to the warehouse.
"""

from __future__ import annotations

from dataclasses import dataclass

import pyarrow as pa

from windscope.schemas import arrowcols

__all__ = [
    "CONTEXT_FIELDS",
    "MAX_ROTORS",
    "SCHEMA_VERSION",
    "STREAMS",
    "FieldSpec",
    "StreamSpec",
    "empty_table",
    "reader_schema",
    "stored_schema",
]

SCHEMA_VERSION = "1.0.0"
MAX_ROTORS = 8


@dataclass(frozen=True)
class FieldSpec:
    """One column: Arrow type, unit (SI or as stated), frame, and a sentence of meaning."""

    name: str
    type: pa.DataType
    unit: str = ""
    frame: str = ""
    doc: str = ""
    nullable: bool = False

    def arrow(self) -> pa.Field:
        metadata = {"unit": self.unit, "frame": self.frame, "doc": self.doc}
        return pa.field(self.name, self.type, nullable=self.nullable, metadata=metadata)


@dataclass(frozen=True)
class StreamSpec:
    """A canonical stream: its name, a description and its reader columns (time columns first)."""

    name: str
    doc: str
    fields: tuple[FieldSpec, ...]

    @property
    def names(self) -> list[str]:
        return [f.name for f in self.fields]


_TIME = (
    FieldSpec("utc_ns", pa.int64(), "ns", "UTC", "nanoseconds since the Unix epoch, UTC, from the clock model"),
    FieldSpec("device_ns", pa.int64(), "ns", "device clock", "the source's own time stamp as logged, in ns"),
)

CONTEXT_FIELDS = (
    FieldSpec("campaign", pa.string(), doc="campaign name from campaign.toml"),
    FieldSpec("flight", pa.string(), doc="flight id from campaign.toml"),
    FieldSpec("source", pa.string(), doc="device id from campaign.toml (for wind_ref: the station id)"),
)


def _f64(name: str, unit: str, frame: str, doc: str, nullable: bool = False) -> FieldSpec:
    return FieldSpec(name, pa.float64(), unit, frame, doc, nullable)


_INSTANCE = FieldSpec("instance", pa.uint8(), doc="sensor instance on the device (IMU[0], IMU[1], ...)")

STREAMS: dict[str, StreamSpec] = {
    spec.name: spec
    for spec in (
        StreamSpec(
            "imu",
            "Inertial samples: specific force and angular rate in the body frame.",
            (
                *_TIME,
                _INSTANCE,
                _f64("acc_x", "m/s^2", "FLU body", "specific force, forward"),
                _f64("acc_y", "m/s^2", "FLU body", "specific force, left"),
                _f64("acc_z", "m/s^2", "FLU body", "specific force, up (about +9.81 at rest)"),
                _f64("gyr_x", "rad/s", "FLU body", "angular rate about forward"),
                _f64("gyr_y", "rad/s", "FLU body", "angular rate about left"),
                _f64("gyr_z", "rad/s", "FLU body", "angular rate about up"),
                _f64("temperature", "degC", "", "sensor temperature", nullable=True),
            ),
        ),
        StreamSpec(
            "attitude",
            "Vehicle attitude as Z-Y-X Euler angles, R = Rz(yaw) Ry(pitch) Rx(roll) maps FLU to ENU.",
            (
                *_TIME,
                _f64("roll", "rad", "FLU->ENU", "rotation about body x"),
                _f64("pitch", "rad", "FLU->ENU", "rotation about body y (positive nose down)"),
                _f64("yaw", "rad", "FLU->ENU", "heading counter-clockwise from East, wrapped to (-pi, pi]"),
            ),
        ),
        StreamSpec(
            "gnss",
            "GNSS fixes as reported by the receiver (all epochs, with and without a fix).",
            (
                *_TIME,
                _INSTANCE,
                _f64("lat", "deg", "WGS84", "latitude"),
                _f64("lon", "deg", "WGS84", "longitude"),
                _f64("alt", "m", "MSL", "altitude above mean sea level"),
                _f64("vel_e", "m/s", "ENU", "ground velocity east", nullable=True),
                _f64("vel_n", "m/s", "ENU", "ground velocity north", nullable=True),
                _f64("vel_u", "m/s", "ENU", "ground velocity up", nullable=True),
                _f64("h_acc", "m", "", "horizontal position accuracy estimate", nullable=True),
                _f64("v_acc", "m", "", "vertical position accuracy estimate", nullable=True),
                _f64("s_acc", "m/s", "", "speed accuracy estimate", nullable=True),
                FieldSpec(
                    "fix_type",
                    pa.uint8(),
                    doc="0 no fix, 1 dead reckoning, 2 2-D, 3 3-D, 4 DGNSS, 5 RTK float, 6 RTK fixed",
                ),
                FieldSpec("num_sv", pa.uint8(), doc="satellites used", nullable=True),
            ),
        ),
        StreamSpec(
            "position",
            "Local position from GNSS epochs with a fix, ENU metres from the campaign's site origin.",
            (
                *_TIME,
                _f64("pos_e", "m", "ENU site", "east of the site origin"),
                _f64("pos_n", "m", "ENU site", "north of the site origin"),
                _f64("pos_u", "m", "ENU site", "above the site origin"),
                _f64("vel_e", "m/s", "ENU", "ground velocity east", nullable=True),
                _f64("vel_n", "m/s", "ENU", "ground velocity north", nullable=True),
                _f64("vel_u", "m/s", "ENU", "ground velocity up", nullable=True),
                _f64("h_acc", "m", "", "horizontal accuracy estimate", nullable=True),
            ),
        ),
        StreamSpec(
            "rotors",
            "Rotor speeds (rpm_i, rev/min) and motor outputs (pwm_i, microseconds), motor i in the "
            "flight controller's numbering; unused columns are null.",
            (
                *_TIME,
                *(_f64(f"rpm_{i}", "rev/min", "", f"rotor {i} speed", nullable=True) for i in range(1, MAX_ROTORS + 1)),
                *(
                    _f64(f"pwm_{i}", "us", "", f"motor {i} output pulse width", nullable=True)
                    for i in range(1, MAX_ROTORS + 1)
                ),
            ),
        ),
        StreamSpec(
            "wind_ref",
            "Reference anemometer samples, one row per valid sample; lines with bad checksums or a "
            "non-zero status are not rows here but counted in the ingest report.",
            (
                *_TIME,
                _f64("wind_e", "m/s", "ENU", "air velocity toward east"),
                _f64("wind_n", "m/s", "ENU", "air velocity toward north"),
                _f64("wind_u", "m/s", "ENU", "air velocity upward (3-axis instruments)", nullable=True),
                _f64("speed", "m/s", "", "horizontal wind speed"),
                _f64("direction", "deg", "from, true North", "direction the wind comes from", nullable=True),
                FieldSpec("status", pa.uint8(), doc="instrument status code (0 = OK)"),
                _f64("speed_of_sound", "m/s", "", "reported speed of sound", nullable=True),
                _f64("sonic_temperature", "degC", "", "reported sonic temperature", nullable=True),
            ),
        ),
        StreamSpec(
            "events",
            "Discrete events: mode changes, arming, text messages, errors.",
            (
                *_TIME,
                FieldSpec("kind", pa.string(), doc="mode | message | event | error | arm"),
                FieldSpec("text", pa.string(), doc="human-readable text or mode name"),
                FieldSpec("code", pa.int64(), doc="numeric mode, event or error code", nullable=True),
            ),
        ),
        StreamSpec(
            "params",
            "Configuration parameters as logged by the device.",
            (
                *_TIME,
                FieldSpec("name", pa.string(), doc="parameter name"),
                _f64("value", "", "", "parameter value"),
            ),
        ),
    )
}


def _metadata(spec: StreamSpec) -> dict[str, str]:
    return {"windscope.stream": spec.name, "windscope.schema_version": SCHEMA_VERSION, "doc": spec.doc}


def reader_schema(stream: str) -> pa.Schema:
    """The schema a reader returns for ``stream`` (no campaign, flight or source columns)."""
    spec = STREAMS[stream]
    return pa.schema([f.arrow() for f in spec.fields], metadata=_metadata(spec))


def stored_schema(stream: str) -> pa.Schema:
    """The schema of the warehouse table of ``stream``: context columns, then the reader columns."""
    spec = STREAMS[stream]
    fields = [f.arrow() for f in CONTEXT_FIELDS] + [f.arrow() for f in spec.fields]
    return pa.schema(fields, metadata=_metadata(spec))


def empty_table(stream: str) -> pa.Table:
    """A reader table of ``stream`` with no rows."""
    return arrowcols.empty_table(reader_schema(stream))
