"""simbridge/spawn.py: a simbridge child on free loopback ports, its ready line, and its end."""

from __future__ import annotations

import socket
import sys

import pytest

from simbridge.spawn import SIGNING_ENV_VAR, SpawnError, child_env, free_udp_port, spawn


def test_spawn_waits_for_the_ready_line_and_stops_with_the_summary():
    with spawn(lockstep=True, vehicle="iris_x") as sim:
        assert sim.alive() and sim.ready_line.startswith("simbridge: ready: iris_x")
        assert f"-> 127.0.0.1:{sim.api_port}" in sim.ready_line
        assert sim.connect_url == f"udpin:127.0.0.1:{sim.api_port}"
        rc, rest = sim.stop()
    assert rc == 0 and "stopped at" in rest
    assert not sim.alive() and sim.stop() == (rc, rest)  # idempotent


def test_a_child_that_exits_raises_with_what_it_said():
    with pytest.raises(SpawnError) as e:
        spawn(vehicle="nonesuch")
    assert e.value.returncode == 2 and "unknown vehicle" in e.value.stderr
    assert "exited with code 2" in str(e.value) and "nonesuch" in str(e.value)


def test_a_silent_child_times_out_and_is_killed():
    with pytest.raises(SpawnError) as e:
        spawn(command=[sys.executable, "-c", "import time; time.sleep(60)"], ready_timeout_s=0.5)
    assert "no ready line within 0.5 s" in str(e.value) and e.value.returncode is not None


def test_free_udp_port_is_bindable():
    port = free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))


def test_the_signing_key_goes_through_the_environment_only_when_given():
    assert SIGNING_ENV_VAR not in child_env({SIGNING_ENV_VAR: "00" * 32})
    assert child_env({}, signing_key=bytes(32))[SIGNING_ENV_VAR] == "00" * 32
    assert "PYTHONPATH" not in child_env({}, pythonpath=False)
