"""The client's state rule, in one place: what the offboard client takes for "the vehicle's
state" from the samples it received, and how it scales commands from the vehicle's own
parameters. Used by the flight (``offboard.flight.sequence``), the link
(``offboard.link.ClientLink``), the tlog reader (``offboard.tlog``) and the CLI.

- Freshness: a sample not newer than the last of its kind is stale; a clock that went back by
  more than ``REBOOT_BACKSTEP_MS`` is a vehicle reboot (PX4's ``time_boot_ms`` restarts).
- The state: ATTITUDE_QUATERNION and LOCAL_POSITION_NED come as two samples; their stamps
  differ in real time when one datagram is lost or late. The older sample is carried forward
  to the newer one's stamp (position by its velocity, attitude by its body rates) over at
  most ``MAX_CARRY_S``; beyond that the older stamp is the state's time and nothing is
  invented. In lockstep both samples carry the end of the same quantum and pass unchanged.
- Plan start: the take-off plan starts from the state and time this rule gives when the
  client asks for OFFBOARD.
- Thrust scaling: max thrust = weight / ``MPC_THR_HOVER`` (PX4's hover thrust, the
  normalized thrust that holds the weight; ``mc_pos_control`` scales its thrust setpoints
  by it), trusted only in (0.02, 0.98); PX4's ``THR_MDL_FAC`` is clamped to [0, 1]
  (``src/lib/mixer_module``: the thrust model factor of the motor curve).
"""

from __future__ import annotations

import math
from enum import Enum

import numpy as np

from simbridge.model import quat
from simbridge.model.thrust_curve import ThrustCurve
from simbridge.model.vehicle import VehicleParams

MAX_CARRY_S = 0.05  # a sample older than the other by more is not carried forward
REBOOT_BACKSTEP_MS = 1000  # the vehicle's clock went back by more: a new boot
HOVER_THRUST_RANGE = (0.02, 0.98)  # MPC_THR_HOVER values outside are not believed


class Freshness(Enum):
    NEW = "new"
    STALE = "stale"
    REBOOT = "reboot"


def freshness(last_ms: int | None, t_ms: int) -> Freshness:
    """Is a sample stamped ``t_ms`` new after the last one of its kind (``last_ms``)?"""
    if last_ms is not None and t_ms < last_ms - REBOOT_BACKSTEP_MS:
        return Freshness.REBOOT
    if last_ms is not None and t_ms <= last_ms:
        return Freshness.STALE
    return Freshness.NEW


def unit_quat(q) -> np.ndarray:
    """A received float32 quaternion renormalized (as the link takes it in)."""
    n = math.sqrt(sum(c * c for c in q))
    return np.array(q) / n


def client_state(
    pos_ms: int, pos_vel: np.ndarray, att_ms: int, att_rates: np.ndarray, *, carry: bool = True
) -> tuple[float, np.ndarray]:
    """(time s, 13-state) from the last position sample ``pos_vel`` = (x, y, z, vx, vy, vz)
    stamped ``pos_ms`` and attitude sample ``att_rates`` = (qw, qx, qy, qz, p, q, r) stamped
    ``att_ms``. ``carry=False`` (lockstep): the older stamp and the samples as they are."""
    x = np.concatenate([np.asarray(pos_vel, dtype=float), np.asarray(att_rates, dtype=float)])
    if not carry or att_ms == pos_ms:
        return min(att_ms, pos_ms) / 1e3, x
    dt = abs(att_ms - pos_ms) / 1e3
    if dt > MAX_CARRY_S:
        return min(att_ms, pos_ms) / 1e3, x
    if pos_ms < att_ms:
        x[0:3] += x[3:6] * dt
    else:
        qn = quat.multiply(x[6:10], np.concatenate([[1.0], 0.5 * dt * x[10:13]]))  # body rates
        x[6:10] = qn / np.linalg.norm(qn)
    return max(att_ms, pos_ms) / 1e3, x


def max_thrust_N(weight_N: float, hover_thrust: float | None) -> float | None:
    """Max collective thrust from PX4's MPC_THR_HOVER; None when absent or not believable."""
    lo, hi = HOVER_THRUST_RANGE
    if hover_thrust is None or not lo < hover_thrust < hi:
        return None
    return weight_N / hover_thrust


def thr_mdl_fac(params: dict[str, float], default: float = 0.0) -> float:
    """PX4's THR_MDL_FAC clamped to [0, 1] (``default`` when the vehicle did not say)."""
    return min(1.0, max(0.0, params.get("THR_MDL_FAC", default)))


def thrust_curve(vehicle: VehicleParams, params: dict[str, float]) -> ThrustCurve:
    """The motor curve the vehicle uses (its THR_MDL_FAC, 0 when unknown)."""
    return ThrustCurve.for_vehicle(vehicle, thr_mdl_fac(params))
