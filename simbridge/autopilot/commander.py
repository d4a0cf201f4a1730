"""The commander (PX4 ``src/modules/commander``): arming with its preflight checks, mode
transitions by a table, the offboard-loss mode fallback, and its 100 Hz cycle (queued commands,
land detector, auto-disarm, failsafe, battery).

Commands are asynchronous as in PX4: ``mavlink_receiver.cpp`` only publishes a
``vehicle_command``; ``Commander::run`` (``Commander.cpp``, a 10 ms loop,
``COMMANDER_MONITORING_INTERVAL``) handles it in ``handle_command`` and only then publishes the
``vehicle_command_ack`` that the mavlink module sends. So a command takes effect, and is
ACKed, in the first commander cycle at least ``command_latency_us`` after its receipt, and a
mode change shows in the next 1 Hz HEARTBEAT (``streams/HEARTBEAT.hpp``): no HEARTBEAT is sent
on a state change.

Transitions are data: ``MODE_REQUIRES`` says what each mode needs, ``REQUIREMENTS`` what each
need is and the text of its refusal, ``PREFLIGHT_CHECKS`` the arming checks in PX4's order
(``commander/HealthAndArmingChecks``). A refusal is a ``Refusal``: the counted kind, the
COMMAND_ACK result and the STATUSTEXT.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as M

from ..model.quat import yaw_of
from ..protocol.px4 import Mode
from . import failsafe, land_detector, navigator
from .outbox import Outbox
from .params import ParamTable
from .receiver import finite
from .state import (
    ArmingState,
    CommanderState,
    Failsafe,
    LandState,
    NavigatorState,
    OffboardState,
    VehicleState,
)

CMDR_DIV = 10  # the commander cycle: 100 Hz of the 1 kHz physics (Commander.cpp, 10 ms loop)
FORCE_MAGIC = 21196.0  # MAV_CMD_COMPONENT_ARM_DISARM param2: forced


@dataclass(frozen=True)
class Refusal:
    kind: str  # rejection counter key
    result: int  # COMMAND_ACK result
    severity: int  # STATUSTEXT severity
    template: str  # STATUSTEXT, formatted with {what} and {why}


ARMING_DENIED = Refusal(
    "arming_denied",
    M.MAV_RESULT_TEMPORARILY_REJECTED,
    M.MAV_SEVERITY_CRITICAL,
    "Arming denied: {why}",
)
DISARMING_DENIED = Refusal(
    "disarming_denied",
    M.MAV_RESULT_TEMPORARILY_REJECTED,
    M.MAV_SEVERITY_CRITICAL,
    "Disarming denied: {why}",
)
MODE_REJECTED = Refusal(
    "mode_rejected",
    M.MAV_RESULT_TEMPORARILY_REJECTED,
    M.MAV_SEVERITY_CRITICAL,
    "{what} rejected: {why}",
)

# requirement -> (is it met?, why not); evaluated on the Commander
REQUIREMENTS: dict[str, tuple[Callable[[Commander], bool], str]] = {
    "rc": (lambda c: False, "no RC in simbridge"),
    "mission": (lambda c: c.mission_valid(), "no mission"),
    "setpoint_stream": (lambda c: c.offboard_alive(), "no setpoint stream"),
    "global_position": (lambda c: c.gps, "no global position"),
}
# the mode table: what a user's request for each mode needs (every mode may be entered from
# every state, armed or not, as in PX4 without RC; OFFBOARD too while disarmed, PX4 >= 1.14;
# Takeoff on the ground is the navigator's). Global position as PX4's
# ``ModeUtil/mode_requirements.cpp`` (``getModeRequirements``): Hold (AUTO_LOITER), Mission,
# Return and Takeoff set ``mode_req_global_position``; Land and Offboard need only a local one
MODE_REQUIRES: dict[Mode, tuple[str, ...]] = {
    Mode.MANUAL: ("rc",),
    Mode.ALTCTL: (),
    Mode.POSCTL: (),
    Mode.ORBIT: (),  # local position only (mode_requirements.cpp); a lat/lon centre: guided.py
    Mode.AUTO_TAKEOFF: ("global_position",),
    Mode.AUTO_LOITER: ("global_position",),
    Mode.AUTO_MISSION: ("mission", "global_position"),
    Mode.AUTO_RTL: ("global_position",),
    Mode.AUTO_LAND: (),
    Mode.ACRO: ("rc",),
    Mode.OFFBOARD: ("setpoint_stream",),
    Mode.STABILIZED: ("rc",),
}
# PX4's arming checks that can fail in simulation, in order; PX4 runs them for externally
# forced arming too, so 21196 does not skip them
PREFLIGHT_CHECKS: tuple[tuple[Callable[[Commander], bool], Callable[[Commander], str]], ...] = (
    (lambda c: not c.terminated(), lambda c: "flight terminated, reboot"),
    (
        lambda c: c.cmdr.mode not in (Mode.AUTO_LAND, Mode.AUTO_RTL),
        lambda c: f"not possible in {c.cmdr.mode.label}",
    ),
    (
        lambda c: c.cmdr.mode is not Mode.OFFBOARD or c.offboard_alive(),
        lambda c: "offboard signal lost",
    ),
    (lambda c: not c.battery_low(), lambda c: "low battery"),
    (lambda c: c.land.landed, lambda c: "vehicle not landed"),
    (lambda c: c.geofence_failure() is None, lambda c: str(c.geofence_failure())),
)


@dataclass
class QueuedCommand:
    """A command received and not yet handled (PX4's ``vehicle_command`` queue)."""

    due_us: int
    run: Callable[[], int]  # handles it, returns the MAV_RESULT
    done: Callable[[int], None]  # sends the COMMAND_ACK (and any follow-up messages)


class Commander:
    """Arming, modes and failsafes over the shared records. ``reset_control(off)`` resets
    the cascade (and cuts the motors when ``off``). ``submit`` queues a command for the next
    cycle at least ``command_latency_us`` on; ``gps`` False is an indoor vehicle (no global
    position: Hold, Return, Takeoff and Mission refused, as PX4 without GPS)."""

    def __init__(
        self,
        vs: VehicleState,
        arming: ArmingState,
        land: LandState,
        cmdr: CommanderState,
        nav: NavigatorState,
        off: OffboardState,
        params: ParamTable,
        outbox: Outbox,
        reset_control: Callable[[bool], None],
        home_alt_m: float,
        command_latency_us: int = 0,
        gps: bool = True,
    ):
        self.vs, self.arming, self.land, self.cmdr = vs, arming, land, cmdr
        self.nav, self.off, self.params, self.outbox = nav, off, params, outbox
        self.reset_control = reset_control
        self.home_alt_m = home_alt_m  # AMSL: NAV_TAKEOFF's param7 is AMSL
        self.command_latency_us = int(command_latency_us)
        self.gps = gps
        self.queue: deque[QueuedCommand] = deque()
        # geofenceCheck.cpp's arming check (a breach with a GF_ACTION): the geofence monitor's
        self.geofence_failure: Callable[[], str | None] = lambda: None
        # the stored mission (the core wires ``simbridge.autopilot.mission.Missions``)
        self.mission_valid: Callable[[], bool] = lambda: False
        self.mission_set_current: Callable[[int], bool] = lambda seq: False

    # ------------------------------------------------------------------------- commands
    def submit(self, run: Callable[[], int], done: Callable[[int], None]) -> None:
        """Queue a command: handled (and ACKed) in the first commander cycle at least
        ``command_latency_us`` after now (PX4 Commander::run -> handle_command)."""
        self.queue.append(QueuedCommand(self.vs.time_us + self.command_latency_us, run, done))

    def process_commands(self) -> None:
        """The due commands, in order of receipt (the start of every commander cycle)."""
        q, now = self.queue, self.vs.time_us
        while q and q[0].due_us <= now:
            c = q.popleft()
            c.done(c.run())

    # ------------------------------------------------------------------------- checks
    def offboard_alive(self) -> bool:
        """PX4 offboardCheck: a valid setpoint within COM_OF_LOSS_T (simulated time)."""
        last = self.off.last_sp_us
        if last is None:
            return False
        return self.vs.time_us - last <= self.params["COM_OF_LOSS_T"] * 1e6

    def terminated(self) -> bool:
        """Flight termination is final until a reboot (PX4: lockdown / termination)."""
        fs = self.cmdr.failsafe
        return fs is not None and fs.stage == "terminate"

    def battery_low(self) -> bool:
        return self.vs.battery < self.params["BAT_LOW_THR"]

    def preflight_failures(self) -> list[str]:
        return [why(self) for ok, why in PREFLIGHT_CHECKS if not ok(self)]

    def _refuse(self, r: Refusal, what: str, why: str) -> int:
        self.outbox.refuse(r.kind, r.severity, r.template.format(what=what, why=why))
        return r.result

    # ------------------------------------------------------------------------- arming
    def cmd_arm_disarm(self, link: int, p: list, followups: list) -> int:
        forced = p[1] == FORCE_MAGIC
        if p[0] == 1.0:
            return self.try_arm()
        if p[0] == 0.0:
            return self.try_disarm(forced)
        self.outbox.reject("bad_command_param", "ARM_DISARM: param1 must be 0 or 1")
        return M.MAV_RESULT_DENIED

    def try_arm(self) -> int:
        if self.arming.armed:
            return M.MAV_RESULT_ACCEPTED
        fails = self.preflight_failures()
        if fails:
            return self._refuse(ARMING_DENIED, "arming", fails[0])
        vs = self.vs
        self.arming.armed = True
        self.arming.armed_at_us = vs.time_us
        self.arming.has_taken_off = False
        x = vs.x
        vs.home_ned = (float(x[0]), float(x[1]), float(x[2]))  # PX4 sets home at arming
        self.reset_control(False)
        self.enter_mode(self.cmdr.mode, user=False, announce=False)
        self.outbox.text(M.MAV_SEVERITY_INFO, "Armed by external command")
        return M.MAV_RESULT_ACCEPTED

    def try_disarm(self, forced: bool) -> int:
        if not self.arming.armed:
            return M.MAV_RESULT_ACCEPTED
        if not self.land.landed and not forced:
            return self._refuse(DISARMING_DENIED, "disarming", "not landed")
        self.disarm("external command")
        return M.MAV_RESULT_ACCEPTED

    def disarm(self, why: str) -> None:
        self.arming.armed = False
        if not self.terminated():
            self.cmdr.failsafe = None
        self.reset_control(True)
        self.outbox.text(M.MAV_SEVERITY_INFO, f"Disarmed by {why}")

    # ------------------------------------------------------------------------- modes
    def cmd_do_set_mode(self, link: int, p: list, followups: list) -> int:
        if not finite(p[0], p[1], p[2]):
            self.outbox.reject("bad_command_param", "DO_SET_MODE: non-finite parameter")
            return M.MAV_RESULT_DENIED
        base = int(p[0])
        if base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            mode = Mode.from_px4(int(p[1]), int(p[2]))
        elif base & M.MAV_MODE_FLAG_AUTO_ENABLED:
            mode = Mode.AUTO_MISSION
        elif base & M.MAV_MODE_FLAG_GUIDED_ENABLED:
            mode = Mode.POSCTL
        else:
            mode = Mode.MANUAL
        return self.request_mode(mode)

    def set_mode_message(self, msg) -> int:
        """SET_MODE: PX4 turns it into a DO_SET_MODE vehicle_command (ACKed as 176)."""
        if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self.request_mode(Mode.from_custom_mode(msg.custom_mode))
        return self.request_mode(Mode.MANUAL)

    def cmd_takeoff(self, link: int, p: list, followups: list) -> int:
        rel = navigator.takeoff_altitude(p[6], self.home_alt_m, self.params)
        self.nav.takeoff_alt_m = rel
        if self.cmdr.mode is Mode.AUTO_TAKEOFF:
            self.nav.target_z = self.vs.home_ned[2] - rel
            return M.MAV_RESULT_ACCEPTED
        return self.request_mode(Mode.AUTO_TAKEOFF)

    def cmd_land(self, link: int, p: list, followups: list) -> int:
        return self.request_mode(Mode.AUTO_LAND)

    def cmd_rtl(self, link: int, p: list, followups: list) -> int:
        return self.request_mode(Mode.AUTO_RTL)

    def cmd_mission_start(self, link: int, p: list, followups: list) -> int:
        """MAV_CMD_MISSION_START as ``Commander::handle_command``: a valid mission, param1 the
        first item (-1 or NaN: the current one), then Mission mode and arming; DENIED without
        a valid mission or with param1 out of it, TEMPORARILY_REJECTED when the mode or the
        arming is refused."""
        if not self.mission_valid():
            self.outbox.refuse(
                "mode_rejected", M.MAV_SEVERITY_CRITICAL, "Mission start denied! No valid mission"
            )
            return M.MAV_RESULT_DENIED
        first = p[0]
        if finite(first) and first >= 0 and not self.mission_set_current(int(first)):
            why = f"MISSION_START: no item {first:g}"
            self.outbox.refuse("bad_command_param", M.MAV_SEVERITY_WARNING, why)
            return M.MAV_RESULT_DENIED
        if self.request_mode(Mode.AUTO_MISSION) != M.MAV_RESULT_ACCEPTED or (
            self.try_arm() != M.MAV_RESULT_ACCEPTED
        ):
            self.outbox.refuse("mode_rejected", M.MAV_SEVERITY_CRITICAL, "Mission start denied")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        return M.MAV_RESULT_ACCEPTED

    def request_mode(self, mode: Mode | None) -> int:
        """A user's mode change (DO_SET_MODE, SET_MODE, NAV_* commands), by the mode table."""
        if mode is None:
            self.outbox.reject("unknown_mode", "unknown mode requested")
            return M.MAV_RESULT_DENIED
        for need in MODE_REQUIRES[mode]:
            met, why = REQUIREMENTS[need]
            if not met(self):
                return self._refuse(MODE_REJECTED, mode.label, why)
        if mode is self.cmdr.mode and self.cmdr.failsafe is None:
            return M.MAV_RESULT_ACCEPTED
        self.enter_mode(mode, user=True)
        return M.MAV_RESULT_ACCEPTED

    def enter_mode(self, mode: Mode, user: bool, announce: bool = True) -> None:
        """Switch mode (a user's choice also ends a failsafe); the navigator holds here."""
        cmdr = self.cmdr
        changed = mode is not cmdr.mode
        cmdr.mode = mode
        if user and not self.terminated():
            cmdr.failsafe = None
        x = self.vs.x
        navigator.on_mode_entered(self.nav, mode, x[0:3], yaw_of(tuple(x[6:10])), self.vs.home_ned)
        if changed and announce:
            self.outbox.text(M.MAV_SEVERITY_INFO, f"Mode: {mode.label}")

    def takeoff_complete(self) -> None:
        """PX4 holds after take-off, at the take-off altitude."""
        hx, hy, _, hyaw = self.nav.hold
        self.enter_mode(Mode.AUTO_LOITER, user=False)
        self.nav.hold = (hx, hy, self.nav.target_z, hyaw)

    # ------------------------------------------------------------------------- failsafe
    def mode_can_run(self, mode: Mode) -> bool:
        """framework.cpp ``FailsafeBase::modeCanRun``: the mode's requirements are met (the
        offboard signal is not one here: the fallback is for leaving OFFBOARD)."""
        return all(REQUIREMENTS[n][0](self) for n in MODE_REQUIRES[mode] if n != "setpoint_stream")

    def offboard_loss_action(self) -> str:
        """The action of an offboard loss now (``failsafe.offboard_loss_action``)."""
        return failsafe.offboard_loss_action(
            int(self.params["COM_OBL_RC_ACT"]), int(self.params["NAV_RCL_ACT"]), self.mode_can_run
        )

    def offboard_lost(self) -> None:
        """OFFBOARD without a setpoint for COM_OF_LOSS_T (offboardCheck.cpp sets
        ``offboard_control_signal_lost``). Armed: PX4's mode fallback, applied at once
        (failsafe.cpp ``checkModeFallback``, not deferred, no COM_FAIL_ACT_T hold); Terminate
        and Disarm cut the motors. Disarmed: nothing (PX4 >= 1.14 keeps OFFBOARD; arming is
        refused until the stream is back)."""
        if not self.arming.armed or self.cmdr.failsafe is not None:
            return
        action = self.offboard_loss_action()
        self.outbox.text(M.MAV_SEVERITY_CRITICAL, f"Failsafe activated: offboard lost, {action}")
        if action == "disarm":
            self.disarm("failsafe (offboard lost)")  # motors off in the air: the vehicle falls
            return
        if action == "terminate":
            self.terminate()
            return
        mode = failsafe.CHAIN_MODES[action]
        self.cmdr.failsafe = Failsafe("offboard signal lost", self.vs.time_us, mode, "action")
        self.enter_mode(mode, user=False, announce=False)

    def terminate(self) -> None:
        """Flight termination (PX4 Action::Terminate): actuators to their termination value
        (motors off) and kept there; the vehicle stays armed-but-terminated until it is
        disarmed (modelled: disarmed at once, motors cut)."""
        now = self.vs.time_us
        self.cmdr.failsafe = Failsafe("flight termination", now, self.cmdr.mode, "terminate")
        self.arming.armed = False
        self.reset_control(True)
        self.outbox.text(M.MAV_SEVERITY_EMERGENCY, "Flight termination active")

    # ------------------------------------------------------------------------- cycle
    def cycle(self, dt_s: float) -> None:
        """100 Hz: queued commands, land detector, auto-disarm, failsafe, battery."""
        self.process_commands()
        now = self.vs.time_us
        P = self.params
        arming = self.arming
        was, landed = land_detector.update(self.land, self.vs.x, arming.armed, now)
        if arming.armed and was and not landed:
            arming.has_taken_off = True
        if landed and not was and arming.armed:
            self.outbox.text(M.MAV_SEVERITY_INFO, "Landing detected")
        if arming.armed:
            prflt, dland = P["COM_DISARM_PRFLT"], P["COM_DISARM_LAND"]
            if (
                not arming.has_taken_off
                and landed
                and prflt > 0
                and now - arming.armed_at_us >= prflt * 1e6
            ):
                self.disarm("auto preflight disarming")
            elif (
                arming.has_taken_off
                and landed
                and dland > 0
                and now - self.land.landed_at_us >= dland * 1e6
            ):
                self.disarm("auto disarm on land")
        if arming.armed:
            drain = CMDR_DIV * dt_s / max(P["SIM_BAT_DRAIN"], 1e-3)
            self.vs.battery = max(self.vs.battery - drain, P["SIM_BAT_MIN_PCT"] / 100.0)
