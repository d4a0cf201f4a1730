"""In-process flights with the paper's controller: completion, regression bounds, determinism.

Bounds are set from measurements on the reference machine (see README) with headroom:
a change that makes tracking clearly worse fails here.
"""

import json
import math

import numpy as np
import pytest

from offboard.controllers import make_controller
from offboard.flight.inprocess import fly_inprocess
from offboard.missions import load_mission
from simbridge.disturbances import make_disturbance
from simbridge.model.vehicle import load_vehicle


def fly(mission, controller="paper", disturbance="none", seed=0, vehicle="paper_quad", **kw):
    v = load_vehicle(vehicle)
    return fly_inprocess(
        load_mission(mission),
        make_controller(controller, v),
        v,
        make_disturbance(disturbance, v, seed),
        seed=seed,
        disturbance_name=disturbance,
        **kw,
    )


def test_step_mission_settles_like_table_2():
    r = fly("step", "paper_nopreview").report
    assert r["completed"]
    for axis in "xyz":
        s = r["step"][axis]
        # paper Table 2: 4.4 / 8.1 / 4.9 s, 1.7 / 4.0 / 2.2 %
        assert 3.0 < s["settling_time_s"] < 9.0, (axis, s)
        assert s["overshoot_pct"] < 5.0, (axis, s)


def test_step_with_preview_settles():
    r = fly("step").report
    assert r["completed"]
    for axis in "xyz":
        assert r["step"][axis]["settling_time_s"] < 5.0


@pytest.mark.parametrize("mission, bound_m", [("helix", 0.15), ("lissajous", 0.45)])
def test_trajectories_complete_within_bounds(mission, bound_m):
    fl = fly(mission, keep_records=True)
    r = fl.report
    assert r["completed"], r["abort_reason"]
    assert r["rmse_m"]["norm"] < bound_m
    c = make_controller("paper", load_vehicle("paper_quad"))
    for rec in fl.records:  # constraints (22)-(24) at every step of the flight
        assert np.all(rec.cmd.u >= c.u_lb - 1e-6) and np.all(rec.cmd.u <= c.u_ub + 1e-6)
    assert r["fallback_steps"] == 0
    assert r["control_rate_hz"] == 4.0


def test_wind_without_integral_action_leaves_an_offset():
    """The paper's MPC has no disturbance model: a 5 %-of-weight wind costs decimetres."""
    r = fly("helix", disturbance="wind").report
    assert r["completed"]
    assert 0.3 < r["rmse_m"]["norm"] < 1.5


def test_same_seed_same_report_other_seed_differs(helix15):
    # the helix's first 15 s (conftest.py; was all 42): in memory the seed is the only input
    # that can differ, and it acts from the first physics step on
    a = fly(helix15, disturbance="turbulence", seed=4).report
    b = fly(helix15, disturbance="turbulence", seed=4).report
    c = fly(helix15, disturbance="turbulence", seed=5).report
    assert a["completed"] and a["mission"] == "helix" and a["sim_time_s"] > 15.0
    for k in ("wall_time_s", "realtime_factor", "solve_time_ms"):
        a.pop(k), b.pop(k), c.pop(k)
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    assert a["rmse_m"] != c["rmse_m"]


def test_x_layout_vehicle_flies_the_helix():
    r = fly("helix", vehicle="iris_x").report
    assert r["completed"] and r["rmse_m"]["norm"] < 0.3


def test_report_has_the_schema_keys():
    r = fly("step").report
    for k in (
        "mission",
        "controller",
        "control",
        "transport",
        "disturbance",
        "seed",
        "completed",
        "sim_time_s",
        "wall_time_s",
        "realtime_factor",
        "rmse_m",
        "rmse_pct",
        "max_error_m",
        "step",
        "solve_time_ms",
        "control_rate_hz",
        "saturated_steps",
    ):
        assert k in r
    assert set(r["rmse_m"]) == {"x", "y", "z", "norm"} and set(r["rmse_pct"]) == {"x", "y", "z"}
    assert set(r["solve_time_ms"]) == {"median", "p99", "max"}
    assert r["transport"] == "inprocess" and r["control"] == "motors"
    assert all(set(r["step"][a]) == {"settling_time_s", "overshoot_pct"} for a in "xyz")
    # rmse_pct is 100 x RMSE / largest extent of the reference (1 m for the step mission)
    assert r["rmse_pct"]["x"] == pytest.approx(100 * r["rmse_m"]["x"] / 1.0, rel=1e-9)


def test_runs_faster_than_real_time():
    r = fly("helix").report
    assert r["realtime_factor"] > 5  # generous regression bound; tools/bench.py measures


def test_diverging_flight_is_reported_not_completed():
    v = load_vehicle("paper_quad")
    weak = v.with_changes(mass_kg=8 * v.mass_kg)  # heavier than its rotors can lift
    fl = fly_inprocess(
        load_mission("lissajous"),
        make_controller("paper", v),
        weak,
        make_disturbance("none", weak, 0),
    )
    assert not fl.report["completed"]
    assert "did not settle" in fl.report["abort_reason"]
    assert math.isfinite(fl.report["sim_time_s"])
