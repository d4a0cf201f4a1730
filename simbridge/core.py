"""The simbridge vehicle, sans-IO: a PX4-like autopilot + truth physics driven by events.

Nothing here touches a socket or a clock. The adapter (``simbridge.endpoint`` / ``udp``) feeds it

* ``receive(link, msg)``  - one decoded MAVLink message that arrived on ``link``
  (``GCS`` or ``API``); processed at the current simulated time, time does not move;
* ``bad_frame(link, kind)`` - a datagram the codec could not turn into a message;
* ``advance_to(t_us)`` / ``advance(n_steps)`` - run the 1 kHz physics and the onboard
  software (controllers, commander, failsafes, land detector, streams) up to a time;
* ``lockstep_quantum()`` - the lockstep contract's step (see docs/simbridge.md);
* ``keepalive()`` - one of each enabled stream at the frozen time (lockstep idle);
* ``heartbeat()`` - a HEARTBEAT on both links now (a repeat of the last streamed one).

and each call returns ``Events``: the outgoing messages as a list ``[(link, pymavlink
message), ...]`` in order (the adapter only frames and sends them), plus ``events.happened``,
what happened that is not a message (``SetpointAccepted``: the proof of life the lockstep
rule steps on). Every message leaves from sysid/compid of the config; commands get exactly one
COMMAND_ACK, addressed to their sender, on the link they came from. Rejections are counted per
kind in ``rejections`` and reported by STATUSTEXT, rate-limited per kind
(``simbridge.autopilot.outbox``), or by the ACK's result for commands. A handler that raises on
some input it did not foresee is a bug, but it must not take the vehicle down: ``receive``
counts it as ``internal_error`` (the fuzz tests require that count to stay 0).

The autopilot itself is ``simbridge.autopilot``, split as PX4 is: commander (arming, mode
table, failsafe), navigator (takeoff, land, return), land_detector, receiver (setpoint
validation), flight_control / control / position_control (the cascade), streams, params,
outbox; they share the state records of ``simbridge.autopilot.state``. This module only wires
them: the event API, message dispatch and the 1 kHz step.

The stored mission, fence and rally lists: ``missions.items(mission_type)``
(``simbridge.autopilot.mission``, docs/missions.md).

Rejection kinds: see ``simbridge.autopilot.outbox``. (Why this module is ~440 lines: the
event API documented here, the two dispatch tables and the read-only views of the records that
the adapters and tests use; the behaviour itself lives in ``simbridge.autopilot``.)
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as M

from .autopilot import ftp, messages, receiver
from .autopilot.commander import CMDR_DIV, Commander
from .autopilot.flight_control import RATE_DIV, FlightControl
from .autopilot.geofence import Area
from .autopilot.geofence_monitor import GeofenceMonitor
from .autopilot.guided import GuidedCommands
from .autopilot.messages import BUILDERS, STREAM_IDS, STREAM_NAMES, Site, Snapshot
from .autopilot.mission import Missions
from .autopilot.mission.protocol import MESSAGE_TYPES as MISSION_MESSAGES
from .autopilot.mission_item import FENCE, RALLY, MissionItem
from .autopilot.outbox import (
    API,
    GCS,
    LINK_NAMES,
    LINKS,
    REFUSAL_TEXT_INTERVAL_US,
    REJECT_TEXT_INTERVAL_US,
    TEXT_BURST,
    Outbox,
)
from .autopilot.params import ParamServer, ParamTable, specs
from .autopilot.rally import RallyPoint, parse_rally
from .autopilot.receiver import Rejection, finite
from .autopilot.state import (
    ArmingState,
    CommanderState,
    ControlState,
    LandState,
    NavigatorState,
    OffboardState,
    Setpoint,
    VehicleState,
)
from .autopilot.streams import API_RATES_HZ, GCS_RATES_HZ, Streams
from .autopilot.thrust_record import ThrustRecord
from .model.quat import yaw_of
from .model.vehicle import VehicleParams
from .physics import Plant
from .protocol.px4 import Mode
from .sensors import Telemetry, TelemetryConfig

UNIX_EPOCH_2026_US = 1_767_225_600_000_000
INT32_MAX = 2**31 - 1
# the two state streams a lockstep quantum ends with unless switched off (before ODOMETRY)
LOCKSTEP_TWO_STREAMS = (
    (M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, messages.attitude_quaternion),
    (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, messages.local_position_ned),
)

__all__ = [
    "API",
    "API_RATES_HZ",
    "GCS",
    "GCS_RATES_HZ",
    "LINKS",
    "LINK_NAMES",
    "REFUSAL_TEXT_INTERVAL_US",
    "REJECT_TEXT_INTERVAL_US",
    "STREAM_IDS",
    "STREAM_NAMES",
    "TEXT_BURST",
    "CoreConfig",
    "Events",
    "Mode",
    "SetpointAccepted",
    "TelemetryConfig",
    "VehicleCore",
]


@dataclass(frozen=True)
class CoreConfig:
    vehicle: VehicleParams
    sysid: int = 1
    compid: int = 1
    home_lat_deg: float = 47.397742  # PX4 SITL default home (PX4_HOME_LAT/LON/ALT)
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    physics_dt_us: int = 1000
    lockstep_step_us: int = 10_000
    seed: int = 0
    telemetry: TelemetryConfig = field(default_factory=TelemetryConfig)
    unix_time_origin_us: int = UNIX_EPOCH_2026_US
    disturbance: object | None = None  # .update(t_s, x) -> (force_ned_N, torque_frd_Nm)
    # extra delay before the commander handles a command (on top of its 100 Hz cycle)
    command_latency_us: int = 0
    gps: bool = True  # False: no global position (indoor; --no-gps)


@dataclass(frozen=True)
class SetpointAccepted:
    """A valid offboard setpoint arrived (proof of life; in lockstep, a quantum to run)."""

    link: int
    kind: str  # "position" | "attitude" | "rates" | "actuator"
    time_us: int


class Events(list):
    """What one call caused: the list itself holds the outgoing ``(link, message)`` pairs in
    order; ``happened`` the events that are not messages."""

    def __init__(self, out=(), happened=()):
        super().__init__(out)
        self.happened: list = list(happened)

    def __iadd__(self, other):
        super().__iadd__(other)
        if isinstance(other, Events):
            self.happened += other.happened
        return self

    def __add__(self, other):
        out = Events(self, self.happened)
        out += other
        return out

    @property
    def setpoint_accepted(self) -> bool:
        return any(isinstance(e, SetpointAccepted) for e in self.happened)


class VehicleCore:
    """One simulated PX4 vehicle. See the module docstring for the event API."""

    def __init__(self, cfg: CoreConfig):
        self.cfg = cfg
        p = cfg.vehicle
        self.vehicle = p
        self.sysid, self.compid = cfg.sysid, cfg.compid
        self.params = ParamTable(
            specs(p.hover_thrust_normalized, cfg.sysid, dict(p.airframe_params))
        )
        self.dt_us = int(cfg.physics_dt_us)
        self.dt_s = self.dt_us * 1e-6
        self.plant = Plant(p, self.dt_s)
        self.thrust_record = ThrustRecord(p.k_f_N_s2, p.weight_N)
        # the state records the modules share
        self.vs = VehicleState()
        tel = cfg.telemetry
        self.telemetry = Telemetry(tel, self.dt_us, cfg.seed) if tel.enabled else None
        # with a telemetry latency the vehicle booted that long before the simulation: the
        # estimate's sample time (its messages' stamp) is then never before boot
        self.vs.time_us = 0 if self.telemetry is None else self.telemetry.latency_us
        self.arming = ArmingState()
        self.land = LandState()
        self.cmdr = CommanderState()
        self.off = OffboardState()
        self.nav = NavigatorState()
        self.ctl = ControlState(p.omega_min_rad_s)
        # the modules
        self.outbox = Outbox(self.vs)
        self.control = FlightControl(
            p,
            self.dt_s,
            self.vs,
            self.arming,
            self.land,
            self.cmdr,
            self.off,
            self.nav,
            self.ctl,
            self.params,
        )
        self.commander = Commander(
            self.vs,
            self.arming,
            self.land,
            self.cmdr,
            self.nav,
            self.off,
            self.params,
            self.outbox,
            self.control.reset,
            cfg.home_alt_m,
            cfg.command_latency_us,
            cfg.gps,
        )
        self.control.takeoff_complete = self.commander.takeoff_complete
        self.geofence = GeofenceMonitor(
            self.vs,
            self.arming,
            self.land,
            self.cmdr,
            self.params,
            self.outbox,
            lambda mode: self.commander.enter_mode(mode, user=False, announce=False),
            self.commander.terminate,
            self.commander.mode_can_run,
            cfg.home_lat_deg,
            cfg.home_lon_deg,
            cfg.gps,
        )
        self.commander.geofence_failure = self.geofence.arming_failure
        self.param_server = ParamServer(self.params, self.outbox, self._on_param_set)
        site = Site(
            cfg.sysid,
            cfg.home_lat_deg,
            cfg.home_lon_deg,
            cfg.home_alt_m,
            cfg.unix_time_origin_us,
            p.gravity_m_s2,
        )
        self.snapshot = Snapshot(
            site,
            self.vs,
            self.arming,
            self.land,
            self.cmdr,
            self.nav,
            self.ctl,
            self.commander.battery_low,
            lambda: not self.commander.preflight_failures(),
            self.vs.x,
        )
        self.snapshot.meas_age_us = 0 if self.telemetry is None else self.telemetry.latency_us
        # mission, fence and rally lists, their protocol and AUTO_MISSION (docs/missions.md)
        self.missions = Missions(
            site,
            cfg.compid,
            self.vs,
            self.land,
            self.arming,
            self.cmdr,
            self.params,
            self.outbox,
            lambda: self.commander.enter_mode(Mode.AUTO_RTL, user=False),
            self.nav,
        )
        self.nav.mission = self.missions.executor
        self.commander.mission_valid = self.missions.valid
        self.commander.mission_set_current = self.missions.set_current
        self.missions.store.on_replace = self._on_list_replaced
        self.streams = Streams(self.vs, self.dt_us, self.outbox, self.snapshot, self._measured)
        # bookkeeping
        self.rx_counts: Counter = Counter()
        self.link_heard = [False, False]  # has anyone sent us a valid message on this link
        self._happened: list = []
        # message type -> (handler, addressed: check target_system/component first)
        self._handlers = {
            "COMMAND_LONG": (self._on_command_long, True),
            "COMMAND_INT": (self._on_command_int, True),
            "SET_MODE": (self._on_set_mode, False),
            "SET_ATTITUDE_TARGET": (self._on_set_attitude_target, True),
            "SET_POSITION_TARGET_LOCAL_NED": (self._on_set_position_target_local_ned, True),
            "SET_ACTUATOR_CONTROL_TARGET": (self._on_set_actuator_control_target, True),
            "PARAM_REQUEST_LIST": (self.param_server.request_list, True),
            "PARAM_REQUEST_READ": (self.param_server.request_read, True),
            "PARAM_SET": (self.param_server.set, True),
            "TIMESYNC": (self._on_timesync, False),
            "SET_POSITION_TARGET_GLOBAL_INT": (self._on_set_position_target_global_int, True),
            "FILE_TRANSFER_PROTOCOL": (self._on_file_transfer_protocol, True),
            "HEARTBEAT": (lambda link, msg: None, False),
        }
        # MISSION_* (the mission manager checks the target as PX4: our compid, 190 or 0)
        self._handlers.update({t: (self.missions.receive, False) for t in MISSION_MESSAGES})
        c, st = self.commander, self.streams
        # handled by the commander in its cycle (PX4: vehicle_command -> Commander); the rest
        # by the mavlink module at receipt (mavlink_receiver.cpp handle_message_command_*)
        self._commander_commands = {
            M.MAV_CMD_COMPONENT_ARM_DISARM,
            M.MAV_CMD_DO_SET_MODE,
            M.MAV_CMD_NAV_TAKEOFF,
            M.MAV_CMD_NAV_LAND,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
            M.MAV_CMD_MISSION_START,
            M.MAV_CMD_DO_REPOSITION,  # Commander::handle_command (mode), then the navigator
            M.MAV_CMD_DO_ORBIT,
            M.MAV_CMD_DO_CHANGE_SPEED,  # the navigator's, in its cycle
        }
        self.guided = GuidedCommands(
            self.vs,
            self.arming,
            self.nav,
            self.params,
            self.outbox,
            site,
            cfg.gps,
            self.commander.request_mode,
        )
        g = self.guided
        self._next_rate_step = 0  # the rate loop's next physics step
        self._last_rate_step: int | None = None
        self._commands = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: c.cmd_arm_disarm,
            M.MAV_CMD_DO_SET_MODE: c.cmd_do_set_mode,
            M.MAV_CMD_NAV_TAKEOFF: c.cmd_takeoff,
            M.MAV_CMD_NAV_LAND: c.cmd_land,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: c.cmd_rtl,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: st.cmd_set_message_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: st.cmd_get_message_interval,
            M.MAV_CMD_REQUEST_MESSAGE: st.cmd_request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: st.cmd_request_autopilot_capabilities,
            M.MAV_CMD_GET_HOME_POSITION: st.cmd_get_home_position,
            M.MAV_CMD_MISSION_START: c.cmd_mission_start,
            M.MAV_CMD_DO_SET_MISSION_CURRENT: self.missions.cmd_set_mission_current,
            M.MAV_CMD_REQUEST_PROTOCOL_VERSION: st.cmd_request_protocol_version,
            M.MAV_CMD_DO_REPOSITION: g.cmd_reposition,
            M.MAV_CMD_DO_ORBIT: g.cmd_orbit,
            M.MAV_CMD_DO_CHANGE_SPEED: g.cmd_change_speed,
        }

    # ==================================================================================
    # event API
    # ==================================================================================
    def receive(self, link: int, msg) -> Events:
        """Process one decoded message at the current simulated time."""
        self.link_heard[link] = True
        mtype = msg.get_type()
        self.rx_counts[mtype] += 1
        entry = self._handlers.get(mtype)
        if entry is not None:
            handler, addressed = entry
            try:
                if addressed:
                    wrong = receiver.for_me(msg, self.sysid, self.compid)
                    if wrong is not None:
                        self._reject(wrong)
                        return self._drain()
                handler(link, msg)
            except Exception as e:  # noqa: BLE001 - a bug, but never a vehicle down for it
                why = f"internal error on {mtype}: {type(e).__name__}"
                self.outbox.reject("internal_error", why)
        else:
            self.rx_counts["unhandled"] += 1
        return self._drain()

    def bad_frame(self, link: int, kind: str) -> Events:
        """A datagram (part) the codec rejected: garbage, bad_crc, unknown_id, truncated..."""
        self.outbox.reject(kind, f"ignored {kind.replace('_', ' ')} frame")
        return self._drain()

    def advance(self, n_steps: int) -> Events:
        for _ in range(int(n_steps)):
            self._step()
        return self._drain()

    def advance_to(self, t_us: int) -> Events:
        while self.vs.time_us + self.dt_us <= t_us:
            self._step()
        return self._drain()

    def announce_lockstep(self, on: bool) -> None:
        """Say in AUTOPILOT_VERSION (simbridge's extension record) whether time moves one
        quantum per setpoint: the endpoint that holds the lockstep rule calls it, so that a
        client that connects to a lockstep vehicle can tell (``messages.extension_record``)."""
        self.snapshot.lockstep_step_us = self.cfg.lockstep_step_us if on else 0

    def lockstep_quantum(self) -> Events:
        """Advance one lockstep quantum, then send the state on the API link, stamped with the
        end of the quantum, after whatever streams were due: ATTITUDE_QUATERNION and
        LOCAL_POSITION_NED unless the client switched their streams off on that link (a
        client that reads ODOMETRY needs one message a quantum, not three), then ODOMETRY
        (last: it closes the quantum's state)."""
        n = max(1, self.cfg.lockstep_step_us // self.dt_us)
        # the quantum's setpoint acts from its first step, whatever the quantum's length: the
        # rate loop runs now if it is not due (PX4 runs it on every gyro sample, in lockstep
        # the first one after the setpoint); with even quanta it is due anyway
        self._next_rate_step = min(self._next_rate_step, self.vs.steps)
        for _ in range(n):
            self._step()
        snap = self._measured()
        api = self.streams.streams[API]
        for mid, build in LOCKSTEP_TWO_STREAMS:
            st = api.get(mid)
            if st is None or st[0] > 0:
                self.outbox.emit(API, build(snap))
        self.outbox.emit(API, messages.odometry(snap))
        return self._drain()

    def keepalive(self) -> Events:
        """One of each enabled stream on each link at the frozen time (lockstep idle)."""
        self.streams.all_enabled()
        return self._drain()

    def heartbeat(self) -> Events:
        """A HEARTBEAT on both links now (the lockstep wall-clock keepalive): the last one the
        1 Hz stream sent, so that news (mode, arming) comes only with vehicle time."""
        for link in LINKS:
            self.outbox.emit(link, self.streams.heartbeat(link))
        return self._drain()

    def build(self, name: str):
        """The stream message ``name`` ("ATTITUDE", ...) as it would be sent now."""
        return BUILDERS[STREAM_IDS[name]](self._measured())

    def status(self) -> dict:
        return {
            "time_s": self.time_s,
            "mode": self.mode.label,
            "armed": self.armed,
            "failsafe": self.failsafe.reason if self.failsafe else None,
            "landed": self.landed,
            "pos_ned_m": tuple(float(v) for v in self.x[0:3]),
            "rejections": dict(self.rejections),
            "texts_suppressed": dict(self.texts_suppressed),
            "thrust_in_air": self.thrust_record.summary(),
        }

    # read-only views of the records, for adapters and tests
    time_us = property(lambda self: self.vs.time_us)
    time_s = property(lambda self: self.vs.time_us * 1e-6)
    steps = property(lambda self: self.vs.steps)
    x = property(lambda self: self.vs.x)
    battery = property(lambda self: self.vs.battery)
    armed = property(lambda self: self.arming.armed)
    landed = property(lambda self: self.land.landed)
    mode = property(lambda self: self.cmdr.mode)
    failsafe = property(lambda self: self.cmdr.failsafe)
    offboard_sp = property(lambda self: self.off.sp)
    last_sp_us = property(lambda self: self.off.last_sp_us)
    omega_cmd = property(lambda self: self.ctl.omega_cmd)
    motor_u = property(lambda self: self.ctl.motor_u)
    q_sp = property(lambda self: self.ctl.q_sp)
    rates_sp = property(lambda self: self.ctl.rates_sp)
    thrust_sp = property(lambda self: self.ctl.thrust_sp)
    curve = property(lambda self: self.control.curve)
    rejections = property(lambda self: self.outbox.rejections)
    texts_suppressed = property(lambda self: self.outbox.texts_suppressed)

    def offboard_alive(self) -> bool:
        return self.commander.offboard_alive()

    def preflight_failures(self) -> list[str]:
        return self.commander.preflight_failures()

    def request_mode(self, mode: Mode | None) -> int:
        return self.commander.request_mode(mode)

    def system_status(self) -> int:
        return messages.system_status(self.snapshot)

    def set_fence(self, items: Sequence[MissionItem]) -> tuple[Area, ...]:
        """The FENCE list's items (MAV_MISSION_TYPE_FENCE) as the geofence: called with the
        mission store's ``items(FENCE)`` after each upload or clear; returns the areas kept."""
        return self.geofence.set_fence(items)

    def _on_list_replaced(self, mission_type: int) -> None:
        """A FENCE or RALLY upload or clear reaches the geofence or Return at once."""
        if mission_type == FENCE:
            self.set_fence(self.missions.items(FENCE))
        elif mission_type == RALLY:
            self.set_rally(self.missions.items(RALLY))

    def set_rally(self, items: Sequence[MissionItem]) -> tuple[RallyPoint, ...]:
        """The RALLY list's items (MAV_MISSION_TYPE_RALLY) as Return's rally points: called
        with the mission store's ``items(RALLY)`` after each upload or clear."""
        c = self.cfg
        points, skipped = parse_rally(items, c.home_lat_deg, c.home_lon_deg, c.home_alt_m)
        for text in skipped:
            self.outbox.text(M.MAV_SEVERITY_WARNING, text)
        self.nav.rally = points
        return points

    # ==================================================================================
    # outgoing helpers
    # ==================================================================================
    def _drain(self) -> Events:
        ev = Events(self.outbox.drain(), self._happened)
        self._happened = []
        return ev

    def _reject(self, r: Rejection) -> None:
        self.outbox.reject(r.kind, r.text)

    def _measured(self) -> Snapshot:
        """The snapshot with the state telemetry reports: truth, or delayed + noisy truth."""
        snap = self.snapshot
        tel = self.telemetry
        snap.meas = self.vs.x if tel is None else tel.measure(self.vs.x)
        if tel is not None:
            snap.reset_counter = tel.reset_counter
        return snap

    # ==================================================================================
    # commands
    # ==================================================================================
    # p: param1..7 as PX4's vehicle_command (COMMAND_INT's x/y in degrees, as
    # mavlink_receiver.cpp divides them by 1e7), then the frame (COMMAND_LONG: GLOBAL, AMSL)
    def _on_command_long(self, link, msg) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        self._command(link, msg, msg.command, p + [M.MAV_FRAME_GLOBAL])

    def _on_command_int(self, link, msg) -> None:
        lat = math.nan if msg.x == INT32_MAX else msg.x * 1e-7  # INT32_MAX: not given
        lon = math.nan if msg.y == INT32_MAX else msg.y * 1e-7
        p = [msg.param1, msg.param2, msg.param3, msg.param4, lat, lon, msg.z]
        self._command(link, msg, msg.command, p + [msg.frame])

    def _command(self, link, msg, command: int, p: list) -> None:
        handler = self._commands.get(command)
        followups: list = []
        if handler is None:
            self.outbox.rejections["unsupported_command"] += 1
            self._ack(link, msg, command, M.MAV_RESULT_UNSUPPORTED)
            return
        if command in self._commander_commands:  # ACKed when handled, in commander's cycle
            self.commander.submit(
                lambda: handler(link, p, followups),
                lambda result: self._ack(link, msg, command, result),
            )
            return
        self._ack(link, msg, command, handler(link, p, followups))
        for m in followups:
            self.outbox.emit(link, m)

    def _ack(self, link, msg, command: int, result: int) -> None:
        self.outbox.emit(
            link,
            M.MAVLink_command_ack_message(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
        )

    def _on_set_mode(self, link, msg) -> None:
        if msg.target_system not in (0, self.sysid):
            self.outbox.reject("wrong_target", f"ignored SET_MODE for {msg.target_system}")
            return
        self.commander.submit(
            lambda: self.commander.set_mode_message(msg),
            lambda result: self._ack(link, msg, M.MAV_CMD_DO_SET_MODE, result),
        )

    # ==================================================================================
    # offboard setpoints, params, timesync
    # ==================================================================================
    def _setpoint(self, link: int, result: Setpoint | Rejection) -> None:
        if isinstance(result, Rejection):
            self._reject(result)
            return
        prev = self.off.sp
        if prev is None or prev.kind != result.kind:
            self.nav.yaw_hold = yaw_of(tuple(self.vs.x[6:10]))
        self.off.sp = result
        self.off.last_sp_us = self.vs.time_us
        self._happened.append(SetpointAccepted(link, result.kind, self.vs.time_us))

    def _on_set_attitude_target(self, link, msg) -> None:
        self._setpoint(link, receiver.attitude_target(msg))

    def _on_set_position_target_local_ned(self, link, msg) -> None:
        self._setpoint(link, receiver.position_target_local_ned(msg, self.vs.x))

    def _on_set_position_target_global_int(self, link, msg) -> None:
        site = self.snapshot.site
        self._setpoint(
            link,
            receiver.position_target_global_int(
                msg,
                lambda lat, lon, alt: messages.ned_of(site, lat, lon, alt),
                self.vs.home_ned[2],
            ),
        )

    def _on_file_transfer_protocol(self, link, msg) -> None:
        """MAVLink FTP: an empty file system's answers (``autopilot.ftp``)."""
        if msg.target_network != 0:
            return
        payload = ftp.reply(msg.payload)
        if payload is not None:
            self.outbox.emit(
                link,
                M.MAVLink_file_transfer_protocol_message(
                    0, msg.get_srcSystem(), msg.get_srcComponent(), list(payload)
                ),
            )

    def _on_set_actuator_control_target(self, link, msg) -> None:
        self._setpoint(link, receiver.actuator_control_target(msg))

    def _on_param_set(self, name: str) -> None:
        if name == "THR_MDL_FAC":
            self.control.apply_thrust_curve()

    def _on_timesync(self, link, msg) -> None:
        if msg.tc1 == 0:  # a request: answer with our (simulated) clock, echo ts1
            self.outbox.emit(link, M.MAVLink_timesync_message(self.vs.time_us * 1000, msg.ts1))

    # ==================================================================================
    # the 1 kHz step
    # ==================================================================================
    def _thrust_source(self) -> str:
        """Who commanded this step's thrust (``ThrustRecord``): the client, or a mode."""
        if self.cmdr.mode is Mode.OFFBOARD and self.commander.offboard_alive():
            return "offboard"
        return self.cmdr.mode.label if self.armed else "disarmed"

    def _step(self) -> None:
        vs = self.vs
        k = vs.steps
        if k >= self._next_rate_step:
            last = self._last_rate_step
            self.control.tick(RATE_DIV if last is None else min(RATE_DIV, k - last))
            self._last_rate_step = k
            self._next_rate_step = k + RATE_DIV
        x = vs.x
        omega_cmd = self.ctl.omega_cmd
        d = self.cfg.disturbance
        if d is not None:
            f, tau = d.update(vs.time_us * 1e-6, x)
            f = [float(v) for v in f]
            tau = [float(v) for v in tau]
            if not finite(*f, *tau):
                self.outbox.rejections["disturbance_nan"] += 1
                f, tau = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
            xn = self.plant.step(x, omega_cmd, f, tau)
        else:
            xn = self.plant.step(x, omega_cmd)
        n = xn.tolist()  # the numbers read below, as floats (numpy's scalars cost more)
        if not math.isfinite(sum(n)):  # never let a NaN into the state
            self.outbox.rejections["physics_nan"] += 1
            xn = x.copy()
            xn[13:17] = 0.0
            n = xn.tolist()
        vs.x = xn
        vs.time_us += self.dt_us
        vs.steps = k + 1
        pv = vs.prev_vel
        v = (n[3], n[4], n[5])
        inv = 1.0 / self.dt_s
        vs.acc_ned = ((v[0] - pv[0]) * inv, (v[1] - pv[1]) * inv, (v[2] - pv[2]) * inv)
        vs.prev_vel = v
        self.thrust_record.sample(vs.time_us, n[2], omega_cmd, self._thrust_source)
        if self.cmdr.mode is Mode.OFFBOARD and not self.commander.offboard_alive():
            self.commander.offboard_lost()
        if vs.steps % CMDR_DIV == 0:
            self.commander.cycle(self.dt_s)
            self.missions.tick()
        if vs.time_us >= self.geofence.next_us:
            self.geofence.run()
        if self.telemetry is not None:
            self.telemetry.sample(vs.x)
        if vs.time_us >= self.streams.next_due:
            self.streams.run(self.link_heard[GCS])
