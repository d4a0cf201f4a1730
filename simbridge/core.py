"""The simbridge vehicle, sans-IO: a PX4-like autopilot + truth physics driven by events.

Nothing here touches a socket or a clock. The adapter (``simbridge.udp``) feeds it

* ``receive(link, msg)``  - one decoded MAVLink message that arrived on ``link``
  (``GCS`` or ``API``); processed at the current simulated time, time does not move;
* ``bad_frame(link, kind)`` - a datagram the codec could not turn into a message;
* ``advance_to(t_us)`` / ``advance(n_steps)`` - run the 1 kHz physics and the onboard
  software (controllers, commander, failsafes, land detector, streams) up to a time;
* ``lockstep_quantum()`` - the lockstep contract's step (see docs/simbridge.md);
* ``keepalive()`` - one of each enabled stream at the frozen time (lockstep idle).

and each call returns the outgoing messages as ``[(link, pymavlink message), ...]`` in
order; the adapter only frames and sends them. Every message arrives from sysid/compid of
the config; commands get exactly one COMMAND_ACK, addressed to their sender, on the link
they came from. Rejections are counted per kind in ``rejections`` and reported by STATUSTEXT,
rate-limited per kind (see ``_reject``), or by the ACK's result for commands. A handler that
raises on some input it did not foresee is a bug, but it must not take the vehicle down:
``receive`` counts it as ``internal_error`` (the fuzz tests require that count to stay 0).

Rejection kinds (``rejections``; the codec's frame kinds come in through ``bad_frame``):

====================== ================================================================
garbage, bad_crc,      datagrams the codec could not turn into a message (``codec``)
truncated, unknown_id,
malformed
unsigned,              with a signing key (``simbridge.protocol.signing``): a frame without a
bad_signature,         signature, with a wrong one, with a timestamp not above its stream's
replay, old_timestamp  last, or a new stream more than a minute old; the codec drops these
                       before the core, so they never act (HEARTBEAT included)
wrong_target           a command / setpoint / param message for another system/component
nan_setpoint           a setpoint with a non-finite field it uses
out_of_range           a setpoint beyond the plausibility bounds (``MAX_*``)
non_unit_quaternion    an attitude setpoint whose quaternion norm is not 1
empty_setpoint         a setpoint that ignores every field of an axis
unsupported_frame,     a setpoint this vehicle cannot follow (frames, force, groups)
unsupported_setpoint
bad_command_param      a command parameter that is non-finite or out of its domain
unsupported_command    a command this vehicle does not know (ACK UNSUPPORTED, no text)
unknown_mode           a mode request naming no PX4 mode
unknown_param,         PARAM_* for a name/index that does not exist, or a refused value
param_rejected
arming_denied,         user requests refused by PX4's rules (text on every request, as PX4,
disarming_denied,      but at most ``TEXT_BURST`` per kind and then one per second)
mode_rejected
internal_error         a handler raised (never expected)
====================== ================================================================

PX4 behaviour copied here is cited inline (file names relative to PX4-Autopilot).
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from .protocol.codec import thrust_body_of
from .protocol.px4 import Mode, float_bits_from_int, int_from_float_bits
from .onboard import NAN, Cascade, Limits, PositionSetpoint, yaw_of
from .params import INT32, ParamTable, specs
from .physics import Plant, State
from .model.thrust_curve import ThrustCurve
from .model.vehicle import VehicleParams

M = mavlink
GCS, API = 0, 1
LINKS = (GCS, API)
LINK_NAMES = ("gcs", "api")

# controller / commander rates as divisors of the 1 kHz physics
RATE_DIV, ATT_DIV, POS_DIV, CMDR_DIV = 2, 4, 20, 10  # 500 Hz, 250 Hz, 50 Hz, 100 Hz

EARTH_R_M = 6378137.0
UNIX_EPOCH_2026_US = 1_767_225_600_000_000


HOLD_LIKE = (Mode.AUTO_LOITER, Mode.POSCTL, Mode.ALTCTL)
NEEDS_RC = (Mode.MANUAL, Mode.STABILIZED, Mode.ACRO)
AUTO_MODES = (Mode.AUTO_TAKEOFF, Mode.AUTO_LOITER, Mode.AUTO_MISSION, Mode.AUTO_RTL, Mode.AUTO_LAND)

# MAV_SYS_STATUS_SENSOR bits PX4 SITL reports present/enabled/healthy
SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
)
PREARM = M.MAV_SYS_STATUS_PREARM_CHECK

CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # "1.15.0 official", PX4 encoding

# Default stream rates (Hz) per link: PX4 mavlink_main.cpp, onboard mode for the API link,
# normal mode for the GCS link with the SITL overrides of init.d-posix/px4-rc.mavlink.
# GPS_RAW_INT is "unlimited" in onboard mode: we publish at the simulated GPS rate, 10 Hz.
API_RATES_HZ = {
    "HEARTBEAT": 1.0,
    "TIMESYNC": 10.0,
    "HIGHRES_IMU": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ATTITUDE": 100.0,
    "ALTITUDE": 10.0,
    "ODOMETRY": 30.0,
    "ATTITUDE_QUATERNION": 50.0,
    "ATTITUDE_TARGET": 10.0,
    "BATTERY_STATUS": 0.5,
    "ESTIMATOR_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 5.0,
    "GLOBAL_POSITION_INT": 50.0,
    "GPS_RAW_INT": 10.0,
    "HOME_POSITION": 0.5,
    "POSITION_TARGET_LOCAL_NED": 10.0,
    "SERVO_OUTPUT_RAW": 10.0,
    "SYS_STATUS": 5.0,
    "SYSTEM_TIME": 1.0,
    "VFR_HUD": 10.0,
}
GCS_RATES_HZ = {
    "HEARTBEAT": 1.0,
    "ALTITUDE": 1.0,
    "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 50.0,
    "ATTITUDE_TARGET": 50.0,
    "BATTERY_STATUS": 0.5,
    "ESTIMATOR_STATUS": 0.5,
    "EXTENDED_SYS_STATE": 1.0,
    "GLOBAL_POSITION_INT": 50.0,
    "GPS_RAW_INT": 1.0,
    "HOME_POSITION": 0.5,
    "LOCAL_POSITION_NED": 50.0,
    "POSITION_TARGET_LOCAL_NED": 50.0,
    "SERVO_OUTPUT_RAW": 50.0,
    "SYS_STATUS": 1.0,
    "VFR_HUD": 4.0,
}
STREAM_IDS = {
    "HEARTBEAT": M.MAVLINK_MSG_ID_HEARTBEAT,
    "SYS_STATUS": M.MAVLINK_MSG_ID_SYS_STATUS,
    "SYSTEM_TIME": M.MAVLINK_MSG_ID_SYSTEM_TIME,
    "GPS_RAW_INT": M.MAVLINK_MSG_ID_GPS_RAW_INT,
    "ATTITUDE": M.MAVLINK_MSG_ID_ATTITUDE,
    "ATTITUDE_QUATERNION": M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "LOCAL_POSITION_NED": M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "SERVO_OUTPUT_RAW": M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    "VFR_HUD": M.MAVLINK_MSG_ID_VFR_HUD,
    "ATTITUDE_TARGET": M.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    "POSITION_TARGET_LOCAL_NED": M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    "HIGHRES_IMU": M.MAVLINK_MSG_ID_HIGHRES_IMU,
    "TIMESYNC": M.MAVLINK_MSG_ID_TIMESYNC,
    "ALTITUDE": M.MAVLINK_MSG_ID_ALTITUDE,
    "ODOMETRY": M.MAVLINK_MSG_ID_ODOMETRY,
    "BATTERY_STATUS": M.MAVLINK_MSG_ID_BATTERY_STATUS,
    "ESTIMATOR_STATUS": M.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
    "EXTENDED_SYS_STATE": M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "HOME_POSITION": M.MAVLINK_MSG_ID_HOME_POSITION,
}
STREAM_NAMES = {v: k for k, v in STREAM_IDS.items()}

# Setpoint plausibility bounds: beyond these a field is "out of range" and rejected.
MAX_POS_M = 1.0e4
MAX_VEL_M_S = 100.0
MAX_ACC_M_S2 = 100.0
MAX_RATE_RAD_S = 50.0
QUAT_NORM_TOL = 1e-2  # float32 rounding of a unit quaternion is ~1e-7; 1 % is "not unit"
MAX_INTERVAL_US = 2**31 - 1  # MESSAGE_INTERVAL.interval_us is int32

# STATUSTEXT for rejections, per kind, in simulated time: a flood of bad input gives the
# operator one line per kind per interval (with the count since the last line), not a
# line per datagram. User-request refusals (arming, modes) allow a short burst first.
REJECT_TEXT_INTERVAL_US = 5_000_000
TEXT_BURST = 5
REFUSAL_TEXT_INTERVAL_US = 1_000_000


@dataclass(frozen=True)
class TelemetryConfig:
    """Optional measurement imperfections (off by default); noise is Gaussian, 1 sigma."""

    pos_noise_m: float = 0.0
    vel_noise_m_s: float = 0.0
    att_noise_rad: float = 0.0
    gyro_noise_rad_s: float = 0.0
    latency_ms: int = 0

    @property
    def enabled(self) -> bool:
        return bool(
            self.pos_noise_m or self.vel_noise_m_s or self.att_noise_rad or self.gyro_noise_rad_s or self.latency_ms
        )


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


@dataclass
class Setpoint:
    """The latest valid offboard setpoint, already converted to local NED."""

    kind: str  # "position" | "attitude" | "rates" | "actuator"
    pos: PositionSetpoint | None = None
    q: tuple | None = None
    rates: tuple = (0.0, 0.0, 0.0)
    thrust: float = 0.0
    motors: tuple = ()
    type_mask: int = 0

    def wants_up(self, z: float) -> bool:
        """A position-type setpoint that asks a landed vehicle to climb (PX4 takeoff logic)."""
        p = self.pos
        if p is None:
            return False
        pz, vz, az = p.pos_ned_m[2], p.vel_ned_m_s[2], p.acc_ned_m_s2[2]
        return (pz == pz and pz < z - 0.1) or (vz == vz and vz < -0.1) or (az == az and az < -0.5)


@dataclass
class Failsafe:
    reason: str
    since_us: int
    action: Mode
    stage: str = "hold"  # "hold" for COM_FAIL_ACT_T, then "action"


def _finite(*vals) -> bool:
    for v in vals:
        if not math.isfinite(v):
            return False
    return True


def _text_bytes(s: str) -> bytes:
    return s.encode("ascii", "replace")


class VehicleCore:
    """One simulated PX4 vehicle. See the module docstring for the event API."""

    def __init__(self, cfg: CoreConfig):
        self.cfg = cfg
        p = cfg.vehicle
        self.vehicle = p
        self.sysid, self.compid = cfg.sysid, cfg.compid
        self.params = ParamTable(specs(p.hover_thrust_normalized, cfg.sysid))
        self.dt_us = int(cfg.physics_dt_us)
        self.dt_s = self.dt_us * 1e-6
        self.plant = Plant(p, self.dt_s)
        self.cascade = Cascade(p)
        self._apply_thrust_curve()
        self.x = State.make()
        self.time_us = 0
        self.steps = 0
        # commander state
        self.armed = False
        self.mode = Mode.AUTO_LOITER  # PX4 SITL without RC boots in Hold
        self.failsafe: Failsafe | None = None
        self.landed = True
        self.has_taken_off = False
        self.armed_at_us = 0
        self.landed_at_us = 0
        self._ground_since_us: int | None = -(10**12)  # on the ground since boot
        self.battery = 1.0
        self.home_ned = (0.0, 0.0, 0.0)
        # offboard
        self.offboard_sp: Setpoint | None = None
        self.last_sp_us: int | None = None
        self.last_setpoint_accepted = False
        # control state
        self._src = "off"
        self._hold = (0.0, 0.0, 0.0, 0.0)  # x, y, z, yaw
        self._target_z = 0.0
        self._rtl_phase = "climb"
        self._yaw_hold = 0.0
        self.omega_cmd = [p.omega_min_rad_s] * 4
        self.motor_u = [0.0] * 4
        self.q_sp = (1.0, 0.0, 0.0, 0.0)
        self.rates_sp = (0.0, 0.0, 0.0)
        self.thrust_sp = 0.0
        self._yawrate_ff = 0.0
        self.pos_target = PositionSetpoint()
        self._idle_speed = ThrustCurve.for_vehicle(p).speed_for_fraction(0.05 * p.hover_thrust_normalized)
        self._prev_vel = (0.0, 0.0, 0.0)
        self.acc_ned = (0.0, 0.0, 0.0)
        # bookkeeping
        self.rx_counts: Counter = Counter()
        self.rejections: Counter = Counter()
        self.texts_suppressed: Counter = Counter()  # rejection STATUSTEXTs held back, per kind
        self._reported: set[str] = set()  # kinds reported at least once
        self._text_at_us: dict[str, int] = {}  # kind -> time of its last STATUSTEXT
        self._text_tokens: dict[str, float] = {}  # kind -> refusal texts left in the burst
        self._statustext_id = 0
        self._out: list = []
        # telemetry imperfections
        self._rng = np.random.default_rng(cfg.seed)
        tel = cfg.telemetry
        self._tel = tel if tel.enabled else None
        self._delay: deque | None = deque(maxlen=max(1, tel.latency_ms * 1000 // self.dt_us) + 1) if self._tel else None
        self._noise = np.zeros(12)
        self._meas = self.x
        # streams: per link, msg id -> [interval_us, next_due_us]
        self.streams: list[dict[int, list[int]]] = [{}, {}]
        self.link_heard = [False, False]  # has anyone sent us a valid message on this link
        self._defaults = ({STREAM_IDS[k]: v for k, v in GCS_RATES_HZ.items()}, {STREAM_IDS[k]: v for k, v in API_RATES_HZ.items()})
        for link in LINKS:
            for mid, hz in self._defaults[link].items():
                self.streams[link][mid] = [int(round(1e6 / hz)), 0]
        self._next_due = 0
        self._builders = {mid: getattr(self, "_msg_" + name.lower()) for name, mid in STREAM_IDS.items()}
        self._handlers = {
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target_local_ned,
            "SET_ACTUATOR_CONTROL_TARGET": self._on_set_actuator_control_target,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "TIMESYNC": self._on_timesync,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "HEARTBEAT": lambda link, msg: None,
        }
        self._commands = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            M.MAV_CMD_DO_SET_MODE: self._cmd_do_set_mode,
            M.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            M.MAV_CMD_NAV_LAND: self._cmd_land,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_autopilot_capabilities,
            M.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home_position,
        }

    # ==================================================================================
    # event API
    # ==================================================================================
    def receive(self, link: int, msg) -> list:
        """Process one decoded message at the current simulated time."""
        self.last_setpoint_accepted = False
        self.link_heard[link] = True
        mtype = msg.get_type()
        self.rx_counts[mtype] += 1
        h = self._handlers.get(mtype)
        if h is not None:
            try:
                h(link, msg)
            except Exception as e:  # noqa: BLE001 - a bug, but never a vehicle down for it
                self._reject("internal_error", f"internal error on {mtype}: {type(e).__name__}")
        else:
            self.rx_counts["unhandled"] += 1
        return self._drain()

    def bad_frame(self, link: int, kind: str) -> list:
        """A datagram (part) the codec rejected: garbage, bad_crc, unknown_id, truncated..."""
        self._reject(kind, f"ignored {kind.replace('_', ' ')} frame")
        return self._drain()

    def advance(self, n_steps: int) -> list:
        for _ in range(int(n_steps)):
            self._step()
        return self._drain()

    def advance_to(self, t_us: int) -> list:
        while self.time_us + self.dt_us <= t_us:
            self._step()
        return self._drain()

    def lockstep_quantum(self) -> list:
        """Advance one lockstep quantum, then send ATTITUDE_QUATERNION and LOCAL_POSITION_NED
        (time_boot_ms = end of quantum) on the API link, after whatever streams were due."""
        n = max(1, self.cfg.lockstep_step_us // self.dt_us)
        for _ in range(n):
            self._step()
        self._refresh_meas()
        self._emit(API, self._msg_attitude_quaternion())
        self._emit(API, self._msg_local_position_ned())
        return self._drain()

    def keepalive(self) -> list:
        """One of each enabled stream on each link at the frozen time (lockstep idle)."""
        self._refresh_meas()
        for link in LINKS:
            for mid, st in self.streams[link].items():
                if st[0] > 0:
                    self._emit(link, self._builders[mid]())
        return self._drain()

    def heartbeat(self) -> list:
        """A HEARTBEAT on both links now (state changes; lockstep wall-clock keepalive)."""
        self._heartbeat_now()
        return self._drain()

    @property
    def time_s(self) -> float:
        return self.time_us * 1e-6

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
        }

    # ==================================================================================
    # outgoing helpers
    # ==================================================================================
    def _drain(self) -> list:
        out, self._out = self._out, []
        return out

    def _emit(self, link: int, msg) -> None:
        self._out.append((link, msg))

    def _emit_all(self, msg) -> None:
        for link in LINKS:
            self._out.append((link, msg))

    def _text(self, severity: int, text: str) -> None:
        """STATUSTEXT to both links, chunked at 50 characters as PX4 does."""
        self._statustext_id = (self._statustext_id + 1) % 65536 or 1
        data = _text_bytes(text)
        chunks = [data[i : i + 50] for i in range(0, len(data), 50)] or [b""]
        for seq, chunk in enumerate(chunks):
            msg_id = self._statustext_id if len(chunks) > 1 else 0
            self._emit_all(M.MAVLink_statustext_message(severity, chunk, msg_id, seq))

    def _reject(self, kind: str, text: str) -> None:
        """Count a rejection; STATUSTEXT for the first of each kind, then at most one per
        ``REJECT_TEXT_INTERVAL_US`` of simulated time, saying how many were held back."""
        self.rejections[kind] += 1
        last = self._text_at_us.get(kind)
        if last is not None and self.time_us - last < REJECT_TEXT_INTERVAL_US:
            self.texts_suppressed[kind] += 1
            return
        held = self.texts_suppressed.pop(kind, 0)
        self._text_at_us[kind] = self.time_us
        self._reported.add(kind)
        self._text(M.MAV_SEVERITY_WARNING, f"{text} (+{held} more)" if held else text)

    def _refuse(self, kind: str, severity: int, text: str) -> None:
        """Count a refused user request and say why, as PX4 does for each one, but no more
        than ``TEXT_BURST`` at once per kind, then one per ``REFUSAL_TEXT_INTERVAL_US``."""
        self.rejections[kind] += 1
        now = self.time_us
        last = self._text_at_us.get(kind, now)
        tokens = min(float(TEXT_BURST), self._text_tokens.get(kind, float(TEXT_BURST))
                     + (now - last) / REFUSAL_TEXT_INTERVAL_US)
        self._text_at_us[kind] = now
        if tokens < 1.0:
            self._text_tokens[kind] = tokens
            self.texts_suppressed[kind] += 1
            return
        self._text_tokens[kind] = tokens - 1.0
        self._reported.add(kind)
        self._text(severity, text)

    def _heartbeat_now(self) -> None:
        self._emit_all(self._msg_heartbeat())

    def _for_me(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts in (0, self.sysid) and tc in (0, self.compid):
            return True
        self._reject("wrong_target", f"ignored {msg.get_type()} for {ts}/{tc}")
        return False

    # ==================================================================================
    # commands
    # ==================================================================================
    def _on_command_long(self, link, msg) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        self._command(link, msg, msg.command, p)

    def _on_command_int(self, link, msg) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
        self._command(link, msg, msg.command, p)

    def _command(self, link, msg, command: int, p: list) -> None:
        if not self._for_me(msg):
            return
        handler = self._commands.get(command)
        followups: list = []
        if handler is None:
            result = M.MAV_RESULT_UNSUPPORTED
            self.rejections["unsupported_command"] += 1
        else:
            result = handler(link, p, followups)
        self._ack(link, msg, command, result)
        for m in followups:
            self._emit(link, m)

    def _ack(self, link, msg, command: int, result: int) -> None:
        self._emit(
            link,
            M.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()),
        )

    def _cmd_arm_disarm(self, link, p, followups) -> int:
        forced = p[1] == 21196.0
        if p[0] == 1.0:
            return self._try_arm()
        if p[0] == 0.0:
            return self._try_disarm(forced)
        self._reject("bad_command_param", "ARM_DISARM: param1 must be 0 or 1")
        return M.MAV_RESULT_DENIED

    def preflight_failures(self) -> list[str]:
        """PX4's arming checks that can fail in simulation (commander/HealthAndArmingChecks).
        PX4 runs them for externally forced arming too, so 21196 does not skip them."""
        fails = []
        if self.mode in (Mode.AUTO_LAND, Mode.AUTO_RTL):
            fails.append(f"not possible in {self.mode.label}")
        if self.mode is Mode.OFFBOARD and not self.offboard_alive():
            fails.append("offboard signal lost")
        if self.battery < self.params["BAT_LOW_THR"]:
            fails.append("low battery")
        if not self.landed:
            fails.append("vehicle not landed")
        return fails

    def _try_arm(self) -> int:
        if self.armed:
            return M.MAV_RESULT_ACCEPTED
        fails = self.preflight_failures()
        if fails:
            self._refuse("arming_denied", M.MAV_SEVERITY_CRITICAL, f"Arming denied: {fails[0]}")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        self.armed = True
        self.armed_at_us = self.time_us
        self.has_taken_off = False
        self.home_ned = (float(self.x[0]), float(self.x[1]), float(self.x[2]))  # PX4 sets home at arming
        self.cascade.reset()
        self._src = "off"
        self._enter_mode(self.mode, user=False, announce=False)
        self._text(M.MAV_SEVERITY_INFO, "Armed by external command")
        self._heartbeat_now()
        return M.MAV_RESULT_ACCEPTED

    def _try_disarm(self, forced: bool) -> int:
        if not self.armed:
            return M.MAV_RESULT_ACCEPTED
        if not self.landed and not forced:
            self._refuse("disarming_denied", M.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        self._disarm("external command")
        return M.MAV_RESULT_ACCEPTED

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.failsafe = None
        self.cascade.reset()
        self._src = "off"
        self.omega_cmd = [self.vehicle.omega_min_rad_s] * 4
        self.motor_u = [0.0] * 4
        self.thrust_sp = 0.0
        self._text(M.MAV_SEVERITY_INFO, f"Disarmed by {why}")
        self._heartbeat_now()

    def _cmd_do_set_mode(self, link, p, followups) -> int:
        if not _finite(p[0], p[1], p[2]):
            self._reject("bad_command_param", "DO_SET_MODE: non-finite parameter")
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

    def _on_set_mode(self, link, msg) -> None:
        # PX4 turns SET_MODE into a DO_SET_MODE vehicle_command and ACKs it as 176.
        if msg.target_system not in (0, self.sysid):
            self._reject("wrong_target", f"ignored SET_MODE for {msg.target_system}")
            return
        if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            mode = Mode.from_custom_mode(msg.custom_mode)
        else:
            mode = Mode.MANUAL
        self._ack(link, msg, M.MAV_CMD_DO_SET_MODE, self.request_mode(mode))

    def request_mode(self, mode: Mode | None) -> int:
        """A user's mode change (DO_SET_MODE, SET_MODE, NAV_* commands): PX4's rules."""
        if mode is None:
            self._reject("unknown_mode", "unknown mode requested")
            return M.MAV_RESULT_DENIED
        why = None
        if mode in NEEDS_RC:
            why = "no RC in simbridge"
        elif mode is Mode.AUTO_MISSION:
            why = "no mission"
        elif mode is Mode.OFFBOARD and not self.offboard_alive():
            why = "no setpoint stream"
        if why:
            self._refuse("mode_rejected", M.MAV_SEVERITY_CRITICAL, f"{mode.label} rejected: {why}")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        if mode is self.mode and self.failsafe is None:
            return M.MAV_RESULT_ACCEPTED
        self._enter_mode(mode, user=True)
        return M.MAV_RESULT_ACCEPTED

    def _enter_mode(self, mode: Mode, user: bool, announce: bool = True) -> None:
        changed = mode is not self.mode
        self.mode = mode
        if user:
            self.failsafe = None
        x = self.x
        yaw = yaw_of(tuple(x[6:10]))
        self._hold = (float(x[0]), float(x[1]), float(x[2]), yaw)
        self._yaw_hold = yaw
        if mode is Mode.AUTO_TAKEOFF:
            self._target_z = self.home_ned[2] - self._takeoff_alt
        if mode is Mode.AUTO_RTL:
            self._rtl_phase = "climb"
        if changed and announce:
            self._text(M.MAV_SEVERITY_INFO, f"Mode: {mode.label}")
            self._heartbeat_now()

    _takeoff_alt = 2.5

    def _cmd_takeoff(self, link, p, followups) -> int:
        # param7 is AMSL (MAVLink NAV_TAKEOFF); NaN, or below 0.5 m above home (scripts
        # often send 0), means MIS_TAKEOFF_ALT, as PX4's navigator does
        alt = p[6]
        rel = alt - self.cfg.home_alt_m if math.isfinite(alt) else NAN
        if not (0.5 <= rel <= 1000.0):
            rel = self.params["MIS_TAKEOFF_ALT"]
        self._takeoff_alt = rel
        if self.mode is Mode.AUTO_TAKEOFF:
            self._target_z = self.home_ned[2] - rel
            return M.MAV_RESULT_ACCEPTED
        return self.request_mode(Mode.AUTO_TAKEOFF)

    def _cmd_land(self, link, p, followups) -> int:
        return self.request_mode(Mode.AUTO_LAND)

    def _cmd_rtl(self, link, p, followups) -> int:
        return self.request_mode(Mode.AUTO_RTL)

    def _cmd_set_message_interval(self, link, p, followups) -> int:
        if not _finite(p[0], p[1]):
            self._reject("bad_command_param", "SET_MESSAGE_INTERVAL: non-finite parameter")
            return M.MAV_RESULT_DENIED
        mid, interval = int(p[0]), p[1]
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT or mid not in self._builders:
            return M.MAV_RESULT_FAILED
        if interval > MAX_INTERVAL_US:
            self._reject("bad_command_param", f"SET_MESSAGE_INTERVAL: interval {interval:g} us too long")
            return M.MAV_RESULT_DENIED
        streams = self.streams[link]
        if interval == -1:
            streams.setdefault(mid, [0, 0])[0] = 0
        elif interval == 0:
            hz = self._defaults[link].get(mid, 0.0)
            streams[mid] = [int(round(1e6 / hz)) if hz else 0, self.time_us]
        elif interval > 0:
            streams[mid] = [max(int(interval), self.dt_us), self.time_us]
        else:
            return M.MAV_RESULT_DENIED
        self._next_due = self.time_us
        return M.MAV_RESULT_ACCEPTED

    def _cmd_get_message_interval(self, link, p, followups) -> int:
        if not _finite(p[0]) or not 0 <= p[0] <= 0xFFFF:  # MESSAGE_INTERVAL.message_id: uint16
            self._reject("bad_command_param", "GET_MESSAGE_INTERVAL: bad message id")
            return M.MAV_RESULT_DENIED
        mid = int(p[0])
        st = self.streams[link].get(mid)
        interval = -1 if (st is None or st[0] == 0) else st[0]
        if mid not in self._builders:
            interval = 0
        followups.append(M.MAVLink_message_interval_message(mid, interval))
        return M.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, link, p, followups) -> int:
        if not _finite(p[0]):
            self._reject("bad_command_param", "REQUEST_MESSAGE: non-finite message id")
            return M.MAV_RESULT_DENIED
        mid = int(p[0])
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            followups.append(self._msg_autopilot_version())
        elif mid in self._builders:
            self._refresh_meas()
            followups.append(self._builders[mid]())
        else:
            return M.MAV_RESULT_DENIED
        return M.MAV_RESULT_ACCEPTED

    def _cmd_request_autopilot_capabilities(self, link, p, followups) -> int:
        followups.append(self._msg_autopilot_version())
        return M.MAV_RESULT_ACCEPTED

    def _cmd_get_home_position(self, link, p, followups) -> int:
        followups.append(self._msg_home_position())
        return M.MAV_RESULT_ACCEPTED

    # ==================================================================================
    # offboard setpoints
    # ==================================================================================
    def offboard_alive(self) -> bool:
        """PX4 offboardCheck: a valid setpoint within COM_OF_LOSS_T (simulated time)."""
        if self.last_sp_us is None:
            return False
        return self.time_us - self.last_sp_us <= self.params["COM_OF_LOSS_T"] * 1e6

    def _accept_setpoint(self, sp: Setpoint) -> None:
        prev = self.offboard_sp
        if prev is None or prev.kind != sp.kind:
            self._yaw_hold = yaw_of(tuple(self.x[6:10]))
        self.offboard_sp = sp
        self.last_sp_us = self.time_us
        self.last_setpoint_accepted = True

    def _on_set_attitude_target(self, link, msg) -> None:
        if not self._for_me(msg):
            return
        mask = int(msg.type_mask)
        att_ignore = bool(mask & 128)
        rates_used = [not (mask & b) for b in (1, 2, 4)]
        name = "att setpoint"
        if att_ignore and not any(rates_used):
            self._reject("empty_setpoint", f"{name}: attitude and all rates ignored")
            return
        q = None
        if not att_ignore:
            q = tuple(float(v) for v in msg.q)
            if not _finite(*q):
                self._reject("nan_setpoint", f"{name}: non-finite quaternion")
                return
            n = math.sqrt(sum(v * v for v in q))
            if abs(n - 1.0) > QUAT_NORM_TOL:
                self._reject("non_unit_quaternion", f"{name}: quaternion norm {n:.3f} != 1")
                return
            q = tuple(v / n for v in q)
        raw_rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        rates = []
        for used, r in zip(rates_used, raw_rates):
            if not used:
                rates.append(0.0)
                continue
            if not math.isfinite(r):
                self._reject("nan_setpoint", f"{name}: non-finite body rate")
                return
            if abs(r) > MAX_RATE_RAD_S:
                self._reject("out_of_range", f"{name}: body rate {r:g} rad/s out of range")
                return
            rates.append(float(r))
        if mask & 32:  # THRUST_BODY_SET: use thrust_body (FRD, -1..1), z up is negative
            tb = thrust_body_of(msg)
            if tb is None or not _finite(*tb):
                self._reject("nan_setpoint", f"{name}: bad thrust_body")
                return
            if any(abs(v) > 1.0 for v in tb):
                self._reject("out_of_range", f"{name}: thrust_body outside [-1, 1]")
                return
            thrust = max(0.0, -float(tb[2]))
        elif mask & 64:  # THROTTLE_IGNORE: keep the current collective thrust
            thrust = self.thrust_sp if self.armed else self.params["MPC_THR_HOVER"]
        else:
            thrust = float(msg.thrust)
            if not math.isfinite(thrust):
                self._reject("nan_setpoint", f"{name}: non-finite thrust")
                return
            if not (0.0 <= thrust <= 1.0):
                self._reject("out_of_range", f"{name}: thrust {thrust:g} outside [0, 1]")
                return
        kind = "rates" if att_ignore else "attitude"
        self._accept_setpoint(Setpoint(kind, q=q, rates=tuple(rates), thrust=thrust, type_mask=mask))

    def _on_set_position_target_local_ned(self, link, msg) -> None:
        if not self._for_me(msg):
            return
        name = "pos setpoint"
        frame = int(msg.coordinate_frame)
        if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            self._reject("unsupported_frame", f"{name}: frame {frame} unsupported")
            return
        mask = int(msg.type_mask)
        if mask & 512 and (mask & 0x1C0) != 0x1C0:
            self._reject("unsupported_setpoint", f"{name}: force setpoints unsupported")
            return
        raw = {
            "pos": ((msg.x, msg.y, msg.z), (1, 2, 4), MAX_POS_M),
            "vel": ((msg.vx, msg.vy, msg.vz), (8, 16, 32), MAX_VEL_M_S),
            "acc": ((msg.afx, msg.afy, msg.afz), (64, 128, 256), MAX_ACC_M_S2),
        }
        vals = {}
        for key, (v3, bits, bound) in raw.items():
            out = []
            for v, b in zip(v3, bits):
                if mask & b:
                    out.append(NAN)
                    continue
                if not math.isfinite(v):
                    self._reject("nan_setpoint", f"{name}: non-finite {key}")
                    return
                if abs(v) > bound:
                    self._reject("out_of_range", f"{name}: {key} {v:g} out of range")
                    return
                out.append(float(v))
            vals[key] = out
        for i in range(3):
            if all(vals[k][i] != vals[k][i] for k in ("pos", "vel", "acc")):
                self._reject("empty_setpoint", f"{name}: axis {'xyz'[i]} has no setpoint")
                return
        yaw = NAN
        yawspeed = NAN
        if not mask & 1024:
            if not math.isfinite(msg.yaw):
                self._reject("nan_setpoint", f"{name}: non-finite yaw")
                return
            yaw = math.remainder(float(msg.yaw), math.tau)  # any finite yaw is an angle
        if not mask & 2048:
            if not math.isfinite(msg.yaw_rate):
                self._reject("nan_setpoint", f"{name}: non-finite yaw rate")
                return
            if abs(msg.yaw_rate) > MAX_RATE_RAD_S:
                self._reject("out_of_range", f"{name}: yaw rate out of range")
                return
            yawspeed = float(msg.yaw_rate)
        # frames (PX4 mavlink_receiver): BODY_* rotate by the current heading, *OFFSET* and
        # BODY_NED positions are relative to the current position
        x = self.x
        cur_yaw = yaw_of(tuple(x[6:10]))
        pos, vel, acc = vals["pos"], vals["vel"], vals["acc"]
        if frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            c, s = math.cos(cur_yaw), math.sin(cur_yaw)
            for v in (pos, vel, acc):
                if v[0] == v[0] and v[1] == v[1]:
                    v[0], v[1] = c * v[0] - s * v[1], s * v[0] + c * v[1]
                elif v[0] == v[0] or v[1] == v[1]:
                    self._reject("unsupported_setpoint", f"{name}: body frame needs x and y")
                    return
            if yaw == yaw:
                yaw = math.remainder(yaw + cur_yaw, math.tau)
        if frame != M.MAV_FRAME_LOCAL_NED:
            for i in range(3):
                if pos[i] == pos[i]:
                    pos[i] += float(x[i])
        sp = PositionSetpoint(tuple(pos), tuple(vel), tuple(acc), yaw, yawspeed)
        self._accept_setpoint(Setpoint("position", pos=sp, type_mask=mask))

    def _on_set_actuator_control_target(self, link, msg) -> None:
        if not self._for_me(msg):
            return
        name = "motor setpoint"
        if msg.group_mlx != 0:
            self._reject("unsupported_setpoint", f"{name}: only group 0 supported")
            return
        u = tuple(float(v) for v in msg.controls[:4])
        if not _finite(*u):
            self._reject("nan_setpoint", f"{name}: non-finite motor command")
            return
        if any(v < 0.0 or v > 1.0 for v in u):
            self._reject("out_of_range", f"{name}: motor command outside [0, 1]")
            return
        self._accept_setpoint(Setpoint("actuator", motors=u))

    # ==================================================================================
    # params, timesync, mission stub
    # ==================================================================================
    def _param_value(self, name: str):
        s = self.params.spec(name)
        v = self.params[name]
        f = float_bits_from_int(v) if s.type == INT32 else float(v)
        return M.MAVLink_param_value_message(_text_bytes(name), f, s.type, len(self.params), self.params.index(name))

    def _on_param_request_list(self, link, msg) -> None:
        if not self._for_me(msg):
            return
        for s in self.params.specs:
            self._emit(link, self._param_value(s.name))

    def _on_param_request_read(self, link, msg) -> None:
        if not self._for_me(msg):
            return
        if msg.param_index >= 0:
            if msg.param_index >= len(self.params):
                self._reject("unknown_param", f"param index {msg.param_index} does not exist")
                return
            name = self.params.specs[msg.param_index].name
        else:
            name = str(msg.param_id)
            if name not in self.params:
                self._reject("unknown_param", f"param {name!r} does not exist")
                return
        self._emit(link, self._param_value(name))

    def _on_param_set(self, link, msg) -> None:
        if not self._for_me(msg):
            return
        name = str(msg.param_id)
        if name not in self.params:
            self._reject("unknown_param", f"param {name!r} does not exist")
            return
        s = self.params.spec(name)
        v = float(msg.param_value)
        err = None
        if s.type == INT32:
            if msg.param_type == M.MAV_PARAM_TYPE_REAL32 and math.isfinite(v) and v == int(v):
                value = int(v)  # a float-typed set of an int (pymavlink's default type)
            elif abs(v) <= 3.4028234663852886e38 or not math.isfinite(v):
                value = int_from_float_bits(v)  # PX4: int32 bytewise in the float field
            else:  # only possible for a message built in memory: no float32 holds it
                value, err = 0, "not a float32"
        else:
            value = v
        err = err or self.params.set(name, value)
        if err:
            self._reject("param_rejected", f"param {name}: {err}")
        elif name == "THR_MDL_FAC":
            self._apply_thrust_curve()
        self._emit(link, self._param_value(name))

    def _apply_thrust_curve(self) -> None:
        self.curve = ThrustCurve.for_vehicle(self.vehicle, self.params["THR_MDL_FAC"])
        self.cascade.rate.set_curve(self.curve)

    def _on_timesync(self, link, msg) -> None:
        if msg.tc1 == 0:  # a request: answer with our (simulated) clock, echo ts1
            self._emit(link, M.MAVLink_timesync_message(self.time_us * 1000, msg.ts1))

    def _on_mission_request_list(self, link, msg) -> None:
        if not self._for_me(msg):
            return
        mtype = getattr(msg, "mission_type", 0)
        self._emit(link, M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0, mtype))

    # ==================================================================================
    # the 1 kHz step
    # ==================================================================================
    def _step(self) -> None:
        k = self.steps
        if k % RATE_DIV == 0:
            self._control(k)
        x = self.x
        d = self.cfg.disturbance
        if d is not None:
            f, tau = d.update(self.time_us * 1e-6, x)
            f = [float(v) for v in f]
            tau = [float(v) for v in tau]
            if not _finite(*f, *tau):
                self.rejections["disturbance_nan"] += 1
                f, tau = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
            xn = self.plant.step(x, self.omega_cmd, f, tau)
        else:
            xn = self.plant.step(x, self.omega_cmd)
        if not math.isfinite(float(xn.sum())):  # never let a NaN into the state
            self.rejections["physics_nan"] += 1
            xn = x.copy()
            xn[13:17] = 0.0
        self.x = xn
        self.time_us += self.dt_us
        self.steps = k + 1
        pv = self._prev_vel
        v = (float(xn[3]), float(xn[4]), float(xn[5]))
        inv = 1.0 / self.dt_s
        self.acc_ned = ((v[0] - pv[0]) * inv, (v[1] - pv[1]) * inv, (v[2] - pv[2]) * inv)
        self._prev_vel = v
        if self.mode is Mode.OFFBOARD and not self.offboard_alive():
            self._offboard_lost()
        if self.steps % CMDR_DIV == 0:
            self._commander()
        if self._tel is not None:
            self._sample_telemetry()
        if self.time_us >= self._next_due:
            self._run_streams()

    # ---------------------------------------------------------------- control
    def _control_source(self) -> str:
        if not self.armed:
            return "off"
        m = self.mode
        if m is Mode.OFFBOARD:
            sp = self.offboard_sp
            if sp is None:
                return "idle"
            if sp.kind == "position" and self.landed and not sp.wants_up(float(self.x[2])):
                return "idle"
            return sp.kind
        if m is Mode.AUTO_TAKEOFF:
            return "position"
        if self.landed:
            return "idle"
        return "position"

    def _control(self, k: int) -> None:
        src = self._control_source()
        new = src != self._src
        if new:
            if src in ("position", "attitude", "rates"):
                if self._src not in ("position", "attitude", "rates"):
                    self.cascade.reset()
                else:
                    self.cascade.pos.reset()
        self._src = src
        x = self.x
        if src == "off":
            self.omega_cmd = [self.vehicle.omega_min_rad_s] * 4
            self.motor_u = [0.0] * 4
            self.thrust_sp = 0.0
            return
        if src == "idle":
            self.omega_cmd = [self._idle_speed] * 4
            self.motor_u = [self.curve.command(self.curve.fraction_for_speed(self._idle_speed))] * 4
            self.thrust_sp = 0.0
            self.cascade.reset()
            return
        if src == "actuator":
            u = self.offboard_sp.motors
            self.motor_u = list(u)
            self.omega_cmd = [self.curve.rotor_speed(v) for v in u]
            return
        rates = (float(x[10]), float(x[11]), float(x[12]))
        if src == "position":
            if new or k % POS_DIV == 0:
                self._position_step()
            if new or k % ATT_DIV == 0:
                self.rates_sp = self.cascade.att.update(self.q_sp, tuple(x[6:10]), self._yawrate_ff)
        elif src == "attitude":
            sp = self.offboard_sp
            self.q_sp, self.thrust_sp = sp.q, sp.thrust
            if new or k % ATT_DIV == 0:
                self.rates_sp = self.cascade.att.update(self.q_sp, tuple(x[6:10]))
        else:  # rates
            sp = self.offboard_sp
            self.rates_sp, self.thrust_sp = sp.rates, sp.thrust
        self.omega_cmd = self.cascade.rate.update_fast(RATE_DIV * self.dt_s, self.rates_sp, self.thrust_sp, rates)
        self.motor_u = self.cascade.rate.motor_u

    def _limits(self, up: float | None = None, xy: float | None = None) -> Limits:
        P = self.params
        hover = P["MPC_THR_HOVER"]
        return Limits(
            min(P["MPC_XY_VEL_MAX"], xy) if xy else P["MPC_XY_VEL_MAX"],
            min(P["MPC_Z_VEL_MAX_UP"], up) if up else P["MPC_Z_VEL_MAX_UP"],
            P["MPC_Z_VEL_MAX_DN"],
            math.radians(P["MPC_TILTMAX_AIR"]),
            min(0.12, 0.3 * hover),
            1.0,
        )

    def _position_step(self) -> None:
        x = self.x
        pos = (float(x[0]), float(x[1]), float(x[2]))
        vel = (float(x[3]), float(x[4]), float(x[5]))
        P = self.params
        dt = POS_DIV * self.dt_s
        m = self.mode
        hx, hy, hz, hyaw = self._hold
        lim = None
        self._yawrate_ff = 0.0
        if m is Mode.OFFBOARD:
            sp = self.offboard_sp.pos
            yaw = sp.yaw_rad
            if yaw != yaw:
                if sp.yawspeed_rad_s == sp.yawspeed_rad_s:
                    self._yaw_hold = math.remainder(self._yaw_hold + sp.yawspeed_rad_s * dt, math.tau)
                    self._yawrate_ff = sp.yawspeed_rad_s
                yaw = self._yaw_hold
            elif sp.yawspeed_rad_s == sp.yawspeed_rad_s:
                self._yawrate_ff = sp.yawspeed_rad_s
        elif m is Mode.AUTO_TAKEOFF:
            sp = PositionSetpoint((hx, hy, self._target_z))
            yaw = hyaw
            lim = self._limits(up=P["MPC_TKO_SPEED"])
            if abs(pos[2] - self._target_z) < 0.15 and abs(vel[2]) < 0.3:
                self._enter_mode(Mode.AUTO_LOITER, user=False)  # PX4 holds after take-off
                self._hold = (hx, hy, self._target_z, hyaw)
        elif m is Mode.AUTO_LAND:
            sp = PositionSetpoint((hx, hy, NAN), (NAN, NAN, P["MPC_LAND_SPEED"]))
            yaw = hyaw
        elif m is Mode.AUTO_RTL:
            sp, yaw, lim = self._rtl_setpoint(pos, vel)
        else:  # Hold-like
            sp = PositionSetpoint((hx, hy, hz))
            yaw = hyaw
        self.pos_target = PositionSetpoint(sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2, yaw, sp.yawspeed_rad_s)
        thr = self.cascade.pos.update(dt, sp, pos, vel, P["MPC_THR_HOVER"], lim or self._limits())
        self.q_sp, self.thrust_sp = self.cascade.pos.attitude(thr, yaw)

    def _rtl_setpoint(self, pos, vel):
        """PX4 RTL, simplified: climb to RTL_RETURN_ALT above home (or stay higher), fly
        home at MPC_XY_CRUISE, then land there."""
        P = self.params
        hx, hy, hz, hyaw = self._hold
        home = self.home_ned
        if self._rtl_phase == "climb":
            self._target_z = min(home[2] - P["RTL_RETURN_ALT"], hz)
            if abs(pos[2] - self._target_z) < 0.3:
                self._rtl_phase = "return"
            return PositionSetpoint((hx, hy, self._target_z)), hyaw, self._limits()
        if self._rtl_phase == "return":
            if math.hypot(pos[0] - home[0], pos[1] - home[1]) < 0.3 and math.hypot(vel[0], vel[1]) < 0.3:
                self._rtl_phase = "land"
            return PositionSetpoint((home[0], home[1], self._target_z)), hyaw, self._limits(xy=P["MPC_XY_CRUISE"])
        return PositionSetpoint((home[0], home[1], NAN), (NAN, NAN, P["MPC_LAND_SPEED"])), hyaw, self._limits()

    # ---------------------------------------------------------------- commander
    def _commander(self) -> None:
        """100 Hz: land detector, auto-disarm, failsafe progression, battery."""
        now = self.time_us
        P = self.params
        x = self.x
        v2 = float(x[3]) ** 2 + float(x[4]) ** 2 + float(x[5]) ** 2
        ground = float(x[2]) > -0.05 and v2 < 0.04
        if ground:
            if self._ground_since_us is None:
                self._ground_since_us = now
            landed = (now - self._ground_since_us) >= 300_000 or (not self.armed and self.landed)
        else:
            self._ground_since_us = None
            landed = False
        if self.armed and self.landed and not landed:
            self.has_taken_off = True
        if landed and not self.landed:
            self.landed_at_us = now
            if self.armed:
                self._text(M.MAV_SEVERITY_INFO, "Landing detected")
        self.landed = landed
        if self.armed:
            prflt, dland = P["COM_DISARM_PRFLT"], P["COM_DISARM_LAND"]
            if not self.has_taken_off and landed and prflt > 0 and now - self.armed_at_us >= prflt * 1e6:
                self._disarm("auto preflight disarming")
            elif self.has_taken_off and landed and dland > 0 and now - self.landed_at_us >= dland * 1e6:
                self._disarm("auto disarm on land")
        fs = self.failsafe
        if fs is not None and fs.stage == "hold" and now - fs.since_us >= P["COM_FAIL_ACT_T"] * 1e6:
            fs.stage = "action"
            if fs.action is not Mode.AUTO_LOITER:
                self._enter_mode(fs.action, user=False, announce=False)
                self._text(M.MAV_SEVERITY_CRITICAL, f"Failsafe: {fs.action.label}")
                self._heartbeat_now()
        if self.armed:
            drain = CMDR_DIV * self.dt_s / max(P["SIM_BAT_DRAIN"], 1e-3)
            self.battery = max(self.battery - drain, P["SIM_BAT_MIN_PCT"] / 100.0)

    def _offboard_loss_action(self) -> Mode:
        """COM_OBL_RC_ACT; its RC-based choices fall back to NAV_RCL_ACT (no RC here)."""
        act = self.params["COM_OBL_RC_ACT"]
        if act in (0, 1, 2):
            rcl = self.params["NAV_RCL_ACT"]
            return Mode.AUTO_LOITER if rcl in (0, 1) else Mode.AUTO_RTL if rcl == 2 else Mode.AUTO_LAND
        return {3: Mode.AUTO_RTL, 4: Mode.AUTO_LAND, 5: Mode.AUTO_LOITER}.get(act, Mode.AUTO_LAND)

    def _offboard_lost(self) -> None:
        if not self.armed:
            self._enter_mode(Mode.AUTO_LOITER, user=False, announce=False)
            self._text(M.MAV_SEVERITY_WARNING, "Offboard signal lost, switching to Hold")
            self._heartbeat_now()
            return
        action = self._offboard_loss_action()
        self.failsafe = Failsafe("offboard signal lost", self.time_us, action)
        self._enter_mode(Mode.AUTO_LOITER, user=False, announce=False)
        self._text(M.MAV_SEVERITY_CRITICAL, "Failsafe activated: offboard lost, Hold")
        self._heartbeat_now()
        if self.params["COM_FAIL_ACT_T"] <= 0:
            self._commander_failsafe_now()

    def _commander_failsafe_now(self) -> None:
        fs = self.failsafe
        if fs is not None and fs.stage == "hold":
            fs.since_us = self.time_us - int(self.params["COM_FAIL_ACT_T"] * 1e6) - 1
            fs.stage = "action"
            if fs.action is not Mode.AUTO_LOITER:
                self._enter_mode(fs.action, user=False, announce=False)
                self._text(M.MAV_SEVERITY_CRITICAL, f"Failsafe: {fs.action.label}")

    # ---------------------------------------------------------------- telemetry state
    def _sample_telemetry(self) -> None:
        # one draw per physics step, so the RNG stream depends on simulated time only
        # (keepalive or requested messages never consume it: lockstep stays bit-identical)
        self._delay.append(self.x)
        self._noise = self._rng.standard_normal(12)

    def _refresh_meas(self) -> None:
        """The state telemetry reports: truth, or delayed + noisy truth if configured."""
        tel = self._tel
        if tel is None:
            self._meas = self.x
            return
        base = self._delay[0] if self._delay else self.x
        m = base.copy()
        n = self._noise
        m[0:3] += tel.pos_noise_m * n[0:3]
        m[3:6] += tel.vel_noise_m_s * n[3:6]
        if tel.att_noise_rad:
            h = 0.5 * tel.att_noise_rad
            dq = (1.0, h * n[6], h * n[7], h * n[8])
            q = tuple(m[6:10])
            w, a, b, c = q
            qw = w * dq[0] - a * dq[1] - b * dq[2] - c * dq[3]
            qx = w * dq[1] + a * dq[0] + b * dq[3] - c * dq[2]
            qy = w * dq[2] - a * dq[3] + b * dq[0] + c * dq[1]
            qz = w * dq[3] + a * dq[2] - b * dq[1] + c * dq[0]
            nn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            m[6:10] = (qw / nn, qx / nn, qy / nn, qz / nn)
        m[10:13] += tel.gyro_noise_rad_s * n[9:12]
        self._meas = m

    # ---------------------------------------------------------------- streams
    def _run_streams(self) -> None:
        now = self.time_us
        self._refresh_meas()
        nxt = now + 10_000_000
        for link in LINKS:
            # Until a ground station has spoken on the GCS link only HEARTBEAT goes out there
            # (QGC and MAVProxy answer heartbeats, then get every stream); PX4 streams blindly,
            # which costs the encoding of ~200 messages/s that nobody reads.
            quiet = link == GCS and not self.link_heard[GCS]
            for mid, st in self.streams[link].items():
                interval = st[0]
                if interval <= 0:
                    continue
                if st[1] <= now:
                    if not quiet or mid == M.MAVLINK_MSG_ID_HEARTBEAT:
                        self._emit(link, self._builders[mid]())
                    # keep the schedule without drift; skip missed slots after a long gap
                    st[1] += interval
                    if st[1] <= now:
                        st[1] = now + interval
                nxt = min(nxt, st[1])
        self._next_due = nxt

    # ---------------------------------------------------------------- message builders
    def _base_mode(self) -> int:
        b = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            b |= M.MAV_MODE_FLAG_SAFETY_ARMED
        m = self.mode
        if m in AUTO_MODES or m is Mode.OFFBOARD:
            b |= M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
        elif m is Mode.POSCTL:
            b |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
        elif m in (Mode.ALTCTL, Mode.STABILIZED, Mode.MANUAL):
            b |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            b |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        return b

    def system_status(self) -> int:
        if self.failsafe is not None:
            return M.MAV_STATE_CRITICAL
        return M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY

    def _msg_heartbeat(self):
        return M.MAVLink_heartbeat_message(
            M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, self._base_mode(), self.mode.custom_mode, self.system_status(), 3
        )

    def _ms(self) -> int:
        return (self.time_us // 1000) & 0xFFFFFFFF

    def _msg_sys_status(self):
        health = SENSORS
        if self.battery < self.params["BAT_LOW_THR"]:
            health &= ~M.MAV_SYS_STATUS_SENSOR_BATTERY
        if not self.preflight_failures():
            health |= PREARM
        v_mv, cur_ca, pct = self._battery_readings()
        return M.MAVLink_sys_status_message(SENSORS | PREARM, SENSORS | PREARM, health, 50, v_mv, cur_ca, pct, 0, 0, 0, 0, 0, 0)

    def _battery_readings(self) -> tuple[int, int, int]:
        cells = 4
        v = cells * (3.6 + (4.05 - 3.6) * self.battery)
        amps = 1.0 + 40.0 * self.thrust_sp if self.armed else 0.5
        return int(v * 1000), int(amps * 100), int(math.ceil(self.battery * 100))

    def _msg_battery_status(self):
        v_mv, cur_ca, pct = self._battery_readings()
        voltages = [min(v_mv, 65534)] + [65535] * 9
        used_mah = int((1.0 - self.battery) * 5000)
        return M.MAVLink_battery_status_message(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500, voltages, cur_ca, used_mah, -1, pct
        )

    def _msg_extended_sys_state(self):
        if self.landed:
            ls = M.MAV_LANDED_STATE_ON_GROUND
        elif self.mode is Mode.AUTO_TAKEOFF:
            ls = M.MAV_LANDED_STATE_TAKEOFF
        elif self.mode is Mode.AUTO_LAND or (self.mode is Mode.AUTO_RTL and self._rtl_phase == "land"):
            ls = M.MAV_LANDED_STATE_LANDING
        else:
            ls = M.MAV_LANDED_STATE_IN_AIR
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, ls)

    def _msg_attitude(self):
        m = self._meas
        w, x, y, z = float(m[6]), float(m[7]), float(m[8]), float(m[9])
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - x * z))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return M.MAVLink_attitude_message(self._ms(), roll, pitch, yaw, float(m[10]), float(m[11]), float(m[12]))

    def _msg_attitude_quaternion(self):
        m = self._meas
        return M.MAVLink_attitude_quaternion_message(
            self._ms(), float(m[6]), float(m[7]), float(m[8]), float(m[9]), float(m[10]), float(m[11]), float(m[12]), [0.0] * 4
        )

    def _msg_local_position_ned(self):
        m = self._meas
        return M.MAVLink_local_position_ned_message(
            self._ms(), float(m[0]), float(m[1]), float(m[2]), float(m[3]), float(m[4]), float(m[5])
        )

    def _geo(self, n: float, e: float, d: float) -> tuple[int, int, int]:
        lat0 = math.radians(self.cfg.home_lat_deg)
        lat = self.cfg.home_lat_deg + math.degrees(n / EARTH_R_M)
        lon = self.cfg.home_lon_deg + math.degrees(e / (EARTH_R_M * math.cos(lat0)))
        alt_mm = int(round((self.cfg.home_alt_m - d) * 1000))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), alt_mm

    def _msg_global_position_int(self):
        m = self._meas
        lat, lon, alt = self._geo(float(m[0]), float(m[1]), float(m[2]))
        rel = int(round((self.home_ned[2] - float(m[2])) * 1000))
        yaw = yaw_of(tuple(m[6:10]))
        hdg = int(round(math.degrees(yaw) % 360.0 * 100)) % 36000

        def cm(v):
            return max(-32768, min(32767, int(round(float(v) * 100))))

        return M.MAVLink_global_position_int_message(self._ms(), lat, lon, alt, rel, cm(m[3]), cm(m[4]), cm(m[5]), hdg)

    def _msg_gps_raw_int(self):
        m = self._meas
        lat, lon, alt = self._geo(float(m[0]), float(m[1]), float(m[2]))
        vel = int(round(math.hypot(float(m[3]), float(m[4])) * 100))
        cog = int(round(math.degrees(math.atan2(float(m[4]), float(m[3]))) % 360.0 * 100)) % 36000
        return M.MAVLink_gps_raw_int_message(self.time_us, M.GPS_FIX_TYPE_3D_FIX, lat, lon, alt, 70, 100, vel, cog, 12)

    def _msg_highres_imu(self):
        m = self._meas
        ax, ay, az = self.acc_ned
        # specific force in body FRD: R^T (a - g)
        fx, fy, fz = ax, ay, az - self.vehicle.gravity_m_s2
        w, x, y, z = float(m[6]), float(m[7]), float(m[8]), float(m[9])
        bx = (1 - 2 * (y * y + z * z)) * fx + 2 * (x * y + w * z) * fy + 2 * (x * z - w * y) * fz
        by = 2 * (x * y - w * z) * fx + (1 - 2 * (x * x + z * z)) * fy + 2 * (y * z + w * x) * fz
        bz = 2 * (x * z + w * y) * fx + 2 * (y * z - w * x) * fy + (1 - 2 * (x * x + y * y)) * fz
        # earth field at the SITL home (gauss, NED), rotated into the body frame
        mn, me, md = 0.21, 0.01, 0.43
        mx = (1 - 2 * (y * y + z * z)) * mn + 2 * (x * y + w * z) * me + 2 * (x * z - w * y) * md
        my = 2 * (x * y - w * z) * mn + (1 - 2 * (x * x + z * z)) * me + 2 * (y * z + w * x) * md
        mz = 2 * (x * z + w * y) * mn + 2 * (y * z - w * x) * me + (1 - 2 * (x * x + y * y)) * md
        alt = self.cfg.home_alt_m - float(m[2])
        p_hpa = 1013.25 * (1 - 2.25577e-5 * alt) ** 5.25588
        return M.MAVLink_highres_imu_message(
            self.time_us, bx, by, bz, float(m[10]), float(m[11]), float(m[12]), mx, my, mz, p_hpa, 0.0, alt, 20.0, 0x1FFF, 0
        )

    def _msg_odometry(self):
        m = self._meas
        w, x, y, z = float(m[6]), float(m[7]), float(m[8]), float(m[9])
        vn, ve, vd = float(m[3]), float(m[4]), float(m[5])
        # PX4 ODOMETRY: pose in LOCAL_NED, velocity in the body frame (child BODY_FRD)
        bx = (1 - 2 * (y * y + z * z)) * vn + 2 * (x * y + w * z) * ve + 2 * (x * z - w * y) * vd
        by = 2 * (x * y - w * z) * vn + (1 - 2 * (x * x + z * z)) * ve + 2 * (y * z + w * x) * vd
        bz = 2 * (x * z + w * y) * vn + 2 * (y * z - w * x) * ve + (1 - 2 * (x * x + y * y)) * vd
        cov = [NAN] + [0.0] * 20
        return M.MAVLink_odometry_message(
            self.time_us, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, float(m[0]), float(m[1]), float(m[2]),
            [w, x, y, z], bx, by, bz, float(m[10]), float(m[11]), float(m[12]), cov, cov, 0, M.MAV_ESTIMATOR_TYPE_NAIVE, 100,
        )

    def _msg_altitude(self):
        m = self._meas
        amsl = self.cfg.home_alt_m - float(m[2])
        rel = self.home_ned[2] - float(m[2])
        return M.MAVLink_altitude_message(self.time_us, amsl, amsl, -float(m[2]), rel, NAN, max(0.0, -float(m[2])))

    def _msg_vfr_hud(self):
        m = self._meas
        gs = math.hypot(float(m[3]), float(m[4]))
        hdg = int(round(math.degrees(yaw_of(tuple(m[6:10]))) % 360.0)) % 360
        thr = int(round(100 * self.thrust_sp))
        return M.MAVLink_vfr_hud_message(gs, gs, hdg, thr, self.cfg.home_alt_m - float(m[2]), -float(m[5]))

    def _msg_attitude_target(self):
        q = self.q_sp
        r = self.rates_sp
        mask = 0 if self._src in ("attitude", "position") else 128
        return M.MAVLink_attitude_target_message(self._ms(), mask, list(q), r[0], r[1], r[2], self.thrust_sp)

    def _msg_position_target_local_ned(self):
        sp = self.pos_target
        vals = []
        mask = 0
        bits = (1, 2, 4, 8, 16, 32, 64, 128, 256)
        for i, v in enumerate((*sp.pos_ned_m, *sp.vel_ned_m_s, *sp.acc_ned_m_s2)):
            if v != v:
                mask |= bits[i]
                v = 0.0
            vals.append(v)
        yaw, yr = sp.yaw_rad, sp.yawspeed_rad_s
        if yaw != yaw:
            mask |= 1024
            yaw = 0.0
        if yr != yr:
            mask |= 2048
            yr = 0.0
        return M.MAVLink_position_target_local_ned_message(self._ms(), M.MAV_FRAME_LOCAL_NED, mask, *vals, yaw, yr)

    def _msg_servo_output_raw(self):
        if self.armed:
            pwm = [int(round(1000 + 1000 * u)) for u in self.motor_u]
        else:
            pwm = [900] * 4  # PX4 PWM_MAIN_DISn
        return M.MAVLink_servo_output_raw_message(self.time_us & 0xFFFFFFFF, 0, *pwm, 0, 0, 0, 0)

    def _msg_system_time(self):
        return M.MAVLink_system_time_message(self.cfg.unix_time_origin_us + self.time_us, self._ms())

    def _msg_estimator_status(self):
        flags = (
            M.ESTIMATOR_ATTITUDE | M.ESTIMATOR_VELOCITY_HORIZ | M.ESTIMATOR_VELOCITY_VERT | M.ESTIMATOR_POS_HORIZ_REL
            | M.ESTIMATOR_POS_HORIZ_ABS | M.ESTIMATOR_POS_VERT_ABS | M.ESTIMATOR_PRED_POS_HORIZ_REL
            | M.ESTIMATOR_PRED_POS_HORIZ_ABS
        )
        return M.MAVLink_estimator_status_message(self.time_us, flags, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0, 0.5, 0.5)

    def _msg_timesync(self):
        return M.MAVLink_timesync_message(0, self.time_us * 1000)

    def _msg_home_position(self):
        n, e, d = self.home_ned
        lat, lon, alt = self._geo(n, e, d)
        return M.MAVLink_home_position_message(lat, lon, alt, n, e, d, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.time_us)

    def _msg_autopilot_version(self):
        uid = 0x5349_4D42_0000_0000 | self.sysid  # "SIMB" + sysid
        return M.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, FLIGHT_SW_VERSION, 0, 0,
            list(b"simbrdge"), [0] * 8, [0] * 8, 0x1209, 0x5442, uid,
        )
