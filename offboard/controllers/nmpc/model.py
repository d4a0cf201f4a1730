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

    def thrust(self, w2: np.ndarray, gain: float) -> np.ndarray:
        """Collective thrust (n,) of the inputs (n, 4), with the thrust gain."""
        return gain * (w2 @ self.G[0])

    def _deriv(self, x, T, tau, hr, f_ext, tau_ext):
        v, q, w = x[:, 3:6], x[:, 6:10], x[:, 10:13]
        b3 = _body_z(q)
        acc = (-T[:, None] * b3 - self.kt * v + f_ext) / self.m
        acc[:, 2] += self.g
        p_, q_, r_ = w[:, 0], w[:, 1], w[:, 2]
        k = self._gyro_k
        # -w x I w - w x (0, 0, J_r omega_r) + tau - k_r w (eq. 8)
        gyro = np.column_stack([k[0] * q_ * r_ - q_ * hr, k[1] * p_ * r_ + p_ * hr, k[2] * p_ * q_])
        dw = (gyro + tau - self.kr * w + tau_ext) / self.I
        zero = np.zeros((len(x), 1))
        dq = 0.5 * qmul_many(q, np.hstack([zero, w]))
        return np.hstack([v, acc, dq, dw])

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
        tau = u @ self.G[1:4].T
        hr = self.Jr * (np.sqrt(u) @ self.spins)
        h = self.h
        for _ in range(self.substeps):
            k1 = self._deriv(x, T, tau, hr, f_ext, tau_ext)
            k2 = self._deriv(x + (0.5 * h) * k1, T, tau, hr, f_ext, tau_ext)
            k3 = self._deriv(x + (0.5 * h) * k2, T, tau, hr, f_ext, tau_ext)
            k4 = self._deriv(x + h * k3, T, tau, hr, f_ext, tau_ext)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            x[:, 6:10] /= np.linalg.norm(x[:, 6:10], axis=1)[:, None]
        return x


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
