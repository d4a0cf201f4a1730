"""The NMPC's offset-free steady target (``observer.steady_target``, issue 12 third round):
``NonlinearMPC.update`` applies the tracking MPC's target (``tracking/target.py``) through
``nmpc/steady.py``; before, ``full`` flew bit-identically to ``none``."""

from pathlib import Path

import numpy as np
import pytest

from offboard.controllers import make_controller
from offboard.controllers.nmpc.steady import steady_attitude_error
from offboard.controllers.tracking.target import attitude_target, steady_feedforward
from offboard.missions import load_mission
from simbridge.model.vehicle import load_vehicle
from simbridge.physics import Plant

V = load_vehicle("paper_quad")
CONFIG = Path(__file__).resolve().parents[1] / "configs" / "controllers" / "nmpc.yaml"


def _controller(tmp_path, steady: str, control: str = "motors"):
    text = CONFIG.read_text()
    text = text.replace("  steady_target: full\n", "")  # the shipped key, if set
    key = "  thrust_gain_excitation: 0.2\n"
    assert key in text
    p = tmp_path / f"nmpc_{steady}.yaml"
    p.write_text(text.replace(key, key + f"  steady_target: {steady}\n"))
    return make_controller(str(p), V, control)


def _first_command(c, d_force, d_torque=(0.0, 0.0, 0.0)):
    """One step from the reference's own state with the observer's estimates held."""
    m = load_mission("circle_fast")
    c.prepare(m, 0.0, 1.0)
    c._observe = lambda x: None  # the estimates given, not estimated
    c.observer.d_force = np.asarray(d_force, float)
    c.observer.d_torque = np.asarray(d_torque, float)
    fr = c._refs.lookup(m, 0).fr
    x = Plant(V, 1e-3).hover_state()[:13]
    x[0:3], x[3:6], x[6:10], x[10:13] = fr.pos[0], fr.vel[0], fr.q[0], fr.omega[0]
    return c.update(0.0, x, m), c


def test_feedforward_motors_cancels_the_axial_force_and_the_torque():
    c = make_controller("nmpc", V)
    R = np.repeat(np.eye(3)[None], 3, axis=0)  # level: the thrust axis is world z
    ff = np.full((3, 4), 0.25)
    f = np.array([0.3, -0.2, 1.5])
    tau = np.array([0.01, -0.02, 0.003])
    out, fa = steady_feedforward(R, f, tau, 0.8, ff, c.G_inv, c.T_max)
    assert np.allclose(fa, 1.5)
    # the motors' change makes thrust fa / gain and torque -tau
    assert np.allclose((out - ff) @ c.G.T, np.tile([1.5 / 0.8, *(-tau)], (3, 1)))
    assert np.array_equal(ff, np.full((3, 4), 0.25))  # not changed in place


def test_feedforward_rates_moves_the_thrust_fraction_only():
    R = np.repeat(np.eye(3)[None], 2, axis=0)
    ff = np.full((2, 4), 0.1)
    out, _ = steady_feedforward(R, np.array([0, 0, 2.0]), np.ones(3), 1.0, ff, None, 20.0)
    assert np.allclose(out[:, 0], 0.1 + 2.0 / 20.0) and np.array_equal(out[:, 1:], ff[:, 1:])


def test_attitude_error_is_taken_against_the_tilted_reference():
    R = np.repeat(np.eye(3)[None], 2, axis=0)
    f = np.array([0.4, -0.6, 3.0])  # the 3 N along the thrust axis tilts nothing
    err = np.arange(24.0).reshape(2, 12)
    T = np.array([10.0, 12.0])
    out = steady_attitude_error(R, f, T, 1.0, err)
    xt = attitude_target(R, np.tile([0.4, -0.6, 0.0], (2, 1)), T, 1.0)
    assert np.allclose(out[:, 6:9], err[:, 6:9] - xt)
    assert np.array_equal(np.delete(out, [6, 7, 8], 1), np.delete(err, [6, 7, 8], 1))
    assert xt[0, 0] == pytest.approx(0.06) and xt[0, 1] == pytest.approx(0.04)


@pytest.mark.parametrize("control", ["motors", "rates"])
def test_full_is_not_none_any_more_and_none_is_the_old_step(tmp_path, control):
    """The bug: ``full`` was ``none`` bit for bit. With a force down the thrust axis the
    model already asks for most of it (the force is in the NMPC's dynamics), but the input
    cost pulls towards the reference's feedforward; with the target the first thrust is the
    weight plus the force (motors: 8.37648 N for 8.3765, none 8.37698). ``none`` in a config
    copy is the step of the unedited config, bit for bit, while nmpc.yaml ships none."""
    f = (0.0, 0.0, 2.0)  # NED: 2 N down
    none, _ = _first_command(_controller(tmp_path, "none", control), f)
    full, _ = _first_command(_controller(tmp_path, "full", control), f)
    plain, _ = _first_command(make_controller("nmpc", V, control), f)
    if "steady_target: full" not in CONFIG.read_text():
        assert np.array_equal(plain.u, none.u)
    held = V.weight_N + 2.0
    assert not np.array_equal(full.u, none.u)
    assert abs(full.u[0] - held) < 0.25 * abs(none.u[0] - held), (full.u, none.u)


def test_full_tilts_against_a_force_across_the_thrust_axis(tmp_path):
    """A force across the thrust axis: the target's tilt changes the first command's torque
    (none asks for the tilt only through the position cost)."""
    f = (1.0, 0.0, 0.0)
    none, _ = _first_command(_controller(tmp_path, "none"), f)
    full, c = _first_command(_controller(tmp_path, "full"), f)
    thrust, _ = _first_command(_controller(tmp_path, "thrust"), f)
    assert c._guess is not None
    # no force along the (level) thrust axis: "thrust" is none, the tilt is full's alone
    assert np.allclose(thrust.u, none.u, atol=1e-9)
    assert abs(full.u[2] - none.u[2]) > 1e-4, (full.u, none.u)


def _rmse(controller: str, mission: str, plant: str) -> float:
    from tools import campaign

    r = campaign.run_one(mission, controller, "none", 0, "paper_quad", plant)
    assert r["completed"], r.get("abort_reason")
    return r["rmse_m"]["norm"]


def test_full_flies_the_helix_with_a_centre_of_mass_offset_better_and_is_not_shipped(tmp_path):
    """Flown as the campaign flies it (``run_one``): helix on com_offset, motors, none
    0.0734 -> full 0.0527 mm (the torque estimate into the motors' feedforward). nmpc.yaml
    ships none: full loses 1.17x on circle_fast there (docs/plants.md, third round)."""
    assert "steady_target" not in "".join(
        line for line in CONFIG.read_text().splitlines(True) if not line.lstrip().startswith("#")
    )
    full = tmp_path / "nmpc_full.yaml"
    _controller(tmp_path, "full")  # writes the copy
    none = _rmse("nmpc@motors", "helix", "com_offset")
    with_target = _rmse(f"{full}@motors", "helix", "com_offset")
    assert 0.065e-3 < none < 0.080e-3, none
    assert with_target < 0.8 * none, (with_target, none)
