"""Latency compensation: the state seen is ``delay`` old; predict it forward through the
commands sent since, with the nominal model plus the observer's estimates (force, thrust
gain, torque), two half-period steps per command.

Both predictors use the controller's own models (offboard.model), never the vehicle's
physics: ``motors`` the nonlinear rigid body without motor lag, ``rates`` the modelled
autopilot rate loop of the MPC (``dw/dt = k_u u - k_w w``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offboard.model import RigidBody
from simbridge.model import quat
from simbridge.model.vehicle import VehicleParams

from .adapt import MotorLag, drag_columns


def rotvec_quat(rv: np.ndarray) -> np.ndarray:
    """Exp of a rotation vector (rad) as a unit quaternion (w, x, y, z)."""
    return np.array(rotvec_qtuple(rv))


def rotvec_qtuple(rv: np.ndarray) -> tuple[float, float, float, float]:
    """``rotvec_quat`` as a tuple of floats (for the scalar code of the observer and the
    predictors). The norm stays numpy's (``sqrt(rv . rv)``, the BLAS dot), and the sine and
    cosine numpy's: the same bits as the array version."""
    a = math.sqrt(rv.dot(rv))
    x, y, z = rv.tolist()
    if a < 1e-12:
        return (1.0, 0.5 * x, 0.5 * y, 0.5 * z)
    k = float(np.sin(a / 2)) / a
    return (float(np.cos(a / 2)), k * x, k * y, k * z)


class MotorsPredictor:
    """Inputs are W^2 per motor; the rotors are taken at their commanded speed."""

    def __init__(self, vehicle: VehicleParams, period_s: float):
        self.model = RigidBody(vehicle, period_s / 2)
        self.g0 = vehicle.mixer[0]  # collective thrust per W^2
        self.w2min = vehicle.omega_min_rad_s**2
        self.w2max = vehicle.omega_max_rad_s**2

    def predict(
        self,
        x13: np.ndarray,
        cmds: list,
        d_force: np.ndarray,
        d_torque: np.ndarray,
        thrust_gain: float,
        adapt: AdaptTerms | None = None,
    ) -> np.ndarray:
        """``adapt``: the adaptation's drag estimates and motor lag (None = off): the rotors
        then turn at their lagged speed (the period's average), and the drag estimates add
        their force at each half step."""
        x = x13
        beta = thrust_gain - 1.0
        g0 = self.g0
        z = None if adapt is None or adapt.lag is None else adapt.z0.copy()
        drag = None if adapt is None else adapt.drag
        zero = np.zeros(4)
        d = d_force.tolist()
        for w2 in cmds:
            w2 = np.minimum(np.maximum(w2, self.w2min), self.w2max)  # np.clip's values
            if z is not None:
                w2, _, z, _ = adapt.lag.interval(z, zero, w2)
                w2 = np.maximum(w2, 0.0)
            w = np.sqrt(w2)
            # the thrust-gain error acts as a force along the thrust axis (per half step)
            bT = beta * float(g0 @ w2)
            for _ in range(2):
                if drag is None:  # R's third column only, in floats (to_dcm's arithmetic)
                    b3 = quat.dcm_z(x[6:10].tolist())
                    f = tuple(d[i] - bT * b3[i] for i in range(3))
                else:
                    R = quat.to_dcm(x[6:10])
                    f = d_force - bT * R[:, 2]
                    f = f + drag_columns(R, x[3:6], float(w.sum()) / adapt.sum_w_hover) @ drag
                x = self.model.step(x, w, f, d_torque)
        return x


@dataclass(frozen=True)
class AdaptTerms:
    """What the latency predictors take from the adaptation: drag estimates (or None), the
    motor lag (or None) and the rotor state at the first command in flight."""

    drag: np.ndarray | None
    lag: MotorLag | None
    z0: np.ndarray
    sum_w_hover: float


class RatesPredictor:
    """Inputs are (thrust / T_max, rate setpoints); the rate loop is solved exactly per half
    period, the attitude advanced by the exponential map, translation with the thrust gain."""

    def __init__(self, vehicle: VehicleParams, period_s: float, ku: np.ndarray, kw: np.ndarray):
        self.h = period_s / 2
        self.ku, self.kw = ku, kw
        self.decay = np.exp(-kw * self.h)
        self.g = np.array([0.0, 0.0, vehicle.gravity_m_s2])
        self.m = vehicle.mass_kg
        self.I = np.asarray(vehicle.inertia_kg_m2)
        self.kt = np.asarray(vehicle.drag_translational_N_s_m)
        self._decay, self._g = self.decay.tolist(), self.g.tolist()
        self._ku, self._kw = np.asarray(ku, float).tolist(), np.asarray(kw, float).tolist()
        self._I, self._kt = self.I.tolist(), self.kt.tolist()

    def predict(
        self,
        x13: np.ndarray,
        cmds: list,
        d_force: np.ndarray,
        d_torque: np.ndarray,
        thrust_gain: float,
        T_max: float,
        adapt: AdaptTerms | None = None,
    ) -> np.ndarray:
        """``adapt``: the drag estimates add their force (the rotor speeds from the thrust)."""
        drag = None if adapt is None else adapt.drag
        # per axis in floats, the arithmetic of the numpy version element by element (the
        # norms stay numpy's dot: the same bits)
        p, v, q, w = (x13[a:b].tolist() for a, b in ((0, 3), (3, 6), (6, 10), (10, 13)))
        h, m = self.h, self.m
        decay, g = self._decay, self._g
        ku, kw, inertia, kt = self._ku, self._kw, self._I, self._kt
        hh = 0.5 * h * h
        dtq = d_torque.tolist()
        fd = d_force.tolist()
        for u in cmds:
            uu = u.tolist()
            w_inf = [(ku[i] * uu[1 + i] + dtq[i] / inertia[i]) / kw[i] for i in range(3)]
            thrust = thrust_gain * uu[0] * T_max
            for _ in range(2):
                w_new = [w_inf[i] + (w[i] - w_inf[i]) * decay[i] for i in range(3)]
                if drag is None:
                    b3 = quat.dcm_z(q)
                    f = fd
                else:
                    R = quat.to_dcm(np.array(q))
                    b3 = R[:, 2].tolist()
                    ratio = np.sqrt(max(thrust, 0.0) / (self.m * g[2]))
                    f = (d_force + drag_columns(R, np.array(v), ratio) @ drag).tolist()
                acc = [g[i] + (f[i] - thrust * b3[i] - kt[i] * v[i]) / m for i in range(3)]
                p = [p[i] + (h * v[i] + hh * acc[i]) for i in range(3)]
                v = [v[i] + h * acc[i] for i in range(3)]
                rv = np.array([0.5 * (w[i] + w_new[i]) * h for i in range(3)])
                qa = np.array(quat.qmul(q, rotvec_qtuple(rv)))
                q = (qa / math.sqrt(qa.dot(qa))).tolist()
                w = w_new
        return np.array(p + v + q + w)
