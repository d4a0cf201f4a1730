"""The controller contract shared by every controller.

``controller.update(t_s, x, ref) -> Command`` where ``x`` is the estimated 13-state
(pos NED, vel NED, quat wxyz body FRD -> NED, body rates FRD) and ``ref`` is a
``offboard.missions.Reference`` (``ref.sample(t)`` at any, also future, time). Controllers run every ``period_s`` and their
command is held in between (zero-order hold). They never print and never raise on a bad
solve: they fall back and say so in ``Command.status``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from offboard.missions import Reference
from simbridge.model.vehicle import VehicleParams



@dataclass
class Command:
    """What a controller asks of the vehicle for one period.

    ``motors``: rotor speed commands (rad/s) in the vehicle's motor order.
    ``rates``: normalized collective thrust (0..1, 1 = all motors at max) and body rates.
    ``u``: the wrench-level input the controller chose, for logs (paper's u1..u4 for paper).
    """

    omega_cmd_rad_s: np.ndarray | None = None
    thrust_norm: float | None = None
    rates_frd_rad_s: np.ndarray | None = None
    u: np.ndarray = field(default_factory=lambda: np.zeros(4))
    saturated: bool = False
    status: str = "ok"  # "ok" or the reason for a fallback
    solve_time_s: float = 0.0


class Controller(Protocol):
    name: str
    control: str  # "motors" | "rates"
    period_s: float

    def reset(self) -> None: ...

    def update(self, t_s: float, x: np.ndarray, ref: Reference) -> Command: ...


def allocate_motors(p: VehicleParams, G_inv: np.ndarray, wrench: np.ndarray) -> tuple[np.ndarray, bool]:
    """Wrench (T, tau) -> rotor speeds, clipped to the motor limits; returns (omega, clipped)."""
    w2 = G_inv @ wrench
    lo2, hi2 = p.omega_min_rad_s**2, p.omega_max_rad_s**2
    clipped = bool(np.any(w2 < lo2 - 1e-9) or np.any(w2 > hi2 + 1e-9))
    w2 = np.clip(w2, lo2, hi2)
    return np.sqrt(w2), clipped


def finite(*arrays) -> bool:
    return all(bool(np.all(np.isfinite(a))) for a in arrays) and not any(
        isinstance(a, float) and math.isnan(a) for a in arrays
    )
