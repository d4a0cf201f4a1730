#!/usr/bin/env python3
"""Benchmark simbridge: schedule keeping at --speed-factor 10, CPU use at real time.

Starts a real ``simbridge`` on ephemeral loopback ports, arms it and flies an offboard
position hold (so that the whole cascade runs), while a pymavlink client drains the API
link. Prints

* late-step % at --speed-factor 10 (a step is late when it runs more than 5 ms of wall
  time after its scheduled instant; simbridge reports the count on exit), and
* CPU % of one core used by the simbridge process at real time (from /proc).

    python -m tools.bench_simbridge [--seconds 8] [--vehicle iris_x]
"""

from __future__ import annotations

import argparse
import os
import re
import time

from pymavlink import mavutil

from simbridge.spawn import spawn


def _cpu_ticks(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])  # utime + stime


def run(speed: float, seconds: float, vehicle: str) -> dict:
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
    api = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
    sim = spawn(
        vehicle=vehicle,
        speed_factor=speed,
        gcs_port=gcs.port.getsockname()[1],
        api_port=api.port.getsockname()[1],
    )
    api.wait_heartbeat(timeout=10)

    def setpoint():
        api.mav.set_position_target_local_ned_send(
            0, 1, 1, 1, 0x9F8, 0, 0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0
        )

    setpoint()
    api.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    api.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
    hz = os.sysconf("SC_CLK_TCK")
    t0, c0 = time.monotonic(), _cpu_ticks(sim.proc.pid)
    next_sp = t0
    n_rx = 0
    while time.monotonic() - t0 < seconds:
        if time.monotonic() >= next_sp:
            setpoint()
            next_sp += 0.05
        for conn in (api, gcs):
            while conn.recv_match(blocking=False) is not None:
                n_rx += 1
        time.sleep(0.002)
    t1, c1 = time.monotonic(), _cpu_ticks(sim.proc.pid)
    _, summary = sim.stop()
    m = re.search(r"(\d+) real-time steps, ([\d.]+) % late", summary)
    return {
        "speed": speed,
        "cpu_pct": 100.0 * (c1 - c0) / hz / (t1 - t0),
        "steps": int(m.group(1)) if m else -1,
        "late_pct": float(m.group(2)) if m else float("nan"),
        "rx_per_s": n_rx / (t1 - t0),
        "summary": summary.strip(),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--vehicle", default="iris_x")
    ap.add_argument(
        "--speed", type=float, default=10.0, help="the fast run's speed factor (default 10)"
    )
    a = ap.parse_args()
    fast = run(a.speed, a.seconds, a.vehicle)
    rt = run(1.0, a.seconds, a.vehicle)
    print(
        f"simbridge bench ({a.vehicle}, offboard position hold, {os.cpu_count()} cores, "
        f"{a.seconds:g} s each)"
    )
    print(
        f"  --speed-factor {a.speed:g}: {fast['late_pct']:.2f} % late steps of {fast['steps']} "
        f"(target < 1 %), CPU {fast['cpu_pct']:.0f} % of one core, "
        f"{fast['rx_per_s']:.0f} msgs/s received"
    )
    print("  " + fast["summary"].splitlines()[-1])
    print(
        f"  real time        : CPU {rt['cpu_pct']:.1f} % of one core (target < 20 %), "
        f"{rt['late_pct']:.2f} % late steps, {rt['rx_per_s']:.0f} msgs/s received"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
