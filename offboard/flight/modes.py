"""The flight sequence's mode changes (issue 11): into the air in PX4 >= 1.14's order
(OFFBOARD while disarmed, then arm; arm first when that is refused) and out of it through an
MPC-held hover and NAV_LAND (or Hold, then Land). The part of ``FlightSequence`` that asks the
vehicle for a new mode and ticks, streaming the phase's safe setpoint, until a HEARTBEAT
shows it; it uses the sequence's ``plan``, ``notes`` and ``exit_via``.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import common as M

from offboard.flight.exchange import Exchange, FlightError, Wait
from offboard.flight.phases import (
    COMMAND_RETRY,
    LANDING_RETRY,
    OFFBOARD_DISARMED_RETRY,
    Event,
)
from offboard.flight.plan import HoldAt
from offboard.link import MODE_HOLD, MODE_OFFBOARD

DISARM_TIMEOUT_S = 60.0  # vehicle time from Land to the auto-disarm
EXITS = ("land", "hold")
EXIT_PREPARE_S = 3.0  # the hold reference precomputed this far (a longer hold computes inline)


class ModeChanges(Exchange):
    """OFFBOARD and arming before take-off, the exit after the flight (module doc)."""

    plan = None  # the sequence's FlightPlan
    exit_via = "land"

    def _offboard_and_arm(self) -> Wait:
        """PX4 >= 1.14: OFFBOARD while disarmed (the stream already runs), then arm in it
        (OFFBOARD's requirements are the offboard signal and the estimates its control mode
        needs, ``mode_requirements.cpp`` ``getModeRequirements``; no GPS, no RC, unlike Hold
        or Position); a vehicle that refuses OFFBOARD
        disarmed (PX4 <= 1.13, or simbridge in its older behaviour) is armed first and then
        switched, the order of before. A vehicle already armed is switched."""
        link = self.link
        set_offboard = lambda: link.set_mode(*MODE_OFFBOARD)  # noqa: E731
        arm = lambda: link.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # noqa: E731
        if link.vehicle.armed:
            self.figs.arm_order = "armed before"
            yield from self._command(set_offboard, M.MAV_CMD_DO_SET_MODE)
            yield from self._wait_mode("OFFBOARD")
            self._go(Event.IN_OFFBOARD)
            return
        ok = yield from self._command(
            set_offboard, M.MAV_CMD_DO_SET_MODE, OFFBOARD_DISARMED_RETRY, refusal_ok=True
        )
        if ok:
            yield from self._wait_mode("OFFBOARD")
            self.figs.arm_order = "offboard, arm"
            self._go(Event.IN_OFFBOARD_DISARMED)
            yield from self._command(arm, M.MAV_CMD_COMPONENT_ARM_DISARM)
            yield from self._wait_armed()
            self._go(Event.ARMED_IN_OFFBOARD)
            return
        self.figs.arm_order = "arm, offboard"
        self._go(Event.OFFBOARD_REFUSED)
        yield from self._command(arm, M.MAV_CMD_COMPONENT_ARM_DISARM)
        yield from self._wait_armed()
        self._go(Event.ARMED)
        yield from self._command(set_offboard, M.MAV_CMD_DO_SET_MODE, COMMAND_RETRY)
        yield from self._wait_mode("OFFBOARD")
        self._go(Event.IN_OFFBOARD)

    def _exit(self, t: float, x: np.ndarray) -> Wait:
        """The MPC holds the exit point (the reference's point if the mission ran to its
        end, else where the vehicle is) while the vehicle is asked to Land (or Hold first),
        until a HEARTBEAT shows the new mode; then the link stays alive until it disarms."""
        link, plan = self.link, self.plan
        r = plan.ref.sample(t)
        at = r.pos if not plan.abort else x[0:3]
        self.hold_ref = HoldAt(np.array(at, dtype=float), float(r.yaw_rad))
        self.ctrl.prepare(self.hold_ref, t, t + EXIT_PREPARE_S)
        self._hold_k = 0
        via_hold = self.exit_via == "hold"
        self._go(Event.FLIGHT_OVER_HOLD if via_hold else Event.FLIGHT_OVER)
        try:
            if via_hold:
                yield from self._command_mode(
                    lambda: link.set_mode(*MODE_HOLD), M.MAV_CMD_DO_SET_MODE, "AUTO_LOITER"
                )
                self._go(Event.IN_HOLD)
            yield from self._command_mode(
                lambda: link.command_long(M.MAV_CMD_NAV_LAND), M.MAV_CMD_NAV_LAND, "AUTO_LAND"
            )
            self._go(Event.LANDING)
            t0 = self._state_t() or 0.0
            while link.vehicle.armed:
                t, _ = yield from self._tick()  # keeps the link and lockstep time alive
                if t - t0 > DISARM_TIMEOUT_S:
                    self.notes.append(
                        f"vehicle did not disarm within {DISARM_TIMEOUT_S:g} s of landing"
                    )
                    break
            self._go(Event.LANDING_FAILED if link.vehicle.armed else Event.DISARMED)
        except FlightError as e:
            self.notes.append(f"landing: {e}")
            self._go(Event.LANDING_FAILED)

    def _command_mode(self, data_fn: Callable[[], bytes], command: int, mode: str) -> Wait:
        """A mode command at the end of the flight, tried until a HEARTBEAT shows ``mode``:
        an accepted command whose mode does not show in time (a lost HEARTBEAT, a busy
        commander) is sent again; the MPC holds the vehicle all along."""
        for k in range(LANDING_RETRY.count):
            yield from self._command(data_fn, command, LANDING_RETRY)
            try:
                yield from self._wait_mode(mode)
                return
            except FlightError:
                if k == LANDING_RETRY.count - 1:
                    raise
