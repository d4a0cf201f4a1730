"""The tracking MPC's disturbance observer: external force (world), thrust-gain error and
external torque (body) from the equation error of the translational and rotational dynamics.

The estimates enter the prediction as known terms (the thrust gain through the thrust
feedforward), so a constant wind leaves no steady-state error (offset-free MPC).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from simbridge.model import quat
from simbridge.model.vehicle import VehicleParams

from ..config import AdaptationConfig, ObserverConfig
from .adapt import DragStage, drag_columns, gate, walk_noise
from .predict import rotvec_qtuple


def mean_thrust_axis(x0: np.ndarray, x1: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The average of b3 over an interval between the 13-states ``x0`` and ``x1`` (Simpson's
    rule), and the middle attitude. That comes from the start through the rates taken linear
    in time (``int_0^{dt/2} w = dt (3 w0 + w1) / 8``): the slerp midpoint of the two
    attitudes is off
    by ~ alpha dt^2 / 8 under an angular acceleration alpha, which on the step mission's
    flips (100 rad/s^2) was still a 5 mN phantom force."""
    b3, qm = _mean_thrust_axis(x0, x1, dt)
    return np.array(b3), np.array(qm)


def _mean_thrust_axis(x0: np.ndarray, x1: np.ndarray, dt: float) -> tuple[tuple, tuple]:
    """``mean_thrust_axis`` on tuples of floats: numpy's call overhead was most of its cost
    (same arithmetic in the same order, so the same bits)."""
    q0 = tuple(x0[6:10].tolist())
    q1 = tuple(x1[6:10].tolist())
    rv = dt * (3.0 * x0[10:13] + x1[10:13]) / 8.0
    qm = quat.qmul(q0, rotvec_qtuple(rv))
    a, b, c = quat.dcm_z(q0), quat.dcm_z(qm), quat.dcm_z(q1)
    return tuple((a[i] + 4.0 * b[i] + c[i]) / 6.0 for i in range(3)), qm


class DisturbanceObserver:
    """Kalman filter on s = (d_force (3, N), beta): the force residual of the translational
    dynamics is r = m (a_meas - a_model) = d + beta (-T b3), i.e. an external force plus an
    error beta of the thrust gain (a mass error is exactly such a gain error: gravity is an
    acceleration, the thrust a force). Both random walks. With beta held the filter is the
    first-order low-pass of ``time_constant_s`` (steady-state gain k = dt / (tau + dt),
    q / r = k^2 / (1 - k)); beta gets the same relation for ``thrust_gain_time_constant_s`` at
    hover thrust. In hover the split between d_z and beta is not observable (only their sum
    is, and the sum is what the MPC uses); a changing thrust vector separates them, so beta's
    random walk only runs (its variance only grows) while the thrust vector differs from its
    1 s average by ``thrust_gain_excitation`` x the weight (full rate at and above):
    otherwise a vertical gust in a gentle flight moves beta (helix with turbulence: 1.9 mm
    RMSE without the estimate, 3.4 with it ungated, 2.0 gated). The torque is the residual
    of the rotational dynamics, low-pass filtered with ``torque_time_constant_s``."""

    def __init__(
        self,
        vehicle: VehicleParams,
        period_s: float,
        cfg: ObserverConfig,
        adaptation: AdaptationConfig | None = None,
    ):
        self.cfg = cfg
        self.adapt = adaptation if adaptation is not None and adaptation.enabled else None
        self.enabled = cfg.enabled
        self.dt = period_s
        self.m = vehicle.mass_kg
        self.g = vehicle.gravity_m_s2
        self.I = np.asarray(vehicle.inertia_kg_m2)
        self.kt = np.asarray(vehicle.drag_translational_N_s_m)
        self.weight_N = vehicle.weight_N
        self._kt = [float(k) for k in self.kt]
        self._I = [float(i) for i in self.I]
        self._k_torque = period_s / (cfg.torque_time_constant_s + period_s)
        self.reset()

    def reset(self) -> None:
        cfg, dt, W = self.cfg, self.dt, self.weight_N
        self.d_force = np.zeros(3)
        self.d_torque = np.zeros(3)
        self.thrust_gain = 1.0
        self.drag = np.zeros(4)  # (dk_x, dk_y, dk_z, c): adapt.drag_columns
        k = dt / (cfg.time_constant_s + dt)
        q_d = k * k / (1.0 - k)
        if cfg.thrust_gain_time_constant_s > 0:
            kb = dt / (cfg.thrust_gain_time_constant_s + dt)
            q_b = kb * kb / (1.0 - kb) / W**2
            p_b = kb / W**2
        else:
            q_b = p_b = 0.0
        self._kf_pb_max = 100.0 * p_b  # a bound on beta's variance, for long excitation
        q = [q_d, q_d, q_d, q_b]
        n = 4
        self._stage = None
        if self.adapt is not None and self.adapt.drag_stage == "stage":
            a = self.adapt
            lo = -np.asarray(self.kt, float)
            self._stage = DragStage(
                dt,
                a.drag_time_constant_s,
                a.drag_stage_highpass_s,
                a.drag_excitation_m_s,
                np.array([*np.maximum(lo, -a.drag_max_N_s_m), 0.0]),
                np.full(4, a.drag_max_N_s_m),
                a.drag_stage_symmetric,
                a.drag_stage_start_s,
                a.drag_stage_thrust_column * self.weight_N,
            )
        elif self.adapt is not None:
            a = self.adapt
            q_k = walk_noise(a.drag_time_constant_s, dt, 1.0)  # at 1 m/s
            q += [q_k] * 4
            n = 8
            self._kf_pk_max = 100.0 * q_k / (dt / (a.drag_time_constant_s + dt))
            self._v_lp = None
            lo = -np.asarray(self.kt, float)  # the body drag stays >= 0 (about)
            self._drag_lo = np.array([*np.maximum(lo, -a.drag_max_N_s_m), 0.0])
            self._drag_hi = np.full(4, a.drag_max_N_s_m)
        self._kf_q = np.array(q)
        self._drag_cols = None
        self._kf_s = np.zeros(n)
        # steady-state force variance (r = 1); beta (and the drag) known at the start
        self._kf_P = np.diag([k, k, k] + [0.0] * (n - 3))
        self._kf_Pdiag = self._kf_P.reshape(-1)[:: n + 1]  # a view: P's diagonal
        self._kf_gates = np.ones(n)  # the random walks' gates (force always open)
        self._kf_H = np.zeros((3, n))
        self._kf_H[:, 0:3] = np.eye(3)
        self._eye3 = np.eye(3)
        self._phi_lp = None
        self._exc_k = dt / (1.0 + dt)
        self._exc_ref = cfg.thrust_gain_excitation * W

    def update(
        self,
        x0: np.ndarray,
        x: np.ndarray,
        T: float,
        al_model: Sequence[float],
        rotor_ratio: float = 1.0,
    ) -> None:
        """One interval between two seen states ``x0 -> x`` (13-states, ``dt`` apart) in which
        the collective thrust ``T`` (N, its average over the interval) acted and the model
        expected the angular acceleration ``al_model`` (its average, without disturbance);
        ``rotor_ratio``: the sum of rotor speeds / its hover value (rotor drag).

        The measured acceleration ``(v1 - v0) / dt`` is the average over the interval, so the
        model's side is averaged too: the drag at the average velocity ``(p1 - p0) / dt``
        (exact: the drag is linear in v) and the thrust along the average thrust axis
        (``mean_thrust_axis``). Taking the axis at the start only, as before, invented a force
        ``T (b3(t0) - avg b3)``: the axis turns ~0.02 rad per interval on circle_fast, a
        steady 47 mN "disturbance" (0.7 % of the weight) that the MPC then flew against
        (3.1 mm RMSE instead of 0.75)."""
        dt, m = self.dt, self.m
        b3, qm = _mean_thrust_axis(x0, x, dt)
        # per axis in floats (the arithmetic of the numpy version, element by element)
        s0, s1 = x0.tolist(), x.tolist()
        T = float(T)
        v_avg = [(s1[i] - s0[i]) / dt for i in range(3)]
        a_model = [-(T / m) * b3[i] - self._kt[i] * v_avg[i] / m for i in range(3)]
        a_model[2] += self.g
        r = np.array([m * ((s1[3 + i] - s0[3 + i]) / dt - a_model[i]) for i in range(3)])
        phi = np.array([-T * b3[i] for i in range(3)])
        Hd = None
        if self._stage is not None:
            Hd = drag_columns(quat.to_dcm(np.array(qm)), np.array(v_avg), rotor_ratio)
            self._update_force(r, phi, None)
            self._stage.update(self.d_force, Hd, self._K_d, phi)
            self.drag = self._stage.theta.copy()
            self._drag_cols = Hd
        elif self.adapt is not None:
            v = np.array(v_avg)
            Hd = drag_columns(quat.to_dcm(np.array(qm)), v, rotor_ratio)
            ref = self.adapt.drag_excitation_m_s
            if self.adapt.drag_gate == "columns":  # each state's regressor against its average
                if self._v_lp is None:
                    self._v_lp = Hd.copy()
                self._v_lp += self._exc_k * (Hd - self._v_lp)
                e = self._v_lp - Hd
                self._drag_exc = np.minimum(1.0, np.einsum("ij,ij->j", e, e) / ref**2)
            else:
                if self._v_lp is None:
                    self._v_lp = v.copy()
                self._v_lp += self._exc_k * (v - self._v_lp)
                self._drag_exc = gate(float(np.linalg.norm(v - self._v_lp)), ref)
        if self._stage is None:
            self._update_force(r, phi, Hd)
        inertia = self._I
        res = [inertia[i] * ((s1[10 + i] - s0[10 + i]) / dt - al_model[i]) for i in range(3)]
        self.torque_residual = np.array(res)
        k = self._k_torque
        d = self.d_torque
        d[0], d[1], d[2] = (d[i] + k * (res[i] - d[i]) for i in range(3))

    def _update_force(self, r: np.ndarray, phi: np.ndarray, Hd: np.ndarray | None) -> None:
        s, P = self._kf_s, self._kf_P
        n = len(s)
        if self._phi_lp is None:
            self._phi_lp = phi.copy()
        self._phi_lp += self._exc_k * (phi - self._phi_lp)
        gates = self._kf_gates
        if self._exc_ref > 0:  # excitation gate for beta's random walk
            e = phi - self._phi_lp
            gates[3] = min(1.0, (math.sqrt(e.dot(e)) / self._exc_ref) ** 2)
        if n > 4:
            gates[4:8] = self._drag_exc
        self._kf_Pdiag += self._kf_q * gates
        if P[3, 3] > self._kf_pb_max:
            f = math.sqrt(self._kf_pb_max / P[3, 3])
            P[3, :] *= f
            P[:, 3] *= f
        if n > 4:
            for i in range(4, 8):
                if P[i, i] > self._kf_pk_max:
                    f = math.sqrt(self._kf_pk_max / P[i, i])
                    P[i, :] *= f
                    P[:, i] *= f
        H = self._kf_H  # [I3, phi (, Hd)]: only the columns after the identity change
        H[:, 3] = phi
        if Hd is not None:
            H[:, 4:8] = Hd
        PHt = P @ H.T
        S = H @ PHt
        S += self._eye3
        K = np.linalg.solve(S, PHt.T).T
        s += K @ (r - H @ s)
        P -= K @ H @ P
        self._K_d = K[0:3]
        s[3] = min(max(s[3], -0.5), 1.0)  # thrust gain within [0.5, 2]
        self.d_force = s[0:3].copy()
        self.thrust_gain = 1.0 + s[3]
        if n > 4:
            np.clip(s[4:8], self._drag_lo, self._drag_hi, out=s[4:8])
            self.drag = s[4:8].copy()
            self._drag_cols = Hd

    def drag_split(self) -> tuple[np.ndarray, np.ndarray | None]:
        """The drag estimates for the prediction along the horizon, and the force (world, N)
        of the rest at the last interval, to hold as the observer's force is held
        (``adaptation.drag_use_min_N_s_m``: an estimate below it is not used along the
        horizon, fully from twice it). No rest (None) without adaptation or that bound."""
        if self.adapt is None or self._drag_cols is None:
            return self.drag, None
        lo = self.adapt.drag_use_min_N_s_m
        if self._stage is not None:  # the observer's force holds the drag's low-pass: out
            used = self.drag
            if lo > 0.0:
                used = np.clip(np.abs(self.drag) / lo - 1.0, 0.0, 1.0) * self.drag
            return used, -self._stage.held_force(used)
        if lo <= 0.0:
            return self.drag, None
        w = np.clip(np.abs(self.drag) / lo - 1.0, 0.0, 1.0)
        used = w * self.drag
        return used, self._drag_cols @ (self.drag - used)

    def predictor_force(self) -> tuple[np.ndarray, np.ndarray]:
        """The force (world, N) and drag estimates for the latency predictor: with the drag
        stage the observer's force less the drag it holds, as the stages have it."""
        if self._stage is None:
            return self.d_force, self.drag
        used, rest = self.drag_split()
        return (self.d_force, used) if rest is None else (self.d_force + rest, used)
