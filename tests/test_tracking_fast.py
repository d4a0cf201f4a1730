"""The tracking MPC's fast paths (issue 14 item 3) against the reference formulas they replaced:
the same numbers to the last bit (the golden reports depend on it), on random inputs.

The references below are the numpy versions as they were before the scalar rewrites: the
observer's thrust axis and force/torque residuals, the latency predictors, the error state, and
the condensed QP's full products."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from offboard.controllers import build_controller, make_controller
from offboard.controllers.config import load_controller_config
from offboard.controllers.tracking.observer import mean_thrust_axis
from offboard.controllers.tracking.predict import RatesPredictor, rotvec_quat
from offboard.controllers.tracking.qp import NU, NX, CondensedQP
from offboard.controllers.tracking.ratemodel import RateLoopModel
from offboard.controllers.tracking.solvers import OSQPBackend
from offboard.missions import load_mission
from simbridge.model import quat
from simbridge.model.vehicle import load_vehicle

V = load_vehicle("paper_quad")


def _without_adaptation(control: str):
    """The shipped tracking MPC with ``adaptation.enabled: false`` (on since
    docs/adaptation.md section 5): the observer's own filter, which these tests pin."""
    cfg = load_controller_config("tracking")
    cfg = dataclasses.replace(cfg, adaptation=dataclasses.replace(cfg.adaptation, enabled=False))
    return build_controller(cfg, V, control)


RNG_SEEDS = range(5)


def _state(rng: np.random.Generator) -> np.ndarray:
    x = np.concatenate(
        [rng.normal(size=3), rng.normal(size=3), rng.normal(size=4), rng.normal(size=3)]
    )
    x[6:10] /= np.linalg.norm(x[6:10])
    return x


# -- references (the numpy formulas before the rewrite) --------------------------------------
def _ref_rotvec_quat(rv):
    a = float(np.linalg.norm(rv))
    if a < 1e-12:
        return np.array([1.0, *(0.5 * rv)])
    return np.array([np.cos(a / 2), *(np.sin(a / 2) / a * rv)])


def _ref_b3(q):
    qw, qx, qy, qz = q
    return np.array([2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)])


def _ref_mean_thrust_axis(x0, x1, dt):
    q0, q1 = x0[6:10], x1[6:10]
    qm = quat.multiply(q0, _ref_rotvec_quat(dt * (3.0 * x0[10:13] + x1[10:13]) / 8.0))
    return (_ref_b3(q0) + 4.0 * _ref_b3(qm) + _ref_b3(q1)) / 6.0, qm


def _ref_condense(qp: CondensedQP, Ad, Bd, dx0, cdist):
    N = qp.N
    G = np.zeros((N, NX, N * NU))
    xf = np.empty((N, NX))
    x = dx0
    for k in range(N):
        x = np.matmul(Ad[k], x)
        x += cdist[k]
        xf[k] = x
        if k:
            np.matmul(Ad[k], G[k - 1], out=G[k])
        G[k, :, NU * k : NU * (k + 1)] = Bd[k]
    Gs = G.reshape(N * NX, -1)
    QG = qp._Qbar[:, None] * Gs
    H = Gs.T @ QG
    H[np.diag_indices(N * NU)] += qp._Rbar
    return H, QG.T @ xf.ravel()


def _ref_rates_predict(pr: RatesPredictor, x13, cmds, d_force, d_torque, gain, T_max):
    p, v, q, w = x13[0:3].copy(), x13[3:6].copy(), x13[6:10].copy(), x13[10:13].copy()
    h, decay, g = pr.h, pr.decay, pr.g
    for u in cmds:
        w_inf = (pr.ku * u[1:4] + d_torque / pr.I) / pr.kw
        thrust = gain * u[0] * T_max
        for _ in range(2):
            w_new = w_inf + (w - w_inf) * decay
            b3 = quat.to_dcm(q)[:, 2]
            acc = g + (d_force - thrust * b3 - pr.kt * v) / pr.m
            p += h * v + 0.5 * h * h * acc
            v += h * acc
            q = quat.multiply(q, _ref_rotvec_quat(0.5 * (w + w_new) * h))
            q /= np.linalg.norm(q)
            w = w_new
    return np.concatenate([p, v, q, w])


# -- tests ------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", RNG_SEEDS)
def test_thrust_axis_and_rotation_exp_are_the_numpy_formulas_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    for _ in range(200):
        x0, x1 = _state(rng), _state(rng)
        b3, qm = mean_thrust_axis(x0, x1, 0.01)
        rb3, rqm = _ref_mean_thrust_axis(x0, x1, 0.01)
        assert np.array_equal(b3, rb3) and np.array_equal(qm, rqm)
        rv = rng.normal(size=3) * 10.0 ** rng.uniform(-14, 0)
        assert np.array_equal(rotvec_quat(rv), _ref_rotvec_quat(rv))


class _RefObserver:
    """The force Kalman filter and torque low-pass as they were (numpy, no adaptation)."""

    def __init__(self, o):
        self.o = o  # a fresh DisturbanceObserver: its settings and initial state
        self.s, self.P = o._kf_s.copy(), o._kf_P.copy()
        self.d_torque = np.zeros(3)
        self.phi_lp = None

    def update(self, x0, x, T, al_model):
        o, dt = self.o, self.o.dt
        b3, _ = _ref_mean_thrust_axis(x0, x, dt)
        v_avg = (x[0:3] - x0[0:3]) / dt
        a_model = -(T / o.m) * b3 - o.kt * v_avg / o.m
        a_model[2] += o.g
        r, phi = o.m * ((x[3:6] - x0[3:6]) / dt - a_model), -T * b3
        s, P = self.s, self.P
        if self.phi_lp is None:
            self.phi_lp = phi.copy()
        self.phi_lp += o._exc_k * (phi - self.phi_lp)
        exc = min(1.0, (float(np.linalg.norm(phi - self.phi_lp)) / o._exc_ref) ** 2)
        P[np.diag_indices(4)] += o._kf_q * np.array([1.0, 1.0, 1.0, exc])
        if P[3, 3] > o._kf_pb_max:
            f = np.sqrt(o._kf_pb_max / P[3, 3])
            P[3, :] *= f
            P[:, 3] *= f
        H = np.zeros((3, 4))
        H[:, 0:3] = np.eye(3)
        H[:, 3] = phi
        PHt = P @ H.T
        K = np.linalg.solve(H @ PHt + np.eye(3), PHt.T).T
        s += K @ (r - H @ s)
        P -= K @ H @ P
        s[3] = min(max(s[3], -0.5), 1.0)
        res = o.I * ((x[10:13] - x0[10:13]) / dt - al_model)
        k = dt / (o.cfg.torque_time_constant_s + dt)
        self.d_torque += k * (res - self.d_torque)


def test_observer_filter_is_the_numpy_version_bit_for_bit():
    """Random intervals with a thrust that swings (the thrust-gain gate opens, the variance
    bound binds): force, thrust gain, torque and the covariance equal to the last bit."""
    rng = np.random.default_rng(2)
    o = _without_adaptation("motors").observer
    ref = _RefObserver(o)
    x0 = _state(rng)
    for k in range(400):
        x = x0 + rng.normal(size=13) * 0.02
        x[6:10] /= np.linalg.norm(x[6:10])
        T = V.weight_N * (1.0 + 0.5 * np.sin(0.3 * k))
        al = rng.normal(size=3)
        o.update(x0, x, T, al)
        ref.update(x0, x, T, al)
        assert np.array_equal(o._kf_s, ref.s) and np.array_equal(o._kf_P, ref.P)
        assert np.array_equal(o.d_force, ref.s[0:3]) and o.thrust_gain == 1.0 + ref.s[3]
        assert np.array_equal(o.d_torque, ref.d_torque)
        x0 = x
    assert o.thrust_gain != 1.0  # the gate opened: beta was estimated


@pytest.mark.parametrize("control", ["motors", "rates"])
def test_observe_models_the_interval_as_the_numpy_version(control):
    """``_observe``'s thrust and expected angular acceleration (motors: eq. 8's gyroscopic and
    rotor terms; rates: the modelled rate loop) equal the numpy formulas bit for bit."""
    rng = np.random.default_rng(3)
    c = _without_adaptation(control)
    seen = []
    c.observer.update = lambda x0, x, T, al, ratio=1.0: seen.append((T, np.array(al)))
    u = c._hover_u() * (1.0 + 0.05 * rng.normal(size=4)) if control == "motors" else None
    if u is None:
        u = np.array([0.5, 0.3, -0.2, 0.1])
    x0 = _state(rng) * 0.2
    x0[6:10] /= np.linalg.norm(x0[6:10])
    for _ in range(50):
        c._cmds.append(u)
        c._x_seen_prev = x0.copy()
        x = x0 + rng.normal(size=13) * 0.01
        n = len(seen)
        integ = c.rate_integrator.copy()  # the replica of the vehicle's integrator (rates)
        c._observe(x)
        w_mid = 0.5 * (x0[10:13] + x[10:13])
        if control == "motors":
            T, tx, ty, tz = c.G @ u
            p_, q_, r_ = w_mid
            Ix, Iy, Iz = c.I
            gyro = np.array([(Iz - Iy) * q_ * r_, (Ix - Iz) * p_ * r_, (Iy - Ix) * p_ * q_])
            hr = V.rotor_inertia_kg_m2 * float(V.spins @ np.sqrt(u))
            gyro += np.array([q_ * hr, -p_ * hr, 0.0])
            al = (np.array([tx, ty, tz]) - gyro - c.kr * w_mid) / c.I
        else:
            if c.rate_model.saturates(u[0], u[1:4], x0[10:13]):
                assert len(seen) == n  # no interval learnt from
                continue
            T = u[0] * c.T_max
            g = (-np.cross(w_mid[None, :], w_mid[None, :] * c.I) / c.I)[0]
            if c.cfg.rates_interface.model_integrator:  # loop_model px4 (tracking.yaml)
                # the rotors' W^2 from the thrust sent and the torque the seen rates needed
                tau = c.I * (x[10:13] - x0[10:13]) / c.period_s
                tau = tau + np.cross(w_mid, w_mid * c.I) + c.kr * w_mid
                w2 = (c.G_inv @ np.array([T, *tau]))[None, :]
                hr = V.rotor_inertia_kg_m2 * (np.sqrt(np.maximum(w2, 0.0)) @ V.spins)
                rot = np.column_stack([-w_mid[1] * hr, w_mid[0] * hr, np.zeros(1)]) / c.I
                g = g + (c.rate_model.authority * integ + rot[0])
            al = (c.rate_model.advance(x0[10:13], u[1:4], g) - x0[10:13]) / c.period_s
        assert seen[-1][0] == T and np.array_equal(seen[-1][1], al)
        x0 = x
    assert len(seen) > 10


def test_rate_loop_period_map_is_composed_once_and_read_only():
    m = RateLoopModel.from_params(V, {}, 0.01)
    phi, gam, gam_g = m.period_map()
    assert m.period_map()[0] is phi  # cached on the frozen record
    with pytest.raises(ValueError):
        phi[0] = 0.0
    # the same composition of the loop's ticks, recomputed
    Mw, Mu, Mg = m._tick_maps()
    X, U = np.tile(np.eye(2), (3, 1, 1)), np.zeros((3, 2))
    for _ in range(m.ticks):
        X = np.einsum("aij,ajk->aik", Mw, X)
        U = np.einsum("aij,aj->ai", Mw, U) + Mu
    assert np.array_equal(phi, X[:, 0, 0] + X[:, 0, 1]) and np.array_equal(gam, U[:, 0])
    assert m.ticks == 4 and phi.shape == gam.shape == gam_g.shape == (3,)


@pytest.mark.parametrize("seed", RNG_SEEDS)
def test_rates_predictor_is_the_numpy_version_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    c = make_controller("tracking", V, "rates")
    pr = c._predictor
    x = _state(rng)
    cmds = [np.array([0.5, *rng.normal(size=3)]) for _ in range(5)]
    df, dt_ = rng.normal(size=3) * 0.1, rng.normal(size=3) * 1e-3
    got = pr.predict(x, cmds, df, dt_, 1.02, c.T_max)
    assert np.array_equal(got, _ref_rates_predict(pr, x, cmds, df, dt_, 1.02, c.T_max))


@pytest.mark.parametrize("seed", RNG_SEEDS)
def test_error_state_is_the_numpy_version_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    c = make_controller("tracking", V, "motors")
    ref = load_mission("circle_fast").shifted(0.0)
    chunk = c._chunk(ref, 0, 50)
    fr = chunk.fr
    for j in range(0, 50, 5):
        x = _state(rng)
        dq = quat.canonical(quat.multiply(quat.conj(fr.q[j]), x[6:10]))
        want = np.concatenate(
            [x[0:3] - fr.pos[j], x[3:6] - fr.vel[j], 2.0 * dq[1:4], x[10:13] - fr.omega[j]]
        )
        assert np.array_equal(c.error_state(x, fr, j), want)


@pytest.mark.parametrize("seed", RNG_SEEDS)
def test_condensed_qp_gives_the_full_products_bits(seed):
    """Random LTV stages: with OSQP (reads the upper triangle) the grouped upper triangle and
    the gradient equal the full products' to the last bit, the lower triangle is not formed
    (but inside the groups' diagonal blocks);
    any other backend gets the full Hessian of the full product."""
    rng = np.random.default_rng(seed)
    N = 20
    qp = CondensedQP(np.full(NX, 2.0), np.full(NU, 1.0), 10.0, N)
    Ad = np.eye(NX) + 0.05 * rng.normal(size=(N, NX, NX))
    Bd = 0.1 * rng.normal(size=(N, NX, NU))
    dx0, cd = rng.normal(size=NX), 0.01 * rng.normal(size=(N, NX))
    H0, f0 = _ref_condense(qp, Ad, Bd, dx0, cd)
    assert isinstance(qp.backend, OSQPBackend)
    H, f = qp.condense(Ad, Bd, dx0, cd)
    iu, il = np.triu_indices(N * NU), np.tril_indices(N * NU, -1)
    assert np.array_equal(H[iu], H0[iu]) and np.array_equal(f, f0)
    written = H[il] != 0.0  # below the diagonal only inside the groups' diagonal blocks
    assert np.array_equal(H[il][written], H0[il][written]) and 0 < written.sum() < len(il[0]) / 4
    # the triangle is the whole (symmetric) Hessian
    assert np.allclose(H0, H0.T, rtol=0.0, atol=1e-12 * np.abs(H0).max())
    qp.backend = object()  # a wrapper (tools/bench_solvers.Recorder): the full H
    H, f = qp.condense(Ad, Bd, dx0, cd)
    assert np.array_equal(H, H0) and np.array_equal(f, f0)
    # and the QP solves the same with either (OSQP's first input)
    qp.backend = OSQPBackend(N * NU)
    lb, ub = -np.ones(N * NU), np.ones(N * NU)
    a = qp.solve(Ad, Bd, dx0, cd, lb, ub)
    b = OSQPBackend(N * NU).solve(H0, f0, lb, ub)
    assert a.ok and np.array_equal(a.x, b.x)


@pytest.mark.parametrize("seed", RNG_SEEDS)
def test_motors_predictor_is_the_numpy_version_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    c = make_controller("tracking", V, "motors")
    pr = c._predictor
    x = _state(rng)
    x[2] = -5.0  # airborne (no ground contact)
    cmds = [c._hover_u() * (1.0 + 0.1 * rng.normal(size=4)) for _ in range(4)]
    df, dt_ = rng.normal(size=3) * 0.1, rng.normal(size=3) * 1e-3
    want = x
    for w2 in cmds:
        w2 = np.clip(w2, pr.w2min, pr.w2max)
        for _ in range(2):
            R = quat.to_dcm(want[6:10])
            f = df - (1.03 - 1.0) * float(pr.g0 @ w2) * R[:, 2]
            want = pr.model.step(want, np.sqrt(w2), f, dt_)
    assert np.array_equal(pr.predict(x, cmds, df, dt_, 1.03), want)
