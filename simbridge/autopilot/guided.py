"""The ground station's guided commands: go-to (MAV_CMD_DO_REPOSITION), orbit (MAV_CMD_DO_ORBIT)
and speed change (MAV_CMD_DO_CHANGE_SPEED), as PX4 answers and flies them.

* DO_REPOSITION: PX4's commander switches to Hold (AUTO_LOITER) when param2 has
  MAV_DO_REPOSITION_FLAGS_CHANGE_MODE and ACKs; the navigator (``navigator_main.cpp``,
  ``VEHICLE_CMD_DO_REPOSITION``) then makes the reposition triplet Hold's target: lat/lon
  param5/6 (NaN: stay), altitude param7 AMSL (NaN: the current one), yaw param4 in radians
  (NaN: MPC_YAW_MODE 0, face the target while flying to it), ground speed param1 (<= 0 or NaN:
  the cruise speed: DO_CHANGE_SPEED's, else MPC_XY_CRUISE). The navigator takes the target
  only while armed (``navigator_main.cpp``: "only update the reposition setpoint if armed");
  disarmed the command is ACKed and only the mode changes.
* DO_ORBIT: commander switches to ``Mode.ORBIT`` (PX4 NAVIGATION_STATE_ORBIT, custom mode
  POSCTL/ORBIT); ``FlightTaskOrbit`` flies it: radius param1 (sign: + clockwise seen from
  above), tangential speed param2 (NaN: keep, 1 m/s at the start), yaw behaviour param3
  (ORBIT_YAW_BEHAVIOUR: 0 front to centre, 1 initial heading, 2 uncontrolled, 3 front tangent,
  4 RC: no RC in simbridge; 2 and 4 hold the initial heading here), centre param5/6 (NaN: the
  previous orbit's, else one radius south of the vehicle, as ``FlightTaskOrbit::activate``),
  altitude param7 AMSL (NaN: the current one). The radius is clipped to [1, 1000] m and the
  speed must keep v^2 < a_max r (a_max 2 m/s^2) and |v| < 10 m/s, else the command is DENIED
  (``FlightTaskOrbit::setVelocity`` fails, ``applyCommandParameters`` returns false). The
  vehicle first flies perpendicular to the circle at MPC_XY_CRUISE
  (``generate_circle_approach_setpoints``), then the circle: tangential velocity plus a radial
  correction, centripetal acceleration feedforward (``generate_circle_setpoints``).
* DO_CHANGE_SPEED: the navigator's ``set_cruising_speed(param2)`` for a speed > 0, else
  ``reset_cruising_speed()`` (PX4 does not tell airspeed from ground speed for multicopters);
  it sets the speed of a go-to in progress too. ACCEPTED.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as M

from ..model.quat import yaw_of
from ..protocol.px4 import Mode
from .messages import Site, ned_of
from .outbox import Outbox
from .params import ParamTable
from .position_control import NAN, Limits, PositionSetpoint
from .receiver import finite
from .state import ArmingState, NavigatorState, VehicleState

# FlightTaskOrbit.hpp: _radius_min, _radius_max (MC_ORBIT_RAD_MAX default), _velocity_max,
# _acceleration_max
ORBIT_RADIUS_MIN_M = 1.0
ORBIT_RADIUS_MAX_M = 1000.0
ORBIT_VEL_MAX_M_S = 10.0
ORBIT_ACC_MAX_M_S2 = 2.0
ORBIT_DEFAULT_VEL_M_S = 1.0
ORBIT_ON_CIRCLE_M = 0.5  # the approach ends within this of the circle
FACE_TARGET_MIN_M = 1.0  # closer than this a go-to keeps its heading (no yaw spin at arrival)
YAW_BEHAVIOURS = (0, 1, 2, 3, 4)
# a target farther than this from home, or an altitude farther than this from home's, is
# refused: the bound of a local setpoint (receiver.MAX_POS_M); PX4 would fly any distance
MAX_DISTANCE_M = 1.0e4
RELATIVE_ALT_FRAMES = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


@dataclass
class Orbit:
    """The circle being flown (local NED) and how the heading behaves."""

    center_ne: tuple[float, float]
    z: float  # NED down of the circle
    radius_m: float
    velocity_m_s: float  # signed: > 0 clockwise seen from above
    yaw_behaviour: int
    initial_yaw: float
    approach: bool = True


def cruise_speed(nav: NavigatorState, P: ParamTable) -> float:
    """The navigator's cruising speed: DO_CHANGE_SPEED's, else MPC_XY_CRUISE."""
    return nav.cruise_speed_m_s if nav.cruise_speed_m_s > 0 else P["MPC_XY_CRUISE"]


def _limits(P: ParamTable, xy: float) -> Limits:
    return Limits(
        min(P["MPC_XY_VEL_MAX"], xy),
        P["MPC_Z_VEL_MAX_UP"],
        P["MPC_Z_VEL_MAX_DN"],
        math.radians(P["MPC_TILTMAX_AIR"]),
        P["MPC_THR_MIN"],
        P["MPC_THR_MAX"],
    )


def reposition_setpoint(nav: NavigatorState, P: ParamTable, pos):
    """Hold at the go-to target at the go-to's speed, facing it on the way when asked."""
    hx, hy, hz, hyaw = nav.hold
    if nav.reposition_face_target:
        dn, de = hx - pos[0], hy - pos[1]
        if math.hypot(dn, de) > FACE_TARGET_MIN_M:
            hyaw = math.atan2(de, dn)
            nav.hold = (hx, hy, hz, hyaw)
    return PositionSetpoint((hx, hy, hz)), hyaw, _limits(P, nav.reposition_speed_m_s)


def orbit_setpoint(o: Orbit, P: ParamTable, pos):
    """(setpoint, yaw, limits) of FlightTaskOrbit: the approach, then the circle."""
    cn, ce = o.center_ne
    rn, re_ = pos[0] - cn, pos[1] - ce
    d = math.hypot(rn, re_)
    un, ue = (rn / d, re_ / d) if d > 1e-6 else (1.0, 0.0)
    r, v = o.radius_m, o.velocity_m_s
    if o.approach and abs(d - r) > ORBIT_ON_CIRCLE_M:
        # perpendicular to the circle, facing the way (generate_circle_approach_setpoints)
        target = (cn + un * r, ce + ue * r, o.z)
        yaw = math.atan2(ue * (r - d), un * (r - d)) if abs(r - d) > 1e-6 else o.initial_yaw
        return PositionSetpoint(target), yaw, _limits(P, P["MPC_XY_CRUISE"])
    o.approach = False
    # tangential velocity (clockwise for v > 0 in NED), radial correction, centripetal ff
    vn = -ue * v + (r - d) * un
    ve = un * v + (r - d) * ue
    an, ae = -un * v * v / r, -ue * v * v / r
    sp = PositionSetpoint((NAN, NAN, o.z), (vn, ve, NAN), (an, ae, NAN))
    b = o.yaw_behaviour
    if b in (1, 2, 4):
        yaw = o.initial_yaw
    elif b == 3:
        yaw = math.atan2(math.copysign(1.0, v) * un, -math.copysign(1.0, v) * ue)
    else:
        yaw = math.atan2(-ue, -un)
    return sp, yaw, _limits(P, ORBIT_VEL_MAX_M_S)


class GuidedCommands:
    """The command handlers (``(link, p, followups) -> MAV_RESULT``, p as PX4's
    ``vehicle_command``: param1..7 with COMMAND_INT's x/y in degrees, then the frame).
    ``request_mode`` is the commander's; ``refuse(text)`` counts and says a refusal."""

    def __init__(
        self,
        vs: VehicleState,
        arming: ArmingState,
        nav: NavigatorState,
        params: ParamTable,
        outbox: Outbox,
        site: Site,
        gps: bool,
        request_mode: Callable[[Mode], int],
    ):
        self.vs, self.arming, self.nav, self.params = vs, arming, nav, params
        self.outbox, self.site, self.gps = outbox, site, gps
        self.request_mode = request_mode

    def _deny(self, text: str) -> int:
        self.outbox.refuse("guided_rejected", M.MAV_SEVERITY_CRITICAL, text)
        return M.MAV_RESULT_DENIED

    def _alt_ned(self, alt: float, frame: int) -> float:
        """param7 -> NED down: AMSL, or above home in the relative frames."""
        if frame in RELATIVE_ALT_FRAMES:
            return self.vs.home_ned[2] - alt
        return self.site.home_alt_m - alt

    def _bad_target(self, what: str, p: list) -> str | None:
        """Why a lat/lon in param5/6 cannot be flown to, or None (NaN: none given)."""
        if not finite(p[4], p[5]):
            return None
        if not self.gps:
            return f"{what} rejected: no global position"
        if not (abs(p[4]) <= 90.0 and abs(p[5]) <= 180.0):
            return f"{what} rejected: lat/lon {p[4]:g}, {p[5]:g} invalid"
        n, e, _ = ned_of(self.site, p[4], p[5], 0.0)
        if math.hypot(n, e) > MAX_DISTANCE_M:
            return f"{what} rejected: {math.hypot(n, e) / 1000:.0f} km away"
        return None

    def _bad_alt(self, what: str, p: list) -> str | None:
        frame = int(p[7]) if len(p) > 7 else M.MAV_FRAME_GLOBAL
        if math.isfinite(p[6]) and abs(self._alt_ned(p[6], frame)) > MAX_DISTANCE_M:
            return f"{what} rejected: altitude {p[6]:g} m out of range"
        return None

    def cmd_reposition(self, link: int, p: list, followups: list) -> int:
        frame = int(p[7]) if len(p) > 7 else M.MAV_FRAME_GLOBAL
        has_ll = finite(p[4], p[5])
        bad = self._bad_target("Reposition", p) or self._bad_alt("Reposition", p)
        if bad:
            return self._deny(bad)
        if not finite(p[1]):
            self.outbox.reject("bad_command_param", "DO_REPOSITION: non-finite param2")
            return M.MAV_RESULT_DENIED
        if int(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
            result = self.request_mode(Mode.AUTO_LOITER)
            if result != M.MAV_RESULT_ACCEPTED:
                return result
        if not self.arming.armed:
            return M.MAV_RESULT_ACCEPTED  # PX4's navigator ignores the target while disarmed
        nav, x = self.nav, self.vs.x
        hx, hy, hz, hyaw = nav.hold
        if has_ll:
            hx, hy, _ = ned_of(self.site, p[4], p[5], 0.0)
        if math.isfinite(p[6]):
            hz = self._alt_ned(p[6], frame)
        nav.reposition_face_target = not math.isfinite(p[3])
        if math.isfinite(p[3]):
            hyaw = math.remainder(float(p[3]), math.tau)
        elif not has_ll:
            hyaw = yaw_of(tuple(x[6:10]))
        nav.hold = (float(hx), float(hy), float(hz), hyaw)
        nav.orbit = None
        speed = p[0] if math.isfinite(p[0]) and p[0] > 0 else cruise_speed(nav, self.params)
        nav.reposition_speed_m_s = float(speed)
        return M.MAV_RESULT_ACCEPTED

    def cmd_orbit(self, link: int, p: list, followups: list) -> int:
        frame = int(p[7]) if len(p) > 7 else M.MAV_FRAME_GLOBAL
        x = self.vs.x
        prev = self.nav.orbit if isinstance(self.nav.orbit, Orbit) else None
        radius = prev.radius_m if prev else ORBIT_RADIUS_MIN_M
        vel = prev.velocity_m_s if prev else ORBIT_DEFAULT_VEL_M_S
        clockwise = vel > 0
        if math.isfinite(p[0]):
            if p[0] == 0.0:
                return self._deny("Orbit rejected: radius 0")
            clockwise = p[0] > 0
            radius = min(max(abs(p[0]), ORBIT_RADIUS_MIN_M), ORBIT_RADIUS_MAX_M)
        speed = abs(p[1]) if math.isfinite(p[1]) else abs(vel)
        if speed >= ORBIT_VEL_MAX_M_S or speed * speed >= ORBIT_ACC_MAX_M_S2 * radius:
            vmax = min(ORBIT_VEL_MAX_M_S, math.sqrt(ORBIT_ACC_MAX_M_S2 * radius))
            return self._deny(
                f"Orbit rejected: {speed:g} m/s too fast for radius {radius:g} m (< {vmax:.2f} m/s)"
            )
        behaviour = prev.yaw_behaviour if prev else 0
        if math.isfinite(p[2]):
            if int(p[2]) not in YAW_BEHAVIOURS:
                return self._deny(f"Orbit rejected: yaw behaviour {p[2]:g} unknown")
            behaviour = int(p[2])
        has_ll = finite(p[4], p[5])
        bad = self._bad_target("Orbit", p) or self._bad_alt("Orbit", p)
        if bad:
            return self._deny(bad)
        if has_ll:
            cn, ce, _ = ned_of(self.site, p[4], p[5], 0.0)
        elif prev:
            cn, ce = prev.center_ne
        else:  # FlightTaskOrbit::activate: the centre one radius south of the vehicle
            cn, ce = float(x[0]) - radius, float(x[1])
        z = self._alt_ned(p[6], frame) if math.isfinite(p[6]) else float(x[2])
        result = self.request_mode(Mode.ORBIT)
        if result != M.MAV_RESULT_ACCEPTED:
            return result
        self.nav.orbit = Orbit(
            (float(cn), float(ce)),
            float(z),
            float(radius),
            speed if clockwise else -speed,
            behaviour,
            yaw_of(tuple(x[6:10])),
        )
        return M.MAV_RESULT_ACCEPTED

    def cmd_change_speed(self, link: int, p: list, followups: list) -> int:
        if not math.isfinite(p[1]):
            self.outbox.reject("bad_command_param", "DO_CHANGE_SPEED: non-finite speed")
            return M.MAV_RESULT_DENIED
        nav = self.nav
        nav.cruise_speed_m_s = float(p[1]) if p[1] > 0 else -1.0
        if nav.reposition_speed_m_s == nav.reposition_speed_m_s:
            nav.reposition_speed_m_s = cruise_speed(nav, self.params)
        return M.MAV_RESULT_ACCEPTED
