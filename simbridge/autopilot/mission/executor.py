"""AUTO_MISSION: the stored mission flown item by item, as PX4's navigator does for a
multicopter (``src/modules/navigator/mission.cpp``, ``mission_base.cpp``,
``mission_block.cpp`` ``is_mission_item_reached_or_completed``), and the feasibility check
(``MissionFeasibility/FeasibilityChecker.cpp``) that makes a mission valid.

Per position item: a vertical climb first when it starts on the ground (PX4
``do_need_vertical_takeoff``), then the flight to the item at the cruise speed (MPC_XY_CRUISE,
or DO_CHANGE_SPEED's), "reached" inside the acceptance radius (param2, else NAV_ACC_RAD) and
NAV_MC_ALT_RAD in altitude, then the heading (param4, within MIS_YAW_ERR or after MIS_YAW_TMT),
then the hold time (param1). NAV_LAND descends at MPC_LAND_SPEED and is reached on touchdown;
NAV_RETURN_TO_LAUNCH hands over to Return; DO_JUMP and DO_CHANGE_SPEED act at once; other DO
items PX4 accepts are passed over. Every item done is "reached" (MISSION_ITEM_REACHED).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as M

from ...model.quat import yaw_of
from ..geo import ne_of
from ..guided import cruise_speed
from ..messages import Site
from ..mission_item import MISSION, MissionItem
from ..navigator import limits
from ..params import ParamTable
from ..position_control import NAN, PositionSetpoint
from ..state import LandState, NavigatorState, VehicleState
from .items import GLOBAL_FRAMES, RELATIVE_FRAMES
from .store import MissionStore

POSITION_COMMANDS = frozenset(
    {
        M.MAV_CMD_NAV_TAKEOFF,
        M.MAV_CMD_NAV_WAYPOINT,
        M.MAV_CMD_NAV_LOITER_TIME,
        M.MAV_CMD_NAV_LOITER_UNLIM,
        M.MAV_CMD_NAV_LAND,
    }
)
MAX_DO_ITEMS = 100  # DO items run in one go at most (a DO_JUMP loop without a position item)
# MISSION_CURRENT.mission_state (MISSION_STATE)
NOT_STARTED, ACTIVE, COMPLETE = 2, 3, 5


@dataclass(frozen=True)
class Check:
    ok: bool
    why: str = ""


def feasibility(items: tuple[MissionItem, ...], first_ned_dist_m: float, P: ParamTable) -> Check:
    """PX4's checks that can fail here: an empty mission, a DO_JUMP to no item or to itself
    (``checkDoJumps``), the first waypoint farther than MIS_DIST_1WP from home
    (``checkDistanceToFirstWaypoint``)."""
    if not items:
        return Check(False, "no mission")
    for it in items:
        if it.command == M.MAV_CMD_DO_JUMP and not (0 <= int(it.param1) < len(items)):
            return Check(False, f"item {it.seq}: DO_JUMP target {int(it.param1)} out of range")
        if it.command == M.MAV_CMD_DO_JUMP and int(it.param1) == it.seq:
            return Check(False, f"item {it.seq}: DO_JUMP to itself")
    limit = P["MIS_DIST_1WP"]
    if limit > 0 and first_ned_dist_m > limit:
        return Check(
            False, f"first waypoint too far away: {first_ned_dist_m:.0f} m, {limit:.0f} m max"
        )
    return Check(True)


class MissionExecutor:
    """The mission's progress over the store; ``setpoint`` is the navigator's AUTO_MISSION
    branch, ``tick`` the part that needs no position loop (touchdown, DO items). ``request_rtl``
    switches the vehicle to Return (NAV_RETURN_TO_LAUNCH); ``text`` says why a mission is
    refused. ``reached`` collects the items done since the last ``take_reached``."""

    def __init__(
        self,
        store: MissionStore,
        site: Site,
        vs: VehicleState,
        land: LandState,
        params: ParamTable,
        request_rtl: Callable[[], None],
        text: Callable[[int, str], None],
        nav: NavigatorState,
    ):
        self.store, self.site, self.vs, self.land, self.params = store, site, vs, land, params
        self.nav = nav  # its cruise speed is the one DO_CHANGE_SPEED sets, item or command
        self.request_rtl, self.text = request_rtl, text
        self.version = -1
        self.check = Check(False, "no mission")
        self.current = 0
        self.finished = False
        self.started = False
        self.active = False  # in AUTO_MISSION now
        self.reached: list[int] = []
        self.jumps: dict[int, int] = {}  # DO_JUMP seq -> jumps done
        self._phase = "start"
        self._since_us = 0
        self._hold = (0.0, 0.0, 0.0)
        self._yaw = 0.0

    # ------------------------------------------------------------------ the mission
    @property
    def items(self) -> tuple[MissionItem, ...]:
        return self.store.items(MISSION)

    def refresh(self) -> None:
        """A new mission (upload or clear): check it, start over at its ``current`` item."""
        if self.store.version == self.version:
            return
        self.version = self.store.version
        items = self.items
        start = self.store.upload_current_seq
        self.current = start if 0 <= start < len(items) else 0
        self.finished = self.started = False
        self.jumps.clear()
        self.nav.cruise_speed_m_s = -1.0
        self._phase = "start"
        self.recheck(announce=True)

    def recheck(self, announce: bool = False) -> Check:
        items = self.items
        first = next((it for it in items if it.command in POSITION_COMMANDS), None)
        dist = 0.0
        if first is not None and first.command != M.MAV_CMD_NAV_TAKEOFF and (first.x or first.y):
            n, e, _ = self.item_ned(first)
            h = self.vs.home_ned
            dist = math.hypot(n - h[0], e - h[1])
        was = self.check
        self.check = feasibility(items, dist, self.params)
        if items and not self.check.ok and (announce or was.ok):
            self.text(M.MAV_SEVERITY_CRITICAL, f"Mission rejected: {self.check.why}")
        return self.check

    def valid(self) -> bool:
        """Checked again at every request: home and MIS_DIST_1WP may have changed."""
        self.refresh()
        return self.recheck().ok

    def set_current(self, seq: int) -> bool:
        """MAV_CMD_DO_SET_MISSION_CURRENT / MISSION_SET_CURRENT: fly ``seq`` next."""
        self.refresh()
        if not (self.check.ok and 0 <= seq < len(self.items)):
            return False
        self.current, self.finished = seq, False
        self._phase = "start"
        return True

    def state(self) -> int:
        if self.finished:
            return COMPLETE
        return ACTIVE if self.started else NOT_STARTED

    def take_reached(self) -> list[int]:
        out, self.reached = self.reached, []
        return out

    # ------------------------------------------------------------------ geometry
    def item_ned(self, it: MissionItem) -> tuple[float, float, float]:
        """The item's position in the local frame (``geo.ne_of``, the inverse of ``geo.geo``); a
        relative altitude is above home, an AMSL one above the local origin's altitude."""
        s = self.site
        n, e = ne_of(s.home_lat_deg, s.home_lon_deg, it.lat_deg, it.lon_deg)
        if it.frame in RELATIVE_FRAMES:
            d = self.vs.home_ned[2] - it.z
        else:
            d = s.home_alt_m - it.z
        return n, e, d

    def _target(self, it: MissionItem) -> tuple[float, float, float]:
        hx, hy, hz = self._hold
        if it.frame not in GLOBAL_FRAMES:
            return hx, hy, hz
        n, e, d = self.item_ned(it)
        if it.x == 0 and it.y == 0:  # no position given: where the item started
            n, e = hx, hy
        return n, e, d

    # ------------------------------------------------------------------ activation
    def on_activation(self, pos_ned, yaw: float) -> None:
        """Mode AUTO_MISSION entered: resume the current item (a finished mission restarts)."""
        self.refresh()
        self.active = True
        self._hold = (float(pos_ned[0]), float(pos_ned[1]), float(pos_ned[2]))
        self._yaw = yaw
        if self.finished:
            self.current, self.finished = 0, False
            self.jumps.clear()
        self._phase = "start"

    def on_deactivation(self) -> None:
        self.active = False

    def _item(self) -> MissionItem | None:
        items = self.items
        return items[self.current] if 0 <= self.current < len(items) and not self.finished else None

    def _done(self) -> None:
        """The current item is reached: next one (DO items run at once)."""
        self.reached.append(self.current)
        x = self.vs.x
        self._hold = (float(x[0]), float(x[1]), float(x[2]))
        self.current += 1
        self._phase = "start"
        if self.current >= len(self.items):
            self.current = len(self.items) - 1
            self.finished = True
        self.run_do_items()

    def run_do_items(self) -> None:
        """DO_JUMP, DO_CHANGE_SPEED, RTL and the DO items simbridge passes over."""
        for _ in range(MAX_DO_ITEMS):
            it = self._item()
            if it is None or it.command in POSITION_COMMANDS:
                return
            if it.command == M.MAV_CMD_DO_JUMP:
                done = self.jumps.get(it.seq, 0)
                if it.param2 < 0 or done < int(it.param2):
                    self.jumps[it.seq] = done + 1
                    self.current = int(it.param1)
                    self._phase = "start"
                    continue
            elif it.command == M.MAV_CMD_DO_CHANGE_SPEED and it.param1 in (0.0, 1.0):
                # air or ground speed: the cruise speed (climb/descent types: not for MC)
                if it.param2 > 0:
                    self.nav.cruise_speed_m_s = float(it.param2)
                elif it.param2 == -1:
                    self.nav.cruise_speed_m_s = -1.0
            elif it.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:  # PX4 switches to Return
                self.reached.append(self.current)
                self.current += 1
                if self.current >= len(self.items):
                    self.current, self.finished = len(self.items) - 1, True
                self.request_rtl()
                return
            self.reached.append(self.current)
            self.current += 1
            if self.current >= len(self.items):
                self.current, self.finished = len(self.items) - 1, True
                return
        self._phase = "hold"  # a DO_JUMP loop with no position item: stay where we are

    # ------------------------------------------------------------------ flying
    def wants_up(self) -> bool:
        """On the ground in Mission with a position item to fly that is not a landing."""
        it = self._item()
        return (
            it is not None
            and it.command in POSITION_COMMANDS
            and (it.command != M.MAV_CMD_NAV_LAND)
        )

    def tick(self, landed: bool) -> None:
        """The commander cycle in AUTO_MISSION: DO items, touchdown of NAV_LAND."""
        self.started = True
        self.run_do_items()
        it = self._item()
        if it is not None and it.command == M.MAV_CMD_NAV_LAND and landed:
            if self._phase == "descend" or self._phase == "start":
                self._done()

    def setpoint(self, P: ParamTable, pos, vel):
        """(setpoint, yaw, limits) of the current item (the navigator's AUTO_MISSION)."""
        self.started = True
        it = self._item()
        hx, hy, hz = self._hold
        if it is None or self._phase == "hold":
            return PositionSetpoint((hx, hy, hz)), self._yaw, None
        now = self.vs.time_us
        tx, ty, tz = self._target(it)
        cmd = it.command
        if self._phase == "start":
            self._phase = "goto"
            if cmd == M.MAV_CMD_NAV_TAKEOFF:
                self._phase = "takeoff"
            elif self.land.landed and cmd != M.MAV_CMD_NAV_LAND:
                self._phase = "climb"  # PX4 do_need_vertical_takeoff
        alt_rad = P["NAV_MC_ALT_RAD"]
        if self._phase in ("takeoff", "climb"):
            z = (
                tz
                if self._phase == "takeoff"
                else min(tz, self.vs.home_ned[2] - P["MIS_TAKEOFF_ALT"])
            )
            if abs(pos[2] - z) < alt_rad:
                if self._phase == "takeoff":
                    self._hold = (hx, hy, z)
                    self._done()
                    return PositionSetpoint((hx, hy, z)), self._yaw, None
                self._phase = "goto"
            return PositionSetpoint((hx, hy, z)), self._yaw, limits(P, up=P["MPC_TKO_SPEED"])
        lim = limits(P, xy=cruise_speed(self.nav, P))
        dist_xy = math.hypot(tx - pos[0], ty - pos[1])
        if cmd == M.MAV_CMD_NAV_LAND:
            if self._phase == "goto":
                if dist_xy < P["NAV_ACC_RAD"]:
                    self._phase = "descend"
                return PositionSetpoint((tx, ty, hz)), self._yaw, lim
            land = PositionSetpoint((tx, ty, NAN), (NAN, NAN, P["MPC_LAND_SPEED"]))
            return land, self._yaw, lim
        if dist_xy > 1.0 and self._phase == "goto":
            self._yaw = math.atan2(ty - pos[1], tx - pos[0])  # MPC_YAW_MODE 0: face the target
        if math.isfinite(it.param4) and cmd != M.MAV_CMD_NAV_TAKEOFF:
            want_yaw = math.radians(it.param4)
        else:
            want_yaw = self._yaw
        sp = PositionSetpoint((tx, ty, tz))
        if self._phase == "goto":
            acc = it.param2 if cmd == M.MAV_CMD_NAV_WAYPOINT and it.param2 > 0 else P["NAV_ACC_RAD"]
            if dist_xy < acc and abs(pos[2] - tz) < alt_rad:
                self._phase, self._since_us = "yaw", now
                self._yaw = want_yaw
            return sp, self._yaw, lim
        if self._phase == "yaw":
            err = abs(math.remainder(yaw_of(tuple(self.vs.x[6:10])) - want_yaw, math.tau))
            tmt = P["MIS_YAW_TMT"]
            timed_out = tmt >= 0 and now - self._since_us >= tmt * 1e6
            if err < math.radians(P["MIS_YAW_ERR"]) or timed_out:
                self._phase, self._since_us = "wait", now
            return sp, want_yaw, lim
        if cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            return sp, want_yaw, lim  # until the user moves on
        hold_s = max(0.0, it.param1) if math.isfinite(it.param1) else 0.0
        if now - self._since_us >= hold_s * 1e6:
            self._yaw = want_yaw
            self._done()
        return sp, want_yaw, lim
