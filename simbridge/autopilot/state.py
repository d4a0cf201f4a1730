"""The autopilot's state records: what its modules share, as plain data.

PX4's modules talk through uORB topics; ours share these records instead. Each record has
one writer (named in its docstring) and any number of readers. The core creates them once and
never replaces them (modules and the stream snapshot keep references), only their fields change.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..physics import State
from ..protocol.px4 import Mode
from .position_control import PositionSetpoint


@dataclass
class VehicleState:
    """Truth and clock; written by the core's 1 kHz step (``x``, time, acceleration) and by
    the commander (battery drain, home at arming)."""

    x: np.ndarray = field(default_factory=State.make)  # the 17-vector of simbridge.physics
    time_us: int = 0
    steps: int = 0
    acc_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)  # finite difference of velocity
    prev_vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    battery: float = 1.0  # fraction of charge
    home_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass
class ArmingState:
    """Written by the commander (arming, disarming, take-off seen)."""

    armed: bool = False
    armed_at_us: int = 0
    has_taken_off: bool = False


@dataclass
class LandState:
    """Written by the land detector."""

    landed: bool = True
    landed_at_us: int = 0
    ground_since_us: int | None = -(10**12)  # on the ground since boot


@dataclass
class Failsafe:
    reason: str
    since_us: int
    action: Mode
    stage: str = "action"  # "action": in the fallback mode; "terminate": flight terminated


@dataclass
class CommanderState:
    """Written by the commander: the navigation mode and the failsafe in progress."""

    mode: Mode = Mode.AUTO_LOITER  # PX4 SITL without RC boots in Hold
    failsafe: Failsafe | None = None


@dataclass
class Setpoint:
    """The latest valid offboard setpoint, already converted to local NED (receiver output)."""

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
class OffboardState:
    """Written by the core when the receiver accepts a setpoint."""

    sp: Setpoint | None = None
    last_sp_us: int | None = None


@dataclass
class NavigatorState:
    """Written by the navigator (and reset by the commander on every mode entry)."""

    hold: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # x, y, z, yaw
    target_z: float = 0.0
    rtl_phase: str = "climb"  # "climb" -> "return" -> "land"
    takeoff_alt_m: float = 2.5
    yaw_hold: float = 0.0  # heading an offboard position setpoint without yaw keeps
    rally: tuple = ()  # the rally points Return may choose (rally.RallyPoint; Vehicle.set_rally)
    rtl_dest: tuple | None = None  # Return's destination, NED, chosen while it climbs
    # AUTO_MISSION's executor (``simbridge.autopilot.mission.MissionExecutor``; set by the core)
    mission: Any = None
    # the ground station's guided commands (``guided``; reset on every mode entry but the
    # cruise speed, which DO_CHANGE_SPEED sets and PX4 keeps until a new one)
    reposition_speed_m_s: float = float("nan")  # DO_REPOSITION in Hold: xy speed, NaN: none
    reposition_face_target: bool = False  # yaw NaN: face the target (PX4 MPC_YAW_MODE 0)
    orbit: object | None = None  # guided.Orbit in Mode.ORBIT
    cruise_speed_m_s: float = -1.0  # DO_CHANGE_SPEED ground speed; <= 0: MPC_XY_CRUISE


@dataclass
class ControlState:
    """Written by flight control: the cascade's setpoints and the motor outputs."""

    omega_min_rad_s: float
    src: str = "off"  # "off" | "idle" | "position" | "attitude" | "rates" | "actuator"
    omega_cmd: list = field(default_factory=list)
    motor_u: list = field(default_factory=lambda: [0.0] * 4)
    q_sp: tuple = (1.0, 0.0, 0.0, 0.0)
    rates_sp: tuple = (0.0, 0.0, 0.0)
    thrust_sp: float = 0.0
    yawrate_ff: float = 0.0
    pos_target: PositionSetpoint = field(default_factory=PositionSetpoint)

    def __post_init__(self) -> None:
        if not self.omega_cmd:
            self.omega_cmd = [self.omega_min_rad_s] * 4

    def motors_off(self) -> None:
        self.omega_cmd = [self.omega_min_rad_s] * 4
        self.motor_u = [0.0] * 4
        self.thrust_sp = 0.0
