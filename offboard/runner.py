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
from simbridge import quat
from simbridge.disturbances import Disturbance
from simbridge.physics import Plant, State
from simbridge.vehicle import VehicleParams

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
) -> Flight:
    """Fly ``mission``; ``latency_s`` delays the state the controller sees (telemetry latency)."""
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
    climb_T = max(3.0, 2.5 * float(np.linalg.norm(start - spawn)))
    approach = MinJerk(spawn, start, climb_T, mission.yaw_rad)

    ctrl_steps = max(1, int(round(controller.period_s / dt_s)))
    log_steps = max(1, int(round(1.0 / (log_rate_hz * dt_s))))
    controller.reset()
    if latency_s and hasattr(controller, "set_state_delay"):
        # over MAVLink the client measures this from the message timestamps
        controller.set_state_delay(latency_s)
    prepare = getattr(controller, "prepare", None)
    if prepare is not None:  # precompute references outside the timed control steps
        prepare(approach, 0.0, climb_T + HOLD_MAX_S + 1.0)
    log = FlightLog()
    records: list[ControlRecord] = []
    solve_times: list[float] = []
    saturated = 0
    fallbacks = 0
    phase = "approach"
    t_mission0 = math.inf
    abort = ""
    cmd: Command | None = None
    k = 0
    wall0 = time.perf_counter()
    t = 0.0

    ref: Reference = approach

    while True:
        t = k * dt_s
        if k % ctrl_steps == 0:
            if phase == "approach":
                e = np.linalg.norm(x[0:3] - start)
                v = np.linalg.norm(x[3:6])
                # Start at the start point; a controller with a steady offset (no integral
                # action, e.g. the paper's under wind) starts once it has settled.
                at_start = e < START_TOL_M and v < START_TOL_M_S
                settled = t > climb_T + HOLD_SETTLED_S and v < START_TOL_M_S and e < SETTLED_TOL_M
                if t >= climb_T and (at_start or settled):
                    phase, t_mission0 = "mission", t
                    ref = mission.shifted(t_mission0)
                    if prepare is not None:
                        prepare(ref, t, t + mission.duration_s + 1.0)
                elif t > climb_T + HOLD_MAX_S:
                    abort = f"did not settle near the start point within {HOLD_MAX_S:g} s (error {e:.2f} m)"
                    break
            tm = t - t_mission0
            if phase == "mission" and tm >= mission.duration_s - 1e-9:
                break
            seen = history[0] if delay else x  # the oldest kept = delay steps ago
            cmd = controller.update(t, seen[:13].copy(), ref)
            solve_times.append(cmd.solve_time_s)
            saturated += int(cmd.saturated)
            fallbacks += int(cmd.status != "ok")
            if keep_records:
                records.append(ControlRecord(tm if phase == "mission" else t - climb_T, x.copy(), ref.sample(t), cmd))
            if progress is not None and phase == "mission":
                progress(tm / mission.duration_s)
        if phase == "mission" and k % log_steps == 0:
            r = mission.sample(t - t_mission0)
            log.add(t - t_mission0, x, r.pos, quat.tilt_deg(x[6:10]))
            err = float(np.linalg.norm(x[0:3] - r.pos))
            if not math.isfinite(err) or err > mission.abort_error_m:
                abort = f"tracking error {err:.2f} m exceeded abort_error_m {mission.abort_error_m:g}"
                break
            if x[2] >= 0.0 and r.pos[2] < -0.2:
                abort = "hit the ground"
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
    completed = not abort and phase == "mission"
    metrics = compute_metrics(log, mission)
    report = {
        "mission": mission.name,
        "controller": controller.name,
        "control": controller.control,
        "transport": "inprocess",
        "disturbance": disturbance_name,
        "seed": int(seed),
        "completed": bool(completed),
        "sim_time_s": float(t),
        "wall_time_s": float(wall),
        "realtime_factor": float(t / wall) if wall > 0 else float("inf"),
        **{k_: metrics[k_] for k_ in ("rmse_m", "rmse_pct", "max_error_m")},
        "solve_time_ms": timing_stats(solve_times),
        "control_rate_hz": 1.0 / controller.period_s,
        "saturated_steps": int(saturated),
        "max_tilt_deg": metrics["max_tilt_deg"],
        "fallback_steps": int(fallbacks),
        "vehicle": plant_params.name,
        "abort_reason": abort,
        "latency_ms": float(latency_s * 1e3),
    }
    if "step" in metrics:
        report["step"] = metrics["step"]
    return Flight(report, log, records)
