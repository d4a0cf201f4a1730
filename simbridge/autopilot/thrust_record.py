"""The vehicle's own record of low thrust in the air: the check a client cannot fake.

A client may count its own unsafe setpoints (``offboard``'s ``link.unsafe_setpoints``), but
only the vehicle knows what it applied. Every physics step with the vehicle above ground
height (``land_detector.GROUND_Z_M``) and the commanded rotor thrust ``k_f sum W_cmd^2``
below ``LOW_FRACTION`` of the weight is counted, and the steps that follow each other make
one episode: when it started and ended, the lowest thrust (a fraction of the weight), and who
commanded it: ``offboard`` (the vehicle was in OFFBOARD flying a live setpoint: the client's
command) or the mode that flew it (the autopilot's own controller, a failsafe, motors cut).
A harsh-link test holds each ``offboard`` episode against the client's log (was it the MPC's
own solution?) and wants no other kind.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from .land_detector import GROUND_Z_M

LOW_FRACTION = 0.5  # of the weight: "half of hover"
MAX_EPISODES = 256  # kept in full; later ones only counted


@dataclass
class Episode:
    start_us: int
    end_us: int
    min_fraction: float
    source: str  # "offboard" or the mode's label

    def as_dict(self) -> dict:
        return {
            "start_s": self.start_us * 1e-6,
            "end_s": self.end_us * 1e-6,
            "min_fraction": self.min_fraction,
            "source": self.source,
        }


@dataclass
class ThrustRecord:
    k_f: float
    weight_N: float
    steps: int = 0  # low-thrust steps in the air
    airborne_steps: int = 0
    min_fraction: float | None = None  # lowest thrust in the air, a fraction of the weight
    episodes: list[Episode] = field(default_factory=list)
    dropped: int = 0  # episodes beyond MAX_EPISODES
    _open: Episode | None = None

    def sample(self, t_us: int, z_m: float, omega_cmd, source: Callable[[], str]) -> None:
        """One physics step: position z (NED), the commanded rotor speeds, and who commanded
        them (asked only on a low-thrust step)."""
        if z_m > GROUND_Z_M:
            self._open = None
            return
        self.airborne_steps += 1
        w0, w1, w2, w3 = omega_cmd  # the sum of squares as sum() adds it, from int 0
        frac = self.k_f * (0 + w0 * w0 + w1 * w1 + w2 * w2 + w3 * w3) / self.weight_N
        if self.min_fraction is None or frac < self.min_fraction:
            self.min_fraction = frac
        if frac >= LOW_FRACTION:
            self._open = None
            return
        self.steps += 1
        source = source()
        ep = self._open
        if ep is not None and ep.source == source:
            ep.end_us = t_us
            ep.min_fraction = min(ep.min_fraction, frac)
            return
        self._open = Episode(t_us, t_us, frac, source)
        if len(self.episodes) < MAX_EPISODES:
            self.episodes.append(self._open)
        else:
            self.dropped += 1

    def summary(self) -> dict:
        return {
            "airborne_steps": self.airborne_steps,
            "low_thrust_steps": self.steps,
            "min_fraction": self.min_fraction,
            "episodes": [e.as_dict() for e in self.episodes],
            "episodes_dropped": self.dropped,
        }
