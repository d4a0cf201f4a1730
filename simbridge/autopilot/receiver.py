"""Offboard setpoint decoding and validation (PX4 ``src/modules/mavlink/mavlink_receiver.cpp``,
``handle_message_set_*``): one decoded message in, a ``Setpoint`` (local NED, ready for the
cascade) or a ``Rejection`` (kind + operator text) out. Pure: the caller decides what to do.

type_mask rules as PX4: an ignored field is NaN ("not controlled"); an axis with no field at
all, a non-finite used field, a field beyond the plausibility bounds below, a non-unit
quaternion or a frame / group this vehicle cannot follow is refused.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as M

from ..model.quat import yaw_of
from ..protocol.codec import thrust_body_of
from .position_control import NAN, PositionSetpoint
from .state import Setpoint

# Setpoint plausibility bounds: beyond these a field is "out of range" and rejected.
MAX_POS_M = 1.0e4
MAX_VEL_M_S = 100.0
MAX_ACC_M_S2 = 100.0
MAX_RATE_RAD_S = 50.0
QUAT_NORM_TOL = 1e-2  # float32 rounding of a unit quaternion is ~1e-7; 1 % is "not unit"

LOCAL_FRAMES = (
    M.MAV_FRAME_LOCAL_NED,
    M.MAV_FRAME_LOCAL_OFFSET_NED,
    M.MAV_FRAME_BODY_NED,
    M.MAV_FRAME_BODY_OFFSET_NED,
)


@dataclass(frozen=True)
class Rejection:
    kind: str  # a key of the core's ``rejections`` counter
    text: str  # the STATUSTEXT that reports it


def finite(*vals) -> bool:
    for v in vals:
        if not math.isfinite(v):
            return False
    return True


def for_me(msg, sysid: int, compid: int) -> Rejection | None:
    """None if the message targets this vehicle (0 = broadcast), else why not."""
    ts = getattr(msg, "target_system", 0)
    tc = getattr(msg, "target_component", 0)
    if ts in (0, sysid) and tc in (0, compid):
        return None
    return Rejection("wrong_target", f"ignored {msg.get_type()} for {ts}/{tc}")


def attitude_target(msg) -> Setpoint | Rejection:
    """SET_ATTITUDE_TARGET as ``MavlinkReceiver::handle_message_set_attitude_target``
    (mavlink_receiver.cpp, PX4 >= 1.14): the attitude setpoint when the attitude is used, else a
    rate setpoint only when roll AND pitch rates are used (PX4 publishes nothing otherwise: the
    message is dropped, and it is no proof of life either, since ``offboard_control_mode`` is
    published only with a setpoint); an ignored yaw rate is 0. THROTTLE_IGNORE leaves the
    setpoint's ``thrust_body`` at its zero initial value: thrust 0, not "keep"."""
    mask = int(msg.type_mask)
    att_ignore = bool(mask & 128)
    rates_used = [not (mask & b) for b in (1, 2, 4)]
    name = "att setpoint"
    if att_ignore and not (rates_used[0] and rates_used[1]):
        return Rejection("empty_setpoint", f"{name}: attitude and roll/pitch rate ignored")
    q = None
    if not att_ignore:
        q = tuple(float(v) for v in msg.q)
        if not finite(*q):
            return Rejection("nan_setpoint", f"{name}: non-finite quaternion")
        n = math.sqrt(sum(v * v for v in q))
        if abs(n - 1.0) > QUAT_NORM_TOL:
            return Rejection("non_unit_quaternion", f"{name}: quaternion norm {n:.3f} != 1")
        q = tuple(v / n for v in q)
    raw_rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
    rates = []
    for used, r in zip(rates_used, raw_rates):
        if not used:
            rates.append(0.0)
            continue
        if not math.isfinite(r):
            return Rejection("nan_setpoint", f"{name}: non-finite body rate")
        if abs(r) > MAX_RATE_RAD_S:
            return Rejection("out_of_range", f"{name}: body rate {r:g} rad/s out of range")
        rates.append(float(r))
    if mask & 32:  # THRUST_BODY_SET: use thrust_body (FRD, -1..1), z up is negative
        tb = thrust_body_of(msg)
        if tb is None or not finite(*tb):
            return Rejection("nan_setpoint", f"{name}: bad thrust_body")
        if any(abs(v) > 1.0 for v in tb):
            return Rejection("out_of_range", f"{name}: thrust_body outside [-1, 1]")
        thrust = max(0.0, -float(tb[2]))
    elif mask & 64:  # THROTTLE_IGNORE: PX4 leaves thrust_body zero
        thrust = 0.0
    else:
        thrust = float(msg.thrust)
        if not math.isfinite(thrust):
            return Rejection("nan_setpoint", f"{name}: non-finite thrust")
        if not (0.0 <= thrust <= 1.0):
            return Rejection("out_of_range", f"{name}: thrust {thrust:g} outside [0, 1]")
    kind = "rates" if att_ignore else "attitude"
    return Setpoint(kind, q=q, rates=tuple(rates), thrust=thrust, type_mask=mask)


def _fields(msg, mask: int, name: str) -> dict | Rejection:
    raw = {
        "pos": ((msg.x, msg.y, msg.z), (1, 2, 4), MAX_POS_M),
        "vel": ((msg.vx, msg.vy, msg.vz), (8, 16, 32), MAX_VEL_M_S),
        "acc": ((msg.afx, msg.afy, msg.afz), (64, 128, 256), MAX_ACC_M_S2),
    }
    vals = {}
    for key, (v3, bits, bound) in raw.items():
        out = []
        for v, b in zip(v3, bits):
            if mask & b:
                out.append(NAN)
                continue
            if not math.isfinite(v):
                return Rejection("nan_setpoint", f"{name}: non-finite {key}")
            if abs(v) > bound:
                return Rejection("out_of_range", f"{name}: {key} {v:g} out of range")
            out.append(float(v))
        vals[key] = out
    for i in range(3):
        if all(vals[k][i] != vals[k][i] for k in ("pos", "vel", "acc")):
            return Rejection("empty_setpoint", f"{name}: axis {'xyz'[i]} has no setpoint")
    return vals


def position_target_local_ned(msg, x) -> Setpoint | Rejection:
    """SET_POSITION_TARGET_LOCAL_NED; ``x`` is the current state (body and offset frames are
    relative to it)."""
    name = "pos setpoint"
    frame = int(msg.coordinate_frame)
    if frame not in LOCAL_FRAMES:
        return Rejection("unsupported_frame", f"{name}: frame {frame} unsupported")
    mask = int(msg.type_mask)
    if mask & 512 and (mask & 0x1C0) != 0x1C0:
        return Rejection("unsupported_setpoint", f"{name}: force setpoints unsupported")
    vals = _fields(msg, mask, name)
    if isinstance(vals, Rejection):
        return vals
    yaw = NAN
    yawspeed = NAN
    if not mask & 1024:
        if not math.isfinite(msg.yaw):
            return Rejection("nan_setpoint", f"{name}: non-finite yaw")
        yaw = math.remainder(float(msg.yaw), math.tau)  # any finite yaw is an angle
    if not mask & 2048:
        if not math.isfinite(msg.yaw_rate):
            return Rejection("nan_setpoint", f"{name}: non-finite yaw rate")
        if abs(msg.yaw_rate) > MAX_RATE_RAD_S:
            return Rejection("out_of_range", f"{name}: yaw rate out of range")
        yawspeed = float(msg.yaw_rate)
    # frames (PX4 mavlink_receiver): BODY_* rotate by the current heading, *OFFSET* and
    # BODY_NED positions are relative to the current position
    cur_yaw = yaw_of(tuple(x[6:10]))
    pos, vel, acc = vals["pos"], vals["vel"], vals["acc"]
    if frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
        c, s = math.cos(cur_yaw), math.sin(cur_yaw)
        for v in (pos, vel, acc):
            if v[0] == v[0] and v[1] == v[1]:
                v[0], v[1] = c * v[0] - s * v[1], s * v[0] + c * v[1]
            elif v[0] == v[0] or v[1] == v[1]:
                return Rejection("unsupported_setpoint", f"{name}: body frame needs x and y")
        if yaw == yaw:
            yaw = math.remainder(yaw + cur_yaw, math.tau)
    if frame != M.MAV_FRAME_LOCAL_NED:
        for i in range(3):
            if pos[i] == pos[i]:
                pos[i] += float(x[i])
    sp = PositionSetpoint(tuple(pos), tuple(vel), tuple(acc), yaw, yawspeed)
    return Setpoint("position", pos=sp, type_mask=mask)


GLOBAL_AMSL_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
GLOBAL_RELATIVE_FRAMES = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
GLOBAL_TERRAIN_FRAMES = (M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)


@dataclass(frozen=True)
class _LocalView:
    """A global setpoint's fields in local NED, as ``_fields`` reads them."""

    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    afx: float
    afy: float
    afz: float


def position_target_global_int(
    msg, to_ned: Callable[[float, float, float], tuple], home_z_ned_m: float
) -> Setpoint | Rejection:
    """SET_POSITION_TARGET_GLOBAL_INT as ``handle_message_set_position_target_global_int``
    (mavlink_receiver.cpp): lat/lon degE7 and altitude projected into local NED
    (``to_ned(lat_deg, lon_deg, alt_amsl_m)``: the vehicle's flat earth about its home),
    altitude AMSL in GLOBAL(_INT), above home (``home_z_ned_m``) in GLOBAL_RELATIVE_ALT(_INT);
    velocity and acceleration NED; the type_mask bits and checks of the local message.
    Refused: the terrain frames (no terrain estimate: PX4 uses the distance to the ground,
    simbridge has no rangefinder), only one of lat/lon, any other frame."""
    name = "global setpoint"
    frame = int(msg.coordinate_frame)
    if frame in GLOBAL_TERRAIN_FRAMES:
        return Rejection("unsupported_frame", f"{name}: terrain frame {frame}: no terrain")
    if frame not in GLOBAL_AMSL_FRAMES + GLOBAL_RELATIVE_FRAMES:
        return Rejection("unsupported_frame", f"{name}: frame {frame} unsupported")
    mask = int(msg.type_mask)
    if mask & 512 and (mask & 0x1C0) != 0x1C0:
        return Rejection("unsupported_setpoint", f"{name}: force setpoints unsupported")
    if bool(mask & 1) != bool(mask & 2):
        return Rejection("unsupported_setpoint", f"{name}: lat and lon go together")
    lat, lon, alt = msg.lat_int * 1e-7, msg.lon_int * 1e-7, float(msg.alt)
    if not mask & 1 and not (abs(lat) <= 90.0 and abs(lon) <= 180.0):
        return Rejection("out_of_range", f"{name}: lat/lon {lat:g}, {lon:g} invalid")
    if not mask & 4 and not math.isfinite(alt):
        return Rejection("nan_setpoint", f"{name}: non-finite alt")
    n, e, d = to_ned(lat, lon, 0.0)
    if frame in GLOBAL_RELATIVE_FRAMES:
        d = home_z_ned_m - alt
    else:
        d = to_ned(lat, lon, alt)[2] if math.isfinite(alt) else NAN
    view = _LocalView(n, e, d, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz)
    vals = _fields(view, mask, name)
    if isinstance(vals, Rejection):
        return vals
    return _position_setpoint(msg, mask, vals, name)


def _position_setpoint(msg, mask: int, vals: dict, name: str) -> Setpoint | Rejection:
    """The yaw / yaw rate of a position-target message and the setpoint (NED, absolute)."""
    yaw = NAN
    yawspeed = NAN
    if not mask & 1024:
        if not math.isfinite(msg.yaw):
            return Rejection("nan_setpoint", f"{name}: non-finite yaw")
        yaw = math.remainder(float(msg.yaw), math.tau)
    if not mask & 2048:
        if not math.isfinite(msg.yaw_rate):
            return Rejection("nan_setpoint", f"{name}: non-finite yaw rate")
        if abs(msg.yaw_rate) > MAX_RATE_RAD_S:
            return Rejection("out_of_range", f"{name}: yaw rate out of range")
        yawspeed = float(msg.yaw_rate)
    sp = PositionSetpoint(tuple(vals["pos"]), tuple(vals["vel"]), tuple(vals["acc"]), yaw, yawspeed)
    return Setpoint("position", pos=sp, type_mask=mask)


def actuator_control_target(msg) -> Setpoint | Rejection:
    """SET_ACTUATOR_CONTROL_TARGET (simbridge's extension), group 0, motors 0..3: normalized
    thrust in [0, 1] per motor, as PX4's ROS 2 ActuatorMotors (the vehicle applies the
    THR_MDL_FAC curve, ``flight_control``)."""
    name = "motor setpoint"
    if msg.group_mlx != 0:
        return Rejection("unsupported_setpoint", f"{name}: only group 0 supported")
    u = tuple(float(v) for v in msg.controls[:4])
    if not finite(*u):
        return Rejection("nan_setpoint", f"{name}: non-finite motor command")
    if any(v < 0.0 or v > 1.0 for v in u):
        return Rejection("out_of_range", f"{name}: motor command outside [0, 1]")
    return Setpoint("actuator", motors=u)
