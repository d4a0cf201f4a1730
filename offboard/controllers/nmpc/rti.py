"""Nonlinear MPC by real-time iteration (controller type ``nmpc``; motors or rates interface).

The tracking MPC (``tracking/mpc.py``) linearizes along the reference: its model is exact only
on the reference, and the ZOH of a feedforward that moves within the period is not in it
(circle_fast: 0.74 mm with the observer, 0.74 without). Here, as in acados' SQP-RTI (one
Gauss-Newton step per sample, Diehl et al. 2005), the model is the full quaternion rigid body
(``model.py``: RK4 over the period, inputs held), and each step

1. takes the previous solution shifted one step as the guess (its last input carried with the
   feedforward's change; from the reference and the feedforward when there is none),
2. starts the guess at the state seen (after latency prediction, as ``tracking``),
3. integrates every shooting node one period (vectorized over the horizon): the gaps,
4. linearizes at the guess's nodes (the error-state Jacobians of ``tracking``, evaluated at
   the guess's attitude, thrust and rates rather than the reference's),
5. solves the condensed QP in the deviations (``qp.py``), and keeps guess + deviation.

Everything else is the tracking MPC's, reused by inheritance and unchanged: the flatness
feedforward and its cache, the disturbance observer (its force and torque enter the model as
known terms, its thrust gain scales the model's thrust), the latency predictor, the rates
interface's PX4 rate-loop model, the explicit fallback. ``observer.steady_target`` (off unless
the config says so) moves the cost's zero as tracking's does, in ``steady.py``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from offboard.controllers.base import Command, Control
from offboard.controllers.config import NmpcConfig
from offboard.missions import Reference
from simbridge.model.vehicle import VehicleParams

from ..tracking.mpc import TrackingMPC
from ..tracking.target import steady_feedforward
from .model import MotorsModel, boxminus, boxplus
from .qp import CondensedRTI
from .rates_model import RatesModel, rates_jacobians
from .steady import steady_attitude_error

# ``linearize_at: auto``: where each control mode takes the QP's Jacobians. Motors: at the
# guess (the RTI proper: circle_fast 0.0156 mm, loop 0.414). Rates: at the reference, as
# tracking: at the top of the loop the guess sits at the thrust floor with the rates at their
# bound, where the PX4 allocator cannot give the torques the model promises, and the guess's
# Jacobians steer the iteration away (loop 399 mm at the guess, 34.9 at the reference;
# docs/controllers.md, the NMPC, "Rates")
LINEARIZE_AUTO = {Control.MOTORS: "guess", Control.RATES: "reference"}


@dataclass
class _Guess:
    """The last solution: states at stages 1..N and inputs at 0..N-1 of step ``i``."""

    i: int
    ref: Reference
    x: np.ndarray  # (N, 13)
    u: np.ndarray  # (N, 4) absolute (W^2, or thrust fraction and rad/s)
    ff_last: np.ndarray  # the feedforward at its last stage


class NonlinearMPC(TrackingMPC):
    """``control="motors"``: inputs W^2 per motor; ``"rates"``: thrust fraction and body-rate
    setpoints through the modelled PX4 rate loop (``set_rate_params`` as ``tracking``)."""

    kind = "nmpc"

    def __init__(
        self, vehicle: VehicleParams, cfg: NmpcConfig, control: Control | str = Control.MOTORS
    ):
        self.nmpc = cfg
        super().__init__(vehicle, cfg.tracking, control)
        self.qp = CondensedRTI(
            self.q_diag,
            self.r_diag,
            self.terminal,
            self.N,
            eps=cfg.eps,
            max_iter=cfg.max_iter,
        )
        self._make_model()
        self.linearize_at = (
            LINEARIZE_AUTO[self.control] if cfg.linearize_at == "auto" else cfg.linearize_at
        )

    def _make_model(self) -> None:
        self._body = MotorsModel(self.vehicle, self.period_s)  # its Jacobian maps
        if self.control == Control.MOTORS:
            self._model = MotorsModel(self.vehicle, self.period_s, self.nmpc.integrator_steps)
        else:
            self._model = RatesModel(self.vehicle, self.period_s, self.rate_model)

    def set_rate_params(self, params: Mapping[str, float]) -> None:
        super().set_rate_params(params)
        self._make_model()

    def reset(self) -> None:
        super().reset()
        self._guess: _Guess | None = None
        self.cold_starts = 0
        self._ref_of = None  # the chunk whose reference states _ref_xs are
        self._pairs = (np.empty((2 * self.N, 13)), np.empty((2 * self.N, 13)))

    def describe(self) -> dict:
        d = super().describe()
        d["solver"] = self.nmpc.solver
        d["integrator_steps"] = self.nmpc.integrator_steps
        d["linearize_at"] = self.linearize_at
        return d

    # -- the guess ---------------------------------------------------------------------
    def _initial_guess(self, i: int, ref: Reference, c, j: int, ff: np.ndarray):
        """The previous solution shifted one step, or the reference and feedforward."""
        N = self.N
        g = self._guess
        xbar = np.empty((N + 1, 13))
        ubar = np.empty((N, 4))
        if g is not None and g.i == i - 1 and (g.ref is ref or g.ref == ref):
            xbar[1:N] = g.x[1:]
            ubar[: N - 1] = g.u[1:]
            np.add(g.u[-1], ff[N - 1] - g.ff_last, out=ubar[N - 1])
        else:
            self.cold_starts += 1
            xbar[1:] = self._ref_states(c)[j + 1 : j + N + 1]
            ubar[:] = ff
        # np.clip's Python wrapper was 5 us a call: the two ufuncs it comes to
        np.maximum(ubar, self.u_lo, out=ubar)
        return xbar, np.minimum(ubar, self.u_hi, out=ubar)

    def _ref_states(self, c) -> np.ndarray:
        """The chunk's reference states (p, v, q, w) stacked, once per chunk."""
        if self._ref_of is not c:
            fr = c.fr
            self._ref_xs = np.column_stack([fr.pos, fr.vel, fr.q, fr.omega])
            self._ref_of = c
        return self._ref_xs

    def _jacobians(self, xbar: np.ndarray, ubar: np.ndarray, gain: float):
        """The tracking MPC's error-state linearization (``_linearize``), at the guess's
        nodes: its equations written as feature maps (``MotorsModel.jacobians``,
        ``rates_jacobians``; tested equal to ``_linearize``)."""
        if self.control == Control.MOTORS:
            return self._model.jacobians(xbar, ubar, gain, self.period_s)
        A, qq = self._body.continuous_A(xbar, gain * self.T_max * ubar[:, 0])
        b3 = qq @ self._body._RQ[:, 2::3]
        return rates_jacobians(A, b3, self.rate_model, self.T_max / self.m, self.rate_scale)

    def _step_model(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        o = self.observer
        if self.control == Control.MOTORS:
            return self._model.step(x, u, o.d_force, o.d_torque, o.thrust_gain)
        return self._model.step(x, u, o.d_force, o.d_torque, o.thrust_gain, self.T_max)

    # -- the step ----------------------------------------------------------------------
    def update(self, t_s: float, x: np.ndarray, ref: Reference) -> Command:
        t0 = time.perf_counter()
        i = self._step_index(t_s)
        c = self._refs.lookup(ref, i)
        if c is None:
            c = self._chunk(ref, i)
        fr, j, N = c.fr, i - c.i0, self.N
        self._observe(x)
        finite = bool(np.isfinite(x).all())
        if self.delay_steps and finite:
            x = self._predict(x, self._commands_in_flight())
            finite = bool(np.isfinite(x).all())
        ff = c.ff[j : j + N]
        if not finite:
            self._guess = None
            return self._fallback(t0, "non-finite state", ff[0])
        gain = self.thrust_gain
        if gain != 1.0:  # the feedforward that makes the reference force with this gain
            dT = fr.thrust_N[j : j + N] * (1.0 / gain - 1.0)
            if self.control == Control.MOTORS:
                ff = ff + dT[:, None] * self.G_inv[:, 0]
            else:
                ff = ff.copy()
                ff[:, 0] += dT / self.T_max
        steady = self.cfg.observer.steady_target
        if steady != "none":  # the offset-free target (steady.py): the input cost's zero
            motors = self.control == Control.MOTORS
            ff, _ = steady_feedforward(
                fr.R[j : j + N],
                self.d_force,
                self.d_torque,
                gain,
                ff,
                self.G_inv if motors else None,
                self.T_max,
            )
        xbar, ubar = self._initial_guess(i, ref, c, j, ff)
        xbar[0] = x
        xn = self._step_model(xbar[:N], ubar)
        xbar[N] = xn[N - 1]  # the guess's last node: where its last input takes it
        # one call for both: the gaps (xn against the guess), the guess against the reference
        pa, pb = self._pairs
        pa[:N] = xn
        pa[N:] = xbar[1:]
        pb[:N] = xbar[1:]
        pb[N:] = self._ref_states(c)[j + 1 : j + N + 1]
        ge = boxminus(pa, pb)
        gaps, err = ge[:N], ge[N:]
        if steady == "full" and self.attitude_target:  # the state cost's zero: a tilt
            err = steady_attitude_error(
                fr.R[j + 1 : j + N + 1],
                self.d_force,
                fr.thrust_N[j + 1 : j + N + 1],
                0.1 * self.vehicle.weight_N,
                err,
            )
        if self.linearize_at == "guess":
            A, B = self._jacobians(xbar[:N], ubar, gain)
        else:
            A, B = c.Ad[j : j + N], c.Bd[j : j + N]
        sc = self.u_scale
        sol = self.qp.solve(
            A, B, gaps, err, (ubar - ff) / sc, (self.u_lo - ubar) / sc, (self.u_hi - ubar) / sc
        )
        self.last_inputs = sol.du.ravel()
        self.last_iterations = sol.iterations
        if not sol.ok:
            self._guess = None
            return self._fallback(t0, f"osqp: {sol.status}", ff[0])
        ua = sol.du * sc
        ua += ubar
        u_new = np.minimum(np.maximum(ua, self.u_lo), self.u_hi)
        self._guess = _Guess(i, ref, boxplus(xbar[1:], sol.dx), u_new, ff[N - 1].copy())
        uc = u_new[0]
        saturated = bool((np.abs(uc - ua[0]) > 1e-6 * sc).any())
        self._cmds.append(uc)
        return self._command(uc, saturated, "ok", t0)
