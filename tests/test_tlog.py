"""offboard.tlog and tools/plot_flight.py on a .tlog.

Two real short flights (offboard-mpc over MAVLink, embedded simbridge, with --log and --plot):
motors in lockstep, rates in real time (where the attitude and position samples arrive on
their own). Each gives a CSV and a tlog of the same run: what read_tlog rebuilds from the
tlog must be what the client wrote in its CSV. A small tlog written here with pymavlink checks
the rates interface and the rules for where the OFFBOARD span starts and ends.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

pytest.importorskip("matplotlib")

from offboard import plots
from offboard.logs import COLUMNS, read_csv
from offboard.missions import load_mission
from offboard.tlog import OUT_COLUMNS, TlogError, read_tlog
from simbridge.model.vehicle import load_vehicle

# one worker flies the module's shared fixture once (make test: pytest -n 2 --dist loadgroup)
pytestmark = pytest.mark.xdist_group("tlog")

ROOT = Path(__file__).resolve().parent.parent
# 3 s: hover at the start point, a 0.3 m step east at 1 s (so the reference moves)
MISSION = (
    "name: hop\nduration_s: 3.0\ntrajectory:\n  type: steps\n  start_ned_m: [0.0, 0.0, -1.0]\n"
    "  steps:\n    - {time_s: 1.0, axis: y, delta_m: 0.3}\n"
)


def _fly(tmp_path_factory, control: str, realtime: bool = False) -> dict:
    d = tmp_path_factory.mktemp(f"tlog-{control}")
    mission = d / "hop.yaml"
    mission.write_text(MISSION)
    report = d / "r.json"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "offboard",
            "--mission",
            str(mission),
            "--sim",
            "embedded",
            "--control",
            control,
            "--log",
            str(d / "log"),
            "--plot",
            str(d / "plots"),
            "--quiet",
            "--report-json",
            str(report),
            *(["--realtime"] if realtime else []),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    assert p.returncode == 0, p.stderr
    r = json.loads(report.read_text())
    assert r["completed"] and r["link"]["lockstep"] is not realtime
    base = f"hop-tracking-{control}-none-s0"
    return {
        "dir": d,
        "mission": mission,
        "report": r,
        "csv": d / "log" / f"{base}.csv",
        "tlog": d / "log" / f"{base}.tlog",
    }


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    return _fly(tmp_path_factory, "motors")


@pytest.fixture(scope="module")
def rates_flight(tmp_path_factory):
    return _fly(tmp_path_factory, "rates", realtime=True)


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle("paper_quad")


def test_tlog_rebuilds_the_csv_of_the_same_flight(flight, vehicle):
    csv = read_csv(flight["csv"])
    tl = read_tlog(flight["tlog"], vehicle, load_mission(str(flight["mission"])))
    c = tl.columns
    assert tl.control == "motors" and "recomputed from mission 'hop'" in tl.reference
    assert tl.notes == []
    assert tl.params["MPC_THR_HOVER"] == pytest.approx(vehicle.hover_thrust_normalized, rel=1e-3)
    assert list(c)[: len(COLUMNS)] == COLUMNS
    assert len(c["t_s"]) == len(csv["t_s"]) > 400  # a row per 100 Hz step, 3 s + take-off
    # the replayed flight plan: same mission clock, same phase switch, same reference
    np.testing.assert_array_equal(c["phase"], csv["phase"])
    assert (csv["phase"] == "takeoff").sum() > 100 and (csv["phase"] == "mission").sum() == 300
    np.testing.assert_allclose(c["t_s"], csv["t_s"], rtol=0, atol=1e-9)
    for k in (
        "ref_n_m",
        "ref_e_m",
        "ref_d_m",
        "ref_vn_m_s",
        "ref_ve_m_s",
        "ref_vd_m_s",
        "ref_yaw_rad",
    ):
        np.testing.assert_allclose(c[k], csv[k], rtol=0, atol=1e-9, err_msg=k)
    assert np.ptp(c["ref_e_m"][c["phase"] == "mission"]) == pytest.approx(0.3, abs=1e-6)
    # the state the client computed each command from
    for k in COLUMNS[2:15]:
        np.testing.assert_allclose(c[k], csv[k], rtol=0, atol=1e-6, err_msg=k)
    # motor commands went over the wire as float32 normalized commands
    for i in range(1, 5):
        np.testing.assert_allclose(c[f"motor{i}_rad_s"], csv[f"motor{i}_rad_s"], rtol=0, atol=1e-3)
    # the wrench those commands produce, G W^2: the tracking controller's u is the wrench of
    # its (clipped) motor commands, so they agree at every step, saturated ones included
    assert flight["report"]["saturated_steps"] > 0  # the step clips a motor: not only hover
    np.testing.assert_allclose(c["u1"], csv["u1"], rtol=0, atol=1e-4)
    for i in (2, 3, 4):
        np.testing.assert_allclose(c[f"u{i}"], csv[f"u{i}"], rtol=0, atol=1e-5)
    # not on the wire
    assert np.isnan(c["solve_ms"]).all() and np.isnan(c["thrust_norm"]).all()


def test_rates_tlog_rebuilds_the_csv_of_the_same_flight(rates_flight, vehicle):
    csv = read_csv(rates_flight["csv"])
    tl = read_tlog(rates_flight["tlog"], vehicle, load_mission(str(rates_flight["mission"])))
    c = tl.columns
    assert tl.control == "rates"
    # a row per 100 Hz step the client ran: the 3 s mission and the take-off before it. In
    # real time the take-off's length depends on when it settles (0.5-1.5 s) and a starved
    # client runs fewer steps (make test-loaded: 109 rows instead of ~350), so the flight's
    # extent is asserted in vehicle time; what the tlog must do is rebuild each row there is
    assert len(c["t_s"]) == len(csv["t_s"]) > 30
    t_mission = csv["t_s"][csv["phase"] == "mission"]
    assert t_mission[-1] - t_mission[0] > 2.9 and t_mission[0] - csv["t_s"][0] > 0.3
    assert tl.notes == []
    np.testing.assert_array_equal(c["phase"], csv["phase"])
    np.testing.assert_allclose(c["t_s"], csv["t_s"], rtol=0, atol=1e-9)
    for k in (*COLUMNS[2:15], "ref_n_m", "ref_e_m", "ref_d_m"):
        np.testing.assert_allclose(c[k], csv[k], rtol=0, atol=1e-6, err_msg=k)
    # SET_ATTITUDE_TARGET carries them as float32
    for k in ("thrust_norm", "rate_sp_p", "rate_sp_q", "rate_sp_r"):
        np.testing.assert_allclose(c[k], csv[k], rtol=1e-6, atol=1e-6, err_msg=k)
    np.testing.assert_allclose(c["u2"], csv["u2"], rtol=1e-6, atol=1e-6)
    assert np.isnan(c["motor1_rad_s"]).all()
    # motors idle: the vehicle's own outputs are there all the same (its rate loop's mix)
    late = c["t_s"] > c["t_s"][0] + 1.0
    assert np.all(np.isfinite(c["out1_rad_s"][late]))
    assert np.median(c["out1_rad_s"][late]) == pytest.approx(vehicle.hover_omega_rad_s, rel=0.05)


def test_servo_outputs_follow_the_commands(flight, vehicle):
    c = read_tlog(flight["tlog"], vehicle).columns
    m = c["phase"] == "offboard"
    assert m.all()
    out = np.stack([c[k] for k in OUT_COLUMNS])
    cmd = np.stack([c[f"motor{i}_rad_s"] for i in range(1, 5)])
    late = c["t_s"] > 1.0  # the 10 Hz stream has reported the airborne outputs by then
    assert np.isfinite(out[:, late]).all()
    # quantized to 1 us of PWM (~0.8 rad/s near hover) and held for up to 0.1 s, which in
    # the step (motors swing to their limits within that) leaves the commands far behind
    d = np.abs(out[:, late] - cmd[:, late])
    assert np.median(d) < 1.0 and np.percentile(d, 90) < 5.0
    assert np.max(d) > 50.0


def test_without_the_mission_there_is_no_reference_and_no_error_figure(flight, vehicle, tmp_path):
    tl = read_tlog(flight["tlog"], vehicle)
    c = tl.columns
    assert tl.reference == ""
    assert np.isnan(c["ref_n_m"]).all() and (c["phase"] == "offboard").all()
    assert c["t_s"][0] == 0.0 and np.all(np.diff(c["t_s"]) > 0)
    assert set(plots.unavailable(c)) == {"error"}
    with pytest.raises(plots.PlotError, match="no reference"):
        plots.error_figure(c)
    paths = plots.plot_flight(c, tmp_path, vehicle, "t")
    assert sorted(p.name for p in paths) == ["effort.png", "motors.png", "path3d.png"]
    assert not (tmp_path / "error.png").exists()
    fig = plots.path_figure(c, "t")
    assert "no reference in the log" in fig._suptitle.get_text()
    labels = [line.get_label() for line in fig.axes[0].get_lines()]
    assert "reference" not in labels and "flown (OFFBOARD)" in labels


def test_plot_flight_tool_reads_a_tlog(flight, tmp_path):
    def run(log, *extra):
        return subprocess.run(
            [
                sys.executable,
                str(ROOT / "tools" / "plot_flight.py"),
                str(log),
                "--out",
                str(tmp_path / log.stem),
                *extra,
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )

    # the mission name comes from the file name; hop is no shipped mission: say so, no error.png
    p = run(flight["tlog"])
    assert p.returncode == 0, p.stderr
    assert "mission 'hop' from the file name not found" in p.stderr
    assert "error.png not written: the log has no reference" in p.stderr
    assert sorted(Path(s).name for s in p.stdout.split()) == [
        "effort.png",
        "motors.png",
        "path3d.png",
    ]
    # with --mission: all four, the reference recomputed
    p = run(flight["tlog"], "--mission", str(flight["mission"]))
    assert p.returncode == 0, p.stderr
    assert "reference recomputed from mission 'hop'" in p.stderr
    names = sorted(Path(s).name for s in p.stdout.split())
    assert names == ["effort.png", "error.png", "motors.png", "path3d.png"]
    for s in p.stdout.split():
        assert Path(s).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a tlog that is not one: exit 2, one line
    bad = tmp_path / "junk.tlog"
    bad.write_bytes(b"not mavlink at all\n" * 10)
    p = run(bad)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "not a MAVLink .tlog" in p.stderr


def test_offboard_mpc_plot_still_writes_the_four_figures(flight):
    names = sorted(p.name for p in (flight["dir"] / "plots").iterdir())
    assert names == ["effort.png", "error.png", "motors.png", "path3d.png"]
    assert flight["report"]["plots"] and all(Path(p).exists() for p in flight["report"]["plots"])


# ---------------------------------------------------------------------------- a written tlog


def _frame(t_us: int, mav: M.MAVLink, msg) -> bytes:
    return struct.pack(">Q", t_us) + bytes(msg.pack(mav))


OFFBOARD = 6 << 16
POSCTL = 3 << 16


def write_rates_tlog(path: Path) -> None:
    """Vehicle (1, 1) and client (245, 190) frames as the client logs them: two setpoints
    before OFFBOARD, three in it, then the Hold command and one more setpoint."""
    veh, cli = M.MAVLink(None, 1, 1), M.MAVLink(None, 245, 190)
    frames = [
        (veh, M.MAVLink_heartbeat_message(2, 12, 157, POSCTL, 4, 3)),
        (veh, M.MAVLink_param_value_message(b"MPC_THR_HOVER", 0.25, 9, 2, 0)),
    ]
    for k in range(6):
        t_ms = 1000 + 10 * k
        frames.append(
            (veh, M.MAVLink_local_position_ned_message(t_ms, 0.1 * k, 0.0, -1.0, 0.5, 0.0, 0.0))
        )
        frames.append(
            (
                veh,
                M.MAVLink_attitude_quaternion_message(t_ms, 1.0, 0.0, 0.0, 0.0, 0.01 * k, 0.0, 0.0),
            )
        )
        if k == 2:
            frames.append((veh, M.MAVLink_heartbeat_message(2, 12, 157 | 128, OFFBOARD, 4, 3)))
        if k == 5:
            frames.append((cli, M.MAVLink_command_long_message(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0)))
        frames.append(
            (
                cli,
                M.MAVLink_set_attitude_target_message(
                    t_ms, 1, 1, 0x80, [1.0, 0.0, 0.0, 0.0], 0.1 * k, -0.1 * k, 0.2, 0.3 + 0.01 * k
                ),
            )
        )
    path.write_bytes(
        b"".join(
            _frame(1_700_000_000_000_000 + i * 1000, mav, m) for i, (mav, m) in enumerate(frames)
        )
    )


def test_rates_tlog_and_the_offboard_span(tmp_path, vehicle):
    p = tmp_path / "r.tlog"
    write_rates_tlog(p)
    tl = read_tlog(p, vehicle)
    c = tl.columns
    assert tl.control == "rates"
    # setpoints k = 2, 3, 4: after the OFFBOARD heartbeat, before the Hold command
    np.testing.assert_allclose(c["t_s"], [0.0, 0.01, 0.02])
    np.testing.assert_allclose(c["thrust_norm"], [0.32, 0.33, 0.34], atol=1e-6)
    np.testing.assert_allclose(c["rate_sp_p"], [0.2, 0.3, 0.4], atol=1e-6)
    np.testing.assert_allclose(c["rate_sp_q"], [-0.2, -0.3, -0.4], atol=1e-6)
    np.testing.assert_allclose(c["u2"], c["rate_sp_p"])
    # T = thrust_norm x T_max, T_max = weight / MPC_THR_HOVER from the logged parameter
    np.testing.assert_allclose(c["u1"], c["thrust_norm"] * vehicle.weight_N / 0.25, rtol=1e-6)
    np.testing.assert_allclose(c["pos_n_m"], [0.2, 0.3, 0.4], atol=1e-6)
    np.testing.assert_allclose(c["p_rad_s"], [0.02, 0.03, 0.04], atol=1e-6)
    assert np.isnan(c["motor1_rad_s"]).all() and np.isnan(c["out1_rad_s"]).all()
    assert plots.is_rates_log(c)
    fig = plots.motors_figure(c, vehicle, rate_limit_rad_s=6.0)
    assert "rates interface" in fig._suptitle.get_text()
    assert fig.axes[-1].get_xlabel() == "time since the first OFFBOARD command (s)"


def test_a_log_without_setpoints_in_offboard_is_no_flight(tmp_path, vehicle):
    veh, cli = M.MAVLink(None, 1, 1), M.MAVLink(None, 245, 190)
    q = tmp_path / "hb.tlog"
    q.write_bytes(
        _frame(1, veh, M.MAVLink_heartbeat_message(2, 12, 157, POSCTL, 4, 3))
        + _frame(
            2,
            cli,
            M.MAVLink_set_attitude_target_message(
                0, 1, 1, 0x80, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0
            ),
        )
    )
    with pytest.raises(TlogError, match="no setpoints sent in OFFBOARD"):
        read_tlog(q, vehicle)
