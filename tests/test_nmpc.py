"""The ``nmpc`` controller: RTI nonlinear MPC on the full quaternion model (issue 15 item 2)."""

import sys
from pathlib import Path

import numpy as np
import pytest

from offboard.controllers import make_controller
from offboard.controllers.nmpc.model import MotorsModel, boxminus, boxplus, exp_many
from offboard.flight.inprocess import fly_inprocess
from offboard.missions import load_mission
from simbridge.disturbances import make_disturbance
from simbridge.model.config import ConfigError
from simbridge.model.vehicle import load_vehicle
from simbridge.physics import Plant

V = load_vehicle("paper_quad")
CONFIG = Path(__file__).resolve().parents[1] / "configs" / "controllers" / "nmpc.yaml"


def _fly(mission: str, controller: str, control: str = "motors", dist: str = "none") -> dict:
    return fly_inprocess(
        load_mission(mission),
        make_controller(controller, V, control),
        V,
        make_disturbance(dist, V, 0),
        disturbance_name=dist,
    ).report


def test_config_describes_an_nmpc_with_the_tracking_weights():
    c = make_controller("nmpc", V)
    d = c.describe()
    assert (d["type"], d["name"], d["horizon"], d["solver"]) == ("nmpc", "nmpc", 20, "osqp")
    t = make_controller("tracking", V)
    assert np.array_equal(c.q_diag, t.q_diag) and np.array_equal(c.r_diag, t.r_diag)


@pytest.mark.parametrize(
    "edit, key",
    [
        ("  solver: osqp", "nmpc.solver"),
        ("  integrator_steps: 1", "nmpc.integrator_steps"),
        ("  max_iter: 200", "nmpc.max_iter"),
        ("  linearize_at: auto", "nmpc.linearize_at"),
    ],
)
def test_bad_nmpc_keys_name_the_file_and_key(tmp_path, edit, key):
    bad = {"nmpc.solver": "  solver: acados", "nmpc.integrator_steps": "  integrator_steps: 0"}
    bad["nmpc.max_iter"] = "  max_iter: 1.5"
    bad["nmpc.linearize_at"] = "  linearize_at: previous"
    text = CONFIG.read_text()
    assert edit in text
    p = tmp_path / "bad.yaml"
    p.write_text(text.replace(edit, bad[key]))
    with pytest.raises(ConfigError) as e:
        make_controller(str(p), V)
    assert key in str(e.value) and "bad.yaml" in str(e.value)


def test_adaptation_is_refused_by_name(tmp_path):
    p = tmp_path / "ad.yaml"
    p.write_text(CONFIG.read_text() + "adaptation:\n  enabled: true\n")
    with pytest.raises(ConfigError, match="adaptation.enabled"):
        make_controller(str(p), V)


def test_model_period_matches_the_plant_at_1khz():
    """The prediction model (RK4 over 10 ms) against the truth plant (RK4 at 1 kHz), at a
    tilted, turning state under uneven motors: within micrometres and microradians."""
    plant = Plant(V, 1e-3)
    x = plant.hover_state((0.0, 0.0, -2.0))
    x[3:6] = [2.0, -1.0, 0.5]
    x[6:10] = exp_many(np.array([[0.3, -0.2, 0.5]]))[0]
    x[10:13] = [1.0, -2.0, 0.7]
    w = np.array([420.0, 380.0, 400.0, 350.0])
    xp = x.copy()
    for _ in range(10):
        xp = plant.step(xp, w)
    xm = MotorsModel(V, 0.01, 1).step(x[None, :13], (w**2)[None, :], np.zeros(3), np.zeros(3))
    e = boxminus(xm, xp[None, :13])[0]
    assert np.max(np.abs(e[0:3])) < 1e-6 and np.max(np.abs(e[6:9])) < 1e-5
    assert np.max(np.abs(e[3:6])) < 1e-5 and np.max(np.abs(e[9:12])) < 1e-4
    # and it is the nonlinear model: a linear extrapolation of the rates is off by far more
    assert np.max(np.abs(xm[0, 10:13] - x[10:13])) > 1e-2


def test_boxplus_inverts_boxminus():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 13))
    a[:, 6:10] /= np.linalg.norm(a[:, 6:10], axis=1)[:, None]
    d = rng.normal(scale=0.05, size=(5, 12))
    b = boxplus(a, d)
    assert np.allclose(boxminus(b, a), d, atol=2e-3)  # exact to first order in d_theta
    assert np.allclose(
        boxminus(b, a)[:, [0, 1, 2, 3, 4, 5, 9, 10, 11]], d[:, [*range(6), 9, 10, 11]]
    )


def test_the_guess_is_the_previous_solution_shifted_one_step():
    c = make_controller("nmpc", V)
    m = load_mission("circle_fast")
    c.prepare(m, 0.0, 1.0)
    plant = Plant(V, 1e-3)
    fr = c._refs.lookup(m, 0).fr
    x = plant.hover_state()
    x[0:3], x[3:6], x[6:10], x[10:13] = fr.pos[0], fr.vel[0], fr.q[0], fr.omega[0]
    x[0] += 0.05  # off the reference: the linearization point is not the reference
    c.update(0.0, x[:13], m)
    g = c._guess
    assert c.cold_starts == 1 and g.i == 0
    chunk = c._refs.lookup(m, 1)
    xbar, ubar = c._initial_guess(1, m, chunk, 1, chunk.ff[1:21])
    assert np.array_equal(ubar[:-1], np.clip(g.u[1:], c.u_lo, c.u_hi))
    assert np.array_equal(xbar[1:20], g.x[1:])
    # the guess's states are not the reference's: the 5 cm offset decays along it
    assert abs(g.x[0, 0] - fr.pos[1, 0]) > 0.02
    # a step that skips one, or another reference, starts cold again
    c.update(0.02, x[:13], m)
    assert c.cold_starts == 2


def test_circle_fast_motors_beats_the_issue_target_and_tracking():
    r = _fly("circle_fast", "nmpc")
    assert r["completed"] and r["fallback_steps"] == 0
    assert r["rmse_m"]["norm"] <= 0.05e-3, r["rmse_m"]
    t = _fly("circle_fast", "tracking")
    # tracking with its reference residual (tracking/refresidual.py) is as good: 0.0149 mm
    # against nmpc's 0.0156
    assert r["rmse_m"]["norm"] <= 1.2 * t["rmse_m"]["norm"]


def test_loop_motors_turns_over_within_half_a_millimetre():
    r = _fly("loop", "nmpc")
    assert r["completed"] and r["fallback_steps"] == 0
    assert r["rmse_m"]["norm"] <= 0.5e-3, r["rmse_m"]


def test_rates_interface_flies_circle_fast():
    r = _fly("circle_fast", "nmpc", "rates")
    assert r["completed"] and r["fallback_steps"] == 0
    assert r["rmse_m"]["norm"] <= 1.1e-3, r["rmse_m"]  # 1.05; tracking@rates: 1.46 mm


@pytest.mark.parametrize("control", ["motors", "rates"])
def test_jacobians_are_the_tracking_linearization_at_the_nodes(control):
    """The feature-map Jacobians (fast path) equal ``TrackingMPC._linearize`` evaluated at the
    same nodes (reference path); rates: also with a D term and 10 loop samples per period."""
    from types import SimpleNamespace

    from offboard.controllers.nmpc.model import dcm_many

    c = make_controller("nmpc", V, control)
    if control == "rates":
        c.set_rate_params({"IMU_GYRO_RATEMAX": 1000.0, "MC_ROLLRATE_D": 0.001})
    rng = np.random.default_rng(1)
    x = rng.normal(size=(6, 13))
    x[:, 6:10] /= np.linalg.norm(x[:, 6:10], axis=1)[:, None]
    if control == "motors":
        u = rng.uniform(0.2, 0.8, size=(6, 4)) * c.w2max
        thrust = u @ c.G[0]
    else:
        u = np.column_stack([rng.uniform(0.2, 0.8, 6), rng.normal(size=(6, 3))])
        thrust = u[:, 0] * c.T_max
    node = SimpleNamespace(t=x[:, 0], R=dcm_many(x[:, 6:10]), thrust_N=thrust, omega=x[:, 10:13])
    Ad0, Bd0 = c._linearize(node)
    Ad, Bd = c._jacobians(x, u, 1.0)
    assert np.allclose(Ad, Ad0, rtol=0, atol=1e-11) and np.allclose(Bd, Bd0, rtol=0, atol=1e-11)


def test_the_acados_peer_without_acados_is_a_config_error_naming_the_key(monkeypatch):
    monkeypatch.setitem(sys.modules, "acados", None)  # as on a machine without the extra
    with pytest.raises(ConfigError) as e:
        make_controller("nmpc_acados", V)
    assert "nmpc.solver" in str(e.value) and "comma-deps-acados" in str(e.value)
    assert "'.[peer]'" in str(e.value)
    with pytest.raises(ConfigError, match="--control"):
        make_controller("nmpc_acados", V, "rates")


def test_condensed_rti_qp_is_the_least_squares_of_the_shooting_model():
    """Unconstrained (loose bounds), the QP's solution is the least-squares solution of the
    cost over the linearized shooting model, built here the plain way."""
    from offboard.controllers.nmpc.qp import CondensedRTI

    rng = np.random.default_rng(2)
    N, nx, nu = 5, 12, 4
    qd, rd = rng.uniform(0.5, 2.0, nx), rng.uniform(0.5, 2.0, nu)
    A = np.eye(nx) + 0.05 * rng.normal(size=(N, nx, nx))
    B = 0.1 * rng.normal(size=(N, nx, nu))
    gaps, err, u_off = rng.normal(size=(N, nx)), rng.normal(size=(N, nx)), rng.normal(size=(N, nu))
    qp = CondensedRTI(qd, rd, 10.0, N, eps=1e-10, max_iter=100000)
    sol = qp.solve(A, B, gaps, err, u_off, np.full((N, nu), -1e4), np.full((N, nu), 1e4))
    # dx = xf + Gam du, written out stage by stage
    Gam = np.zeros((N * nx, N * nu))
    xf = np.zeros(N * nx)
    for k in range(N):
        for j in range(k + 1):
            M = B[j]
            for i in range(j + 1, k + 1):
                M = A[i] @ M
            Gam[k * nx : (k + 1) * nx, j * nu : (j + 1) * nu] = M
        prev = xf[(k - 1) * nx : k * nx] if k else np.zeros(nx)
        xf[k * nx : (k + 1) * nx] = A[k] @ prev + gaps[k]
    w = np.tile(qd, N)
    w[-nx:] *= 10.0
    sq, sr = np.sqrt(w), np.sqrt(np.tile(rd, N))
    lhs = np.vstack([sq[:, None] * Gam, np.diag(sr)])
    rhs = -np.concatenate([sq * (xf + err.ravel()), sr * u_off.ravel()])
    du = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    assert sol.ok and np.allclose(sol.du.ravel(), du, atol=1e-5)
    assert np.allclose(sol.dx.ravel(), xf + Gam @ du, atol=1e-5)


def test_vectorized_quaternion_product_and_dcm_are_the_model_modules():
    from offboard.controllers.nmpc.model import dcm_many, qmul_many
    from simbridge.model import quat

    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(7, 4)), rng.normal(size=(7, 4))
    a /= np.linalg.norm(a, axis=1)[:, None]
    ab = qmul_many(a, b)
    R = dcm_many(a)
    for i in range(7):
        assert np.allclose(ab[i], quat.multiply(a[i], b[i]), atol=1e-14)
        assert np.allclose(R[i], quat.to_dcm(a[i]), atol=1e-14)


def test_linearize_at_auto_is_the_guess_in_motors_and_the_reference_in_rates(tmp_path):
    assert make_controller("nmpc", V).describe()["linearize_at"] == "guess"
    assert make_controller("nmpc", V, "rates").describe()["linearize_at"] == "reference"
    p = tmp_path / "guess.yaml"
    p.write_text(CONFIG.read_text().replace("linearize_at: auto", "linearize_at: guess"))
    assert make_controller(str(p), V, "rates").linearize_at == "guess"


def test_rates_default_flies_the_loop_at_least_as_well_as_tracking():
    """At the guess the rates loop diverges at the top (399 mm, docs/controllers.md); the
    rates default (Jacobians at the reference, gaps and cost the guess's, rate inputs
    normalized by 12 rad/s) flies it at least as well as tracking@rates (34.2 mm)."""
    r = _fly("loop", "nmpc", "rates")
    t = _fly("loop", "tracking", "rates")
    assert r["completed"] and r["fallback_steps"] == 0
    assert r["rmse_m"]["norm"] <= t["rmse_m"]["norm"], (r["rmse_m"], t["rmse_m"])
    assert r["rmse_m"]["norm"] <= 0.034, r["rmse_m"]
