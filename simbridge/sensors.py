"""Telemetry imperfections: what the vehicle reports instead of the truth, when configured
(Gaussian noise on position, velocity, attitude and rates, and a fixed latency). Off by
default; then the measured state IS the truth state.

The RNG draws once per physics step (``sample``), so its stream depends on simulated time
only: keepalives or requested messages never consume it and lockstep stays bit-identical.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .model.quat import qmul


@dataclass(frozen=True)
class TelemetryConfig:
    """Optional measurement imperfections (off by default); noise is Gaussian, 1 sigma."""

    pos_noise_m: float = 0.0
    vel_noise_m_s: float = 0.0
    att_noise_rad: float = 0.0
    gyro_noise_rad_s: float = 0.0
    latency_ms: int = 0

    @property
    def enabled(self) -> bool:
        return bool(
            self.pos_noise_m
            or self.vel_noise_m_s
            or self.att_noise_rad
            or self.gyro_noise_rad_s
            or self.latency_ms
        )


class Telemetry:
    """Delayed + noisy truth: ``sample(x)`` each physics step, ``measure()`` when building."""

    def __init__(self, cfg: TelemetryConfig, dt_us: int, seed: int):
        self.cfg = cfg
        self._rng = np.random.default_rng(seed)
        self._delay: deque = deque(maxlen=max(1, cfg.latency_ms * 1000 // dt_us) + 1)
        self._noise = np.zeros(12)

    def sample(self, x: np.ndarray) -> None:
        self._delay.append(x)
        self._noise = self._rng.standard_normal(12)

    def measure(self, x: np.ndarray) -> np.ndarray:
        tel = self.cfg
        base = self._delay[0] if self._delay else x
        m = base.copy()
        n = self._noise
        m[0:3] += tel.pos_noise_m * n[0:3]
        m[3:6] += tel.vel_noise_m_s * n[3:6]
        if tel.att_noise_rad:
            h = 0.5 * tel.att_noise_rad
            qw, qx, qy, qz = qmul(tuple(m[6:10]), (1.0, h * n[6], h * n[7], h * n[8]))
            nn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            m[6:10] = (qw / nn, qx / nn, qy / nn, qz / nn)
        m[10:13] += tel.gyro_noise_rad_s * n[9:12]
        return m
