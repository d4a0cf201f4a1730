"""Flight control: which entry point of the cascade runs each tick, and at what rate
(PX4's mc_pos_control 50 Hz, mc_att_control 250 Hz, mc_rate_control 500 Hz here).

The source follows the mode: disarmed "off", armed on the ground "idle" (PX4 spins the motors
at idle), Offboard the setpoint's kind (position / attitude / rates / actuator), the
autonomous modes the navigator's position setpoint.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from ..model.rate_control import RateGains
from ..model.thrust_curve import ThrustCurve
from ..model.vehicle import VehicleParams
from ..protocol.px4 import Mode
from . import navigator
from .control import AttitudeController, Gains, RateController
from .params import ParamTable
from .position_control import PositionController, PositionSetpoint, gains_from_params
from .state import (
    ArmingState,
    CommanderState,
    ControlState,
    LandState,
    NavigatorState,
    OffboardState,
    VehicleState,
)

# controller rates as divisors of the 1 kHz physics
RATE_DIV, ATT_DIV, POS_DIV = 2, 4, 20  # 500 Hz, 250 Hz, 50 Hz
CASCADE_SOURCES = ("position", "attitude", "rates")


@dataclass
class Cascade:
    """Position -> attitude -> rate chain sharing one vehicle; flight control picks the entry
    point each tick (position setpoint, attitude setpoint, rate setpoint, or motors)."""

    params: VehicleParams
    gains: Gains = field(default_factory=Gains)

    def __post_init__(self) -> None:
        self.rate = RateController(self.params)  # its gains: the MC_*RATE_* parameters
        self.att = AttitudeController(self.gains)
        self.pos = PositionController(self.gains)

    def set_gains(self, gains: Gains) -> None:
        """The position and attitude loops' MPC_* / MC_* gains (a parameter update)."""
        self.gains = gains
        self.att.set_gains(gains)
        self.pos.set_gains(gains)

    def reset(self) -> None:
        self.rate.reset()
        self.pos.reset()


class FlightControl:
    """Runs the cascade on the records; ``takeoff_complete()`` is the commander's."""

    def __init__(
        self,
        vehicle: VehicleParams,
        dt_s: float,
        vs: VehicleState,
        arming: ArmingState,
        land: LandState,
        cmdr: CommanderState,
        off: OffboardState,
        nav: NavigatorState,
        ctl: ControlState,
        params: ParamTable,
    ):
        self.vehicle, self.dt_s = vehicle, dt_s
        self.vs, self.arming, self.land, self.cmdr = vs, arming, land, cmdr
        self.off, self.nav, self.ctl, self.params = off, nav, ctl, params
        self.cascade = Cascade(vehicle)
        self.takeoff_complete: Callable[[], None] = lambda: None
        self._ticks = 0
        self._idle_speed = ThrustCurve.for_vehicle(vehicle).speed_for_fraction(
            0.05 * vehicle.hover_thrust_normalized
        )
        self.apply_thrust_curve()
        self._params_version = -1
        self.apply_rate_params()
        self._actuator_for: tuple = (None, None, [], [])  # (setpoint, curve, motor_u, omega)

    def apply_rate_params(self) -> None:
        """MC_*RATE_*, MC_*_INT_LIM, MC_AIRMODE and the position and attitude loops' MPC_* /
        MC_* gains from the parameter table, when it changed since the last tick (PX4:
        ``MulticopterRateControl::Run``, ``MulticopterAttitudeControl::Run`` and
        ``MulticopterPositionControl::Run`` check ``parameter_update`` and re-read theirs; the
        allocator reads MC_AIRMODE the same way)."""
        P = self.params
        if P.version == self._params_version:
            return
        self._params_version = P.version
        self.cascade.set_gains(gains_from_params(P))
        rate = self.cascade.rate
        rate.set_gains(RateGains.from_params({s.name: P[s.name] for s in P.specs}))
        rate.allocator.set_airmode(int(P["MC_AIRMODE"]))

    def apply_thrust_curve(self) -> None:
        """THR_MDL_FAC: t = fac u^2 + (1 - fac) u (PX4's thrust model)."""
        self.curve = ThrustCurve.for_vehicle(self.vehicle, self.params["THR_MDL_FAC"])
        self.cascade.rate.set_curve(self.curve)

    def reset(self, off: bool) -> None:
        """Arming (``off`` False) or disarming (True): a fresh cascade from source "off"."""
        self.cascade.reset()
        self.ctl.src = "off"
        if off:
            self.ctl.motors_off()

    def source(self) -> str:
        if not self.arming.armed:
            return "off"
        m = self.cmdr.mode
        if m is Mode.OFFBOARD:
            sp = self.off.sp
            if sp is None:
                return "idle"
            if sp.kind == "position" and self.land.landed and not sp.wants_up(float(self.vs.x[2])):
                return "idle"
            return sp.kind
        if m is Mode.AUTO_TAKEOFF:
            return "position"
        if m is Mode.AUTO_MISSION and self.land.landed and self.nav.mission is not None:
            return "position" if self.nav.mission.wants_up() else "idle"
        if self.land.landed:
            return "idle"
        return "position"

    def tick(self, steps: int = RATE_DIV) -> None:
        """One rate-loop tick, ``steps`` physics steps after the last one (RATE_DIV but in
        lockstep after an odd quantum, when the loop runs at once); the slower loops run every
        ATT_DIV / POS_DIV physics steps' worth of ticks."""
        k = self._ticks * RATE_DIV  # the loop's own clock: the physics step of an even cadence
        self._ticks += 1
        self.apply_rate_params()
        ctl = self.ctl
        src = self.source()
        new = src != ctl.src
        if new and src in CASCADE_SOURCES:
            if ctl.src not in CASCADE_SOURCES:
                self.cascade.reset()
            else:
                self.cascade.pos.reset()
        ctl.src = src
        x = self.vs.x
        if src == "off":
            ctl.motors_off()
            return
        if src == "idle":
            ctl.omega_cmd = [self._idle_speed] * 4
            ctl.motor_u = [self.curve.command(self.curve.fraction_for_speed(self._idle_speed))] * 4
            ctl.thrust_sp = 0.0
            self.cascade.reset()
            return
        if src == "actuator":
            # per-motor normalized thrust (PX4's ActuatorMotors): the output module inverts
            # the THR_MDL_FAC curve (mixer_module FunctionMotors::updateValues), the motor
            # then follows it: the curve is applied once, here, not by the client
            sp, curve = self.off.sp, self.curve
            if sp is not self._actuator_for[0] or curve is not self._actuator_for[1]:
                # a setpoint comes once a quantum, the loop runs five times in it: the same
                # (frozen) setpoint through the same curve gives the same lists
                u = [curve.command(t) for t in sp.motors]
                self._actuator_for = (sp, curve, u, [curve.rotor_speed(v) for v in u])
            ctl.motor_u, ctl.omega_cmd = self._actuator_for[2], self._actuator_for[3]
            return
        rates = (float(x[10]), float(x[11]), float(x[12]))
        att = self.cascade.att
        if src == "position":
            if new or k % POS_DIV == 0:
                self._position_step()
            if new or k % ATT_DIV == 0:
                ctl.rates_sp = att.update(ctl.q_sp, tuple(x[6:10]), ctl.yawrate_ff)
        elif src == "attitude":
            sp = self.off.sp
            ctl.q_sp, ctl.thrust_sp = sp.q, sp.thrust
            if new or k % ATT_DIV == 0:
                ctl.rates_sp = att.update(ctl.q_sp, tuple(x[6:10]))
        else:  # rates
            sp = self.off.sp
            ctl.rates_sp, ctl.thrust_sp = sp.rates, sp.thrust
        rate = self.cascade.rate
        ctl.omega_cmd = rate.update_fast(
            steps * self.dt_s, ctl.rates_sp, ctl.thrust_sp, rates, self.land.landed
        )
        ctl.motor_u = rate.motor_u

    def _position_step(self) -> None:
        x = self.vs.x
        pos = (float(x[0]), float(x[1]), float(x[2]))
        vel = (float(x[3]), float(x[4]), float(x[5]))
        P = self.params
        dt = POS_DIV * self.dt_s
        m = self.cmdr.mode
        ctl, nav = self.ctl, self.nav
        lim = None
        ctl.yawrate_ff = 0.0
        if m is Mode.OFFBOARD:
            sp = self.off.sp.pos
            yaw, nav.yaw_hold, ctl.yawrate_ff = offboard_yaw(sp, nav.yaw_hold, dt)
        else:
            sp, yaw, lim = navigator.setpoint(nav, m, P, pos, vel, self.vs.home_ned)
            if m is Mode.AUTO_TAKEOFF and navigator.takeoff_reached(nav, pos, vel):
                self.takeoff_complete()
        ctl.pos_target = PositionSetpoint(
            sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2, yaw, sp.yawspeed_rad_s
        )
        pc = self.cascade.pos
        thr = pc.update(dt, sp, pos, vel, P["MPC_THR_HOVER"], lim or navigator.limits(P))
        ctl.q_sp, ctl.thrust_sp = pc.attitude(thr, yaw)


def offboard_yaw(sp: PositionSetpoint, yaw_hold: float, dt_s: float) -> tuple[float, float, float]:
    """(yaw setpoint, new yaw hold, yaw-rate feedforward) of an offboard position setpoint:
    its yaw with its yawspeed as feedforward (``PositionControl::getAttitudeSetpoint``'s
    ``yaw_sp_move_rate``); no yaw: the held heading, advanced by the yawspeed when there is
    one (PX4 would take the current heading: simbridge holds it, see px4-compatibility.md)."""
    yaw, rate = sp.yaw_rad, sp.yawspeed_rad_s
    ff = rate if rate == rate else 0.0
    if yaw != yaw:
        if rate == rate:
            yaw_hold = math.remainder(yaw_hold + rate * dt_s, math.tau)
        return yaw_hold, yaw_hold, ff
    return yaw, yaw_hold, ff
