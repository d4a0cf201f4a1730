"""What the flight sequence is built of, sans-IO: sending (into an outbox), taking datagrams
in, waiting for a condition with a wall-clock timeout, the state rule, the setpoint of the
phase, one loop tick, a command with its retries, a mode change, the parameter reads and
the stream settings.

Every wait is a generator that yields the wall-clock deadline of what it waits for and
re-checks its condition each time it is resumed (input came, or that time passed): the
script that uses them (``offboard.flight.sequence``) reads as the sequential flight it is,
and the adapter around it decides where datagrams and time come from.

Waiting for an answer (a COMMAND_ACK, the HEARTBEAT that shows a new mode) is ticking: the
command goes out, then the phase's setpoint, and the answer is looked for after each tick,
with its timeout in vehicle time. Nothing waits on the wall clock for an answer in lockstep,
so the flight is the same whether the vehicle answers at receipt (simbridge's immediate
commander) or in a later commander cycle with the mode shown at the next 1 Hz HEARTBEAT (PX4:
``Commander::run`` handles vehicle_command in its loop; ``HEARTBEAT.hpp`` streams at 1 Hz).

The setpoint of a waiting phase is never zero thrust in the air (``phases`` module doc):
``unsafe_setpoints`` counts those that were (it stays 0; the report's
``link.unsafe_setpoints``). The client sends its own HEARTBEAT at 1 Hz (vehicle time once the
stream runs), as a MAVSDK/MAVROS companion does: PX4 counts a GCS link lost without one
(``NAV_DLL_ACT``) and may refuse to arm.
"""

from __future__ import annotations

from typing import Callable, Generator

import numpy as np
from pymavlink.dialects.v20 import common as M

from offboard.controllers.base import Command, Control, Controller
from offboard.controllers.tracking.ratemodel import PARAM_NAMES as RATE_LOOP_PARAMS
from offboard.flight.delay import DelayEstimator
from offboard.flight.health import HEALTH_INTERVALS_US, VehicleHealth
from offboard.flight.linkreport import LinkFigures
from offboard.flight.phases import (
    COMMAND_RETRY,
    LOCKSTEP_SETTLE_S,
    PARAM_RETRY,
    STREAM_RETRY,
    Phase,
    Retry,
)
from offboard.flight.preflight import PARAMS as PREFLIGHT_PARAMS
from offboard.flight.state import client_state, max_thrust_N, thrust_curve
from offboard.flight.streaming import SafeSetpoints
from offboard.flight.truth import CommandJitter
from offboard.link import ClientLink
from offboard.missions import Reference
from simbridge.model.config import ConfigError
from simbridge.model.thrust_curve import ThrustCurve
from simbridge.model.vehicle import VehicleParams
from simbridge.protocol.signing import REJECT_KINDS, Signing

TIMESYNC_EVERY = 5  # ticks between TIMESYNC requests (20 Hz at a 10 ms quantum)
MODE_TIMEOUT_S = 3.0  # vehicle time for a mode change to show in the HEARTBEAT
STAMP_TOL_S = 5e-4  # a state stamped this much before the expected end of quantum is it


# PX4's onboard streams the loop does not read (ATTITUDE alone is 100 Hz): off on this link
UNUSED_STREAMS = (
    M.MAVLINK_MSG_ID_ATTITUDE,
    M.MAVLINK_MSG_ID_HIGHRES_IMU,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    M.MAVLINK_MSG_ID_ALTITUDE,
    M.MAVLINK_MSG_ID_VFR_HUD,
    M.MAVLINK_MSG_ID_GPS_RAW_INT,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
)
# the loop's inputs: ODOMETRY (the state, when the vehicle streams it) and the two streams of
# the fallback, for a vehicle that has no ODOMETRY (``_set_streams``)
TWO_STREAMS = (M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
LOOP_STREAMS = (*TWO_STREAMS, M.MAVLINK_MSG_ID_ODOMETRY)
MOTORS_REFUSED = (
    "the vehicle does not announce simbridge's motor extension (AUTOPILOT_VERSION): PX4 >= 1.14 "
    "ignores SET_ACTUATOR_CONTROL_TARGET and PX4 <= 1.13 reads its group 0 as roll, pitch, yaw "
    "and thrust; use --control rates"
)


class FlightError(RuntimeError):
    """The flight could not be flown (refused vehicle, timeouts, denied commands)."""


class VehicleRebooted(FlightError):
    """The vehicle's clock went back under a running flight: a new boot, not ours to command."""


class ControlRefused(ConfigError):
    """The controller's interface is not one this vehicle flies (``--control motors`` on a
    vehicle without simbridge's extension): bad input for this vehicle, exit 2, nothing sent
    but requests."""

    def __init__(self, message: str):
        super().__init__("--control motors", "", message)


Wait = Generator[float, None, None]  # yields the wall-clock deadline of what it waits for


class Exchange(SafeSetpoints):
    """The client's side of the link for one flight: its outbox, what it knows (``link``),
    the waits. ``now`` is the wall clock as last given by the adapter."""

    def __init__(
        self,
        controller: Controller,
        vehicle: VehicleParams,
        *,
        lockstep: bool,
        quantum_s: float,
        wait_timeout_s: float,
        compensate_delay: bool,
        signing_key: bytes | None,
        tick_retry: Retry | None,
        journal: Callable[[bytes], None] | None,
    ):
        self.ctrl, self.vehicle = controller, vehicle
        self.lockstep, self.q = lockstep, quantum_s
        self.wait_timeout = wait_timeout_s
        # the lockstep setpoint goes once and its state is awaited wait_timeout_s (a re-sent
        # setpoint that had arrived would advance the vehicle one more quantum)
        self.tick_retry = tick_retry or Retry(1, timeout_s=wait_timeout_s)
        self.journal = journal
        self.link = ClientLink(signing=Signing(signing_key) if signing_key is not None else None)
        self.curve = ThrustCurve.for_vehicle(vehicle)
        self.figs = LinkFigures()
        self.compensate_delay = compensate_delay
        self.delay = DelayEstimator(controller, enabled=compensate_delay)
        self.intervals: dict[int, int] = {}  # MESSAGE_INTERVAL answers: msg id -> us
        self.health = VehicleHealth()  # SYS_STATUS, ESTIMATOR_STATUS, BATTERY_STATUS, stamps
        # ask for the simulator's ground truth (HIL_STATE_QUATERNION) at the loop rate: only
        # measured against (``offboard.flight.truth``), never the controller's state
        self.groundtruth = False
        self.jitter = CommandJitter()  # the mission's commands, step to step
        self.phase = Phase.CONNECT
        self.cmd: Command | None = None  # the controller's last command (streamed in FLY)
        self.hold_ref: Reference | None = None  # the exit point's hold (HOLD_POSITION)
        self._hold_k = 0  # ticks of HOLD_POSITION (the controller runs every period)
        self.took_off = False  # FLY began: from now on zero thrust is unsafe unless ON_GROUND
        self.now = 0.0
        self._hb_t: float | None = None  # time of the client's last HEARTBEAT
        self._n_ticks = 0
        self._in_loop = False  # True while the MPC flies the vehicle (OFFBOARD): loop figures
        self._out: list[bytes] = []

    def outgoing(self) -> list[bytes]:
        out, self._out = self._out, []
        return out

    # -- I/O -----------------------------------------------------------------------
    def _send(self, data: bytes) -> None:
        self._out.append(data)
        if self.journal:
            self.journal(data)

    def _send_together(self, frames: list[bytes]) -> None:
        """Several frames in one datagram: a lossy link delivers all of them or none."""
        self._out.append(b"".join(frames))
        if self.journal:
            for f in frames:  # one time stamp per frame, as .tlog readers expect
                self.journal(f)

    def _take(self, data: bytes) -> None:
        msgs = self.link.receive(data, self.now)
        for m in msgs:
            self.health.on_message(m)
            t = m.get_type()
            if t == "MESSAGE_INTERVAL":
                self.intervals[m.message_id] = m.interval_us
            elif t == "TIMESYNC":
                self.delay.on_timesync(m)
        if self.journal:
            for m in msgs:
                self.journal(bytes(m.get_msgbuf()))

    def _wait(self, cond: Callable[[], bool], timeout_s: float, what: str) -> Wait:
        end = self.now + timeout_s
        while not cond():
            if self.now >= end:
                raise FlightError(
                    f"timed out after {timeout_s:g} s waiting for {what}{self._signing_hint()}"
                )
            yield end

    def _settle(self, cond: Callable[[], bool]) -> Wait:
        """Lockstep SYNC only: wait (wall clock) for the state the frozen vehicle sends at
        once (REQUEST_MESSAGE) before the first setpoint; never for a command's answer."""
        try:
            yield from self._wait(cond, LOCKSTEP_SETTLE_S, "an answer")
        except FlightError:
            pass  # not answered: the caller ticks and retries as in real time

    # -- state and setpoints ---------------------------------------------------------
    def _state(self) -> tuple[float, np.ndarray] | None:
        """(vehicle time s, 13-state) by the client-state rule (``offboard.flight.state``):
        ODOMETRY once it came, else the two streams."""
        lk = self.link
        if lk.odometry:
            return lk.state()
        if lk.att_ms is None or lk.pos_ms is None:
            return None
        return client_state(
            lk.pos_ms,
            np.concatenate([lk.pos, lk.vel]),
            lk.att_ms,
            np.concatenate([lk.q, lk.rates]),
            carry=not self.lockstep,
        )

    def _state_t(self) -> float | None:
        """``_state()``'s time without building the state (a tick polls it several times):
        the two-stream path's time is the older stamp in lockstep and the newer one when an
        older sample is carried forward (``client_state``)."""
        lk = self.link
        if lk.odometry or self.lockstep:
            return lk.state_time()
        s = self._state()
        return None if s is None else s[0]

    def _setpoint(self, cmd: Command | None, t_s: float) -> bytes:
        t_ms = int(round(t_s * 1e3))
        if self.ctrl.control is Control.POSITION:  # no command yet: hold where it is
            return self.position_target(t_s, self._hold_here() if cmd is None else cmd)
        if self.ctrl.control == "rates":
            if cmd is None:
                return self.link.rates_setpoint(t_ms, 0.0, (0.0, 0.0, 0.0))
            return self.link.rates_setpoint(t_ms, cmd.thrust_norm, cmd.rates_frd_rad_s)
        if cmd is None:
            return self.link.motors_setpoint(t_ms * 1000, [0.0] * 4)
        # normalized thrust per motor (simbridge's extension, as PX4's ActuatorMotors): the
        # vehicle applies its THR_MDL_FAC curve, so the client never does (applied once)
        wmax = self.vehicle.omega_max_rad_s
        t = [min(1.0, max(0.0, (w / wmax) ** 2)) for w in cmd.omega_cmd_rad_s]
        return self.link.motors_setpoint(t_ms * 1000, t)

    def _tick(self) -> Generator[float, None, tuple[float, np.ndarray]]:
        """Send the phase's setpoint, then wait for the state of the next tick."""
        t_before = self._state_t()
        self._heartbeat_due(t_before or 0.0)
        self._n_ticks += 1
        frames = []
        if t_before is not None and self._n_ticks % TIMESYNC_EVERY == 0:
            # before the setpoint: a lockstep vehicle answers it at the frozen time, before
            # the setpoint's quantum runs, so the answer is the state's age (its telemetry
            # latency; 0 without one), in real time the same plus the link and the client.
            # Packed first too: signed frames must arrive in the order of their timestamps
            frames.append(self.link.pack(self.delay.request(t_before)))
        sp = self._phase_setpoint(t_before or 0.0)
        frames.append(sp)
        target = (t_before or 0.0) + self.q - STAMP_TOL_S
        boots = self.link.stats.reboots
        retry = self.tick_retry
        for k in range(retry.count):
            if len(frames) > 1:
                self._send_together(frames)
            else:
                self._send(sp)
            try:
                yield from self._wait(
                    lambda: (self._state_t() or -1.0) >= target or self.link.stats.reboots != boots,
                    retry.timeout_s,
                    "the next vehicle state",
                )
                break
            except FlightError:
                if k == retry.count - 1:
                    raise
                self.figs.tick_resends += 1
        if self.link.stats.reboots != boots:
            raise VehicleRebooted(
                f"vehicle rebooted (its clock went back from {t_before or 0.0:.2f} s): "
                "not commanding the new boot"
            )
        t, x = self._state()
        if self._in_loop:  # the control loop's figures (not the idle stream before OFFBOARD)
            self.figs.ticks += 1
            if not self.lockstep and t - target > self.q:
                self.figs.deadline_misses += int((t - target) // self.q)
        return t, x

    def _command(
        self,
        data_fn: Callable[[], bytes],
        command: int,
        retry: Retry = COMMAND_RETRY,
        accept=(M.MAV_RESULT_ACCEPTED,),
        retry_on=(M.MAV_RESULT_TEMPORARILY_REJECTED,),
        refusal_ok: bool = False,
    ) -> Generator[float, None, bool]:
        """Send a command, keep streaming, wait for its ACK (``retry.timeout_s`` of vehicle
        time, as MAVSDK's MavlinkCommandSender); retry while temporarily rejected,
        ``retry.spacing_s`` apart. True once accepted; a refusal or no answer after the
        tries raises ``FlightError``, or returns False with ``refusal_ok``."""
        for _ in range(retry.count):
            self._send(data_fn())
            t_sent = self._state_t() or 0.0
            while True:
                # the answer is looked for after each tick, never waited for on the wall
                # clock: the command goes out before the next setpoint, so a vehicle that
                # answers at receipt has answered by the state of that tick, one that answers
                # in a later commander cycle some ticks on (the same flight either way)
                ack = self.link.acks.get(command)
                if ack is not None:
                    break
                t, _ = yield from self._tick()
                if t - t_sent > retry.timeout_s:
                    break
            if ack is None:
                continue
            if ack[0] in accept:
                return True
            if ack[0] not in retry_on:
                if refusal_ok:
                    return False
                raise FlightError(f"command {command} refused: result {ack[0]}{self._last_text()}")
            t0 = self._state_t() or 0.0
            while (self._state_t() or 0.0) - t0 < retry.spacing_s:
                yield from self._tick()
        if refusal_ok:
            return False
        self._check_signing()
        raise FlightError(
            f"command {command} not accepted after {retry.count} tries{self._last_text()}"
            f"{self._signing_hint()}"
        )

    def _wait_mode(self, name: str, timeout_s: float = MODE_TIMEOUT_S) -> Wait:
        """Tick (the phase's safe setpoint) until a HEARTBEAT shows ``name``: PX4 shows a mode
        change at its next 1 Hz HEARTBEAT, after commander's cycle took the command."""
        yield from self._wait_vehicle(lambda: self.link.vehicle.mode == name, name, timeout_s)

    def _wait_armed(self, armed: bool = True) -> Wait:
        """Tick until a HEARTBEAT shows the vehicle armed (the ACK may come first)."""
        yield from self._wait_vehicle(
            lambda: self.link.vehicle.armed == armed, "armed" if armed else "disarmed"
        )

    def _wait_vehicle(self, cond: Callable[[], bool], what: str, timeout_s: float = MODE_TIMEOUT_S):
        t0 = self._state_t() or 0.0
        while not cond():
            t, _ = yield from self._tick()
            if t - t0 > timeout_s:
                v = self.link.vehicle
                raise FlightError(
                    f"vehicle did not show {what} (mode {v.mode}, armed {v.armed})"
                    f"{self._last_text()}"
                )

    # -- why the vehicle may not answer -------------------------------------------------
    def _signing_hint(self) -> str:
        link = self.link
        refused = {
            k: link.stats.bad_by_kind[k] for k in REJECT_KINDS if link.stats.bad_by_kind.get(k)
        }
        if refused:
            what = ", ".join(f"{v} {k}" for k, v in refused.items())
            if "unsigned" in refused and len(refused) == 1:
                return (
                    f"; refused the vehicle's frames ({what}): it does not sign; "
                    "is its signing key set?"
                )
            return f"; refused the vehicle's frames ({what}): not our signing key?"
        return ""

    def _check_signing(self) -> None:
        """A request went unanswered: if the vehicle signs and we do not, that is why."""
        link = self.link
        if link.signing is None and link.signed_seen:
            raise FlightError(
                "the vehicle signs its messages (MAVLink 2 signing) and ignores our unsigned "
                "requests: give its key with --signing-key-file PATH or $QUATMPC_SIGNING_KEY"
                f"{self._last_text()}"
            )

    def _last_text(self) -> str:
        return f" ({self.link.statustexts[-1][2]})" if self.link.statustexts else ""

    def _read_capability(self) -> Wait:
        """AUTOPILOT_VERSION (as MAVSDK asks for it on connect): a simbridge vehicle announces
        its extension there (``simbridge.protocol.extension``). A lockstep vehicle makes this
        a lockstep flight, whatever the caller assumed (its time moves only with setpoints:
        a real-time client would fly it one quantum per tick anyway, delay-compensating a
        delay that does not exist); ``--control motors`` needs the motor extension."""
        link = self.link
        for _ in range(PARAM_RETRY.count):
            self._send(
                link.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            )
            try:
                yield from self._wait(
                    lambda: link.vehicle.version_seen, PARAM_RETRY.timeout_s, "AUTOPILOT_VERSION"
                )
                break
            except FlightError:
                self._check_signing()
        ext = link.vehicle.extension
        if self.ctrl.control == "motors" and (ext is None or not ext.motors):
            raise ControlRefused(MOTORS_REFUSED)
        if ext is not None:
            self._adopt_time_rule(ext.lockstep, ext.lockstep_step_us)

    def _adopt_time_rule(self, lockstep: bool, step_us: int) -> None:
        """The vehicle's word on lockstep (and its quantum) wins over the caller's (the
        report's ``link.lockstep`` says which rule was flown)."""
        self.lockstep = lockstep
        if lockstep:
            self.q = step_us / 1e6
        self.delay = DelayEstimator(self.ctrl, enabled=self.compensate_delay)

    def _read_params(self) -> Wait:
        """The vehicle's capability, then the thrust curve and hover thrust (how to scale
        commands)."""
        yield from self._read_capability()
        link = self.link
        for name in ("MPC_THR_HOVER", "THR_MDL_FAC", *PREFLIGHT_PARAMS):
            for _ in range(PARAM_RETRY.count):
                self._send(link.param_read(name))
                try:
                    # the condition is polled only within this iteration; bind name anyway
                    yield from self._wait(
                        lambda name=name: name in link.params,
                        PARAM_RETRY.timeout_s,
                        f"parameter {name}",
                    )
                    break
                except FlightError:
                    self._check_signing()
                    continue
        # the rate-loop model's parameters: asked for together, missing ones again (a vehicle
        # that has none, e.g. not PX4, costs PARAM_RETRY.count timeouts; PX4's defaults then)
        for _ in range(PARAM_RETRY.count):
            want = [n for n in RATE_LOOP_PARAMS if n not in link.params]
            if not want:
                break
            self._send_together([link.param_read(n) for n in want])
            try:
                yield from self._wait(
                    lambda: all(n in link.params for n in RATE_LOOP_PARAMS),
                    PARAM_RETRY.timeout_s,
                    "the rate-loop parameters",
                )
            except FlightError:
                self._check_signing()
        self.ctrl.set_rate_params({n: link.params[n] for n in RATE_LOOP_PARAMS if n in link.params})
        if "THR_MDL_FAC" in link.params:
            self.curve = thrust_curve(self.vehicle, link.params)
        t_max = max_thrust_N(self.vehicle.weight_N, link.params.get("MPC_THR_HOVER"))
        if t_max is not None:  # max thrust from the vehicle's own hover thrust
            self.ctrl.set_max_thrust(t_max)

    def _set_streams(self) -> Wait:
        """The loop's inputs at the loop rate (in lockstep the state comes at the end of every
        quantum anyway, from simbridge ODOMETRY always and the two streams while they are on:
        all three interval streams off, one message a quantum; a lockstep vehicle that does not
        announce simbridge's extension keeps the two streams it has); high-rate streams the
        controller does not read are off on this link. In real time: ODOMETRY at the loop rate
        and the two streams off (one sample a tick: a third of the messages to decode, which a
        client at a high speed factor feels); a vehicle that says ODOMETRY is not available
        (MESSAGE_INTERVAL 0) gets the two streams at the loop rate instead. The rates are read
        back and set again until right (an impaired link loses commands and ACKs)."""
        link = self.link
        loop_us = -1 if self.lockstep else int(round(self.q * 1e6))
        odo, two = M.MAVLINK_MSG_ID_ODOMETRY, TWO_STREAMS
        want = {odo: loop_us} | {mid: -1 for mid in two} | {mid: -1 for mid in UNUSED_STREAMS}
        if self.lockstep and link.vehicle.extension is None:
            for mid in two:
                del want[mid]
        want |= HEALTH_INTERVALS_US  # the estimator's flags for the in-flight guard
        if self.groundtruth:  # at the loop rate: in lockstep stamped as the state, every quantum
            want[M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION] = int(round(self.q * 1e6))
        for attempt in range(1 if self.lockstep else STREAM_RETRY.count):
            if self.intervals.get(odo) == 0 and want[odo] != 0:  # not available: the fallback
                want.update({odo: 0} | {mid: loop_us for mid in two})
            wrong = [mid for mid in want if self.intervals.get(mid) != want[mid]]
            if not wrong:
                return
            if attempt:
                self.figs.stream_retries += 1
            if any(mid in wrong for mid in LOOP_STREAMS):  # all at once: one datagram, one phase
                self._send_together(
                    [
                        link.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, want[mid])
                        for mid in LOOP_STREAMS
                        if want.get(mid, 0) != 0
                    ]
                )
            for mid in wrong:
                if mid not in LOOP_STREAMS:
                    self._send(link.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, want[mid]))
            if self.lockstep:
                return
            for mid in want:
                self.intervals.pop(mid, None)
            self._send_together(
                [link.command_long(M.MAV_CMD_GET_MESSAGE_INTERVAL, mid) for mid in want]
            )
            try:
                yield from self._wait(
                    lambda: all(mid in self.intervals for mid in want),
                    STREAM_RETRY.timeout_s,
                    "MESSAGE_INTERVAL",
                )
            except FlightError:
                pass  # some answers lost: what came is checked, the rest asked again
        wrong = [mid for mid in want if self.intervals.get(mid) != want[mid]]
        if wrong:
            self.notes.append(f"stream intervals not confirmed for message ids {wrong}")
