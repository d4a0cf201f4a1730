"""offboard-mpc over MAVLink: real processes, real loopback UDP (simbridge in lockstep or
at a speed factor). Compared against the in-process runner on the same mission."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from offboard.controllers import make_controller
from offboard.flight.inprocess import fly_inprocess
from offboard.missions import load_mission
from simbridge.disturbances import make_disturbance
from simbridge.model.vehicle import load_vehicle
from simbridge.spawn import spawn
from simbridge_helpers import free_port
from tools import golden

ROOT = Path(__file__).resolve().parent.parent
WALL_FIELDS = ("wall_time_s", "realtime_factor", "solve_time_ms", "log_csv", "log_tlog")


def _env(**extra):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.update(extra)
    return env


def client(*args, timeout=180, env=None, **kw):
    return subprocess.run(
        [sys.executable, "-m", "offboard", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env or _env(),
        **kw,
    )


def mav_report(tmp_path, *args):
    out = tmp_path / f"r-{uuid.uuid4().hex[:8]}.json"
    p = client("--sim", "embedded", "--quiet", "--report-json", str(out), *args)
    assert out.exists(), p.stderr
    return json.loads(out.read_text()), p


def _helix_client(url: str) -> subprocess.Popen:
    """offboard-mpc flying the helix with the paper's controller to the vehicle at ``url``."""
    return subprocess.Popen(
        [sys.executable, "-m", "offboard", "--connect", url]
        + ["--mission", "helix", "--controller", "paper", "--quiet"],
        cwd=ROOT,
        env=_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def inproc_report(mission, controller, control, disturbance="none", seed=0):
    v = load_vehicle("paper_quad")
    return fly_inprocess(
        load_mission(mission),
        make_controller(controller, v, control),
        v,
        make_disturbance(disturbance, v, seed),
        seed=seed,
        disturbance_name=disturbance,
    ).report


@pytest.mark.parametrize(
    "mission, controller, control",
    [
        ("step", "paper", "motors"),
        ("helix", "paper", "rates"),
        ("lissajous", "tracking", "motors"),
        ("helix", "tracking", "rates"),
        # every mission in both control modes
        ("step", "tracking", "rates"),
        ("helix", "tracking", "motors"),
        ("lissajous", "tracking", "rates"),
    ],
)
def test_flies_over_mavlink_as_well_as_in_process(mission, controller, control):
    # the MAVLink flight is the golden report (flown over UDP against an embedded lockstep
    # simbridge): tests/test_golden.py flies it again in this same run and requires it
    # bit-identical (in memory: the same flight sequence, vehicle core and MAVLink bytes,
    # byte for byte the UDP flight's report), so it is not flown a second time here
    r = golden.load((mission, controller, control))
    assert r["exit_code"] == 0
    assert r["completed"] and r["transport"] == "mavlink" and r["control"] == control
    assert r["vehicle_landed_disarmed"] is True
    assert (
        r["link"]["lockstep"] is True
        and r["link"]["messages_lost"] == 0
        and r["link"]["bad_frames"] == 0
    )
    # issue 11: never zero thrust in the air; PX4 >= 1.14's order; the NAV_LAND exit
    assert r["link"]["unsafe_setpoints"] == 0
    assert (r["link"]["arm_order"], r["link"]["exit"]) == ("offboard, arm", "land")
    ref = inproc_report(mission, controller, control)
    # as good as in-process: RMSE norm within 10 % (or 0.5 mm); per axis within 10 % or 1 cm
    # (the vehicle's rate loop runs at 500 Hz in simbridge, at 1 kHz in the in-process runner)
    assert abs(r["rmse_m"]["norm"] - ref["rmse_m"]["norm"]) <= max(
        0.1 * ref["rmse_m"]["norm"], 5e-4
    ), (r, ref)
    for a in "xyz":
        assert abs(r["rmse_m"][a] - ref["rmse_m"][a]) <= max(0.1 * ref["rmse_m"][a], 0.01), (
            a,
            r["rmse_m"],
            ref["rmse_m"],
        )
    if mission == "step":
        for a in "xyz":
            assert r["step"][a]["settling_time_s"] < 5.0


def _deterministic(r: dict) -> str:
    r = json.loads(json.dumps(r))
    for k in WALL_FIELDS:
        r.pop(k, None)
    # wall-clock keepalives and param-read retries; the loop's wall-clock jitter
    for k in ("messages_received", "messages_sent", "loop_jitter_p99_ms", "loop_period_median_ms"):
        r["link"].pop(k)
    return json.dumps(r, sort_keys=True)


def test_two_lockstep_runs_give_identical_reports(tmp_path, helix15):
    """Seeded turbulence over UDP in lockstep: two runs, one report, to the tick. What could
    differ is the order of messages and the seeded wind, from the first tick on, so 15 s of
    the helix show it as the whole helix did (the race that once cost a tick is the 20-run
    test's; tests/golden/ holds every whole mission run to run)."""
    args = (
        "--mission",
        helix15,
        "--controller",
        "paper",
        "--disturbance",
        "turbulence",
        "--seed",
        "3",
    )
    a, pa = mav_report(tmp_path, *args)
    b, pb = mav_report(tmp_path, *args)
    assert pa.returncode == 0 and pb.returncode == 0
    assert _deterministic(a) == _deterministic(b), (a["link"], b["link"])  # ticks included
    assert a["disturbance"] == "turbulence" and a["rmse_m"]["norm"] > 0.1  # the wind really blew


def test_lockstep_over_udp_20_of_20_runs_are_identical(tmp_path, hover_mission):
    """The race once cost a tick in about 1 run in 4 (see offboard.flight.sequence, SYNC):
    20 short flights, 2 at a time, all equal to the tick."""
    from concurrent.futures import ThreadPoolExecutor

    args = (
        "--mission",
        hover_mission,
        "--controller",
        "paper",
        "--control",
        "rates",
        "--seed",
        "1",
    )
    with ThreadPoolExecutor(2) as ex:
        runs = list(ex.map(lambda _: mav_report(tmp_path, *args), range(20)))
    assert all(p.returncode == 0 for _, p in runs), [p.stderr for _, p in runs if p.returncode]
    reports = [_deterministic(r) for r, _ in runs]
    assert reports.count(reports[0]) == 20, sorted(
        {json.loads(r)["link"]["ticks"] for r in reports}
    )


def _processes_with(marker: str) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if marker.encode() in (d / "environ").read_bytes():
                pids.append(int(d.name))
        except OSError:
            continue
    return pids


def test_embedded_default_completes_and_leaves_no_process(tmp_path, hover_mission):
    """No ``--sim``: the client starts its own simbridge child (lockstep) and leaves nothing
    behind. The claim is about the processes, not the mission: the 3 s hover (was the 42 s
    helix: 11.9 s of a loaded run for the same check)."""
    marker = f"QUATMPC_TEST_{uuid.uuid4().hex}"
    out = tmp_path / "r.json"
    p = client(
        "--mission",
        hover_mission,
        "--controller",
        "paper",
        "--quiet",
        "--report-json",
        str(out),
        env=_env(**{marker: "1"}),
    )
    assert p.returncode == 0, p.stderr
    r = json.loads(out.read_text())
    assert r["completed"] and r["embedded_sim"] is True and r["transport"] == "mavlink"
    time.sleep(0.2)
    assert _processes_with(marker) == []


def test_logs_csv_and_tlog(tmp_path):
    r, p = mav_report(
        tmp_path,
        "--mission",
        "step",
        "--controller",
        "paper",
        "--control",
        "motors",
        "--log",
        str(tmp_path / "logs"),
    )
    assert p.returncode == 0, p.stderr
    from offboard.logs import read_csv

    cols = read_csv(Path(r["log_csv"]))
    assert len(cols["t_s"]) > 150 and set(cols["phase"]) == {"takeoff", "mission"}
    m = mavutil.mavlink_connection(r["log_tlog"])
    kinds = set()
    while (msg := m.recv_match()) is not None:
        kinds.add(msg.get_type())
    assert {
        "HEARTBEAT",
        "ATTITUDE_QUATERNION",
        "LOCAL_POSITION_NED",
        "SET_ACTUATOR_CONTROL_TARGET",
        "COMMAND_ACK",
    } <= kinds


# ------------------------------------------------------------------ external vehicle
_free_port = free_port


class Vehicle:
    """A simbridge process whose GCS link we watch with pymavlink."""

    def __init__(self, *args):
        self.gcs = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=255, source_component=190
        )
        self.sim = spawn(*args, gcs_port=self.gcs.port.getsockname()[1], cwd=ROOT)
        self.api_port = self.sim.api_port
        hb = self.gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        assert hb is not None
        self.gcs.mav.heartbeat_send(6, 8, 0, 0, 4)  # we are a ground station: full streams
        self.texts: list[str] = []

    def wait(self, cond, timeout: float, what: str):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.gcs.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
            if cond(m):
                return m
        raise AssertionError(f"timed out waiting for {what}; texts {self.texts}")

    def stop(self):
        self.sim.stop()
        self.gcs.close()


def _mode_is(m, main, sub=0):
    return m.get_type() == "HEARTBEAT" and (
        (m.custom_mode >> 16) & 0xFF,
        (m.custom_mode >> 24) & 0xFF,
    ) == (main, sub)


@pytest.fixture
def short_mission(hover_mission):
    return hover_mission  # conftest.py


def test_failsafe_when_the_controller_dies_then_a_new_one_takes_over(short_mission):
    """PX4 >= 1.14: offboard loss is a mode fallback applied at once (failsafe.cpp
    ``checkModeFallback``): COM_OBL_RC_ACT 0 needs RC, so NAV_RCL_ACT 2, Return, with no Hold
    first; it shows in the next 1 Hz HEARTBEAT (streams/HEARTBEAT.hpp)."""
    # x2 (was x4): both clients must get their share of a core in wall time; at x4 a busy
    # machine starved the new one while Return climbed on (it failed to settle in 30 s)
    veh = Vehicle("--speed-factor", "2")
    try:
        url = f"udpin:127.0.0.1:{veh.api_port}"
        c1 = _helix_client(url)
        veh.wait(lambda m: _mode_is(m, 6) and m.base_mode & 128, 30, "armed OFFBOARD")
        veh.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -0.8, 30, "the climb")
        c1.send_signal(signal.SIGKILL)  # the controller dies without a word
        c1.wait(5)
        # the vehicle time of the kill: the first position after what is already queued (a
        # loaded machine reads the GCS link late; a queued position is from before the kill)
        while (m := veh.gcs.recv_match(blocking=False)) is not None:
            if m.get_type() == "STATUSTEXT":
                veh.texts.append(m.text)
        t_kill = veh.wait(
            lambda m: m.get_type() == "LOCAL_POSITION_NED", 5, "position"
        ).time_boot_ms
        rtl = veh.wait(lambda m: _mode_is(m, 4, 5), 10, "failsafe Return")
        assert rtl.system_status == M.MAV_STATE_CRITICAL
        assert any("ailsafe" in t for t in veh.texts)
        lp = veh.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED", 5, "position")
        assert (
            lp.time_boot_ms - t_kill < 2500
        )  # COM_OF_LOSS_T = 1 s of vehicle time + up to 1 s to the next HEARTBEAT
        # a restarted controller takes over (from wherever the vehicle is) and flies its mission;
        # the vehicle climbs on in Return meanwhile, far above the take-off reference that
        # starts where the plan was made, and the MPC's descent to it swings metres outside
        # the default geofence (docs/known-issues.md): a wide one here
        p = client(
            "--connect",
            url,
            "--mission",
            short_mission,
            "--controller",
            "tracking",
            "--guard-geofence-margin-m",
            "60",
            "--quiet",
            "--report-json",
            "-",
            timeout=120,
        )
        assert p.returncode == 0, p.stderr
        r = json.loads(p.stdout)
        # real time at x2: the bound is for a flight that holds the hover, not for its accuracy
        # (a machine at load 6 gave 57.5 mm when a starved client tick was late; idle ~10 mm)
        assert r["completed"] and r["rmse_m"]["norm"] < 0.1 and r["vehicle_landed_disarmed"]
    finally:
        veh.stop()


def test_operator_mode_change_stops_the_client(short_mission):
    veh = Vehicle("--lockstep")
    try:
        url = f"udpin:127.0.0.1:{veh.api_port}"
        c = _helix_client(url)
        veh.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -0.5, 30, "the climb")
        veh.gcs.mav.command_long_send(
            1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1 | 128, 4, 3, 0, 0, 0, 0
        )  # Hold
        _, err = c.communicate(timeout=30)
        assert c.returncode == 3, err
        assert "left OFFBOARD" in err and "AUTO_LOITER" in err
    finally:
        veh.stop()


def test_refuses_a_vehicle_that_is_not_a_px4_quadrotor():
    port = _free_port()
    fake = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=1, source_component=1
    )
    c = subprocess.Popen(
        [sys.executable, "-m", "offboard", "--connect", f"udpin:127.0.0.1:{port}", "--quiet"],
        cwd=ROOT,
        env=_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        end = time.monotonic() + 20
        while c.poll() is None and time.monotonic() < end:
            fake.mav.heartbeat_send(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 3)
            time.sleep(0.1)
        err = c.stderr.read()
        assert c.returncode == 1, err
        assert "refusing to fly" in err and "not a PX4 quadrotor" in err
    finally:
        if c.poll() is None:
            c.kill()
        fake.close()


def test_two_missions_back_to_back_on_one_vehicle(short_mission):
    """After a flight the vehicle is left disarmed in Land, where it refuses to arm (as PX4):
    the next client switches it to Hold first and flies again."""
    v = Vehicle("--lockstep")
    try:
        url = f"udpin:127.0.0.1:{v.api_port}"
        for k in range(2):
            p = client(
                "--connect",
                url,
                "--mission",
                short_mission,
                "--quiet",
                "--report-json",
                "-",
                timeout=120,
            )
            assert p.returncode == 0, (k, p.stderr)
            r = json.loads(p.stdout)
            assert r["completed"] and r["vehicle_landed_disarmed"], (k, r)
        v.wait(
            lambda m: _mode_is(m, 4, 6) and not m.base_mode & 128,
            10,
            "disarmed in Land after the second flight",
        )
    finally:
        v.stop()
