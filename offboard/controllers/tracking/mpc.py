"""Tracking MPC beyond the paper (controller type ``tracking``; motors or rates interface).

- Reference from differential flatness (``offboard.flatness``): attitude, rates, thrust and
  torques along the mission, so the MPC only corrects errors.
- Error state (12): dp, dv (world), d_theta (body, multiplicative: q = q_ref (x) Exp(d_theta/2),
  d_theta = 2 vec(q_ref^-1 (x) q)), dw (body). Linearized along the reference at every stage
  (LTV), discretized with a second-order series at the controller's period.
- Inputs: per-motor deviation of W^2 from the feedforward, normalized by W_max^2; the motor
  limits 0 <= W_i <= W_max become exact bounds on those inputs (the polytope on the wrench).
- Offset-free: a disturbance observer (``observer.py``) estimates the external force, a
  thrust-gain error and the external torque; they enter the prediction as known terms.
- Telemetry latency: the state seen is predicted forward through the commands sent since
  (``predict.py``: the controller's own models, never the vehicle's physics).
- ``rates`` interface: the autopilot's rate loop is modelled from its PX4 parameters read over
  MAVLink (``ratemodel.py``, ``set_rate_params``; PX4's defaults until then), discrete at the
  loop's own rate; the inputs are collective thrust and rate setpoints.
- OSQP (``qp.py``) built once, values updated each step. Reference and linearization are
  computed in vectorized chunks on the controller's time grid and cached (``refcache.py``).
- Solver-failure injection for fault tests: ``offboard.controllers.faults`` wraps the QP.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Mapping

import numpy as np

from offboard.controllers.base import Command, Control
from offboard.controllers.config import TrackingConfig
from offboard.controllers.faults import FailingSolver, Injection
from offboard.flatness import flat_reference
from offboard.missions import Reference
from simbridge.model import quat
from simbridge.model.vehicle import VehicleParams

from .adaptive import Adaptation
from .observer import DisturbanceObserver
from .predict import MotorsPredictor, RatesPredictor
from .qp import NU, NX, make_qp
from .ratemodel import AuthorityEstimate, RateLoopModel
from .refcache import Chunk, ReferenceCache
from .refresidual import ReferenceResidual, Residual
from .solvers import finite
from .target import attitude_target, shift_states, steady_feedforward

CHUNK = 400
GRID_TOL_S = 2e-4  # a state this far off the time grid moves the grid (see _step_index)
AUTH_FD = 0.05  # the authority estimate's finite difference, in ln of the scale


def _skew(v: np.ndarray) -> np.ndarray:
    """(n, 3) -> (n, 3, 3)."""
    z = np.zeros(len(v))
    return np.stack(
        [
            np.stack([z, -v[:, 2], v[:, 1]], axis=1),
            np.stack([v[:, 2], z, -v[:, 0]], axis=1),
            np.stack([-v[:, 1], v[:, 0], z], axis=1),
        ],
        axis=1,
    )


def _thrust_scaled(uc: np.ndarray, T_max: float) -> np.ndarray:
    """``np.array([uc[0] * T_max, *uc[1:4]])`` without the element-wise construction."""
    u = uc.copy()
    u[0] *= T_max
    return u


class TrackingMPC:
    """``control="motors"``: inputs are per-motor W^2 / W_max^2. ``control="rates"``: inputs
    are normalized collective thrust (1.0 = all motors at max) and body-rate setpoints / the
    rate limit, for an autopilot whose rate loop is PX4's, modelled from its MC_* parameters
    (``ratemodel.RateLoopModel``, ``set_rate_params``; its integrator replicated on the client
    with ``rates_interface.loop_model: px4``, left to the observer with ``plain``).

    ``faults``: solver-failure injection (``offboard.controllers.faults``); None = off."""

    kind = "tracking"
    attitude_target = True  # the attitude error is the body rotation vector (target.py)

    def __init__(
        self,
        vehicle: VehicleParams,
        cfg: TrackingConfig,
        control: Control | str = Control.MOTORS,
        faults: Injection | None = None,
    ):
        self.control = Control.parse(control)
        self.cfg = cfg
        self.vehicle = p = vehicle
        self.name = cfg.name
        self.period_s = cfg.period_s
        self.grid_phase_s = 0.0  # the time grid: i * period + this (see _step_index)
        self.N = cfg.horizon
        w = cfg.weights
        self.q_diag = np.array([*w.position, *w.velocity, *w.attitude, *w.rates])
        self.r_diag = np.full(NU, w.input)
        self.terminal = w.terminal_factor
        self.state_delay_s = cfg.state_delay_s
        self.qp_form = cfg.qp_form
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
        self._I = [float(v) for v in self.I]  # as floats, for the per-step scalar code
        self._kr = [float(v) for v in self.kr]
        self._spins = [float(v) for v in p.spins]
        rl = cfg.rates_interface
        # PX4's defaults until the vehicle's own parameters are read (set_rate_params)
        self.rate_model = RateLoopModel.from_params(p, {}, self.period_s)
        self._rate_base = self.rate_model  # at the model's authority
        # the torque side's scale the vehicle shows (ratemodel.AuthorityEstimate): None = off
        self._auth = (
            AuthorityEstimate(
                self.period_s, rl.authority_time_constant_s, rl.authority_excitation_rad_s
            )
            if rl.authority_time_constant_s > 0 and rl.model_integrator
            else None
        )
        self.rate_lim = rl.rate_limit_rad_s
        # the rate inputs are normalized by this in the cost (independent of the limit)
        self.rate_scale = rl.rate_input_scale_rad_s
        self.thr_min = rl.thrust_min
        self.T_max = p.max_thrust_N
        motors = self.control == Control.MOTORS
        if not motors:
            # a collective-thrust change dT / T_max is the same dW^2 / W_max^2 on all four
            # motors: the same weight as in motors mode is 4 x input
            self.r_diag[0] *= rl.thrust_input_weight_factor
        if motors:
            self.u_scale = np.full(NU, self.w2max)
            self.u_lo = np.full(NU, self.w2min)
            self.u_hi = np.full(NU, self.w2max)
        else:
            self.u_scale = np.array([1.0, self.rate_scale, self.rate_scale, self.rate_scale])
            self.u_lo = np.array([self.thr_min, -self.rate_lim, -self.rate_lim, -self.rate_lim])
            self.u_hi = np.array([1.0, self.rate_lim, self.rate_lim, self.rate_lim])
        self._u_scale = self.u_scale.tolist()
        self.qp = make_qp(self.qp_form, self.q_diag, self.r_diag, self.terminal, self.N, cfg.solver)
        if faults is not None and faults.active:
            self.qp = FailingSolver(self.qp, faults)
        self.observer = DisturbanceObserver(p, self.period_s, cfg.observer, cfg.adaptation)
        # online model adaptation (drag, rotor drag, motor lag): None = off
        self.adapt = (
            Adaptation(
                p, self.period_s, cfg.adaptation, motors, cfg.observer.torque_time_constant_s
            )
            if cfg.adaptation.enabled
            else None
        )
        self._predictor = (
            MotorsPredictor(p, self.period_s)
            if motors
            else RatesPredictor(p, self.period_s, self.rate_model.ku, self.rate_model.kw)
        )
        self._refs = ReferenceCache()
        # the reference's one-period residual (refresidual.py): (its chunk, Residual) or None
        on = cfg.reference_residual == "all" or (cfg.reference_residual == "motors" and motors)
        self._residual = ReferenceResidual(p) if on else None
        self._res: tuple[Chunk, Residual] | None = None
        self.set_state_delay(self.state_delay_s)
        self.reset()

    def set_rate_params(self, params: Mapping[str, float]) -> None:
        """The vehicle's rate-loop parameters (PX4 names: MC_*RATE_P/I/D/FF/K,
        MC_*_INT_LIM, IMU_GYRO_RATEMAX) as read over MAVLink; a name missing takes PX4's
        default. The rates-mode model and feedforward are built from them, so a change drops
        the references computed with the old model (call it before ``prepare``)."""
        model = RateLoopModel.from_params(self.vehicle, params, self.period_s)
        self._rate_base = model
        self._use_rate_model(model)
        if self._auth is not None:
            self._auth_models(self._auth.log_s)

    def _use_rate_model(self, model: RateLoopModel) -> None:
        """The MPC's rates-mode model: the references computed with the old one are dropped
        (the next step computes its chunk inline), the latency predictor rebuilt."""
        self._refs.clear()
        self.rate_model = model
        if self.control == Control.RATES:
            self._predictor = RatesPredictor(self.vehicle, self.period_s, model.ku, model.kw)

    def _auth_models(self, log_s: np.ndarray) -> None:
        """The authority estimate's two models: the base model at the torque-side scale
        ``exp(log_s)`` per axis and at ``AUTH_FD`` more in ln (its sensitivity); with
        ``authority_use`` the first becomes the MPC's."""
        self._auth_used = np.array(log_s, float)
        base = self._rate_base
        self._auth_rm = base.scaled(np.exp(self._auth_used))
        self._auth_rp = base.scaled(np.exp(self._auth_used + AUTH_FD))
        if self.cfg.rates_interface.authority_use:
            self._use_rate_model(self._auth_rm if self._auth_used.any() else base)

    # -- the contract ----------------------------------------------------------------
    def reset(self) -> None:
        self._refs.clear()
        self.chunks_inline = 0
        self.observer.reset()
        self._x_seen_prev = None
        self._cmds = deque(maxlen=self.delay_steps + 1)
        if self.adapt is not None:
            self.adapt.reset(self.delay_steps + 1)
        # rates: the client's replica of the vehicle's rate-loop integrator (normalized torque)
        self.rate_integrator = np.zeros(3)
        if self._auth is not None:
            self._auth.reset()
            self._auth_models(self._auth.log_s)
            # the estimate's own replicas at its two scales
            self._auth_integ = np.zeros(3)
            self._auth_integ_p = np.zeros(3)
        self.fallbacks = 0
        self.qp.reset()

    def prepare(self, ref: Reference, t0_s: float, t1_s: float) -> None:
        """Compute the reference and its linearization for [t0, t1] ahead of time, so that
        no control step pays for it (a runner calls this before a phase starts)."""
        i0 = self._step_index(t0_s)  # a runner prepares at a state's time: the grid follows it
        n = int(round((t1_s - t0_s) / self.period_s)) + 1
        self._chunk(ref, i0, max(n, 1))

    def set_max_thrust(self, T_max_N: float) -> None:
        """Collective thrust at full command: the vehicle's own figure, from its hover thrust
        (``MPC_THR_HOVER``). The rates-mode feedforward is built from it, so a change drops
        the references computed with the old figure (call it before ``prepare``)."""
        if float(T_max_N) != self.T_max:
            self._refs.clear()
        self.T_max = float(T_max_N)

    def set_state_delay(self, delay_s: float) -> None:
        """Telemetry latency to compensate: the state seen is this old. The controller
        predicts it forward through its own commands of that interval (nominal model plus
        the disturbance estimate) before solving; the observer pairs each measured interval
        with the command that acted in it."""
        self.state_delay_s = float(delay_s)
        self.delay_steps = max(0, int(round(delay_s / self.period_s)))
        self._cmds = deque(maxlen=self.delay_steps + 1)
        if self.adapt is not None:
            self.adapt.reset(self.delay_steps + 1)

    def describe(self) -> dict:
        """In rates mode also ``rate_loop``: the modelled loop's rate and the PX4 parameters
        the vehicle did not give (PX4's defaults were used for them)."""
        d = {
            "name": self.name,
            "type": self.kind,
            "control": self.control.value,
            "period_s": self.period_s,
            "horizon": self.N,
            "limits": {
                "rate_limit_rad_s": self.rate_lim,
                "thrust_min": self.thr_min,
                "max_thrust_N": self.T_max,
            },
        }
        if self.control == Control.RATES:
            rm = self.rate_model
            d["rate_loop"] = {"loop_hz": 1.0 / rm.h_s, "params_missing": list(rm.missing)}
        return d

    def estimates(self) -> dict:
        """With adaptation also ``drag_body_N_s_m`` (corrections per body axis),
        ``rotor_drag_N_s_m`` (at hover rotor speeds) and ``motor_time_constant_s``; with the
        rates authority estimate ``torque_scale`` (per body axis, ``AuthorityEstimate``)."""
        d = {
            "force_ned_N": self.d_force.tolist(),
            "torque_frd_Nm": self.d_torque.tolist(),
            "thrust_gain": self.thrust_gain,
        }
        if self.adapt is not None:
            d["drag_body_N_s_m"] = self.observer.drag[0:3].tolist()
            d["rotor_drag_N_s_m"] = float(self.observer.drag[3])
            d["motor_time_constant_s"] = self.adapt.tau
        if self._auth is not None:  # rates_interface.authority_time_constant_s
            d["torque_scale"] = self._auth.scale.tolist()
        return d

    @property
    def d_force(self) -> np.ndarray:
        return self.observer.d_force

    @property
    def d_torque(self) -> np.ndarray:
        return self.observer.d_torque

    @property
    def thrust_gain(self) -> float:
        return self.observer.thrust_gain

    # -- reference chunks --------------------------------------------------------------
    def _chunk(self, ref: Reference, i0: int, n: int = CHUNK) -> Chunk:
        self.chunks_inline += 1
        ts = (i0 + np.arange(n + self.N + 1)) * self.period_s + self.grid_phase_s
        fr, cons = flat_reference(ref, ts, self.vehicle, self._refs.construction(ref))
        self._refs.remember_construction(ref, cons)
        if self.control == Control.MOTORS:
            ff_w2 = np.einsum("ij,nj->ni", self.G_inv, np.column_stack([fr.thrust_N, fr.torque_Nm]))
        else:  # thrust fraction and rate setpoints that make the modelled rate loop follow w_ref
            w1 = np.vstack([fr.omega[1:], fr.omega[-1:] + fr.alpha[-1:] * self.period_s])
            g = self._gyro_accel(0.5 * (fr.omega + w1))
            if self.cfg.rates_interface.model_integrator:  # and the rotors' (eq. 8)
                wrench = np.column_stack([fr.thrust_N, fr.torque_Nm])
                w2 = np.einsum("ij,nj->ni", self.G_inv, wrench)
                g = g + self._rotor_gyro_accel(0.5 * (fr.omega + w1), w2)
            ff_w2 = np.column_stack(
                [fr.thrust_N / self.T_max, self.rate_model.feedforward(fr.omega, w1, g)]
            )
        Ad, Bd = self._linearize(fr)
        res, rr = None, self._residual
        if rr is not None and self.control == Control.MOTORS:
            res = rr.motors(fr, ff_w2, self.period_s)
            ff_w2, res = rr.absorb(res, ff_w2, Bd, self.u_scale, fr.R[:, :, 2])
        elif rr is not None:
            res = rr.rates(fr, ff_w2, self.period_s, self.rate_model, self.T_max)
        chunk = Chunk(i0, n, fr, ff_w2, Ad, Bd)
        self._refs.store(ref, chunk)
        if res is not None:
            self._res = (chunk, res)
        return chunk

    def _linearize(self, fr):
        n, dt = len(fr.t), self.period_s
        A = np.zeros((n, NX, NX))
        A[:, 0:3, 3:6] = np.eye(3)
        A[:, 3:6, 3:6] = -np.diag(self.kt / self.m)
        e3x = _skew(np.tile([0.0, 0.0, 1.0], (n, 1)))
        A[:, 3:6, 6:9] = (fr.thrust_N / self.m)[:, None, None] * np.einsum(
            "nij,njk->nik", fr.R, e3x
        )
        A[:, 6:9, 6:9] = -_skew(fr.omega)
        A[:, 6:9, 9:12] = np.eye(3)
        Iw = fr.omega * self.I
        A[:, 9:12, 9:12] = (
            -np.einsum("nij,j->nij", _skew(fr.omega), self.I) + _skew(Iw) - np.diag(self.kr)
        ) / self.I[None, :, None]
        if self.control == Control.RATES:
            return self._linearize_rates(fr, A)
        Bw = np.zeros((n, NX, 4))  # wrench (T, tau) -> error rates
        Bw[:, 3:6, 0] = -fr.R[:, :, 2] / self.m
        Bw[:, 9:12, 1:4] = np.diag(1.0 / self.I)
        B = Bw @ (self.G * self.w2max)  # normalized dW^2 inputs
        Ad = np.eye(NX) + A * dt + np.einsum("nij,njk->nik", A, A) * (dt * dt / 2)
        Bd = np.einsum("nij,njk->nik", np.eye(NX) * dt + A * (dt * dt / 2), B)
        return Ad, Bd

    def _linearize_rates(self, fr, A: np.ndarray):
        """``rates`` mode: the period composed of the vehicle's rate-loop samples
        (``ratemodel``): per sample the body (A, with rotor drag and the gyroscopic terms) under
        a torque held from the sample, ``tau = authority (-Kw dw + Kd/h dw_prev + Ku u)``; the
        15-state ``(dx, dw_prev)`` starts with ``dw_prev = dw``."""
        n = len(fr.t)
        rm = self.rate_model
        h = rm.h_s
        auth, Kw, Kprev, Ku = rm.closed_loop_substep()
        AA = np.einsum("nij,njk->nik", A, A)
        Phi = np.eye(NX) + A * h + AA * (h * h / 2)
        Gam = np.eye(NX) * h + A * (h * h / 2)
        Gt = Gam[:, :, 9:12] * auth[None, None, :]  # normalized torque -> error state
        Bthr = -fr.R[:, :, 2] * (self.T_max / self.m)  # thrust fraction -> acceleration
        M = np.zeros((n, NX + 3, NX + 3))
        M[:, :NX, :NX] = Phi
        M[:, :NX, 9:12] -= Gt * Kw[None, None, :]
        M[:, :NX, NX:] = Gt * Kprev[None, None, :]
        M[:, NX:, 9:12] = np.eye(3)
        Nu = np.zeros((n, NX + 3, NU))
        Nu[:, :NX, 0] = np.einsum("nij,nj->ni", Gam[:, :, 3:6], Bthr)
        Nu[:, :NX, 1:4] = Gt * (Ku * self.rate_scale)[None, None, :]
        X = np.zeros((n, NX + 3, NX))
        X[:, :NX, :] = np.eye(NX)
        X[:, NX:, 9:12] = np.eye(3)
        U = np.zeros((n, NX + 3, NU))
        for _ in range(rm.ticks):
            X = np.einsum("nij,njk->nik", M, X)
            U = np.einsum("nij,njk->nik", M, U) + Nu
        return X[:, :NX, :], U[:, :NX, :]

    def _rotor_gyro_accel(self, w: np.ndarray, w2: np.ndarray) -> np.ndarray:
        """-(w x (0, 0, J_r omega_r)) / I per row (eq. 8's rotor term; the rates interface's
        vehicle has it, the rate loop does not know it): ``w`` (n x 3) the body rates,
        ``w2`` (n x 4) the rotors' W^2."""
        hr = self.vehicle.rotor_inertia_kg_m2 * (np.sqrt(np.maximum(w2, 0.0)) @ self.vehicle.spins)
        return np.column_stack([-w[:, 1] * hr, w[:, 0] * hr, np.zeros(len(w))]) / self.I

    def _gyro_accel(self, w: np.ndarray) -> np.ndarray:
        """-(w x I w) / I per row: the body's own angular acceleration at rates w (n x 3)."""
        return -np.cross(w, w * self.I) / self.I

    def error_state(self, x: np.ndarray, fr, j: int) -> np.ndarray:
        """dp, dv, d_theta = 2 vec(q_ref^-1 (x) q) (multiplicative, body frame), dw."""
        s = x.tolist()
        dq = quat.qmul(quat.qconj(fr.q[j].tolist()), s[6:10])
        if dq[0] < 0.0:  # quat.canonical
            dq = tuple(-c for c in dq)
        p, v, w = fr.pos[j].tolist(), fr.vel[j].tolist(), fr.omega[j].tolist()
        return np.array(
            [s[i] - p[i] for i in range(3)]
            + [s[3 + i] - v[i] for i in range(3)]
            + [2.0 * c for c in dq[1:4]]
            + [s[10 + i] - w[i] for i in range(3)]
        )

    def _step_index(self, t_s: float) -> int:
        """The step of the controller's time grid at ``t_s``. The grid is where the states
        come: ``i * period + grid_phase_s``. In lockstep they come on whole periods; in real
        time at the stream's own phase (say 3 ms past), and a grid on whole periods then
        compared each state with the reference of 3 ms before, which on a 2 m/s helix is a
        standing error of millimetres (real time was 40x worse than lockstep). When a state
        comes off the grid (first state, or the stream re-phased) the grid moves to it and the
        reference chunks are made again on the new grid."""
        p = self.period_s
        i = int(round((t_s - self.grid_phase_s) / p))
        if abs(t_s - (i * p + self.grid_phase_s)) > GRID_TOL_S:
            self.grid_phase_s = t_s - round(t_s / p) * p
            self._refs.clear()
            i = int(round((t_s - self.grid_phase_s) / p))
        return i

    # -- observer and latency --------------------------------------------------------
    def _observe(self, x: np.ndarray) -> None:
        x0 = self._x_seen_prev
        self._x_seen_prev = x.copy()
        if x0 is None or len(self._cmds) < self._cmds.maxlen:
            return
        if self.control == Control.RATES and self.cfg.rates_interface.model_integrator:
            self._integrate_rate_loop(x0, x, self._cmds[0])
        if not self.observer.enabled:
            return
        u = self._cmds[0]  # the command that acted between the two seen states
        # the model's angular acceleration per axis in floats (the numpy arithmetic, element
        # by element: the same bits without numpy's call overhead on 3-vectors)
        w0 = x0[10:13].tolist()
        w1 = x[10:13].tolist()
        p_, q_, r_ = (0.5 * (a + b) for a, b in zip(w0, w1))
        Ix, Iy, Iz = self._I
        ad = self.adapt
        ratio = 1.0
        if self.control == Control.MOTORS:
            dz = None
            if ad is not None:  # the rotors' average over the interval, through the lag
                u, dz = ad.interval(u)
                ratio = float(np.sqrt(u).sum()) / ad.sum_w_hover
            T, tx, ty, tz = (self.G @ u).tolist()
            # w x I w, and w x (0, 0, J_r omega_r) of the rotors (eq. 8) as the prediction has it
            hr = self.vehicle.rotor_inertia_kg_m2 * float(self.vehicle.spins @ np.sqrt(u))
            gx = (Iz - Iy) * q_ * r_ + q_ * hr
            gy = (Ix - Iz) * p_ * r_ + -p_ * hr
            gz = (Iy - Ix) * p_ * q_ + 0.0
            krx, kry, krz = self._kr
            al_model = (
                (tx - gx - krx * p_) / Ix,
                (ty - gy - kry * q_) / Iy,
                (tz - gz - krz * r_) / Iz,
            )
        else:
            T = u[0] * self.T_max
            if self.rate_model.saturates(u[0], u[1:4], x0[10:13]):
                return  # the vehicle's allocator changed the demand: not the model's interval
            # -(w x I w) / I (``_gyro_accel``) as numpy's cross product computes it
            bx, by, bz = p_ * Ix, q_ * Iy, r_ * Iz
            g = np.array(
                [-(q_ * bz - r_ * by) / Ix, -(r_ * bx - p_ * bz) / Iy, -(p_ * by - q_ * bx) / Iz]
            )
            w0a = x0[10:13]
            if self.cfg.rates_interface.model_integrator:
                g = g + self._g_extra
            al_model = (self.rate_model.advance(w0a, u[1:4], g) - w0a) / self.period_s
            if ad is not None:
                ratio = float(ad.rotor_ratio_from_thrust(T))
        self.observer.update(x0, x, T, al_model, ratio)
        if ad is not None and self.control == Control.MOTORS and ad.learns_lag:
            self.observer.d_torque = ad.learn_lag(self.observer.torque_residual, dz)

    def interval_accel(
        self, x0: np.ndarray, x: np.ndarray, u: np.ndarray, integ: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``loop_model: px4``: what the rate loop's model adds over a seen interval (``x0``
        to ``x`` under the command ``u``, the replica's integrator ``integ`` at its start) to
        the body's own ``-(w x I w) / I``, as angular accelerations: (the integrator's
        torque plus the rotors' gyroscopic term, the rotors' term alone, the body's own term).
        The rotors' speeds from the thrust sent and the torque the seen rates needed (rigid
        body and rotor drag; the external torque is not known here). In floats: numpy's
        ``cross`` on 3-vectors was a third of the step (cProfile)."""
        a0, b0, c0 = x0[10:13].tolist()
        a1, b1, c1 = x[10:13].tolist()
        p_, q_, r_ = 0.5 * (a0 + a1), 0.5 * (b0 + b1), 0.5 * (c0 + c1)
        Ix, Iy, Iz = self._I
        krx, kry, krz = self._kr
        # w x (I w), per axis
        cx, cy, cz = (Iz - Iy) * q_ * r_, (Ix - Iz) * p_ * r_, (Iy - Ix) * p_ * q_
        dt = self.period_s
        tau = (
            Ix * (a1 - a0) / dt + cx + krx * p_,
            Iy * (b1 - b0) / dt + cy + kry * q_,
            Iz * (c1 - c0) / dt + cz + krz * r_,
        )
        w2 = (self.G_inv @ np.array([float(u[0]) * self.T_max, *tau])).tolist()
        wr = sum(s * math.sqrt(v) for s, v in zip(self._spins, w2) if v > 0.0)
        hr = self.vehicle.rotor_inertia_kg_m2 * wr
        g_rotor = np.array([-q_ * hr / Ix, p_ * hr / Iy, 0.0])
        g_body = np.array([-cx / Ix, -cy / Iy, -cz / Iz])
        return self.rate_model.integrator_accel(integ) + g_rotor, g_rotor, g_body

    def _integrate_rate_loop(self, x0: np.ndarray, x: np.ndarray, u: np.ndarray) -> None:
        """One period of the vehicle's rate integrator (``RateLoopModel.integrate``) from the
        two seen states and the command that acted between them; ``_g_extra`` keeps the
        interval's extra acceleration (``interval_accel``) for the observer."""
        rm = self.rate_model
        integ = self.rate_integrator
        self._g_extra, g_rotor, g_body = self.interval_accel(x0, x, u, integ)
        held = rm.held(u[0], u[1:4], x0[10:13], integ)
        self.rate_integrator = rm.integrate(integ, x0[10:13], u[1:4], g_body + g_rotor, held)
        if self._auth is not None:
            self._estimate_authority(x0, x, u, g_body, g_rotor, held)

    def _estimate_authority(self, x0, x, u, g_body, g_rotor, held) -> None:
        """The torque-side scale's estimate (``AuthorityEstimate``) from the seen interval:
        the model's one-period rates at the scale in use and at ``AUTH_FD`` more in ln, the
        rotors' term and the integrator's torque scaled with it (the body's own
        ``w x I w / I`` is not: an inertia scaled on every axis leaves it). An interval the
        allocator changed teaches nothing. Past ``authority_rebuild`` the model is rebuilt."""
        rm, rp, est = self._auth_rm, self._auth_rp, self._auth
        w0, u_r = x0[10:13], u[1:4]
        g_m = g_body + g_rotor * np.exp(self._auth_used)
        g_p = g_body + g_rotor * np.exp(self._auth_used + AUTH_FD)
        integ, integ_p = self._auth_integ, self._auth_integ_p
        # the replicas at both scales: the integrator's own dependence on the scale
        self._auth_integ = rm.integrate(integ, w0, u_r, g_m, held)
        self._auth_integ_p = rp.integrate(integ_p, w0, u_r, g_p, held)
        if rm.saturates(u[0], u_r, w0):
            return
        w_mod = rm.advance(w0, u_r, g_m + rm.integrator_accel(integ))
        J = (rp.advance(w0, u_r, g_p + rp.integrator_accel(integ_p)) - w_mod) / AUTH_FD
        est.update(x[10:13] - w_mod, J, self._auth_used)
        if np.abs(est.log_s - self._auth_used).max() > self.cfg.rates_interface.authority_rebuild:
            self._auth_models(est.log_s)

    def _commands_in_flight(self) -> list:
        """The commands that act while the state seen travels. Before the controller has
        issued ``delay_steps`` of its own, the missing ones are a level hover: what the
        vehicle flew before (a hover setpoint, or resting on the ground, where the ground
        holds it). Predicting through nothing, as before, let the first ``delay_steps``
        commands each see no effect of the ones before: with 50 ms each way (10 periods) a
        rates take-off went to full pitch rate and tumbled."""
        cmds = list(self._cmds)[1:]
        missing = self.delay_steps - len(cmds)
        if missing > 0:
            cmds = [self._hover_u()] * missing + cmds
        return cmds

    def _hover_u(self) -> np.ndarray:
        weight = self.m * self.vehicle.gravity_m_s2
        if self.control == Control.MOTORS:
            return np.clip(self.G_inv @ np.array([weight, 0.0, 0.0, 0.0]), self.u_lo, self.u_hi)
        return np.array([weight / self.T_max, 0.0, 0.0, 0.0])

    def _predict(self, x13: np.ndarray, cmds: list) -> np.ndarray:
        """Nominal model forward through the commands issued while the telemetry travelled,
        with the observer's force, thrust-gain and torque estimates."""
        o = self.observer
        d_force, drag = o.predictor_force()
        terms = None if self.adapt is None else self.adapt.predictor_terms(drag)
        if self.control == Control.MOTORS:
            return self._predictor.predict(
                x13, cmds, d_force, o.d_torque, o.thrust_gain, adapt=terms
            )
        d_torque = o.d_torque
        if self.cfg.rates_interface.model_integrator:  # the integrator's torque, N m
            d_torque = d_torque + self.rate_model.integrator_accel(self.rate_integrator) * self.I
        return self._predictor.predict(
            x13, cmds, d_force, d_torque, o.thrust_gain, self.T_max, adapt=terms
        )

    # -- the step ------------------------------------------------------------------
    def update(self, t_s: float, x: np.ndarray, ref: Reference) -> Command:
        t0 = time.perf_counter()
        i = self._step_index(t_s)
        c = self._refs.lookup(ref, i)
        if c is None:
            c = self._chunk(ref, i)
        fr, ff_w2, Ad, Bd = c.fr, c.ff, c.Ad, c.Bd
        j = i - c.i0
        N = self.N
        self._observe(x)
        if self.delay_steps and finite(x):
            x = self._predict(x, self._commands_in_flight())
        dx0 = self.error_state(x, fr, j)
        status = "ok"
        if not finite(dx0):
            return self._fallback(t0, "non-finite state", ff_w2[j])
        # affine disturbance term per stage (force in world, torque in body of the reference)
        dt = self.period_s
        cdist = np.zeros((N, NX))
        drag, f_rest = self.observer.drag_split()
        d_force = self.d_force if f_rest is None else self.d_force + f_rest
        cdist[:, 3:6] = dt * d_force / self.m
        cdist[:, 9:12] = dt * self.d_torque / self.I
        if self._res is not None and self._res[0] is c:
            last = self._cmds[-1] if self._cmds and self.control == Control.MOTORS else None
            self._residual.add_terms(self._res[1], cdist, j, last)
        ff = ff_w2[j : j + N]
        lag = None
        if self.adapt is not None:
            ff, Ad_s, cdist, lag = self.adapt.stage_terms(
                fr,
                j,
                N,
                ff_w2[j:],
                drag,
                self.thrust_gain,
                Ad[j : j + N],
                Bd[j : j + N],
                cdist,
                self.u_scale,
                self.G_inv[:, 0],
                self.T_max,
            )
        elif self.thrust_gain != 1.0:
            # the thrust that makes the reference force with the estimated gain
            dT = fr.thrust_N[j : j + N] * (1.0 / self.thrust_gain - 1.0)
            ff = ff + (
                np.outer(dT, self.G_inv[:, 0])
                if self.control == Control.MOTORS
                else np.outer(dT / self.T_max, [1.0, 0.0, 0.0, 0.0])
            )
        if self.adapt is None:
            Ad_s = Ad[j : j + N]
        if self.control == Control.RATES and self.cfg.rates_interface.model_integrator:
            ff = self._rate_loop_terms(ff)
        if self.cfg.observer.steady_target != "none":
            ff, cdist, dx0 = self._steady_target(fr, j, N, ff, cdist, dx0, Ad_s, d_force)
        lb = ((self.u_lo - ff) / self.u_scale).ravel()
        ub = ((self.u_hi - ff) / self.u_scale).ravel()
        if self.keep_qp:  # for tools/bench_mpc.py: the same QP handed to another modelling tool
            self.last_qp = dict(
                Ad=Ad[j : j + N],
                Bd=Bd[j : j + N],
                dx0=dx0,
                c=cdist,
                lb=lb.reshape(N, NU).copy(),
                ub=ub.reshape(N, NU).copy(),
            )
        rows = None
        if self.control == Control.RATES and self.cfg.rates_interface.allocator_rows:
            rows = self._allocator_rows(ff, fr.omega[j : j + N])
        res = self.qp.solve(Ad_s, Bd[j : j + N], dx0, cdist, lb, ub, lag=lag, rows=rows)
        self.last_solution = res.x
        self.last_inputs = res.inputs
        if not res.ok:
            return self._fallback(t0, f"{self.cfg.solver}: {res.status}", ff[0])
        du = res.inputs[:NU]
        ua = ff[0] + du * self.u_scale
        uc = np.minimum(np.maximum(ua, self.u_lo), self.u_hi)  # np.clip, less overhead
        # np.any(np.abs(uc - ua) > 1e-6 * u_scale) in floats (the same IEEE operations)
        saturated = any(
            abs(c - a) > 1e-6 * s for c, a, s in zip(uc.tolist(), ua.tolist(), self._u_scale)
        )
        self._cmds.append(uc)
        if self.adapt is not None:
            self.adapt.commanded(uc)
        return self._command(uc, saturated, status, t0)

    def _allocator_rows(self, ff: np.ndarray, w_ref: np.ndarray):
        """The vehicle allocator's motor range as QP rows (``CondensedQP.stage_rows``): per
        stage and motor, the thrust fraction the loop's first sample asks for roll and pitch,
        ``c0 T + m (P (u - w) + FF u + int)``, within ``[t_min, 1]``, with ``w`` the state at
        the stage's start. PX4's allocator (MC_AIRMODE 0) never raises the thrust for them and
        cuts roll and pitch where they do not fit: there the model no longer holds (the loop's
        top: 5-10 % thrust). Yaw is left out (it is mixed after, with 15 % headroom)."""
        rm = self.rate_model
        mix = rm.mix
        use = np.abs(mix[:, 1:3]).sum(axis=1) > 1e-6
        m = mix[use]
        kp, k = rm.kp[:2], (rm.kp + rm.kff)[:2]
        Ew = np.zeros((len(m), NX))
        Ew[:, 9:11] = -m[:, 1:3] * kp
        Eu = np.zeros((len(m), NU))
        Eu[:, 0] = m[:, 0] * self.u_scale[0]
        Eu[:, 1:3] = m[:, 1:3] * (k * self.u_scale[1:3])
        tau = k * ff[:, 1:3] - kp * w_ref[:, 0:2] + self.rate_integrator[:2]
        const = np.outer(ff[:, 0], m[:, 0]) + tau @ m[:, 1:3].T
        return Ew, Eu, rm.t_min - const, 1.0 - const

    def _rate_loop_terms(self, ff: np.ndarray) -> np.ndarray:
        """``rates`` with ``loop_model: px4``: the rate setpoints that make the modelled loop
        follow the reference also against the vehicle's integrator torque (the replica,
        ``_integrate_rate_loop``), held over the horizon (``RateLoopModel.feedforward``'s
        ``g``). The observer's torque estimate stays in the QP's affine term (moving it here
        too measured the same: it is small once the integrator is modelled)."""
        rm = self.rate_model
        _, gam, gam_g = rm.period_map()
        ff = ff.copy()
        ff[:, 1:4] -= gam_g * rm.integrator_accel(self.rate_integrator) / gam
        return ff

    def _steady_target(self, fr, j: int, N: int, ff, cdist, dx0, Ad_s, d_force):
        """Offset-free target (``target.py``): the estimated force along the thrust axis and
        (motors) the estimated torque into the feedforward, the force across it into an
        attitude target (``steady_target: full``; not for the Euler baseline, whose attitude
        error is not the body rotation vector). Returns (ff, cdist, dx0)."""
        dt, m = self.period_s, self.m
        R = fr.R[j : j + N + 1]
        motors = self.control == Control.MOTORS
        ff, fa = steady_feedforward(
            R[:N],
            d_force,
            self.d_torque,
            self.thrust_gain,
            ff,
            self.G_inv if motors else None,
            self.T_max,
        )
        cdist[:, 3:6] -= (dt / m) * fa[:, None] * R[:N, :, 2]  # update's own array
        if motors:
            cdist[:, 9:12] -= dt * self.d_torque / self.I
        if self.cfg.observer.steady_target == "full" and self.attitude_target:
            f_perp = (m / dt) * cdist[:, 3:6]
            f_perp = np.concatenate((f_perp, f_perp[-1:]))
            T = fr.thrust_N[j : j + N + 1]
            xt = np.zeros((N + 1, NX))
            xt[:, 6:9] = attitude_target(R, f_perp, T, 0.1 * self.vehicle.weight_N)
            dx0, cdist = shift_states(Ad_s, cdist, dx0, xt)
        return ff, cdist, dx0

    def _command(self, uc: np.ndarray, saturated: bool, status: str, t0: float) -> Command:
        if self.control == Control.MOTORS:
            return Command(
                omega_cmd_rad_s=np.sqrt(uc),
                u=self.G @ uc,
                saturated=saturated,
                status=status,
                solve_time_s=time.perf_counter() - t0,
            )
        return Command(
            thrust_norm=float(uc[0]),
            rates_frd_rad_s=uc[1:4].copy(),
            u=_thrust_scaled(uc, self.T_max),
            saturated=saturated,
            status=status,
            solve_time_s=time.perf_counter() - t0,
        )

    def _fallback(self, t0: float, why: str, ff: np.ndarray) -> Command:
        """Explicit fallback: the reference's feedforward (open loop for one period)."""
        self.fallbacks += 1
        uc = np.clip(ff, self.u_lo, self.u_hi)
        self._cmds.append(uc)
        if self.adapt is not None:
            self.adapt.commanded(uc)
        return self._command(uc, False, why, t0)
