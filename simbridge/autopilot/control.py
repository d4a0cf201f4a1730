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
* ``RateController``      - ``src/modules/mc_rate_control`` +
  ``ControlAllocationSequentialDesaturation``
  (airmode off: reduce thrust, then roll/pitch, then yaw, to keep motors in range).

Gains are expressed in acceleration units (m/s^2 per m/s, rad/s^2 per rad/s) and turned
into thrust and torque through the vehicle's mass, inertia, hover thrust and mixer, so the
same defaults fly both ``paper_quad`` (hover 0.141) and ``iris_x`` (hover 0.521).

Public, documented API (the offboard package uses ``RateController`` for ``--control rates``;
the in-process runner, offboard.flight.inprocess, flies it in-process)::

    rc = RateController(params)                      # params: simbridge.model.vehicle.VehicleParams
    omega_cmd = rc.update(dt_s, rates_sp_frd_rad_s, thrust_norm, state)   # -> np.ndarray[4]

``thrust_norm`` is the collective thrust normalized so that 1.0 = every motor at maximum
(``params.max_thrust_N``); ``state`` is the 17-vector of ``simbridge.physics``.
Written in scalar Python (faster than numpy for 3- and 4-vectors at 1 kHz).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.quat import dcm_z, qconj, qmul, quat_between
from ..model.thrust_curve import ThrustCurve
from ..model.vehicle import VehicleParams

G = 9.81  # PX4's CONSTANTS_ONE_G, used only to scale hover thrust


def clip(v: float, lo: float, hi: float) -> float:
    """v limited to [lo, hi] (lo wins if lo > hi, as PX4's math::constrain)."""
    return lo if v < lo else min(v, hi)


# --------------------------------------------------------------------------------------
# gains
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Gains:
    """Cascade gains in acceleration units (vehicle independent), PX4 defaults where PX4
    has the same units (MPC_*), our own for the rate loop (PX4's are in normalized torque)."""

    # body-rate PID, angular acceleration per rate error (1/s, 1/s^2, -)
    rate_p: tuple[float, float, float] = (18.0, 18.0, 8.0)
    rate_i: tuple[float, float, float] = (15.0, 15.0, 4.0)
    rate_d: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # rate-setpoint feedforward (MC_ROLLRATE_FF, MC_PITCHRATE_FF, MC_YAWRATE_FF), angular
    # acceleration per rad/s of setpoint. None: the vehicle's own rotational damping k_r / I,
    # the value that makes a steady rate need no integrator (PX4's default 0 leaves the drag
    # k_r w to the I term, which at 15/s takes seconds: a 3 rad/s loop then lags by ~40 %).
    rate_ff: tuple[float, float, float] | None = None
    rate_int_lim_frac: float = 0.3  # of the angular acceleration authority (MC_RR_INT_LIM 0.3)
    # attitude P (MC_ROLL_P, MC_PITCH_P, MC_YAW_P) and rate limits (MC_*RATE_MAX, deg/s)
    att_p: tuple[float, float, float] = (6.5, 6.5, 2.8)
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

    @staticmethod
    def thr_min_for(hover_thrust: float) -> float:
        """MPC_THR_MIN is 0.12 in PX4; a light vehicle hovering at 0.14 needs less to descend."""
        return min(0.12, 0.3 * hover_thrust)


# --------------------------------------------------------------------------------------
# control allocation
# --------------------------------------------------------------------------------------
class Mixer:
    """Wrench (T, tau) -> per-motor thrust fractions in [0, 1], with PX4's sequential
    desaturation (airmode disabled): first only reduce collective thrust, then reduce roll
    and pitch, then add as much yaw as fits (with 15 % headroom taken from thrust)."""

    def __init__(self, params: VehicleParams, curve: ThrustCurve | None = None):
        self.params = params
        self.curve = curve or ThrustCurve.for_vehicle(params)
        f_max = params.omega_max_rad_s**2
        M = params.mixer * f_max  # wrench = M @ t
        Minv = np.linalg.inv(M)
        self._cols = [[float(Minv[i, j]) for i in range(4)] for j in range(4)]  # columns
        self.t_min = (params.omega_min_rad_s / params.omega_max_rad_s) ** 2
        self.saturated = False

    def allocate(self, thrust_N: float, tx: float, ty: float, tz: float) -> list[float]:
        cT, cR, cP, cY = self._cols
        lo, hi = self.t_min, 1.0
        sp = [cT[i] * thrust_N + cR[i] * tx + cP[i] * ty for i in range(4)]
        self.saturated = False
        full = [sp[i] + cY[i] * tz for i in range(4)]
        if min(full) >= lo and max(full) <= hi:
            return full  # nothing saturates: the exact allocation (the common case)
        self.saturated = True  # the demand had to be changed to fit the motors
        _desaturate(sp, cT, lo, hi, reduce_only=True)
        _desaturate(sp, cR, lo, hi)
        _desaturate(sp, cP, lo, hi)
        # yaw: add, then reduce yaw to fit; allow some response at full thrust
        y = [cY[i] * tz for i in range(4)]
        for i in range(4):
            sp[i] += y[i]
        _desaturate(sp, cY, lo, hi)
        _desaturate(sp, cT, lo, hi + 0.15)
        _desaturate(sp, cT, lo, hi, reduce_only=True)
        return [lo if v < lo else min(v, hi) for v in sp]


def _desat_gain(d, sp, lo, hi) -> float:
    k_min = k_max = 0.0
    for di, si in zip(d, sp):
        if abs(di) < 1e-12:
            continue
        if si < lo:
            k = (lo - si) / di
            k_min, k_max = min(k_min, k), max(k_max, k)
        if si > hi:
            k = (hi - si) / di
            k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


def _desaturate(sp, d, lo, hi, reduce_only: bool = False) -> None:
    """PX4 ``desaturateActuators``: move sp along d to minimise saturation."""
    k1 = _desat_gain(d, sp, lo, hi)
    if reduce_only and k1 > 0.0:
        return
    for i in range(4):
        sp[i] += k1 * d[i]
    k2 = 0.5 * _desat_gain(d, sp, lo, hi)
    if reduce_only and k2 > 0.0:
        return
    for i in range(4):
        sp[i] += k2 * d[i]


# --------------------------------------------------------------------------------------
# body-rate loop
# --------------------------------------------------------------------------------------
class RateController:
    """Body-rate PID + allocation: ``update(dt, rates_sp, thrust_norm, state) -> omega_cmd``.

    ``rates_sp_frd_rad_s``: desired p, q, r (body FRD). ``thrust_norm``: collective thrust,
    0..1 of ``params.max_thrust_N``. Returns the rotor speed command (rad/s, np.ndarray[4],
    vehicle-config motor order) for ``Plant.step``. After a call, ``motor_u`` holds the
    normalized motor commands (what SERVO_OUTPUT_RAW reports) and ``saturated`` whether the
    allocator had to clip.
    """

    def __init__(
        self, params: VehicleParams, curve: ThrustCurve | None = None, gains: Gains | None = None
    ):
        self.params = params
        self.gains = gains or Gains()
        self.mixer = Mixer(params, curve)
        self.curve = self.mixer.curve
        self._I = tuple(params.inertia_kg_m2)
        lower, upper = params.wrench_bounds()
        self._tau_max = tuple(float(min(-lower[i], upper[i])) for i in (1, 2, 3))
        self._alpha_max = tuple(t / i for t, i in zip(self._tau_max, self._I))
        self._int_lim = tuple(self.gains.rate_int_lim_frac * a for a in self._alpha_max)
        ff = self.gains.rate_ff
        kr = params.drag_rotational_N_m_s
        if ff is None:
            self._ff = tuple(float(kr[i]) / self._I[i] for i in range(3))
        else:
            self._ff = tuple(float(v) for v in ff)
        self.reset()

    def set_curve(self, curve: ThrustCurve) -> None:
        self.mixer.curve = curve
        self.curve = curve

    def reset(self) -> None:
        self._int = [0.0, 0.0, 0.0]
        self._prev_rates: tuple[float, float, float] | None = None
        self.motor_u = [0.0, 0.0, 0.0, 0.0]
        self.saturated = False

    def update(self, dt_s: float, rates_sp_frd_rad_s, thrust_norm: float, state) -> np.ndarray:
        rates = (float(state[10]), float(state[11]), float(state[12]))
        sp = tuple(float(v) for v in rates_sp_frd_rad_s)
        return np.array(self.update_fast(dt_s, sp, float(thrust_norm), rates))

    def update_fast(self, dt_s: float, sp, thrust_norm: float, rates) -> list[float]:
        """Scalar fast path of ``update``: floats in, list of 4 rotor speeds out."""
        g = self.gains
        I = self._I  # noqa: E741 - the inertia, as in the equations
        prev = self._prev_rates
        self._prev_rates = rates
        tau = [0.0, 0.0, 0.0]
        for i in range(3):
            e = sp[i] - rates[i]
            d = 0.0
            if prev is not None and dt_s > 0.0 and g.rate_d[i] != 0.0:
                d = (rates[i] - prev[i]) / dt_s
            # PX4 RateControl::update: P e + I - D accel + FF rate_sp
            alpha = g.rate_p[i] * e + self._int[i] - g.rate_d[i] * d + self._ff[i] * sp[i]
            if not self.saturated:
                lim = self._int_lim[i]
                self._int[i] = clip(self._int[i] + g.rate_i[i] * e * dt_s, -lim, lim)
            tau[i] = I[i] * alpha
        # gyroscopic compensation (w x I w): PX4 leaves it to the integrator; cheap here
        p, q, r = rates
        tau[0] += (I[2] - I[1]) * q * r
        tau[1] += (I[0] - I[2]) * p * r
        tau[2] += (I[1] - I[0]) * p * q
        T = clip(thrust_norm, 0.0, 1.0) * self.params.max_thrust_N
        t = self.mixer.allocate(T, tau[0], tau[1], tau[2])
        self.saturated = self.mixer.saturated
        curve = self.curve
        self.motor_u = [curve.command(ti) for ti in t]
        return [curve.rotor_speed(u) for u in self.motor_u]


# --------------------------------------------------------------------------------------
# attitude loop
# --------------------------------------------------------------------------------------
class AttitudeController:
    """Quaternion attitude P (PX4 AttitudeControl): ``update(q_sp, q, yawrate_ff) -> rates_sp``."""

    def __init__(self, gains: Gains | None = None):
        g = gains or Gains()
        self.gains = g
        kp = g.att_p
        self._kp = (kp[0], kp[1], kp[0])  # yaw acts through the yaw weight below
        self._yaw_w = clip(kp[2] / kp[0], 0.0, 1.0) if kp[0] > 0 else 0.0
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
