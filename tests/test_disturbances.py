"""Disturbances: magnitudes, statistics, seeding, no writes into the state."""

import numpy as np
import pytest

from simbridge.disturbances import Turbulence, make_disturbance
from simbridge.physics import State


def _series(d, n=20000, dt=1e-3):
    x = State.make(pos_ned_m=(0, 0, -1))
    x0 = x.copy()
    F = np.array([d.update(k * dt, x)[0] for k in range(n)])
    assert np.array_equal(x, x0), "a disturbance never writes into the vehicle state"
    return F


def test_none_is_zero(paper_quad):
    F = _series(make_disturbance("none", paper_quad, 0), 100)
    assert np.all(F == 0)


def test_wind_is_about_five_percent_of_weight(paper_quad):
    F = _series(make_disturbance("wind", paper_quad, 3), 10000)  # 10 s = two gust periods
    mean = np.linalg.norm(F.mean(axis=0))
    assert mean == pytest.approx(0.05 * paper_quad.weight_N, rel=0.02)
    peak = np.linalg.norm(F, axis=1).max()
    assert peak == pytest.approx(0.07 * paper_quad.weight_N, rel=0.02)
    az = np.degrees(np.arctan2(F.mean(axis=0)[1], F.mean(axis=0)[0]))
    assert 35 <= az <= 55
    assert np.all(F[:, 2] == 0)


def test_turbulence_statistics(paper_quad):
    d = make_disturbance("turbulence", paper_quad, 7)
    assert isinstance(d, Turbulence)
    F = _series(d, 200_000)  # 200 s, about 40 time constants in z
    kt = np.array(paper_quad.drag_translational_N_s_m)
    # mean force = k_t * mean wind; gust std = k_t * sigma (loose: coloured noise, finite run)
    assert F[:, 0].mean() == pytest.approx(kt[0] * 3.0, abs=kt[0] * 1.5 * 0.6)
    assert F[:, 2].std() == pytest.approx(kt[2] * 0.8, rel=0.25)
    # coloured: the z gust decorrelates with tau = L/V = 0.67 s, so 1 ms apart it is ~1
    z = F[:, 2] - F[:, 2].mean()
    r1 = np.corrcoef(z[:-1], z[1:])[0, 1]
    r_tau = np.corrcoef(z[:-667], z[667:])[0, 1]
    assert r1 > 0.99 and 0.2 < r_tau < 0.55


def test_same_seed_same_forces_other_seed_other(paper_quad):
    a = _series(make_disturbance("turbulence", paper_quad, 1), 3000)
    b = _series(make_disturbance("turbulence", paper_quad, 1), 3000)
    c = _series(make_disturbance("turbulence", paper_quad, 2), 3000)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
