"""The tracking MPC's model of the vehicle's PX4 rate loop (``rates_interface.loop_model:
px4``, docs/controllers.md "2026-12-25"): the client's replica of PX4's rate integrator, the
rotors' gyroscopic term, the allocator's motor range, against the flown vehicle (in-process,
nominal paper_quad, seed 0; vehicle time throughout)."""

from __future__ import annotations

import numpy as np
import pytest

from offboard.controllers import make_controller
from offboard.controllers.tracking.ratemodel import RateLoopModel
from offboard.flight.inprocess import fly_inprocess
from offboard.missions import load_mission
from simbridge.autopilot import control as autopilot
from simbridge.autopilot.allocation import Allocator
from simbridge.disturbances import make_disturbance
from simbridge.model.vehicle import load_vehicle

V = load_vehicle("paper_quad")


def _fly_recorded(mission: str, monkeypatch, **changes):
    """One rates flight of ``tracking`` (``changes`` on its rates_interface config), with per
    control step the true state, the command and the controller's integrator replica, and per
    vehicle tick the vehicle's own integrator."""
    c = make_controller("tracking", V, "rates")
    if changes:
        from dataclasses import replace

        cfg = replace(c.cfg, rates_interface=replace(c.cfg.rates_interface, **changes))
        c = type(c)(V, cfg, "rates")
    ticks: list[list[float]] = []
    update = autopilot.RateController.update_fast

    def recording(self, dt_s, sp, thrust, rates, landed=False):
        ticks.append(list(self._int))  # before the tick's update, as the torque uses it
        return update(self, dt_s, sp, thrust, rates, landed)

    monkeypatch.setattr(autopilot.RateController, "update_fast", recording)
    steps = []

    def on_step(t, x, ref, cmd):
        u = np.array([cmd.thrust_norm, *cmd.rates_frd_rad_s])
        steps.append((t, x[:13].copy(), u, c.rate_integrator.copy()))

    flight = fly_inprocess(
        load_mission(mission), c, V, make_disturbance("none", V, 0), on_step=on_step
    )
    per = int(round(c.period_s / 1e-3))
    vehicle_int = np.array(ticks[::per][: len(steps)])
    return c, flight.report, steps, vehicle_int


def _prediction_errors(c, steps):
    """Per mission period: the flown rates at its end minus the model's (from the rates at
    its start, the command, the replica at its start: what the observer compares)."""
    out = []
    for (t, x0, u, integ), (_, x1, _, _) in zip(steps, steps[1:]):
        if t < 0.0:
            continue
        w0, w1 = x0[10:13], x1[10:13]
        g = c._gyro_accel((0.5 * (w0 + w1))[None, :])[0]
        g = g + c.interval_accel(x0, x1, u, integ)[0]
        out.append(w1 - c.rate_model.advance(w0, u[1:4], g))
    return np.array(out)


def test_rates_model_follows_the_flown_vehicle_on_circle_fast(monkeypatch):
    """Measured: the model's one-period rate error rms 0.0004 / 0.0006 / 0.0012 rad/s (roll,
    pitch, yaw; ``loop_model: plain``: 0.029 / 0.032 / 0.034, the integrator's torque and
    the rotors' gyroscopic term unmodelled); the replica within 0.0007 of the vehicle's
    integrator (rms 0.039 on yaw); RMSE 0.10 mm (plain 1.46, geometric@rates 0.90)."""
    c, report, steps, vehicle_int = _fly_recorded("circle_fast", monkeypatch)
    assert report["completed"]
    err = _prediction_errors(c, steps)
    assert len(err) > 1000
    rms = np.sqrt((err**2).mean(axis=0))
    assert np.all(rms < 0.004), rms
    replica = np.array([s[3] for s in steps])
    assert np.sqrt((vehicle_int**2).mean(axis=0))[2] > 0.02  # the integrator does work here
    assert np.all(np.sqrt(((replica - vehicle_int) ** 2).mean(axis=0)) < 0.003)
    assert report["rmse_m"]["norm"] < 0.3e-3, report["rmse_m"]


def test_rates_helix_beats_the_geometric_figure():
    """helix@rates: measured 0.0013 mm (plain 0.022, geometric@rates 0.0108)."""
    c = make_controller("tracking", V, "rates")
    r = fly_inprocess(load_mission("helix"), c, V, make_disturbance("none", V, 0)).report
    assert r["completed"] and r["rmse_m"]["norm"] < 0.005e-3, r["rmse_m"]


def test_loop_in_rates_stays_within_its_measured_figure():
    """The loop's top (5-10 % thrust) needs more pitch torque than PX4's allocator gives
    there (MC_AIRMODE 0): measured 34.1 mm (plain 34.2; motors 0.38)."""
    c = make_controller("tracking", V, "rates")
    r = fly_inprocess(load_mission("loop"), c, V, make_disturbance("none", V, 0)).report
    assert r["completed"] and r["max_tilt_deg"] > 170 and r["rmse_m"]["norm"] < 0.038, r


def test_allocator_rows_make_the_model_hold_at_the_loops_top(monkeypatch):
    """With the allocator's motor range as QP rows the vehicle's allocator no longer cuts
    the demand: the pitch prediction error over the loop measured 0.019 rad/s rms (without
    the rows 1.26: the allocator gave a tenth of the torque asked at the top)."""
    c, report, steps, _ = _fly_recorded("loop", monkeypatch, allocator_rows=True)
    assert report["completed"]
    rms = np.sqrt((_prediction_errors(c, steps) ** 2).mean(axis=0))
    assert rms[1] < 0.05, rms


@pytest.mark.parametrize("seed", [0, 1])
def test_held_axes_are_where_the_allocator_cuts_the_torque(seed):
    """``RateLoopModel.held`` against PX4's allocator (simbridge's, MC_AIRMODE 0): an axis is
    held where the allocator leaves torque unallocated on it, with the sign of its demand."""
    rng = np.random.default_rng(seed)
    m = RateLoopModel.from_params(V, dict(V.airframe_params), 0.01)
    alloc = Allocator(V, 0)
    agree = held_seen = 0
    for _ in range(2000):
        thrust = rng.uniform(0.02, 0.95)
        w0 = rng.normal(size=3) * 2.0
        u = w0 + rng.normal(size=3) * np.array([0.6, 0.6, 1.5])
        integ = rng.normal(size=3) * 0.02
        held = m.held(thrust, u, w0, integ)
        tau = m.first_torque(u, w0, integ)
        alloc.allocate(thrust, *tau)
        un = np.array(alloc.unallocated)
        cut = np.abs(un) > 1e-6
        agree += int(np.array_equal(held != 0, cut))
        held_seen += int(cut.any())
        both = cut & (held != 0)
        assert np.all(held[both] == np.sign(tau[both]))
    # measured 1952 of 2000 (the misses: a yaw so large that its thrust cut leaves roll and
    # pitch short too); before the per-column test and the thrust cut: 1770
    assert held_seen > 200
    assert agree >= 0.95 * 2000
