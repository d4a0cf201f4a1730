"""What the vehicle says about its own health, as the client last heard it: the sensor health
bits of SYS_STATUS, the estimator's solution flags of ESTIMATOR_STATUS, the battery of
BATTERY_STATUS and SYS_STATUS, and the newest vehicle time stamp of any telemetry. Sans-IO:
``on_message(m)`` for every message the link took in; the pre-flight checks
(``offboard.flight.preflight``) and the in-flight guard (``offboard.flight.guard``) read it.

PX4's meaning of the fields:

* SYS_STATUS (``src/modules/mavlink/streams/SYS_STATUS.hpp`` ``fillOutComponent``): a sensor
  bit is *enabled* when present or required but missing, *healthy* when no arming-check or
  health error or warning names its component; the attitude estimate is reported as
  MAV_SYS_STATUS_AHRS and ATTITUDE_STABILIZATION, the local position estimate as
  XY_POSITION_CONTROL; ``battery_remaining`` is the lowest connected battery's, -1 unknown.
* ESTIMATOR_STATUS (``streams/ESTIMATOR_STATUS.hpp``): ``flags`` is the primary EKF's
  ``estimator_status.solution_status_flags``; ``time_usec`` the vehicle's boot time.
* BATTERY_STATUS (``streams/BATTERY_STATUS.hpp``): ``battery_remaining`` in %, -1 unknown.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as M

# the sensors the client's flight needs healthy when the vehicle reports them enabled: the
# IMU, the attitude estimate and the local position estimate (GPS, magnetometer, RC may be
# absent or unhealthy on an indoor offboard set-up without costing the client anything)
REQUIRED_SENSORS = {
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO: "gyro",
    M.MAV_SYS_STATUS_SENSOR_3D_ACCEL: "accelerometer",
    M.MAV_SYS_STATUS_AHRS: "attitude estimate (AHRS)",
    M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL: "local position estimate",
}
# the estimator outputs the MPC reads: attitude, velocity, local position (horizontal
# relative, vertical); ESTIMATOR_ACCEL_ERROR makes them all suspect
ESTIMATOR_NEEDED = {
    M.ESTIMATOR_ATTITUDE: "attitude",
    M.ESTIMATOR_VELOCITY_HORIZ: "horizontal velocity",
    M.ESTIMATOR_VELOCITY_VERT: "vertical velocity",
    M.ESTIMATOR_POS_HORIZ_REL: "horizontal position",
    M.ESTIMATOR_POS_VERT_ABS: "vertical position",
}
ESTIMATOR_ERRORS = {M.ESTIMATOR_ACCEL_ERROR: "accelerometer error"}
# a time stamp this far behind the newest is a new boot (as the link's REBOOT_BACKSTEP_MS)
BACKSTEP_S = 1.0
# telemetry whose stamp is the vehicle's boot time: (message type, field, seconds per unit)
STAMPED = {
    "ATTITUDE_QUATERNION": ("time_boot_ms", 1e-3),
    "LOCAL_POSITION_NED": ("time_boot_ms", 1e-3),
    "ATTITUDE": ("time_boot_ms", 1e-3),
    "SYSTEM_TIME": ("time_boot_ms", 1e-3),
    "ESTIMATOR_STATUS": ("time_usec", 1e-6),
    "HIGHRES_IMU": ("time_usec", 1e-6),
}
HEALTH_MESSAGES = ("SYS_STATUS", "ESTIMATOR_STATUS", "EXTENDED_SYS_STATE")
# PX4 streams ESTIMATOR_STATUS at 0.5-1 Hz (``mavlink_main.cpp``, by link mode): the client
# asks for 5 Hz (MAV_CMD_SET_MESSAGE_INTERVAL), so the guard sees an invalid estimate within
# 0.2 s; the others keep PX4's rates (SYS_STATUS, EXTENDED_SYS_STATE 5 Hz)
HEALTH_INTERVALS_US = {M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 200_000}


@dataclass
class VehicleHealth:
    """The last health the vehicle reported (None: not heard yet)."""

    sensors_enabled: int | None = None
    sensors_health: int = 0
    sys_battery_pct: int | None = None  # SYS_STATUS battery_remaining (None: -1 or not heard)
    battery_pct: int | None = None  # BATTERY_STATUS battery_remaining
    estimator_flags: int | None = None
    newest_time_s: float | None = None  # the newest vehicle time stamp of any telemetry
    heard: frozenset = frozenset()  # message types heard (of HEALTH_MESSAGES)
    _problems_of: int | None = field(default=None, repr=False, compare=False)
    _problems: list = field(default_factory=list, repr=False, compare=False)

    def on_message(self, m) -> None:
        t = m.get_type()
        if t in HEALTH_MESSAGES and t not in self.heard:
            self.heard = self.heard | {t}
        if t == "SYS_STATUS":
            self.sensors_enabled = m.onboard_control_sensors_enabled
            self.sensors_health = m.onboard_control_sensors_health
            self.sys_battery_pct = m.battery_remaining if m.battery_remaining >= 0 else None
        elif t == "BATTERY_STATUS":
            self.battery_pct = m.battery_remaining if m.battery_remaining >= 0 else None
        elif t == "ESTIMATOR_STATUS":
            self.estimator_flags = m.flags
        stamp = STAMPED.get(t)
        if stamp is not None:
            s = getattr(m, stamp[0]) * stamp[1]
            if self.newest_time_s is None or s > self.newest_time_s:
                self.newest_time_s = s
            elif s < self.newest_time_s - BACKSTEP_S:  # a new boot: its clock from now on
                self.newest_time_s = s

    @property
    def battery_remaining_pct(self) -> int | None:
        """The lower of what BATTERY_STATUS and SYS_STATUS say (PX4's SYS_STATUS already gives
        the lowest battery); None when neither knows."""
        known = [p for p in (self.battery_pct, self.sys_battery_pct) if p is not None]
        return min(known) if known else None

    def unhealthy_sensors(self) -> list[str]:
        """The required sensors the vehicle reports enabled but not healthy."""
        if self.sensors_enabled is None:
            return []
        return [
            name
            for bit, name in REQUIRED_SENSORS.items()
            if self.sensors_enabled & bit and not self.sensors_health & bit
        ]

    def estimator_problems(self) -> list[str]:
        """What is wrong with the estimate the MPC reads ([] when valid or not heard)."""
        f = self.estimator_flags
        if f is None:
            return []
        if f != self._problems_of:  # asked every tick; the flags change seldom
            bad = [f"no valid {name}" for bit, name in ESTIMATOR_NEEDED.items() if not f & bit]
            self._problems = bad + [name for bit, name in ESTIMATOR_ERRORS.items() if f & bit]
            self._problems_of = f
        return list(self._problems)
