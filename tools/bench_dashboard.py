#!/usr/bin/env python3
"""Does the live dashboard slow the control loop? Fly the same mission in real time over
MAVLink (embedded simbridge, ``--realtime``) with and without ``--dashboard`` and compare
the loop's figures from ``--report-json``.

    python -m tools.bench_dashboard [--mission helix] [--control rates] [--repeat 1] [--json PATH]

Every run is ``offboard-mpc --sim embedded --realtime --quiet --report-json ...`` in its own
pseudo-terminal (160 x 50, python ``pty``), so that with ``--dashboard`` the live view really
renders (a rich ``Live`` on a TTY, as a user sees it), and without it the conditions are the
same; the terminal output is drained and counted (``tty KiB``: what the dashboard drew). With
``--repeat N`` the two variants alternate (off, on, on, off, ...) so that a change in the
machine's load hits both alike.

Per run: ``deadline_miss_pct`` and ``loop_jitter_p99_ms`` (the report's ``link``: ticks the
client served late, and the control period's p99 deviation), the solve time median and p99,
RMSE, and the CPU time of the whole process tree (client, its simbridge, the drawing
process). ``loop_jitter_p99_ms`` is the p99 of how far the wall-clock interval between
control steps strays from its median. A benchmark reports numbers; nothing here passes
or fails.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import pty
import resource
import select
import statistics
import struct
import subprocess
import sys
import tempfile
import termios
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parent.parent
COLS, ROWS = 160, 50


def fly(mission: str, control: str, dashboard: bool, extra: list[str], timeout_s: float) -> dict:
    """One real-time flight in a pty; the report plus what the terminal received."""
    with tempfile.TemporaryDirectory() as d:
        report = Path(d) / "r.json"
        cmd = [
            sys.executable,
            "-m",
            "offboard",
            "--mission",
            mission,
            "--control",
            control,
            "--sim",
            "embedded",
            "--realtime",
            "--quiet",
            "--report-json",
            str(report),
            *extra,
        ]
        if dashboard:
            cmd.append("--dashboard")
        master, slave = pty.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", ROWS, COLS, 0, 0))
        env = dict(
            os.environ,
            PYTHONPATH=str(ROOT),
            COLUMNS=str(COLS),
            LINES=str(ROWS),
            TERM="xterm-256color",
        )
        t0 = time.perf_counter()
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        proc = subprocess.Popen(
            cmd, cwd=ROOT, stdin=slave, stdout=slave, stderr=slave, env=env, close_fds=True
        )
        os.close(slave)
        received = 0
        frames = 0
        try:
            while True:
                r, _, _ = select.select([master], [], [], 0.2)
                if r:
                    try:
                        data = os.read(master, 65536)
                    except OSError:  # EIO: the child side closed
                        data = b""
                    if not data and proc.poll() is not None:
                        break
                    received += len(data)
                    frames += data.count("╭".encode())
                elif proc.poll() is not None:
                    break
                if time.perf_counter() - t0 > timeout_s:
                    proc.kill()
                    raise RuntimeError(f"flight did not finish within {timeout_s:g} s")
        finally:
            os.close(master)
            proc.wait()
        wall = time.perf_counter() - t0
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        # the whole tree: offboard-mpc, its simbridge and its drawing process (all waited for)
        cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        if not report.exists():
            raise RuntimeError(f"no report (exit {proc.returncode}): {' '.join(cmd)}")
        rep = json.loads(report.read_text())
    return {
        "dashboard": dashboard,
        "exit": proc.returncode,
        "wall_s": wall,
        "cpu_s": cpu,
        "tty_bytes": received,
        "panel_tops": frames,
        "report": rep,
    }


def row(run: dict) -> dict:
    r = run["report"]
    return {
        "dashboard": run["dashboard"],
        "completed": r["completed"],
        "deadline_miss_pct": r["link"]["deadline_miss_pct"],
        "loop_jitter_p99_ms": r["link"]["loop_jitter_p99_ms"],
        "solve_median_ms": r["solve_time_ms"]["median"],
        "solve_p99_ms": r["solve_time_ms"]["p99"],
        "rmse_mm": r["rmse_m"]["norm"] * 1e3,
        "ticks": r["link"]["ticks"],
        "tty_kib": run["tty_bytes"] / 1024,
        "wall_s": run["wall_s"],
        "cpu_s": run["cpu_s"],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_dashboard.py", description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--mission", default="helix", help="mission name or YAML path (default %(default)s)"
    )
    ap.add_argument(
        "--control", choices=("rates", "motors"), default="rates", help="default %(default)s"
    )
    ap.add_argument("--repeat", type=int, default=1, help="pairs of runs (default %(default)s)")
    ap.add_argument(
        "--timeout", type=float, default=600.0, help="per flight, s (default %(default)s)"
    )
    ap.add_argument("--json", metavar="PATH", help="also write the rows as JSON")
    ap.add_argument("extra", nargs="*", help="more offboard-mpc arguments (after --)")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error("--repeat: must be >= 1")
    con = Console() if sys.stdout.isatty() else Console(width=150)
    rows = []
    for i in range(args.repeat):
        for dash in (False, True) if i % 2 == 0 else (True, False):
            con.print(
                f"[dim]run {len(rows) + 1}/{2 * args.repeat}: {args.mission} {args.control} "
                f"real time, dashboard {'on' if dash else 'off'}[/dim]"
            )
            try:
                rows.append(row(fly(args.mission, args.control, dash, args.extra, args.timeout)))
            except RuntimeError as e:
                print(f"bench_dashboard.py: error: {e}", file=sys.stderr)
                return 1
    cpus = os.cpu_count()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    t = Table(
        title=f"control loop with and without the live dashboard: {args.mission}, {args.control}, "
        f"real time over MAVLink ({cpus} CPUs, load {load:.1f})"
    )
    for c in (
        "dashboard",
        "deadline miss %",
        "loop jitter p99 ms",
        "solve median ms",
        "solve p99 ms",
        "RMSE mm",
        "ticks",
        "tty KiB",
        "wall s",
        "CPU s",
    ):
        t.add_column(c, justify="right")
    for r in rows:
        t.add_row(
            "on" if r["dashboard"] else "off",
            f"{r['deadline_miss_pct']:.2f}",
            f"{r['loop_jitter_p99_ms']:.2f}",
            f"{r['solve_median_ms']:.2f}",
            f"{r['solve_p99_ms']:.2f}",
            f"{r['rmse_mm']:.2f}" + ("" if r["completed"] else " (aborted)"),
            str(r["ticks"]),
            f"{r['tty_kib']:.0f}",
            f"{r['wall_s']:.1f}",
            f"{r['cpu_s']:.1f}",
        )
    if args.repeat > 1:
        for dash in (False, True):
            sel = [r for r in rows if r["dashboard"] == dash]
            t.add_row(
                f"median {'on' if dash else 'off'}",
                *(
                    f"{statistics.median(r[k] for r in sel):.2f}"
                    for k in (
                        "deadline_miss_pct",
                        "loop_jitter_p99_ms",
                        "solve_median_ms",
                        "solve_p99_ms",
                        "rmse_mm",
                    )
                ),
                "",
                "",
                "",
                f"{statistics.median(r['cpu_s'] for r in sel):.1f}",
                style="bold",
            )
    con.print(t)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
