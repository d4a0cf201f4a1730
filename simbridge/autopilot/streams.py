"""Telemetry streams: PX4's rate tables per link, the scheduler, and the MAVLink commands
that shape them (PX4 ``src/modules/mavlink/mavlink_main.cpp``: default rates per mode;
``mavlink_receiver.cpp``: MAV_CMD_SET/GET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_MESSAGE). The
messages themselves are built by ``simbridge.autopilot.messages``.

HIL_STATE_QUATERNION (the simulator's ground truth, ``messages.hil_state_quaternion``) is a
stream of no link by default, as in PX4 SITL, where ``mavlink stream -s HIL_STATE_QUATERNION``
turns it on (``init.d-posix/px4-rc.mavlink`` does, at 25 Hz, for the SIH display link);
a client turns it on with SET_MESSAGE_INTERVAL or asks for one with REQUEST_MESSAGE like any
other stream, and ``simbridge --groundtruth`` streams it on the API link from the start
(``GROUNDTRUTH_HZ``).
"""

from __future__ import annotations

from collections.abc import Callable

from pymavlink.dialects.v20 import common as M

from . import messages
from .messages import BUILDERS, STREAM_IDS, Snapshot
from .outbox import GCS, LINKS, Outbox
from .receiver import finite
from .state import VehicleState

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
GROUNDTRUTH_HZ = 50.0  # simbridge --groundtruth: the API link's rate of HIL_STATE_QUATERNION
MAX_INTERVAL_US = 2**31 - 1  # MESSAGE_INTERVAL.interval_us is int32


class Streams:
    """Per link, message id -> [interval_us, next_due_us]. ``measure()`` gives the snapshot
    with the measured state (refreshed), ``snapshot`` the one without (HEARTBEAT, home)."""

    def __init__(
        self,
        clock: VehicleState,
        dt_us: int,
        outbox: Outbox,
        snapshot: Snapshot,
        measure: Callable[[], Snapshot],
    ):
        self.clock, self.dt_us, self.outbox = clock, dt_us, outbox
        self.snapshot, self.measure = snapshot, measure
        self.streams: list[dict[int, list[int]]] = [{}, {}]
        self.defaults = (
            {STREAM_IDS[k]: v for k, v in GCS_RATES_HZ.items()},
            {STREAM_IDS[k]: v for k, v in API_RATES_HZ.items()},
        )
        for link in LINKS:
            for mid, hz in self.defaults[link].items():
                self.streams[link][mid] = [int(round(1e6 / hz)), 0]
        self.next_due = 0
        # the last message of each stream sent on each link: frozen-time keepalives repeat
        # them, so that no news (a mode, arming, the landed state) comes with the wall clock
        self.last_sent: list[dict[int, object]] = [{}, {}]

    def enable_default(self, link: int, mid: int, hz: float) -> None:
        """Make ``mid`` a default stream of ``link`` at ``hz`` (``simbridge --groundtruth``:
        HIL_STATE_QUATERNION on the API link); SET_MESSAGE_INTERVAL 0 then restores this."""
        self.defaults[link][mid] = hz
        self.streams[link][mid] = [int(round(1e6 / hz)), self.clock.time_us]
        self.next_due = min(self.next_due, self.clock.time_us)

    # ------------------------------------------------------------------ schedule
    def run(self, gcs_heard: bool) -> None:
        """Send every stream due now (called when ``next_due`` is reached)."""
        due = self._due(self.clock.time_us, gcs_heard)
        if not due:
            return
        snap = self.measure()
        for link, mid in due:
            msg = BUILDERS[mid](snap)
            self.last_sent[link][mid] = msg
            self.outbox.emit(link, msg)

    def heartbeat(self, link: int):
        """The HEARTBEAT a keepalive sends: the last one streamed (a mode change or arming shows
        only in the 1 Hz stream of vehicle time, as PX4's HEARTBEAT.hpp, never earlier in a
        wall-clock keepalive: in lockstep a run must not depend on when those come)."""
        last = self.last_sent[link].get(M.MAVLINK_MSG_ID_HEARTBEAT)
        return last if last is not None else messages.heartbeat(self.snapshot)

    def all_enabled(self) -> None:
        """One of each enabled stream on each link (lockstep idle keepalive): the last one
        streamed, or, for a stream that has sent nothing yet, one built now. Like HEARTBEAT,
        no stream tells news in a wall-clock keepalive: EXTENDED_SYS_STATE's landed state or
        SYS_STATUS built at the frozen time would reach a loaded client before the stream of
        vehicle time sends them, and the flight would end a tick earlier (seen once: the step
        mission 5799 ticks against 5800 under load)."""
        snap = None
        for link in LINKS:
            for mid, st in self.streams[link].items():
                if st[0] > 0:
                    msg = self.last_sent[link].get(mid)
                    if msg is None:
                        snap = snap or self.measure()
                        msg = BUILDERS[mid](snap)
                    self.outbox.emit(link, msg)

    def _due(self, now: int, gcs_heard: bool) -> list[tuple[int, int]]:
        """The (link, message id) pairs due now, in order; advances the schedule."""
        out = []
        nxt = now + 10_000_000
        for link in LINKS:
            # Until a ground station has spoken on the GCS link only HEARTBEAT goes out there
            # (QGC and MAVProxy answer heartbeats, then get every stream); PX4 streams blindly,
            # which costs the encoding of ~200 messages/s that nobody reads.
            quiet = link == GCS and not gcs_heard
            for mid, st in self.streams[link].items():
                interval = st[0]
                if interval <= 0:
                    continue
                if st[1] <= now:
                    if not quiet or mid == M.MAVLINK_MSG_ID_HEARTBEAT:
                        out.append((link, mid))
                    # keep the schedule without drift; skip missed slots after a long gap
                    st[1] += interval
                    if st[1] <= now:
                        st[1] = now + interval
                nxt = min(nxt, st[1])
        self.next_due = nxt
        return out

    # ------------------------------------------------------------------ commands
    def cmd_set_message_interval(self, link: int, p: list, followups: list) -> int:
        """param1 message id, param2 interval: -1 off, 0 default, else us (HEARTBEAT fixed)."""
        if not finite(p[0], p[1]):
            self.outbox.reject("bad_command_param", "SET_MESSAGE_INTERVAL: non-finite parameter")
            return M.MAV_RESULT_DENIED
        mid, interval = int(p[0]), p[1]
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT or mid not in BUILDERS:
            return M.MAV_RESULT_FAILED
        if interval > MAX_INTERVAL_US:
            self.outbox.reject(
                "bad_command_param", f"SET_MESSAGE_INTERVAL: interval {interval:g} us too long"
            )
            return M.MAV_RESULT_DENIED
        now = self.clock.time_us
        streams = self.streams[link]
        if interval == -1:
            streams.setdefault(mid, [0, 0])[0] = 0
        elif interval == 0:
            hz = self.defaults[link].get(mid, 0.0)
            streams[mid] = [int(round(1e6 / hz)) if hz else 0, now]
        elif interval > 0:
            streams[mid] = [max(int(interval), self.dt_us), now]
        else:
            return M.MAV_RESULT_DENIED
        self.next_due = now
        return M.MAV_RESULT_ACCEPTED

    def cmd_get_message_interval(self, link: int, p: list, followups: list) -> int:
        """MESSAGE_INTERVAL.interval_us: -1 off, 0 unknown message, else the period."""
        if not finite(p[0]) or not 0 <= p[0] <= 0xFFFF:  # MESSAGE_INTERVAL.message_id: uint16
            self.outbox.reject("bad_command_param", "GET_MESSAGE_INTERVAL: bad message id")
            return M.MAV_RESULT_DENIED
        mid = int(p[0])
        st = self.streams[link].get(mid)
        interval = -1 if (st is None or st[0] == 0) else st[0]
        if mid not in BUILDERS:
            interval = 0
        followups.append(M.MAVLink_message_interval_message(mid, interval))
        return M.MAV_RESULT_ACCEPTED

    def cmd_request_message(self, link: int, p: list, followups: list) -> int:
        if not finite(p[0]):
            self.outbox.reject("bad_command_param", "REQUEST_MESSAGE: non-finite message id")
            return M.MAV_RESULT_DENIED
        mid = int(p[0])
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            followups.append(messages.autopilot_version(self.snapshot))
        elif mid == messages.ProtocolVersion.id:  # QGC asks for it on connect
            followups.append(messages.protocol_version(self.snapshot))
        elif mid in BUILDERS:
            followups.append(BUILDERS[mid](self.measure()))
        else:
            return M.MAV_RESULT_DENIED
        return M.MAV_RESULT_ACCEPTED

    def cmd_request_protocol_version(self, link: int, p: list, followups: list) -> int:
        """MAV_CMD_REQUEST_PROTOCOL_VERSION (519): ACCEPTED, then PROTOCOL_VERSION (PX4
        ``mavlink_receiver.cpp`` -> ``Mavlink::send_protocol_version``)."""
        followups.append(messages.protocol_version(self.snapshot))
        return M.MAV_RESULT_ACCEPTED

    def cmd_request_autopilot_capabilities(self, link: int, p: list, followups: list) -> int:
        followups.append(messages.autopilot_version(self.snapshot))
        return M.MAV_RESULT_ACCEPTED

    def cmd_get_home_position(self, link: int, p: list, followups: list) -> int:
        followups.append(messages.home_position(self.snapshot))
        return M.MAV_RESULT_ACCEPTED
