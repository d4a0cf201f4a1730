"""Tracking MPC beyond the paper (controller type ``tracking``; motors or rates interface).

- Reference from differential flatness (``offboard.flatness``): attitude, rates, thrust and
  torques along the mission, so the MPC only corrects errors.
- Error state (12): dp, dv (world), d_theta (body, multiplicative: q = q_ref (x) Exp(d_theta/2),
  d_theta = 2 vec(q_ref^-1 (x) q)), dw (body). Linearized along the reference at every stage
  (LTV), discretized with a second-order series at the controller's period.
- Inputs: per-motor deviation of W^2 from the feedforward, normalized by W_max^2; the motor
  limits 0 <= W_i <= W_max become exact bounds on those inputs (the polytope on the wrench).
- Offset-free: a disturbance observer estimates the external force (world) and torque (body)
  from the equation error of the translational and rotational dynamics; the force together
  with a thrust-gain error (a mass error is one) in a small Kalman filter, the torque
  low-pass filtered. The estimates enter the prediction as known terms (the thrust gain
  through the thrust feedforward), so a constant wind leaves no steady-state error.
- Telemetry latency: the state seen is predicted forward through the commands sent since
  (nominal model with the estimates; in ``rates`` mode with the modelled rate loop).
- ``rates`` interface: the autopilot's rate loop is modelled from its gains
  (``_rate_loop_model``), the inputs are collective thrust and rate setpoints.
- OSQP in sparse form: the constraint matrix keeps a fixed sparsity pattern; each step only
  its values (``Ax``), the bounds and the initial state change. Reference and linearization
  are computed in vectorized chunks on the controller's time grid and cached.
- Solver-failure injection (fault tests, off by default): ``inject_failure`` in the config,
  ``{fraction: 0.05, seed: 0, burst_start_step: 300, burst_steps: 10}``, or the environment
  variable ``QUATMPC_INJECT_SOLVER_FAILURE="fraction=0.05,seed=0,burst=300+10"`` (it wins over
  the config, so a client process can be faulted from outside). A step chosen by it (counted
  from ``reset()``: every step with probability ``fraction`` from its own seeded generator,
  and steps ``burst_start_step .. +burst_steps-1``) is solved as usual, but its result is
  treated as an OSQP failure: the explicit fallback runs and the command's status is
  ``"osqp: injected failure"``.
"""

from __future__ import annotations

import os
import time

import numpy as np
import osqp
import scipy.sparse as sp

from offboard.controllers.base import Command
from offboard.flatness import flat_reference
from offboard.missions import Reference
from simbridge.model import quat
from simbridge.model.config import Reader
from simbridge.model.vehicle import VehicleParams

NX, NU = 12, 4
CHUNK = 400
INJECT_ENV = "QUATMPC_INJECT_SOLVER_FAILURE"


def _parse_injection(text: str) -> dict:
    """``fraction=F,seed=S,burst=START+COUNT`` (any subset) -> the config's keys."""
    out: dict = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        key, _, val = item.partition("=")
        try:
            if key == "fraction":
                out["fraction"] = float(val)
            elif key == "seed":
                out["seed"] = int(val)
            elif key == "burst":
                a, _, b = val.partition("+")
                out["burst_start_step"], out["burst_steps"] = int(a), int(b)
            else:
                raise ValueError(key)
        except ValueError:
            raise ValueError(f"{INJECT_ENV}={text!r}: expected fraction=F,seed=S,burst=START+COUNT") from None
    if not 0.0 <= out.get("fraction", 0.0) <= 1.0:
        raise ValueError(f"{INJECT_ENV}={text!r}: fraction must be in [0, 1]")
    return out


def _skew(v: np.ndarray) -> np.ndarray:
    """(n, 3) -> (n, 3, 3)."""
    z = np.zeros(len(v))
    return np.stack([
        np.stack([z, -v[:, 2], v[:, 1]], axis=1),
        np.stack([v[:, 2], z, -v[:, 0]], axis=1),
        np.stack([-v[:, 1], v[:, 0], z], axis=1),
    ], axis=1)


def _rotvec_quat(rv: np.ndarray) -> np.ndarray:
    """Exp of a rotation vector (rad) as a unit quaternion (w, x, y, z)."""
    a = float(np.linalg.norm(rv))
    if a < 1e-12:
        return np.array([1.0, *(0.5 * rv)])
    return np.array([np.cos(a / 2), *(np.sin(a / 2) / a * rv)])


class TrackingMPC:
    """``control="motors"``: inputs are per-motor W^2 / W_max^2. ``control="rates"``: inputs
    are normalized collective thrust (1.0 = all motors at max) and body-rate setpoints / the
    rate limit, for an autopilot whose rate loop is modelled per axis as first order from its
    gains (``_rate_loop_model``; the rest of its error is left to the observer)."""

    def __init__(self, vehicle: VehicleParams, cfg: Reader, control: str = "motors"):
        if control not in ("motors", "rates"):
            raise ValueError(f"control must be motors or rates, got {control!r}")
        self.control = control
        self.vehicle = p = vehicle
        self.name = cfg.string("name", "tracking")
        self.period_s = cfg.number("period_s", 0.01, gt=0.0)
        self.N = cfg.integer("horizon", 20, ge=2)
        w = cfg.sub("weights")
        pos = w.vector("position", 3, check=lambda v: v >= 0)
        vel = w.vector("velocity", 3, check=lambda v: v >= 0)
        att = w.vector("attitude", 3, check=lambda v: v >= 0)
        rat = w.vector("rates", 3, check=lambda v: v >= 0)
        self.q_diag = np.array([*pos, *vel, *att, *rat])
        self.r_diag = np.full(NU, w.number("input", gt=0.0))
        self.terminal = w.number("terminal_factor", 10.0, ge=1.0)
        dob = cfg.sub("observer", {})
        self.dob_on = bool(dob.raw("enabled", True))
        self.dob_tau_s = dob.number("time_constant_s", 0.1, gt=0.0)
        self.dob_tau_torque_s = dob.number("torque_time_constant_s", self.dob_tau_s, gt=0.0)
        # thrust-gain estimate (0 = off): the time constant of its estimate at hover thrust
        self.gain_tau_s = dob.number("thrust_gain_time_constant_s", 0.0, ge=0.0)
        # ... learnt only while the thrust vector changes by this fraction of the weight
        self.gain_excitation = dob.number("thrust_gain_excitation", 0.2, ge=0.0)
        self.state_delay_s = cfg.number("state_delay_s", 0.0, ge=0.0)
        self.qp_form = cfg.string("qp_form", "condensed", choices=("condensed", "sparse"))
        self.keep_qp = False
        self.last_qp: dict | None = None
        self.G = p.mixer
        self.G_inv = np.linalg.inv(self.G)
        self.w2max = p.omega_max_rad_s**2
        self.w2min = p.omega_min_rad_s**2
        self.m = p.mass_kg
        self.I = np.asarray(p.inertia_kg_m2)
        self.kt = np.asarray(p.drag_translational_N_s_m)
        self.kr = np.asarray(p.drag_rotational_N_m_s)
        rl = cfg.sub("rates_interface", {})
        self._rate_loop_model(rl)
        self.rate_lim = rl.number("rate_limit_rad_s", 6.0, gt=0.0)
        # the rate inputs are normalized by this in the cost (independent of the limit)
        self.rate_scale = rl.number("rate_input_scale_rad_s", 6.0, gt=0.0)
        self.thr_min = rl.number("thrust_min", 0.02, ge=0.0, le=1.0)
        self.T_max = p.max_thrust_N
        if control == "rates":
            # a collective-thrust change dT / T_max is the same dW^2 / W_max^2 on all four
            # motors: the same weight as in motors mode is 4 x input
            self.r_diag[0] *= rl.number("thrust_input_weight_factor", 4.0, gt=0.0)
        if control == "motors":
            self.u_scale = np.full(NU, self.w2max)
            self.u_lo = np.full(NU, self.w2min)
            self.u_hi = np.full(NU, self.w2max)
        else:
            self.u_scale = np.array([1.0, self.rate_scale, self.rate_scale, self.rate_scale])
            self.u_lo = np.array([self.thr_min, -self.rate_lim, -self.rate_lim, -self.rate_lim])
            self.u_hi = np.array([1.0, self.rate_lim, self.rate_lim, self.rate_lim])
        inj = cfg.sub("inject_failure", {})
        self.inject = {"fraction": inj.number("fraction", 0.0, ge=0.0, le=1.0),
                       "seed": inj.integer("seed", 0, ge=0),
                       "burst_start_step": inj.integer("burst_start_step", -1),
                       "burst_steps": inj.integer("burst_steps", 0, ge=0)}
        if os.environ.get(INJECT_ENV):
            self.inject |= _parse_injection(os.environ[INJECT_ENV])
        if self.qp_form == "sparse":
            self._build()
        else:
            self._build_condensed()
        self.reset()

    def _rate_loop_model(self, rl: Reader) -> None:
        """The autopilot's body-rate loop as the MPC sees it (``rates`` mode), per axis:
        ``dw/dt = k_u u - k_w w`` (+ the observer's torque estimate / I).

        simbridge's (PX4-like) loop is ``I dw/dt = I (k_p (u - w) + k_ff u + int) - k_r w``
        with the gyroscopic term cancelled, so ``k_u = k_p + k_ff``, ``k_w = k_p + k_r / I``
        and the integrator state, slow, is left to the observer. ``rate_p_per_s`` and
        ``rate_ff_per_s`` are the autopilot's gains in angular acceleration units (default:
        simbridge's defaults; ``rate_ff_per_s: drag`` = k_r / I, simbridge's default FF).
        ``rate_loop_time_constant_s`` instead models a plain first-order loop."""
        from simbridge.onboard import Gains

        drag = np.asarray(self.vehicle.drag_rotational_N_m_s) / np.asarray(self.vehicle.inertia_kg_m2)
        if rl.has("rate_loop_time_constant_s"):
            tau = rl.number("rate_loop_time_constant_s", gt=0.0)
            self.rl_ku = self.rl_kw = np.full(3, 1.0 / tau)
            return
        kp = np.array(rl.vector("rate_p_per_s", 3, Gains().rate_p, check=lambda v: v > 0, what="must be > 0"))
        if rl.raw("rate_ff_per_s", "drag") == "drag":
            kff = drag
        else:
            kff = np.array(rl.vector("rate_ff_per_s", 3, check=lambda v: v >= 0, what="must be >= 0"))
        self.rl_ku = kp + kff
        self.rl_kw = kp + drag

    # -- reference cache -----------------------------------------------------------
    def prepare(self, ref: Reference, t0_s: float, t1_s: float) -> None:
        """Compute the reference and its linearization for [t0, t1] ahead of time, so that
        no control step pays for it (a runner calls this before a phase starts)."""
        i0 = int(round(t0_s / self.period_s))
        n = int(round((t1_s - t0_s) / self.period_s)) + 1
        self._chunk(ref, i0, max(n, 1))

    def _chunk(self, ref: Reference, i0: int, n: int = CHUNK):
        self.chunks_inline += 1
        ts = (i0 + np.arange(n + self.N + 1)) * self.period_s
        fr, cons = flat_reference(ref, ts, self.vehicle, self._construction.get(id(ref)))
        self._construction[id(ref)] = cons
        if self.control == "motors":
            ff_w2 = np.einsum("ij,nj->ni", self.G_inv, np.column_stack([fr.thrust_N, fr.torque_Nm]))
        else:  # thrust fraction and rate setpoints that make the modelled rate loop follow w_ref
            ff_w2 = np.column_stack([fr.thrust_N / self.T_max, (fr.alpha + self.rl_kw * fr.omega) / self.rl_ku])
        Ad, Bd = self._linearize(fr)
        self._cache = (id(ref), i0, fr, ff_w2, Ad, Bd, n)

    def _linearize(self, fr):
        n, dt = len(fr.t), self.period_s
        A = np.zeros((n, NX, NX))
        A[:, 0:3, 3:6] = np.eye(3)
        A[:, 3:6, 3:6] = -np.diag(self.kt / self.m)
        e3x = _skew(np.tile([0.0, 0.0, 1.0], (n, 1)))
        A[:, 3:6, 6:9] = (fr.thrust_N / self.m)[:, None, None] * np.einsum("nij,njk->nik", fr.R, e3x)
        A[:, 6:9, 6:9] = -_skew(fr.omega)
        A[:, 6:9, 9:12] = np.eye(3)
        if self.control == "motors":
            Iw = fr.omega * self.I
            A[:, 9:12, 9:12] = (
                -np.einsum("nij,j->nij", _skew(fr.omega), self.I) + _skew(Iw) - np.diag(self.kr)
            ) / self.I[None, :, None]
            Bw = np.zeros((n, NX, 4))  # wrench (T, tau) -> error rates
            Bw[:, 3:6, 0] = -fr.R[:, :, 2] / self.m
            Bw[:, 9:12, 1:4] = np.diag(1.0 / self.I)
            B = Bw @ (self.G * self.w2max)  # normalized dW^2 inputs
        else:
            A[:, 9:12, 9:12] = -np.diag(self.rl_kw)
            B = np.zeros((n, NX, 4))
            B[:, 3:6, 0] = -fr.R[:, :, 2] * (self.T_max / self.m)
            B[:, 9:12, 1:4] = np.diag(self.rl_ku * self.rate_scale)
        Ad = np.eye(NX) + A * dt + np.einsum("nij,njk->nik", A, A) * (dt * dt / 2)
        Bd = np.einsum("nij,njk->nik", np.eye(NX) * dt + A * (dt * dt / 2), B)
        return Ad, Bd

    # -- QP setup ------------------------------------------------------------------
    def _build(self) -> None:
        N = self.N
        nxv, nuv = N * NX, N * NU
        self.nv = nxv + nuv
        Q = np.tile(self.q_diag, N)
        Q[-NX:] *= self.terminal
        P = sp.diags(np.concatenate([Q, np.tile(self.r_diag, N)]), format="csc")
        # Equality rows k = 0..N-1: x_{k+1} - Ad_k x_k - Bd_k u_k = c_k (x_0 known -> rhs).
        # Values are encoded as 1-based positions into the per-step value vector so the
        # CSC order of the data can be recovered once (fixed sparsity, values change).
        rows, cols, keys = [], [], []
        nAd = (N - 1) * NX * NX
        for k in range(N):
            for i in range(NX):
                rows.append(k * NX + i), cols.append(k * NX + i), keys.append(-1)  # identity
            if k >= 1:
                for i in range(NX):
                    for j in range(NX):
                        rows.append(k * NX + i), cols.append((k - 1) * NX + j)
                        keys.append((k - 1) * NX * NX + i * NX + j)
            for i in range(NX):
                for j in range(NU):
                    rows.append(k * NX + i), cols.append(nxv + k * NU + j)
                    keys.append(nAd + k * NX * NU + i * NU + j)
        for k in range(nuv):  # input bounds
            rows.append(nxv + k), cols.append(nxv + k), keys.append(-1)
        keys = np.array(keys)
        data = np.where(keys < 0, 1.0, keys + 2.0)  # all nonzero placeholders
        M = sp.csc_matrix((data, (rows, cols)), shape=(nxv + nuv, self.nv))
        M.sort_indices()
        d = M.data
        self._const_mask = d == 1.0
        self._perm = (d[~self._const_mask] - 2.0).astype(int)
        self._Adata = d.copy()
        self._nAd = nAd
        l = np.zeros(nxv + nuv)
        u = np.zeros(nxv + nuv)
        l[nxv:], u[nxv:] = -1.0, 1.0
        self._solver = osqp.OSQP()
        # scaling=0: no matrix re-scaling on every Ax update (measured 35 % faster here)
        self._solver.setup(P=P, q=np.zeros(self.nv), A=M, l=l, u=u, eps_abs=1e-3, eps_rel=1e-3, scaling=0,
                           max_iter=200, warm_starting=True, polishing=False, verbose=False,
                           check_termination=10)
        self._l, self._u = l, u

    def _build_condensed(self) -> None:
        """Condensed form: the states are eliminated, the 4 N inputs are the only variables;
        the Hessian is dense (80 x 80 for N = 20) and its values change every step, the
        constraints are the input bounds (A = I). Same QP as the sparse form."""
        N = self.N
        nU = N * NU
        self.nv = nU
        Q = np.tile(self.q_diag, N)
        Q[-NX:] *= self.terminal
        self._Qbar = Q
        self._Rbar = np.tile(self.r_diag, N)
        iu = np.triu_indices(nU)
        order = np.lexsort((iu[0], iu[1]))  # CSC order of the upper triangle: by column, then row
        self._tri_r, self._tri_c = iu[0][order], iu[1][order]
        P = sp.csc_matrix((np.ones(len(order)), (self._tri_r, self._tri_c)), shape=(nU, nU))
        P.sort_indices()
        self._Gam = np.zeros((N, NX, nU))
        self._xf = np.empty((N, NX))
        self._l = np.zeros(nU)
        self._u = np.zeros(nU)
        self._solver = osqp.OSQP()
        self._solver.setup(P=P, q=np.zeros(nU), A=sp.identity(nU, format="csc"), l=-np.ones(nU),
                           u=np.ones(nU), eps_abs=1e-3, eps_rel=1e-3, scaling=0, max_iter=200,
                           warm_starting=True, polishing=False, verbose=False, check_termination=5)

    def _solve_condensed(self, Ad, Bd, dx0, cdist, lb, ub):
        N = self.N
        G = self._Gam
        xf = self._xf
        x = dx0
        mm = np.matmul
        for k in range(N):  # x_{k+1} = Ad_k x_k + Bd_k u_k + c_k
            x = mm(Ad[k], x)
            x += cdist[k]
            xf[k] = x
            if k:
                mm(Ad[k], G[k - 1], out=G[k])  # columns of later inputs are still zero
            G[k, :, NU * k: NU * (k + 1)] = Bd[k]
        Gs = G.reshape(N * NX, -1)
        QG = self._Qbar[:, None] * Gs
        H = Gs.T @ QG
        H[np.diag_indices_from(H)] += self._Rbar
        f = QG.T @ xf.ravel()
        self._solver.update(Px=H[self._tri_r, self._tri_c], q=f, l=lb, u=ub)
        res = self._solver.solve(raise_error=False)
        return res, 0

    def reset(self) -> None:
        self._cache = None
        self.chunks_inline = 0
        self._construction: dict[int, str] = {}
        self.d_force = np.zeros(3)
        self.d_torque = np.zeros(3)
        self.thrust_gain = 1.0
        self._init_force_filter()
        self._x_seen_prev = None
        self.set_state_delay(self.state_delay_s)
        self.fallbacks = 0
        self.steps = 0
        self.injected = 0
        self._inject_rng = np.random.default_rng(self.inject["seed"])

    def _injected_failure(self) -> bool:
        """This step's solve is to be reported failed (see the module docstring)."""
        k = self.steps
        inj = self.inject
        hit = inj["fraction"] > 0 and self._inject_rng.random() < inj["fraction"]
        b0 = inj["burst_start_step"]
        hit = hit or (b0 >= 0 and b0 <= k < b0 + inj["burst_steps"])
        self.injected += int(hit)
        return hit

    def set_max_thrust(self, T_max_N: float) -> None:
        """Collective thrust at full command: the vehicle's own figure, from its hover thrust
        (``MPC_THR_HOVER``); call before ``prepare`` (the feedforward is built from it)."""
        self.T_max = float(T_max_N)

    def set_state_delay(self, delay_s: float) -> None:
        """Telemetry latency to compensate: the state seen is this old. The controller
        predicts it forward through its own commands of that interval (nominal model plus
        the disturbance estimate) before solving; the observer pairs each measured interval
        with the command that acted in it."""
        from collections import deque

        self.state_delay_s = float(delay_s)
        self.delay_steps = max(0, int(round(delay_s / self.period_s)))
        self._cmds = deque(maxlen=self.delay_steps + 1)
        if not hasattr(self, "_pred_plant"):
            from simbridge.physics import Plant

            self._pred_plant = Plant(self.vehicle.with_changes(motor_time_constant_s=0.0),
                                     self.period_s / 2)

    def error_state(self, x: np.ndarray, fr, j: int) -> np.ndarray:
        """dp, dv, d_theta = 2 vec(q_ref^-1 (x) q) (multiplicative, body frame), dw."""
        dq = quat.canonical(quat.multiply(quat.conj(fr.q[j]), x[6:10]))
        return np.concatenate([x[0:3] - fr.pos[j], x[3:6] - fr.vel[j], 2.0 * dq[1:4],
                               x[10:13] - fr.omega[j]])

    # -- observer ------------------------------------------------------------------
    def _init_force_filter(self) -> None:
        """Kalman filter on s = (d_force (3, N), beta): the force residual of the
        translational dynamics is r = m (a_meas - a_model) = d + beta (-T b3), i.e. an
        external force plus an error beta of the thrust gain (a mass error is exactly such a
        gain error: gravity is an acceleration, the thrust a force). Both random walks. With
        beta held the filter is the first-order low-pass of ``time_constant_s`` (steady-state
        gain k = dt / (tau + dt), q / r = k^2 / (1 - k)); beta gets the same relation for
        ``thrust_gain_time_constant_s`` at hover thrust. In hover the split between d_z and
        beta is not observable (only their sum is, and the sum is what the MPC uses); a
        changing thrust vector separates them, so beta's random walk only runs (its variance
        only grows) while the thrust vector differs from its 1 s average by
        ``thrust_gain_excitation`` x the weight (full rate at and above): otherwise a
        vertical gust in a gentle flight moves beta (helix with turbulence: 1.9 mm RMSE
        without the estimate, 3.4 with it ungated, 2.0 gated)."""
        dt = self.period_s
        k = dt / (self.dob_tau_s + dt)
        q_d = k * k / (1.0 - k)
        if self.gain_tau_s > 0:
            kb = dt / (self.gain_tau_s + dt)
            q_b = kb * kb / (1.0 - kb) / self.vehicle.weight_N**2
            p_b = kb / self.vehicle.weight_N**2
        else:
            q_b = p_b = 0.0
        self._kf_pb_max = 100.0 * p_b  # a bound on beta's variance, for long excitation
        self._kf_q = np.array([q_d, q_d, q_d, q_b])
        self._kf_s = np.zeros(4)
        self._kf_P = np.diag([k, k, k, 0.0])  # steady-state force variance (r = 1); beta known
        self._phi_lp = None
        self._exc_k = dt / (1.0 + dt)
        self._exc_ref = self.gain_excitation * self.vehicle.weight_N

    def _update_force(self, r: np.ndarray, phi: np.ndarray) -> None:
        s, P = self._kf_s, self._kf_P
        if self._phi_lp is None:
            self._phi_lp = phi.copy()
        self._phi_lp += self._exc_k * (phi - self._phi_lp)
        exc = 1.0
        if self._exc_ref > 0:  # excitation gate for beta's random walk
            exc = min(1.0, (float(np.linalg.norm(phi - self._phi_lp)) / self._exc_ref) ** 2)
        P[np.diag_indices(4)] += self._kf_q * np.array([1.0, 1.0, 1.0, exc])
        if P[3, 3] > self._kf_pb_max:
            f = np.sqrt(self._kf_pb_max / P[3, 3])
            P[3, :] *= f
            P[:, 3] *= f
        H = np.zeros((3, 4))
        H[:, 0:3] = np.eye(3)
        H[:, 3] = phi
        PHt = P @ H.T
        S = H @ PHt + np.eye(3)
        K = np.linalg.solve(S, PHt.T).T
        s += K @ (r - H @ s)
        P -= K @ H @ P
        s[3] = min(max(s[3], -0.5), 1.0)  # thrust gain within [0.5, 2]
        self.d_force = s[0:3].copy()
        self.thrust_gain = 1.0 + s[3]

    def _observe(self, x: np.ndarray) -> None:
        x0 = self._x_seen_prev
        self._x_seen_prev = x.copy()
        if x0 is None or not self.dob_on or len(self._cmds) < self._cmds.maxlen:
            return
        u = self._cmds[0]  # the command that acted between the two seen states
        dt = self.period_s
        if self.control == "motors":
            T, tx, ty, tz = self.G @ u
        else:
            T = u[0] * self.T_max
        qw, qx, qy, qz = x0[6:10]
        b3 = np.array([2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)])
        g = self.vehicle.gravity_m_s2
        v_mid = 0.5 * (x0[3:6] + x[3:6])
        a_model = -(T / self.m) * b3 - self.kt * v_mid / self.m
        a_model[2] += g
        a_meas = (x[3:6] - x0[3:6]) / dt
        w_mid = 0.5 * (x0[10:13] + x[10:13])
        if self.control == "motors":
            p_, q_, r_ = w_mid
            Ix, Iy, Iz = self.I
            gyro = np.array([(Iz - Iy) * q_ * r_, (Ix - Iz) * p_ * r_, (Iy - Ix) * p_ * q_])  # w x I w
            al_model = (np.array([tx, ty, tz]) - gyro - self.kr * w_mid) / self.I
        else:
            al_model = self.rl_ku * u[1:4] - self.rl_kw * w_mid
        al_meas = (x[10:13] - x0[10:13]) / dt
        k = dt / (self.dob_tau_torque_s + dt)
        self._update_force(self.m * (a_meas - a_model), -T * b3)
        self.d_torque += k * (self.I * (al_meas - al_model) - self.d_torque)

    def _predict(self, x13: np.ndarray, cmds: list) -> np.ndarray:
        """Nominal model forward through the commands issued while the telemetry travelled,
        with the observer's force, thrust-gain and torque estimates."""
        if self.control == "rates":
            return self._predict_rates(x13, cmds)
        x = np.concatenate([x13, np.zeros(4)])
        tau = self.d_torque
        beta = self.thrust_gain - 1.0
        g0 = self.G[0]
        for w2 in cmds:
            w2 = np.clip(w2, self.w2min, self.w2max)
            w = np.sqrt(w2)
            for _ in range(2):
                f = self.d_force - beta * float(g0 @ w2) * quat.to_dcm(x[6:10])[:, 2]
                x = self._pred_plant.step(x, w, f, tau)
        return x[:13]

    def _predict_rates(self, x13: np.ndarray, cmds: list) -> np.ndarray:
        """``rates`` mode: the modelled rate loop (``_rate_loop_model``), exact per half
        period, attitude by the exponential map, translation with the thrust gain."""
        p, v, q, w = x13[0:3].copy(), x13[3:6].copy(), x13[6:10].copy(), x13[10:13].copy()
        h = self.period_s / 2
        decay = np.exp(-self.rl_kw * h)
        g = np.array([0.0, 0.0, self.vehicle.gravity_m_s2])
        for u in cmds:
            w_inf = (self.rl_ku * u[1:4] + self.d_torque / self.I) / self.rl_kw
            thrust = self.thrust_gain * u[0] * self.T_max
            for _ in range(2):
                w_new = w_inf + (w - w_inf) * decay
                b3 = quat.to_dcm(q)[:, 2]
                acc = g + (self.d_force - thrust * b3 - self.kt * v) / self.m
                p += h * v + 0.5 * h * h * acc
                v += h * acc
                q = quat.multiply(q, _rotvec_quat(0.5 * (w + w_new) * h))
                q /= np.linalg.norm(q)
                w = w_new
        return np.concatenate([p, v, q, w])

    # -- the step ------------------------------------------------------------------
    def update(self, t_s: float, x: np.ndarray, ref: Reference) -> Command:
        t0 = time.perf_counter()
        inject = self._injected_failure()
        self.steps += 1
        i = int(round(t_s / self.period_s))
        c = self._cache
        if c is None or c[0] != id(ref) or i < c[1] or i > c[1] + c[6]:
            self._chunk(ref, i)
            c = self._cache
        _, i0, fr, ff_w2, Ad, Bd, _ = c
        j = i - i0
        N = self.N
        self._observe(x)
        if (self.delay_steps and len(self._cmds) == self._cmds.maxlen
                and np.all(np.isfinite(x))):
            x = self._predict(x, list(self._cmds)[1:])
        dx0 = self.error_state(x, fr, j)
        status = "ok"
        if not np.all(np.isfinite(dx0)):
            return self._fallback(t0, "non-finite state", ff_w2[j])
        # affine disturbance term per stage (force in world, torque in body of the reference)
        dt = self.period_s
        cdist = np.zeros((N, NX))
        cdist[:, 3:6] = dt * self.d_force / self.m
        cdist[:, 9:12] = dt * self.d_torque / self.I
        ff = ff_w2[j:j + N]
        if self.thrust_gain != 1.0:
            # the thrust that makes the reference force with the estimated gain
            dT = fr.thrust_N[j:j + N] * (1.0 / self.thrust_gain - 1.0)
            ff = ff + (np.outer(dT, self.G_inv[:, 0]) if self.control == "motors"
                       else np.outer(dT / self.T_max, [1.0, 0.0, 0.0, 0.0]))
        lb = ((self.u_lo - ff) / self.u_scale).ravel()
        ub = ((self.u_hi - ff) / self.u_scale).ravel()
        if self.keep_qp:  # for tools/bench_mpc.py: the same QP handed to another modelling tool
            self.last_qp = dict(Ad=Ad[j:j + N], Bd=Bd[j:j + N], dx0=dx0, c=cdist,
                                lb=lb.reshape(N, NU).copy(), ub=ub.reshape(N, NU).copy())
        if self.qp_form == "condensed":
            res, nxv = self._solve_condensed(Ad[j:j + N], Bd[j:j + N], dx0, cdist, lb, ub)
        else:
            vals = np.concatenate([-Ad[j + 1:j + N].ravel(), -Bd[j:j + N].ravel()])
            self._Adata[~self._const_mask] = vals[self._perm]
            l, u = self._l, self._u
            nxv = N * NX
            rhs = cdist.copy()
            rhs[0] += Ad[j] @ dx0
            l[:nxv] = u[:nxv] = rhs.ravel()
            l[nxv:], u[nxv:] = lb, ub
            self._solver.update(Ax=self._Adata, l=l, u=u)
            res = self._solver.solve(raise_error=False)
        if inject:
            return self._fallback(t0, "osqp: injected failure", ff[0])
        self.last_solution = res.x
        self.last_inputs = res.x[nxv:]
        if res.info.status_val not in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
                                       osqp.SolverStatus.OSQP_MAX_ITER_REACHED) or not np.all(np.isfinite(res.x)):
            return self._fallback(t0, f"osqp: {res.info.status}", ff[0])
        du = res.x[nxv:nxv + NU]
        ua = ff[0] + du * self.u_scale
        uc = np.clip(ua, self.u_lo, self.u_hi)
        saturated = bool(np.any(np.abs(uc - ua) > 1e-6 * self.u_scale))
        self._cmds.append(uc)
        return self._command(uc, saturated, status, t0)

    def _command(self, uc: np.ndarray, saturated: bool, status: str, t0: float) -> Command:
        if self.control == "motors":
            return Command(omega_cmd_rad_s=np.sqrt(uc), u=self.G @ uc, saturated=saturated,
                           status=status, solve_time_s=time.perf_counter() - t0)
        return Command(thrust_norm=float(uc[0]), rates_frd_rad_s=uc[1:4].copy(),
                       u=np.array([uc[0] * self.T_max, *uc[1:4]]), saturated=saturated,
                       status=status, solve_time_s=time.perf_counter() - t0)

    def _fallback(self, t0: float, why: str, ff: np.ndarray) -> Command:
        """Explicit fallback: the reference's feedforward (open loop for one period)."""
        self.fallbacks += 1
        uc = np.clip(ff, self.u_lo, self.u_hi)
        self._cmds.append(uc)
        return self._command(uc, False, why, t0)


class EulerMPC(TrackingMPC):
    """Baseline (controller type ``euler``): the same MPC, but linearized once at hover with
    Euler angles (roll, pitch, yaw; ZYX) as the attitude state and their difference as the
    attitude error. It shares the flatness feedforward, the observer and the motor
    constraints, so side by side it shows what the quaternion error and the LTV model buy:
    near 90 degrees of pitch the Euler angles are singular and the hover model is wrong."""

    def _linearize(self, fr):
        """The base linearization at hover for every stage: R = 1, w = 0, T = m g. At hover
        small Euler angles equal the rotation vector, so x'' = -g pitch, y'' = g roll."""
        from types import SimpleNamespace

        n = len(fr.t)
        hover = SimpleNamespace(t=fr.t, R=np.broadcast_to(np.eye(3), (n, 3, 3)),
                                omega=np.zeros((n, 3)), thrust_N=np.full(n, self.vehicle.weight_N))
        return super()._linearize(hover)

    def error_state(self, x: np.ndarray, fr, j: int) -> np.ndarray:
        e = np.array(quat.to_euler(x[6:10])) - np.array(quat.to_euler(fr.q[j]))
        e = (e + np.pi) % (2 * np.pi) - np.pi
        return np.concatenate([x[0:3] - fr.pos[j], x[3:6] - fr.vel[j], e, x[10:13] - fr.omega[j]])
