"""Online adaptation of the tracking MPC's model (``adaptation:`` in the config).

Three estimates beside the observer's force, thrust gain and torque (``observer.py``):

- **Linear drag per body axis** ``dk`` (N s/m, a correction to the model's drag) and **rotor
  drag** ``c`` (N s/m at the hover rotor speeds): the force ``-R diag(dk) R^T v`` and
  ``-c (sum W / sum W_hover) R diag(1, 1, 0) R^T v`` (the rotor-drag model of Faessler et
  al. 2018 / Kai et al. 2017: the in-plane body velocity times the sum of rotor speeds).
  Learnt in the observer's force Kalman filter (``regressors`` gives their columns).
- **Motor time constant** ``tau`` (s): the rotors' W^2 as a first-order lag of the commands
  (``MotorLag``), learnt with the torque bias from the torque equation error
  (``TorqueKF``; ``motors`` interface, where the torques are the model's own).

Every random walk runs only while its regressor is excited (a gate as for the thrust gain):
in hover nothing is observable and nothing moves.
"""

from __future__ import annotations

import math

import numpy as np

P_INPLANE = np.diag([1.0, 1.0, 0.0])


def gate(excitation: float, ref: float) -> float:
    """The share of a random walk's rate that runs: (excitation / ref)^2, at most 1."""
    return min(1.0, (excitation / ref) ** 2) if ref > 0 else 1.0


def walk_noise(time_constant_s: float, dt: float, scale: float) -> float:
    """Process noise of a random walk that a first-order filter of ``time_constant_s`` would
    follow at regressor size ``scale`` (unit measurement noise): ``q = k^2 / (1 - k)``."""
    k = dt / (time_constant_s + dt)
    return k * k / (1.0 - k) / scale**2


def drag_columns(R: np.ndarray, v: np.ndarray, rotor_ratio: float) -> np.ndarray:
    """3 x 4: the world force per unit of (dk_x, dk_y, dk_z, c) at attitude R (body -> world),
    velocity ``v`` (world) and ``rotor_ratio`` = sum W / sum W_hover."""
    vb = R.T @ v
    H = np.empty((3, 4))
    H[:, 0:3] = -R * vb[None, :]
    H[:, 3] = -rotor_ratio * (R[:, 0] * vb[0] + R[:, 1] * vb[1])
    return H


def drag_force_batch(
    R: np.ndarray, v: np.ndarray, rotor_ratio: np.ndarray, theta: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Along a horizon: (force (n, 3), its Jacobian in v (n, 3, 3)) of the drag estimates
    ``theta`` = (dk_x, dk_y, dk_z, c) at attitudes R (n, 3, 3) and velocities v (n, 3)."""
    diag = theta[None, 0:3] + theta[3] * rotor_ratio[:, None] * np.array([1.0, 1.0, 0.0])
    D = np.einsum("nij,nj,nkj->nik", R, diag, R)
    return -np.einsum("nij,nj->ni", D, v), -D


class DragStage:
    """The drag as a second, slow stage on the observer's force (``drag_stage: stage``).

    The force filter stays exactly as without adaptation; its estimate ``d`` is the low-pass
    (the filter's own gain per interval) of the force residual. A drag ``theta`` in that
    residual appears in ``d`` as ``Hf theta``, ``Hf`` the same low-pass of the regressors
    ``H`` (``drag_columns``), so ``d`` is regressed on ``Hf``: a Kalman filter on ``theta``
    (random walks, each gated by its own column's excitation) with the measurement
    ``hp(d) = hp(Hf) theta``, both high-passed (``highpass_s``) so that a steady force (a
    wind, a mass error) is no drag. The MPC then holds ``d - Hf theta`` (the force that is
    not drag) and adds the drag ``H_k theta`` of each stage: where ``theta`` is right, the
    observer's lag and the held force's error along the horizon are gone; where it is 0,
    everything is as without it."""

    def __init__(
        self,
        dt: float,
        time_constant_s: float,
        highpass_s: float,
        excitation_m_s: float,
        lo: np.ndarray,
        hi: np.ndarray,
        symmetric: bool = False,
        start_s: float = 0.0,
        thrust_ref_N: float = 0.0,
    ):
        # symmetric: one body drag for x and y (a symmetric airframe): a force across the
        # velocity (a mass error's centripetal force on a circle) then fits no drag
        # theta = M phi: phi = (dk_xy, dk_z, c) when symmetric, theta itself otherwise
        self._M = np.eye(4)[:, [0, 2, 3]] if symmetric else np.eye(4)
        if symmetric:
            self._M[1, 0] = 1.0
        n = self._M.shape[1] + (1 if thrust_ref_N > 0 else 0)
        self._thrust = thrust_ref_N > 0
        self._skip = int(round(start_s / dt))  # the observer's start (a take-off) is no drag
        # thrust_ref_N > 0: a nuisance column, the thrust force -T b3 (a thrust-gain or mass
        # error's force, proportional to the acceleration, is then no drag); its estimate
        # is not used (the thrust gain stays the observer's)
        q = walk_noise(time_constant_s, dt, 1.0)  # at 1 m/s of regressor
        self._q = np.full(n, q)
        if self._thrust:
            self._q[-1] = walk_noise(time_constant_s, dt, thrust_ref_N)
        self._p_max = 100.0 * self._q / (dt / (time_constant_s + dt))
        self._k_hp = dt / (highpass_s + dt)
        self._ref2 = excitation_m_s**2
        self.lo, self.hi = lo, hi
        self.theta = np.zeros(4)
        self.phi = np.zeros(n)
        self.P = np.zeros((n, n))
        self.Hf = None  # the observer-filtered regressors (3 x 4)
        self._Hs = None  # their slow part (3 x 4) and the force's (3,)
        self._ds = None

    def update(
        self, d: np.ndarray, H: np.ndarray, K: np.ndarray, phi: np.ndarray | None = None
    ) -> None:
        """One interval: the observer's force ``d`` after its update, the interval's
        regressors ``H``, the observer's gain ``K`` (3 x 3) of ``d`` on its residual and the
        thrust force ``phi`` (-T b3, the nuisance column's regressor)."""
        if self._thrust:
            H = np.column_stack((H, phi))
        if self.Hf is None:
            self.Hf = np.zeros(H.shape)
            if self._thrust:  # the thrust force's low-pass starts where it is
                self.Hf[:, 4] = phi
            self._Hs = self.Hf.copy()
            self._ds = d.copy()
        self.Hf += K @ (H - self.Hf)
        if self._skip > 0:  # the slow parts start where the observer is then
            self._skip -= 1
            self._Hs[:] = self.Hf
            self._ds[:] = d
            return
        k = self._k_hp
        self._Hs += k * (self.Hf - self._Hs)
        self._ds += k * (d - self._ds)
        X = self.Hf - self._Hs
        X = np.column_stack((X[:, :4] @ self._M, X[:, 4])) if self._thrust else X @ self._M
        y = d - self._ds
        P, ph = self.P, self.phi
        n = len(ph)
        exc = np.minimum(1.0, np.einsum("ij,ij->j", X, X) / self._ref2)
        if self._thrust:
            exc[-1] = 1.0
        P[np.diag_indices(n)] += self._q * exc
        for i in range(n):
            if P[i, i] > self._p_max[i]:
                f = math.sqrt(self._p_max[i] / P[i, i])
                P[i, :] *= f
                P[:, i] *= f
        PXt = P @ X.T
        S = X @ PXt
        S[np.diag_indices(3)] += 1.0
        G = np.linalg.solve(S, PXt.T).T
        ph += G @ (y - X @ ph)
        P -= G @ X @ P
        m = self._M.shape[1]
        th = np.clip(self._M @ ph[:m], self.lo, self.hi)
        ph[:m] = np.linalg.lstsq(self._M, th, rcond=None)[0]  # the bounds on theta
        self.theta = th

    def held_force(self, theta: np.ndarray) -> np.ndarray:
        """The part of the observer's force that is the drag ``theta`` (world, N)."""
        return self.Hf[:, :4] @ theta if self.Hf is not None else np.zeros(3)


class MotorLag:
    """Rotor W^2 per motor as a first-order lag of the commanded W^2 with time constant
    ``tau``, one controller period ``dt`` per command: over a period the average is
    ``u + (z - u) m1`` and the end ``u + (z - u) a`` (``a = exp(-dt / tau)``,
    ``m1 = tau / dt (1 - a)``). The plant lags W, not W^2; for the small changes within a
    period both have the same time constant. ``s`` is dz/dtau, carried along for the
    estimate of tau."""

    def __init__(self, tau_s: float, dt: float):
        self.dt = dt
        self.tau = max(0.0, float(tau_s))

    def coeffs(self, tau: float | None = None) -> tuple[float, float, float, float]:
        """(a, m1, da/dtau, dm1/dtau)."""
        tau = self.tau if tau is None else tau
        dt = self.dt
        if tau < 1e-6:
            return 0.0, tau / dt, 0.0, 1.0 / dt
        a = math.exp(-dt / tau)
        da = a * dt / (tau * tau)
        m1 = tau / dt * (1.0 - a)
        dm1 = (1.0 - a) / dt - tau / dt * da
        return a, m1, da, dm1

    def interval(self, z: np.ndarray, s: np.ndarray, u: np.ndarray):
        """For one period from rotor state ``z`` (sensitivity ``s``) under command ``u``:
        ``(z_avg, dz_avg/dtau, z_end, s_end)``."""
        a, m1, da, dm1 = self.coeffs()
        e = z - u
        return u + e * m1, s * m1 + e * dm1, u + e * a, s * a + e * da

    def input_map(self, N: int) -> tuple[np.ndarray, np.ndarray]:
        """Over N periods: ``z_avg_k = sum_j L[k, j] u_j + l_k z_0`` (L lower triangular)."""
        a, m1, _, _ = self.coeffs()
        L = np.zeros((N, N))
        ell = np.empty(N)
        for k in range(N):
            ell[k] = m1 * a**k
            L[k, k] = 1.0 - m1
            for j in range(k):
                L[k, j] = m1 * a ** (k - 1 - j) * (1.0 - a)
        return L, ell


class TorqueKF:
    """Kalman filter on (torque bias (3, body, N m), tau (s)): the torque residual
    ``r = I al_meas - tau_model`` (the model's torque with the current tau) is
    ``d + J (tau_true - tau)`` with ``J`` the model torque's sensitivity to the motor time
    constant. The bias follows the low-pass of ``torque_time_constant_s`` (as the observer
    without adaptation); tau's random walk runs at the rate of ``lag_time_constant_s`` (at
    ``|J| = J_ref``) only while ``|J|`` is excited: in hover nothing moves it."""

    def __init__(
        self,
        dt: float,
        torque_time_constant_s: float,
        lag_time_constant_s: float,
        J_ref: float,
        tau0: float,
        tau_max: float,
    ):
        k = dt / (torque_time_constant_s + dt)
        # tau_max = 0: no lag estimate (tau stays at tau0, the bias is the plain low-pass)
        q_tau = walk_noise(lag_time_constant_s, dt, J_ref) if tau_max > 0 else 0.0
        self._q = np.array([k * k / (1.0 - k)] * 3 + [q_tau])
        self._p_max = 100.0 * q_tau
        self.J_ref = J_ref
        self.tau_max = tau_max
        self.s = np.array([0.0, 0.0, 0.0, tau0])
        self.P = np.diag([k, k, k, 0.0])

    def update(self, r: np.ndarray, J: np.ndarray) -> None:
        s, P = self.s, self.P
        exc = gate(float(np.linalg.norm(J)), self.J_ref)
        P[np.diag_indices(4)] += self._q * np.array([1.0, 1.0, 1.0, exc])
        if P[3, 3] > self._p_max:
            f = math.sqrt(self._p_max / P[3, 3])
            P[3, :] *= f
            P[:, 3] *= f
        H = np.zeros((3, 4))
        H[:, 0:3] = np.eye(3)
        H[:, 3] = J
        PHt = P @ H.T
        K = np.linalg.solve(H @ PHt + np.eye(3), PHt.T).T
        s += K @ (r - s[0:3])  # r was formed at the current tau: J dtau = 0 there
        P -= K @ H @ P
        if self.tau_max > 0:
            s[3] = min(max(s[3], 0.0), self.tau_max)

    @property
    def torque(self) -> np.ndarray:
        return self.s[0:3]

    @property
    def tau(self) -> float:
        return float(self.s[3])
