"""The NMPC's prediction model through the rates interface (``RatesModel``): the modelled PX4
rate loop (``tracking.ratemodel``: exact per-axis map over the period, the gyroscopic
acceleration at the period's mean rates), the attitude turned by the mean rate (exponential
map), the translation with the thrust along the mid-period body z axis (second order in the
period); and its error-state Jacobians composed of the rate loop's samples
(``rates_jacobians``). Vectorized over the horizon's shooting nodes as ``model.py``.
"""

from __future__ import annotations

import numpy as np

from simbridge.model.vehicle import VehicleParams

from ..tracking.ratemodel import RateLoopModel
from .model import dcm_table, qmul_many

_ROT1, _ROT2 = np.array([1, 2, 0]), np.array([2, 0, 1])  # (q r, r p, p q) of w = (p, q, r)


class RatesModel:
    """One period under held (thrust / T_max, body-rate setpoints): the modelled rate loop."""

    def __init__(self, p: VehicleParams, period_s: float, rate_model: RateLoopModel):
        self.dt = period_s
        self.m = p.mass_kg
        self.g = p.gravity_m_s2
        self.I = np.asarray(p.inertia_kg_m2, float)
        self.kt = np.asarray(p.drag_translational_N_s_m, float)
        self.phi, self.gam, self.gam_g = rate_model.period_map()
        ix, iy, iz = self.I
        self._kg = self.gam_g * np.array([(iy - iz) / ix, (iz - ix) / iy, (ix - iy) / iz])
        self._RQ3 = dcm_table()[:, 2::3]  # R(q) e3 from q q^T
        self._drag_c = 1.0 / (1.0 + 0.5 * self.dt * self.kt / self.m)
        self._thrust_c = -self._drag_c / self.m
        self._drag_v = self.kt / self.m * self._drag_c
        self._g_vec = np.array([0.0, 0.0, self.g])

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
        as an extra angular acceleration, as in the tracking MPC's latency predictor. The
        gyroscopic acceleration ``-(w x I w) / I`` is written out per axis
        (``k * (q r, r p, p q)``), the attitude turned by the half-period exponential twice."""
        dt = self.dt
        w0, v0 = x[:, 10:13], x[:, 3:6]
        base = self.phi * w0
        base += self.gam * u[:, 1:4]
        base += self.gam_g * (tau_ext / self.I)
        kg = self._kg
        w1 = w0[:, _ROT1] * w0[:, _ROT2]
        w1 *= kg
        w1 += base
        wm = w0 + w1
        wm *= 0.5
        w1 = wm[:, _ROT1] * wm[:, _ROT2]
        w1 *= kg
        w1 += base
        wm = w0 + w1  # twice the mean rate
        rv = wm * (0.25 * dt)  # the half period's rotation vector
        e = np.empty((len(x), 4))
        a = np.sqrt(np.einsum("ni,ni->n", rv, rv))
        np.cos(0.5 * a, out=e[:, 0])
        np.multiply(rv, (0.5 * np.sinc(a * (0.5 / np.pi)))[:, None], out=e[:, 1:4])
        q_mid = qmul_many(x[:, 6:10], e)
        q1 = qmul_many(q_mid, e)
        b3 = (q_mid[:, :, None] * q_mid[:, None, :]).reshape(len(x), 16) @ self._RQ3
        acc = b3 * (u[:, :1] * (gain * T_max))
        acc *= self._thrust_c
        # linear drag at the mid-period velocity (implicit midpoint, solved exactly)
        acc += (f_ext / self.m + self._g_vec) * self._drag_c
        acc -= v0 * self._drag_v
        out = np.empty_like(x)
        p1 = out[:, 0:3]
        np.multiply(acc, 0.5 * dt * dt, out=p1)
        p1 += x[:, 0:3]
        p1 += v0 * dt
        np.multiply(acc, dt, out=out[:, 3:6])
        out[:, 3:6] += v0
        np.divide(q1, np.sqrt(np.einsum("ij,ij->i", q1, q1))[:, None], out=out[:, 6:10])
        out[:, 10:13] = w1
        return out


def rates_jacobians(
    A: np.ndarray, b3: np.ndarray, rate_model: RateLoopModel, T_max_over_m: float, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """``TrackingMPC._linearize_rates`` (the period composed of the rate loop's samples, the
    15-state ``(dx, dw_prev)``) from the continuous ``A`` (n, 12, 12) and the body z axes
    ``b3`` (n, 3), with the samples' product and sum taken by doubling (log2 of the samples'
    count of batched matmuls instead of two per sample)."""
    n = len(A)
    h = rate_model.h_s
    auth, Kw, Kprev, Ku = rate_model.closed_loop_substep()
    AA = A @ A
    Phi = A * h + AA * (0.5 * h * h)
    Phi[:, np.arange(12), np.arange(12)] += 1.0
    Gam = A * (0.5 * h * h)
    Gam[:, np.arange(12), np.arange(12)] += h
    Gt = Gam[:, :, 9:12] * auth
    M = np.zeros((n, 15, 15))
    M[:, :12, :12] = Phi
    M[:, :12, 9:12] -= Gt * Kw
    M[:, :12, 12:] = Gt * Kprev
    M[:, 12 + np.arange(3), 9 + np.arange(3)] = 1.0
    Nu = np.zeros((n, 15, 4))
    Nu[:, :12, 0] = (Gam[:, :, 3:6] @ (-b3 * T_max_over_m)[:, :, None])[:, :, 0]
    Nu[:, :12, 1:4] = Gt * (Ku * scale)
    # P = M^k, S = sum_{i<k} M^i, built by binary doubling over k = ticks
    eye = np.broadcast_to(np.eye(15), (n, 15, 15))
    P, S = eye.copy(), np.zeros((n, 15, 15))
    Pw, Sw = M, eye.copy()  # M^(2^b), sum_{i<2^b} M^i
    k = rate_model.ticks
    while k:
        if k & 1:
            S = S + P @ Sw  # the low terms first: sum_{i<a+b} = S_a + M^a S_b
            P = P @ Pw
        k >>= 1
        if k:
            Sw = Sw + Pw @ Sw
            Pw = Pw @ Pw
    X = P[:, :12, :12].copy()
    X[:, :, 9:12] += P[:, :12, 12:15]  # dw_prev starts equal to dw
    return X, (S @ Nu)[:, :12, :]
