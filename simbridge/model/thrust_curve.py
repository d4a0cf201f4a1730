"""Motor command -> rotor speed, PX4's ``THR_MDL_FAC`` thrust model.

PX4 models each motor's static thrust as a function of the normalized command
``u in [0, 1]`` (``src/lib/mixer_module``, parameter ``THR_MDL_FAC``)::

    t(u) = fac * u**2 + (1 - fac) * u          thrust fraction of one motor, in [0, 1]

``fac = 0`` is a motor whose thrust is linear in its command, ``fac = 1`` one whose
*speed* is linear in it (thrust ~ speed^2). PX4's allocator wants linear thrust, so it
inverts this curve before writing the motor outputs; simbridge does the same, so

* the collective thrust of attitude / rate setpoints is **linear in force**:
  ``thrust_norm = 1.0`` means every motor at full speed, i.e. ``T = max_thrust_N``
  (``n * k_f * omega_max^2``), and the hover thrust is ``weight / max_thrust_N``
  (paper_quad 0.141, iris_x 0.521; see docs/simbridge.md);
* a raw motor command ``u`` (SET_ACTUATOR_CONTROL_TARGET, the SERVO_OUTPUT_RAW stream)
  follows the curve above, and the simulated ESC turns the resulting thrust fraction into a
  rotor speed ``omega = omega_max * sqrt(t)`` (thrust ``k_f omega^2``), never below
  ``omega_min``.

Pure functions of floats; no numpy, because these run a few thousand times a second.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ThrustCurve:
    """The per-motor curve: command ``u`` <-> thrust fraction ``t`` <-> rotor speed."""

    omega_min_rad_s: float
    omega_max_rad_s: float
    fac: float = 0.0  # THR_MDL_FAC, in [0, 1]

    def __post_init__(self) -> None:
        if not (0.0 <= self.fac <= 1.0):
            raise ValueError(f"THR_MDL_FAC must be in [0, 1], got {self.fac!r}")

    @classmethod
    def for_vehicle(cls, params, fac: float = 0.0) -> ThrustCurve:
        return cls(params.omega_min_rad_s, params.omega_max_rad_s, fac)

    def thrust_fraction(self, u: float) -> float:
        """t(u) for a command u (clipped to [0, 1])."""
        u = 0.0 if not u > 0.0 else min(u, 1.0)
        return self.fac * u * u + (1.0 - self.fac) * u

    def command(self, t: float) -> float:
        """u(t): the inverse of ``thrust_fraction`` (t clipped to [0, 1])."""
        if not t > 0.0:
            return 0.0
        t = min(t, 1.0)
        f = self.fac
        if f < 1e-9:
            return t
        b = 1.0 - f
        # the stable form of the quadratic root (no cancellation for small fac)
        u = 2.0 * t / (b + math.sqrt(b * b + 4.0 * f * t))
        return min(u, 1.0)

    def rotor_speed(self, u: float) -> float:
        """Rotor speed (rad/s) the simulated ESC settles at for command u."""
        return self.speed_for_fraction(self.thrust_fraction(u))

    def speed_for_fraction(self, t: float) -> float:
        w = self.omega_max_rad_s * math.sqrt(max(0.0, t))
        return max(self.omega_min_rad_s, w)

    def outputs(self, ts) -> tuple[list[float], list[float]]:
        """``([command(t) ...], [rotor_speed(command(t)) ...])`` for the allocator's motor
        thrusts, the rate loop's output at 500 Hz: the same operations as those methods, in
        one loop without their calls (``min(a, b)`` is ``b if b < a else a``, ``max(a, b)``
        ``b if b > a else a``: the builtins' own tests)."""
        fac, om_lo, om_hi = self.fac, self.omega_min_rad_s, self.omega_max_rad_s
        b = 1.0 - fac
        us, ws = [], []
        for t in ts:
            if not t > 0.0:
                u = 0.0
            else:
                t = 1.0 if 1.0 < t else t
                if fac < 1e-9:
                    u = t
                else:
                    u = 2.0 * t / (b + math.sqrt(b * b + 4.0 * fac * t))
                    u = 1.0 if 1.0 < u else u
            us.append(u)
            # rotor_speed(u) = speed_for_fraction(thrust_fraction(u))
            v = 0.0 if not u > 0.0 else (1.0 if 1.0 < u else u)
            f = fac * v * v + (1.0 - fac) * v
            w = om_hi * math.sqrt(f if f > 0.0 else 0.0)
            ws.append(w if w > om_lo else om_lo)
        return us, ws

    def fraction_for_speed(self, omega_rad_s: float) -> float:
        r = omega_rad_s / self.omega_max_rad_s
        return r * r
