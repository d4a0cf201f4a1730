"""The controller contract (offboard.controllers.base) and what every controller keeps to:
the Control enum, describe()/estimates(), configs as frozen records, the tracking MPC's
reference cache and the layering (controllers import nothing from the vehicle side)."""

import ast
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import pytest

from offboard.controllers import Control, Controller, controller_names, make_controller
from offboard.controllers.config import load_controller_config
from offboard.flight.plan import MinJerk
from offboard.missions import load_mission
from simbridge.model.config import ConfigError
from simbridge.physics import Plant

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("control", [Control.MOTORS, Control.RATES])  # position: px4pos only
@pytest.mark.parametrize("name", ["paper", "tracking", "euler"])
def test_every_controller_keeps_the_whole_contract(paper_quad, name, control):
    c = make_controller(name, paper_quad, control)
    assert isinstance(c, Controller)
    assert c.control is control
    d = c.describe()
    assert json.loads(json.dumps(d)) == d  # JSON as it is
    assert d["name"] == c.name and d["control"] == control.value and d["period_s"] == c.period_s
    assert set(d["limits"]) == {"rate_limit_rad_s", "thrust_min", "max_thrust_N"}
    c.set_max_thrust(30.0)
    assert c.describe()["limits"]["max_thrust_N"] == 30.0
    est = c.estimates()
    assert json.loads(json.dumps(est)) == est
    if name != "paper":
        adapt = {"drag_body_N_s_m", "rotor_drag_N_s_m", "motor_time_constant_s"}
        base = {"force_ned_N", "torque_frd_Nm", "thrust_gain"}
        # tracking ships the online adaptation (docs/adaptation.md section 5), euler does not
        assert set(est) == (base | adapt if c.adapt is not None else base)
        assert (c.adapt is not None) == (name == "tracking")
        assert d["limits"]["rate_limit_rad_s"] == c.rate_lim and d["horizon"] == 20


def test_control_enum_reads_as_its_string(paper_quad):
    assert json.dumps({"control": Control.RATES}) == '{"control": "rates"}'
    assert f"{Control.MOTORS}" == str(Control.MOTORS) == "motors" == Control.MOTORS
    assert f"{Control.RATES:>6}" == " rates"
    a = make_controller("tracking", paper_quad, "rates")
    b = make_controller("tracking", paper_quad, Control.RATES)
    assert a.control is b.control is Control.RATES
    with pytest.raises(
        ConfigError, match="--control: must be one of motors, rates, position, got 'thrust'"
    ):
        make_controller("tracking", paper_quad, "thrust")


def test_configs_are_frozen_records_and_errors_name_file_and_key(tmp_path):
    for n in controller_names():
        cfg = load_controller_config(n)
        with pytest.raises(dataclasses.FrozenInstanceError):
            cfg.name = "x"
    bad = tmp_path / "bad.yaml"
    text = (ROOT / "configs/controllers/tracking.yaml").read_text()
    bad.write_text(text.replace("input: 1.0 ", "input: 0.0 "))
    with pytest.raises(ConfigError, match=r"^bad\.yaml: weights\.input: must be > 0$"):
        load_controller_config(str(bad))
    # the rate-loop model comes from the vehicle's parameters: the old gain keys are refused
    bad.write_text(
        text.replace("rates_interface:\n", "rates_interface:\n  rate_p_per_s: [1, 1, 1]\n")
    )
    key = r"rates_interface\.rate_p_per_s"
    with pytest.raises(ConfigError, match=rf"^bad\.yaml: {key}: no longer configurable: .*MC_"):
        load_controller_config(str(bad))


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def test_controllers_import_nothing_from_the_vehicle_side():
    files = [
        *sorted((ROOT / "offboard/controllers").rglob("*.py")),
        ROOT / "offboard/model.py",
        ROOT / "offboard/flatness.py",
    ]
    for f in files:
        for mod in _imports(f):
            if mod.startswith("simbridge"):
                assert mod.split(".")[1] in ("model", "protocol"), (f.name, mod)


# ----------------------------------------------------------------- the reference cache
def _closed_loop(v, steps, refs, ctrls):
    """Fly each controller with its own reference provider ``refs[i](k)`` on the truth plant;
    returns the commands and the step times per controller (steps interleaved, so machine
    load hits all alike)."""
    plant = Plant(v)
    m = load_mission("helix")
    xs = [plant.hover_state(tuple(m.start_ned_m)) for _ in ctrls]
    cmds = [[] for _ in ctrls]
    times = [[] for _ in ctrls]
    for k in range(steps):
        for i, c in enumerate(ctrls):
            ref = refs[i](k)
            t0 = time.perf_counter()
            cmd = c.update(k * c.period_s, xs[i][:13].copy(), ref)
            times[i].append(time.perf_counter() - t0)
            cmds[i].append(cmd.omega_cmd_rad_s)
            for _ in range(10):
                xs[i] = plant.step(xs[i], cmd.omega_cmd_rad_s)
    return cmds, times


def test_a_fresh_but_equal_reference_every_step_is_the_same_reference(paper_quad):
    m = load_mission("helix")
    one = m.shifted(0.0)
    a, b, c = (make_controller("tracking", paper_quad) for _ in range(3))
    cmds, times = _closed_loop(
        paper_quad,
        300,
        [
            lambda k: one,
            lambda k: m.shifted(0.0),  # a new Shifted object each step, equal by content
            lambda k: dataclasses.replace(m).shifted(0.0),  # and a new, equal mission under it
        ],
        [a, b, c],
    )
    for other in cmds[1:]:
        assert all(np.array_equal(x, y) for x, y in zip(cmds[0], other))
    assert a.chunks_inline == b.chunks_inline == c.chunks_inline == 1  # 300 steps < one chunk
    med = [float(np.median(t)) for t in times]
    # a rebuild per step costs ~6x a step (measured 3.8 ms vs 0.6); equal refs cost ~nothing
    assert med[1] < 1.5 * med[0] and med[2] < 1.5 * med[0], med


def test_switching_references_never_keeps_the_old_target(paper_quad):
    """A reference freed after use leaves its id to the next object (CPython reuses it at
    once): keyed by id(), the cache kept the old target (seen: 279 rad/s commanded instead of
    225.7 after a hold -> helix switch). Each switch here must command as a controller that
    sees references that are never freed."""
    x = Plant(paper_quad).hover_state((0.0, 0.0, -1.0))[:13]
    c, keep = make_controller("tracking", paper_quad), make_controller("tracking", paper_quad)
    held = []
    for k in range(20):
        p = np.array([0.5 * (k % 2), 0.0, -1.0])
        ref = MinJerk(p, p, 1.0, 0.0)  # freed after its step: its id is reused
        held.append(MinJerk(p, p, 1.0, 0.0))
        a = c.update(0.01 * k, x, ref).omega_cmd_rad_s
        b = keep.update(0.01 * k, x, held[-1]).omega_cmd_rad_s
        assert np.array_equal(a, b), k
        del ref
    # and the commands really differ between the two targets (the test can fail)
    c2 = make_controller("tracking", paper_quad)
    p1 = np.array([0.5, 0.0, -1.0])
    far = c2.update(0.0, x, MinJerk(p1, p1, 1.0, 0.0)).omega_cmd_rad_s
    near = make_controller("tracking", paper_quad).update(0.0, x, held[0]).omega_cmd_rad_s
    assert np.max(np.abs(far - near)) > 1.0


def test_a_new_max_thrust_never_keeps_the_old_feedforward(paper_quad):
    """rates mode: the thrust feedforward is T / T_max; a late set_max_thrust must not fly
    with the figure the cached reference was computed with."""
    m = load_mission("helix")
    ref = m.shifted(0.0)
    x = Plant(paper_quad).hover_state(tuple(m.start_ned_m))[:13]
    late, fresh = (make_controller("tracking", paper_quad, "rates") for _ in range(2))
    late.prepare(ref, 0.0, 5.0)
    late.set_max_thrust(0.8 * paper_quad.max_thrust_N)
    fresh.set_max_thrust(0.8 * paper_quad.max_thrust_N)
    fresh.prepare(ref, 0.0, 5.0)
    a, b = late.update(0.0, x, ref), fresh.update(0.0, x, ref)
    assert a.thrust_norm == b.thrust_norm and np.array_equal(a.rates_frd_rad_s, b.rates_frd_rad_s)
