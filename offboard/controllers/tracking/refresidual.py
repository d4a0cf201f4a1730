"""The reference's own one-period error under the controller's model (``motors``).

The LTV error model ``dx_{k+1} = Ad_k dx_k + Bd_k du_k + c_k`` assumes that the reference is
a solution of the discrete model with its feedforward held over the period: ``dx = 0, du = 0``
gives ``dx_{k+1} = 0``. It is not: the flatness feedforward is the wrench at the period's
start, and the vehicle holds it (zero-order hold) while the reference's wrench, attitude and
rates move on. On ``circle_fast`` (heading fixed, so the tilt direction turns with the
circle) the body rates swing by +-1.4 rad/s and the rotational drag needs a torque that turns
with them: holding it for 10 ms leaves the vehicle behind the reference by a little every
period, the same little every lap, which the QP never saw (it is not a disturbance either:
the observer, which compares the vehicle with the model under the inputs it had, finds
nothing). The error stayed at ~0.6 mm (y, z) with an estimated force of ~0.

Here each reference point is flown one period ahead through the controller's nonlinear
model (the rigid body of ``offboard.model.RigidBody``, vectorized over the points, RK4 in
``SUBSTEPS`` steps, the rotors at the feedforward's speed) and the result compared with the
next point in the MPC's error coordinates: that is ``c_k``, the reference's residual, added
to the QP's affine term. With it the prediction is the model's along the reference to second
order in the error, as an NMPC's linearization along its guess is (issue 15).

Computed per reference chunk (``prepare`` / the chunk's first step), never in a control step.
"""

from __future__ import annotations

import numpy as np

from simbridge.model.vehicle import VehicleParams

SUBSTEPS = 10  # RK4 steps per controller period (1 ms at 100 Hz: the plant's own step)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (n, 4) quaternions (w, x, y, z)."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=1,
    )


class ReferenceResidual:
    """``residual(fr, ff_w2, period_s) -> (n, 12)``: row ``k`` is the error state, in the
    tracking MPC's coordinates (dp, dv, d_theta = 2 vec(q_ref^-1 (x) q), dw), of reference
    point ``k`` flown one period with the feedforward ``ff_w2[k]`` (W^2 per motor) held,
    against reference point ``k + 1``; the last row is zero (no next point)."""

    def __init__(self, vehicle: VehicleParams):
        self.m = vehicle.mass_kg
        self.g = vehicle.gravity_m_s2
        self.I = np.asarray(vehicle.inertia_kg_m2, float)
        self.kt = np.asarray(vehicle.drag_translational_N_s_m, float)
        self.kr = np.asarray(vehicle.drag_rotational_N_m_s, float)
        self.Jr = float(vehicle.rotor_inertia_kg_m2)
        self.G = np.asarray(vehicle.mixer, float)
        self.spins = np.asarray(vehicle.spins, float)
        self.w2lo = vehicle.omega_min_rad_s**2
        self.w2hi = vehicle.omega_max_rad_s**2

    def _derivative(self, s: np.ndarray, wrench: np.ndarray, hr: np.ndarray) -> np.ndarray:
        """Eqs. (2), (7), (8) for (n, 13) states under (n, 4) wrenches, as the plant has them."""
        v, q, w = s[:, 3:6], s[:, 6:10], s[:, 10:13]
        qw, qx, qy, qz = q.T
        b3 = np.stack(
            [2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)],
            axis=1,
        )
        acc = (-wrench[:, :1] * b3 - self.kt * v) / self.m
        acc[:, 2] += self.g
        Iw = w * self.I
        gyro = np.cross(w, Iw)
        gyro[:, 0] += w[:, 1] * hr  # and w x (0, 0, J_r omega_r) of the rotors
        gyro[:, 1] -= w[:, 0] * hr
        dw = (wrench[:, 1:4] - gyro - self.kr * w) / self.I
        wq = np.column_stack([np.zeros(len(s)), w])
        dq = 0.5 * _quat_mul(q, wq)
        return np.concatenate([v, acc, dq, dw], axis=1)

    def residual(self, fr, ff_w2: np.ndarray, period_s: float) -> np.ndarray:
        n = len(fr.t)
        w2 = np.clip(ff_w2, self.w2lo, self.w2hi)
        wrench = w2 @ self.G.T
        hr = self.Jr * (np.sqrt(w2) @ self.spins)
        s = np.concatenate([fr.pos, fr.vel, fr.q, fr.omega], axis=1)
        h = period_s / SUBSTEPS
        for _ in range(SUBSTEPS):
            k1 = self._derivative(s, wrench, hr)
            k2 = self._derivative(s + 0.5 * h * k1, wrench, hr)
            k3 = self._derivative(s + 0.5 * h * k2, wrench, hr)
            k4 = self._derivative(s + h * k3, wrench, hr)
            s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            s[:, 6:10] /= np.linalg.norm(s[:, 6:10], axis=1, keepdims=True)
        c = np.zeros((n, 12))
        nxt = slice(1, n)
        c[:-1, 0:3] = s[:-1, 0:3] - fr.pos[nxt]
        c[:-1, 3:6] = s[:-1, 3:6] - fr.vel[nxt]
        qref_conj = fr.q[nxt] * np.array([1.0, -1.0, -1.0, -1.0])
        dq = _quat_mul(qref_conj, s[:-1, 6:10])
        dq *= np.where(dq[:, :1] < 0.0, -1.0, 1.0)  # canonical: the short way round
        c[:-1, 6:9] = 2.0 * dq[:, 1:4]
        c[:-1, 9:12] = s[:-1, 10:13] - fr.omega[nxt]
        return c
