"""Faults (issue 7): a hung controller, a ground station that goes away, a vehicle restarted
under a running controller, an MPC whose solver fails. Real simbridge and offboard-mpc
processes on free loopback ports at a speed factor (timeouts are simulated time, so they are
asserted in simulated time, read from the vehicle's own stamps on the GCS link); the solver
faults in process. A short soak (tools/soak.py) checks memory and solve time stay flat."""

from __future__ import annotations

import json
import os
import re
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from offboard.controllers import make_controller
from offboard.controllers.faults import INJECT_ENV
from offboard.flight.inprocess import fly_inprocess
from offboard.missions import load_mission
from simbridge.disturbances import make_disturbance
from simbridge.spawn import spawn
from simbridge_helpers import free_port

ROOT = Path(__file__).resolve().parent.parent
SPEED = "4"


def _env(**extra) -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), **extra)


_free_port = free_port  # tests/simbridge_helpers.py


def _mode(m) -> tuple[int, int] | None:
    if m.get_type() != "HEARTBEAT":
        return None
    return (m.custom_mode >> 16) & 0xFF, (m.custom_mode >> 24) & 0xFF


OFFBOARD, HOLD, RTL, LAND = (6, 0), (4, 3), (4, 5), (4, 6)


class Vehicle:
    """A simbridge process (fixed local ports, so that a second one can take its place) whose
    GCS link we watch; ``t`` is the vehicle's clock from the last ATTITUDE (50 Hz). At the
    speed factor, or in lockstep where what a test asserts needs no vehicle clock running on
    its own (its time then moves with the client's setpoints: no failsafe timeout can fire)."""

    def __init__(
        self,
        *args: str,
        gcs_local: int | None = None,
        api_local: int | None = None,
        gcs=None,
        api_port: int | None = None,
        lockstep: bool = False,
    ):
        self.gcs = gcs or mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=255, source_component=190
        )
        self.api_port = api_port or _free_port()
        self.gcs_local, self.api_local = gcs_local or _free_port(), api_local or _free_port()
        self.sim = spawn(
            *args,
            gcs_port=self.gcs.port.getsockname()[1],
            api_port=self.api_port,
            gcs_local_port=self.gcs_local,
            api_local_port=self.api_local,
            lockstep=lockstep,
            speed_factor=None if lockstep else float(SPEED),
            cwd=ROOT,
        )
        self.proc = self.sim.proc
        self.texts: list[str] = []
        self.t: float | None = None
        self.wait(lambda m: m.get_type() == "HEARTBEAT", 5, "a HEARTBEAT")
        self.gcs.mav.heartbeat_send(6, 8, 0, 0, 4)  # we are a ground station: full streams

    def wait(self, cond, timeout: float, what: str):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.gcs.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
            elif m.get_type() == "ATTITUDE":
                self.t = m.time_boot_ms / 1e3
            if cond(m):
                return m
        raise AssertionError(f"timed out waiting for {what}; texts {self.texts}")

    def next_t(self) -> float:
        """The vehicle time of the next ATTITUDE after everything already queued."""
        while self.gcs.recv_match(blocking=False) is not None:
            pass
        return self.wait(lambda m: m.get_type() == "ATTITUDE", 2, "ATTITUDE").time_boot_ms / 1e3

    def set_int_param(self, name: str, value: int) -> None:
        f = struct.unpack("<f", struct.pack("<i", value))[0]  # PX4: INT32 bytewise in the float
        self.gcs.mav.param_set_send(1, 1, name.encode(), f, M.MAV_PARAM_TYPE_INT32)
        pv = self.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 3, name)
        assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == value

    def kill(self) -> None:
        self.sim.kill()

    def stop(self) -> tuple[int, str]:
        return self.sim.stop()


def _client(api_port: int, *args: str, env=None) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "offboard",
            "--connect",
            f"udpin:127.0.0.1:{api_port}",
            "--quiet",
            *args,
        ],
        cwd=ROOT,
        env=env or _env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _until_mode(veh: Vehicle, mode: tuple[int, int], timeout: float) -> float:
    """Wait for a HEARTBEAT in ``mode``; returns the vehicle time of the last ATTITUDE before it
    (HEARTBEAT at 1 Hz as PX4, ATTITUDE every 20 ms)."""
    veh.wait(lambda m: _mode(m) == mode, timeout, f"mode {mode}")
    return veh.t


# ------------------------------------------------------------------ 1. controller hung
@pytest.mark.parametrize(
    "action, param",
    [(RTL, None), (LAND, ("COM_OBL_RC_ACT", 4)), (LAND, ("NAV_RCL_ACT", 3))],
    ids=["default-return", "obl-rc-act-land", "nav-rcl-act-land"],
)
def test_hung_controller_hold_then_failsafe_action_then_client_stops(action, param):
    """PX4 >= 1.14: offboard loss (COM_OF_LOSS_T after the last setpoint, offboardCheck.cpp)
    is a mode fallback applied at once (failsafe.cpp ``checkModeFallback`` with
    COM_OBL_RC_ACT; no Hold of COM_FAIL_ACT_T first); the new mode shows in the next 1 Hz
    HEARTBEAT (streams/HEARTBEAT.hpp), so within 1 s of the STATUSTEXT that announces it."""
    veh = Vehicle()
    c = None
    try:
        if (
            param is not None
        ):  # COM_OBL_RC_ACT 4 = Land; or its RC-less fallback NAV_RCL_ACT 3 = Land
            veh.set_int_param(*param)
        c = _client(veh.api_port, "--mission", "helix", "--controller", "paper")
        veh.wait(lambda m: _mode(m) == OFFBOARD and m.base_mode & 128, 60, "armed OFFBOARD")
        veh.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -0.8, 30, "the climb")
        # the last setpoint's vehicle time lies between a state read just before the stop and
        # one read after it (the vehicle's own clock on both sides: a loaded machine delays
        # this process's reads, not the vehicle's stamps)
        t_before = veh.next_t()
        c.send_signal(signal.SIGSTOP)  # the process lives, its loop does not: no more setpoints
        t_stop = veh.next_t()
        modes = []

        def failsafe_text(m):
            if m.get_type() == "HEARTBEAT":
                modes.append(_mode(m))
            return m.get_type() == "STATUSTEXT" and m.text.startswith(
                "Failsafe activated: offboard lost"
            )

        veh.wait(failsafe_text, 5, "the failsafe STATUSTEXT")
        t_fs = veh.t
        # COM_OF_LOSS_T = 1 s after the last setpoint, which came after t_before (minus one
        # 20 ms ATTITUDE period) and at most one setpoint period (10 ms) before t_stop (the
        # vehicle reads all that is queued: simbridge/udp.py MAX_DRAIN); the first ATTITUDE
        # after the stop is at most 20 ms + the GCS path late
        assert t_fs - t_before >= 0.9 and t_fs - t_stop <= 1.03, (t_before, t_stop, t_fs)
        assert set(modes) <= {OFFBOARD}, modes
        # the action at once (defaults: COM_OBL_RC_ACT 0 Position -> no RC -> NAV_RCL_ACT 2,
        # Return); its HEARTBEAT is the next of the 1 Hz stream
        t_act = _until_mode(veh, action, 3)
        assert t_act - t_fs <= 1.05, (t_fs, t_act)
        hb = veh.wait(lambda m: m.get_type() == "HEARTBEAT", 2, "HEARTBEAT")
        assert hb.system_status == M.MAV_STATE_CRITICAL and hb.base_mode & 128
        assert _mode(hb) == action
        c.send_signal(signal.SIGCONT)
        out, err = c.communicate(timeout=30)
        # it reads its backlog (one batch per wake-up) and names the mode of the newest HEARTBEAT
        # in it: the failsafe's Hold or its action
        name = "AUTO_RTL" if action == RTL else "AUTO_LAND"
        assert c.returncode == 3, err
        # (the action is at once, so a Land from ~1 m may already be over: its last text then)
        assert re.search(
            rf"left OFFBOARD \(now {name}, armed True\) \((Failsafe|Landing detected)", err
        ), err
        # the woken client never took the vehicle back: still in the failsafe action, for 2 s
        # of vehicle time from now (next_t: after the backlog the GCS link queued while we
        # waited for the client; a loaded machine may have dropped part of it)
        t_end = veh.next_t() + 2.0
        seen = []
        veh.wait(
            lambda m: (
                (seen.append(_mode(m)) if m.get_type() == "HEARTBEAT" else None)
                or (veh.t is not None and veh.t > t_end)
            ),
            10,
            "2 s more",
        )
        assert seen and set(seen) == {action}, seen
    finally:
        if c is not None and c.poll() is None:
            c.send_signal(signal.SIGCONT)
            c.kill()
            c.wait()
        rc, err = veh.stop()
        veh.gcs.close()
    assert rc == 0, err


# ------------------------------------------------------------------ 2. GCS gone
def test_gcs_gone_mid_flight_offboard_flight_continues(hover_mission):
    """In lockstep: the claim is that losing the GCS changes nothing for the offboard flight,
    which needs no clock of its own; at a speed factor a loaded machine made the client late
    and the RMSE bound failed (0.11 m) for a reason that is not the GCS (CI, make test-loaded).
    """
    veh = Vehicle(lockstep=True)
    gport = veh.gcs.port.getsockname()[1]
    try:
        c = _client(
            veh.api_port,
            "--mission",
            hover_mission,
            "--controller",
            "tracking",
            "--report-json",
            "-",
        )
        veh.wait(lambda m: _mode(m) == OFFBOARD and m.base_mode & 128, 30, "armed OFFBOARD")
        veh.gcs.close()  # the GCS stops talking and its port is gone (ICMP port unreachable)
        out, err = c.communicate(timeout=60)
        # simbridge, as PX4 without NAV_DLL_ACT, has no GCS-loss failsafe: the mission completes
        assert c.returncode == 0, err
        r = json.loads(out)
        assert r["completed"] and r["vehicle_landed_disarmed"] and not r["abort_reason"], r
        assert r["rmse_m"]["norm"] < 0.02 and r["fallback_steps"] == 0, r
        assert veh.proc.poll() is None  # sending into a closed port did not kill the vehicle
        # a GCS back on the same port is served again: landed (the client ended in Land), disarmed
        veh.gcs = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{gport}", source_system=255, source_component=190
        )
        hb = veh.wait(lambda m: m.get_type() == "HEARTBEAT", 5, "HEARTBEAT after the GCS came back")
        assert (
            _mode(hb) == LAND and not hb.base_mode & 128 and hb.system_status == M.MAV_STATE_STANDBY
        )
    finally:
        rc, err = veh.stop()
        veh.gcs.close()
    assert rc == 0, err


# ------------------------------------------------------------------ 3. vehicle restarted
def test_vehicle_restarted_under_the_controller_client_stops_without_commanding():
    veh = Vehicle()
    c = None
    veh2 = None
    try:
        c = _client(
            veh.api_port, "--mission", "helix", "--controller", "paper", "--report-json", "-"
        )
        veh.wait(lambda m: _mode(m) == OFFBOARD and m.base_mode & 128, 30, "armed OFFBOARD")
        veh.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -0.8, 30, "the climb")
        t_old = veh.t
        veh.kill()  # the vehicle dies mid-flight ...
        # ... and a new one boots on the same ports (clock from 0, disarmed, Hold)
        veh2 = Vehicle(
            gcs_local=veh.gcs_local, api_local=veh.api_local, gcs=veh.gcs, api_port=veh.api_port
        )
        seen = set()  # (mode, armed) of every HEARTBEAT of the new vehicle while the client lives
        end = time.monotonic() + 30
        while c.poll() is None and time.monotonic() < end:
            m = veh2.gcs.recv_match(blocking=True, timeout=0.1)
            if m is not None and m.get_type() == "HEARTBEAT":
                seen.add((_mode(m), bool(m.base_mode & 128)))
            elif m is not None and m.get_type() == "ATTITUDE":
                veh2.t = m.time_boot_ms / 1e3
        out, err = c.communicate(timeout=5)
        t_exit = veh2.t
        assert (
            c.returncode == 3 and "vehicle rebooted" in err and "not commanding the new boot" in err
        ), err
        assert t_exit < t_old, (
            t_old,
            t_exit,
        )  # noticed at the new boot, not when its clock caught up
        r = json.loads(out)
        assert r["link"]["vehicle_reboots"] == 1 and not r["completed"], r["link"]
        # the new vehicle was never armed nor put in OFFBOARD by the old controller
        assert seen <= {(HOLD, False)}, seen
        hb = veh2.wait(lambda m: m.get_type() == "HEARTBEAT", 10, "a heartbeat of the new vehicle")
        assert (_mode(hb), bool(hb.base_mode & 128)) == (HOLD, False)
        print(f"t_old {t_old:.2f} s, new vehicle at {t_exit:.2f} s when the client exited")
    finally:
        if c is not None and c.poll() is None:
            c.kill()
            c.wait()
        if veh2 is not None:
            rc, err = veh2.stop()
            assert rc == 0, err
        veh.gcs.close()


# ------------------------------------------------------------------ 4. solver failure
def _fly_tracking(mission: str, monkeypatch, inject: str):
    from simbridge.model.vehicle import load_vehicle

    v = load_vehicle("paper_quad")
    monkeypatch.setenv(INJECT_ENV, inject)
    ctrl = make_controller("tracking", v, "rates")
    statuses: list[str] = []
    r = fly_inprocess(
        load_mission(mission),
        ctrl,
        v,
        make_disturbance("turbulence", v, 3),
        seed=3,
        disturbance_name="turbulence",
        on_step=lambda t, x, rp, cmd: statuses.append(cmd.status),
    ).report
    return r, statuses, ctrl


def test_solver_failures_fall_back_and_say_so(helix15, monkeypatch):
    mission = helix15  # conftest.py: the helix's first 15 s
    clean, st0, _ = _fly_tracking(mission, monkeypatch, "")
    assert clean["completed"] and clean["fallback_steps"] == 0 and set(st0) == {"ok"}
    n = len(st0)

    # 5 % of the steps at random
    r, st, ctrl = _fly_tracking(mission, monkeypatch, "fraction=0.05,seed=1")
    bad = [i for i, s in enumerate(st) if s != "ok"]
    assert r["completed"] and r["fallback_steps"] == len(bad) == ctrl.qp.injected
    assert 0.035 * n < len(bad) < 0.065 * n, (len(bad), n)
    assert {st[i] for i in bad} == {"osqp: injected failure"}
    assert r["rmse_m"]["norm"] <= 1.05 * clean["rmse_m"]["norm"], (
        r["rmse_m"],
        clean["rmse_m"],
    )  # measured +0.7 %

    # a burst of 10 steps (0.1 s open loop on the feedforward)
    r, st, _ = _fly_tracking(mission, monkeypatch, "burst=800+10")
    bad = [i for i, s in enumerate(st) if s != "ok"]
    assert r["fallback_steps"] == 10 and bad == list(range(800, 810))
    assert r["completed"] and r["rmse_m"]["norm"] <= 1.05 * clean["rmse_m"]["norm"]

    # a burst of 50 steps (0.5 s open loop in turbulence): the hook really bites, the error
    # grows while it lasts (measured 5.8 -> 16 mm max) and the MPC brings it back
    # (RMSE 2.9 -> 3.7 mm; with the steady target (observer.steady_target) 2.13 -> 3.24 mm:
    # the clean flight gained more than the burst costs, hence 1.6x)
    r, st, _ = _fly_tracking(mission, monkeypatch, "burst=800+50")
    assert r["fallback_steps"] == 50 and r["completed"]
    assert r["max_error_m"] > 2.0 * clean["max_error_m"], (r["max_error_m"], clean["max_error_m"])
    assert r["max_error_m"] < 0.03 and r["rmse_m"]["norm"] < 1.6 * clean["rmse_m"]["norm"], r[
        "rmse_m"
    ]


def test_injection_is_off_by_default_and_bad_values_are_refused(monkeypatch):
    from offboard.controllers.faults import (
        FailingSolver,
        FailureSchedule,
        Injection,
        parse_injection,
        with_environment,
    )
    from simbridge.model.vehicle import load_vehicle

    monkeypatch.delenv(INJECT_ENV, raising=False)
    ctrl = make_controller("tracking", load_vehicle("paper_quad"), "rates")
    off_cfg = Injection(fraction=0.0, seed=0, burst_start_step=-1, burst_steps=0)
    assert ctrl.cfg.inject_failure == off_cfg
    assert not isinstance(ctrl.qp, FailingSolver)  # off: the solver is not even wrapped
    off = FailureSchedule(Injection())
    assert not any(off.hit() for _ in range(1000))
    assert parse_injection("fraction=0.1,burst=5+3") == {
        "fraction": 0.1,
        "burst_start_step": 5,
        "burst_steps": 3,
    }
    for bad in ("fraction=2", "burst=5", "nope=1"):
        with pytest.raises(ValueError, match=INJECT_ENV):
            parse_injection(bad)
    # the environment wins over the config, key by key
    base = Injection(fraction=0.2, seed=4)
    assert with_environment(base, {INJECT_ENV: "burst=7+2"}) == Injection(0.2, 4, 7, 2)
    assert with_environment(base, {}) is base


def test_injection_from_the_config_and_the_schedule(tmp_path, monkeypatch):
    """``inject_failure`` in the YAML switches it on as the variable does; a burst hits
    exactly its solves, counted from reset()."""
    from offboard.controllers.faults import FailingSolver, FailureSchedule, Injection
    from simbridge.model.vehicle import load_vehicle

    monkeypatch.delenv(INJECT_ENV, raising=False)
    cfg = tmp_path / "faulty.yaml"
    cfg.write_text(
        (ROOT / "configs/controllers/tracking.yaml").read_text()
        + "inject_failure: {burst_start_step: 3, burst_steps: 2}\n"
    )
    ctrl = make_controller(str(cfg), load_vehicle("paper_quad"), "rates")
    assert isinstance(ctrl.qp, FailingSolver)
    s = FailureSchedule(Injection(burst_start_step=3, burst_steps=2))
    assert [s.hit() for _ in range(7)] == [False, False, False, True, True, False, False]
    s.reset()
    assert [s.hit() for _ in range(5)] == [False, False, False, True, True] and s.injected == 2
    r = FailureSchedule(Injection(fraction=0.5, seed=9))
    first = [r.hit() for _ in range(50)]
    r.reset()
    assert [r.hit() for _ in range(50)] == first and 10 < sum(first) < 40  # seeded, repeatable


# ------------------------------------------------------------------ soak (short)
def test_short_soak_memory_and_solve_time_stay_flat():
    """tools/soak.py for 2.5 min of vehicle time (3 helix flights in lockstep, one simbridge,
    one client process). The hour-long run is in the README; here generous bounds."""
    p = subprocess.run(
        [sys.executable, "-m", "tools.soak", "--sim-minutes", "2.5", "--json", "-"],
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        # 37 s on 2 idle cores; the bounds below are relative, so a loaded machine (make
        # test-loaded, pytest -n 2) only needs the time: under pytest-timeout's 300 s
        timeout=270,
    )
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    flights = r["flights"][1:]
    assert len(flights) == 3 and r["sim_s"] >= 150.0, r["sim_s"]
    assert all(f["exit_code"] == 0 and f["completed"] and f["landed_disarmed"] for f in flights), (
        flights
    )
    for f in flights:  # one flight, its figures, when one fails
        figs = {k: f[k] for k in ("flight", "rmse_mm", "fallback_steps", "lost", "stale")}
        assert f["rmse_mm"] < 1.0 and f["fallback_steps"] == 0 and f["lost"] == 0, figs
    # lockstep between the flights too (tools.soak.to_hold): the same on any machine load
    assert flights[0]["vehicle_clock_s"] == 55.0 and flights[1]["vehicle_clock_s"] == 109.0
    assert r["simbridge_exit"] == 0 and "rejections: none" in r["simbridge_summary"], r[
        "simbridge_summary"
    ]
    sim, cli = r["rss_sim_mb"], r["rss_client_mb"]
    assert sim["end"] - sim["after_first"] < 5.0, sim  # measured +0.1 MB
    assert cli["end"] - cli["after_first"] < 25.0, cli  # measured +1.0 MB (flight 2), then flat
    # the RSS is read after tools.soak.settle() (gc, then glibc's malloc_trim): without it the
    # allocator's heap moved the RSS by up to 35 MB from flight to flight either way (91 -> 79
    # -> 80, 108 -> 93 -> 111, 89 -> 124 MB); with it 76.7 -> 77.7 -> 77.7. A leak shows as
    # growth over the flights, so the last flight against the highest before it
    peak = max(cli["after_first"], *(f["rss_client_mb"] for f in flights[:-1]))
    assert flights[-1]["rss_client_mb"] - peak < 12.0, cli
    sv = r["solve_median_ms"]
    assert sv["last"] < 1.5 * sv["first"] + 0.2, sv
    tw = r["tick_wall_median_ms"]
    assert tw["last"] < 1.5 * tw["first"] + 0.5, tw
