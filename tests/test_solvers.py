"""The condensed tracking QP's backends (``tracking/solvers.py``, issue 14 item 3).

Every backend solves QPs recorded from the tracking controller to the accuracy the benchmark
asks (first input within 1e-4 of OSQP polished); the YAML's ``solver`` key selects it, with a
specific error for an unknown, uninstalled or unsupported choice; OSQP stays the default (the
golden reports are flown with it); a flight with another backend flies as OSQP's does.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from offboard.controllers import build_controller, make_controller
from offboard.controllers.config import QP_SOLVERS, load_controller_config
from offboard.controllers.tracking.qp import CondensedQP, make_qp
from offboard.controllers.tracking.solvers import (
    BACKENDS,
    DAQPBackend,
    OSQPBackend,
    SolverUnavailable,
    make_backend,
)
from offboard.flight.inprocess import fly_inprocess
from offboard.missions import load_mission
from simbridge.disturbances import make_disturbance
from simbridge.model.config import ConfigError
from simbridge.model.vehicle import load_vehicle
from tools.bench_solvers import CANDIDATES, REFERENCE, Recorder

V = load_vehicle("paper_quad")
TRACKING_YAML = Path(__file__).parents[1] / "configs/controllers/tracking.yaml"
# one worker records each mode's QPs once (the module's `qps` fixture, a loop flight per mode,
# read by every backend's test; make test: pytest -n 2 --dist loadgroup)
pytestmark = pytest.mark.xdist_group("solvers")


def _recorded_qps(control: str) -> list:
    """Every third QP of an in-process loop flight (the most aggressive mission: the input
    bounds bind on the way round)."""
    c = make_controller("tracking", V, control)
    rec = Recorder(c.qp.backend)
    c.qp.backend = rec
    fly_inprocess(load_mission("loop"), c, V, make_disturbance("none", V, 0), seed=0)
    return rec.qps[::3]


@pytest.fixture(scope="module", params=["motors", "rates"])
def qps(request) -> list:
    return _recorded_qps(request.param)


# OSQP as flown stops at eps 1e-3 (absolute + relative): not a 1e-4 solver (rates: first inputs
# up to 3e-2 off here, warm-started from three steps before); the benchmark's OSQP row that is:
# eps 1e-6 + polish
ACCURATE = {"osqp": CANDIDATES["osqp eps 1e-6 + polish"][1]}


@pytest.mark.parametrize("name", sorted(BACKENDS))
def test_every_backend_gives_the_first_input_of_osqp_polished_to_1e_4(qps, name):
    n = len(qps[0][1])
    ref = make_backend("osqp", n, **REFERENCE)
    b = make_backend(name, n, **ACCURATE.get(name, {}))
    flown = make_backend("osqp", n)
    active = worst_flown = 0
    for H, f, lb, ub in qps:
        u_ref = ref.solve(H, f, lb, ub).x
        sol = b.solve(H, f, lb, ub)
        assert sol.ok, (name, sol.status)
        assert np.max(np.abs(sol.x[:4] - u_ref[:4])) < 1e-4, name
        active += int(np.any(np.isclose(u_ref, lb, atol=1e-6) | np.isclose(u_ref, ub, atol=1e-6)))
        fl = flown.solve(H, f, lb, ub)
        assert fl.ok
        worst_flown = max(worst_flown, float(np.max(np.abs(fl.x[:4] - u_ref[:4]))))
    assert active >= 1  # some of these QPs have bounds that bind: not only the free solution
    assert 1e-5 < worst_flown < 0.1  # OSQP as flown: usable, and measurably not to 1e-4


def test_the_config_vocabulary_is_the_backends():
    assert set(QP_SOLVERS) == set(BACKENDS)


def test_osqp_is_the_default_and_the_settings_flown_are_unchanged():
    cfg = load_controller_config("tracking")
    assert cfg.solver == "osqp"
    c = make_controller("tracking", V)
    assert isinstance(c.qp.backend, OSQPBackend)
    s = c.qp.backend.settings
    assert (s.eps_abs, s.eps_rel, s.scaling, s.max_iter) == (1e-3, 1e-3, 0, 200)
    assert (s.warm_starting, s.polishing, s.check_termination, s.adaptive_rho) == (1, 0, 5, 1)


def _yaml(tmp_path, extra: str) -> str:
    src = tmp_path / "t.yaml"
    src.write_text(TRACKING_YAML.read_text() + extra)
    return str(src)


def test_the_solver_key_selects_the_backend(tmp_path):
    cfg = load_controller_config(_yaml(tmp_path, "solver: daqp\n"))
    assert cfg.solver == "daqp"
    assert isinstance(build_controller(cfg, V).qp.backend, DAQPBackend)


@pytest.mark.parametrize(
    "extra, words",
    [
        ("solver: gurobi\n", r"solver: must be one of osqp, daqp, .*got 'gurobi'"),
        ("solver: daqp\nqp_form: sparse\n", r"solver: daqp needs qp_form: condensed"),
    ],
)
def test_a_bad_solver_key_is_a_config_error_naming_it(tmp_path, extra, words):
    with pytest.raises(ConfigError, match=words):
        load_controller_config(_yaml(tmp_path, extra))


def test_a_solver_not_installed_is_named_with_its_package(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "piqp", None)  # import piqp -> ImportError
    with pytest.raises(SolverUnavailable, match="'piqp' is not installed"):
        make_backend("piqp", 8)
    with pytest.raises(ValueError, match="unknown QP solver 'nope'"):
        make_backend("nope", 8)


def test_a_flight_with_daqp_flies_as_the_one_with_osqp(tmp_path):
    m = load_mission("loop")
    wind = "wind"
    rmse = {}
    for solver in ("osqp", "daqp"):
        cfg = load_controller_config(_yaml(tmp_path, f"solver: {solver}\n"))
        c = build_controller(cfg, V)
        fl = fly_inprocess(m, c, V, make_disturbance(wind, V, 0), seed=0)
        assert fl.report["completed"], solver
        assert c.fallbacks == 0, solver
        rmse[solver] = fl.report["rmse_m"]["norm"]
    # the same QP to within OSQP's eps 1e-3: the flights agree to a small fraction
    assert abs(rmse["daqp"] - rmse["osqp"]) < 0.1 * rmse["osqp"], rmse


def test_the_lag_map_and_the_sparse_form_still_solve_the_same_qp():
    """The condensed form's motor-lag path (``lag``: identity = no lag) and the sparse form
    (states kept as variables, OSQP only) give the plain condensed solution."""
    c = make_controller("tracking", V)
    c.keep_qp = True
    ref = load_mission("loop").shifted(0.0)
    c.prepare(ref, 0.0, 1.0)
    p = ref.sample(0.0)
    c.update(0.0, np.concatenate([p.pos + 0.05, p.vel, [1.0, 0, 0, 0], [0, 0, 0.3]]), ref)
    q = c.last_qp
    args = (q["Ad"], q["Bd"], q["dx0"], q["c"], q["lb"].ravel(), q["ub"].ravel())
    tight = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=100000)
    plain = CondensedQP(c.q_diag, c.r_diag, c.terminal, c.N, "daqp").solve(*args)
    lagged = CondensedQP(c.q_diag, c.r_diag, c.terminal, c.N, "daqp").solve(*args, lag=np.eye(c.N))
    assert plain.ok and lagged.ok
    np.testing.assert_allclose(lagged.inputs, plain.inputs, atol=1e-9)
    osqp_tight = CondensedQP(c.q_diag, c.r_diag, c.terminal, c.N, "osqp", **tight).solve(*args)
    np.testing.assert_allclose(osqp_tight.inputs, plain.inputs, atol=1e-6)
    sparse = make_qp("sparse", c.q_diag, c.r_diag, c.terminal, c.N).solve(*args)
    assert sparse.ok
    assert np.max(np.abs(sparse.inputs[:4] - plain.inputs[:4])) < 2e-2  # OSQP at eps 1e-3


def test_a_configured_solver_not_installed_is_a_config_error_naming_key_and_package(
    tmp_path, monkeypatch
):
    import offboard.controllers.config as config

    monkeypatch.setattr(config, "find_spec", lambda name: None)  # as if nothing were installed
    with pytest.raises(ConfigError, match=r"solver: proxqp: package 'proxsuite' not installed"):
        load_controller_config(_yaml(tmp_path, "solver: proxqp\n"))
