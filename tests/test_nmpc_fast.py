"""The NMPC's fast paths (issue 15, "nmpc step median <= 0.6 ms") against plain references:
the RK4 of the motors model written node by node, the rates model with ``np.cross`` and two
exponentials, the boxplus by a full quaternion product, and the condensed QP's kept buffers
(a solve after another is the solve of a fresh instance)."""

import numpy as np
import pytest

from offboard.controllers import make_controller
from offboard.controllers.nmpc.model import MotorsModel, boxplus, exp_many, qmul_many
from offboard.controllers.nmpc.qp import CondensedRTI
from offboard.controllers.nmpc.rates_model import RatesModel
from simbridge.model import quat
from simbridge.model.vehicle import load_vehicle

V = load_vehicle("paper_quad")


def _states(rng, n: int) -> np.ndarray:
    x = np.zeros((n, 13))
    x[:, 0:3] = rng.normal(size=(n, 3))
    x[:, 3:6] = 3.0 * rng.normal(size=(n, 3))
    x[:, 6:10] = rng.normal(size=(n, 4))
    x[:, 6:10] /= np.linalg.norm(x[:, 6:10], axis=1)[:, None]
    x[:, 10:13] = 3.0 * rng.normal(size=(n, 3))
    return x


def _deriv(x, w2, f_ext, tau_ext, gain):
    """Eqs. (1), (2), (7), (8) for one node, written out (the reference path)."""
    G = np.asarray(V.mixer)
    J = np.asarray(V.inertia_kg_m2, float)
    kt = np.asarray(V.drag_translational_N_s_m, float)
    kr = np.asarray(V.drag_rotational_N_m_s, float)
    m = V.mass_kg
    T = gain * (G[0] @ w2)
    tau = G[1:4] @ w2
    v, q, w = x[3:6], x[6:10], x[10:13]
    hr = V.rotor_inertia_kg_m2 * float(np.asarray(V.spins, float) @ np.sqrt(w2))
    # R e3 in the homogeneous form (the model's: RK4's inner stages have |q| != 1)
    qw, qx, qy, qz = q
    b3 = np.array([2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), qw**2 - qx**2 - qy**2 + qz**2])
    dv = -kt / m * v - T / m * b3 + f_ext / m + np.array([0.0, 0.0, V.gravity_m_s2])
    dq = 0.5 * quat.multiply(q, np.array([0.0, *w]))
    dw = (tau - np.cross(w, J * w) - np.cross(w, [0.0, 0.0, hr]) - kr * w + tau_ext) / J
    return np.concatenate([v, dv, dq, dw])


@pytest.mark.parametrize("substeps", [1, 3])
def test_motors_rk4_is_the_plain_rk4_of_the_equations(substeps):
    rng = np.random.default_rng(4)
    n, dt = 7, 0.01
    x = _states(rng, n)
    w2 = V.omega_max_rad_s**2 * rng.uniform(0.1, 0.9, size=(n, 4))
    f_ext, tau_ext, gain = rng.normal(size=3), 0.01 * rng.normal(size=3), 0.97
    model = MotorsModel(V, dt, substeps)
    for _ in range(2):  # the kept buffers: a second call is the same
        fast = model.step(x, w2, f_ext, tau_ext, gain)
    h = dt / substeps
    for i in range(n):
        y = x[i].copy()
        for _ in range(substeps):
            k1 = _deriv(y, w2[i], f_ext, tau_ext, gain)
            k2 = _deriv(y + 0.5 * h * k1, w2[i], f_ext, tau_ext, gain)
            k3 = _deriv(y + 0.5 * h * k2, w2[i], f_ext, tau_ext, gain)
            k4 = _deriv(y + h * k3, w2[i], f_ext, tau_ext, gain)
            y = y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            y[6:10] /= np.linalg.norm(y[6:10])
        assert np.allclose(fast[i], y, rtol=0, atol=1e-12), (i, fast[i] - y)
    # a different row count (one node) uses its own buffers and agrees with the first row
    assert np.allclose(model.step(x[:1], w2[:1], f_ext, tau_ext, gain)[0], fast[0], atol=1e-15)


def test_rates_model_is_the_plain_composition():
    """The rate loop's period map with the gyroscopic term at the mean rate (two passes),
    the attitude by exp of the mean rate, the thrust on the mid-period body z axis."""
    c = make_controller("nmpc", V, "rates")
    model = RatesModel(V, 0.01, c.rate_model)
    phi, gam, gam_g = c.rate_model.period_map()
    J = np.asarray(V.inertia_kg_m2, float)
    kt = np.asarray(V.drag_translational_N_s_m, float)
    m, dt, T_max, gain = V.mass_kg, 0.01, c.T_max, 1.03
    rng = np.random.default_rng(5)
    n = 6
    x = _states(rng, n)
    x[0, 10:13] = 0.0  # no rotation at all: the exponential's small-angle branch
    u = np.column_stack([rng.uniform(0.1, 0.9, n), 3.0 * rng.normal(size=(n, 3))])
    u[0, 1:4] = 0.0
    f_ext, tau_ext = rng.normal(size=3), np.zeros(3)
    fast = model.step(x, u, f_ext, tau_ext, gain, T_max)
    for i in range(n):
        w0, v0 = x[i, 10:13], x[i, 3:6]

        def gyro(w):
            return -np.cross(w, w * J) / J

        w1 = phi * w0 + gam * u[i, 1:4] + gam_g * (gyro(w0) + tau_ext / J)
        w1 = phi * w0 + gam * u[i, 1:4] + gam_g * (gyro(0.5 * (w0 + w1)) + tau_ext / J)
        wm = 0.5 * (w0 + w1)
        q_mid = quat.multiply(x[i, 6:10], exp_many((0.5 * dt * wm)[None, :])[0])
        q1 = quat.multiply(x[i, 6:10], exp_many((dt * wm)[None, :])[0])
        acc = (-gain * T_max * u[i, 0] * quat.to_dcm(q_mid)[:, 2] + f_ext) / m
        acc[2] += V.gravity_m_s2
        acc = (acc - kt * v0 / m) / (1.0 + 0.5 * dt * kt / m)
        p1 = x[i, 0:3] + dt * v0 + 0.5 * dt * dt * acc
        ref = np.concatenate([p1, v0 + dt * acc, q1 / np.linalg.norm(q1), w1])
        assert np.allclose(fast[i], ref, rtol=0, atol=1e-12), (i, fast[i] - ref)


def test_boxplus_is_the_quaternion_product_with_the_half_angle():
    rng = np.random.default_rng(6)
    x = _states(rng, 9)
    d = 0.2 * rng.normal(size=(9, 12))
    dq = np.column_stack([np.ones(9), 0.5 * d[:, 6:9]])
    q = qmul_many(x[:, 6:10], dq)
    q /= np.linalg.norm(q, axis=1)[:, None]
    out = boxplus(x, d)
    assert np.allclose(out[:, 6:10], q, rtol=0, atol=1e-15)
    assert np.array_equal(out[:, 0:6], x[:, 0:6] + d[:, 0:6])
    assert np.array_equal(out[:, 10:13], x[:, 10:13] + d[:, 9:12])


def _problem(rng, N: int):
    nx, nu = 12, 4
    A = np.eye(nx) + 0.05 * rng.normal(size=(N, nx, nx))
    B = 0.1 * rng.normal(size=(N, nx, nu))
    return A, B, rng.normal(size=(N, nx)), rng.normal(size=(N, nx)), rng.normal(size=(N, nu))


def test_condensed_qp_buffers_carry_nothing_from_one_solve_to_the_next():
    """The recursion writes only the columns not known zero, into buffers kept from step to
    step: a solve after another (active bounds in both) is a fresh instance's solve."""
    rng = np.random.default_rng(7)
    N = 6
    qd, rd = rng.uniform(0.5, 2.0, 12), rng.uniform(0.5, 2.0, 4)
    lb, ub = np.full((N, 4), -0.3), np.full((N, 4), 0.3)
    first, second = _problem(rng, N), _problem(rng, N)
    kept = CondensedRTI(qd, rd, 10.0, N, eps=1e-10, max_iter=100000)
    kept.solve(*first, lb, ub)
    a = kept.solve(*second, lb, ub)
    b = CondensedRTI(qd, rd, 10.0, N, eps=1e-10, max_iter=100000).solve(*second, lb, ub)
    assert a.ok and b.ok
    assert np.abs(a.du).max() == pytest.approx(0.3)  # the bounds are active
    assert np.allclose(a.du, b.du, atol=1e-8) and np.allclose(a.dx, b.dx, atol=1e-8)
    # the first stage's states are its gap and its input alone (dx_0 = 0)
    A, B, gaps = second[0], second[1], second[2]
    assert np.allclose(a.dx[0], gaps[0] + B[0] @ a.du[0], atol=1e-12)
    assert np.allclose(a.dx[1], A[1] @ a.dx[0] + B[1] @ a.du[1] + gaps[1], atol=1e-12)
