"""The parameter server: the vehicle's table (PX4 names, units and defaults), validation,
and the PARAM protocol (PX4 ``src/modules/mavlink/mavlink_parameters.cpp``: PARAM_VALUE
answers every read and every set, accepted or not; int32 values travel bytewise in the float).

Only parameters that simbridge actually reads are listed; a set value takes effect at the
next control or commander tick. ``docs/simbridge.md`` renders the same table.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from ..model.rate_control import PX4_DEFAULTS, gain_name
from ..protocol.px4 import float_bits_from_int, int_from_float_bits
from .outbox import Outbox, text_bytes
from .position_control import INT_PARAMS as _POS_INT_PARAMS
from .position_control import PARAMS as _POS_PARAMS

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True)
class ParamSpec:
    name: str
    type: int  # REAL32 or INT32
    default: float
    lo: float
    hi: float
    doc: str
    readonly: bool = False


# mc_rate_control_params.c @min/@max (no @max given: a bound nobody reaches); per axis
_RATE_RANGES = {
    "P": ((0.01, 0.5), (0.01, 0.6), (0.0, 0.6)),
    "I": ((0.0, 100.0),) * 3,
    "D": ((0.0, 0.01),) * 3,
    "FF": ((0.0, 100.0),) * 3,
    "K": ((0.01, 5.0),) * 3,
}
_RATE_DOCS = {
    "P": "normalized torque per rad/s of rate error",
    "I": "normalized torque per rad of integrated rate error",
    "D": "normalized torque per rad/s^2 of rate change",
    "FF": "normalized torque per rad/s of rate setpoint",
    "K": "gain on P, I and D (K = 1: parallel form, P = 1: ideal form)",
}


def rate_specs(airframe: dict[str, float], loop_hz: int = 500) -> tuple[ParamSpec, ...]:
    """PX4's rate-loop parameters (``mc_rate_control_params.c``, control_allocator's
    MC_AIRMODE) with PX4's defaults, or the airframe's (the vehicle config's
    ``airframe_params``, as PX4's airframe files ``param set-default``), and the loop's rate
    ``IMU_GYRO_RATEMAX`` (simbridge's 500 Hz: every second 1 ms physics step)."""

    def default(name: str) -> float:
        return float(airframe.get(name, PX4_DEFAULTS[name]))

    out = []
    for axis, what in enumerate(("roll", "pitch", "yaw")):
        for term, ranges in _RATE_RANGES.items():
            name = gain_name(axis, term)
            lo, hi = ranges[axis]
            out.append(
                ParamSpec(name, REAL32, default(name), lo, hi, f"{what} rate: {_RATE_DOCS[term]}")
            )
    for name, what in zip(
        ("MC_RR_INT_LIM", "MC_PR_INT_LIM", "MC_YR_INT_LIM"), ("roll", "pitch", "yaw")
    ):
        out.append(
            ParamSpec(
                name,
                REAL32,
                default(name),
                0.0,
                100.0,
                f"{what} rate integrator limit (normalized torque)",
            )
        )
    out.append(
        ParamSpec(
            "MC_AIRMODE",
            INT32,
            int(default("MC_AIRMODE")),
            0,
            2,
            "allocation: 0 yaw 15 % headroom then thrust reduced, 1 airmode RP, 2 airmode RPY",
        )
    )
    out.append(
        ParamSpec(
            "IMU_GYRO_RATEMAX",
            INT32,
            loop_hz,
            100,
            2000,
            "Hz of the rate loop (PX4: gyro rate = inner-loop rate; here fixed)",
            readonly=True,
        )
    )
    for sp in out:
        if not sp.lo <= sp.default <= sp.hi:
            raise ValueError(
                f"airframe_params.{sp.name}: {sp.default:g} out of range [{sp.lo:g}, {sp.hi:g}]"
            )
    return tuple(out)


def cascade_specs(hover_thrust: float) -> tuple[ParamSpec, ...]:
    """The position and attitude loops' MPC_* / MC_* gains and limits (``position_control``'s
    PARAMS, PX4's defaults and ranges) and MPC_THR_MIN (the vehicle's default)."""
    out = [
        ParamSpec(n, INT32 if n in _POS_INT_PARAMS else REAL32, d, lo, hi, doc)
        for n, d, lo, hi, doc in _POS_PARAMS
    ]
    thr_min = min(0.12, 0.3 * hover_thrust)  # control.Gains.thr_min_for
    out.append(ParamSpec("MPC_THR_MIN", REAL32, thr_min, 0.0, 0.5, "minimum collective thrust"))
    return tuple(out)


def specs(
    hover_thrust: float, sysid: int, airframe: dict[str, float] | None = None
) -> tuple[ParamSpec, ...]:
    F, I32 = REAL32, INT32
    loops = rate_specs(airframe or {}) + cascade_specs(hover_thrust) + MISSION_SPECS
    return loops + (
        ParamSpec(
            "BAT_LOW_THR", F, 0.15, 0.12, 0.5, "battery fraction below which arming is denied"
        ),
        ParamSpec("COM_DISARM_LAND", F, 2.0, -1.0, 20.0, "s landed before auto-disarm (<= 0: off)"),
        ParamSpec(
            "COM_DISARM_PRFLT",
            F,
            10.0,
            -1.0,
            20.0,
            "s armed without take-off before auto-disarm (<= 0: off)",
        ),
        ParamSpec(
            "COM_FAIL_ACT_T",
            F,
            5.0,
            0.0,
            25.0,
            "s of Hold before a delayed failsafe (geofence Return and Land)",
        ),
        ParamSpec(
            "COM_OBL_RC_ACT",
            I32,
            0,
            0,
            7,
            "offboard loss: 0-2 NAV_RCL_ACT (no RC), 3 Return, 4 Land, 5 Hold, 6 Term., 7 Disarm",
        ),
        ParamSpec(
            "COM_OF_LOSS_T",
            F,
            1.0,
            0.0,
            60.0,
            "s of simulated time without a setpoint before offboard loss",
        ),
        ParamSpec(
            "MAV_SYS_ID", I32, sysid, 1, 250, "MAVLink system id (from --instance)", readonly=True
        ),
        ParamSpec(
            "MIS_TAKEOFF_ALT", F, 2.5, 0.0, 80.0, "m above home for NAV_TAKEOFF without altitude"
        ),
        ParamSpec("MPC_LAND_SPEED", F, 0.7, 0.3, 3.0, "m/s descent speed in Land / Return"),
        ParamSpec(
            "MPC_THR_HOVER",
            F,
            float(hover_thrust),  # exact (PX4 stores the float; MAVLink carries float32)
            0.05,
            0.9,
            "normalized hover thrust (vehicle config default)",
        ),
        ParamSpec("MPC_TILTMAX_AIR", F, 45.0, 20.0, 89.0, "deg maximum tilt of position control"),
        ParamSpec("MPC_TKO_SPEED", F, 1.5, 0.5, 5.0, "m/s climb speed in Takeoff"),
        ParamSpec("MPC_XY_CRUISE", F, 5.0, 1.0, 20.0, "m/s horizontal speed in Return"),
        ParamSpec("MPC_XY_VEL_MAX", F, 12.0, 0.5, 20.0, "m/s horizontal velocity limit"),
        ParamSpec("MPC_Z_VEL_MAX_DN", F, 1.5, 0.5, 4.0, "m/s descent velocity limit"),
        ParamSpec("MPC_Z_VEL_MAX_UP", F, 3.0, 0.5, 8.0, "m/s climb velocity limit"),
        ParamSpec(
            "NAV_RCL_ACT",
            I32,
            2,
            0,
            6,
            "no-RC action: 0/1/4 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm",
        ),
        ParamSpec(
            "RTL_RETURN_ALT", F, 60.0, 0.0, 150.0, "m above home to climb to before returning"
        ),
        ParamSpec(
            "SIM_BAT_DRAIN", F, 60.0, 1.0, 86400.0, "s of armed time to drain the simulated battery"
        ),
        ParamSpec(
            "SIM_BAT_MIN_PCT", F, 50.0, 0.0, 100.0, "% the simulated battery never drains below"
        ),
        ParamSpec(
            "SYS_AUTOSTART", I32, 10015, 0, 9999999, "airframe id (PX4 SITL iris)", readonly=True
        ),
        ParamSpec(
            "THR_MDL_FAC", F, 0.0, 0.0, 1.0, "thrust curve factor: t = fac u^2 + (1 - fac) u"
        ),
        # geofence and Return's destination (navigator geofence_params.c, rtl_params.c)
        ParamSpec(
            "GF_ACTION",
            I32,
            2,
            0,
            5,
            "geofence breach: 0 none, 1 warning, 2 Hold, 3 Return, 4 Terminate, 5 Land",
        ),
        ParamSpec(
            "GF_MAX_HOR_DIST", F, 0.0, 0.0, 10000.0, "m from Home a breach begins at (0: off)"
        ),
        ParamSpec(
            "GF_MAX_VER_DIST", F, 0.0, 0.0, 10000.0, "m above Home a breach begins at (0: off)"
        ),
        ParamSpec(
            "RTL_TYPE",
            I32,
            0,
            0,
            3,
            "Return to: 0 closest of Home and rally points, 1 rally points only (2, 3: as 0)",
        ),
    )


# the mission executor's (navigator_params.c, mission_params.c; NAV_ACC_RAD: the multicopter
# default of rc.mc_defaults, 2 m, not navigator_params.c's 10 m)
MISSION_SPECS = (
    ParamSpec(
        "NAV_ACC_RAD", REAL32, 2.0, 0.05, 200.0, "m horizontal acceptance radius of a waypoint"
    ),
    ParamSpec("NAV_MC_ALT_RAD", REAL32, 0.8, 0.05, 200.0, "m altitude acceptance of a waypoint"),
    ParamSpec(
        "MIS_DIST_1WP", REAL32, 900.0, -1.0, 10000.0, "m max distance home - 1st waypoint (<=0 off)"
    ),
    ParamSpec("MIS_YAW_ERR", REAL32, 12.0, 0.0, 90.0, "deg heading error accepted at a waypoint"),
    ParamSpec(
        "MIS_YAW_TMT", REAL32, -1.0, -1.0, 20.0, "s to reach a waypoint's heading (-1: no timeout)"
    ),
)
# no parameter's range comes near this: a larger float is garbage, not a setting, and is refused
# even where PX4 would store it (the one bound kept on out-of-range floats; fuzz: 3.4e38)
FLOAT_SANE_MAX = 1.0e6


class ParamTable:
    """Name -> value with PX4's index order (sorted by name, as PX4's param list is)."""

    def __init__(self, table: tuple[ParamSpec, ...]):
        self.specs = tuple(sorted(table, key=lambda s: s.name))
        self._by_name = {s.name: s for s in self.specs}
        self._values = {
            s.name: (int(s.default) if s.type == INT32 else float(s.default)) for s in self.specs
        }
        self.version = 0  # bumped on every accepted set

    def __len__(self) -> int:
        return len(self.specs)

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    def __getitem__(self, name: str):
        return self._values[name]

    def spec(self, name: str) -> ParamSpec:
        return self._by_name[name]

    def index(self, name: str) -> int:
        return self.specs.index(self._by_name[name])

    def set(self, name: str, value, strict: bool = True) -> str | None:
        """Set a value; returns None on success or the reason it was refused. ``strict``
        False is PX4's PARAM_SET rule (``set_rule``): a value outside the range is stored."""
        s = self._by_name.get(name)
        if s is None:
            return "unknown parameter"
        if s.readonly:
            return "read-only"
        if isinstance(value, float) and not math.isfinite(value):
            return "not finite"
        if s.type == INT32:
            if float(value) != int(value):
                return "not an integer"
            value = int(value)
        else:
            value = float(value)
        if strict and not (s.lo <= value <= s.hi):
            return f"out of range [{s.lo:g}, {s.hi:g}]"
        if not strict and abs(value) > FLOAT_SANE_MAX:
            return f"beyond +-{FLOAT_SANE_MAX:g}"
        self._values[name] = value
        self.version += 1
        return None

    def hash_check(self) -> int:
        """PX4's ``_HASH_CHECK`` (``parameters.cpp`` ``param_hash_check``): CRC32 over every
        used parameter's name and its 4 value bytes, in index order, with NuttX's
        ``crc32part`` (reflected 0xEDB88320, start 0, no final inversion; zlib's CRC32 is the
        same with inversion on both ends). QGC caches the parameters under this value."""
        crc = 0
        for s in self.specs:
            v = self._values[s.name]
            raw = struct.pack("<i", v) if s.type == INT32 else struct.pack("<f", v)
            for chunk in (s.name.encode("ascii"), raw):
                crc = zlib.crc32(chunk, crc ^ 0xFFFFFFFF) ^ 0xFFFFFFFF
        return crc


FLOAT32_MAX = 3.4028234663852886e38


HASH_PARAM = "_HASH_CHECK"
UINT32 = mavlink.MAV_PARAM_TYPE_UINT32


def out_of_range_text(name: str, value, lo: float, hi: float) -> str:
    """The STATUSTEXT of a stored out-of-range set (PX4 stores it silently)."""
    return f"{name}={value:g} outside [{lo:g}, {hi:g}], stored"  # one STATUSTEXT chunk


class ParamServer:
    """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET over one ``ParamTable``;
    ``on_set(name)`` runs after an accepted set (e.g. THR_MDL_FAC re-builds the thrust curve).

    PARAM_SET as PX4's ``MavlinkParametersManager::handle_message`` (mavlink_parameters.cpp).
    PX4's ``param_set`` has no range check (@min/@max are metadata for the ground station):
    a finite float outside the range is stored and echoed (a STATUSTEXT says so; PX4 says
    nothing). Deviations that keep the simulation meaningful: an int32 outside its range is
    refused (simbridge's are enumerations and ids), so are a float beyond +-1e6 and a
    non-finite value (PX4 would store a NaN), all with PARAM_ERROR VALUE_OUT_OF_RANGE; PX4 has
    no read-only parameters, simbridge's three (loop rate, system id, airframe: fixed by the
    simulation) get PARAM_ERROR READ_ONLY. Every refusal of a known name echoes the old value;
    an unknown name gets PARAM_ERROR DOES_NOT_EXIST, as PX4 sends it. ``_HASH_CHECK`` leads
    every list (PX4's ``send_one``, ``PARAM_HASH``) and answers a read by that name; a
    PARAM_SET of it only stops a list in progress in PX4: here the list goes out at once, so
    it does nothing."""

    def __init__(self, table: ParamTable, outbox: Outbox, on_set: Callable[[str], None]):
        self.table = table
        self.outbox = outbox
        self.on_set = on_set

    def value_msg(self, name: str):
        t = self.table
        s = t.spec(name)
        v = t[name]
        f = float_bits_from_int(v) if s.type == INT32 else float(v)
        return mavlink.MAVLink_param_value_message(
            text_bytes(name), f, s.type, len(t), t.index(name)
        )

    def hash_msg(self):
        """PARAM_VALUE ``_HASH_CHECK``: UINT32 bytewise in the float, index -1 (65535)."""
        h = self.table.hash_check()
        f = struct.unpack("<f", struct.pack("<I", h))[0]
        return mavlink.MAVLink_param_value_message(
            text_bytes(HASH_PARAM), f, UINT32, len(self.table), 0xFFFF
        )

    def _error(self, link: int, msg, name: str, index: int, error: int) -> None:
        self.outbox.emit(
            link,
            mavlink.MAVLink_param_error_message(
                msg.get_srcSystem(), msg.get_srcComponent(), text_bytes(name), index, error
            ),
        )

    def request_list(self, link: int, msg) -> None:
        self.outbox.emit(link, self.hash_msg())
        for s in self.table.specs:
            self.outbox.emit(link, self.value_msg(s.name))

    def request_read(self, link: int, msg) -> None:
        t = self.table
        if msg.param_index >= 0:
            if msg.param_index >= len(t):
                self.outbox.reject("unknown_param", f"param index {msg.param_index} does not exist")
                self._error(link, msg, "", msg.param_index, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)
                return
            name = t.specs[msg.param_index].name
        else:
            name = str(msg.param_id)
            if name == HASH_PARAM:
                self.outbox.emit(link, self.hash_msg())
                return
            if name not in t:
                self.outbox.reject("unknown_param", f"param {name!r} does not exist")
                self._error(link, msg, name, -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)
                return
        self.outbox.emit(link, self.value_msg(name))

    def set(self, link: int, msg) -> None:
        t = self.table
        name = str(msg.param_id)
        if name == HASH_PARAM:
            return
        if name not in t:
            self.outbox.reject("unknown_param", f"param {name!r} does not exist")
            self._error(link, msg, name, -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        s = t.spec(name)
        v = float(msg.param_value)
        err = None
        if s.type == INT32:
            if msg.param_type == REAL32 and math.isfinite(v) and v == int(v):
                value = int(v)  # a float-typed set of an int (pymavlink's default type)
            elif abs(v) <= FLOAT32_MAX or not math.isfinite(v):
                value = int_from_float_bits(v)  # PX4: int32 bytewise in the float field
            else:  # only possible for a message built in memory: no float32 holds it
                value, err = 0, "not a float32"
        else:
            value = v
        # a float outside its range is stored, as PX4; an int32 stays range-checked: they are
        # enumerations and ids here (COM_OBL_RC_ACT, MC_AIRMODE, ...), and a value outside
        # them (a float's bit pattern, often) has no behaviour to simulate
        err = err or t.set(name, value, strict=s.type == INT32)
        if err:
            self.outbox.reject("param_rejected", f"param {name}: {err}")
            code = (
                mavlink.MAV_PARAM_ERROR_READ_ONLY
                if s.readonly
                else mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
            )
            self._error(link, msg, name, -1, code)
        else:
            if not s.lo <= t[name] <= s.hi:
                why = out_of_range_text(name, t[name], s.lo, s.hi)
                self.outbox.reject("param_out_of_range", why)
            self.on_set(name)
        self.outbox.emit(link, self.value_msg(name))
