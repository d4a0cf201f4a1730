"""External disturbances: separate objects with their own seeded ``numpy.random.Generator``.

Contract: ``update(t_s, x) -> (force_ned_N, torque_frd_Nm)``, called once per physics step
with increasing time; the result is held over that step. A disturbance never writes into
the vehicle state. Configs live in ``configs/disturbances/``:

- ``none``: zero.
- ``wind``: a constant horizontal force (a fraction of the weight, ~5 %) plus a sinusoidal
  gust along the same direction; the seed draws the gust phase and a small direction jitter.
- ``turbulence``: Dryden-type coloured noise. Gust velocity per world axis is a first-order
  Gauss-Markov process with Dryden's longitudinal spectrum
  ``H(s) = sigma sqrt(2 L / (pi V)) / (1 + (L / V) s)`` (time constant L / V), discretized
  exactly; the force is the linear drag of the air-relative velocity,
  ``k (v_mean + v_gust)``, with k the vehicle's ``k_t`` unless configured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .model.config import ConfigError, Reader, open_config
from .model.vehicle import VehicleParams

ZERO3 = (0.0, 0.0, 0.0)


class Disturbance:
    name = "none"

    def update(self, t_s: float, x: np.ndarray) -> tuple[tuple, tuple]:
        return ZERO3, ZERO3

    def describe(self) -> str:
        return "no disturbance"


@dataclass
class Wind(Disturbance):
    mean_force_ned_N: tuple[float, float, float]
    gust_amplitude_N: float
    gust_period_s: float
    gust_phase_rad: float
    name: str = "wind"

    def update(self, t_s: float, x: np.ndarray) -> tuple[tuple, tuple]:
        fx, fy, fz = self.mean_force_ned_N
        mag = math.hypot(fx, fy)
        ux, uy = (fx / mag, fy / mag) if mag > 0 else (1.0, 0.0)
        g = self.gust_amplitude_N * math.sin(
            2 * math.pi * t_s / self.gust_period_s + self.gust_phase_rad
        )
        return (fx + g * ux, fy + g * uy, fz), ZERO3

    def describe(self) -> str:
        f = math.hypot(*self.mean_force_ned_N)
        return (
            f"wind {f:.3f} N mean + {self.gust_amplitude_N:.3f} N gust / {self.gust_period_s:g} s"
        )


class Turbulence(Disturbance):
    name = "turbulence"
    _BLOCK = 4096

    def __init__(
        self,
        sigma_m_s: tuple[float, float, float],
        length_scale_m: tuple[float, float, float],
        airspeed_m_s: float,
        mean_wind_ned_m_s: tuple[float, float, float],
        drag_N_s_m: tuple[float, float, float],
        seed: int,
    ):
        self.sigma = np.asarray(sigma_m_s, dtype=float)
        self.tau_s = np.asarray(length_scale_m, dtype=float) / airspeed_m_s
        self.mean = np.asarray(mean_wind_ned_m_s, dtype=float)
        self.drag = np.asarray(drag_N_s_m, dtype=float)
        self.rng = np.random.default_rng(seed)
        # stationary start: the gust state is drawn from its steady-state distribution
        self.gust = self.sigma * self.rng.standard_normal(3)
        self._t = None
        self._noise = np.empty((0, 3))
        self._i = 0

    def _next_noise(self) -> np.ndarray:
        if self._i >= len(self._noise):
            self._noise = self.rng.standard_normal((self._BLOCK, 3))
            self._i = 0
        n = self._noise[self._i]
        self._i += 1
        return n

    def update(self, t_s: float, x: np.ndarray) -> tuple[tuple, tuple]:
        if self._t is not None and t_s > self._t:
            a = np.exp(-(t_s - self._t) / self.tau_s)
            self.gust = a * self.gust + self.sigma * np.sqrt(1.0 - a * a) * self._next_noise()
        self._t = t_s
        f = self.drag * (self.mean + self.gust)
        return (float(f[0]), float(f[1]), float(f[2])), ZERO3

    def describe(self) -> str:
        return (
            f"Dryden-type turbulence sigma {tuple(self.sigma)} m/s, "
            f"tau {tuple(np.round(self.tau_s, 2))} s"
        )


KINDS = ("none", "wind", "turbulence")


def parse_disturbance(r: Reader, vehicle: VehicleParams, seed: int) -> Disturbance:
    kind = r.string("kind", choices=KINDS)
    # Each disturbance draws from its own stream, independent of any other user of `seed`.
    rng = np.random.default_rng([seed, 0xD157])
    if kind == "none":
        return Disturbance()
    if kind == "wind":
        frac = r.number("force_fraction_of_weight", ge=0.0, le=1.0)
        az = math.radians(r.number("direction_deg", 45.0))
        jitter = math.radians(r.number("direction_jitter_deg", 10.0, ge=0.0))
        az += jitter * (2 * rng.random() - 1)
        mag = frac * vehicle.weight_N
        return Wind(
            mean_force_ned_N=(mag * math.cos(az), mag * math.sin(az), 0.0),
            gust_amplitude_N=r.number("gust_fraction_of_weight", 0.02, ge=0.0) * vehicle.weight_N,
            gust_period_s=r.number("gust_period_s", 5.0, gt=0.0),
            gust_phase_rad=2 * math.pi * rng.random(),
        )
    drag = r.vector(
        "drag_N_s_m", 3, vehicle.drag_translational_N_s_m, lambda v: v >= 0, "must be >= 0"
    )
    return Turbulence(
        sigma_m_s=r.vector("sigma_m_s", 3, check=lambda v: v >= 0, what="must be >= 0"),
        length_scale_m=r.vector("length_scale_m", 3, check=lambda v: v > 0, what="must be > 0"),
        airspeed_m_s=r.number("airspeed_m_s", gt=0.0),
        mean_wind_ned_m_s=r.vector("mean_wind_ned_m_s", 3, (0.0, 0.0, 0.0)),
        drag_N_s_m=drag,
        seed=int(rng.integers(2**63)),
    )


def make_disturbance(name_or_path: str, vehicle: VehicleParams, seed: int = 0) -> Disturbance:
    """Load ``configs/disturbances/<name>.yaml`` (or a path) for this vehicle and seed."""
    return parse_disturbance(open_config("disturbances", name_or_path), vehicle, seed)


__all__ = ["ConfigError", "Disturbance", "Turbulence", "Wind", "make_disturbance"]
