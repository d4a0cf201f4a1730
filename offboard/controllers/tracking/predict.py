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
        zero = np.zeros(4)
        for w2 in cmds:
            w2 = np.clip(w2, self.w2min, self.w2max)
            if z is not None:
                w2, _, z, _ = adapt.lag.interval(z, zero, w2)
                w2 = np.maximum(w2, 0.0)
            w = np.sqrt(w2)
            for _ in range(2):
                R = quat.to_dcm(x[6:10])
                # the thrust-gain error acts as a force along the thrust axis
                f = d_force - beta * float(g0 @ w2) * R[:, 2]
                if adapt is not None and adapt.drag is not None:
                    f = f + drag_columns(R, x[3:6], float(w.sum()) / adapt.sum_w_hover) @ (
                        adapt.drag
                    )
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
        p, v, q, w = x13[0:3].copy(), x13[3:6].copy(), x13[6:10].copy(), x13[10:13].copy()
        h, decay, g = self.h, self.decay, self.g
        for u in cmds:
            w_inf = (self.ku * u[1:4] + d_torque / self.I) / self.kw
            thrust = thrust_gain * u[0] * T_max
            for _ in range(2):
                w_new = w_inf + (w - w_inf) * decay
                R = quat.to_dcm(q)
                b3 = R[:, 2]
                f = d_force
                if drag is not None:
                    ratio = np.sqrt(max(thrust, 0.0) / (self.m * g[2]))
                    f = f + drag_columns(R, v, ratio) @ drag
                acc = g + (f - thrust * b3 - self.kt * v) / self.m
                p += h * v + 0.5 * h * h * acc
                v += h * acc
                q = quat.multiply(q, rotvec_quat(0.5 * (w + w_new) * h))
                q /= np.linalg.norm(q)
                w = w_new
        return np.concatenate([p, v, q, w])
