"""PX4's vocabulary on the wire, one table for both sides: the navigation modes as
(main_mode, sub_mode) in HEARTBEAT.custom_mode (PX4 ``src/modules/commander/px4_custom_mode.h``)
and the bytewise int32 encoding of parameters in PARAM_VALUE's float field (PX4
``src/modules/mavlink/mavlink_parameters.cpp``)."""

from __future__ import annotations

import enum
import struct


class Mode(enum.Enum):
    """PX4 navigation states, as (main_mode, sub_mode, label): ``px4_custom_mode.h``."""

    MANUAL = (1, 0, "Manual")
    ALTCTL = (2, 0, "Altitude")
    POSCTL = (3, 0, "Position")
    ORBIT = (3, 1, "Orbit")  # PX4_CUSTOM_SUB_MODE_POSCTL_ORBIT: NAVIGATION_STATE_ORBIT
    AUTO_TAKEOFF = (4, 2, "Takeoff")
    AUTO_LOITER = (4, 3, "Hold")
    AUTO_MISSION = (4, 4, "Mission")
    AUTO_RTL = (4, 5, "Return")
    AUTO_LAND = (4, 6, "Land")
    ACRO = (5, 0, "Acro")
    OFFBOARD = (6, 0, "Offboard")
    STABILIZED = (7, 0, "Stabilized")

    @property
    def main(self) -> int:
        return self.value[0]

    @property
    def sub(self) -> int:
        return self.value[1]

    @property
    def label(self) -> str:
        return self.value[2]

    @property
    def custom_mode(self) -> int:
        return (self.main << 16) | (self.sub << 24)

    @classmethod
    def from_px4(cls, main: int, sub: int) -> Mode | None:
        for m in cls:
            if m.main == main and (m.sub == sub or (main != 4 and sub == 0)):
                return m
        if main in (1, 2, 3, 5, 6, 7):  # non-auto modes ignore the sub mode
            for m in cls:
                if m.main == main:
                    return m
        return None

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Mode | None:
        return cls.from_px4((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


# sub modes of AUTO that simbridge does not fly, for naming what a vehicle reports
_AUTO_SUB_NAMES = {1: "READY", 7: "RTGS", 8: "FOLLOW_TARGET", 9: "PRECLAND"}


def mode_name(custom_mode: int) -> str:
    """The client's name of a HEARTBEAT custom_mode: the Mode member's name ("OFFBOARD",
    "AUTO_LOITER", ...), else "AUTO_<sub>" / "MODE<main>" for modes outside the table."""
    m = Mode.from_custom_mode(custom_mode)
    if m is not None:
        return m.name
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if main == 4:
        return f"AUTO_{_AUTO_SUB_NAMES.get(sub, sub)}"
    return f"MODE{main}"


def float_bits_from_int(v: int) -> float:
    """PX4's bytewise encoding of an int32 param in PARAM_VALUE's float field."""
    return struct.unpack("<f", struct.pack("<i", int(v)))[0]


def int_from_float_bits(f: float) -> int:
    """The int32 a PARAM_VALUE float field carries bytewise (the inverse of the above)."""
    return struct.unpack("<i", struct.pack("<f", f))[0]
