"""Missions: analytic derivatives, vectorized sampling, config errors."""

import numpy as np
import pytest

from offboard.missions import load_mission, parse_mission
from simbridge.model.config import ConfigError, Reader, available


@pytest.mark.parametrize("name", ["helix", "lissajous"])
def test_analytic_derivatives_match_finite_differences(name):
    m = load_mission(name)
    h = 1e-4
    for t in np.linspace(0.5, m.duration_s - 0.5, 17):
        a, b = m.sample(t - h), m.sample(t + h)
        p = m.sample(t)
        assert np.allclose((b.pos - a.pos) / (2 * h), p.vel, atol=1e-6)
        assert np.allclose((b.vel - a.vel) / (2 * h), p.acc, atol=1e-6)
        assert np.allclose((b.acc - a.acc) / (2 * h), p.jerk, atol=1e-6)
        assert np.allclose((b.jerk - a.jerk) / (2 * h), p.snap, atol=1e-5)


@pytest.mark.parametrize("name", ["helix", "lissajous", "step"])
def test_vectorized_sampling_agrees(name):
    m = load_mission(name)
    ts = np.linspace(0, m.duration_s, 41)
    P, V = m.pos_vel(ts)
    for i, t in enumerate(ts):
        s = m.sample(float(t))
        assert np.allclose(P[i], s.pos) and np.allclose(V[i], s.vel)


def test_documented_sizes():
    h = load_mission("helix")
    assert np.allclose(h.start_ned_m, [2.0, 0.0, -1.0])
    assert np.allclose(h.sample(42.0).pos, [2.0, 0.0, -3.0], atol=1e-9)  # 2 turns, up 2 m
    assert np.allclose(h.sample(0.0).vel, 0.0) and np.allclose(h.sample(0.0).acc, 0.0)  # at rest
    speed = np.linalg.norm(h.sample(10.0).vel[:2])
    assert speed == pytest.approx(2 * np.pi * 2 / 20)
    assert h.extent_m() == pytest.approx(4.0, abs=1e-3)
    lj = load_mission("lissajous")
    assert np.allclose(lj.start_ned_m, [0.0, 0.0, -1.5])
    s = load_mission("step")
    assert [st.delta_m for st in s.steps] == [1.0, 1.0, -1.0]
    assert np.allclose(s.sample(50.0).pos, [1.0, 1.0, -2.0])


def test_all_shipped_missions_load():
    assert {"helix", "lissajous", "step"} <= set(available("missions"))
    for name in available("missions"):
        load_mission(name)


@pytest.mark.parametrize(
    "data, key",
    [
        ({"name": "a", "duration_s": 0, "trajectory": {"type": "steps"}}, "duration_s"),
        ({"name": "a", "duration_s": 5, "trajectory": {"type": "spiral"}}, "trajectory.type"),
        (
            {
                "name": "a",
                "duration_s": 5,
                "trajectory": {
                    "type": "harmonic",
                    "x": {"terms": [{"amplitude_m": "big", "frequency_hz": 1}]},
                },
            },
            "trajectory.x.terms[0].amplitude_m",
        ),
        (
            {
                "name": "a",
                "duration_s": 5,
                "trajectory": {
                    "type": "steps",
                    "start_ned_m": [0, 0, -1],
                    "steps": [{"time_s": 1, "axis": "w", "delta_m": 1}],
                },
            },
            "trajectory.steps[0].axis",
        ),
        (
            {
                "name": "a",
                "duration_s": 5,
                "trajectory": {"type": "steps", "start_ned_m": [0, 0, float("nan")], "steps": []},
            },
            "trajectory.start_ned_m[2]",
        ),
    ],
)
def test_bad_mission_names_the_key(data, key):
    with pytest.raises(ConfigError) as e:
        parse_mission(Reader(data, "bad.yaml"))
    assert e.value.key == key
    assert str(e.value).startswith(f"bad.yaml: {key}: ")
    assert "\n" not in str(e.value)


def test_config_error_survives_a_process_boundary():
    """Campaign workers and test worker processes raise it to their parent (pickled)."""
    import pickle

    from simbridge.model.config import ConfigError

    e = pickle.loads(pickle.dumps(ConfigError("m.yaml", "trajectory.type", "must be one of x")))
    assert str(e) == "m.yaml: trajectory.type: must be one of x" and e.key == "trajectory.type"
