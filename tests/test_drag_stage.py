"""The drag as a second, slow stage on the observer's force (``adaptation.drag_stage:
stage``, ``tracking/adapt.py`` ``DragStage``; docs/adaptation.md section 6)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from offboard.controllers import build_controller
from offboard.controllers.config import load_controller_config
from offboard.controllers.tracking.observer import DisturbanceObserver
from offboard.flight.inprocess import fly_inprocess, make_disturbance
from offboard.missions import load_mission
from simbridge.disturbances import Disturbance
from simbridge.model.plant import load_plant, plant_vehicle
from simbridge.model.vehicle import load_vehicle
from simbridge.physics import State

V = load_vehicle("paper_quad")


def _cfg(**kw):
    """The shipped tracking config with the adaptation's keys ``kw`` changed."""
    cfg = load_controller_config("tracking")
    return dataclasses.replace(cfg, adaptation=dataclasses.replace(cfg.adaptation, **kw))


# the candidate of docs/adaptation.md section 6 (not shipped: the default stays filter)
STAGE = dict(
    enabled=True,
    drag_stage="stage",
    drag_time_constant_s=5.0,
    drag_stage_highpass_s=5.0,
    drag_stage_symmetric=True,
    drag_stage_start_s=1.0,
    drag_stage_thrust_column=0.2,
    drag_use_min_N_s_m=0.05,
)


def _level(v, p=(0.0, 0.0, -1.0)) -> np.ndarray:
    return State.make(pos_ned_m=tuple(p), vel_ned_m_s=tuple(v))[:13]


def test_the_force_filter_is_the_one_without_adaptation():
    """With the drag stage the observer's force and thrust gain are, bit for bit, those of
    the observer without adaptation (the stage only reads them), while the stage's drag
    moves; the old in-filter drag (``filter``) changes the force filter."""
    off = load_controller_config("tracking")
    off = dataclasses.replace(off, adaptation=dataclasses.replace(off.adaptation, enabled=False))
    st, fi = _cfg(**STAGE), _cfg(enabled=True, drag_stage="filter")
    obs = [DisturbanceObserver(V, 0.01, c.observer, c.adaptation) for c in (off, st, fi)]
    x0 = _level((0.0, 0.0, 0.0))
    rng = np.random.default_rng(0)
    for k in range(600):
        t = (k + 1) * 0.01
        v = (1.5 * np.sin(0.8 * t), 1.5 * np.cos(0.8 * t) - 1.5, 0.0)
        x1 = _level(v, x0[0:3] + 0.01 * np.asarray(v))
        x1[3:6] += 1e-4 * rng.standard_normal(3)  # a measured velocity with a little noise
        T = V.weight_N * (1.0 + 0.05 * np.sin(2.0 * t))
        for o in obs:
            o.update(x0, x1, T, np.zeros(3))
        x0 = x1
    assert np.array_equal(obs[0].d_force, obs[1].d_force)
    assert obs[0].thrust_gain == obs[1].thrust_gain
    assert float(np.abs(obs[1].drag).max()) > 0.0
    assert not np.array_equal(obs[0].d_force, obs[2].d_force)


def test_the_drag_the_stage_holds_is_taken_out_of_the_observer_force():
    """``drag_split`` with the stage: the drag used along the horizon and, as the rest, minus
    the force of that drag the observer's low-pass holds, so that the stages' force is
    ``d - Hf theta + H_k theta`` (``d`` alone where theta is 0)."""
    c = _cfg(**STAGE)
    o = DisturbanceObserver(V, 0.01, c.observer, c.adaptation)
    f, _ = o.predictor_force()  # before the first interval: the force alone
    np.testing.assert_array_equal(f, o.d_force)
    x0 = _level((1.0, -0.5, 0.2))
    x1 = _level((1.0, -0.5, 0.2), x0[0:3] + 0.01 * x0[3:6])
    o.update(x0, x1, V.weight_N, np.zeros(3))
    used, rest = o.drag_split()
    np.testing.assert_array_equal(rest, np.zeros(3))
    o.drag = np.array([-0.1, -0.1, 0.0, 0.05])
    used, rest = o.drag_split()
    np.testing.assert_allclose(rest, -o._stage.Hf[:, 0:4] @ used, atol=1e-15)
    assert float(np.linalg.norm(rest)) > 0.0
    f, drag = o.predictor_force()
    np.testing.assert_allclose(f, o.d_force + rest, atol=1e-15)


def _circle(obs, seconds: float, r: float = 2.0, w: float = 0.75) -> list:
    """Level flight on a circle (exact states, hover thrust): the observer's residual is the
    centripetal force (across the velocity: no drag) plus the model's drag k_t v the states
    do not have (a drag of -k_t along the velocity). Returns the drag after each second."""

    def state(t):
        p = (r * np.cos(w * t), r * np.sin(w * t), -1.0)
        return _level((-r * w * np.sin(w * t), r * w * np.cos(w * t), 0.0), p)

    out, x0 = [], state(0.0)
    for k in range(int(round(seconds / 0.01))):
        x1 = state((k + 1) * 0.01)
        obs.update(x0, x1, V.weight_N, np.zeros(3))
        x0 = x1
        if (k + 1) % 100 == 0:
            out.append(obs.drag.copy())
    return out


def test_the_stage_learns_the_missing_drag_not_the_centripetal_force():
    """On the circle the stage's in-plane drag goes to the model's -k_t (the plant has no
    drag), closer with vehicle time, and nothing before ``drag_stage_start_s``; the force
    across the velocity (a mass error's centripetal force looks like it) fits no drag."""
    c = _cfg(**STAGE)
    o = DisturbanceObserver(V, 0.01, c.observer, c.adaptation)
    seen = _circle(o, 30.0)
    kt = float(V.drag_translational_N_s_m[0])
    assert np.array_equal(seen[0], np.zeros(4))  # 1 s: not started
    err = [abs(s[0] + s[3] - (-kt)) for s in seen]
    assert err[29] <= err[9] < err[2]
    assert err[29] < 0.1 * kt
    assert seen[29][0] == seen[29][1]
    assert abs(seen[29][2]) < 1e-6  # no vertical velocity: dk_z not excited
    # a drag per body axis fits the centripetal force with opposite x and y drags
    c = _cfg(**{**STAGE, "drag_stage_symmetric": False})
    o = DisturbanceObserver(V, 0.01, c.observer, c.adaptation)
    axes = np.array(_circle(o, 30.0))
    assert float(np.abs(axes[:, 0] - axes[:, 1]).max()) > 0.05
    assert abs(0.5 * (axes[-1, 0] + axes[-1, 1]) + kt) > 10.0 * err[29]


class _Push(Disturbance):
    """A constant force in hover: nothing is excited, nothing but the force may move."""

    name = "push"

    def update(self, t_s, x):
        return (0.3, -0.2, 0.1), (0.0, 0.0, 0.0)


def test_no_drift_in_hover(tmp_path: Path):
    """15 s of hover under a steady push: the stage's drag stays at 0 (its regressors' fast
    part is not excited, and a steady force is high-passed away), the push is in the force."""
    m = tmp_path / "hover.yaml"
    m.write_text(
        "name: hover\ndescription: hover\nduration_s: 15.0\nyaw_deg: 0\n"
        "trajectory:\n  type: steps\n  start_ned_m: [0.0, 0.0, -1.0]\n  steps: []\n"
    )
    c = build_controller(_cfg(**STAGE), V, "motors")
    fl = fly_inprocess(load_mission(str(m)), c, V, _Push(), seed=0)
    e = c.estimates()
    assert fl.report["completed"]
    assert float(np.abs(e["drag_body_N_s_m"]).max()) < 0.005
    assert abs(e["rotor_drag_N_s_m"]) < 0.005
    np.testing.assert_allclose(e["force_ned_N"], [0.3, -0.2, 0.1], atol=0.01)


def _helix(plant: str, cfg, control: str = "motors"):
    truth = plant_vehicle(load_plant(plant), "paper_quad")
    c = build_controller(cfg, V, control)
    seen = {}

    def hook(t, x, ref, cmd):
        for ts in (10.0, 20.0, 40.0):
            if ts not in seen and t >= ts:
                e = c.estimates()
                seen[ts] = np.array([*e["drag_body_N_s_m"], e["rotor_drag_N_s_m"]])

    fl = fly_inprocess(
        load_mission("helix"), c, truth, make_disturbance("none", truth, 0), on_step=hook
    )
    return fl.report, seen


# in-plane drag the model misses (dk_x + c, N s/m): nodrag lacks the model's k_t = 0.1;
# rotordrag adds d = 0.5 1/s x 0.65 kg at hover rotor speeds
@pytest.mark.parametrize("plant,truth", [("nodrag", -0.1), ("rotordrag", 0.325)])
def test_the_stage_learns_the_plant_drag_on_the_helix(plant, truth):
    """Helix, motors: the in-plane drag the stage learns approaches the plant's (in vehicle
    time: closer at 40 s than at 10 s, within 25 % at 40 s) and the tracking error below 0.85x
    that with the drag in the force filter (section 5's setting)."""
    r, seen = _helix(plant, _cfg(**STAGE))
    sec5 = dict(drag_stage="filter", drag_time_constant_s=10.0, drag_use_min_N_s_m=0.03)
    r0, _ = _helix(plant, _cfg(enabled=True, **sec5))
    assert r["completed"]
    inplane = {t: 0.5 * (s[0] + s[1]) + s[3] for t, s in seen.items()}
    assert abs(inplane[40.0] - truth) < abs(inplane[10.0] - truth)
    assert abs(inplane[40.0] - truth) < 0.25 * abs(truth)
    assert r["rmse_m"]["norm"] < 0.85 * r0["rmse_m"]["norm"]
