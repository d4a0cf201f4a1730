"""In-process flight: the controller against simbridge's truth physics, no sockets.

Flight sequence: the vehicle rests on the ground under the mission's start point; the
controller takes off along a minimum-jerk climb to the start point and holds there until it
is within ``START_TOL_M`` and ``START_TOL_M_S``; mission time 0 starts at that control tick
and the tracking window runs to the mission's end. Deterministic for a given seed: the
physics is fixed-step and every random draw comes from seeded generators.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from offboard.controllers.base import Command, Controller
from offboard.missions import Mission, RefPoint, Reference, hold
from offboard.report import FlightLog, compute_metrics, timing_stats
from simbridge.model import quat
from simbridge.disturbances import Disturbance
from simbridge.physics import Plant, State
from simbridge.model.vehicle import VehicleParams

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

    def __init__(self, mission: Mission, controller: Controller, takeoff_from: np.ndarray, t0_s: float = 0.0):
        self.mission = mission
        self.start = mission.start_ned_m
        self.t0 = t0_s
        self.climb_T = max(3.0, 2.5 * float(np.linalg.norm(self.start - takeoff_from)))
        approach: Reference = MinJerk(np.asarray(takeoff_from, dtype=float), self.start, self.climb_T, mission.yaw_rad)
        self.ref: Reference = approach if t0_s == 0.0 else approach.shifted(t0_s)
        self.phase = "approach"
        self.t_mission0 = math.inf
        self.abort = ""
        self.log = FlightLog()
        self._prepare = getattr(controller, "prepare", None)
        if self._prepare is not None:  # precompute references outside the timed control steps
            self._prepare(self.ref, t0_s, t0_s + self.climb_T + HOLD_MAX_S + 1.0)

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
                if self._prepare is not None:
                    self._prepare(self.ref, t, t + self.mission.duration_s + 1.0)
            elif tr > self.climb_T + HOLD_MAX_S:
                self.abort = f"did not settle near the start point within {HOLD_MAX_S:g} s (error {e:.2f} m)"
                return False
        if self.phase == "mission" and t - self.t_mission0 >= self.mission.duration_s - 1e-9:
            return False
        return True

    def log_tick(self, t: float, x: np.ndarray) -> bool:
        if self.phase != "mission":
            return True
        r = self.mission.sample(t - self.t_mission0)
        self.log.add(t - self.t_mission0, x, r.pos, quat.tilt_deg(x[6:10]))
        err = float(np.linalg.norm(x[0:3] - r.pos))
        if not math.isfinite(err) or err > self.mission.abort_error_m:
            self.abort = f"tracking error {err:.2f} m exceeded abort_error_m {self.mission.abort_error_m:g}"
            return False
        if x[2] >= 0.0 and r.pos[2] < -0.2:
            self.abort = "hit the ground"
            return False
        return True

    @property
    def completed(self) -> bool:
        return not self.abort and self.phase == "mission"


def build_report(plan: FlightPlan, controller: Controller, *, transport: str, disturbance_name: str,
                 seed: int, sim_time_s: float, wall_time_s: float, solve_times: list, saturated: int,
                 fallbacks: int, vehicle_name: str, latency_s: float = 0.0) -> dict:
    metrics = compute_metrics(plan.log, plan.mission)
    report = {
        "mission": plan.mission.name,
        "controller": controller.name,
        "control": controller.control,
        "transport": transport,
        "disturbance": disturbance_name,
        "seed": int(seed),
        "completed": bool(plan.completed),
        "sim_time_s": float(sim_time_s),
        "wall_time_s": float(wall_time_s),
        "realtime_factor": float(sim_time_s / wall_time_s) if wall_time_s > 0 else float("inf"),
        **{k_: metrics[k_] for k_ in ("rmse_m", "rmse_pct", "max_error_m")},
        "solve_time_ms": timing_stats(solve_times),
        "control_rate_hz": 1.0 / controller.period_s,
        "saturated_steps": int(saturated),
        "max_tilt_deg": metrics["max_tilt_deg"],
        "fallback_steps": int(fallbacks),
        "vehicle": vehicle_name,
        "abort_reason": plan.abort,
        "latency_ms": float(latency_s * 1e3),
    }
    if "step" in metrics:
        report["step"] = metrics["step"]
    return report


def fly_inprocess(
    mission: Mission,
    controller: Controller,
    plant_params: VehicleParams,
    disturbance: Disturbance,
    *,
    seed: int = 0,
    dt_s: float = 1e-3,
    log_rate_hz: float = 100.0,
    disturbance_name: str = "none",
    progress: Callable[[float], None] | None = None,
    keep_records: bool = False,
    latency_s: float = 0.0,
    on_step: Callable | None = None,
) -> Flight:
    """Fly ``mission``; ``latency_s`` delays the state the controller sees (telemetry latency).
    ``on_step(t_mission_s, x17, ref_point, cmd)`` is called after every controller step."""
    plant = Plant(plant_params, dt_s)
    rate_loop = None
    if controller.control == "rates":
        # the autopilot's side of a rates interface: PX4-like body-rate PID + allocation,
        # run at the physics rate like an onboard rate loop
        from simbridge.onboard import RateController

        rate_loop = RateController(plant_params)
    delay = int(round(latency_s / dt_s))
    history: deque = deque(maxlen=delay + 1)
    start = mission.start_ned_m
    spawn = np.array([start[0], start[1], 0.0])
    x = State.make(pos_ned_m=spawn, quat_wxyz=quat.from_euler(0, 0, mission.yaw_rad))
    for _ in range(delay):
        history.append(x)
    ctrl_steps = max(1, int(round(controller.period_s / dt_s)))
    log_steps = max(1, int(round(1.0 / (log_rate_hz * dt_s))))
    controller.reset()
    if latency_s and hasattr(controller, "set_state_delay"):
        # over MAVLink the client measures this from the message timestamps
        controller.set_state_delay(latency_s)
    plan = FlightPlan(mission, controller, spawn)
    records: list[ControlRecord] = []
    solve_times: list[float] = []
    saturated = 0
    fallbacks = 0
    cmd: Command | None = None
    k = 0
    wall0 = time.perf_counter()
    t = 0.0
    while True:
        t = k * dt_s
        if k % ctrl_steps == 0:
            if not plan.control_tick(t, x):
                break
            seen = history[0] if delay else x  # the oldest kept = delay steps ago
            cmd = controller.update(t, seen[:13].copy(), plan.ref)
            solve_times.append(cmd.solve_time_s)
            saturated += int(cmd.saturated)
            fallbacks += int(cmd.status != "ok")
            if keep_records:
                records.append(ControlRecord(plan.mission_time(t), x.copy(), plan.ref.sample(t), cmd))
            if on_step is not None:
                on_step(plan.mission_time(t), x, plan.ref.sample(t), cmd)
            if progress is not None and plan.phase == "mission":
                progress(plan.mission_time(t) / mission.duration_s)
        if k % log_steps == 0 and not plan.log_tick(t, x):
            break
        if delay:
            history.append(x)
        f, tau = disturbance.update(t, x)
        if rate_loop is not None:
            omega_cmd = rate_loop.update_fast(dt_s, cmd.rates_frd_rad_s, cmd.thrust_norm,
                                              (x[10], x[11], x[12]))
        else:
            omega_cmd = cmd.omega_cmd_rad_s
        x = plant.step(x, omega_cmd, f, tau)
        k += 1
    wall = time.perf_counter() - wall0
    report = build_report(plan, controller, transport="inprocess", disturbance_name=disturbance_name,
                          seed=seed, sim_time_s=t, wall_time_s=wall, solve_times=solve_times,
                          saturated=saturated, fallbacks=fallbacks, vehicle_name=plant_params.name,
                          latency_s=latency_s)
    return Flight(report, plan.log, records)
