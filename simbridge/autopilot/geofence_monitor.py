"""The geofence at run time: the fence the vehicle holds, the check every 200 ms (PX4
``Navigator::geofence_breach_check``, GEOFENCE_CHECK_INTERVAL_US, GF_PREDICT 0: the test point
is the position itself), the health texts of a new breach (commander's
``HealthAndArmingChecks/checks/geofenceCheck.cpp``) and the GF_ACTION failsafe as commander's
failsafe framework runs it for this one cause (``failsafe.cpp`` ``checkStateAndMode``:
``CHECK_FAILSAFE(geofence_breached, fromGfActParam(GF_ACTION).cannotBeDeferred())``;
``framework.cpp`` ``update`` / ``checkFailsafe`` / ``getSelectedAction`` / ``notifyUser``).

It applies in every mode, OFFBOARD included, only while armed (``getSelectedAction``: a
disarmed vehicle has no action), and not without a global position (no GPS: the navigator has
no position to test). The failsafe is a state machine whose moves are the table ``MOVES``:

* ``idle`` --breach--> the action: ``warned`` (a text), ``delay`` (Return and Land: Hold for
  COM_FAIL_ACT_T first, as their user takeover is left at Auto), or ``action``;
* ``delay`` --timeout--> ``action``;
* ``delay`` / ``action`` --takeover (the user changed mode)--> ``taken_over`` while still
  breached (PX4's user takeover: no new action until the breach clears), else ``idle``;
* ``delay`` / ``action`` --clear--> ``idle`` and back to the mode the user had, for the
  actions that end when the condition clears (Land, PX4's default clear condition); Hold and
  Return end only on a mode change (ClearCondition::OnModeChangeOrDisarm), Terminate never;
* ``warned`` / ``taken_over`` --clear--> ``idle`` (the next breach acts again).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from pymavlink.dialects.v20 import common as M

from ..protocol.px4 import Mode
from .failsafe import CHAIN, CHAIN_MODES, FenceAction, chain_action, fence_action
from .geofence import NO_BREACH, Area, Breach, admit, breach_texts, check, parse_fence
from .mission_item import MissionItem
from .outbox import Outbox
from .params import ParamTable
from .state import ArmingState, CommanderState, Failsafe, LandState, VehicleState

GEOFENCE_CHECK_INTERVAL_US = 200_000  # navigator_main.cpp
DELAY_MIN_S = 0.1  # framework.cpp checkFailsafe: COM_FAIL_ACT_T above it delays
REASON = "geofence breached"
TEXT_ACTIVATED = "Failsafe activated"  # framework.cpp notifyUser (its trailing tab dropped)
TEXT_DELAYED = "Failsafe activated: entering Hold for {s} seconds"
_MODE_RANK = {mode: CHAIN.index(a) for a, mode in CHAIN_MODES.items()}


class GeofenceMonitor:
    """The fence (``set_fence``), ``run()`` when ``time_us >= next_us``, and
    ``arming_failure()`` for the commander's preflight checks. ``enter_mode(mode)`` and
    ``terminate()`` are the commander's, ``mode_can_run(mode)`` its requirement test."""

    def __init__(
        self,
        vs: VehicleState,
        arming: ArmingState,
        land: LandState,
        cmdr: CommanderState,
        params: ParamTable,
        outbox: Outbox,
        enter_mode: Callable[[Mode], None],
        terminate: Callable[[], None],
        mode_can_run: Callable[[Mode], bool],
        origin_lat_deg: float,
        origin_lon_deg: float,
        gps: bool = True,
    ):
        self.vs, self.arming, self.land, self.cmdr = vs, arming, land, cmdr
        self.params, self.outbox = params, outbox
        self._enter_mode, self._terminate, self._can_run = enter_mode, terminate, mode_can_run
        self.origin = (origin_lat_deg, origin_lon_deg)
        self.gps = gps
        self.areas: tuple[Area, ...] = ()
        self.breach: Breach = NO_BREACH
        self.next_us = 0
        self.state = "idle"
        self._fs: Failsafe | None = None  # the failsafe record this monitor set
        self._opts: FenceAction = fence_action(1)
        self._user_mode = Mode.AUTO_LOITER
        self._delay_until_us = 0

    # ------------------------------------------------------------------------- the fence
    def set_fence(self, items: Sequence[MissionItem]) -> tuple[Area, ...]:
        """Load a FENCE list (PX4 ``Geofence::_updateFence`` after an upload): the areas that
        allow Home, and the vehicle's position when it flies with a GF_ACTION; each skipped
        item or area is said in a STATUSTEXT. Returns the areas kept."""
        parsed = parse_fence(items, *self.origin)
        x, home = self.vs.x, self.vs.home_ned
        flying = int(self.params["GF_ACTION"]) != 0 and not self.land.landed
        pos = (float(x[0]), float(x[1])) if flying else None
        self.areas, invalid = admit(parsed.areas, (home[0], home[1]), pos)
        for text in parsed.skipped:
            self.outbox.text(M.MAV_SEVERITY_WARNING, text)
        for text in invalid:
            self.outbox.text(M.MAV_SEVERITY_CRITICAL, text)
        return self.areas

    def arming_failure(self) -> str | None:
        """geofenceCheck.cpp: a breach with a GF_ACTION fails the arming checks."""
        texts = breach_texts(self.breach)
        return texts[0] if texts else None

    # ------------------------------------------------------------------------- the check
    def run(self) -> None:
        """One geofence check and failsafe update (every GEOFENCE_CHECK_INTERVAL_US)."""
        self.next_us = self.vs.time_us + GEOFENCE_CHECK_INTERVAL_US
        if not self.gps:
            return
        P = self.params
        opts = fence_action(int(P["GF_ACTION"]))
        b = NO_BREACH
        if opts.action != "none":  # the navigator does not check with GF_ACTION 0
            b = check(
                self.areas,
                P["GF_MAX_HOR_DIST"],
                P["GF_MAX_VER_DIST"],
                self.vs.x[0:3],
                self.vs.home_ned,
            )
        was = breach_texts(self.breach)
        for text in breach_texts(b):  # the health report says what newly fails
            if text not in was:
                self.outbox.text(M.MAV_SEVERITY_CRITICAL, text)
        self.breach = b
        if not self.arming.armed:  # disarming clears every geofence action
            self.state, self._fs = "idle", None
            return
        move = MOVES.get((self.state, self._event(b.any)))
        if move is not None:
            move(self, opts)

    def _event(self, breached: bool) -> str:
        if self.state in ("delay", "action") and self.cmdr.failsafe is not self._fs:
            return "takeover"
        if self.state == "delay" and self.vs.time_us >= self._delay_until_us:
            return "timeout"
        return "breach" if breached else "clear"

    # ------------------------------------------------------------------------- the moves
    def _start(self, opts: FenceAction) -> None:
        action = opts.action
        if action == "return" and self.cmdr.mode is Mode.AUTO_LAND:
            action = "warn"  # getSelectedAction: already landing, do not go into RTL
        if action == "warn":
            self.outbox.text(M.MAV_SEVERITY_CRITICAL, TEXT_ACTIVATED)
            self.state = "warned"
            return
        if not self._outranks(action):  # a worse failsafe is already running
            return
        self._opts, self._user_mode = opts, self.cmdr.mode
        delay_s = float(self.params["COM_FAIL_ACT_T"])
        if opts.delayed and delay_s > DELAY_MIN_S and self._can_run(Mode.AUTO_LOITER):
            s = int(delay_s + 0.5)
            self.outbox.text(M.MAV_SEVERITY_CRITICAL, TEXT_DELAYED.format(s=s))
            self._delay_until_us = self.vs.time_us + int(round(delay_s * 1e6))
            self._enter(Mode.AUTO_LOITER)
            self.state = "delay"
            return
        self._act(opts)

    def _act(self, opts: FenceAction) -> None:
        self.outbox.text(M.MAV_SEVERITY_CRITICAL, TEXT_ACTIVATED)
        self.state = "action"
        action = chain_action(self._opts.action, self._can_run)
        if action == "terminate":
            self._terminate()
            self._fs = self.cmdr.failsafe
            return
        self._enter(CHAIN_MODES[action])

    def _taken_over(self, opts: FenceAction) -> None:
        self._fs = None
        self.state = "taken_over" if self.breach.any else "idle"

    def _cleared(self, opts: FenceAction) -> None:
        """The breach is over: an action that ends with its condition (Land) gives the
        vehicle back to the mode the user had; Hold and Return wait for a mode change."""
        if self._opts.clear != "condition":
            return
        self.cmdr.failsafe, self._fs = None, None
        self.state = "idle"
        self._enter_mode(self._user_mode)

    def _idle(self, opts: FenceAction) -> None:
        self.state = "idle"

    def _enter(self, mode: Mode) -> None:
        self._fs = Failsafe(REASON, self.vs.time_us, mode, "action")
        self.cmdr.failsafe = self._fs
        self._enter_mode(mode)

    def _outranks(self, action: str) -> bool:
        """framework.cpp selects the worst of the active actions: the breach acts unless
        another failsafe already runs one at least as severe."""
        other = self.cmdr.failsafe
        if other is None:
            return True
        if other.stage == "terminate":
            return False
        return CHAIN.index(action) > _MODE_RANK.get(other.action, len(CHAIN))


# (state, event) -> move; a pair not listed changes nothing (e.g. a breach that goes on)
MOVES: dict[tuple[str, str], Callable[[GeofenceMonitor, FenceAction], None]] = {
    ("idle", "breach"): GeofenceMonitor._start,
    ("delay", "timeout"): GeofenceMonitor._act,
    ("delay", "takeover"): GeofenceMonitor._taken_over,
    ("action", "takeover"): GeofenceMonitor._taken_over,
    ("delay", "clear"): GeofenceMonitor._cleared,
    ("action", "clear"): GeofenceMonitor._cleared,
    ("warned", "clear"): GeofenceMonitor._idle,
    ("taken_over", "clear"): GeofenceMonitor._idle,
}
