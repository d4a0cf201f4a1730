"""End to end: the real ``offboard-mpc --dashboard`` in a real terminal (tmux), screen read
while it flies.

A 3 s circle (r = 0.5 m at 1 m altitude) over MAVLink with the embedded simbridge in real
time, so that the flight lasts long enough to be watched; the pane is captured every 0.2 s
and the dashboard's numbers are read back from the screen text. Needs tmux (CI: .ci/run
installs it); without it this test is skipped, and the skip says why.
"""

from __future__ import annotations

import json
import math
import re
import shlex
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TMUX = shutil.which("tmux")
pytestmark = pytest.mark.skipif(
    TMUX is None,
    reason="tmux is not installed: the end-to-end dashboard check did not run "
    "(apt-get install -y tmux)",
)

MISSION = """name: e2e_circle
duration_s: 3.0
trajectory:
  type: harmonic
  ramp_in_s: 1.0
  x: {terms: [{amplitude_m: 0.5, frequency_hz: 0.25, phase_deg: 90}]}
  y: {terms: [{amplitude_m: 0.5, frequency_hz: 0.25, phase_deg: 0}]}
  z: {offset_m: -1.0}
"""

NUM = r"([+-]?\d+(?:\.\d+)?)"
ROW = {a: re.compile(rf"│ {a}\s+{NUM}\s+{NUM}\s+{NUM}\s") for a in "NED"}
ERR_NORM = re.compile(rf"│ \|e\|\s+{NUM}\s")
HB_AGE = re.compile(rf"│ heartbeat\s+{NUM} s ago")
T_MISSION = re.compile(rf"│ t\s+{NUM} s")
PROGRESS = re.compile(rf"progress\s+\S*\s+{NUM} %")
SOLVE = re.compile(rf"solve ms now {NUM}\s+median {NUM}\s+p99 {NUM}")
THRUST = re.compile(rf"thrust {NUM} N\s+\({NUM} of max\)")


class Tmux:
    """A private tmux server (its own socket), so nothing else's sessions are touched."""

    def __init__(self):
        self.sock = f"quatmpc-test-{uuid.uuid4().hex[:8]}"

    def __call__(self, *args: str) -> str:
        return subprocess.run(
            [TMUX, "-L", self.sock, *args], capture_output=True, text=True, timeout=10, check=True
        ).stdout

    def kill(self) -> None:
        subprocess.run(
            [TMUX, "-L", self.sock, "kill-server"], capture_output=True, timeout=10, check=False
        )


def parse(screen: str) -> dict:
    """The dashboard's numbers on one screen (keys only for what is shown)."""
    out: dict = {}
    for a, rx in ROW.items():
        m = rx.search(screen)
        if m:
            out[a] = tuple(float(v) for v in m.groups())  # pos m, ref m, err mm
    for key, rx in (("t", T_MISSION), ("progress", PROGRESS), ("err_norm", ERR_NORM)):
        m = rx.search(screen)
        if m:
            out[key] = float(m.group(1))
    m = THRUST.search(screen)
    if m:
        out["thrust"] = tuple(float(v) for v in m.groups())  # N, fraction of max
    m = SOLVE.search(screen)
    if m:
        out["solve"] = tuple(float(v) for v in m.groups())
    m = HB_AGE.search(screen)
    if m:
        out["hb_age"] = float(m.group(1))
    out["active"] = bool(
        re.search(r"│ status\s+ACTIVE", screen) and re.search(r"│ failsafe\s+none", screen)
    )
    out["no_loss"] = bool(re.search(r"│ lost\s+0 packets", screen))
    out["offboard"] = bool(re.search(r"│ mode\s+OFFBOARD", screen))
    out["armed"] = bool(re.search(r"│ armed\s+ARMED", screen))
    # a capture can land while the terminal is being repainted (seen in CI: the frame stopped
    # inside the MPC panel): a whole frame has all nine panels closed and the four motors
    out["whole"] = screen.count("╭") == screen.count("╰") >= 9 and "│ M4" in screen
    return out


def test_dashboard_in_a_real_terminal_while_flying(tmp_path):
    mission = tmp_path / "e2e.yaml"
    mission.write_text(MISSION)
    report, exit_file = tmp_path / "r.json", tmp_path / "exit"
    cmd = (
        f"cd {shlex.quote(str(ROOT))} && PYTHONPATH={shlex.quote(str(ROOT))} "
        f"{shlex.quote(sys.executable)} -m offboard --mission {shlex.quote(str(mission))} "
        f"--sim embedded --realtime --dashboard --report-json {shlex.quote(str(report))}; "
        f"echo $? > {shlex.quote(str(exit_file))}; sleep 60"
    )
    tmux = Tmux()
    screens: list[str] = []
    try:
        tmux(
            "new-session",
            "-d",
            "-x",
            "160",
            "-y",
            "50",
            "-s",
            "fly",
            "-e",
            "COLUMNS=160",
            "-e",
            "LINES=50",
            cmd,
        )
        end = time.monotonic() + 90.0
        while not exit_file.exists() and time.monotonic() < end:
            time.sleep(0.2)
            screens.append(tmux("capture-pane", "-p", "-t", "fly"))
        assert exit_file.exists(), "offboard-mpc did not finish within 90 s:\n" + screens[-1]
        final = tmux("capture-pane", "-p", "-S", "-200", "-t", "fly")
    finally:
        tmux.kill()
    code = exit_file.read_text().strip()
    assert code == "0", f"offboard-mpc exited {code}:\n{final}"
    r = json.loads(report.read_text())
    assert r["completed"] and r["transport"] == "mavlink" and r["link"]["lockstep"] is False

    parsed = [parse(s) | {"screen": s} for s in screens]
    # the live view, drawn in the terminal (box panels), not the plain log lines of a non-TTY
    assert any("╭" in s and "vehicle" in s and "position vs reference (NED)" in s for s in screens)
    flying = [
        p
        for p in parsed
        if p["whole"]
        and p["offboard"]
        and p["armed"]
        and "t" in p
        and p["t"] >= 0.0
        and all(a in p for a in ("N", "E", "D", "err_norm"))
    ]
    # mission time is >= 0 already while the vehicle settles at the start point after the
    # climb (runner.FlightPlan.mission_time), and restarts at 0 with the mission: keep the
    # screens from the last restart on
    starts = [i for i in range(1, len(flying)) if flying[i]["t"] < flying[i - 1]["t"]]
    flying = flying[starts[-1] :] if starts else flying
    assert len(flying) >= 5, f"{len(flying)} screens of the mission phase:\n" + screens[-1]
    # it refreshes while flying: mission time and progress move on screen
    ts = [p["t"] for p in flying]
    assert len(set(ts)) >= 4 and ts == sorted(ts) and max(ts) - min(ts) > 1.0
    prog = [p["progress"] for p in flying]
    assert prog == sorted(prog) and prog[-1] > prog[0]
    for p in flying:
        assert p["progress"] == pytest.approx(100.0 * p["t"] / 3.0, abs=2.0)
    for p in flying:
        n, e, d = p["N"], p["E"], p["D"]
        # the reference is the circle: r <= 0.5 m at 1 m altitude (D = -1.000)
        assert math.hypot(n[1], e[1]) <= 0.5 + 2e-3 and d[1] == pytest.approx(-1.0, abs=1e-3)
        for pos, ref, err_mm in (n, e, d):
            # the error column is pos - ref, in mm (pos and ref shown to the mm)
            assert err_mm == pytest.approx((pos - ref) * 1e3, abs=1.5)
        # |e| is their norm, and the report's max error (same reference, same states) bounds it
        assert p["err_norm"] == pytest.approx(math.hypot(n[2], e[2], d[2]), abs=0.2)
        assert p["err_norm"] <= r["max_error_m"] * 1e3 + 0.1
        assert "thrust" in p and "solve" in p, p["screen"]
        thrust_n, frac = p["thrust"]
        # T = fraction x T_max, T_max = weight / MPC_THR_HOVER = 0.65 kg x 9.81 / 0.1415 = 45.1 N
        if frac >= 0.01:
            assert thrust_n / frac == pytest.approx(45.07, rel=0.05 + 0.0005 / frac), p["screen"]
        # vehicle and link health (simbridge's heartbeat is 1 Hz; loopback loses nothing)
        assert p["active"] and p["no_loss"] and 0.0 <= p["hb_age"] < 2.0, p["screen"]
        now, median, p99 = p["solve"]
        assert 0.0 < median <= p99 and now > 0.0
        # motor speeds from the vehicle's SERVO_OUTPUT_RAW, as bars: 4 motors, hovering-ish
        bars = re.findall(r"│ M(\d)\s+\S+\s+(\d+)\s+(\d+) %", p["screen"])
        assert [b[0] for b in bars] == ["1", "2", "3", "4"], p["screen"]
        assert all(100 < int(w) < 600 for _, w, _ in bars), bars
