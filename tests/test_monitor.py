"""`offboard-mpc monitor` against a real simbridge process on the GCS link (loopback UDP)."""

from __future__ import annotations

import os
import subprocess
import sys

from simbridge_helpers import ROOT, Simbridge
from simbridge_helpers import free_port as _free_port


def test_monitor_shows_the_vehicle_on_the_gcs_link():
    gcs = _free_port()
    sim = Simbridge("--speed-factor", "2", gcs_port=gcs, api_port=_free_port())
    try:
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "offboard",
                "monitor",
                "--connect",
                f"udpin:127.0.0.1:{gcs}",
                "--duration",
                "3",
            ],
            cwd=ROOT,
            env=dict(os.environ, PYTHONPATH=str(ROOT)),
            capture_output=True,
            text=True,
            timeout=30,
        )
    finally:
        rc, summary = sim.stop()
    assert p.returncode == 0, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("t=")]
    assert len(lines) >= 2, p.stderr  # plain periodic lines (stderr) when not a TTY
    last = lines[-1]
    assert "mode=AUTO_LOITER" in last and "disarmed" in last, last
    # the monitor's GCS heartbeat opened the full stream set: position is shown, not '-'
    pos = last.split("pos_ned_m=")[1].split()[0]
    assert pos != "-" and len(pos.split(",")) == 3, last
    assert "hb_age_s=" in last and "lost=0" in last, last
    assert rc == 0


def test_client_link_motor_speeds_from_servo_output_raw():
    import math

    from pymavlink.dialects.v20 import common as M

    from offboard.link import ClientLink
    from simbridge.model.thrust_curve import ThrustCurve
    from simbridge.model.vehicle import load_vehicle

    v = load_vehicle("paper_quad")
    curve = ThrustCurve.for_vehicle(v)
    link = ClientLink()
    assert link.motor_speeds(curve) is None
    vehicle = M.MAVLink(None, 1, 1)
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 3, 3)
    link.receive(bytes(hb.pack(vehicle)), 0.0)
    msg = M.MAVLink_servo_output_raw_message(1000, 0, 1000, 1250, 1500, 2000, *([0] * 4))
    link.receive(bytes(msg.pack(vehicle)), 0.1)
    w = link.motor_speeds(curve)
    wmax = v.omega_max_rad_s
    assert w[0] == max(v.omega_min_rad_s, 0.0) and w[3] == wmax
    assert math.isclose(w[1], wmax * math.sqrt(0.25)) and math.isclose(w[2], wmax * math.sqrt(0.5))
