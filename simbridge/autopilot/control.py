"""A PX4-like onboard control cascade, pure (no I/O, no clock): reusable in-process.

This module holds the attitude and rate loops and the allocation; the position loop is
``simbridge.autopilot.position_control``, the per-tick choice of entry point
``simbridge.autopilot.flight_control``.

    position P -> velocity PID -> thrust vector -> quaternion attitude P -> body-rate PID
    -> control allocation with motor saturation -> thrust curve -> rotor speed command

Each stage follows the PX4 module it is named after, simplified where PX4's complexity
buys nothing in simulation (no estimator, no filters on truth data):

* ``PositionController``  - ``src/modules/mc_pos_control/PositionControl/PositionControl.cpp``
  (P on position, PID on velocity in acceleration units, NaN = "not controlled" per axis,
  vertical-first thrust saturation, tilt limit, hover-thrust scaling).
* ``AttitudeController``  - ``src/modules/mc_att_control/AttitudeControl/AttitudeControl.cpp``
  (reduced-attitude tilt priority, yaw weight, rate limits).
* ``RateController``      - ``src/modules/mc_rate_control`` (``src/lib/rate_control``
  ``RateControl::update``) on normalized torque with PX4's MC_*RATE_* parameters, then
  ``control_allocator`` (``simbridge.autopilot.allocation``: ``MC_AIRMODE`` 0, roll/pitch
  first, yaw with 15 % headroom taken from thrust).

The position and attitude gains are expressed in acceleration units (m/s^2 per m/s, rad/s
per rad) and turned into thrust through the vehicle's mass and hover thrust, so the same
defaults fly both ``paper_quad`` (hover 0.141) and ``iris_x`` (hover 0.521). The rate loop's
are PX4's own parameters (normalized torque per rad/s: their meaning depends on the frame, as
on PX4; a vehicle config tunes them per airframe with ``airframe_params``).

Public, documented API (the offboard package uses ``RateController`` for ``--control rates``;
the in-process runner, offboard.flight.inprocess, flies it in-process)::

    rc = RateController(params)                      # params: simbridge.model.vehicle.VehicleParams
    omega_cmd = rc.update(dt_s, rates_sp_frd_rad_s, thrust_norm, state)   # -> np.ndarray[4]

``thrust_norm`` is the collective thrust normalized so that 1.0 = every motor at maximum
(``params.max_thrust_N``); ``state`` is the 17-vector of ``simbridge.physics``.
Written in scalar Python (faster than numpy for 3- and 4-vectors at 500 Hz).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.quat import dcm_z, qconj, qmul, quat_between
from ..model.rate_control import RateGains
from ..model.thrust_curve import ThrustCurve
from ..model.vehicle import VehicleParams
from .allocation import ACHIEVED_SQ, FLT_EPSILON, Allocator

G = 9.81  # PX4's CONSTANTS_ONE_G, used only to scale hover thrust


def clip(v: float, lo: float, hi: float) -> float:
    """v limited to [lo, hi] (lo wins if lo > hi, as PX4's math::constrain)."""
    return lo if v < lo else min(v, hi)


# --------------------------------------------------------------------------------------
# gains
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Gains:
    """Position and attitude gains (vehicle independent), PX4's defaults of the MPC_* / MC_*
    parameters of the same name and units (``mc_pos_control``'s
    ``multicopter_position_control_{gain,limits,params}_params.yaml``, ``mc_att_control``'s
    ``mc_att_control_params.yaml``); the vehicle's parameter table sets them
    (``position_control.gains_from_params``). The rate loop's are PX4's MC_*RATE_* parameters
    (``RateGains``)."""

    # attitude P (MC_ROLL_P, MC_PITCH_P, MC_YAW_P), MC_YAW_WEIGHT and rate limits
    # (MC_*RATE_MAX, deg/s)
    att_p: tuple[float, float, float] = (4.0, 4.0, 2.8)
    yaw_weight: float = 0.4
    rate_max_deg_s: tuple[float, float, float] = (220.0, 220.0, 200.0)
    # position / velocity (MPC_XY_P, MPC_Z_P, MPC_XY_VEL_*_ACC, MPC_Z_VEL_*_ACC)
    pos_p: tuple[float, float, float] = (0.95, 0.95, 1.0)
    vel_p: tuple[float, float, float] = (1.8, 1.8, 4.0)
    vel_i: tuple[float, float, float] = (0.4, 0.4, 2.0)
    vel_d: tuple[float, float, float] = (0.2, 0.2, 0.0)
    vel_max_xy_m_s: float = 12.0  # MPC_XY_VEL_MAX
    vel_max_up_m_s: float = 3.0  # MPC_Z_VEL_MAX_UP
    vel_max_down_m_s: float = 1.5  # MPC_Z_VEL_MAX_DN
    tilt_max_deg: float = 45.0  # MPC_TILTMAX_AIR
    thr_xy_margin: float = 0.3  # MPC_THR_XY_MARG
    thr_max: float = 1.0  # MPC_THR_MAX
    veld_lp_hz: float = 5.0  # MPC_VELD_LP: low-pass of the velocity derivative (D term)
    acc_decouple: bool = True  # MPC_ACC_DECOUPLE: tilt from horizontal acceleration only

    @staticmethod
    def thr_min_for(hover_thrust: float) -> float:
        """MPC_THR_MIN is 0.12 in PX4; a light vehicle hovering at 0.14 needs less to descend
        (the parameter's default per vehicle, as an airframe file would set it)."""
        return min(0.12, 0.3 * hover_thrust)


# --------------------------------------------------------------------------------------
# body-rate loop (PX4 mc_rate_control + control_allocator)
# --------------------------------------------------------------------------------------
I_FACTOR_RATE = math.radians(400.0)  # RateControl::updateIntegral: I reduced on large errors


class RateController:
    """PX4's rate loop on normalized torque, then PX4's allocation:
    ``update(dt, rates_sp, thrust_norm, state) -> omega_cmd``.

    ``RateControl::update`` (``src/lib/rate_control/rate_control.cpp``): per axis
    ``torque = P e + int - D d(rate)/dt + FF rate_sp`` with ``e = rate_sp - rate``, gains from
    the MC_* parameters (``RateGains``: P, I, D times K); the integrator ``int += f I e dt``,
    ``f = max(0, 1 - (e / 400 deg/s)^2)``, limited to the MC_*_INT_LIM, not updated while
    landed, and not pushed further in the direction the allocator could not give
    (``updateIntegral`` with the previous allocation's unallocated torque). No gyroscopic
    compensation (PX4 has none). The derivative is the rate difference of successive loop
    ticks (PX4 low-passes the gyro derivative, IMU_DGYRO_CUTOFF; simbridge's rates are
    noise-free truth). The torque goes to ``Allocator`` (``MC_AIRMODE``), the motor thrust
    fractions through the thrust curve to rotor speeds.

    ``rates_sp_frd_rad_s``: desired p, q, r (body FRD). ``thrust_norm``: collective thrust,
    0..1 of ``params.max_thrust_N``. Returns the rotor speed command (rad/s, np.ndarray[4],
    vehicle-config motor order) for ``Plant.step``. After a call, ``motor_u`` holds the
    normalized motor commands (what SERVO_OUTPUT_RAW reports), ``torque_sp`` the normalized
    torque and ``saturated`` whether the allocator could not give it.
    """

    def __init__(
        self,
        params: VehicleParams,
        curve: ThrustCurve | None = None,
        gains: RateGains | None = None,
        airmode: int = 0,
    ):
        self.params = params
        self.allocator = Allocator(params, airmode)
        self.curve = curve or ThrustCurve.for_vehicle(params)
        self.gains = gains or RateGains.from_params(dict(params.airframe_params))
        self.reset()

    def set_gains(self, gains: RateGains) -> None:
        """New gains take effect at the next tick; the integrator is kept (PX4 keeps it on a
        parameter update) and takes the new limits at its next update."""
        self.gains = gains

    def set_curve(self, curve: ThrustCurve) -> None:
        self.curve = curve

    def reset(self) -> None:
        self._int = [0.0, 0.0, 0.0]
        self._prev_rates: tuple[float, float, float] | None = None
        self.motor_u = [0.0, 0.0, 0.0, 0.0]
        self.torque_sp = (0.0, 0.0, 0.0)
        self.saturated = False
        self.allocator.unallocated = (0.0, 0.0, 0.0)

    def update(
        self, dt_s: float, rates_sp_frd_rad_s, thrust_norm: float, state, landed: bool = False
    ) -> np.ndarray:
        rates = (float(state[10]), float(state[11]), float(state[12]))
        sp = tuple(float(v) for v in rates_sp_frd_rad_s)
        return np.array(self.update_fast(dt_s, sp, float(thrust_norm), rates, landed))

    def update_fast(
        self, dt_s: float, sp, thrust_norm: float, rates, landed: bool = False
    ) -> list[float]:
        """Scalar fast path of ``update``: floats in, list of 4 rotor speeds out."""
        g = self.gains
        prev = self._prev_rates
        self._prev_rates = rates
        # control_allocator_status of the previous allocation: the torque it could not give
        un = self.allocator.unallocated
        if un[0] * un[0] + un[1] * un[1] + un[2] * un[2] < ACHIEVED_SQ:
            un = (0.0, 0.0, 0.0)  # torque_setpoint_achieved
        tau = [0.0, 0.0, 0.0]
        for i in range(3):
            e = sp[i] - rates[i]
            d = 0.0
            if prev is not None and dt_s > 0.0:
                d = (rates[i] - prev[i]) / dt_s
            tau[i] = g.p[i] * e + self._int[i] - g.d[i] * d + g.ff[i] * sp[i]
            if not landed:  # updateIntegral
                if un[i] > FLT_EPSILON:
                    e = min(e, 0.0)
                elif un[i] < -FLT_EPSILON:
                    e = max(e, 0.0)
                f = e / I_FACTOR_RATE
                f = max(0.0, 1.0 - f * f)
                lim = g.int_lim[i]
                v = self._int[i] + f * g.i[i] * e * dt_s
                if math.isfinite(v):
                    self._int[i] = clip(v, -lim, lim)
        self.torque_sp = (tau[0], tau[1], tau[2])
        t = self.allocator.allocate(clip(thrust_norm, 0.0, 1.0), tau[0], tau[1], tau[2])
        self.saturated = self.allocator.saturated
        self.motor_u, omega = self.curve.outputs(t)
        return omega


# --------------------------------------------------------------------------------------
# attitude loop
# --------------------------------------------------------------------------------------
class AttitudeController:
    """Quaternion attitude P (PX4 AttitudeControl): ``update(q_sp, q, yawrate_ff) -> rates_sp``."""

    def __init__(self, gains: Gains | None = None):
        self.set_gains(gains or Gains())

    def set_gains(self, g: Gains) -> None:
        """``AttitudeControl::setProportionalGain(gain, yaw_weight)``: the yaw weight is
        clipped to [0, 1] and the yaw gain divided by it, so that MC_YAW_P stays the yaw
        gain once the mixing below has scaled the yaw error by the weight."""
        self.gains = g
        yw = clip(g.yaw_weight, 0.0, 1.0)
        kp = g.att_p
        self._kp = (kp[0], kp[1], kp[2] / yw if yw > 1e-4 else kp[2])
        self._yaw_w = yw
        self._rate_lim = tuple(math.radians(v) for v in g.rate_max_deg_s)

    def update(self, q_sp, q, yawrate_ff_rad_s: float = 0.0) -> tuple[float, float, float]:
        qd = q_sp
        e_z = dcm_z(q)
        e_z_d = dcm_z(qd)
        qd_red = quat_between(e_z, e_z_d)
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            qd_red = qd
        else:
            qd_red = qmul(qd_red, q)
        q_mix = qmul(qconj(qd_red), qd)
        if q_mix[0] < 0.0:
            q_mix = (-q_mix[0], -q_mix[1], -q_mix[2], -q_mix[3])
        w0 = clip(q_mix[0], -1.0, 1.0)
        w3 = clip(q_mix[3], -1.0, 1.0)
        yw = self._yaw_w
        qd = qmul(qd_red, (math.cos(yw * math.acos(w0)), 0.0, 0.0, math.sin(yw * math.asin(w3))))
        qe = qmul(qconj(q), qd)
        s = 2.0 if qe[0] >= 0.0 else -2.0
        kp, lim = self._kp, self._rate_lim
        rates = [s * qe[1] * kp[0], s * qe[2] * kp[1], s * qe[3] * kp[2]]
        if yawrate_ff_rad_s:
            # world-z yaw rate expressed in the body frame: R^T e3
            w, x, y, z = q
            rates[0] += 2.0 * (x * z - w * y) * yawrate_ff_rad_s
            rates[1] += 2.0 * (y * z + w * x) * yawrate_ff_rad_s
            rates[2] += (1.0 - 2.0 * (x * x + y * y)) * yawrate_ff_rad_s
        return tuple(clip(rates[i], -lim[i], lim[i]) for i in range(3))
