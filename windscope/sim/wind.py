"""A turbulent wind field that varies in space and time, advected with a slowly drifting mean wind.

Each flight gets its own realisation of frozen turbulence (Taylor's hypothesis): three independent 2-D
horizontal Gaussian random fields (longitudinal u', lateral v', vertical w') synthesised spectrally with a
von Karman shape, ``Phi(k) ~ (1 + (L k)^2)^(-4/3)`` (a -5/3 inertial range in one dimension), scaled to
low-altitude intensities (sigma_u = sigma_v ~ 0.12 U, sigma_w ~ 0.08 U, after MIL-F-8785C's low-altitude
model). The field is carried downwind by the integral of the mean wind, so two points 10 m apart feel
related but different gusts, and a point downwind sees the upwind gusts later. The mean wind follows a log
profile with height and drifts in speed and direction within a flight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["CampaignWind", "FlightWind", "WindConfig", "make_flight_wind"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class WindConfig:
    """Turbulence and mean-wind parameters shared by every flight (per-flight means come from the plan)."""

    grid_step_m: float = 1.0
    grid_along: int = 4096  # cells along the mean wind (periodic)
    grid_across: int = 256  # cells across it (periodic)
    length_scale_uv_m: float = 80.0
    length_scale_w_m: float = 10.0
    intensity_uv: float = 0.12  # sigma_u / U
    intensity_w: float = 0.08  # sigma_w / U
    sigma_floor_mps: float = 0.05  # turbulence that remains in a near calm
    roughness_m: float = 0.03
    reference_height_m: float = 2.0  # height at which a flight's mean wind speed is given
    speed_drift: float = 0.15  # relative amplitude of the mean speed's slow drift within a flight
    direction_drift_deg: float = 12.0  # amplitude of the mean direction's slow drift within a flight
    drift_period_s: float = 420.0


def _von_karman_field(rng: np.random.Generator, cfg: WindConfig, length_scale: float) -> npt.NDArray[np.float32]:
    """A unit-variance periodic 2-D field with a von Karman spectrum of the given length scale."""
    nx, ny, dx = cfg.grid_along, cfg.grid_across, cfg.grid_step_m
    kx = 2.0 * np.pi * np.fft.fftfreq(nx, d=dx)
    ky = 2.0 * np.pi * np.fft.rfftfreq(ny, d=dx)
    k2 = kx[:, None] ** 2 + ky[None, :] ** 2
    amplitude = (1.0 + length_scale**2 * k2) ** (-4.0 / 6.0)
    amplitude[0, 0] = 0.0
    noise = rng.standard_normal((nx, ky.size)) + 1j * rng.standard_normal((nx, ky.size))
    field = np.fft.irfft2(noise * amplitude, s=(nx, ny))
    field /= field.std()
    return field.astype(np.float32)


@dataclass
class FlightWind:
    """The mean wind of one flight on a 1 s time grid, and its frozen turbulence at unit variance.

    ``mean_speed`` is the speed at the reference height and ``toward`` the ENU angle (rad,
    counter-clockwise from East) the air moves toward; ``shift`` is the downwind displacement of the
    frozen field (m, ENU).
    """

    times_s: Array
    mean_speed: Array
    toward: Array
    shift: Array  # (n, 2)
    basis_angle: float  # ENU angle of the field's along-wind axis
    fields: npt.NDArray[np.float32]  # (3, along, across): u', v', w'
    sigma_uv: float
    sigma_w: float

    def history(self, t: Array) -> tuple[Array, Array, Array]:
        """Mean speed, direction toward (rad) and field shift (n, 2) at times ``t`` (s from the flight start)."""
        shift = np.stack([np.interp(t, self.times_s, self.shift[:, j]) for j in (0, 1)], -1)
        return np.interp(t, self.times_s, self.mean_speed), np.interp(t, self.times_s, self.toward), shift


class CampaignWind:
    """The wind fields of every flight, stacked so that many flights are sampled in one call."""

    def __init__(self, cfg: WindConfig, flights: list[FlightWind]) -> None:
        self.cfg = cfg
        self.flights = flights
        self._fields = np.stack([f.fields for f in flights]).reshape(-1)
        self._basis = np.array([f.basis_angle for f in flights])
        self._sigma_uv = np.array([f.sigma_uv for f in flights])
        self._sigma_w = np.array([f.sigma_w for f in flights])
        self._log_ref = np.log(cfg.reference_height_m / cfg.roughness_m)

    def sample(self, flight: npt.NDArray[np.int64], speed: Array, toward: Array, shift: Array, pos_enu: Array) -> Array:
        """Wind (m/s, ENU) for samples of flights ``flight`` given their mean-wind state and positions (n, 3)."""
        cfg = self.cfg
        rel = pos_enu[:, :2] - shift
        ca, sa = np.cos(self._basis[flight]), np.sin(self._basis[flight])
        along = (rel[:, 0] * ca + rel[:, 1] * sa) / cfg.grid_step_m
        across = (-rel[:, 0] * sa + rel[:, 1] * ca) / cfg.grid_step_m
        i0f, j0f = np.floor(along), np.floor(across)
        fi, fj = (along - i0f)[:, None], (across - j0f)[:, None]
        nx, ny = cfg.grid_along, cfg.grid_across
        i0 = i0f.astype(np.int64) % nx
        j0 = j0f.astype(np.int64) % ny
        i1, j1 = (i0 + 1) % nx, (j0 + 1) % ny
        base = (flight[:, None] * 3 + np.arange(3)[None, :]) * (nx * ny)
        f = self._fields
        turb = (
            f[base + (i0 * ny + j0)[:, None]] * ((1 - fi) * (1 - fj))
            + f[base + (i1 * ny + j0)[:, None]] * (fi * (1 - fj))
            + f[base + (i0 * ny + j1)[:, None]] * ((1 - fi) * fj)
            + f[base + (i1 * ny + j1)[:, None]] * (fi * fj)
        )
        height = np.maximum(pos_enu[:, 2], 2.0 * cfg.roughness_m)
        u_along = speed * (np.log(height / cfg.roughness_m) / self._log_ref) + self._sigma_uv[flight] * turb[:, 0]
        v_across = self._sigma_uv[flight] * turb[:, 1]
        ct, st = np.cos(toward), np.sin(toward)
        out = np.empty((len(flight), 3))
        out[:, 0] = u_along * ct - v_across * st
        out[:, 1] = u_along * st + v_across * ct
        out[:, 2] = self._sigma_w[flight] * turb[:, 2]
        return out

    def at(self, flight: int, t: Array, pos_enu: Array) -> Array:
        """Wind (m/s, ENU) of one flight at times ``t`` (s from its start) and points ``pos_enu`` (n, 3)."""
        speed, toward, shift = self.flights[flight].history(t)
        index = np.full(len(t), flight, dtype=np.int64)
        return self.sample(index, speed, toward, shift, np.broadcast_to(pos_enu, (len(t), 3)))


def make_flight_wind(
    rng: np.random.Generator, cfg: WindConfig, duration_s: float, mean_speed: float, from_deg: float
) -> FlightWind:
    """Build a flight's wind: mean ``mean_speed`` (m/s at the reference height) from ``from_deg`` (meteorological)."""
    times = np.arange(0.0, duration_s + 2.0, 1.0)
    phase_speed, phase_dir = rng.uniform(0.0, 2.0 * np.pi, 2)
    slow = 2.0 * np.pi * times / cfg.drift_period_s
    walk = np.cumsum(rng.standard_normal(times.size)) * 0.004
    speed = mean_speed * (1.0 + cfg.speed_drift * np.sin(slow + phase_speed) + walk)
    speed = np.maximum(speed, 0.05)
    toward0 = np.deg2rad(270.0 - from_deg)  # meteorological "from" -> ENU angle the air moves toward
    toward = toward0 + np.deg2rad(cfg.direction_drift_deg) * np.sin(0.7 * slow + phase_dir)
    velocity = np.stack([speed * np.cos(toward), speed * np.sin(toward)], axis=-1)
    shift = np.concatenate([[[0.0, 0.0]], np.cumsum(0.5 * (velocity[1:] + velocity[:-1]), axis=0)], axis=0)
    fields = np.stack(
        [
            _von_karman_field(rng, cfg, cfg.length_scale_uv_m),
            _von_karman_field(rng, cfg, cfg.length_scale_uv_m),
            _von_karman_field(rng, cfg, cfg.length_scale_w_m),
        ]
    )
    return FlightWind(
        times_s=times,
        mean_speed=speed,
        toward=toward,
        shift=shift,
        basis_angle=float(toward0),
        fields=fields,
        sigma_uv=cfg.intensity_uv * mean_speed + cfg.sigma_floor_mps,
        sigma_w=cfg.intensity_w * mean_speed + cfg.sigma_floor_mps,
    )
