"""The reference's own one-period error under the controller's model (issue 15: what was
left of ``tracking`` on ``circle_fast`` once the observer invented no force).

The LTV error model ``dx_{k+1} = Ad_k dx_k + Bd_k du_k + c_k`` assumes that the reference is
a solution of the discrete model with its feedforward held over the period: ``dx = 0, du = 0``
gives ``dx_{k+1} = 0``. It is not, for two reasons:

- the flatness torque (``offboard.flatness``, eq. (8)) has no rotor term, while eq. (8) and the
  plant have ``-w x (0, 0, J_r omega_r)``, ``omega_r = sum(spin_i W_i)``, at the feedforward's
  own rotor speeds. On ``paper_quad`` the yaw torque is weak (k_m / k_f = 0.024 m), so
  ``circle_fast``'s yaw torque (0.16 N m: the heading is held while the tilt turns) needs
  rotors ~ 240 rad/s apart, ``omega_r`` ~ 470 rad/s, and at 1.2 rad/s of roll or pitch rate
  that is ~ 0.03 N m of roll/pitch torque the feedforward did not ask for. That was the
  0.74 mm: the same every lap, invisible to the observer (it compares the vehicle with the
  model under the inputs it had, rotor term included) and to the QP (its linearization has
  no rotor term either);
- the zero-order hold: the feedforward is the wrench at the period's start, held while the
  reference's wrench, attitude and rates move on (small here: the residual without the rotor
  term left circle_fast at 0.79 mm).

Each reference point is flown one period ahead through the controller's nonlinear model
(eqs. (2), (7), (8) as ``offboard.model.RigidBody`` and the plant have them, vectorized over
the points, RK4 in ``SUBSTEPS`` steps, the rotors at the feedforward's speeds) and compared
with the next point in the MPC's error coordinates: that is ``c_k``, added to the QP's affine
term. With it the prediction is the model's along the reference up to second order in the
error, as an NMPC's linearization along its guess is. ``absorb`` moves what the inputs can
reach of it into the feedforward; ``add_terms`` also corrects the rotor term each step for
the speeds actually flown (the QP's inputs move away from the feedforward).

The residual is computed per reference chunk (``prepare`` / a chunk's first step: 1.3 ms of
CPU for 421 points), never per control step; the step adds two slices. Measured
(in-process, seed 0, motors): circle_fast 0.741 -> 0.015 mm, loop 0.73 -> 0.38 mm, figure8
0.104 -> 0.0022 mm (``docs/controllers.md``). Rates (``reference_residual: all``):
circle_fast 1.46 -> 1.53 mm, figure8 0.97 -> 1.01 mm, the rate-loop model's own error
dominating there (the observer's torque estimate reaches 58 mN m in yaw), so the default
leaves it off in that interface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from simbridge.model import quat
from simbridge.model.vehicle import VehicleParams

from .ratemodel import RateLoopModel

# RK4 steps per controller period (motors): 5 ms steps are within 2e-8 rad/s of the 1 ms
# plant on circle_fast (the residual is up to 0.05 rad/s) at a quarter of the cost of 10
SUBSTEPS = 2
# the longest RK4 step within a rate-loop sample (rates): PX4's D term on 2.5 ms samples
# moves the rates fast enough that one step per sample is 6e-8 off the exact loop
RATES_STEP_S = 1e-3


@dataclass(frozen=True)
class Residual:
    """A chunk's residual: ``c`` (n, 12) the error-state rows; motors also ``momentum`` (n,)
    the rotors' angular momentum J_r omega_r of the feedforward (N m s) and ``gyro`` (n, 2)
    the roll and pitch rate change per period per unit of momentum (eq. (8))."""

    c: np.ndarray
    momentum: np.ndarray | None = None
    gyro: np.ndarray | None = None


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (n, 4) quaternions (w, x, y, z): ``quat.multiply`` on the columns."""
    return quat.multiply(a.T, b.T).T


class ReferenceResidual:
    """``motors(...)`` / ``rates(...) -> Residual``: row ``k`` of its ``c`` is the error
    state, in the tracking MPC's coordinates (dp, dv, d_theta = 2 vec(q_ref^-1 (x) q), dw),
    of reference point ``k`` flown one period with its feedforward ``ff[k]`` held, against
    reference point ``k + 1``; the last row is zero (no next point)."""

    def __init__(self, vehicle: VehicleParams):
        self.m = vehicle.mass_kg
        self.g = vehicle.gravity_m_s2
        self.I = np.asarray(vehicle.inertia_kg_m2, float)
        self.kt = np.asarray(vehicle.drag_translational_N_s_m, float)
        self.kr = np.asarray(vehicle.drag_rotational_N_m_s, float)
        self.Jr = float(vehicle.rotor_inertia_kg_m2)
        self.G = np.asarray(vehicle.mixer, float)
        self.spins = np.asarray(vehicle.spins, float)
        self._spins = [float(x) for x in vehicle.spins]

    def _derivative(
        self, s: np.ndarray, thrust: np.ndarray, alpha: np.ndarray, hr: np.ndarray | None
    ) -> np.ndarray:
        """Eqs. (2), (7), (8) for (n, 13) states under (n,) thrusts and (n, 3) angular
        accelerations of the torques, as the plant has them (``hr``: the rotors' angular
        momentum J_r omega_r (n,), None = left out, as the rates model does)."""
        v, q, w = s[:, 3:6], s[:, 6:10], s[:, 10:13]
        qw, qx, qy, qz = q.T
        b3 = np.stack(
            [2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)],
            axis=1,
        )
        acc = (-thrust[:, None] * b3 - self.kt * v) / self.m
        acc[:, 2] += self.g
        gyro = np.cross(w, w * self.I)
        if hr is not None:  # and w x (0, 0, J_r omega_r) of the rotors
            gyro[:, 0] += w[:, 1] * hr
            gyro[:, 1] -= w[:, 0] * hr
        dw = alpha - (gyro + self.kr * w) / self.I
        wq = np.column_stack([np.zeros(len(s)), w])
        dq = 0.5 * _quat_mul(q, wq)
        return np.concatenate([v, acc, dq, dw], axis=1)

    def _rk4(self, s, h, steps, thrust, alpha, hr) -> np.ndarray:
        for _ in range(steps):
            k1 = self._derivative(s, thrust, alpha, hr)
            k2 = self._derivative(s + 0.5 * h * k1, thrust, alpha, hr)
            k3 = self._derivative(s + 0.5 * h * k2, thrust, alpha, hr)
            k4 = self._derivative(s + h * k3, thrust, alpha, hr)
            s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            s[:, 6:10] /= np.linalg.norm(s[:, 6:10], axis=1, keepdims=True)
        return s

    def motors(self, fr, ff_w2: np.ndarray, period_s: float) -> Residual:
        """``motors``: the rotors at the feedforward's speeds ``ff_w2`` (n, 4) W^2. Not clipped
        to the motor limits: the QP's inputs are deviations from this feedforward and its
        bounds bring a feedforward outside the limits back in (the loop's top asks for W^2 < 0),
        so the residual is the one of the unclipped wrench (only the rotors' angular momentum
        takes the speeds clipped at 0)."""
        wrench = ff_w2 @ self.G.T
        hr = self.Jr * (np.sqrt(np.maximum(ff_w2, 0.0)) @ self.spins)
        s = _states(fr)
        s = self._rk4(s, period_s / SUBSTEPS, SUBSTEPS, wrench[:, 0], wrench[:, 1:4] / self.I, hr)
        # eq. (8)'s -w x (0, 0, h): d(p, q) = (-q, p) h dt / (I_x, I_y) per unit of momentum
        gyro = np.column_stack([-fr.omega[:, 1], fr.omega[:, 0]]) * (period_s / self.I[:2])
        return Residual(_against_next(fr, s), hr, gyro)

    def absorb(
        self, res: Residual, ff_w2: np.ndarray, Bd: np.ndarray, u_scale: np.ndarray, b3: np.ndarray
    ) -> tuple[np.ndarray, Residual]:
        """``motors``: move what the inputs can reach of the residual into the feedforward:
        per point the input change ``du`` (normalized, ``Bd`` (n, 12, 4) the QP's input map,
        ``u_scale`` W^2 per unit) that zeroes the rate rows and the velocity along the thrust
        axis ``b3`` (n, 3) of ``c + Bd du``; returns the feedforward ``ff + u_scale du`` and
        the residual ``c + Bd du`` (the model's rows are linear in the inputs; the rotors'
        momentum stays the first feedforward's, which ``c`` was flown with). Left in the
        QP's affine term, the QP had to find that input change every step from a warm start
        that was the previous step's: OSQP took 10 iterations instead of 5 in half of
        circle_fast's steps."""
        M = np.concatenate([Bd[:, 9:12, :], np.einsum("ni,nik->nk", b3, Bd[:, 3:6, :])[:, None]], 1)
        rhs = np.concatenate([res.c[:, 9:12], np.einsum("ni,ni->n", b3, res.c[:, 3:6])[:, None]], 1)
        du = -np.linalg.solve(M, rhs[:, :, None])[:, :, 0]
        c = res.c + np.einsum("nij,nj->ni", Bd, du)
        return ff_w2 + du * u_scale, Residual(c, res.momentum, res.gyro)

    def add_terms(
        self, res: Residual, cdist: np.ndarray, j: int, w2_flown: np.ndarray | None
    ) -> None:
        """Add to the QP's affine term ``cdist`` (N, 12), for the horizon from chunk step
        ``j``, the residual and (motors, ``w2_flown``: the last command, W^2 per motor, which
        was step ``j - 1``'s) the rotors' momentum of the speeds flown instead of the
        feedforward's. The residual takes the rotors at the feedforward's speeds; the
        gyroscopic torque is not linear in W^2 (``omega_r = sum(spin_i W_i)``), and where the
        QP's inputs move far from the feedforward (the loop's top, thrust low, pitch torque
        high: the front and rear rotors far apart) the torque of the speeds flown is another
        (loop with `wind`: 2.22 mm with the feedforward's momentum, 1.83 with the flown one's;
        1.95 without either). The momentum is held over the horizon, as the force and torque
        estimates are."""
        N = len(cdist)
        cdist += res.c[j : j + N]
        if res.momentum is None or w2_flown is None or j == 0:
            return
        h = 0.0
        for s_i, w2 in zip(self._spins, w2_flown.tolist()):
            h += s_i * math.sqrt(w2 if w2 > 0.0 else 0.0)
        dh = self.Jr * h - float(res.momentum[j - 1])
        cdist[:, 9:11] += dh * res.gyro[j : j + N]

    def rates(
        self, fr, ff: np.ndarray, period_s: float, model: RateLoopModel, T_max_N: float
    ) -> Residual:
        """``rates``: ``ff`` (n, 4) thrust fraction and rate setpoint held over the period,
        through the modelled rate loop (``ratemodel``: ``model.ticks`` samples, the normalized
        torque ``P (u - w) + FF u - D (w - w_prev) / h`` held from one to the next, one unit
        = ``authority`` rad/s^2; ``w_prev = w`` at the period's start)."""
        thrust = ff[:, 0] * T_max_N
        u = ff[:, 1:4]
        s = _states(fr)
        w_prev = s[:, 10:13].copy()
        h = model.h_s
        sub = max(1, int(np.ceil(h / RATES_STEP_S - 1e-9)))  # RK4 steps within a loop sample
        for _ in range(model.ticks):
            w = s[:, 10:13].copy()
            tau = model.kp * (u - w) + model.kff * u - model.kd * (w - w_prev) / h
            s = self._rk4(s, h / sub, sub, thrust, model.authority * tau, None)
            w_prev = w
        return Residual(_against_next(fr, s))


def _states(fr) -> np.ndarray:
    return np.concatenate([fr.pos, fr.vel, fr.q, fr.omega], axis=1)


def _against_next(fr, s: np.ndarray) -> np.ndarray:
    """Row k: the error state of ``s[k]`` (flown from point k) against reference point k + 1;
    the last row zero."""
    n = len(s)
    c = np.zeros((n, 12))
    nxt = slice(1, n)
    c[:-1, 0:3] = s[:-1, 0:3] - fr.pos[nxt]
    c[:-1, 3:6] = s[:-1, 3:6] - fr.vel[nxt]
    dq = _quat_mul(fr.q[nxt] * np.array([1.0, -1.0, -1.0, -1.0]), s[:-1, 6:10])
    dq *= np.where(dq[:, :1] < 0.0, -1.0, 1.0)  # canonical: the short way round
    c[:-1, 6:9] = 2.0 * dq[:, 1:4]
    c[:-1, 9:12] = s[:-1, 10:13] - fr.omega[nxt]
    return c
