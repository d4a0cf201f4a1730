"""The tracking MPC's use of the adaptation estimates (``adapt.py``): the rotor state it
carries, the observer's interval with the motor lag, and the prediction terms per stage.

- **Observer**: with a motor lag the rotors do not turn at the command; the interval's
  average W^2 (``MotorLag.interval``) gives the thrust, the torques and the rotor speeds
  (rotor drag, gyroscopic term). The torque residual then feeds ``TorqueKF`` (bias and tau).
- **Prediction** (``stage_terms``): the drag estimates along the reference give each stage a
  force (its component along the thrust axis goes into the thrust feedforward, the rest into
  the affine term) and a velocity Jacobian (added to the stage's A). With a motor lag
  (``motors``): the feedforward leads the lag (``ff + tau d ff / dt``), the stages see the
  inputs through the lag's N x N map ``L`` (the condensed QP takes it: ``CondensedQP.solve``
  ``lag``), and the rotor state now enters as an affine term.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from offboard.controllers.config import AdaptationConfig
from simbridge.model.vehicle import VehicleParams

from .adapt import MotorLag, TorqueKF, drag_force_batch
from .predict import AdaptTerms


class Adaptation:
    def __init__(
        self,
        vehicle: VehicleParams,
        period_s: float,
        cfg: AdaptationConfig,
        motors: bool,
        torque_time_constant_s: float,
    ):
        self.cfg = cfg
        self.motors = motors
        self.dt = period_s
        self.G = vehicle.mixer
        self.m = vehicle.mass_kg
        self.weight_N = vehicle.weight_N
        self.w2_hover = vehicle.hover_omega_rad_s**2
        self.sum_w_hover = vehicle.n_rotors * vehicle.hover_omega_rad_s
        self.tau0 = vehicle.motor_time_constant_s
        # motor_lag_max_s: 0 = no lag estimate: the observer's own torque low-pass stands
        self.learns_lag = cfg.motor_lag_max_s > 0
        self.torque_tc = torque_time_constant_s
        # the torque of one motor's command changing by ``motor_lag_excitation`` x hover W^2
        # within a period, per second of lag: where the lag's gate opens fully
        self.J_ref = float(
            np.linalg.norm(self.G[1:4, 0]) * cfg.motor_lag_excitation * self.w2_hover / period_s
        )
        self.reset(1)

    def reset(self, maxlen: int) -> None:
        self.lag = MotorLag(self.tau0, self.dt)
        self.kf = TorqueKF(
            self.dt,
            self.torque_tc,
            self.cfg.motor_lag_time_constant_s,
            self.J_ref,
            self.tau0,
            self.cfg.motor_lag_max_s,
        )
        self.z = np.full(4, self.w2_hover)
        self.s = np.zeros(4)
        self.hist: deque = deque(maxlen=maxlen)

    @property
    def tau(self) -> float:
        return self.lag.tau

    def commanded(self, u: np.ndarray) -> None:
        """A command was sent: remember the rotor state it starts from, advance it."""
        if not self.motors:
            return
        self.hist.append((self.z.copy(), self.s.copy()))
        _, _, self.z, self.s = self.lag.interval(self.z, self.s, u)

    def interval(self, u: np.ndarray):
        """The observed interval's average W^2 and its tau sensitivity (motors), from the
        rotor state at the start of the command that acted in it."""
        z0, s0 = self.hist[0]
        z_avg, dz, _, _ = self.lag.interval(z0, s0, u)
        return np.maximum(z_avg, 0.0), dz

    def learn_lag(self, torque_residual: np.ndarray, dz: np.ndarray) -> np.ndarray:
        """Torque bias and tau from the interval's torque residual; returns the bias."""
        self.kf.update(torque_residual, self.G[1:4] @ dz)
        self.lag.tau = self.kf.tau
        return self.kf.torque.copy()

    def predictor_terms(self, drag: np.ndarray) -> AdaptTerms:
        """For the latency predictor: the rotor state at the first command in flight (the
        one after the observed interval's), the lag if any, the drag estimates if any."""
        z0 = self.hist[1][0] if len(self.hist) > 1 else np.full(4, self.w2_hover)
        lag = self.lag if self.motors and self.lag.tau > 1e-4 else None
        return AdaptTerms(drag if np.any(drag != 0.0) else None, lag, z0, self.sum_w_hover)

    def rotor_ratio_from_thrust(self, T: np.ndarray | float) -> np.ndarray | float:
        return np.sqrt(np.maximum(T, 0.0) / self.weight_N)

    def stage_terms(
        self,
        fr,
        j: int,
        N: int,
        ff_all: np.ndarray,
        drag: np.ndarray,
        thrust_gain: float,
        Ad: np.ndarray,
        Bd: np.ndarray,
        cdist: np.ndarray,
        u_scale: np.ndarray,
        G_inv_col0: np.ndarray,
        T_max: float,
    ):
        """The stages' feedforward (N, 4), Ad and the affine term with the estimates, and the
        lag map (None without lag). ``ff_all``: the chunk's feedforward from stage j on (at
        least N + 1 rows)."""
        ff = ff_all[:N]
        R = fr.R[j : j + N]
        T_ref = fr.thrust_N[j : j + N]
        dT = T_ref * (1.0 / thrust_gain - 1.0)
        if np.any(drag != 0.0):
            if self.motors:
                ratio = np.sqrt(np.maximum(ff, 0.0)).sum(axis=1) / self.sum_w_hover
            else:
                ratio = self.rotor_ratio_from_thrust(T_ref)
            f, Jv = drag_force_batch(R, fr.vel[j : j + N], ratio, drag)
            b3 = R[:, :, 2]
            fa = np.einsum("ni,ni->n", f, b3)
            # -T b3 is the thrust force: T + fa cancels the axial part of f
            dT = (T_ref + fa) / thrust_gain - T_ref
            cdist[:, 3:6] += self.dt * (f - fa[:, None] * b3) / self.m
            Ad = Ad.copy()
            Ad[:, 3:6, 3:6] += self.dt * Jv / self.m
        if self.motors:
            ff = ff + np.outer(dT, G_inv_col0)
        else:
            ff = ff + np.outer(dT / T_max, [1.0, 0.0, 0.0, 0.0])
        L = None
        if self.motors and self.lag.tau > 1e-4 and self.cfg.lag_compensation != "none":
            tau = self.lag.tau
            d_ff = np.diff(ff_all[: N + 1], axis=0) / self.dt
            ffu = ff + tau * d_ff
            mode = self.cfg.lag_compensation
            if mode == "qp":
                L, ell = self.lag.input_map(N)
                # what the rotors give on top of the lead feedforward: the rotor state now
                c_lag = L @ ffu + np.outer(ell, self.z) - ff
                cdist = cdist + np.einsum("nij,nj->ni", Bd, c_lag / u_scale)
            if mode in ("qp", "feedforward"):
                ff = ffu
        return ff, Ad, cdist, L
