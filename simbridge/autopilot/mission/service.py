"""The vehicle's missions: the store, one mission manager per link, the executor, and what
PX4's mavlink module streams about them (``MavlinkMissionManager::send``): MISSION_CURRENT on
every change of the current item and at 1 Hz while a mission is stored (none without one, as
PX4: "don't broadcast if no WPs"), MISSION_ITEM_REACHED once per item reached and repeated
10 times at 1 Hz (PX4 re-sends the last one, a lost message would stall a client's progress).

The core routes MISSION_* messages to ``receive`` and calls ``tick`` every commander cycle;
readers use ``items(mission_type)``.
"""

from __future__ import annotations

from collections.abc import Callable

from pymavlink.dialects.v20 import common as M

from ...protocol.px4 import Mode
from ..messages import Site
from ..mission_item import MISSION, MissionItem
from ..outbox import LINKS, Outbox
from ..params import ParamTable
from ..state import ArmingState, CommanderState, LandState, NavigatorState, VehicleState
from .executor import MissionExecutor
from .protocol import MissionProtocol
from .store import MissionStore

SLOW_INTERVAL_US = 1_000_000  # MISSION_CURRENT / repeated MISSION_ITEM_REACHED
REACHED_REPEATS = 10


class Missions:
    """Mission, fence and rally lists over MAVLink, and AUTO_MISSION's progress."""

    def __init__(
        self,
        site: Site,
        compid: int,
        vs: VehicleState,
        land: LandState,
        arming: ArmingState,
        cmdr: CommanderState,
        params: ParamTable,
        outbox: Outbox,
        request_rtl: Callable[[], None],
        nav: NavigatorState,
    ):
        self.vs, self.arming, self.cmdr, self.land, self.outbox = vs, arming, cmdr, land, outbox
        self.store = MissionStore()
        self.executor = MissionExecutor(
            self.store, site, vs, land, params, request_rtl, outbox.text, nav
        )
        ex = self.executor
        self.protocols = [
            MissionProtocol(
                self.store, outbox, site.sysid, compid, ex.set_current, lambda: ex.current
            )
            for _ in LINKS
        ]
        self._next_slow_us = 0
        self._last_current: int | None = None
        self._last_reached = -1
        self._reached_repeats = 0

    # ------------------------------------------------------------------ API for others
    def items(self, mission_type: int) -> tuple[MissionItem, ...]:
        """The stored list of one MAV_MISSION_TYPE (MISSION, FENCE, RALLY)."""
        return self.store.items(mission_type)

    def valid(self) -> bool:
        """A stored mission that passed the feasibility check (Mission mode may run)."""
        return self.executor.valid()

    def set_current(self, seq: int) -> bool:
        return self.executor.set_current(seq)

    # ------------------------------------------------------------------ MAVLink
    def receive(self, link: int, msg) -> None:
        for m in self.protocols[link].handle(msg, self.vs.time_us):
            self.outbox.emit(link, m)

    def tick(self) -> None:
        """Every commander cycle: transfer retries/timeouts, mission progress, its messages."""
        now = self.vs.time_us
        for link, proto in zip(LINKS, self.protocols):
            if proto.state != "idle":
                for m in proto.tick(now):
                    self.outbox.emit(link, m)
        ex = self.executor
        if self.store.count(MISSION) == 0 and ex.version == self.store.version:
            return
        ex.refresh()
        in_mission = self.cmdr.mode is Mode.AUTO_MISSION
        if ex.active and not in_mission:
            ex.on_deactivation()
        if in_mission and self.arming.armed:
            ex.tick(self.land.landed)
        for seq in ex.take_reached():
            self._last_reached, self._reached_repeats = seq, 0
            self.outbox.emit_all(M.MAVLink_mission_item_reached_message(seq))
        if self.store.count(MISSION) == 0:
            return
        changed = ex.current != self._last_current
        if changed or now >= self._next_slow_us:
            self._last_current = ex.current
            self.outbox.emit_all(self.mission_current())
            if not changed:
                self._next_slow_us = now + SLOW_INTERVAL_US
                if self._last_reached >= 0 and self._reached_repeats < REACHED_REPEATS:
                    self._reached_repeats += 1
                    msg = M.MAVLink_mission_item_reached_message(self._last_reached)
                    self.outbox.emit_all(msg)

    def mission_current(self):
        """MISSION_CURRENT (``streams/MISSION_CURRENT.hpp``: seq, total, state, in Mission)."""
        ex = self.executor
        return M.MAVLink_mission_current_message(
            ex.current,
            self.store.count(MISSION),
            ex.state(),
            int(self.cmdr.mode is Mode.AUTO_MISSION),
        )

    def cmd_set_mission_current(self, link: int, p: list, followups: list) -> int:
        """MAV_CMD_DO_SET_MISSION_CURRENT (navigator_main.cpp): ACCEPTED for an item of a valid
        mission, else DENIED (with the reason as STATUSTEXT)."""
        seq = p[0]
        if not self.valid():
            self.outbox.refuse(
                "bad_command_param", M.MAV_SEVERITY_WARNING, "DO_SET_MISSION_CURRENT: no mission"
            )
            return M.MAV_RESULT_DENIED
        if not (seq == seq and 0 <= seq < self.store.count(MISSION)) or not self.set_current(
            int(seq)
        ):
            why = f"DO_SET_MISSION_CURRENT: no item {seq:g}"
            self.outbox.refuse("bad_command_param", M.MAV_SEVERITY_WARNING, why)
            return M.MAV_RESULT_DENIED
        return M.MAV_RESULT_ACCEPTED
