"""The NMPC's prediction model: the full quaternion rigid body, vectorized over the horizon's
shooting nodes, and the manifold operations that join it to the 12-dimensional error state.

Motors (``MotorsModel``): eqs. (1), (2), (7), (8) of the paper as ``simbridge.physics`` has
them (the controller's own copy, never the plant: ``offboard.model`` rule), inputs W^2 held
over the period, classic RK4 with ``substeps`` steps per period; external force (world) and
torque (body) from the observer, thrust scaled by its thrust gain.

Rates (``RatesModel``): the modelled PX4 rate loop (``tracking.ratemodel``: exact per-axis map
over the period, the gyroscopic acceleration at the period's mean rates), the attitude turned
by the mean rate (exponential map), the translation with the thrust along the mid-period body
z axis (second order in the period).

Error coordinates (as the tracking MPC's): ``dp, dv`` world, ``d_theta = 2 vec(qa^-1 (x) qb)``
body, ``dw`` body; ``boxplus`` is their inverse, ``q (x) (1, d_theta / 2)`` normalized.
"""

from __future__ import annotations

import numpy as np

from simbridge.model.vehicle import VehicleParams

from ..tracking.ratemodel import RateLoopModel


def qmul_many(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of (n, 4) stacks (w, x, y, z)."""
    aw, ax, ay, az = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    bw, bx, by, bz = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=1,
    )


def dcm_many(q: np.ndarray) -> np.ndarray:
    """R(q) of an (n, 4) stack: (n, 3, 3), v_ned = R v_frd."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def _body_z(q: np.ndarray) -> np.ndarray:
    """Third column of R(q) for an (n, 4) stack."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)


def exp_many(rv: np.ndarray) -> np.ndarray:
    """Unit quaternions of rotation vectors (n, 3) (rad)."""
    a = np.sqrt(np.einsum("ni,ni->n", rv, rv))
    small = a < 1e-9
    s = np.where(small, 0.5, np.sin(0.5 * a) / np.where(small, 1.0, a))
    return np.column_stack([np.cos(0.5 * a), s[:, None] * rv])


def boxminus(xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """Error of states ``xa`` (n, 13) against ``xb`` (n, 13) in ``xb``'s tangent: (n, 12)."""
    qb = xb[:, 6:10] * np.array([1.0, -1.0, -1.0, -1.0])
    dq = qmul_many(qb, xa[:, 6:10])
    dq *= np.where(dq[:, :1] < 0.0, -1.0, 1.0)  # q and -q: the shorter way
    return np.column_stack([xa[:, 0:6] - xb[:, 0:6], 2.0 * dq[:, 1:4], xa[:, 10:13] - xb[:, 10:13]])


def boxplus(x: np.ndarray, d: np.ndarray) -> np.ndarray:
    """States ``x`` (n, 13) moved by errors ``d`` (n, 12) of their own tangent."""
    out = np.empty_like(x)
    out[:, 0:6] = x[:, 0:6] + d[:, 0:6]
    dq = np.column_stack([np.ones(len(d)), 0.5 * d[:, 6:9]])
    q = qmul_many(x[:, 6:10], dq)
    out[:, 6:10] = q / np.linalg.norm(q, axis=1)[:, None]
    out[:, 10:13] = x[:, 10:13] + d[:, 9:12]
    return out


class MotorsModel:
    """One period of the rigid body under held W^2 per motor, RK4 in ``substeps`` steps."""

    def __init__(self, p: VehicleParams, period_s: float, substeps: int = 1):
        self.h = period_s / substeps
        self.substeps = substeps
        self.G = np.asarray(p.mixer)
        self.spins = np.asarray(p.spins, float)
        self.Jr = p.rotor_inertia_kg_m2
        self.m = p.mass_kg
        self.g = p.gravity_m_s2
        self.I = np.asarray(p.inertia_kg_m2, float)
        self.kt = np.asarray(p.drag_translational_N_s_m, float)
        self.kr = np.asarray(p.drag_rotational_N_m_s, float)
        ix, iy, iz = self.I
        self._gyro_k = np.array([iy - iz, iz - ix, ix - iy])
        self._inv_I = 1.0 / self.I
        self.w2max = p.omega_max_rad_s**2

    def thrust(self, w2: np.ndarray, gain: float) -> np.ndarray:
        """Collective thrust (n,) of the inputs (n, 4), with the thrust gain."""
        return gain * (w2 @ self.G[0])

    def _deriv(self, x, T, tau, hr, f_ext, tau_ext):
        """Time derivative of states stored by rows (13, n): each quantity a contiguous row."""
        _, _, _, vx, vy, vz, qw, qx, qy, qz, p_, q_, r_ = x
        out = np.empty_like(x)
        out[0:3] = x[3:6]
        im, kt = 1.0 / self.m, self.kt
        # body z axis in NED (third column of R(q)); thrust along -z
        out[3] = (-T * (2.0 * (qx * qz + qw * qy)) - kt[0] * vx + f_ext[0]) * im
        out[4] = (-T * (2.0 * (qy * qz - qw * qx)) - kt[1] * vy + f_ext[1]) * im
        out[5] = (-T * (1.0 - 2.0 * (qx * qx + qy * qy)) - kt[2] * vz + f_ext[2]) * im + self.g
        out[6] = -0.5 * (qx * p_ + qy * q_ + qz * r_)
        out[7] = 0.5 * (qw * p_ + qy * r_ - qz * q_)
        out[8] = 0.5 * (qw * q_ + qz * p_ - qx * r_)
        out[9] = 0.5 * (qw * r_ + qx * q_ - qy * p_)
        k, kr, iI = self._gyro_k, self.kr, self._inv_I
        # -w x I w - w x (0, 0, J_r omega_r) + tau - k_r w (eq. 8)
        out[10] = (k[0] * q_ * r_ - q_ * hr + tau[0] - kr[0] * p_ + tau_ext[0]) * iI[0]
        out[11] = (k[1] * p_ * r_ + p_ * hr + tau[1] - kr[1] * q_ + tau_ext[1]) * iI[1]
        out[12] = (k[2] * p_ * q_ + tau[2] - kr[2] * r_ + tau_ext[2]) * iI[2]
        return out

    def step(
        self,
        x: np.ndarray,
        u: np.ndarray,
        f_ext: np.ndarray,
        tau_ext: np.ndarray,
        gain: float = 1.0,
    ) -> np.ndarray:
        """States (n, 13) after one period under W^2 inputs (n, 4)."""
        u = np.maximum(u, 0.0)
        T = self.thrust(u, gain)
        tau = self.G[1:4] @ u.T
        hr = self.Jr * (self.spins @ np.sqrt(u).T)
        h = self.h
        xt = np.ascontiguousarray(x.T)
        f, d = self._deriv, (T, tau, hr, f_ext, tau_ext)
        for _ in range(self.substeps):
            k1 = f(xt, *d)
            k2 = f(xt + (0.5 * h) * k1, *d)
            k3 = f(xt + (0.5 * h) * k2, *d)
            k4 = f(xt + h * k3, *d)
            k2 += k3
            k2 *= 2.0
            k2 += k1
            k2 += k4
            xt = xt + (h / 6.0) * k2
            xt[6:10] /= np.sqrt(np.einsum("ij,ij->j", xt[6:10], xt[6:10]))
        return xt.T.copy()

    def jacobians(self, x: np.ndarray, u: np.ndarray, gain: float, dt: float):
        """The error-state Jacobians of one period at the nodes (x (n, 13), W^2 u (n, 4)):
        ``Ad`` (n, 12, 12), ``Bd`` (n, 12, 4) for inputs normalized by W_max^2, from the
        continuous ``A``, ``B`` by the second-order series (as ``tracking``'s linearization,
        whose equations these are, written out for the horizon's few nodes)."""
        n = len(x)
        q, w = x[:, 6:10], x[:, 10:13]
        R = dcm_many(q)
        T = self.thrust(u, gain)
        A = np.zeros((n, 12, 12))
        i3 = np.arange(3)
        A[:, i3, 3 + i3] = 1.0
        A[:, 3 + i3, 3 + i3] = -self.kt / self.m
        # d(-T/m R e3)/d(theta) = T/m R [e3]x: columns R e2, -R e1, 0
        Tm = (T / self.m)[:, None]
        A[:, 3:6, 6] = Tm * R[:, :, 1]
        A[:, 3:6, 7] = -Tm * R[:, :, 0]
        wx, wy, wz = w[:, 0], w[:, 1], w[:, 2]
        # -[w]x on the attitude error, identity from the rates error
        A[:, 6, 7], A[:, 6, 8], A[:, 7, 6] = wz, -wy, -wz
        A[:, 7, 8], A[:, 8, 6], A[:, 8, 7] = wx, wy, -wx
        A[:, 6 + i3, 9 + i3] = 1.0
        # d/dw of (-w x I w - k_r w) / I
        ix, iy, iz = self.I
        kr, iI = self.kr, self._inv_I
        A[:, 9, 9] = -kr[0] * iI[0]
        A[:, 9, 10] = (iy - iz) * wz * iI[0]
        A[:, 9, 11] = (iy - iz) * wy * iI[0]
        A[:, 10, 9] = (iz - ix) * wz * iI[1]
        A[:, 10, 10] = -kr[1] * iI[1]
        A[:, 10, 11] = (iz - ix) * wx * iI[1]
        A[:, 11, 9] = (ix - iy) * wy * iI[2]
        A[:, 11, 10] = (ix - iy) * wx * iI[2]
        A[:, 11, 11] = -kr[2] * iI[2]
        Bc = np.zeros((n, 12, 4))
        Gs = self.G * self.w2max
        Bc[:, 3:6, :] = (-gain / self.m) * R[:, :, 2, None] * Gs[0][None, None, :]
        Bc[:, 9:12, :] = (Gs[1:4] * iI[:, None])[None]
        AA = A @ A
        Ad = A * dt
        Ad += AA * (0.5 * dt * dt)
        Ad[:, np.arange(12), np.arange(12)] += 1.0
        Bd = Bc * dt
        Bd += (A @ Bc) * (0.5 * dt * dt)
        return Ad, Bd


class RatesModel:
    """One period under held (thrust / T_max, body-rate setpoints): the modelled rate loop."""

    def __init__(self, p: VehicleParams, period_s: float, rate_model: RateLoopModel):
        self.dt = period_s
        self.m = p.mass_kg
        self.g = p.gravity_m_s2
        self.I = np.asarray(p.inertia_kg_m2, float)
        self.kt = np.asarray(p.drag_translational_N_s_m, float)
        self.phi, self.gam, self.gam_g = rate_model.period_map()

    def _gyro(self, w: np.ndarray) -> np.ndarray:
        return -np.cross(w, w * self.I) / self.I

    def step(
        self,
        x: np.ndarray,
        u: np.ndarray,
        f_ext: np.ndarray,
        tau_ext: np.ndarray,
        gain: float = 1.0,
        T_max: float = 1.0,
    ) -> np.ndarray:
        """States (n, 13) after one period under inputs (n, 4); the external torque enters
        as an extra angular acceleration, as in the tracking MPC's latency predictor."""
        dt = self.dt
        w0 = x[:, 10:13]
        ext = tau_ext / self.I
        w1 = self.phi * w0 + self.gam * u[:, 1:4] + self.gam_g * (self._gyro(w0) + ext)
        w1 = self.phi * w0 + self.gam * u[:, 1:4] + self.gam_g * (self._gyro(0.5 * (w0 + w1)) + ext)
        wm = 0.5 * (w0 + w1)
        q0 = x[:, 6:10]
        q_mid = qmul_many(q0, exp_many(0.5 * dt * wm))
        q1 = qmul_many(q0, exp_many(dt * wm))
        T = gain * T_max * u[:, 0]
        v0 = x[:, 3:6]
        acc = (-T[:, None] * _body_z(q_mid) + f_ext) / self.m
        acc[:, 2] += self.g
        # linear drag at the mid-period velocity (implicit midpoint, solved exactly)
        acc = (acc - self.kt * v0 / self.m) / (1.0 + 0.5 * dt * self.kt / self.m)
        out = np.empty_like(x)
        out[:, 0:3] = x[:, 0:3] + dt * v0 + (0.5 * dt * dt) * acc
        out[:, 3:6] = v0 + dt * acc
        out[:, 6:10] = q1 / np.linalg.norm(q1, axis=1)[:, None]
        out[:, 10:13] = w1
        return out
