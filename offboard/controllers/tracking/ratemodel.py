"""The vehicle's body-rate loop as the tracking MPC models it (``rates`` interface), built
from PX4's rate-loop parameters read over MAVLink, never from simbridge's code.

PX4's loop (``src/lib/rate_control/rate_control.cpp`` ``RateControl::update``, run by
``mc_rate_control`` on every gyro sample) gives a normalized torque
``tau = P (u - w) + int - D dw/dt + FF u`` per axis (P, I, D already times MC_*RATE_K:
``simbridge.model.rate_control.RateGains``), held until the next sample; one unit of normalized
torque is ``authority`` rad/s^2 on that axis (``torque_authority``: PX4's normalization of the
allocation matrix over the client's own model of the frame). Between two samples the body
obeys ``dw/dt = authority tau - (k_r / I) w`` (rotor drag, from the client's vehicle model).

The model is discrete at the loop's true timing: ``ticks`` samples per controller period
(``IMU_GYRO_RATEMAX``, PX4's inner-loop rate), the first at the start of the period (where a
lockstep vehicle applies the new setpoint). The integrator is replicated by the client
(``integrate``, ``held``: the MPC's ``loop_model: px4``) or left to the disturbance observer
(``plain``). The D term's memory of the previous sample is kept within a period and
taken equal to the first sample at its start (no derivative kick from the previous period).

``RateLoopModel.from_params(vehicle, params, period_s)``: ``params`` maps PX4 names to values
(what the vehicle answered); a name missing takes PX4's default (``missing`` lists them).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from simbridge.model.rate_control import (
    PX4_DEFAULTS,
    RateGains,
    normalized_mix,
    torque_authority,
)
from simbridge.model.vehicle import VehicleParams

RATE_LOOP_HZ_PARAM = "IMU_GYRO_RATEMAX"  # PX4: gyro publication rate = rate-loop rate (Hz)
PX4_RATE_LOOP_HZ = 400.0  # PX4's default IMU_GYRO_RATEMAX
YAW_HEADROOM = 0.15  # PX4's mixYaw: the motor range widened by 15 % for yaw
I_FACTOR_RATE = np.radians(400.0)  # RateControl::updateIntegral: I reduced on large errors
PARAM_NAMES: tuple[str, ...] = (*(n for n in PX4_DEFAULTS if n != "MC_AIRMODE"), RATE_LOOP_HZ_PARAM)


@dataclass(frozen=True)
class RateLoopModel:
    """Per body axis: ``authority`` (rad/s^2 per normalized torque), ``drag`` (k_r / I, 1/s),
    the gains, ``ticks`` loop samples of ``h_s`` per controller period. ``missing``: the
    parameters the vehicle did not give (PX4's defaults were used)."""

    authority: np.ndarray
    drag: np.ndarray
    gains: RateGains
    ticks: int
    h_s: float
    mix: np.ndarray  # PX4's normalized allocation matrix (n x 4: thrust, roll, pitch, yaw)
    t_min: float  # the motors' lowest thrust fraction
    missing: tuple[str, ...] = ()

    @classmethod
    def from_params(
        cls, vehicle: VehicleParams, params: Mapping[str, float], period_s: float
    ) -> "RateLoopModel":
        missing = tuple(n for n in PARAM_NAMES if n not in params)
        hz = float(params.get(RATE_LOOP_HZ_PARAM, PX4_RATE_LOOP_HZ))
        ticks = max(1, int(round(period_s * hz)))
        return cls(
            authority=torque_authority(vehicle),
            drag=np.asarray(vehicle.drag_rotational_N_m_s, float)
            / np.asarray(vehicle.inertia_kg_m2, float),
            gains=RateGains.from_params(params),
            ticks=ticks,
            h_s=period_s / ticks,
            mix=normalized_mix(vehicle)[0],
            t_min=(vehicle.omega_min_rad_s / vehicle.omega_max_rad_s) ** 2,
            missing=missing,
        )

    def scaled(self, scale: np.ndarray) -> "RateLoopModel":
        """The same loop on a body whose torque side is ``scale`` times the model's per axis
        (an inertia ``I / scale``): authority and rotor drag ``k_r / I`` both times ``scale``
        (``AuthorityEstimate``). A new record: its maps are computed afresh."""
        scale = np.asarray(scale, float)
        return replace(self, authority=self.authority * scale, drag=self.drag * scale)

    # -- per-axis views (cached: the record is frozen, the observer reads them every step) --
    @cached_property
    def kp(self) -> np.ndarray:
        return np.asarray(self.gains.p, float)

    @cached_property
    def kff(self) -> np.ndarray:
        return np.asarray(self.gains.ff, float)

    @cached_property
    def kd(self) -> np.ndarray:
        return np.asarray(self.gains.d, float)

    @cached_property
    def ki(self) -> np.ndarray:
        return np.asarray(self.gains.i, float)

    @cached_property
    def int_lim(self) -> np.ndarray:
        return np.asarray(self.gains.int_lim, float)

    @property
    def ku(self) -> np.ndarray:
        """Continuous equivalent ``dw/dt = ku u - kw w`` (D as added inertia): the latency
        predictor's model, where the loop's timing does not matter."""
        A = self.authority
        return A * (self.kp + self.kff) / (1.0 + A * self.kd)

    @property
    def kw(self) -> np.ndarray:
        A = self.authority
        return (A * self.kp + self.drag) / (1.0 + A * self.kd)

    def _tick_maps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per axis, one sample interval on (w, w_prev): ``(Mw 3x2x2, Mu 3x2, Mg 3x2)`` with
        ``[w, w_prev]+ = Mw [w, w_prev] + Mu u + Mg g`` (g: an extra angular acceleration)."""
        h, c, A = self.h_s, self.drag, self.authority
        a = np.exp(-c * h)
        b = np.where(c > 1e-12, (1.0 - a) / np.where(c > 1e-12, c, 1.0), h)  # int e^{-c s}
        kd_h = self.kd / h
        Mw = np.zeros((3, 2, 2))
        Mw[:, 0, 0] = a - b * A * (self.kp + kd_h)
        Mw[:, 0, 1] = b * A * kd_h
        Mw[:, 1, 0] = 1.0
        Mu = np.zeros((3, 2))
        Mu[:, 0] = b * A * (self.kp + self.kff)
        Mg = np.zeros((3, 2))
        Mg[:, 0] = b
        return Mw, Mu, Mg

    def period_map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per axis over one controller period, from ``w_prev = w`` at its start:
        ``w_end = phi w0 + gam u + gam_g g`` (each 3-vectors, read-only). Computed once per
        model (the record is frozen): the observer asks for it every step, and composing the
        ticks was 0.1 ms of a 0.6 ms rates step (cProfile)."""
        return self._period

    @cached_property
    def _period(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        Mw, Mu, Mg = self._tick_maps()
        X = np.tile(np.eye(2), (3, 1, 1))
        U = np.zeros((3, 2))
        Gg = np.zeros((3, 2))
        for _ in range(self.ticks):
            X = np.einsum("aij,ajk->aik", Mw, X)
            U = np.einsum("aij,aj->ai", Mw, U) + Mu
            Gg = np.einsum("aij,aj->ai", Mw, Gg) + Mg
        out = (X[:, 0, 0] + X[:, 0, 1], U[:, 0].copy(), Gg[:, 0].copy())
        for a in out:
            a.setflags(write=False)
        return out

    def advance(self, w0: np.ndarray, u: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Body rates after one period from ``w0`` under the rate setpoint ``u`` and an extra
        angular acceleration ``g`` (e.g. gyroscopic)."""
        phi, gam, gam_g = self.period_map()
        return phi * w0 + gam * u + gam_g * g

    @cached_property
    def _tick_sums(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per axis, the sum of the rates the loop samples in one period (at each tick's
        start, the first = ``w0``) as ``Sw w0 + Su u + Sg g``: what PX4's integrator sums."""
        Mw, Mu, Mg = self._tick_maps()
        X = np.tile(np.eye(2), (3, 1, 1))
        U = np.zeros((3, 2))
        Gg = np.zeros((3, 2))
        Sw, Su, Sg = np.zeros(3), np.zeros(3), np.zeros(3)
        for _ in range(self.ticks):
            Sw += X[:, 0, 0] + X[:, 0, 1]
            Su += U[:, 0]
            Sg += Gg[:, 0]
            X = np.einsum("aij,ajk->aik", Mw, X)
            U = np.einsum("aij,aj->ai", Mw, U) + Mu
            Gg = np.einsum("aij,aj->ai", Mw, Gg) + Mg
        return Sw, Su, Sg

    def integrator_accel(self, integ: np.ndarray) -> np.ndarray:
        """The angular acceleration (rad/s^2) of the loop's integrator torque ``integ``
        (normalized): an extra ``g`` for ``advance`` / ``feedforward``."""
        return self.authority * integ

    def integrate(
        self,
        integ: np.ndarray,
        w0: np.ndarray,
        u: np.ndarray,
        g: np.ndarray,
        held: np.ndarray | None = None,
    ) -> np.ndarray:
        """PX4's rate integrator (``RateControl::updateIntegral``) after one period from
        ``integ`` (normalized torque), the rates ``w0`` at its start, the setpoint ``u`` and
        the extra acceleration ``g`` (the integrator's own torque not included: it is added
        here): ``int += f I e h`` per tick, ``e`` the setpoint minus the sampled rate (the
        model's ticks), ``f = max(0, 1 - (e / 400 deg/s)^2)`` on the period's mean error,
        limited to MC_*_INT_LIM. ``held`` (signs per axis, 0 = free): the allocator could not
        give that torque, so the integrator is not pushed further that way (PX4's
        unallocated-torque test). The client's replica of a state the vehicle does not send."""
        Sw, Su, Sg = self._tick_sums
        g_all = g + self.authority * integ
        e_sum = self.ticks * u - (Sw * w0 + Su * u + Sg * g_all)
        if held is not None:
            e_sum = np.where(held > 0, np.minimum(e_sum, 0.0), e_sum)
            e_sum = np.where(held < 0, np.maximum(e_sum, 0.0), e_sum)
        f = e_sum / (self.ticks * I_FACTOR_RATE)
        f = np.maximum(0.0, 1.0 - f * f)
        lim = self.int_lim
        return np.clip(integ + f * self.ki * self.h_s * e_sum, -lim, lim)

    def feedforward(self, w0: np.ndarray, w1: np.ndarray, g: np.ndarray) -> np.ndarray:
        """The rate setpoint that takes the rates from ``w0`` to ``w1`` (n x 3 each) in one
        period under the extra acceleration ``g``: the reference's input."""
        phi, gam, gam_g = self.period_map()
        return (w1 - phi * w0 - gam_g * g) / gam

    def first_torque(self, u: np.ndarray, w0: np.ndarray, integ: np.ndarray) -> np.ndarray:
        """The normalized torque the loop asks at a period's first sample."""
        return self.kp * (u - w0) + self.kff * u + integ

    @cached_property
    def _mix_rows(self) -> tuple[list[list[float]], tuple[list[int], list[int]]]:
        """The allocation matrix as float rows, and per roll / pitch column its motors with an
        entry of at least 0.2 (PX4's ``computeDesaturationGain`` uses only those)."""
        rows = [[float(v) for v in r] for r in self.mix]
        strong = tuple([i for i, r in enumerate(rows) if abs(r[1 + a]) >= 0.2] for a in (0, 1))
        return rows, strong

    def held(self, thrust: float, u: np.ndarray, w0: np.ndarray, integ: np.ndarray) -> np.ndarray:
        """Per axis the sign of the first sample's torque where PX4's allocator (MC_AIRMODE
        0) would not give it (0 = given): roll or pitch when a motor of its column leaves
        ``[t_min, 1]`` once the thrust is cut to fit the top, yaw when it leaves the range
        widened by 15 % (``mixYaw``). What stops PX4's integrator on that axis (an
        approximation of the allocator's sequential desaturation: tests/test_rates_loop_model).
        In floats (four motors: numpy's overhead was most of it)."""
        tr, tp, ty = self.first_torque(u, w0, integ).tolist()
        rows, strong = self._mix_rows
        thrust = float(thrust)
        t = [r[0] * thrust + r[1] * tr + r[2] * tp for r in rows]
        over = max(t) - 1.0
        if over > 0.0:  # PX4 cuts the thrust first (never raises it)
            t = [v - r[0] * over for v, r in zip(t, rows)]
        lo, eps = self.t_min, 1e-9
        out = [0.0, 0.0, 0.0]
        for a, tau in ((0, tr), (1, tp)):
            if any(t[i] < lo - eps or t[i] > 1.0 + eps for i in strong[a]):
                out[a] = float(np.sign(tau))
        hi_y = 1.0 + YAW_HEADROOM * (1.0 - lo)
        for v, r in zip(t, rows):
            y = min(max(v, lo), 1.0) + r[3] * ty
            if y < lo or y > hi_y:
                out[2] = float(np.sign(ty))
                break
        return np.array(out)

    def saturates(self, thrust: float, u: np.ndarray, w0: np.ndarray) -> bool:
        """Would the vehicle's allocator have to change the first sample's demand (collective
        thrust ``thrust``, rate setpoint ``u`` at rates ``w0``)? Then the vehicle did not give
        what the model assumes (PX4's allocation with MC_AIRMODE 0 gives up thrust, then
        torque), and nothing is to be learnt from that interval."""
        tau = self.kp * (u - w0) + self.kff * u
        t = self.mix[:, 0] * thrust + self.mix[:, 1:4] @ tau
        return bool(t.min() < self.t_min or t.max() > 1.0)

    def closed_loop_substep(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What one sample does to the rates, for the MPC's LTV composition: the normalized
        torque is ``tau = -Kw dw + Kp_prev dw_prev + Ku u`` (diagonals, 3-vectors: ``Kw = P +
        D/h``, ``Kp_prev = D/h``, ``Ku = P + FF``), times ``authority``."""
        kd_h = self.kd / self.h_s
        return self.authority, self.kp + kd_h, kd_h, self.kp + self.kff


class AuthorityEstimate:
    """Per body axis the scale ``s`` of the rate loop's torque side that the vehicle shows
    (``rates_interface.authority_time_constant_s``): the plant's angular acceleration per
    unit of normalized torque (and its rotor drag ``k_r / I``) is ``s`` times the model's,
    ``s = I_model / I_plant`` (a plant with the inertia -20 %: 1.25).

    Learnt from each period's rate prediction error ``r = w_seen - w_model`` (rad/s, the
    model at the scale in use ``s_used``): ``r = b + J (ln s - ln s_used)`` with ``J`` the
    period map's sensitivity to ``ln s`` (a finite difference of two period maps, the caller's)
    and ``b`` a bias (what an external torque does in a period; the observer's torque estimate
    is the MPC's, this one only keeps it out of ``s``). A Kalman filter per axis on ``(b,
    ln s)``: ``b`` a random walk as a first-order low-pass of ``bias_time_constant_s``,
    ``ln s`` one of ``time_constant_s`` at ``|J| = excitation`` that runs only while ``J``
    differs from its 1 s average (gate as ``adapt.gate``): a steady rotation (``J`` about 0,
    the drag held by the loop's torque at any scale) or a steady ``J`` (not separable from
    ``b``) teaches nothing. ``s`` within ``[s_min, s_max]``."""

    def __init__(
        self,
        dt: float,
        time_constant_s: float,
        excitation: float,
        bias_time_constant_s: float = 1.0,
        s_min: float = 0.5,
        s_max: float = 2.0,
    ):
        kb = dt / (bias_time_constant_s + dt)
        ks = dt / (time_constant_s + dt)
        self._qb = kb * kb / (1.0 - kb)
        # at |J| = excitation (measurement variance 2, below) the steady state is the
        # first-order filter of time_constant_s; P capped there
        self._qs = 2.0 * ks * ks / (1.0 - ks) / excitation**2
        self._pb0 = kb
        self._ps_max = 2.0 * ks / (1.0 - ks) / excitation**2
        self._k_lp = dt / (1.0 + dt)
        self.excitation = excitation
        self._lo, self._hi = math.log(s_min), math.log(s_max)
        self.reset()

    def reset(self) -> None:
        self.log_s = np.zeros(3)
        self.b = np.zeros(3)
        self.P = np.zeros((3, 2, 2))  # per axis, on (b, ln s)
        self.P[:, 0, 0] = self._pb0
        self._J_lp: np.ndarray | None = None
        self.updates = 0

    @property
    def scale(self) -> np.ndarray:
        return np.exp(self.log_s)

    def update(self, r: np.ndarray, J: np.ndarray, log_s_used: np.ndarray) -> None:
        """One period: the prediction error ``r`` and sensitivity ``J`` (per axis, rad/s) of the
        model at ``ln s = log_s_used``."""
        if self._J_lp is None:
            self._J_lp = J.copy()
        self._J_lp += self._k_lp * (J - self._J_lp)
        e = (J - self._J_lp) / self.excitation
        gate = np.minimum(1.0, e * e)
        P = self.P
        P[:, 0, 0] += self._qb
        P[:, 1, 1] += self._qs * gate
        over = P[:, 1, 1] > self._ps_max
        if over.any():
            f = np.sqrt(self._ps_max / P[over, 1, 1])
            P[over, 1, :] *= f[:, None]
            P[over, :, 1] *= f[:, None]
        # H = (1, J) per axis; the measurement variance 1 + (J / excitation)^2: the model's
        # error grows with the sensitivity, and ln s then moves no faster than at the reference
        PH0 = P[:, 0, 0] + P[:, 0, 1] * J
        PH1 = P[:, 1, 0] + P[:, 1, 1] * J
        S = PH0 + PH1 * J + 1.0 + (J / self.excitation) ** 2
        K0, K1 = PH0 / S, PH1 / S
        innov = r - self.b - J * (self.log_s - log_s_used)
        self.b += K0 * innov
        self.log_s += K1 * innov
        np.clip(self.log_s, self._lo, self._hi, out=self.log_s)
        # P -= K H P
        P00 = P[:, 0, 0] - K0 * PH0
        P01 = P[:, 0, 1] - K0 * PH1
        P11 = P[:, 1, 1] - K1 * PH1
        P[:, 0, 0], P[:, 0, 1], P[:, 1, 0], P[:, 1, 1] = P00, P01, P01, P11
        self.updates += 1
