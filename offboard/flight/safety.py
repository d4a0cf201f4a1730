"""The flight sequence's safety half (issue 11 item 4): the pre-flight checks before anything
is armed and the in-flight envelope guard, joined to the sequence. The decisions are pure
functions elsewhere (``offboard.flight.preflight`` over ``offboard.flight.health``,
``offboard.flight.guard``); this mixin of ``FlightSequence`` feeds them what the link heard
and acts on their verdict: a pre-flight refusal raises ``PreflightRefused`` (exit 1, nothing
armed); a breach in flight is the exit through the MPC-held hover and NAV_LAND, exit 4 (the
sequence's ``_fly``). It uses the sequence's ``safety``, ``envelope`` and ``plan``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from offboard.flight import guard, preflight
from offboard.flight.exchange import FlightError, Wait
from offboard.flight.guard import Envelope, GuardBreach, GuardLimits
from offboard.flight.modes import ModeChanges
from offboard.flight.phases import Phase
from offboard.flight.preflight import PreflightLimits
from offboard.flight.state import max_thrust_N

GUARD_EXIT = 4  # the in-flight guard landed the vehicle


class PreflightRefused(FlightError):
    """A pre-flight check refused the vehicle (one line; nothing was armed): exit 1."""


@dataclass(frozen=True)
class Safety:
    """The pre-flight limits, the in-flight guard's limits, and where the pre-flight summary
    line goes (the CLI's console; None: nowhere)."""

    preflight: PreflightLimits = field(default_factory=PreflightLimits)
    guard: GuardLimits = field(default_factory=GuardLimits)
    on_preflight: Callable[[str], None] | None = None


class SafetyChecks(ModeChanges):
    """The pre-flight checks and the guard's hooks into the flight (module doc)."""

    safety: Safety = Safety()
    envelope: Envelope | None = None  # the guard's, once the plan is built

    def _preflight(self) -> Wait:
        """The pre-flight checks (``offboard.flight.preflight``), before anything is armed:
        the health messages may take up to ``preflight.WAIT_S`` of vehicle time to come (the
        stream goes on meanwhile, zero thrust on the ground). A refusal raises
        ``PreflightRefused``; the hover thrust it accepted (a given one replaces MPC_THR_HOVER)
        is the one used from here on."""
        link, limits = self.link, self.safety.preflight
        t0 = self._state_t() or 0.0
        while preflight.missing_messages(self.health):
            if (self._state_t() or 0.0) - t0 >= preflight.WAIT_S:
                break
            yield from self._tick()
        v = link.vehicle
        why = preflight.check(self.health, v.landed_state, v.armed, link.params, limits)
        if why is not None:
            raise PreflightRefused(f"pre-flight: {why}")
        hover, source = preflight.hover_thrust(link.params, limits)
        self.hover_thrust_checked = hover  # what every hover-thrust setpoint streams from now
        if source == "--hover-thrust":  # instead of MPC_THR_HOVER (``_read_params``)
            self.ctrl.set_max_thrust(max_thrust_N(self.vehicle.weight_N, hover))
        if self.safety.on_preflight is not None:
            self.safety.on_preflight(
                preflight.summary(self.health, v.landed_state, link.params, limits)
            )

    def _build_envelope(self) -> None:
        """The guard's envelope of the plan just made: its climb and the mission."""
        plan = self.plan
        self.envelope = guard.envelope(
            [
                (plan.ref, plan.t0, plan.t0 + plan.climb_T),
                (plan.mission, 0.0, plan.mission.duration_s),
            ],
            self.vehicle,
            self.safety.guard,
        )

    def _wait(self, cond: Callable[[], bool], timeout_s: float, what: str) -> Wait:
        """Every wait; in the flight loop (a tick waiting for its state) it also ends when
        the guard finds the state stale behind the newest telemetry (a stalled stream), and
        raises ``GuardBreach`` then."""
        if self.envelope is None or self.phase is not Phase.FLY:
            yield from super()._wait(cond, timeout_s, what)
            return

        def why() -> str | None:
            return guard.stale(self.envelope, self._state_t(), self.health.newest_time_s)

        yield from super()._wait(lambda: cond() or why() is not None, timeout_s, what)
        if not cond():
            raise GuardBreach(why())

    def _guard(self, t: float, x: np.ndarray) -> str | None:
        """The in-flight guard's verdict on this tick (``offboard.flight.guard``); the
        mission's bounds of position error and tilt only in the mission (the take-off's
        reference starts before the client has control of the vehicle)."""
        plan = self.plan
        return guard.breach(
            self.envelope,
            x,
            plan.mission_point(t).pos if plan.phase == "mission" else None,
            estimator_problems=self.health.estimator_problems(),
            state_time_s=t,
            newest_time_s=self.health.newest_time_s,
        )
