"""What the dashboard shows at one instant: the ``Snapshot``, and building one.

``from_control`` builds a snapshot of an in-process control step (plant state, command,
controller); ``offboard.live`` builds them from MAVLink messages for a vehicle it only watches.
Plain data: no rich, no clock, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Snapshot:
    """Everything the dashboard shows at one instant; any field may be unknown (None/empty).

    Frames and units as in the names: world NED, body FRD, quaternion (w, x, y, z) body ->
    NED. ``motor_speeds`` are in ``motor_unit`` against ``motor_limits`` (rad/s for the
    simulator; a real PX4 may only give normalized outputs 0..1).
    """

    # vehicle state (HEARTBEAT / SYS_STATUS)
    mode: str = "UNKNOWN"
    armed: bool = False
    system_status: str = "UNINIT"
    failsafe: str = ""  # "" = no failsafe active
    # link health
    stream_rates_hz: Mapping[str, float] = field(default_factory=dict)
    packets_lost: int = 0
    heartbeat_age_s: float | None = None  # None: no MAVLink link (in-process flight)
    # tracking
    t_s: float = 0.0  # mission time (negative during take-off)
    pos_ned_m: Vec3 | None = None
    ref_ned_m: Vec3 | None = None
    quat_wxyz: tuple[float, float, float, float] | None = None
    # command
    thrust_cmd_N: float | None = None
    thrust_cmd_norm: float | None = None  # rates interface: collective thrust 0..1
    rates_cmd_frd_rad_s: Vec3 | None = None
    motor_cmd_rad_s: tuple[float, ...] | None = None
    # motors
    motor_speeds: tuple[float, ...] | None = None
    motor_limits: tuple[float, float] = (0.0, 1.0)
    motor_unit: str = "rad/s"
    # MPC
    solve_ms: float | None = None
    solve_ms_median: float | None = None
    solve_ms_p99: float | None = None
    solve_ms_history: tuple[float, ...] = ()
    solve_budget_ms: float | None = None  # the control period: a solve past it misses its deadline
    deadline_misses: int = 0
    # disturbance estimate (the controller's observer)
    dist_force_N: Vec3 | None = None
    dist_torque_N_m: Vec3 | None = None
    # mission / controller
    mission: str = ""
    progress: float = 0.0  # 0..1
    controller: str = ""
    control_mode: str = ""  # "motors" | "rates"

    @property
    def error_ned_m(self) -> Vec3 | None:
        """Position - reference (NED)."""
        if self.pos_ned_m is None or self.ref_ned_m is None:
            return None
        e = tuple(float(p - r) for p, r in zip(self.pos_ned_m, self.ref_ned_m, strict=True))
        return e  # type: ignore[return-value]

    @property
    def rpy_deg(self) -> Vec3 | None:
        """ZYX roll, pitch, yaw in degrees from ``quat_wxyz``."""
        if self.quat_wxyz is None:
            return None
        w, x, y, z = self.quat_wxyz
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - x * z))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return (math.degrees(roll), math.degrees(pitch), math.degrees(yaw))


def solve_stats(history_ms: Sequence[float]) -> tuple[float | None, float | None, float | None]:
    """(now, median, p99) of a solve-time history in ms (None when empty)."""
    a = np.asarray([v for v in history_ms if v is not None and math.isfinite(v)], dtype=float)
    if len(a) == 0:
        return None, None, None
    return float(a[-1]), float(np.median(a)), float(np.percentile(a, 99))


def from_control(
    t_s: float,
    x: np.ndarray,
    ref_pos_ned_m: Sequence[float],
    cmd: Any,
    *,
    vehicle: Any = None,
    mission: str = "",
    progress: float = 0.0,
    controller: Any = None,
    solve_history_ms: Sequence[float] = (),
    deadline_misses: int = 0,
    mode: str = "OFFBOARD",
    armed: bool = True,
    system_status: str = "ACTIVE",
) -> Snapshot:
    """A snapshot of an in-process control step.

    ``x``: the plant state (13 or 17: pos, vel, quat, rates[, rotor speeds rad/s]); ``cmd``:
    an ``offboard.controllers.Command``; ``vehicle``: ``VehicleParams`` for the motor limits;
    ``controller``: the controller (its name, control, period_s and ``estimates()``: the
    disturbance observer's force and torque, where it has one), or None.
    """
    x = np.asarray(x, dtype=float)
    now, med, p99 = solve_stats(solve_history_ms)
    motors = tuple(float(w) for w in x[13:17]) if len(x) >= 17 else None
    limits = (
        (vehicle.omega_min_rad_s, vehicle.omega_max_rad_s)
        if vehicle is not None
        else (0.0, max(motors) if motors else 1.0)
    )
    u = cmd.u if cmd is not None else None
    est = controller.estimates() if controller is not None else {}
    d_f, d_t = est.get("force_ned_N"), est.get("torque_frd_Nm")
    period = controller.period_s if controller is not None else None

    def v3(a: Any) -> Vec3 | None:
        return None if a is None else tuple(float(c) for c in a)  # type: ignore[return-value]

    return Snapshot(
        mode=mode,
        armed=armed,
        system_status=system_status,
        t_s=float(t_s),
        pos_ned_m=v3(x[0:3]),
        ref_ned_m=v3(ref_pos_ned_m),
        quat_wxyz=tuple(float(c) for c in x[6:10]),  # type: ignore[arg-type]
        thrust_cmd_N=float(u[0]) if u is not None else None,
        thrust_cmd_norm=cmd.thrust_norm if cmd is not None else None,
        rates_cmd_frd_rad_s=v3(cmd.rates_frd_rad_s if cmd is not None else None),
        motor_cmd_rad_s=(
            tuple(float(w) for w in cmd.omega_cmd_rad_s)
            if cmd is not None and cmd.omega_cmd_rad_s is not None
            else None
        ),
        motor_speeds=motors,
        motor_limits=(float(limits[0]), float(limits[1])),
        solve_ms=now,
        solve_ms_median=med,
        solve_ms_p99=p99,
        solve_ms_history=tuple(float(v) for v in solve_history_ms[-200:]),
        solve_budget_ms=period * 1e3 if period else None,
        deadline_misses=deadline_misses,
        dist_force_N=v3(d_f),
        dist_torque_N_m=v3(d_t),
        mission=mission,
        progress=float(progress),
        controller=controller.name if controller is not None else "",
        control_mode=str(controller.control.value) if controller is not None else "",
    )
