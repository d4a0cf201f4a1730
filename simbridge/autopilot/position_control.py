"""PX4's position / velocity loop
(``src/modules/mc_pos_control/PositionControl/PositionControl.cpp``):
P on position, PID on velocity in acceleration units, NaN = "not controlled" per axis,
vertical-first thrust saturation, tilt limit, hover-thrust scaling; then the thrust vector and
heading as an attitude setpoint (``ControlMath::bodyzToAttitude``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..model.quat import bodyz_to_attitude
from .control import G, Gains, clip

# --------------------------------------------------------------------------------------
# position / velocity loop
# --------------------------------------------------------------------------------------
NAN = float("nan")


def _finite(v: float) -> bool:
    return v == v and v not in (math.inf, -math.inf)


@dataclass
class PositionSetpoint:
    """Per-axis NED setpoints; NaN = that term not controlled (PX4 trajectory_setpoint)."""

    pos_ned_m: tuple[float, float, float] = (NAN, NAN, NAN)
    vel_ned_m_s: tuple[float, float, float] = (NAN, NAN, NAN)
    acc_ned_m_s2: tuple[float, float, float] = (NAN, NAN, NAN)
    yaw_rad: float = NAN
    yawspeed_rad_s: float = NAN


@dataclass
class Limits:
    vel_max_xy_m_s: float
    vel_max_up_m_s: float
    vel_max_down_m_s: float
    tilt_max_rad: float
    thr_min: float
    thr_max: float


class PositionController:
    """PX4 PositionControl: ``update(dt, setpoint, pos, vel, hover_thrust) -> (thr_sp_ned)``
    followed by ``attitude(thr_sp, yaw_sp) -> (q_sp, thrust_norm)``."""

    def __init__(self, gains: Gains | None = None):
        self.gains = gains or Gains()
        self.limits_override: Limits | None = None
        self.reset()

    def reset(self, vel_int=(0.0, 0.0, 0.0)) -> None:
        self.vel_int = list(vel_int)
        self._prev_vel: tuple[float, float, float] | None = None
        self._vel_dot = [0.0, 0.0, 0.0]
        self.thr_sp = (0.0, 0.0, 0.0)

    def default_limits(self, hover_thrust: float) -> Limits:
        g = self.gains
        return Limits(
            g.vel_max_xy_m_s,
            g.vel_max_up_m_s,
            g.vel_max_down_m_s,
            math.radians(g.tilt_max_deg),
            Gains.thr_min_for(hover_thrust),
            g.thr_max,
        )

    def update(
        self,
        dt_s: float,
        sp: PositionSetpoint,
        pos,
        vel,
        hover_thrust: float,
        limits: Limits | None = None,
    ):
        g = self.gains
        lim = limits or self.default_limits(hover_thrust)
        # velocity derivative for the D term (truth velocity; light low-pass)
        if self._prev_vel is not None and dt_s > 0:
            for i in range(3):
                raw = (vel[i] - self._prev_vel[i]) / dt_s
                self._vel_dot[i] += 0.3 * (raw - self._vel_dot[i])
        self._prev_vel = tuple(vel)

        # position P -> velocity setpoint (addIfNotNan)
        vel_sp = list(sp.vel_ned_m_s)
        vsp_pos = [0.0, 0.0, 0.0]
        for i in range(3):
            if _finite(sp.pos_ned_m[i]):
                v = (sp.pos_ned_m[i] - pos[i]) * g.pos_p[i]
                vsp_pos[i] = v
                vel_sp[i] = vel_sp[i] + v if _finite(vel_sp[i]) else v
        if _finite(vel_sp[0]) and _finite(vel_sp[1]):
            ff = (vel_sp[0] - vsp_pos[0], vel_sp[1] - vsp_pos[1])
            vel_sp[0], vel_sp[1] = _constrain_xy((vsp_pos[0], vsp_pos[1]), ff, lim.vel_max_xy_m_s)
        if _finite(vel_sp[2]):
            vel_sp[2] = clip(vel_sp[2], -lim.vel_max_up_m_s, lim.vel_max_down_m_s)

        # velocity PID -> acceleration setpoint
        self.vel_int[2] = clip(self.vel_int[2], -G, G)
        acc_sp = list(sp.acc_ned_m_s2)
        vel_err = [0.0, 0.0, 0.0]
        for i in range(3):
            if _finite(vel_sp[i]):
                e = vel_sp[i] - vel[i]
                vel_err[i] = e
                a = e * g.vel_p[i] + self.vel_int[i] - self._vel_dot[i] * g.vel_d[i]
                acc_sp[i] = acc_sp[i] + a if _finite(acc_sp[i]) else a
        for i in range(3):
            if not _finite(acc_sp[i]):
                acc_sp[i] = 0.0  # validated upstream: an axis with nothing is held level

        # acceleration -> thrust vector
        thr = self._acceleration_control(acc_sp, hover_thrust, lim)

        # vertical anti-windup
        if (thr[2] >= -lim.thr_min and vel_err[2] >= 0.0) or (
            thr[2] <= -lim.thr_max and vel_err[2] <= 0.0
        ):
            vel_err[2] = 0.0
        # vertical priority with horizontal margin
        xy_norm = math.hypot(thr[0], thr[1])
        tmax2 = lim.thr_max * lim.thr_max
        alloc_xy = min(xy_norm, g.thr_xy_margin)
        thr[2] = max(thr[2], -math.sqrt(max(tmax2 - alloc_xy * alloc_xy, 0.0)))
        txy2 = tmax2 - thr[2] * thr[2]
        txy = math.sqrt(txy2) if txy2 > 0 else 0.0
        if xy_norm > txy and xy_norm > 0:
            thr[0] *= txy / xy_norm
            thr[1] *= txy / xy_norm
        # horizontal tracking anti-windup
        prod = (thr[0] * G / hover_thrust, thr[1] * G / hover_thrust)
        axy = (acc_sp[0], acc_sp[1])
        limited = prod if (axy[0] ** 2 + axy[1] ** 2) > (prod[0] ** 2 + prod[1] ** 2) else axy
        arw = 2.0 / g.vel_p[0]
        vel_err[0] -= arw * (axy[0] - limited[0])
        vel_err[1] -= arw * (axy[1] - limited[1])
        for i in range(3):
            if _finite(vel_sp[i]):
                self.vel_int[i] += vel_err[i] * g.vel_i[i] * dt_s
        self.thr_sp = (thr[0], thr[1], thr[2])
        self.vel_sp = tuple(vel_sp)
        self.acc_sp = tuple(acc_sp)
        return self.thr_sp

    @staticmethod
    def _acceleration_control(acc_sp, hover_thrust: float, lim: Limits) -> list[float]:
        bz = [-acc_sp[0], -acc_sp[1], G - acc_sp[2]]
        n = math.sqrt(bz[0] ** 2 + bz[1] ** 2 + bz[2] ** 2)
        bz = [bz[0] / n, bz[1] / n, bz[2] / n] if n > 1e-9 else [0.0, 0.0, 1.0]
        # limit tilt of body_z from world up (0, 0, 1) in "body_z up" convention
        dot = clip(bz[2], -1.0, 1.0)
        ang = min(math.acos(dot), lim.tilt_max_rad)
        rej = [bz[0], bz[1], 0.0]
        rn = math.hypot(rej[0], rej[1])
        if rn < 1e-7:
            rej, rn = [1.0, 0.0, 0.0], 1.0
        s, c = math.sin(ang), math.cos(ang)
        bz = [s * rej[0] / rn, s * rej[1] / rn, c]
        thrust_ned_z = acc_sp[2] * (hover_thrust / G) - hover_thrust
        collective = min(thrust_ned_z / bz[2], -lim.thr_min)
        return [bz[0] * collective, bz[1] * collective, bz[2] * collective]

    @staticmethod
    def attitude(thr_sp, yaw_sp: float):
        """Thrust vector (NED, normalized) + yaw -> (q_sp, thrust_norm)."""
        tn = math.sqrt(thr_sp[0] ** 2 + thr_sp[1] ** 2 + thr_sp[2] ** 2)
        if tn < 1e-9:
            return bodyz_to_attitude((0.0, 0.0, 1.0), yaw_sp), 0.0
        body_z = (-thr_sp[0] / tn, -thr_sp[1] / tn, -thr_sp[2] / tn)
        return bodyz_to_attitude(body_z, yaw_sp), tn


def _constrain_xy(v0, v1, vmax: float):
    sx, sy = v0[0] + v1[0], v0[1] + v1[1]
    if math.hypot(sx, sy) <= vmax:
        return sx, sy
    n0 = math.hypot(v0[0], v0[1])
    if n0 >= vmax:
        return v0[0] / n0 * vmax, v0[1] / n0 * vmax
    if math.hypot(v1[0] - v0[0], v1[1] - v0[1]) < 0.001:
        return (v0[0] / n0 * vmax, v0[1] / n0 * vmax) if n0 > 0 else (0.0, 0.0)
    n1 = math.hypot(v1[0], v1[1])
    if n0 < 0.001:
        return v1[0] / n1 * vmax, v1[1] / n1 * vmax
    u1 = (v1[0] / n1, v1[1] / n1)
    m = u1[0] * v0[0] + u1[1] * v0[1]
    c = v0[0] ** 2 + v0[1] ** 2 - vmax * vmax
    s = -m + math.sqrt(max(m * m - c, 0.0))
    return v0[0] + u1[0] * s, v0[1] + u1[1] * s
