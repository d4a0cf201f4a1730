"""The rates interface's estimate of the torque authority the vehicle shows
(``rates_interface.authority_time_constant_s``, ``ratemodel.AuthorityEstimate``,
docs/controllers.md "2026-12-25 (2)"): per body axis the scale of the rate loop's torque side
(authority and rotor drag, ``I_model / I_plant``), learnt from each period's rate prediction
error while its sensitivity changes. In vehicle time throughout (control periods)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from offboard.controllers import make_controller
from offboard.controllers.tracking.ratemodel import AuthorityEstimate, RateLoopModel
from offboard.flight.inprocess import fly_inprocess
from offboard.missions import load_mission
from simbridge.disturbances import make_disturbance
from simbridge.model.plant import PlantConfig
from simbridge.model.vehicle import load_vehicle

V = load_vehicle("paper_quad")
PERIOD = 0.01
FD = 0.05


def _synthetic(scale: float, periods: int, seed: int = 0) -> np.ndarray:
    """The estimate after ``periods`` control periods of a rate loop whose torque side is
    ``scale`` times the model's, under rate setpoints that change every 0.2 s (the model's
    one-period map on both sides, a constant external acceleration as the bias). The
    estimate's models are moved to it past a 2 % change, as the MPC does."""
    params = dict(V.airframe_params) | {"IMU_GYRO_RATEMAX": 1000.0}
    base = RateLoopModel.from_params(V, params, PERIOD)
    plant = base.scaled(np.full(3, scale))
    used = np.zeros(3)
    model, pert = base, base.scaled(np.full(3, np.exp(FD)))
    est = AuthorityEstimate(PERIOD, 5.0, 0.005)
    rng = np.random.default_rng(seed)
    w = np.zeros(3)
    g_ext = np.array([0.3, -0.2, 0.1])  # rad/s^2 of an unmodelled torque
    u = np.zeros(3)
    for k in range(periods):
        if k % 20 == 0:
            u = rng.uniform(-1.0, 1.0, 3)
        w1 = plant.advance(w, u, g_ext * scale)
        w_mod = model.advance(w, u, np.zeros(3))
        J = (pert.advance(w, u, np.zeros(3)) - w_mod) / FD
        est.update(w1 - w_mod, J, used)
        if np.abs(est.log_s - used).max() > 0.02:
            used = est.log_s.copy()
            model, pert = base.scaled(np.exp(used)), base.scaled(np.exp(used + FD))
        w = w1
    return est.scale


def test_estimate_finds_the_scale_of_a_synthetic_loop():
    """80 s of vehicle time: within 1 % of 1.25 and of 0.8 on every axis (measured 1.245 /
    1.244 / 1.250; at 20 s 1.13 / 1.13 / 1.22: on roll and pitch the loop settles within a
    period or two of each setpoint change, so few periods are excited), and 1.0 within
    0.5 % for the model itself."""
    s = _synthetic(1.25, 8000)
    assert np.all(np.abs(s - 1.25) < 0.0125), s
    s = _synthetic(0.8, 8000)
    assert np.all(np.abs(s - 0.8) < 0.008), s
    s0 = _synthetic(1.0, 8000)
    assert np.all(np.abs(s0 - 1.0) < 0.005), s0


def test_estimate_does_not_move_without_excitation():
    """A constant setpoint (a steady rotation held against the rotor drag): the sensitivity
    does not change, nothing separates the scale from the bias, the estimate stays at 1."""
    model = RateLoopModel.from_params(V, dict(V.airframe_params), PERIOD)
    plant = model.scaled(np.full(3, 1.25))
    pert = model.scaled(np.full(3, np.exp(FD)))
    est = AuthorityEstimate(PERIOD, 5.0, 0.005)
    w, u = np.zeros(3), np.array([0.5, -0.3, 0.2])
    for _ in range(300):  # the first 3 s settle the loop
        w = plant.advance(w, u, np.zeros(3))
    for _ in range(2000):
        w1 = plant.advance(w, u, np.zeros(3))
        w_mod = model.advance(w, u, np.zeros(3))
        J = (pert.advance(w, u, np.zeros(3)) - w_mod) / FD
        est.update(w1 - w_mod, J, np.zeros(3))
        w = w1
    assert np.all(np.abs(est.scale - 1.0) < 0.01), est.scale


def _fly(plant: PlantConfig | None, **rates):
    c = make_controller("tracking", V, "rates")
    if rates:
        cfg = replace(c.cfg, rates_interface=replace(c.cfg.rates_interface, **rates))
        c = type(c)(V, cfg, "rates")
    pv = V if plant is None else plant.apply(V)
    flight = fly_inprocess(load_mission("circle_fast"), c, pv, make_disturbance("none", pv, 0))
    return c, flight.report


@pytest.fixture(scope="module")
def flights():
    est = dict(authority_time_constant_s=5.0, authority_excitation_rad_s=0.005)
    inertia = PlantConfig(name="inertia", inertia_scale=(0.8, 0.8, 0.8))
    return {
        "off": _fly(None),
        "nominal": _fly(None, **est),
        "inertia": _fly(inertia, **est),
    }


def test_estimate_converges_to_the_plants_authority_in_flight(flights):
    """circle_fast (its 2.3 s ramp-in and 15 s circle) on a plant with the inertia -20 %
    (authority 1.25x): measured 1.194 / 1.189 / 1.184 at the end (the 5 s time constant, the
    gate open mostly in the ramp-in); on the nominal plant 1.005 / 1.018 / 1.002."""
    c, report = flights["inertia"]
    assert report["completed"]
    s = np.array(c.estimates()["torque_scale"])
    assert np.all((s > 1.14) & (s < 1.30)), s
    c0, report0 = flights["nominal"]
    s0 = np.array(c0.estimates()["torque_scale"])
    assert np.all(np.abs(s0 - 1.0) < 0.04), s0


def test_estimate_alone_does_not_change_the_flight(flights):
    """``authority_use: false`` (the default): the estimate is reported, the MPC's model
    stays the vehicle file's, so the flight is the one without the estimate to the bit."""
    _, off = flights["off"]
    _, on = flights["nominal"]
    assert on["rmse_m"] == off["rmse_m"]
    assert "torque_scale" not in flights["off"][0].estimates()
