"""The offboard client's MAVLink logic, sans-IO: datagrams in, messages out, no sockets.

``ClientLink.receive(data, wall_s)`` parses one datagram (each on its own: UDP keeps
boundaries, and a truncated frame never swallows the start of the next datagram), counts
what is wrong with it, and updates what the client knows of the vehicle: identity and mode
from HEARTBEAT, simbridge's extension (motor-level setpoints, lockstep) from AUTOPILOT_VERSION
(``simbridge.protocol.extension``), state from ODOMETRY (its estimator resets tracked:
``offboard.flight.state.ResetTracker``) and from ATTITUDE_QUATERNION and LOCAL_POSITION_NED,
by their timestamps (older or repeated samples are counted as stale and ignored; a clock that
runs backwards by more than a second is a vehicle reboot), the simulator's ground truth from
HIL_STATE_QUATERNION (``truth``, with HOME_POSITION's ``home`` to place it: never part of
the state, only measured against: ``offboard.flight.truth``), COMMAND_ACKs, PARAM_VALUEs and
STATUSTEXTs. An ODOMETRY in a frame other than LOCAL_NED (velocity LOCAL_NED or BODY_FRD) is
``odometry_frame``, one with ``quality`` -1 (estimate failed) ``odometry_failed``.
``pack(msg)`` turns a message into bytes from this client's ids. Sequence gaps of the
vehicle's messages give the number lost. A thin socket adapter lives in ``offboard.mavclient``.

Hostile or broken input never raises and never reaches the state the controller reads:

* frames the codec refuses are counted by kind in ``stats.bad_by_kind`` (``bad_frames`` is
  their total): garbage, bad_crc, unknown_id, truncated, malformed (``simbridge.protocol.codec``);
* the vehicle is the first autopilot that sends a HEARTBEAT (autopilot not
  MAV_AUTOPILOT_INVALID, which ground stations send); anything from another system or
  component is counted in ``stats.rejected["foreign_source"]`` and ignored, so a second
  "vehicle" on the link can neither move the state nor fake an ACK;
* a sample with a non-finite field (``non_finite``), a quaternion that is not unit
  (``non_unit_quaternion``) or a value beyond ``MAX_*`` (``out_of_range``) is dropped
  before it is compared with the newest one, so it cannot fake a reboot either;
* a COMMAND_ACK addressed to another client is ``wrong_target``; a non-finite PARAM_VALUE
  is ``non_finite``; STATUSTEXTs keep the newest ``MAX_TEXTS``, parameters at most
  ``MAX_PARAMS`` names;
* with a signing key (``ClientLink(signing=Signing(key))``, MAVLink 2 signing) every frame
  sent is signed and every frame received must be authentic and new: the others are counted
  in ``bad_by_kind`` as unsigned, bad_signature, replay or old_timestamp
  (``simbridge.protocol.signing``) and never reach the state. Without a key, signed frames are
  decoded unchecked and counted in ``signed_seen``, so the client can say why a vehicle
  that signs ignores it.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as M

from offboard.flight.state import (
    MAV_FRAME_LOCAL_NED,
    Freshness,
    ResetTracker,
    freshness,
    unit_quat,
    velocity_ned,
)
from offboard.flight.truth import Home, TruthTrack
from simbridge.protocol.codec import LinkCodec
from simbridge.protocol.extension import Extension
from simbridge.protocol.extension import decode as decode_extension
from simbridge.protocol.px4 import Mode, int_from_float_bits, mode_name
from simbridge.protocol.signing import Signing

MODE_OFFBOARD = (Mode.OFFBOARD.main, Mode.OFFBOARD.sub)
MODE_HOLD = (Mode.AUTO_LOITER.main, Mode.AUTO_LOITER.sub)
MODE_LAND = (Mode.AUTO_LAND.main, Mode.AUTO_LAND.sub)

# plausibility bounds of the vehicle state (far beyond any flight; beyond them it is garbage)
MAX_POS_M = 1.0e6
MAX_VEL_M_S = 1.0e3
MAX_RATE_RAD_S = 1.0e3
QUAT_NORM_TOL = 0.01
MAX_TEXTS = 256
MAX_PARAMS = 4096
REBOOT_BACKSTEP_US = 1_000_000  # offboard.flight.state.REBOOT_BACKSTEP_MS in us


class VehicleView:
    sysid: int | None = None
    compid: int | None = None
    mav_type: int | None = None
    autopilot: int | None = None
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    heartbeat_wall_s: float | None = None
    landed_state: int = 0
    version_seen: bool = False  # an AUTOPILOT_VERSION came
    extension: Extension | None = None  # simbridge's, from AUTOPILOT_VERSION

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    _mode_of: int | None = None  # the custom_mode ``_mode_name`` was named from
    _mode_name: str = ""

    @property
    def mode(self) -> str:
        # asked every tick by the flight loop; named again only when the HEARTBEAT changed it
        cm = self.custom_mode
        if cm != self._mode_of:
            self._mode_name, self._mode_of = mode_name(cm), cm
        return self._mode_name

    @property
    def is_px4_quad(self) -> bool:
        return self.autopilot == M.MAV_AUTOPILOT_PX4 and self.mav_type == M.MAV_TYPE_QUADROTOR


@dataclass
class LinkStats:
    rx_messages: int = 0
    rx_by_type: dict = field(default_factory=dict)
    bad_frames: int = 0  # total of bad_by_kind
    bad_by_kind: dict = field(default_factory=dict)  # codec kinds: garbage, bad_crc, truncated, ...
    rejected: dict = field(
        default_factory=dict
    )  # decoded but refused: foreign_source, non_finite, ...
    lost: int = 0  # sequence gaps of the vehicle's messages
    stale: int = 0  # samples older than (or as old as) the newest of their kind
    reboots: int = 0
    tx_messages: int = 0


def _finite(*vals) -> bool:
    return all(math.isfinite(v) for v in vals)


class ClientLink:
    def __init__(self, sysid: int = 245, compid: int = 190, signing: Signing | None = None):
        self.sysid, self.compid = sysid, compid
        self._tx = M.MAVLink(None, sysid, compid)
        self.signing = signing
        if signing is not None:
            signing.setup(self._tx)
        self._codec = LinkCodec(sysid, compid, signing)
        self.vehicle = VehicleView()
        self.stats = LinkStats()
        self.att_ms: int | None = None
        self.pos_ms: int | None = None
        self.odom_us: int | None = None  # the last ODOMETRY's time_usec
        self.odom_x: np.ndarray | None = None  # its 13-state, mapped past estimator resets
        self.odom_quality: int | None = None
        self.resets = ResetTracker()
        self.truth = TruthTrack()  # HIL_STATE_QUATERNION samples (never the controller's state)
        self.truth_us: int | None = None
        self.truth_stale = 0  # repeated or older truth samples (not in stats: not the state)
        self.home: Home | None = None  # the last HOME_POSITION
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.rates = np.zeros(3)
        self.pos = np.zeros(3)
        self.vel = np.zeros(3)
        self.acks: dict[int, tuple[int, float]] = {}  # command -> (result, wall time)
        self.params: dict[str, float] = {}
        self.statustexts: deque[tuple[float, int, str]] = deque(maxlen=MAX_TEXTS)
        # the vehicle's motor outputs (SERVO_OUTPUT_RAW, PWM 1000..2000, 900 disarmed), for display
        self.motor_pwm: tuple[int, ...] | None = None
        self._seq: dict[tuple[int, int], int] = {}
        self._last_boot_ms: int | None = None

    # -- out -----------------------------------------------------------------------
    @property
    def signed_seen(self) -> int:
        """Frames received with a signature (whether or not we could check it)."""
        return self._codec.signed_seen

    def pack(self, msg) -> bytes:
        if self.signing is not None:
            self.signing.prepare(self._tx)
        buf = bytes(msg.pack(self._tx))
        self._tx.seq = (self._tx.seq + 1) % 256
        self.stats.tx_messages += 1
        return buf

    @property
    def target(self) -> tuple[int, int]:
        return (self.vehicle.sysid or 1, self.vehicle.compid or 1)

    def command_long(self, command: int, *params: float) -> bytes:
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.acks.pop(command, None)
        return self.pack(M.MAVLink_command_long_message(*self.target, command, 0, *p))

    def set_mode(self, main: int, sub: int) -> bytes:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            M.MAV_MODE_FLAG_SAFETY_ARMED if self.vehicle.armed else 0
        )
        return self.command_long(M.MAV_CMD_DO_SET_MODE, base, main, sub)

    def param_read(self, name: str) -> bytes:
        return self.pack(M.MAVLink_param_request_read_message(*self.target, name.encode(), -1))

    def message_interval(self, msg_id: int, hz: float) -> bytes:
        return self.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def rates_setpoint(self, t_ms: int, thrust_norm: float, rates) -> bytes:
        return self.pack(
            M.MAVLink_set_attitude_target_message(
                t_ms & 0xFFFFFFFF,
                *self.target,
                0x80,
                [1.0, 0.0, 0.0, 0.0],
                float(rates[0]),
                float(rates[1]),
                float(rates[2]),
                float(thrust_norm),
            )
        )

    def motors_setpoint(self, t_us: int, u) -> bytes:
        controls = [float(v) for v in u] + [0.0] * (8 - len(u))
        return self.pack(
            M.MAVLink_set_actuator_control_target_message(t_us, 0, *self.target, controls)
        )

    # -- in ------------------------------------------------------------------------
    def receive(self, data: bytes, wall_s: float) -> list:
        """Messages of one datagram that were taken in (those refused are counted, not returned)."""
        s = self.stats
        dec = self._codec.decode(data)
        for kind in dec.errors:
            s.bad_frames += 1
            s.bad_by_kind[kind] = s.bad_by_kind.get(kind, 0) + 1
        out = []
        for m in dec.messages:
            if self._on_message(m, wall_s):
                out.append(m)
        return out

    def _reject(self, kind: str) -> bool:
        r = self.stats.rejected
        r[kind] = r.get(kind, 0) + 1
        return False

    def _on_message(self, m, wall_s: float) -> bool:
        s = self.stats
        t = m.get_type()
        src = (m.get_srcSystem(), m.get_srcComponent())
        v = self.vehicle
        if v.sysid is None:
            if t != "HEARTBEAT" or m.autopilot == M.MAV_AUTOPILOT_INVALID:
                return self._reject("before_vehicle")  # a GCS or a stray packet: not our vehicle
        elif src != (v.sysid, v.compid):
            return self._reject("foreign_source")
        s.rx_messages += 1
        s.rx_by_type[t] = s.rx_by_type.get(t, 0) + 1
        seq = m.get_seq()
        if src in self._seq:
            gap = (seq - self._seq[src] - 1) % 256
            if gap < 128:  # a large "gap" is reordering or a restart, not loss
                s.lost += gap
        self._seq[src] = seq
        if t == "HEARTBEAT":
            v.sysid, v.compid = src
            v.mav_type, v.autopilot = m.type, m.autopilot
            v.base_mode, v.custom_mode, v.system_status = (
                m.base_mode,
                m.custom_mode,
                m.system_status,
            )
            v.heartbeat_wall_s = wall_s
        elif t == "ATTITUDE_QUATERNION":
            q = (m.q1, m.q2, m.q3, m.q4)
            w = (m.rollspeed, m.pitchspeed, m.yawspeed)
            if not _finite(*q, *w):
                return self._reject("non_finite")
            if abs(math.sqrt(sum(c * c for c in q)) - 1.0) >= QUAT_NORM_TOL:
                return self._reject("non_unit_quaternion")
            if max(abs(r) for r in w) > MAX_RATE_RAD_S:
                return self._reject("out_of_range")
            if not self._fresh(self.att_ms, m.time_boot_ms):
                return False
            self.q = unit_quat(q)
            self.rates = np.array(w, dtype=float)
            self.att_ms = m.time_boot_ms
        elif t == "LOCAL_POSITION_NED":
            p, vel = (m.x, m.y, m.z), (m.vx, m.vy, m.vz)
            if not _finite(*p, *vel):
                return self._reject("non_finite")
            if max(abs(c) for c in p) > MAX_POS_M or max(abs(c) for c in vel) > MAX_VEL_M_S:
                return self._reject("out_of_range")
            if not self._fresh(self.pos_ms, m.time_boot_ms):
                return False
            self.pos = np.array(p, dtype=float)
            self.vel = np.array(vel, dtype=float)
            self.pos_ms = m.time_boot_ms
        elif t == "ODOMETRY":
            return self._on_odometry(m)
        elif t == "HIL_STATE_QUATERNION":
            return self._on_truth(m)
        elif t == "HOME_POSITION":
            p = (m.x, m.y, m.z)
            if not _finite(*p):
                return self._reject("non_finite")
            self.home = Home(m.latitude, m.longitude, m.altitude, p)
        elif t == "AUTOPILOT_VERSION":
            v.version_seen = True
            v.extension = decode_extension(m.flight_custom_version, m.middleware_custom_version)
        elif t == "COMMAND_ACK":
            # PX4 addresses an ACK to the commander; 0 (absent extension) is "anyone"
            if m.target_system not in (0, self.sysid) or m.target_component not in (0, self.compid):
                return self._reject("wrong_target")
            self.acks[m.command] = (m.result, wall_s)
        elif t == "PARAM_VALUE":
            name = (
                m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="replace")
            )
            name = name.rstrip("\x00")
            val = m.param_value
            if m.param_type == M.MAV_PARAM_TYPE_INT32:  # PX4: bytewise in the float
                val = float(int_from_float_bits(val))
            elif not math.isfinite(val):
                return self._reject("non_finite")
            if name not in self.params and len(self.params) >= MAX_PARAMS:
                return self._reject("too_many_params")
            self.params[name] = val
        elif t == "STATUSTEXT":
            self.statustexts.append((wall_s, m.severity, m.text))
        elif t == "EXTENDED_SYS_STATE":
            self.vehicle.landed_state = m.landed_state
        elif t == "SERVO_OUTPUT_RAW":
            self.motor_pwm = (m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw)
        return True

    def _on_odometry(self, m) -> bool:
        """One sample of the whole estimate (PX4 >= 1.14 ``streams/ODOMETRY.hpp``). Once per
        lockstep tick, so written in plain floats: the same checks in the same order, the
        same numbers as ``unit_quat`` / ``velocity_ned`` give (one IEEE operation each)."""
        if m.frame_id != MAV_FRAME_LOCAL_NED:
            return self._reject("odometry_frame")
        q0, q1, q2, q3 = m.q
        px, py, pz, vx, vy, vz = m.x, m.y, m.z, m.vx, m.vy, m.vz
        wx, wy, wz = m.rollspeed, m.pitchspeed, m.yawspeed
        # v * 0.0 is 0 for a finite v and nan for inf or nan, so the sum is 0 iff all finite
        if (
            px * 0.0 + py * 0.0 + pz * 0.0 + q0 * 0.0 + q1 * 0.0 + q2 * 0.0 + q3 * 0.0
            + vx * 0.0 + vy * 0.0 + vz * 0.0 + wx * 0.0 + wy * 0.0 + wz * 0.0
        ) != 0.0:  # fmt: skip
            return self._reject("non_finite")
        n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)  # sum()'s order
        if abs(n - 1.0) >= QUAT_NORM_TOL:
            return self._reject("non_unit_quaternion")
        if (
            abs(px) > MAX_POS_M or abs(py) > MAX_POS_M or abs(pz) > MAX_POS_M
            or abs(vx) > MAX_VEL_M_S or abs(vy) > MAX_VEL_M_S or abs(vz) > MAX_VEL_M_S
            or abs(wx) > MAX_RATE_RAD_S or abs(wy) > MAX_RATE_RAD_S or abs(wz) > MAX_RATE_RAD_S
        ):  # fmt: skip
            return self._reject("out_of_range")
        if m.quality < 0:  # MAVLink: -1 = the estimate failed
            return self._reject("odometry_failed")
        qn = (q0 / n, q1 / n, q2 / n, q3 / n)  # unit_quat's numbers
        if m.child_frame_id == MAV_FRAME_LOCAL_NED:
            v_ned = (vx, vy, vz)
        else:
            v_ned = velocity_ned(m.child_frame_id, np.array(qn), (vx, vy, vz))
            if v_ned is None:
                return self._reject("odometry_frame")
        t_us, last = m.time_usec, self.odom_us
        if not (last is not None and t_us > last) and not self._fresh(last, t_us, per_ms=1000):
            return False  # (newer than the last: new, the common case, without the rule's call)
        x = np.array([px, py, pz, *v_ned, *qn, wx, wy, wz], dtype=float)
        self.odom_x = self.resets.take(t_us / 1e6, m.reset_counter, x)
        self.odom_us, self.odom_quality = t_us, m.quality
        return True

    def _on_truth(self, m) -> bool:
        """The simulator's ground truth (PX4 SITL's HIL_STATE_QUATERNION): kept apart from
        the state, as a sample for the report's truth figures; stale ones counted apart
        (``truth_stale``: a vehicle may stream it and answer a request at the same time)."""
        q = tuple(m.attitude_quaternion)
        if not _finite(*q, m.rollspeed, m.pitchspeed, m.yawspeed):
            return self._reject("non_finite")
        if abs(math.sqrt(sum(c * c for c in q)) - 1.0) >= QUAT_NORM_TOL:
            return self._reject("non_unit_quaternion")
        if self.truth_us is not None and m.time_usec <= self.truth_us:
            if m.time_usec < self.truth_us - REBOOT_BACKSTEP_US:
                self.truth, self.truth_us = TruthTrack(), None  # a new boot: a new track
            else:
                self.truth_stale += 1
                return False
        self.truth.add_geo(m.time_usec / 1e6, m.lat, m.lon, m.alt)
        self.truth_us = m.time_usec
        return True

    def motor_speeds(self, curve) -> tuple[float, ...] | None:
        """Rotor speeds (rad/s) from the last SERVO_OUTPUT_RAW through the thrust curve
        (``simbridge.model.thrust_curve.ThrustCurve``); None before one came."""
        if self.motor_pwm is None:
            return None
        return tuple(
            curve.rotor_speed(min(1.0, max(0.0, (pwm - 1000) / 1000.0))) if pwm >= 1000 else 0.0
            for pwm in self.motor_pwm
        )

    def _fresh(self, last: int | None, t: int, per_ms: int = 1) -> bool:
        """Reject stale samples; detect a vehicle reboot (its clock restarts): the client-state
        rule of ``offboard.flight.state``. Stamps in ms (or us: ``per_ms=1000``)."""
        f = freshness(last, t, per_ms)
        if f is Freshness.REBOOT:
            self.stats.reboots += 1
            self.att_ms = self.pos_ms = self.odom_us = None
            self.odom_x = None
            self.resets.clear()
            return True
        if f is Freshness.STALE:
            self.stats.stale += 1
            return False
        return True

    # -- state -----------------------------------------------------------------------
    @property
    def odometry(self) -> bool:
        """The state comes from ODOMETRY (once one arrived: the vehicle streams it)."""
        return self.odom_us is not None

    def state_time(self) -> float | None:
        """The vehicle time (s) ``state()`` would give, without building the state."""
        if self.odom_x is not None:
            return self.odom_us / 1e6
        if self.att_ms is None or self.pos_ms is None:
            return None
        return min(self.att_ms, self.pos_ms) / 1e3

    def state(self) -> tuple[float, np.ndarray] | None:
        """(vehicle time s, 13-state): the last ODOMETRY once one arrived; else once both
        attitude and position have arrived, at the time of the older of the two samples,
        nothing carried forward (the flight's state is ``offboard.flight.state.client_state``)."""
        if self.odom_x is not None:
            return self.odom_us / 1e6, self.odom_x.copy()
        if self.att_ms is None or self.pos_ms is None:
            return None
        x = np.concatenate([self.pos, self.vel, self.q, self.rates])
        return min(self.att_ms, self.pos_ms) / 1e3, x
