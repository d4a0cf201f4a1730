"""The in-flight envelope guard: is the flight still inside what the mission needs? Pure: the
state, the reference point, what the vehicle says of its estimate and how old the state is,
and the envelope (built once from the mission and the limits) in; a reason or None out. On a
reason the flight sequence lands the vehicle itself (the MPC holds where it is, then
NAV_LAND) and exits 4.

The envelope of one flight (``envelope``):

* tilt, in the mission: the largest tilt the references need (take-off and mission, from
  differential flatness: the thrust axis of ``offboard.flatness.thrust_vectors``) +
  ``tilt_margin_deg``, at most 180 (a loop needs 180: no tilt bound). A step reference has
  no finite acceleration: its need is 0 and the margin is all there is; the default margin
  leaves room for the tracking MPC's 60 deg on the step mission. Not during the take-off
  (climb and settling): its reference starts before the client has control, and the MPC
  may tilt hard to catch up with it (taking over a vehicle that climbed on in Return, the
  tracking MPC turned it over, 120 deg, to get down to the climb reference: see
  docs/known-issues.md); the geofence holds there;
* position error: the distance from the mission's reference point above
  ``position_error_m``, in the mission (the mission's own ``abort_error_m`` still aborts
  with exit 1). Not during the take-off: its reference starts when OFFBOARD is asked, and
  PX4 takes commander cycles and 1 Hz HEARTBEATs to show OFFBOARD and arming, so the climb's
  reference is up to ~2 s ahead of a vehicle still on the ground (the geofence and the tilt
  bound hold there);
* geofence: the axis-aligned box around the reference path (take-off point, climb,
  mission) and where the vehicle is when the client takes control (``including``: a vehicle
  taken over in the air may have moved on since the plan was made), ``geofence_margin_m``
  wider on every side;
* the estimate: ESTIMATOR_STATUS says attitude, velocity or local position invalid
  (``offboard.flight.health``);
* telemetry: the state older than ``telemetry_age_s`` of vehicle time behind the newest
  telemetry stamp (one stream stalled while the others run).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from offboard.flatness import thrust_vectors
from offboard.missions import Reference
from simbridge.model import quat
from simbridge.model.vehicle import VehicleParams

SAMPLE_S = 0.01  # the references are sampled this finely for their tilt and extent


@dataclass(frozen=True)
class GuardLimits:
    tilt_margin_deg: float = 75.0
    position_error_m: float = 4.0
    geofence_margin_m: float = 3.0
    telemetry_age_s: float = 0.3


@dataclass(frozen=True)
class Envelope:
    """What one flight may do (``envelope`` builds it)."""

    need_tilt_deg: float  # the references' largest tilt
    max_tilt_deg: float  # need + margin, at most 180
    fence_lo_ned_m: tuple[float, float, float]
    fence_hi_ned_m: tuple[float, float, float]
    position_error_m: float
    telemetry_age_s: float


class GuardBreach(Exception):
    """Raised inside a wait of the flight loop when the guard fires there (a stalled stream);
    not a FlightError: nothing retries it."""


def reference_tilt_deg(
    ref: Reference, t0_s: float, t1_s: float, vehicle: VehicleParams
) -> tuple[float, np.ndarray]:
    """(largest tilt in degrees, positions (n, 3)) of ``ref`` on [t0_s, t1_s]."""
    ts = np.arange(t0_s, t1_s + SAMPLE_S / 2, SAMPLE_S)
    D, _ = ref.derivs_many(ts)
    t = thrust_vectors(vehicle, D[2], D[1])
    b3z = t[:, 2] / np.maximum(np.linalg.norm(t, axis=1), 1e-9)
    return float(np.degrees(np.arccos(np.clip(b3z, -1.0, 1.0))).max()), D[0]


def envelope(
    spans: list[tuple[Reference, float, float]],
    vehicle: VehicleParams,
    limits: GuardLimits,
) -> Envelope:
    """The envelope of the references ``spans`` = [(reference, t0_s, t1_s), ...] (take-off,
    then mission) for ``vehicle`` (the controller's model of it)."""
    tilts, paths = zip(*(reference_tilt_deg(r, a, b, vehicle) for r, a, b in spans))
    need = max(tilts)
    P = np.vstack(paths)
    m = limits.geofence_margin_m
    return Envelope(
        need_tilt_deg=need,
        max_tilt_deg=min(180.0, need + limits.tilt_margin_deg),
        fence_lo_ned_m=tuple(float(v) for v in P.min(axis=0) - m),
        fence_hi_ned_m=tuple(float(v) for v in P.max(axis=0) + m),
        position_error_m=limits.position_error_m,
        telemetry_age_s=limits.telemetry_age_s,
    )


def including(env: Envelope, pos_ned_m: np.ndarray, limits: GuardLimits) -> Envelope:
    """``env`` with its geofence widened to hold ``pos_ned_m`` with the margin."""
    p, m = np.asarray(pos_ned_m, dtype=float), limits.geofence_margin_m
    lo = np.minimum(np.array(env.fence_lo_ned_m), p - m)
    hi = np.maximum(np.array(env.fence_hi_ned_m), p + m)
    return replace(
        env,
        fence_lo_ned_m=tuple(float(v) for v in lo),
        fence_hi_ned_m=tuple(float(v) for v in hi),
    )


def stale(env: Envelope, state_time_s: float | None, newest_time_s: float | None) -> str | None:
    """The reason when the state is older than the envelope allows behind the newest
    telemetry (both vehicle time), else None."""
    if state_time_s is None or newest_time_s is None:
        return None
    age = newest_time_s - state_time_s
    if age > env.telemetry_age_s:
        return (
            f"telemetry stale: the state is {age:.2f} s older than the newest telemetry "
            f"(limit {env.telemetry_age_s:g} s)"
        )
    return None


def within(px: float, py: float, pz: float, ref_pos, limit: float) -> bool:
    """Is (px, py, pz) clearly nearer ``ref_pos`` than ``limit`` (by more than rounding)? The
    distance on floats, for the every-tick case; a caller that gets False takes numpy's norm
    and its own comparison, so what it decides and prints is what that norm gives (numpy's
    dot adds in another order: a few ulps apart). nan and inf are never within."""
    rx, ry, rz = np.asarray(ref_pos, dtype=float).tolist()
    dx, dy, dz = px - rx, py - ry, pz - rz
    return math.sqrt(dx * dx + dy * dy + dz * dz) < limit * (1.0 - 1e-9)


def breach(
    env: Envelope,
    x: np.ndarray,
    ref_pos_ned_m: np.ndarray | None,
    *,
    estimator_problems: list[str],
    state_time_s: float | None = None,
    newest_time_s: float | None = None,
) -> str | None:
    """Why the flight must stop (one line), or None. ``x``: the 13-state; ``ref_pos_ned_m``:
    the mission's reference point now (None during the take-off: no tilt and no
    position-error bound);
    ``estimator_problems``: ``VehicleHealth.estimator_problems()``."""
    if estimator_problems:
        return f"estimator invalid (ESTIMATOR_STATUS): {', '.join(estimator_problems)}"
    why = stale(env, state_time_s, newest_time_s)
    if why:
        return why
    # every tick: the checks on plain floats (the same comparisons as on arrays; nan fails)
    px, py, pz, _, _, _, qw, qx, qy, qz = np.asarray(x, dtype=float)[0:10].tolist()
    lo, hi = env.fence_lo_ned_m, env.fence_hi_ned_m
    if not (lo[0] <= px <= hi[0] and lo[1] <= py <= hi[1] and lo[2] <= pz <= hi[2]):
        return (
            f"left the geofence: position NED ({px:.2f}, {py:.2f}, {pz:.2f}) m outside "
            f"({lo[0]:.2f}..{hi[0]:.2f}, {lo[1]:.2f}..{hi[1]:.2f}, {lo[2]:.2f}..{hi[2]:.2f})"
        )
    if ref_pos_ned_m is None:  # the take-off
        return None
    tilt = quat.tilt_deg((qw, qx, qy, qz))
    if tilt > env.max_tilt_deg:
        return (
            f"tilt {tilt:.1f} deg above the mission's {env.need_tilt_deg:.1f} deg + margin "
            f"({env.max_tilt_deg:.1f} deg)"
        )
    if within(px, py, pz, ref_pos_ned_m, env.position_error_m):
        return None
    p = np.array((px, py, pz))
    err = float(np.linalg.norm(p - np.asarray(ref_pos_ned_m, dtype=float)))
    if not math.isfinite(err) or err > env.position_error_m:
        return f"position error {err:.2f} m above {env.position_error_m:g} m"
    return None
