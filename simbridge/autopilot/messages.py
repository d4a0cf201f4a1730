"""One builder per telemetry message over a ``Snapshot`` of the state records (PX4
``src/modules/mavlink/streams/*.hpp``): snapshot in, pymavlink message out, nothing else.
``BUILDERS`` maps each stream's message id to its builder; ``STREAM_IDS`` names them.

Longer than most modules (20 small builders and their constants): splitting it would only
separate messages that are read together.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as M

from ..model.quat import to_body, to_euler, yaw_of
from ..protocol.extension import SIMBRIDGE_ID, encode_record
from ..protocol.px4 import Mode
from .geo import EARTH_R_M, geo, ned_of  # noqa: F401 - the one map (geo.py), named here too
from .position_control import NAN
from .state import (
    ArmingState,
    CommanderState,
    ControlState,
    LandState,
    NavigatorState,
    VehicleState,
)

STREAM_NAMES_ORDER = (
    "HEARTBEAT",
    "SYS_STATUS",
    "SYSTEM_TIME",
    "GPS_RAW_INT",
    "ATTITUDE",
    "ATTITUDE_QUATERNION",
    "LOCAL_POSITION_NED",
    "GLOBAL_POSITION_INT",
    "SERVO_OUTPUT_RAW",
    "VFR_HUD",
    "ATTITUDE_TARGET",
    "POSITION_TARGET_LOCAL_NED",
    "HIGHRES_IMU",
    "TIMESYNC",
    "ALTITUDE",
    "ODOMETRY",
    "BATTERY_STATUS",
    "ESTIMATOR_STATUS",
    "EXTENDED_SYS_STATE",
    "HOME_POSITION",
    "HIL_STATE_QUATERNION",
    # streams of no link by default that MAVSDK's set_rate_* asks for (issue 13)
    "RC_CHANNELS",
    "SCALED_IMU",
    "ACTUATOR_OUTPUT_STATUS",
)
STREAM_IDS = {name: getattr(M, "MAVLINK_MSG_ID_" + name) for name in STREAM_NAMES_ORDER}
STREAM_NAMES = {v: k for k, v in STREAM_IDS.items()}
STANDARD_G_M_S2 = 9.80665  # 1 G of MAVLink's mG fields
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
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT  # issue 13 (receiver.py)
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # "1.15.0 official", PX4 encoding


@dataclass(frozen=True)
class Site:
    """What never changes for one vehicle: its ids and where (and when) it is."""

    sysid: int
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float
    unix_time_origin_us: int
    gravity_m_s2: float


@dataclass
class Snapshot:
    """What the builders read: the shared records (by reference), the measured state
    ``meas`` (truth, or delayed + noisy truth) and the commander's pre-arm verdict."""

    site: Site
    vs: VehicleState
    arming: ArmingState
    land: LandState
    cmdr: CommanderState
    nav: NavigatorState
    ctl: ControlState
    battery_low: Callable[[], bool]
    prearm_ok: Callable[[], bool]
    meas: np.ndarray | None = None
    reset_counter: int = 0  # the estimate's resets (ODOMETRY.reset_counter; simbridge.sensors)
    lockstep_step_us: int = 0  # the lockstep quantum the endpoint runs (0: real time)
    # how old ``meas`` is (the telemetry latency): the estimate's messages carry its sample
    # time, as PX4's EKF2 outputs carry ``timestamp_sample``, so a client can measure the age
    meas_age_us: int = 0

    @property
    def meas_time_us(self) -> int:
        """The sample time of ``meas`` (us since boot)."""
        return self.vs.time_us - self.meas_age_us


def base_mode(s: Snapshot) -> int:
    b = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if s.arming.armed:
        b |= M.MAV_MODE_FLAG_SAFETY_ARMED
    m = s.cmdr.mode
    guided = M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
    if m in AUTO_MODES or m is Mode.OFFBOARD:
        b |= M.MAV_MODE_FLAG_AUTO_ENABLED | guided
    elif m in (Mode.POSCTL, Mode.ORBIT):
        b |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | guided
    elif m in (Mode.ALTCTL, Mode.STABILIZED, Mode.MANUAL):
        b |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    else:
        b |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    return b


def system_status(s: Snapshot) -> int:
    if s.cmdr.failsafe is not None:
        return M.MAV_STATE_CRITICAL
    return M.MAV_STATE_ACTIVE if s.arming.armed else M.MAV_STATE_STANDBY


def heartbeat(s: Snapshot):
    return M.MAVLink_heartbeat_message(
        M.MAV_TYPE_QUADROTOR,
        M.MAV_AUTOPILOT_PX4,
        base_mode(s),
        s.cmdr.mode.custom_mode,
        system_status(s),
        3,
    )


def _ms(s: Snapshot) -> int:
    return (s.vs.time_us // 1000) & 0xFFFFFFFF


def _meas_ms(s: Snapshot) -> int:
    """``time_boot_ms`` of a message of the estimate: its sample time."""
    return (s.meas_time_us // 1000) & 0xFFFFFFFF


def battery_readings(s: Snapshot) -> tuple[int, int, int]:
    cells = 4
    bat = s.vs.battery
    v = cells * (3.6 + (4.05 - 3.6) * bat)
    amps = 1.0 + 40.0 * s.ctl.thrust_sp if s.arming.armed else 0.5
    return int(v * 1000), int(amps * 100), int(math.ceil(bat * 100))


def sys_status(s: Snapshot):
    health = SENSORS
    if s.battery_low():
        health &= ~M.MAV_SYS_STATUS_SENSOR_BATTERY
    if s.prearm_ok():
        health |= PREARM
    v_mv, cur_ca, pct = battery_readings(s)
    present = SENSORS | PREARM
    return M.MAVLink_sys_status_message(
        present, present, health, 50, v_mv, cur_ca, pct, 0, 0, 0, 0, 0, 0
    )


def battery_status(s: Snapshot):
    v_mv, cur_ca, pct = battery_readings(s)
    voltages = [min(v_mv, 65534)] + [65535] * 9
    used_mah = int((1.0 - s.vs.battery) * 5000)
    return M.MAVLink_battery_status_message(
        0,
        M.MAV_BATTERY_FUNCTION_ALL,
        M.MAV_BATTERY_TYPE_LIPO,
        2500,
        voltages,
        cur_ca,
        used_mah,
        -1,
        pct,
    )


def extended_sys_state(s: Snapshot):
    mode = s.cmdr.mode
    if s.land.landed:
        ls = M.MAV_LANDED_STATE_ON_GROUND
    elif mode is Mode.AUTO_TAKEOFF:
        ls = M.MAV_LANDED_STATE_TAKEOFF
    elif mode is Mode.AUTO_LAND or (mode is Mode.AUTO_RTL and s.nav.rtl_phase == "land"):
        ls = M.MAV_LANDED_STATE_LANDING
    else:
        ls = M.MAV_LANDED_STATE_IN_AIR
    return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, ls)


def _q(m) -> tuple[float, float, float, float]:
    return float(m[6]), float(m[7]), float(m[8]), float(m[9])


def attitude(s: Snapshot):
    m = s.meas
    roll, pitch, yaw = to_euler(_q(m))
    return M.MAVLink_attitude_message(
        _meas_ms(s), roll, pitch, yaw, float(m[10]), float(m[11]), float(m[12])
    )


def attitude_quaternion(s: Snapshot):
    m = s.meas
    return M.MAVLink_attitude_quaternion_message(
        _meas_ms(s), *_q(m), float(m[10]), float(m[11]), float(m[12]), [0.0] * 4
    )


def local_position_ned(s: Snapshot):
    m = s.meas
    return M.MAVLink_local_position_ned_message(
        _meas_ms(s), float(m[0]), float(m[1]), float(m[2]), float(m[3]), float(m[4]), float(m[5])
    )


def _cm(v) -> int:
    return max(-32768, min(32767, int(round(float(v) * 100))))


def global_position_int(s: Snapshot):
    m = s.meas
    lat, lon, alt = geo(s.site, float(m[0]), float(m[1]), float(m[2]))
    rel = int(round((s.vs.home_ned[2] - float(m[2])) * 1000))
    yaw = yaw_of(tuple(m[6:10]))
    hdg = int(round(math.degrees(yaw) % 360.0 * 100)) % 36000
    return M.MAVLink_global_position_int_message(
        _meas_ms(s), lat, lon, alt, rel, _cm(m[3]), _cm(m[4]), _cm(m[5]), hdg
    )


def gps_raw_int(s: Snapshot):
    m = s.meas
    lat, lon, alt = geo(s.site, float(m[0]), float(m[1]), float(m[2]))
    vel = int(round(math.hypot(float(m[3]), float(m[4])) * 100))
    cog = int(round(math.degrees(math.atan2(float(m[4]), float(m[3]))) % 360.0 * 100)) % 36000
    return M.MAVLink_gps_raw_int_message(
        s.vs.time_us, M.GPS_FIX_TYPE_3D_FIX, lat, lon, alt, 70, 100, vel, cog, 12
    )


MAG_NED_GAUSS = (0.21, 0.01, 0.43)  # earth field at the SITL home


def highres_imu(s: Snapshot):
    m = s.meas
    ax, ay, az = s.vs.acc_ned
    q = _q(m)
    # specific force in body FRD: R^T (a - g); the earth field rotated into the body frame
    bx, by, bz = to_body(q, (ax, ay, az - s.site.gravity_m_s2))
    mx, my, mz = to_body(q, MAG_NED_GAUSS)
    alt = s.site.home_alt_m - float(m[2])
    p_hpa = 1013.25 * (1 - 2.25577e-5 * alt) ** 5.25588
    return M.MAVLink_highres_imu_message(
        s.vs.time_us,
        bx,
        by,
        bz,
        float(m[10]),
        float(m[11]),
        float(m[12]),
        mx,
        my,
        mz,
        p_hpa,
        0.0,
        alt,
        20.0,
        0x1FFF,
        0,
    )


ODOMETRY_QUALITY = 100  # MAVLink: 0 unknown, 1 worst .. 100 best, -1 failed (truth: best)


def odometry(s: Snapshot):
    """PX4 >= 1.14 ODOMETRY (``streams/ODOMETRY.hpp`` ``MavlinkStreamOdometry::send``): one
    sample of the estimate, ``time_usec`` its sample time (us since boot), pose in LOCAL_NED
    (``frame_id``), velocity in LOCAL_NED (``child_frame_id``, EKF2's VELOCITY_FRAME_NED),
    body FRD rates, ``reset_counter`` and ``quality`` of the estimate, estimator AUTOPILOT."""
    m = s.meas
    cov = [NAN] + [0.0] * 20
    return M.MAVLink_odometry_message(
        s.meas_time_us,
        M.MAV_FRAME_LOCAL_NED,
        M.MAV_FRAME_LOCAL_NED,
        float(m[0]),
        float(m[1]),
        float(m[2]),
        list(_q(m)),
        float(m[3]),
        float(m[4]),
        float(m[5]),
        float(m[10]),
        float(m[11]),
        float(m[12]),
        cov,
        cov,
        s.reset_counter & 0xFF,
        M.MAV_ESTIMATOR_TYPE_AUTOPILOT,
        ODOMETRY_QUALITY,
    )


def _mg(a: float) -> int:
    return max(-32768, min(32767, int(round(a / STANDARD_G_M_S2 * 1000.0))))


def hil_state_quaternion(s: Snapshot):
    """The simulator's ground truth, as PX4 SITL streams it (``streams/GROUND_TRUTH.hpp`` and
    ``HIL_STATE_QUATERNION.hpp``, from the ``vehicle_*_groundtruth`` topics that
    ``SimulatorMavlink::handle_message_hil_state_quaternion`` publishes): the TRUE state,
    never the noisy or delayed estimate. ``time_usec`` the vehicle's time (us since boot),
    attitude (w, x, y, z) body FRD -> NED, body rates rad/s, position as lat/lon degE7 and
    altitude mm AMSL about the site's home (the flat-earth ``geo`` of the other messages),
    NED velocity cm/s, acceleration mG in NED (MAVLink ``common.xml``; the same finite
    difference of the velocity as HIGHRES_IMU's), airspeeds 0 (PX4 sends 0). Units are
    MAVLink's, so the position is quantized: 1e-7 deg is 11.1 mm north, 7.5 mm east at the
    SITL home, altitude 1 mm."""
    x = s.vs.x
    lat, lon, alt = geo(s.site, float(x[0]), float(x[1]), float(x[2]))
    ax, ay, az = s.vs.acc_ned
    return M.MAVLink_hil_state_quaternion_message(
        s.vs.time_us,
        [float(x[6]), float(x[7]), float(x[8]), float(x[9])],
        float(x[10]),
        float(x[11]),
        float(x[12]),
        lat,
        lon,
        alt,
        _cm(x[3]),
        _cm(x[4]),
        _cm(x[5]),
        0,
        0,
        _mg(ax),
        _mg(ay),
        _mg(az),
    )


def altitude(s: Snapshot):
    m = s.meas
    amsl = s.site.home_alt_m - float(m[2])
    rel = s.vs.home_ned[2] - float(m[2])
    return M.MAVLink_altitude_message(
        s.vs.time_us, amsl, amsl, -float(m[2]), rel, NAN, max(0.0, -float(m[2]))
    )


def vfr_hud(s: Snapshot):
    m = s.meas
    gs = math.hypot(float(m[3]), float(m[4]))
    hdg = int(round(math.degrees(yaw_of(tuple(m[6:10]))) % 360.0)) % 360
    thr = int(round(100 * s.ctl.thrust_sp))
    alt = s.site.home_alt_m - float(m[2])
    return M.MAVLink_vfr_hud_message(gs, gs, hdg, thr, alt, -float(m[5]))


def attitude_target(s: Snapshot):
    c = s.ctl
    r = c.rates_sp
    mask = 0 if c.src in ("attitude", "position") else 128
    return M.MAVLink_attitude_target_message(
        _ms(s), mask, list(c.q_sp), r[0], r[1], r[2], c.thrust_sp
    )


def position_target_local_ned(s: Snapshot):
    sp = s.ctl.pos_target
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
    return M.MAVLink_position_target_local_ned_message(
        _ms(s), M.MAV_FRAME_LOCAL_NED, mask, *vals, yaw, yr
    )


def servo_output_raw(s: Snapshot):
    if s.arming.armed:
        pwm = [int(round(1000 + 1000 * u)) for u in s.ctl.motor_u]
    else:
        pwm = [900] * 4  # PX4 PWM_MAIN_DISn
    return M.MAVLink_servo_output_raw_message(s.vs.time_us & 0xFFFFFFFF, 0, *pwm, 0, 0, 0, 0)


def system_time(s: Snapshot):
    return M.MAVLink_system_time_message(s.site.unix_time_origin_us + s.vs.time_us, _ms(s))


ESTIMATOR_FLAGS = (
    M.ESTIMATOR_ATTITUDE
    | M.ESTIMATOR_VELOCITY_HORIZ
    | M.ESTIMATOR_VELOCITY_VERT
    | M.ESTIMATOR_POS_HORIZ_REL
    | M.ESTIMATOR_POS_HORIZ_ABS
    | M.ESTIMATOR_POS_VERT_ABS
    | M.ESTIMATOR_PRED_POS_HORIZ_REL
    | M.ESTIMATOR_PRED_POS_HORIZ_ABS
)


def estimator_status(s: Snapshot):
    return M.MAVLink_estimator_status_message(
        s.vs.time_us, ESTIMATOR_FLAGS, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0, 0.5, 0.5
    )


def timesync(s: Snapshot):
    return M.MAVLink_timesync_message(0, s.vs.time_us * 1000)


def home_position(s: Snapshot):
    n, e, d = s.vs.home_ned
    lat, lon, alt = geo(s.site, n, e, d)
    return M.MAVLink_home_position_message(
        lat, lon, alt, n, e, d, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, s.vs.time_us
    )


def autopilot_version(s: Snapshot):
    """PX4's AUTOPILOT_VERSION (``streams/AUTOPILOT_VERSION.hpp``) with simbridge's extension
    where PX4 sends its git hash (``simbridge.protocol.extension``): motor-level setpoints,
    and the lockstep quantum when the endpoint runs lockstep."""
    uid = 0x5349_4D42_0000_0000 | s.site.sysid  # "SIMB" + sysid
    return M.MAVLink_autopilot_version_message(
        CAPABILITIES,
        FLIGHT_SW_VERSION,
        FLIGHT_SW_VERSION,
        0,
        0,
        list(SIMBRIDGE_ID),
        list(encode_record(s.lockstep_step_us)),
        [0] * 8,
        0x1209,
        0x5442,
        uid,
    )


def rc_channels(s: Snapshot):
    """PX4's RC_CHANNELS (``streams/RC_CHANNELS.hpp``) of a vehicle without RC: no channel
    (chancount 0, every channel UINT16_MAX = unused), RSSI 255 = unknown. PX4 sends nothing
    without ``input_rc``; simbridge answers the stream so that a client sees "no RC" (MAVSDK's
    ``rc_status``: available only with channels) instead of silence."""
    return M.MAVLink_rc_channels_message(_ms(s), 0, *([0xFFFF] * 18), 255)


def _imu_body(s: Snapshot) -> tuple[tuple, tuple, tuple]:
    """(specific force m/s^2, rates rad/s, magnetic field gauss), body FRD, of ``meas``."""
    m = s.meas
    ax, ay, az = s.vs.acc_ned
    q = _q(m)
    acc = to_body(q, (ax, ay, az - s.site.gravity_m_s2))
    return acc, (float(m[10]), float(m[11]), float(m[12])), to_body(q, MAG_NED_GAUSS)


def _i16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


IMU_TEMPERATURE_CDEG = 2000  # 20 degC, HIGHRES_IMU's temperature


def scaled_imu(s: Snapshot):
    """SCALED_IMU (``streams/SCALED_IMU.hpp``): the IMU of HIGHRES_IMU in MAVLink's integer
    units: acceleration mG, rates mrad/s, field mgauss, temperature cdegC."""
    acc, gyro, mag = _imu_body(s)
    return M.MAVLink_scaled_imu_message(
        _ms(s),
        *(_i16(a / STANDARD_G_M_S2 * 1000.0) for a in acc),
        *(_i16(w * 1000.0) for w in gyro),
        *(_i16(b * 1000.0) for b in mag),
        IMU_TEMPERATURE_CDEG,
    )


def actuator_output_status(s: Snapshot):
    """ACTUATOR_OUTPUT_STATUS (``streams/ACTUATOR_OUTPUT_STATUS.hpp``: ``actuator_outputs``):
    the 4 motor outputs as SERVO_OUTPUT_RAW's PWM (us), bit i of ``active`` for each."""
    if s.arming.armed:
        pwm = [1000.0 + 1000.0 * u for u in s.ctl.motor_u]
    else:
        pwm = [900.0] * 4
    return M.MAVLink_actuator_output_status_message(
        s.vs.time_us, (1 << len(pwm)) - 1, pwm + [0.0] * (32 - len(pwm))
    )


class ProtocolVersion(M.MAVLink_message):
    """PROTOCOL_VERSION (300), which pymavlink's common dialect lacks: version, min and max
    MAVLink version x100, the spec's and the library's git hashes (8 bytes each; zeros here).
    Wire layout and CRC extra (217) of ``mavlink_msg_protocol_version.h``."""

    id = 300
    msgname = "PROTOCOL_VERSION"
    fieldnames = [
        "version",
        "min_version",
        "max_version",
        "spec_version_hash",
        "library_version_hash",
    ]
    ordered_fieldnames = fieldnames
    crc_extra = 217
    unpacker = struct.Struct("<HHH8B8B")
    instance_field = None
    instance_offset = -1

    def __init__(self, version: int = 200, min_version: int = 100, max_version: int = 200):
        M.MAVLink_message.__init__(self, ProtocolVersion.id, ProtocolVersion.msgname)
        self._fieldnames = ProtocolVersion.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash = [0] * 8
        self.library_version_hash = [0] * 8

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        body = self.unpacker.pack(
            self.version,
            self.min_version,
            self.max_version,
            *self.spec_version_hash,
            *self.library_version_hash,
        )
        return self._pack(mav, self.crc_extra, body, force_mavlink1=force_mavlink1)


def protocol_version(s: Snapshot | None = None) -> ProtocolVersion:
    """PX4's ``Mavlink::send_protocol_version``: MAVLink 2 (200), from 100 to 200."""
    return ProtocolVersion()


BUILDERS: dict[int, Callable[[Snapshot], object]] = {
    mid: globals()[name.lower()] for name, mid in STREAM_IDS.items()
}
