"""The controllers' own models of the quadrotor (never the truth plant of simbridge.physics).

``RigidBody`` (end of this file) is the nonlinear model a controller predicts with. The rest is
the paper's linear model: eqs. (7), (8), (2) linearized at hover, discretized with a ZOH.

States (12): position NED, velocity NED, attitude error eta, body rates. At hover with yaw 0,
``eta`` is the vector part of the attitude quaternion; in the controller it is computed as
``eta = -vec(q_err)`` with ``q_err = q_ref (x) conj(q)`` (Sec. 3.2), i.e. the vector part of
``q (x) conj(q_ref)``, so that eta = q_vec when q_ref = 1.

Inputs (4): the paper's u = (u1, u2, u3, u4) as deviations from the trim u_T = (m g, 0, 0, 0):
u1 thrust (N), u2 and u3 roll and pitch torque divided by the arm length l (N), u4 yaw torque
(N m); eq. (8) applies ``(l u2, l u3, u4)``.

Linearization at hover (q = 1, w = 0, omega_r = 0 since all rotors turn equally):
  x'' = -2 g eta_y - (k_tx/m) x',   y'' = 2 g eta_x - (k_ty/m) y',   z'' = -u1/m - (k_tz/m) z'
  eta' = w / 2,   I w' = (l u2, l u3, u4) - k_r w
The continuous poles are then 0 x3 (position), -k_t/m (velocity), 0 x3 (attitude),
-k_r/I (rates): the paper's list in Sec. 4.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from simbridge.model.vehicle import VehicleParams

NX, NU = 12, 4


@dataclass(frozen=True)
class LinearModel:
    A: np.ndarray  # continuous 12 x 12
    B: np.ndarray  # continuous 12 x 4
    Ad: np.ndarray
    Bd: np.ndarray
    Ts: float
    u_trim: np.ndarray  # (m g, 0, 0, 0)


def hover_model(p: VehicleParams, Ts: float) -> LinearModel:
    m, g, l = p.mass_kg, p.gravity_m_s2, p.arm_length_m
    Ix, Iy, Iz = p.inertia_kg_m2
    kt, kr = p.drag_translational_N_s_m, p.drag_rotational_N_m_s
    A = np.zeros((NX, NX))
    B = np.zeros((NX, NU))
    A[0:3, 3:6] = np.eye(3)
    A[3, 3], A[4, 4], A[5, 5] = -kt[0] / m, -kt[1] / m, -kt[2] / m
    A[3, 7] = -2.0 * g  # x'' from eta_y: R e3 ~ (2 eta_y, -2 eta_x, 1), thrust along -z
    A[4, 6] = 2.0 * g
    B[5, 0] = -1.0 / m
    A[6:9, 9:12] = 0.5 * np.eye(3)
    A[9, 9], A[10, 10], A[11, 11] = -kr[0] / Ix, -kr[1] / Iy, -kr[2] / Iz
    B[9, 1], B[10, 2], B[11, 3] = l / Ix, l / Iy, 1.0 / Iz
    Ad, Bd = zoh(A, B, Ts)
    return LinearModel(A, B, Ad, Bd, Ts, np.array([m * g, 0.0, 0.0, 0.0]))


def zoh(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization via the augmented matrix exponential."""
    n, k = B.shape
    M = np.zeros((n + k, n + k))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * Ts)
    return E[:n, :n], E[:n, n:]


def paper_to_wrench(p: VehicleParams, u: np.ndarray) -> np.ndarray:
    """(u1, u2, u3, u4) -> (T, tau_x, tau_y, tau_z)."""
    l = p.arm_length_m
    return np.array([u[0], l * u[1], l * u[2], u[3]])


def wrench_to_paper(p: VehicleParams, w: np.ndarray) -> np.ndarray:
    l = p.arm_length_m
    return np.array([w[0], w[1] / l, w[2] / l, w[3]])


class RigidBody:
    """The controllers' own nonlinear model: the quadrotor of eqs. (1), (2), (7), (8) with the
    rotors at their commanded speed (no motor lag), integrated by RK4 with the quaternion
    renormalized, and the ground at z = 0 (NED).

    The equations and their order of operations are those of the truth plant,
    ``simbridge.physics.Plant.step`` (its lag-free branch) and ``Plant._ground_contact``: the
    source of truth. This copy exists so that a controller never runs the vehicle's physics;
    tests/test_model.py checks that both agree to the last bit on random states. Kept in
    scalar Python for the same reason as the plant (faster than numpy for 13 numbers).

    ``step(x, omega_cmd, f_ext_ned, tau_ext_frd) -> x_next`` on the 13-state (pos NED, vel
    NED, quat wxyz, body rates FRD); pure.
    """

    def __init__(self, params: VehicleParams, dt_s: float):
        self.params = params
        self.dt_s = float(dt_s)
        self._G = [[float(v) for v in row] for row in params.mixer]
        self._spins = [float(s) for s in params.spins]

    def clip_cmd(self, omega_cmd) -> list[float]:
        lo, hi = self.params.omega_min_rad_s, self.params.omega_max_rad_s
        out = []
        for w in omega_cmd:
            w = float(w)
            if not math.isfinite(w):
                w = lo
            out.append(hi if w > hi else lo if w < lo else w)
        return out

    def wrench(self, rotor_rad_s) -> tuple[float, float, float, float, float]:
        """(T, tau_x, tau_y, tau_z, omega_r) = (G W^2, sum(spin_i W_i))."""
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

    def step(
        self, x: np.ndarray, omega_cmd, f_ext_ned=(0.0, 0.0, 0.0), tau_ext_frd=(0.0, 0.0, 0.0)
    ) -> np.ndarray:
        """One RK4 step of dt_s, rotor command and external wrench held constant."""
        p = self.params
        dt = self.dt_s
        inv_m = 1.0 / p.mass_kg
        g = p.gravity_m_s2
        Ix, Iy, Iz = p.inertia_kg_m2
        Jr = p.rotor_inertia_kg_m2
        ktx, kty, ktz = p.drag_translational_N_s_m
        krx, kry, krz = p.drag_rotational_N_m_s
        fx, fy, fz = (float(v) for v in f_ext_ned)
        ex, ey, ez = (float(v) for v in tau_ext_frd)
        if not all(map(math.isfinite, (fx, fy, fz, ex, ey, ez))):
            fx = fy = fz = ex = ey = ez = 0.0
        cmd = self.clip_cmd(omega_cmd)
        s = x.tolist()

        def f(s, wrench):
            _, _, _, vx, vy, vz, qw, qx, qy, qz, wp, wq, wr_ = s[:13]
            T, tx, ty, tz, omr = wrench
            # (7): m a = m g e3 + R (0, 0, -T) - k_t v + f, with R e3 the third column of R(q)
            r02 = 2.0 * (qx * qz + qw * qy)
            r12 = 2.0 * (qy * qz - qw * qx)
            r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
            ax = (-T * r02 - ktx * vx + fx) * inv_m
            ay = (-T * r12 - kty * vy + fy) * inv_m
            az = g + (-T * r22 - ktz * vz + fz) * inv_m
            hr = Jr * omr
            # (8): I w' = -w x I w - w x (0, 0, J_r omega_r) + tau - k_r w + tau_ext
            dp = ((Iy - Iz) * wq * wr_ - wq * hr + tx - krx * wp + ex) / Ix
            dq = ((Iz - Ix) * wp * wr_ + wp * hr + ty - kry * wq + ey) / Iy
            dr = ((Ix - Iy) * wp * wq + tz - krz * wr_ + ez) / Iz
            # (2): q' = 1/2 q (x) (0, w)
            dqw = 0.5 * (-qx * wp - qy * wq - qz * wr_)
            dqx = 0.5 * (qw * wp + qy * wr_ - qz * wq)
            dqy = 0.5 * (qw * wq + qz * wp - qx * wr_)
            dqz = 0.5 * (qw * wr_ + qx * wq - qy * wp)
            return [vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz, dp, dq, dr]

        wr = self.wrench(cmd)
        h2 = 0.5 * dt
        k1 = f(s, wr)
        k2 = f([a + h2 * b for a, b in zip(s, k1)], wr)
        k3 = f([a + h2 * b for a, b in zip(s, k2)], wr)
        k4 = f([a + dt * b for a, b in zip(s, k3)], wr)
        h6 = dt / 6.0
        n = [
            a + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(s[:13], k1, k2, k3, k4)
        ]
        qn = math.sqrt(n[6] * n[6] + n[7] * n[7] + n[8] * n[8] + n[9] * n[9])
        n[6] /= qn
        n[7] /= qn
        n[8] /= qn
        n[9] /= qn
        if n[2] >= 0.0:
            self._ground_contact(n, cmd, fz)
        return np.array(n)

    def _ground_contact(self, n: list, W: list, fz: float) -> None:
        """Never below z = 0; at rest, levelled to its heading, unless the thrust lifts it."""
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
