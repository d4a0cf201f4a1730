"""The flight plan both runners fly (in-process and over MAVLink), in vehicle time.

Take off from where the vehicle rests to the mission's start point along a minimum-jerk
climb, hold there until within ``START_TOL_M`` and ``START_TOL_M_S`` (or settled within
``SETTLED_TOL_M`` after ``HOLD_SETTLED_S``: a controller without integral action keeps a
steady offset under wind), then fly the mission: mission time 0 is that control tick and the
tracking window runs to the mission's end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from offboard.controllers.base import Command, Controller
from offboard.flight import guard
from offboard.missions import Mission, Reference, RefPoint, hold
from offboard.report import FlightLog
from simbridge.model import quat

START_TOL_M = 0.10
START_TOL_M_S = 0.10
HOLD_SETTLED_S = 10.0
SETTLED_TOL_M = 1.5
HOLD_MAX_S = 30.0


class MinJerk(Reference):
    """Quintic rest-to-rest segment p0 -> p1 over T seconds, then hold p1."""

    def __init__(self, p0: np.ndarray, p1: np.ndarray, T: float, yaw: float):
        self.p0, self.p1, self.d, self.T, self.yaw = p0, p1, p1 - p0, T, yaw

    def sample(self, t: float) -> RefPoint:
        p0, p1, d, T, yaw = self.p0, self.p1, self.d, self.T, self.yaw
        if t >= T:
            return hold(p1, yaw)
        if t <= 0:
            return hold(p0, yaw)
        s = t / T
        pos = p0 + d * (10 * s**3 - 15 * s**4 + 6 * s**5)
        vel = d * (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        acc = d * (60 * s - 180 * s**2 + 120 * s**3) / T**2
        jerk = d * (60 - 360 * s + 360 * s**2) / T**3
        snap = d * (-360 + 720 * s) / T**4
        return RefPoint(pos, vel, acc, jerk, snap, yaw)

    def pos_vel(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.clip(np.asarray(ts, dtype=float) / self.T, 0.0, 1.0)[:, None]
        P = self.p0 + self.d * (10 * s**3 - 15 * s**4 + 6 * s**5)
        V = self.d * (30 * s**2 - 60 * s**3 + 30 * s**4) / self.T
        return P, V


@dataclass(frozen=True)
class HoldAt(Reference):
    """Hold ``pos`` at ``yaw``: the exit's position-holding reference (a value, as
    references must be: controllers key their caches by ``==``)."""

    pos: np.ndarray
    yaw: float

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, HoldAt)
            and bool(np.array_equal(self.pos, other.pos))
            and self.yaw == other.yaw
        )

    def __hash__(self) -> int:
        return hash((tuple(self.pos.tolist()), self.yaw))

    def sample(self, t: float) -> RefPoint:
        return hold(self.pos, self.yaw)

    def pos_vel(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = len(np.asarray(ts))
        return np.tile(self.pos, (n, 1)), np.zeros((n, 3))


@dataclass
class ControlRecord:
    t_s: float  # mission time (negative during take-off)
    x: np.ndarray
    ref: RefPoint
    cmd: Command


@dataclass
class Flight:
    report: dict
    log: FlightLog
    records: list = field(default_factory=list)


class FlightPlan:
    """Take off to the mission's start point, settle there, fly the mission: the phase logic
    shared by the in-process and the MAVLink runners (times are the vehicle's clock).

    ``control_tick(t, x)`` at every control step switches phases and returns False when the
    flight is over (mission done or aborted); ``log_tick(t, x)`` records the tracking window
    and returns False on an abort (divergence, ground contact).
    """

    def __init__(
        self, mission: Mission, controller: Controller, takeoff_from: np.ndarray, t0_s: float = 0.0
    ):
        self.mission = mission
        self.start = mission.start_ned_m
        self.t0 = t0_s
        self.climb_T = max(3.0, 2.5 * float(np.linalg.norm(self.start - takeoff_from)))
        approach: Reference = MinJerk(
            np.asarray(takeoff_from, dtype=float), self.start, self.climb_T, mission.yaw_rad
        )
        self.ref: Reference = approach if t0_s == 0.0 else approach.shifted(t0_s)
        self.phase = "approach"
        self.t_mission0 = math.inf
        self.abort = ""
        self._point_key: tuple[float, float] | None = None  # mission_point's last (t, t0)
        self._point: RefPoint | None = None
        self.log = FlightLog()
        self._ctrl = controller
        # precompute references outside the timed control steps
        controller.prepare(self.ref, t0_s, t0_s + self.climb_T + HOLD_MAX_S + 1.0)

    def mission_time(self, t: float) -> float:
        """Mission time (negative during take-off: time relative to the end of the climb)."""
        return t - self.t_mission0 if self.phase == "mission" else t - self.t0 - self.climb_T

    def control_tick(self, t: float, x: np.ndarray) -> bool:
        if self.phase == "approach":
            tr = t - self.t0
            e = np.linalg.norm(x[0:3] - self.start)
            v = np.linalg.norm(x[3:6])
            # Start at the start point; a controller with a steady offset (no integral
            # action, e.g. the paper's under wind) starts once it has settled.
            at_start = e < START_TOL_M and v < START_TOL_M_S
            settled = tr > self.climb_T + HOLD_SETTLED_S and v < START_TOL_M_S and e < SETTLED_TOL_M
            if tr >= self.climb_T and (at_start or settled):
                self.phase, self.t_mission0 = "mission", t
                self.ref = self.mission.shifted(t)
                self._ctrl.prepare(self.ref, t, t + self.mission.duration_s + 1.0)
            elif tr > self.climb_T + HOLD_MAX_S:
                self.abort = (
                    f"did not settle near the start point within {HOLD_MAX_S:g} s (error {e:.2f} m)"
                )
                return False
        if self.phase == "mission" and t - self.t_mission0 >= self.mission.duration_s - 1e-9:
            return False
        return True

    def mission_point(self, t: float) -> RefPoint:
        """The mission's reference at vehicle time ``t`` (in the mission ``ref.sample(t)``:
        ``ref`` is the mission shifted by ``t_mission0``). The guard and the log both ask for
        it every tick: sampled once a tick."""
        key = (t, self.t_mission0)
        if key != self._point_key:
            self._point, self._point_key = self.mission.sample(t - self.t_mission0), key
        return self._point

    def log_tick(self, t: float, x: np.ndarray) -> bool:
        if self.phase != "mission":
            return True
        r = self.mission_point(t)
        px, py, pz, _, _, _, qw, qx, qy, qz = x[0:10].tolist()
        self.log.add(t - self.t_mission0, x, r.pos, quat.tilt_deg((qw, qx, qy, qz)))
        if guard.within(px, py, pz, r.pos, self.mission.abort_error_m):
            err = 0.0  # clearly below the bound: numpy's norm is not needed to decide
        else:
            err = float(np.linalg.norm(x[0:3] - r.pos))
        if not math.isfinite(err) or err > self.mission.abort_error_m:
            self.abort = (
                f"tracking error {err:.2f} m exceeded abort_error_m {self.mission.abort_error_m:g}"
            )
            return False
        if x[2] >= 0.0 and r.pos[2] < -0.2:
            self.abort = "hit the ground"
            return False
        return True

    @property
    def completed(self) -> bool:
        return not self.abort and self.phase == "mission"
