"""The controllers' own models agree with the truth they were copied from.

``offboard.model.RigidBody`` is the tracking MPC's latency predictor; it copies the equations
of ``simbridge.physics.Plant`` (the source of truth) so that no controller runs the vehicle's
physics. The golden reports stay bit-identical only if the copy does the same arithmetic in
the same order: checked here to the last bit on random states.
"""

import math

import numpy as np
import pytest

from offboard.model import RigidBody
from simbridge.model import quat
from simbridge.model.vehicle import load_vehicle
from simbridge.physics import Plant


def _random_state(rng, ground: bool) -> np.ndarray:
    x = np.empty(13)
    x[0:3] = rng.normal(0.0, 2.0, 3)
    x[2] = rng.uniform(-1e-3, 1e-3) if ground else -abs(x[2]) - 0.5
    x[3:6] = rng.normal(0.0, 3.0, 3)
    x[6:10] = quat.normalize(rng.normal(size=4))
    x[10:13] = rng.normal(0.0, 4.0, 3)
    return x


@pytest.mark.parametrize("dt", [0.005, 1e-3])
def test_rigid_body_equals_the_truth_plant_to_the_last_bit(dt):
    v = load_vehicle("paper_quad")
    v = v.with_changes(rotor_inertia_kg_m2=2e-4)  # exercise the gyroscopic term too
    own = RigidBody(v, dt)
    truth = Plant(v.with_changes(motor_time_constant_s=0.0), dt)
    rng = np.random.default_rng(7)
    wmax = v.omega_max_rad_s
    for k in range(400):
        x = _random_state(rng, ground=k % 4 == 0)
        w = rng.uniform(-0.1 * wmax, 1.1 * wmax, 4)  # some outside the limits: clipped alike
        if k % 50 == 7:
            w[1] = math.nan  # a non-finite command idles that rotor in both
        f = rng.normal(0.0, 1.0, 3)
        tau = rng.normal(0.0, 0.05, 3)
        if k % 50 == 11:
            f[0] = math.inf  # a broken disturbance is dropped in both
        a = own.step(x, w, f, tau)
        b = truth.step(np.concatenate([x, np.zeros(4)]), w, f, tau)[:13]
        assert np.array_equal(a, b), (k, a - b)


def test_from_dcm_many_matches_the_scalar_conversion():
    rng = np.random.default_rng(3)
    qs = np.array([quat.normalize(rng.normal(size=4)) for _ in range(300)])
    qs[:4] = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]  # each pivot case
    R = np.array([quat.to_dcm(q) for q in qs])
    many = quat.from_dcm_many(R)
    assert np.allclose(np.linalg.norm(many, axis=1), 1.0, atol=1e-15)
    # the same rotation as q (q and -q are one attitude)
    assert np.allclose(np.abs(np.einsum("ni,ni->n", many, qs)), 1.0, atol=1e-12)
    for m, q in zip(many, qs):
        scalar = quat.from_dcm(quat.to_dcm(q))
        assert np.allclose(quat.canonical(m), scalar, atol=1e-12) or m[0] == 0
