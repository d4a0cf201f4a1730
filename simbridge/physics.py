"""Truth physics: quaternion rigid-body quadrotor, eqs. (1), (2), (7), (8) of the paper.

Pure: ``Plant.step(x, omega_cmd, f_ext, tau_ext) -> x_next`` never mutates its input and
does no I/O. The state is one float vector (see ``State`` for the slices):

====== ================== ==========================================
index  name               meaning
====== ================== ==========================================
0:3    pos_ned_m          position, world NED (z down, ground at 0)
3:6    vel_ned_m_s        velocity, world NED
6:10   quat_wxyz          attitude, Hamilton, body FRD -> world NED
10:13  rates_frd_rad_s    body rates p, q, r
13:17  rotor_rad_s        rotor speeds W_1..W_4 (>= 0)
====== ================== ==========================================

Translational (7):  m a = m g e3 + R(q) (0, 0, -T) - k_t v + f_ext
Rotational (8):     I w' = -w x I w - w x (0, 0, J_r omega_r) + tau - k_r w + tau_ext
Kinematics (2):     q' = 1/2 q (x) (0, w)
with (T, tau) = G W^2 from the mixer and omega_r = sum(spin_i W_i).

A plant's rotor drag (``VehicleParams.rotor_drag_N_s2_m`` = k_rd, 0 for every vehicle file;
see ``simbridge.model.plant`` for the literature) adds to f_ext in (7) the in-plane body force
``R(q) (-k_rd sum(W_i) (v_b,x, v_b,y, 0))`` with ``v_b = R(q)^T v``; with k_rd = 0 the step is
the one without it, to the bit.

The integrator is classic fixed-step RK4; the quaternion is renormalized after every step.
The fast path (``model.rk4``) is written in scalar Python (faster than numpy for 17
numbers); ``derivative`` is the plain vector form, used by the tests to check the fast path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .model.rk4 import make_rk4
from .model.vehicle import VehicleParams

N_STATE = 17
POS, VEL, QUAT, RATES, ROTORS = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, 17)

# The default "no external force / torque" of ``derivative``: one shared array, only ever
# read (added to fresh arrays), so it is made read-only to keep it that way.
_ZERO3 = np.zeros(3)
_ZERO3.flags.writeable = False
# ``Plant.step``'s default external wrench: none (the step skips reading it)
_NO_WRENCH = (0.0, 0.0, 0.0)
isfinite = math.isfinite


def _clip(w: float, lo: float, hi: float) -> float:
    if not isfinite(w):
        w = lo  # a non-finite command never reaches the physics: rotor idles
    return hi if w > hi else lo if w < lo else w


class State:
    """Named views of a state vector (no copies)."""

    @staticmethod
    def make(
        pos_ned_m=(0.0, 0.0, 0.0),
        vel_ned_m_s=(0.0, 0.0, 0.0),
        quat_wxyz=(1.0, 0.0, 0.0, 0.0),
        rates_frd_rad_s=(0.0, 0.0, 0.0),
        rotor_rad_s=(0.0, 0.0, 0.0, 0.0),
    ) -> np.ndarray:
        x = np.zeros(N_STATE)
        x[POS], x[VEL], x[QUAT] = pos_ned_m, vel_ned_m_s, quat_wxyz
        x[RATES], x[ROTORS] = rates_frd_rad_s, rotor_rad_s
        return x


def derivative(
    p: VehicleParams,
    x: np.ndarray,
    omega_cmd: np.ndarray,
    f_ext_ned: np.ndarray = _ZERO3,
    tau_ext_frd: np.ndarray = _ZERO3,
) -> np.ndarray:
    """Vector form of eqs. (2), (7), (8): the reference implementation (slow, clear)."""
    from .model.quat import multiply, to_dcm

    v, q, w, W = x[VEL], x[QUAT], x[RATES], x[ROTORS]
    if p.motor_time_constant_s > 0:
        W_dot = (
            np.clip(omega_cmd, p.omega_min_rad_s, p.omega_max_rad_s) - W
        ) / p.motor_time_constant_s
    else:
        W = np.clip(omega_cmd, p.omega_min_rad_s, p.omega_max_rad_s)
        W_dot = np.zeros(4)
    T, tx, ty, tz = p.mixer @ (W**2)
    omega_r = float(p.spins @ W)
    I = np.diag(p.inertia_kg_m2)
    R = to_dcm(q)
    v_body = R.T @ v
    f_rotor_drag = R @ (
        -p.rotor_drag_N_s2_m * float(np.sum(W)) * np.array([1.0, 1.0, 0.0]) * v_body
    )
    acc = (
        np.array([0.0, 0.0, p.mass_kg * p.gravity_m_s2])
        + R @ np.array([0.0, 0.0, -T])
        - np.array(p.drag_translational_N_s_m) * v
        + f_rotor_drag
        + f_ext_ned
    ) / p.mass_kg
    w_dot = np.linalg.solve(
        I,
        -np.cross(w, I @ w)
        - np.cross(w, np.array([0.0, 0.0, p.rotor_inertia_kg_m2 * omega_r]))
        + np.array([tx, ty, tz])
        - np.array(p.drag_rotational_N_m_s) * w
        + tau_ext_frd,
    )
    q_dot = 0.5 * multiply(q, np.array([0.0, *w]))
    return np.concatenate([v, acc, q_dot, w_dot, W_dot])


@dataclass(frozen=True)
class StepInfo:
    on_ground: bool


class Plant:
    """Fixed-step RK4 integrator of the truth model for one vehicle."""

    def __init__(self, params: VehicleParams, dt_s: float = 1e-3):
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError("dt_s must be a positive finite number")
        self.params = params
        self.dt_s = float(dt_s)
        self._G = [[float(v) for v in row] for row in params.mixer]
        self._spins = [float(s) for s in params.spins]
        tau = params.motor_time_constant_s
        # A lag much shorter than the step is no lag at this resolution (and RK4 would be
        # unstable for dt/tau > 2.78): treat it as instantaneous.
        self._lag = tau if tau >= 0.5 * self.dt_s else 0.0
        self._k_rd = float(params.rotor_drag_N_s2_m)
        self._rk4 = make_rk4(params, self.dt_s, self._lag, self._k_rd)
        self._lo, self._hi = params.omega_min_rad_s, params.omega_max_rad_s

    # -- helpers ---------------------------------------------------------------------
    def clip_cmd(self, omega_cmd) -> list[float]:
        """The command the physics applies: each rotor speed clipped to the motor's range, a
        non-finite one idle (it never reaches the physics). Written out for four rotors
        (``_clip``'s rule, one call a rotor was a tenth of the step)."""
        lo, hi = self._lo, self._hi
        if len(omega_cmd) != 4:
            return [_clip(float(w), lo, hi) for w in omega_cmd]
        w0, w1, w2, w3 = omega_cmd
        w0, w1, w2, w3 = float(w0), float(w1), float(w2), float(w3)
        if not (isfinite(w0) and isfinite(w1) and isfinite(w2) and isfinite(w3)):
            return [_clip(w, lo, hi) for w in (w0, w1, w2, w3)]
        return [
            hi if w0 > hi else lo if w0 < lo else w0,
            hi if w1 > hi else lo if w1 < lo else w1,
            hi if w2 > hi else lo if w2 < lo else w2,
            hi if w3 > hi else lo if w3 < lo else w3,
        ]

    def wrench(self, rotor_rad_s) -> tuple[float, float, float, float, float]:
        """(T, tau_x, tau_y, tau_z, omega_r) for given rotor speeds."""
        G, s = self._G, self._spins
        w2 = [w * w for w in rotor_rad_s]
        T = G[0][0] * w2[0] + G[0][1] * w2[1] + G[0][2] * w2[2] + G[0][3] * w2[3]
        tx = G[1][0] * w2[0] + G[1][1] * w2[1] + G[1][2] * w2[2] + G[1][3] * w2[3]
        ty = G[2][0] * w2[0] + G[2][1] * w2[1] + G[2][2] * w2[2] + G[2][3] * w2[3]
        tz = G[3][0] * w2[0] + G[3][1] * w2[1] + G[3][2] * w2[2] + G[3][3] * w2[3]
        wr = (
            s[0] * rotor_rad_s[0]
            + s[1] * rotor_rad_s[1]
            + s[2] * rotor_rad_s[2]
            + s[3] * rotor_rad_s[3]
        )
        return T, tx, ty, tz, wr

    def on_ground(self, x: np.ndarray) -> bool:
        return bool(x[2] >= -1e-9)

    # -- the step --------------------------------------------------------------------
    def step(
        self,
        x: np.ndarray,
        omega_cmd,
        f_ext_ned=_NO_WRENCH,
        tau_ext_frd=_NO_WRENCH,
    ) -> np.ndarray:
        """One RK4 step of dt_s with the rotor command and external wrench held constant."""
        if f_ext_ned is _NO_WRENCH and tau_ext_frd is _NO_WRENCH:
            fx = fy = fz = ex = ey = ez = 0.0
        else:
            fx, fy, fz = (float(v) for v in f_ext_ned)
            ex, ey, ez = (float(v) for v in tau_ext_frd)
            if not all(map(isfinite, (fx, fy, fz, ex, ey, ez))):
                fx = fy = fz = ex = ey = ez = 0.0  # a broken disturbance never poisons the state
        n, W_new = self._rk4(x.tolist(), self.clip_cmd(omega_cmd), fx, fy, fz, ex, ey, ez)
        qn = math.sqrt(n[6] * n[6] + n[7] * n[7] + n[8] * n[8] + n[9] * n[9])
        n[6] /= qn
        n[7] /= qn
        n[8] /= qn
        n[9] /= qn
        n.extend(W_new)
        if n[2] >= 0.0:
            self._ground_contact(n, W_new, fz)
        return np.array(n)

    def _ground_contact(self, n: list, W: list, fz: float) -> None:
        """Ground at z = 0: never below it; at rest when the vehicle cannot lift off.

        Inelastic contact: downward velocity is removed. If the thrust's vertical
        component (plus any external force) does not exceed the weight, the vehicle rests:
        zero velocity and rates, attitude levelled to its heading (a quadrotor on its legs).
        """
        p = self.params
        n[2] = 0.0
        if n[5] > 0.0:
            n[5] = 0.0
        T = self.wrench(W)[0]
        qw, qx, qy, qz = n[6:10]
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        if T * r22 - fz <= p.mass_kg * p.gravity_m_s2:
            n[3] = n[4] = n[5] = 0.0
            n[10] = n[11] = n[12] = 0.0
            yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
            n[6], n[7], n[8], n[9] = math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)

    def hover_state(self, pos_ned_m=(0.0, 0.0, -1.0), yaw_rad: float = 0.0) -> np.ndarray:
        w = self.params.hover_omega_rad_s
        return State.make(
            pos_ned_m=pos_ned_m,
            quat_wxyz=(math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)),
            rotor_rad_s=(w, w, w, w),
        )
