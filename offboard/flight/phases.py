"""The flight sequence's phases and transitions, as data (h11 style: a move the table does not
list raises ``IllegalTransition`` naming the phase and the event).

Each phase also names the setpoint the client streams while it waits in it
(``STREAMED``): PX4 needs a stream of setpoints (proof of life, ``COM_OF_LOSS_T``) before it
accepts OFFBOARD and while it flies in it, and in lockstep every setpoint advances the
vehicle's time by one quantum, so what is sent while waiting is part of the flight. Today
every waiting phase streams thrust 0 (``ZERO_THRUST``: rates 0 / motors 0; ignored by the
vehicle outside OFFBOARD); only ``FLY`` streams the controller's command.

Retries are data too (``Retry``): how often a request goes out, how long each try waits for
its answer and how long to pause after a temporary refusal.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class Phase(Enum):
    CONNECT = "connect"  # wait for the vehicle's HEARTBEAT; refuse anything but a PX4 quad
    PARAMS = "params"  # read MPC_THR_HOVER and THR_MDL_FAC
    STREAMS = "streams"  # set the loop's stream rates
    SYNC = "sync"  # lockstep: learn the vehicle's frozen time before the first setpoint
    STREAM = "stream"  # start the setpoint stream, 0.5 s of it before arming
    UNLAND = "unland"  # a vehicle left disarmed in Land / Return: Hold first (as PX4 wants)
    ARM = "arm"
    OFFBOARD = "offboard"  # build the plan, ask for OFFBOARD, wait for it
    FLY = "fly"  # the controller flies: take-off, settle, mission
    HOLD = "hold"
    LAND = "land"
    DISARM = "disarm"  # wait for the auto-disarm after landing
    DONE = "done"
    FAILED = "failed"


class Event(Enum):
    HEARTBEAT = "heartbeat"
    PARAMS_READ = "params read"
    STREAMS_SET = "streams set"
    SYNCED = "synced"
    STREAMING = "streaming"  # the stream ran long enough; the vehicle is disarmed
    STREAMING_IN_LAND = "streaming, vehicle in Land/Return"
    STREAMING_ARMED = "streaming, vehicle already armed"
    IN_HOLD = "in Hold"
    ARMED = "armed"
    IN_OFFBOARD = "in OFFBOARD"
    FLIGHT_OVER = "flight over"  # mission done, aborted (divergence, ground) or Ctrl-C
    LEFT_OFFBOARD = "left OFFBOARD"  # failsafe or operator: stop commanding
    REBOOTED = "vehicle rebooted"  # a new boot under the flight: command nothing
    LANDING = "landing"
    LANDING_FAILED = "landing failed"
    DISARMED = "disarmed"
    ERROR = "error"


class Setpoint(Enum):
    """What a phase streams while it waits."""

    NONE = "none"  # nothing: the stream has not started
    ZERO_THRUST = "zero thrust"
    CONTROLLER = "controller"  # the controller's last command


P, E = Phase, Event
TRANSITIONS: dict[tuple[Phase, Event], Phase] = {
    (P.CONNECT, E.HEARTBEAT): P.PARAMS,
    (P.PARAMS, E.PARAMS_READ): P.STREAMS,
    (P.STREAMS, E.STREAMS_SET): P.SYNC,
    (P.SYNC, E.SYNCED): P.STREAM,
    (P.STREAM, E.STREAMING_IN_LAND): P.UNLAND,
    (P.STREAM, E.STREAMING): P.ARM,
    (P.STREAM, E.STREAMING_ARMED): P.OFFBOARD,
    (P.UNLAND, E.IN_HOLD): P.ARM,
    (P.ARM, E.ARMED): P.OFFBOARD,
    (P.OFFBOARD, E.IN_OFFBOARD): P.FLY,
    (P.FLY, E.FLIGHT_OVER): P.HOLD,
    (P.FLY, E.LEFT_OFFBOARD): P.DONE,
    (P.FLY, E.REBOOTED): P.DONE,
    (P.HOLD, E.IN_HOLD): P.LAND,
    (P.HOLD, E.LANDING_FAILED): P.DONE,
    (P.LAND, E.LANDING): P.DISARM,
    (P.LAND, E.LANDING_FAILED): P.DONE,
    (P.DISARM, E.DISARMED): P.DONE,
    (P.DISARM, E.LANDING_FAILED): P.DONE,
    **{(p, E.ERROR): P.FAILED for p in Phase if p not in (P.DONE, P.FAILED)},
}

STREAMED: dict[Phase, Setpoint] = {
    P.CONNECT: Setpoint.NONE,
    P.PARAMS: Setpoint.NONE,
    P.STREAMS: Setpoint.NONE,
    P.SYNC: Setpoint.NONE,
    P.STREAM: Setpoint.ZERO_THRUST,
    P.UNLAND: Setpoint.ZERO_THRUST,
    P.ARM: Setpoint.ZERO_THRUST,
    P.OFFBOARD: Setpoint.ZERO_THRUST,
    P.FLY: Setpoint.CONTROLLER,
    P.HOLD: Setpoint.ZERO_THRUST,  # ignored outside OFFBOARD; keeps lockstep time moving
    P.LAND: Setpoint.ZERO_THRUST,
    P.DISARM: Setpoint.ZERO_THRUST,
    P.DONE: Setpoint.NONE,
    P.FAILED: Setpoint.NONE,
}


class IllegalTransition(RuntimeError):
    """A move the table does not list: a bug in the sequence, never a vehicle's doing."""

    def __init__(self, phase: Phase, event: Event):
        super().__init__(
            f"flight sequence: event {event.value!r} is not allowed in phase {phase.value!r}"
        )
        self.phase, self.event = phase, event


def next_phase(phase: Phase, event: Event) -> Phase:
    try:
        return TRANSITIONS[(phase, event)]
    except KeyError:
        raise IllegalTransition(phase, event) from None


@dataclass(frozen=True)
class Retry:
    """``count`` tries, each waiting up to ``timeout_s`` for its answer; after a temporary
    refusal (MAV_RESULT_TEMPORARILY_REJECTED) the next try waits ``spacing_s``. Which clock
    the times are on is the user's (see below)."""

    count: int
    spacing_s: float = 0.0
    timeout_s: float = 0.5


# commands: vehicle time, as MAVSDK (0.5 s ACK timeout); OFFBOARD is refused until PX4 has
# seen the setpoint stream for a while, hence the many tries
COMMAND_RETRY = Retry(10, spacing_s=0.2, timeout_s=0.5)
LANDING_RETRY = Retry(5, spacing_s=0.2, timeout_s=0.5)  # Hold and Land at the end
PARAM_RETRY = Retry(5, timeout_s=1.0)  # wall time
STREAM_RETRY = Retry(8, timeout_s=0.5)  # wall time; real time only (lockstep sets once)
LOCKSTEP_SETTLE_S = 5.0  # wall time for an answer the frozen vehicle gives at once
