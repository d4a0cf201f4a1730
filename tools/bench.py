#!/usr/bin/env python3
"""Benchmarks of the foundation: physics step cost, paper-MPC solve time, in-process RTF.

Prints figures (medians over repeats, on this machine); it asserts nothing.
    python -m tools.bench [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np  # after offboard (tools/__init__.py): one BLAS thread
from rich.console import Console
from rich.table import Table

from offboard.controllers import make_controller
from offboard.flight.inprocess import fly_inprocess
from offboard.missions import load_mission
from simbridge.disturbances import make_disturbance
from simbridge.model.vehicle import load_vehicle
from simbridge.physics import Plant


def physics_us(vehicle: str, n: int = 20000) -> float:
    p = load_vehicle(vehicle)
    pl = Plant(p)
    x = pl.hover_state()
    w = [p.hover_omega_rad_s * 1.001] * 4
    t0 = time.perf_counter()
    for _ in range(n):
        x = pl.step(x, w)
    return (time.perf_counter() - t0) / n * 1e6


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    con = Console()
    v = load_vehicle("paper_quad")
    rows = []
    rows.append(
        (
            "physics RK4 step, paper_quad (no lag)",
            f"{statistics.median(physics_us('paper_quad') for _ in range(3)):.1f} µs",
            "1 kHz default",
        )
    )
    rows.append(
        (
            "physics RK4 step, iris_x (motor lag)",
            f"{statistics.median(physics_us('iris_x') for _ in range(3)):.1f} µs",
            "",
        )
    )
    rtf, med, p99, wall = [], [], [], []
    for k in range(args.repeats):
        fl = fly_inprocess(
            load_mission("helix"), make_controller("paper", v), v, make_disturbance("none", v, 0)
        )
        r = fl.report
        rtf.append(r["realtime_factor"])
        wall.append(r["wall_time_s"])
        med.append(r["solve_time_ms"]["median"])
        p99.append(r["solve_time_ms"]["p99"])
        con.print(
            f"  helix run {k + 1}/{args.repeats}: RTF {r['realtime_factor']:.1f}", style="dim"
        )
    rows.append(
        (
            "in-process helix (43 s sim), real-time factor",
            f"{statistics.median(rtf):.1f}x",
            "target >= 20",
        )
    )
    rows.append(("in-process helix, wall time", f"{statistics.median(wall):.2f} s", ""))
    rows.append(
        (
            "paper MPC step (state in -> motor cmd out), median",
            f"{statistics.median(med):.3f} ms",
            "target <= 0.2 ms",
        )
    )
    rows.append(("paper MPC step, p99", f"{statistics.median(p99):.3f} ms", ""))
    # isolated controller timing on a moving reference (no physics in between)
    c = make_controller("paper", v)
    m = load_mission("helix")
    x = np.zeros(13)
    x[0:3], x[6] = m.start_ned_m, 1.0
    ts = []
    for k in range(2000):
        t0 = time.perf_counter()
        c.update(k * 0.25, x, m)
        ts.append(time.perf_counter() - t0)
    a = np.array(ts) * 1e3
    rows.append(
        (
            "paper MPC step, isolated x2000: median / p99",
            f"{np.median(a):.3f} / {np.percentile(a, 99):.3f} ms",
            "",
        )
    )
    t = Table(title="python -m tools.bench (medians on this machine)")
    t.add_column("figure")
    t.add_column("value", justify="right")
    t.add_column("note")
    for row in rows:
        t.add_row(*row)
    con.print(t)
    return 0


if __name__ == "__main__":
    sys.exit(main())
