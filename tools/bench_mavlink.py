#!/usr/bin/env python3
"""offboard-mpc over MAVLink against the embedded simbridge: wall time in lockstep, and the
loop's deadline misses / jitter at real time. Prints figures (medians), asserts nothing.

    python -m tools.bench_mavlink [--repeats 3] [--realtime-speed 1.0] [--no-realtime]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parent.parent


def fly(*args: str) -> dict:
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "r.json"
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "offboard",
                "--sim",
                "embedded",
                "--quiet",
                "--report-json",
                str(out),
                *args,
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
        if not out.exists():
            raise SystemExit(f"flight failed: {p.stderr.strip()}")
        return json.loads(out.read_text())


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--realtime-speed", type=float, default=1.0)
    ap.add_argument("--no-realtime", action="store_true")
    ap.add_argument("--mission", default="helix")
    args = ap.parse_args()
    con = Console()
    t = Table(title=f"offboard-mpc over MAVLink, {args.mission} (medians of {args.repeats})")
    for c in (
        "controller",
        "control",
        "mode",
        "sim s",
        "wall s",
        "RTF",
        "RMSE norm mm",
        "deadline misses %",
        "jitter p99 ms",
        "solve median ms",
    ):
        t.add_column(c, justify="left" if c in ("controller", "control", "mode") else "right")
    for ctrl, control in (("paper", "motors"), ("tracking", "motors"), ("tracking", "rates")):
        rs = []
        for k in range(args.repeats):
            con.print(f"  lockstep {ctrl}/{control} {k + 1}/{args.repeats}", style="dim")
            rs.append(fly("--mission", args.mission, "--controller", ctrl, "--control", control))

        def med(f, rs=rs):  # rs bound now: this loop's runs
            return statistics.median(f(r) for r in rs)

        t.add_row(
            ctrl,
            control,
            "lockstep",
            f"{med(lambda r: r['sim_time_s']):.1f}",
            f"{med(lambda r: r['wall_time_s']):.2f}",
            f"{med(lambda r: r['realtime_factor']):.1f}",
            f"{med(lambda r: r['rmse_m']['norm']) * 1e3:.2f}",
            "-",
            "-",
            f"{med(lambda r: r['solve_time_ms']['median']):.3f}",
        )
    if not args.no_realtime:
        for ctrl in ("paper", "tracking"):
            con.print(
                f"  real time x{args.realtime_speed:g} {ctrl} (takes the mission's length)",
                style="dim",
            )
            r = fly(
                "--mission",
                args.mission,
                "--controller",
                ctrl,
                "--realtime",
                "--speed-factor",
                str(args.realtime_speed),
            )
            lk = r["link"]
            t.add_row(
                ctrl,
                "motors",
                f"real time x{args.realtime_speed:g}",
                f"{r['sim_time_s']:.1f}",
                f"{r['wall_time_s']:.2f}",
                f"{r['realtime_factor']:.2f}",
                f"{r['rmse_m']['norm'] * 1e3:.2f}",
                f"{lk['deadline_miss_pct']:.3f}",
                f"{lk['loop_jitter_p99_ms']:.2f}",
                f"{r['solve_time_ms']['median']:.3f}",
            )
    con.print(t)
    return 0


if __name__ == "__main__":
    sys.exit(main())
