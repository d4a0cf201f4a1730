"""Fly a mission over MAVLink: a thin UDP adapter around ``offboard.link.ClientLink`` and the
flight sequence, plus the embedded simbridge child process.

Sequence (as a PX4 offboard user does it): wait for a heartbeat (refuse anything but a PX4
quadrotor) -> read MPC_THR_HOVER and THR_MDL_FAC -> set the attitude and position stream
rates to the loop rate -> start the setpoint stream -> arm -> OFFBOARD (retrying on
TEMPORARILY_REJECTED) -> take off to the start point with the MPC -> the mission -> Hold ->
Land -> wait for the auto-disarm -> report. If the vehicle leaves OFFBOARD by itself
(failsafe, operator), the client stops commanding and says why. Ctrl-C: Hold, Land, exit.

Timing is the vehicle's: the loop ticks every ``quantum_s`` of vehicle time (10 ms), read
from the telemetry timestamps, and the controller runs every ``period_s`` of it (holding
its command in between). In lockstep (see docs/simbridge.md) each setpoint advances the
simulation by one quantum and the client waits for the state stamped at its end, so a run
is deterministic; in real time (any speed factor) ticks follow the telemetry, and ticks the
client could not serve in time are counted as deadline misses.

Impaired links (simbridge ``--link-*``, or a real radio): every command is retried until its
ACK comes (as MAVSDK), parameter reads up to five times, and in real time the stream rates
are read back (GET_MESSAGE_INTERVAL) and set again until they are right. The two loop
streams are set in one datagram, so that they keep one phase (the state is the older of the
two samples). The loop delay is measured with TIMESYNC: a request rides in the datagram of
every ``TIMESYNC_EVERY``-th setpoint with ``ts1`` = the stamp of the state that setpoint was
computed from, and the vehicle answers ``tc1`` = its clock when it arrived, so ``tc1 - ts1``
is the age of the state when the command acts (both links' delays, the client's own time,
in vehicle time, so the speed factor does not matter). Its running median is given to a
controller that can compensate (``set_state_delay``; the controller is then called with
the time the command will act, the state stamp plus that delay), as the in-process runner
does for ``--latency-ms``. Lockstep sends no TIMESYNC: there the delay is zero.

MAVLink 2 signing (``signing_key``): every frame is signed and the vehicle's telemetry must
be authentic (``offboard.link``). A vehicle that signs while the client has no key ignores
the client's unsigned commands; the client notices at its first unanswered request and
stops with a line that says so, instead of retrying blindly. The embedded simbridge gets the
key through its environment (``QUATMPC_SIGNING_KEY``), never its command line.
"""

from __future__ import annotations

import os
import select
import signal
import socket
import struct
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import common as M

from offboard.controllers.base import Command, Controller
from offboard.link import MODE_HOLD, MODE_OFFBOARD, ClientLink
from offboard.logs import record_row, write_csv
from offboard.missions import Mission
from offboard.runner import Flight, FlightPlan, build_report
from simbridge.model import quat
from simbridge.protocol.signing import ENV_VAR, REJECT_KINDS, Signing
from simbridge.model.thrust_curve import ThrustCurve
from simbridge.model.vehicle import VehicleParams

ROOT = Path(__file__).resolve().parent.parent


# PX4's onboard streams the loop does not read (ATTITUDE alone is 100 Hz): off on this link
UNUSED_STREAMS = (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_HIGHRES_IMU, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                  M.MAVLINK_MSG_ID_ODOMETRY, M.MAVLINK_MSG_ID_ALTITUDE, M.MAVLINK_MSG_ID_VFR_HUD,
                  M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED)
TIMESYNC_EVERY = 5  # ticks between TIMESYNC requests (20 Hz at a 10 ms quantum)
DELAY_SAMPLES = 15  # running median over this many TIMESYNC round trips
DELAY_RETUNE_S = 1.0  # vehicle time between two changes of the controller's delay
MAX_EXTRAPOLATE_S = 0.05  # a sample older than the other by more is not carried forward


class FlightError(RuntimeError):
    """The flight could not be flown (refused vehicle, timeouts, denied commands)."""


class VehicleRebooted(FlightError):
    """The vehicle's clock went back under a running flight: a new boot, not ours to command."""


# ---------------------------------------------------------------------------------------
# transport
# ---------------------------------------------------------------------------------------
def parse_url(url: str) -> tuple[str, str, int]:
    """pymavlink-style ``udpin:HOST:PORT`` (listen), ``udp:`` (= udpin), ``udpout:HOST:PORT``."""
    try:
        kind, rest = url.split(":", 1)
        host, port_s = rest.rsplit(":", 1)
        port = int(port_s)
    except ValueError:
        raise FlightError(f"--connect {url!r}: expected udpin:HOST:PORT or udpout:HOST:PORT") from None
    host = host.strip("[]")
    if kind == "udp":
        kind = "udpin"
    if kind not in ("udpin", "udpout") or not (0 <= port <= 65535):
        raise FlightError(f"--connect {url!r}: expected udpin:HOST:PORT or udpout:HOST:PORT")
    return kind, host, port


class UdpTransport:
    """One UDP socket: ``udpin`` binds and answers whoever sent last; ``udpout`` sends first."""

    def __init__(self, url: str):
        kind, host, port = parse_url(url)
        fam = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(fam, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.peer = None
        self.locked = False
        self.foreign = 0  # datagrams from others than the locked peer, dropped
        if kind == "udpin":
            try:
                self.sock.bind((host, port))
            except OSError as e:
                self.sock.close()
                raise FlightError(f"cannot listen on {host}:{port}: {e.strerror}") from None
        else:
            self.peer = (host, port)
            self.sock.bind(("::1" if fam == socket.AF_INET6 else "127.0.0.1", 0))
        self.sock.setblocking(False)

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def send(self, data: bytes) -> None:
        if self.peer is None:
            return  # nobody to answer yet (udpin before the first datagram)
        try:
            self.sock.sendto(data, self.peer)
        except OSError:
            pass  # e.g. ICMP port unreachable; counted by the vehicle side as loss

    def recv(self, timeout_s: float) -> list[bytes]:
        return [d for d, _ in self.recv_from(timeout_s)]

    def recv_from(self, timeout_s: float) -> list[tuple[bytes, tuple]]:
        """Datagrams with their source. Until ``lock`` an ``udpin`` socket answers whoever
        sent last; once locked to the vehicle, datagrams from anyone else are dropped and
        counted in ``foreign`` (another vehicle or a stray sender on the port never becomes
        the one we command)."""
        out = []
        r, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
        if not r:
            return out
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            src = addr[:2]
            if self.locked:
                if src != self.peer:
                    self.foreign += 1
                    continue
            elif self.peer is None or src != self.peer[:2]:
                self.peer = src
            out.append((data, src))
        return out

    def lock(self, addr: tuple) -> None:
        """From now on talk only to ``addr`` (the vehicle)."""
        self.peer, self.locked = tuple(addr[:2]), True

    def close(self) -> None:
        self.sock.close()


class Tlog:
    """MAVLink telemetry log (.tlog): each message prefixed with its time, big-endian us."""

    def __init__(self, path: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.f = open(path, "wb")

    def write(self, msgbuf: bytes) -> None:
        self.f.write(struct.pack(">Q", int(time.time() * 1e6)) + msgbuf)

    def close(self) -> None:
        self.f.close()


# ---------------------------------------------------------------------------------------
# embedded simbridge
# ---------------------------------------------------------------------------------------
def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class EmbeddedSim:
    """A simbridge child process sending its API link to ``api_port`` on loopback."""

    def __init__(self, api_port: int, *, vehicle: str, disturbance: str, seed: int, lockstep: bool,
                 speed_factor: float = 1.0, extra: tuple[str, ...] = (), signing_key: bytes | None = None):
        cmd = [sys.executable, "-m", "simbridge", "--udp", str(_free_udp_port()), "--api-udp", str(api_port),
               "--gcs-local-port", "0", "--api-local-port", "0", "--vehicle", vehicle,
               "--disturbance", disturbance, "--seed", str(seed), *extra]
        cmd += ["--lockstep"] if lockstep else ["--speed-factor", repr(speed_factor)]
        env = dict(os.environ)
        env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
        env.pop(ENV_VAR, None)
        if signing_key is not None:  # the environment, not argv: ps shows argv to every user
            env[ENV_VAR] = signing_key.hex()
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True, env=env, cwd=str(ROOT))
        line = self.proc.stderr.readline()
        if "ready" not in line:
            rest = self.proc.stderr.read() if self.proc.poll() is not None else ""
            self.stop()
            raise FlightError(f"embedded simbridge did not start: {(line + rest).strip()}")

    def stop(self, timeout_s: float = 10.0) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stderr:
            self.proc.stderr.close()
        return self.proc.returncode


# ---------------------------------------------------------------------------------------
# the flight
# ---------------------------------------------------------------------------------------
@dataclass
class LinkFigures:
    deadline_misses: int = 0
    ticks: int = 0
    jitter_ms: list = field(default_factory=list)  # vehicle-time spacing error of control steps
    ctrl_wall_s: list = field(default_factory=list)  # wall-clock instant of each control step
    delay_ms: list = field(default_factory=list)  # TIMESYNC loop delays (state stamp -> command arrival)
    stream_retries: int = 0


class MavlinkFlight:
    def __init__(self, transport: UdpTransport, mission: Mission, controller: Controller,
                 vehicle: VehicleParams, *, lockstep: bool, quantum_s: float = 0.01,
                 disturbance_name: str = "none", seed: int = 0, heartbeat_timeout_s: float = 10.0,
                 progress: Callable[[float], None] | None = None, tlog: Tlog | None = None,
                 csv_path: Path | None = None, wait_timeout_s: float = 5.0, keep_records: bool = False,
                 on_step: Callable | None = None, compensate_delay: bool = True,
                 signing_key: bytes | None = None):
        self.tr, self.mission, self.ctrl, self.vehicle = transport, mission, controller, vehicle
        self.lockstep, self.q = lockstep, quantum_s
        self.dist_name, self.seed = disturbance_name, seed
        self.hb_timeout, self.wait_timeout = heartbeat_timeout_s, wait_timeout_s
        self.progress, self.tlog, self.csv_path = progress, tlog, csv_path
        self.keep_records, self.on_step = keep_records, on_step
        self.records: list = []
        self.link = ClientLink(signing=Signing(signing_key) if signing_key is not None else None)
        self.curve = ThrustCurve.for_vehicle(vehicle)
        self.figs = LinkFigures()
        self._n_ticks = 0
        self._in_loop = False  # True while the MPC flies the vehicle (OFFBOARD): loop figures
        self.rows: list = []
        self.notes: list[str] = []
        self.interrupted = False
        self.compensate_delay = compensate_delay and not lockstep
        self.intervals: dict[int, int] = {}  # MESSAGE_INTERVAL answers: msg id -> us
        self._ts_pending: dict[int, None] = {}  # ts1 of our TIMESYNC requests not yet answered
        self.delay_s: float | None = None  # median loop delay measured
        self.applied_delay_s = 0.0  # what the controller compensates
        self.time_shift_s = 0.0  # the controller is asked for the state stamp + this
        self._delay_set_t = -1e9

    # -- I/O helpers -----------------------------------------------------------------
    def _send(self, data: bytes) -> None:
        self.tr.send(data)
        if self.tlog:
            self.tlog.write(data)

    def _send_together(self, frames: list[bytes]) -> None:
        """Several frames in one datagram: a lossy link delivers all of them or none."""
        self.tr.send(b"".join(frames))
        if self.tlog:
            for f in frames:  # one time stamp per frame, as .tlog readers expect
                self.tlog.write(f)

    def _pump(self, timeout_s: float) -> None:
        now = time.monotonic()
        tr = self.tr
        pairs = tr.recv_from(timeout_s) if hasattr(tr, "recv_from") else [(d, None) for d in tr.recv(timeout_s)]
        for d, src in pairs:
            msgs = self.link.receive(d, now)
            if src is not None and not tr.locked and self.link.vehicle.heartbeat_wall_s is not None:
                tr.lock(src)  # the autopilot ClientLink bound to sent this: only it from now on
            for m in msgs:
                t = m.get_type()
                if t == "MESSAGE_INTERVAL":
                    self.intervals[m.message_id] = m.interval_us
                elif t == "TIMESYNC" and m.tc1 != 0 and m.ts1 in self._ts_pending:
                    del self._ts_pending[m.ts1]  # a duplicate of the answer is not a second sample
                    self.figs.delay_ms.append((m.tc1 - m.ts1) / 1e6)
            if self.tlog:
                for m in msgs:
                    self.tlog.write(bytes(m.get_msgbuf()))

    def _wait(self, cond: Callable[[], bool], timeout_s: float, what: str) -> None:
        end = time.monotonic() + timeout_s
        while not cond():
            left = end - time.monotonic()
            if left <= 0:
                raise FlightError(f"timed out after {timeout_s:g} s waiting for {what}{self._signing_hint()}")
            self._pump(min(left, 0.05))

    def _state(self) -> tuple[float, np.ndarray] | None:
        """(vehicle time s, 13-state). Lockstep: the link's state (both samples stamped at the
        end of the quantum). Real time: stamped by the newer of the attitude and position
        samples, the older one carried forward over the gap (position by its velocity,
        attitude by its rates), so that one lost datagram does not cost the loop a tick; a
        gap over ``MAX_EXTRAPOLATE_S`` falls back to the older stamp."""
        link = self.link
        s = link.state()
        if s is None or self.lockstep or link.att_ms == link.pos_ms:
            return s
        dt = abs(link.att_ms - link.pos_ms) / 1e3
        if dt > MAX_EXTRAPOLATE_S:
            return s
        x = s[1].copy()
        if link.pos_ms < link.att_ms:
            x[0:3] += x[3:6] * dt
        else:
            qn = quat.multiply(x[6:10], np.concatenate([[1.0], 0.5 * dt * x[10:13]]))  # body rates
            x[6:10] = qn / np.linalg.norm(qn)
        return max(link.att_ms, link.pos_ms) / 1e3, x

    def _state_t(self) -> float | None:
        s = self._state()
        return None if s is None else s[0]

    # -- setpoints -------------------------------------------------------------------
    def _setpoint(self, cmd: Command | None, t_s: float) -> bytes:
        t_ms = int(round(t_s * 1e3))
        if self.ctrl.control == "rates":
            if cmd is None:
                return self.link.rates_setpoint(t_ms, 0.0, (0.0, 0.0, 0.0))
            return self.link.rates_setpoint(t_ms, cmd.thrust_norm, cmd.rates_frd_rad_s)
        if cmd is None:
            return self.link.motors_setpoint(t_ms * 1000, [0.0] * 4)
        wmax = self.vehicle.omega_max_rad_s
        u = [self.curve.command((w / wmax) ** 2) for w in cmd.omega_cmd_rad_s]
        return self.link.motors_setpoint(t_ms * 1000, u)

    def _tick(self, cmd: Command | None) -> tuple[float, np.ndarray]:
        """Send one setpoint, then wait for the state of the next tick."""
        t_before = self._state_t()
        sp = self._setpoint(cmd, t_before or 0.0)
        self._n_ticks += 1
        if not self.lockstep and t_before is not None and self._n_ticks % TIMESYNC_EVERY == 0:
            ts1 = int(round(t_before * 1e9))
            if len(self._ts_pending) > 64:  # answers lost: forget the oldest
                del self._ts_pending[next(iter(self._ts_pending))]
            self._ts_pending[ts1] = None
            self._send_together([sp, self.link.pack(M.MAVLink_timesync_message(0, ts1))])
        else:
            self._send(sp)
        target = (t_before or 0.0) + self.q - 5e-4
        boots = self.link.stats.reboots
        self._wait(lambda: (self._state_t() or -1.0) >= target or self.link.stats.reboots != boots,
                   self.wait_timeout, "the next vehicle state")
        if self.link.stats.reboots != boots:
            raise VehicleRebooted(f"vehicle rebooted (its clock went back from {t_before or 0.0:.2f} s): "
                                  "not commanding the new boot")
        t, x = self._state()
        if self._in_loop:  # the control loop's figures (not the idle stream before OFFBOARD)
            self.figs.ticks += 1
            if not self.lockstep and t - target > self.q:
                self.figs.deadline_misses += int((t - target) // self.q)
        return t, x

    def _command(self, data_fn: Callable[[], bytes], command: int, accept=(M.MAV_RESULT_ACCEPTED,),
                 retry_on=(M.MAV_RESULT_TEMPORARILY_REJECTED,), tries: int = 10, spacing_s: float = 0.2,
                 cmd_during: Command | None = None) -> None:
        """Send a command, keep streaming, wait for its ACK; retry while temporarily rejected
        (and, as MAVSDK, when no ACK came within 0.5 s of vehicle time)."""
        for _ in range(tries):
            self._send(data_fn())
            t_sent = self._state_t() or 0.0
            while True:
                ack = self.link.acks.get(command)
                if ack is None and self.lockstep:
                    # the vehicle answers at receipt, without advancing time: wait for the ACK
                    # before ticking, so that the number of ticks (and the run) never depends
                    # on how fast the answer came back
                    self._settle(lambda: command in self.link.acks)
                    ack = self.link.acks.get(command)
                if ack is not None:
                    break
                t, _ = self._tick(cmd_during)
                if t - t_sent > 0.5:
                    break
            if ack is None:
                continue
            if ack[0] in accept:
                return
            if ack[0] not in retry_on:
                raise FlightError(f"command {command} refused: result {ack[0]}{self._last_text()}")
            t0 = self._state_t() or 0.0
            while (self._state_t() or 0.0) - t0 < spacing_s:
                self._tick(cmd_during)
        self._check_signing()
        raise FlightError(f"command {command} not accepted after {tries} tries{self._last_text()}{self._signing_hint()}")

    def _signing_hint(self) -> str:
        """Why the vehicle may not be talking to us, when signing is the reason."""
        link = self.link
        refused = {k: link.stats.bad_by_kind[k] for k in REJECT_KINDS if link.stats.bad_by_kind.get(k)}
        if refused:
            what = ", ".join(f"{v} {k}" for k, v in refused.items())
            if "unsigned" in refused and len(refused) == 1:
                return f"; refused the vehicle's frames ({what}): it does not sign; is its signing key set?"
            return f"; refused the vehicle's frames ({what}): not our signing key?"
        return ""

    def _check_signing(self) -> None:
        """A request went unanswered: if the vehicle signs and we do not, that is why."""
        link = self.link
        if link.signing is None and link.signed_seen:
            raise FlightError("the vehicle signs its messages (MAVLink 2 signing) and ignores our unsigned "
                              "requests: give its key with --signing-key-file PATH or $QUATMPC_SIGNING_KEY"
                              f"{self._last_text()}")

    def _last_text(self) -> str:
        return f" ({self.link.statustexts[-1][2]})" if self.link.statustexts else ""

    # -- the sequence -----------------------------------------------------------------
    def run(self) -> tuple[Flight, int]:
        wall0 = time.perf_counter()
        link = self.link
        self._wait(lambda: link.vehicle.heartbeat_wall_s is not None, self.hb_timeout, "a HEARTBEAT")
        v = link.vehicle
        if not v.is_px4_quad:
            raise FlightError(f"refusing to fly: autopilot {v.autopilot}, type {v.mav_type} is not a PX4 "
                              f"quadrotor (MAV_AUTOPILOT_PX4 = 12, MAV_TYPE_QUADROTOR = 2)")
        # parameters: the thrust curve and hover thrust tell how to scale commands
        for name in ("MPC_THR_HOVER", "THR_MDL_FAC"):
            for _ in range(5):
                self._send(link.param_read(name))
                try:
                    self._wait(lambda: name in link.params, 1.0, f"parameter {name}")
                    break
                except FlightError:
                    self._check_signing()
                    continue
        if "THR_MDL_FAC" in link.params:
            self.curve = ThrustCurve.for_vehicle(self.vehicle, min(1.0, max(0.0, link.params["THR_MDL_FAC"])))
        if "MPC_THR_HOVER" in link.params:
            h = link.params["MPC_THR_HOVER"]
            if 0.02 < h < 0.98:  # max thrust from the vehicle's own hover thrust
                self.ctrl.set_max_thrust(self.vehicle.weight_N / h)
        self._set_streams()
        # the setpoint stream (proof of life) before arming and OFFBOARD, as PX4 requires
        self._send(self._setpoint(None, 0.0))
        self._wait(lambda: link.state() is not None, self.wait_timeout, "attitude and local position")
        t0 = self._state_t()
        while (self._state_t() or 0.0) - t0 < 0.5:
            self._tick(None)
        if not link.vehicle.armed and link.vehicle.mode in ("AUTO_LAND", "AUTO_RTL"):
            # a vehicle left in Land / Return after an earlier flight refuses to arm there (as
            # PX4): Hold first, as a MAVSDK user would
            self._command(lambda: link.set_mode(*MODE_HOLD), M.MAV_CMD_DO_SET_MODE)
            self._wait_mode("AUTO_LOITER")
        if not link.vehicle.armed:
            self._command(lambda: link.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1), M.MAV_CMD_COMPONENT_ARM_DISARM)
        # the take-off plan precomputes its reference (tenths of a second of wall time, longer
        # on a busy machine): before OFFBOARD, where a pause in the stream is harmless; in
        # OFFBOARD it would be COM_OF_LOSS_T / speed factor away from the failsafe
        t, x = self._state()
        self.ctrl.reset()
        self.plan = FlightPlan(self.mission, self.ctrl, x[0:3].copy(), t)
        self._command(lambda: link.set_mode(*MODE_OFFBOARD), M.MAV_CMD_DO_SET_MODE)
        self._wait_mode("OFFBOARD")
        self._in_loop = True
        try:
            exit_code = self._fly(wall0)
        finally:
            self._in_loop = False
        return self._finish(wall0), exit_code

    def _set_streams(self) -> None:
        """The loop's inputs at the loop rate (in lockstep they come at the end of every quantum
        anyway, so their interval streams are off); high-rate streams the controller does not
        read are off on this link. In real time the rates are read back and set again until
        right (an impaired link loses commands and ACKs)."""
        link = self.link
        loop_ids = (M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
        loop_us = -1 if self.lockstep else int(round(self.q * 1e6))
        want = {mid: loop_us for mid in loop_ids} | {mid: -1 for mid in UNUSED_STREAMS}
        for attempt in range(1 if self.lockstep else 8):
            wrong = [mid for mid in want if self.intervals.get(mid) != want[mid]]
            if not wrong:
                return
            if attempt:
                self.figs.stream_retries += 1
            if any(mid in wrong for mid in loop_ids):  # both at once: one datagram, one phase
                self._send_together([link.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, loop_us)
                                     for mid in loop_ids])
            for mid in wrong:
                if mid not in loop_ids:
                    self._send(link.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1))
            if self.lockstep:
                return
            for mid in want:
                self.intervals.pop(mid, None)
            self._send_together([link.command_long(M.MAV_CMD_GET_MESSAGE_INTERVAL, mid) for mid in want])
            try:
                self._wait(lambda: all(mid in self.intervals for mid in want), 0.5, "MESSAGE_INTERVAL")
            except FlightError:
                pass  # some answers lost: what came is checked, the rest asked again
        wrong = [mid for mid in want if self.intervals.get(mid) != want[mid]]
        if wrong:
            self.notes.append(f"stream intervals not confirmed for message ids {wrong}")

    def _measured_delay(self) -> float | None:
        d = self.figs.delay_ms[-DELAY_SAMPLES:]
        return None if not d else max(0.0, float(np.median(d))) / 1e3

    def _retune_delay(self, t: float, first: bool = False) -> None:
        """Give the controller the measured loop delay in whole control periods (below half a
        period nothing changes), at most once per ``DELAY_RETUNE_S``."""
        if not self.compensate_delay:
            return
        d = self._measured_delay()
        if d is None:
            return
        self.delay_s = d
        period = self.ctrl.period_s
        q = round(d / period) * period  # whole control periods, as the controller predicts
        if q != self.applied_delay_s and (first or t - self._delay_set_t >= DELAY_RETUNE_S):
            self.ctrl.set_state_delay(q)
            self.applied_delay_s = q
            self._delay_set_t = t
        self.time_shift_s = q

    def _settle(self, cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
        """Lockstep: wait (wall clock) for an answer the vehicle sends without advancing time."""
        try:
            self._wait(cond, timeout_s, "an answer")
        except FlightError:
            pass  # not answered: the caller ticks and retries as in real time

    def _wait_mode(self, name: str) -> None:
        t0 = self._state_t() or 0.0
        if self.lockstep:  # the mode change's HEARTBEAT goes out at once
            self._settle(lambda: self.link.vehicle.mode == name)
        while self.link.vehicle.mode != name:
            t, _ = self._tick(None)
            if t - t0 > 3.0:
                raise FlightError(f"vehicle did not enter {name} (mode {self.link.vehicle.mode})")

    def _fly(self, wall0: float) -> int:
        link, ctrl = self.link, self.ctrl
        t, x = self._state()
        self._retune_delay(t, first=True)
        plan = self.plan
        every = max(1, int(round(ctrl.period_s / self.q)))
        self.solve_times, self.saturated, self.fallbacks = [], 0, 0
        self.t_first = t
        cmd = None
        k = 0
        last_ctrl_t = None
        exit_code = 0
        try:
            while True:
                if link.vehicle.mode != "OFFBOARD" or not link.vehicle.armed:
                    why = self._last_text()
                    plan.abort = f"vehicle left OFFBOARD (now {link.vehicle.mode}, armed {link.vehicle.armed}){why}"
                    return 3  # stop commanding: the vehicle (or its operator) took over
                if k % every == 0:
                    if not plan.control_tick(t, x):
                        break
                    # wall-clock instant of each control step (jitter), and vehicle time (skips)
                    self.figs.ctrl_wall_s.append(time.perf_counter())
                    if last_ctrl_t is not None:
                        self.figs.jitter_ms.append(abs((t - last_ctrl_t) - ctrl.period_s) * 1e3)
                    last_ctrl_t = t
                    self._retune_delay(t)
                    # the command acts once the loop delay is over: ask for that instant
                    cmd = ctrl.update(t + self.time_shift_s, x, plan.ref)
                    self.solve_times.append(cmd.solve_time_s)
                    self.saturated += int(cmd.saturated)
                    self.fallbacks += int(cmd.status != "ok")
                    if self.csv_path is not None:
                        self.rows.append(record_row(plan.mission_time(t), "mission" if plan.phase == "mission" else "takeoff",
                                                    x, plan.ref.sample(t), cmd))
                    if self.keep_records or self.on_step is not None:
                        rp = plan.ref.sample(t)
                        if self.keep_records:
                            from offboard.runner import ControlRecord

                            self.records.append(ControlRecord(plan.mission_time(t), x.copy(), rp, cmd))
                        if self.on_step is not None:
                            self.on_step(plan.mission_time(t), x, rp, cmd, self.link)
                    if self.progress is not None and plan.phase == "mission":
                        self.progress(plan.mission_time(t) / self.mission.duration_s)
                if not plan.log_tick(t, x):
                    break
                t, x = self._tick(cmd)
                k += 1
        except KeyboardInterrupt:
            self.interrupted = True
            plan.abort = "interrupted (Ctrl-C): Hold, then Land"
            exit_code = 130
        except VehicleRebooted as e:  # a new vehicle: say so, command nothing, report
            plan.abort = str(e)
            self.t_last = t
            return 3
        self.t_last = t
        self._hold_and_land()
        if plan.abort and exit_code == 0:
            exit_code = 1
        return exit_code

    def _hold_and_land(self) -> None:
        link = self.link
        try:
            self._command(lambda: link.set_mode(*MODE_HOLD), M.MAV_CMD_DO_SET_MODE, tries=5)
            self._command(lambda: link.command_long(M.MAV_CMD_NAV_LAND), M.MAV_CMD_NAV_LAND, tries=5)
            t0 = self._state_t() or 0.0
            while link.vehicle.armed:
                t, _ = self._tick(None)  # keeps lockstep time moving; ignored outside OFFBOARD
                if t - t0 > 60.0:
                    self.notes.append("vehicle did not disarm within 60 s of landing")
                    break
        except FlightError as e:
            self.notes.append(f"landing: {e}")

    def _finish(self, wall0: float) -> Flight:
        wall = time.perf_counter() - wall0
        sim = (self.t_last - self.t_first) if hasattr(self, "t_last") else 0.0
        report = build_report(self.plan, self.ctrl, transport="mavlink", disturbance_name=self.dist_name,
                              seed=self.seed, sim_time_s=sim, wall_time_s=wall, solve_times=self.solve_times,
                              saturated=self.saturated, fallbacks=self.fallbacks, vehicle_name=self.vehicle.name)
        s = self.link.stats
        # loop jitter: how far the wall-clock interval between control steps strays from its
        # median (the period / speed factor at real time); p99 over the flight
        w = np.diff(np.array(self.figs.ctrl_wall_s))
        jit = np.abs(w - np.median(w)) * 1e3 if len(w) else np.zeros(1)
        skipped = np.array(self.figs.jitter_ms) if self.figs.jitter_ms else np.zeros(1)
        report["link"] = {
            "lockstep": self.lockstep,
            "signing": self.link.signing is not None,
            "messages_received": s.rx_messages,
            "messages_sent": s.tx_messages,
            "messages_lost": s.lost,
            "bad_frames": s.bad_frames,
            "bad_frames_by_kind": dict(s.bad_by_kind),  # what the codec refused (garbage, bad_crc, ...)
            "rejected_by_kind": dict(s.rejected),  # decoded but refused (foreign_source, non_finite, ...)
            "stale_samples": s.stale,
            "vehicle_reboots": s.reboots,
            "loop_jitter_p99_ms": float(np.percentile(jit, 99)),
            "loop_period_median_ms": float(np.median(w) * 1e3) if len(w) else float("nan"),
            "vehicle_time_jitter_p99_ms": float(np.percentile(skipped, 99)),
            "deadline_misses": self.figs.deadline_misses,
            "deadline_miss_pct": 100.0 * self.figs.deadline_misses / max(1, self.figs.ticks),
            "foreign_datagrams": getattr(self.tr, "foreign", 0),
            "ticks": self.figs.ticks,
            "loop_delay_ms": (None if not self.figs.delay_ms else
                              {"median": float(np.median(self.figs.delay_ms)),
                               "p95": float(np.percentile(self.figs.delay_ms, 95)),
                               "samples": len(self.figs.delay_ms)}),
            "delay_compensated_ms": 1e3 * self.applied_delay_s,
            "stream_retries": self.figs.stream_retries,
        }
        report["vehicle_landed_disarmed"] = not self.link.vehicle.armed
        if self.notes:
            report["notes"] = self.notes
        if self.csv_path is not None:
            write_csv(self.csv_path, self.rows)
            report["log_csv"] = str(self.csv_path)
        return Flight(report, self.plan.log, self.records)


def probe_heartbeat(url: str, timeout_s: float) -> bool:
    """Is a vehicle sending heartbeats to ``url`` (udpin) right now?"""
    try:
        tr = UdpTransport(url)
    except FlightError:
        return False
    link = ClientLink()
    end = time.monotonic() + timeout_s
    try:
        while time.monotonic() < end:
            for d in tr.recv(min(0.1, end - time.monotonic())):
                link.receive(d, time.monotonic())
            if link.vehicle.heartbeat_wall_s is not None:
                return True
        return False
    finally:
        tr.close()
