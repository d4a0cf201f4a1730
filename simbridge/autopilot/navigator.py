"""The navigator: the position setpoint of each autonomous mode (PX4
``src/modules/navigator``: takeoff.cpp, land.cpp, rtl.cpp, loiter.cpp), simplified to what a
vehicle without a mission needs. Pure functions of the records, the params and the state.
"""

from __future__ import annotations

import math

from ..protocol.px4 import Mode
from . import guided, rally
from .params import ParamTable
from .position_control import NAN, Limits, PositionSetpoint
from .state import NavigatorState


def limits(P: ParamTable, up: float | None = None, xy: float | None = None) -> Limits:
    """The position loop's limits from MPC_*; ``up`` / ``xy`` lower the climb / horizontal
    speed (MPC_TKO_SPEED in Takeoff, MPC_XY_CRUISE in Return)."""
    return Limits(
        min(P["MPC_XY_VEL_MAX"], xy) if xy else P["MPC_XY_VEL_MAX"],
        min(P["MPC_Z_VEL_MAX_UP"], up) if up else P["MPC_Z_VEL_MAX_UP"],
        P["MPC_Z_VEL_MAX_DN"],
        math.radians(P["MPC_TILTMAX_AIR"]),
        P["MPC_THR_MIN"],
        P["MPC_THR_MAX"],
    )


def on_mode_entered(nav: NavigatorState, mode: Mode, pos_ned, yaw: float, home_ned) -> None:
    """Every mode entry holds where the vehicle is; Takeoff aims at its altitude above home,
    Return starts with its climb."""
    nav.hold = (float(pos_ned[0]), float(pos_ned[1]), float(pos_ned[2]), yaw)
    nav.yaw_hold = yaw
    nav.reposition_speed_m_s = NAN
    nav.reposition_face_target = False
    nav.orbit = None
    if mode is Mode.AUTO_TAKEOFF:
        nav.target_z = home_ned[2] - nav.takeoff_alt_m
    if mode is Mode.AUTO_RTL:
        nav.rtl_phase = "climb"
    if mode is Mode.AUTO_MISSION and nav.mission is not None:
        nav.mission.on_activation(pos_ned, yaw)


def takeoff_altitude(param7_amsl: float, home_alt_m: float, P: ParamTable) -> float:
    """NAV_TAKEOFF param7 is AMSL; NaN, or below 0.5 m above home (scripts often send 0),
    means MIS_TAKEOFF_ALT, as PX4's navigator does."""
    rel = param7_amsl - home_alt_m if math.isfinite(param7_amsl) else NAN
    if not (0.5 <= rel <= 1000.0):
        rel = P["MIS_TAKEOFF_ALT"]
    return rel


def takeoff_reached(nav: NavigatorState, pos, vel) -> bool:
    return abs(pos[2] - nav.target_z) < 0.15 and abs(vel[2]) < 0.3


def setpoint(nav: NavigatorState, mode: Mode, P: ParamTable, pos, vel, home_ned):
    """(setpoint, yaw, limits or None) of an autonomous mode (not Offboard)."""
    hx, hy, hz, hyaw = nav.hold
    if mode is Mode.AUTO_TAKEOFF:
        return PositionSetpoint((hx, hy, nav.target_z)), hyaw, limits(P, up=P["MPC_TKO_SPEED"])
    if mode is Mode.AUTO_LAND:
        return PositionSetpoint((hx, hy, NAN), (NAN, NAN, P["MPC_LAND_SPEED"])), hyaw, None
    if mode is Mode.AUTO_RTL:
        return rtl_setpoint(nav, P, pos, vel, home_ned)
    if mode is Mode.AUTO_MISSION and nav.mission is not None:
        return nav.mission.setpoint(P, pos, vel)  # mission.executor (PX4 mission.cpp)
    if mode is Mode.ORBIT and nav.orbit is not None:
        return guided.orbit_setpoint(nav.orbit, P, pos)
    if nav.reposition_speed_m_s == nav.reposition_speed_m_s:  # a DO_REPOSITION in Hold
        return guided.reposition_setpoint(nav, P, pos)
    return PositionSetpoint((hx, hy, hz)), hyaw, None  # Hold-like


def rtl_setpoint(nav: NavigatorState, P: ParamTable, pos, vel, home):
    """PX4 RTL, simplified: climb to RTL_RETURN_ALT above the destination (or stay higher),
    fly there at MPC_XY_CRUISE, then land there. The destination is Home or the closest rally
    point (``rally.rtl_destination``, PX4 ``RTL::findRtlDestination``), chosen again at each
    climb step and kept from the flight there on."""
    hx, hy, hz, hyaw = nav.hold
    if nav.rtl_phase == "climb":
        dest = rally.rtl_destination(nav.rally, int(P["RTL_TYPE"]), pos, home).ned
        nav.rtl_dest = dest
        nav.target_z = min(dest[2] - P["RTL_RETURN_ALT"], hz)
        if abs(pos[2] - nav.target_z) < 0.3:
            nav.rtl_phase = "return"
        return PositionSetpoint((hx, hy, nav.target_z)), hyaw, limits(P)
    dest = home if nav.rtl_dest is None else nav.rtl_dest
    if nav.rtl_phase == "return":
        if (
            math.hypot(pos[0] - dest[0], pos[1] - dest[1]) < 0.3
            and math.hypot(vel[0], vel[1]) < 0.3
        ):
            nav.rtl_phase = "land"
        return (
            PositionSetpoint((dest[0], dest[1], nav.target_z)),
            hyaw,
            limits(P, xy=P["MPC_XY_CRUISE"]),
        )
    land = PositionSetpoint((dest[0], dest[1], NAN), (NAN, NAN, P["MPC_LAND_SPEED"]))
    return land, hyaw, limits(P)
