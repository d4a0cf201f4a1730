#!/usr/bin/env python3
"""Soak: missions flown back to back over MAVLink against ONE simbridge process until the
vehicle's clock has run ``--sim-minutes`` of simulated time; per flight the RSS of both
processes (this one is the client: one socket, one controller, reused for every flight),
the solve time and the loop's wall time per tick. Prints a table and a summary (RSS start ->
end, solve-time drift first -> last flight); asserts nothing (tests/test_faults.py runs a
short one with generous bounds).

    python -m tools.soak [--sim-minutes 60] [--mission helix] [--controller tracking]
                         [--control rates] [--speed-factor K] [--json PATH|-]

Lockstep by default (deterministic, as fast as the two processes go: a helix flight is
~48 s of vehicle time); ``--speed-factor K`` runs real time x K instead.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import sys
import time
from pathlib import Path

from offboard.controllers import make_controller
from offboard.mavclient import MavlinkFlight, UdpTransport
from offboard.missions import load_mission
from simbridge.model.vehicle import load_vehicle
from simbridge.spawn import SimProcess, SpawnError, spawn


def settle() -> None:
    """Free what the last flight left for the collector and hand the allocator's free
    pages back to the system (glibc ``malloc_trim``), so that the RSS read next is what the
    process still holds, not where the allocator's heap happened to end (it swung by up to
    35 MB from flight to flight without it)."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: the RSS keeps the allocator's swing
        pass


def rss_mb(pid: int | str = "self") -> float:
    """Resident set size from /proc/PID/status (VmRSS, kB) in MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for {pid}")


def start_simbridge(api_port: int, speed_factor: float | None, seed: int) -> SimProcess:
    try:
        return spawn(
            api_port=api_port, seed=seed, lockstep=speed_factor is None, speed_factor=speed_factor
        )
    except SpawnError as e:
        raise SystemExit(str(e)) from None


def to_hold(tr: UdpTransport) -> None:
    """The operator's part between two missions: the flight ends landed and disarmed in Land,
    where arming is refused (PX4), so switch to Hold (DO_SET_MODE, AUTO_LOITER) and wait for
    its ACK and the HEARTBEAT that shows it. The commander handles commands in its cycle (as
    PX4), so in lockstep a setpoint (ignored outside OFFBOARD) moves the vehicle's time on: one
    per quantum, the next only once the state of the last came, and the command again every
    50 quanta without its ACK, so that the next flight starts at the same vehicle time
    whatever the wall clock did (a setpoint every 50 ms of wall time made the vehicle time,
    and so the next flights, depend on the machine's load)."""
    from pymavlink.dialects.v20 import common as M

    from offboard.link import ClientLink

    link = ClientLink()
    end = time.monotonic() + 10.0
    quanta, last_t = 0, None
    while time.monotonic() < end:
        for d in tr.recv(0.05):
            link.receive(d, time.monotonic())
        if link.vehicle.sysid is None:
            continue
        if (
            link.acks.get(M.MAV_CMD_DO_SET_MODE, (None,))[0] == M.MAV_RESULT_ACCEPTED
            and link.vehicle.mode == "AUTO_LOITER"
        ):
            return
        st = link.state()
        t = None if st is None else st[0]
        if quanta and t == last_t:
            continue  # the state of the last quantum has not come yet
        if quanta % 50 == 0 and link.acks.get(M.MAV_CMD_DO_SET_MODE) is None:
            tr.send(link.set_mode(4, 3))
        last_t = t
        tr.send(link.rates_setpoint(0, 0.0, (0.0, 0.0, 0.0)))
        quanta += 1
    raise SystemExit(f"vehicle did not switch to Hold (mode {link.vehicle.mode})")


def soak(
    sim_s: float,
    mission: str,
    controller: str,
    control: str,
    speed_factor: float | None,
    seed: int = 0,
    log=None,
) -> dict:
    """Fly until the vehicle clock passes ``sim_s``.

    Returns {"flights": [...], "simbridge": ...}.
    """
    vehicle = load_vehicle("paper_quad")
    ctrl = make_controller(controller, vehicle, control)
    m = load_mission(mission)
    tr = UdpTransport("udpin:127.0.0.1:0")
    sim = start_simbridge(tr.port, speed_factor, seed)
    rows = []
    clock = 0.0
    try:
        settle()
        rows.append(
            {
                "flight": 0,
                "vehicle_clock_s": 0.0,
                "rss_client_mb": rss_mb(),
                "rss_sim_mb": rss_mb(sim.proc.pid),
            }
        )
        k = 0
        while clock < sim_s:
            if k:
                to_hold(tr)
            k += 1
            w0 = time.perf_counter()
            fl = MavlinkFlight(tr, m, ctrl, vehicle, lockstep=speed_factor is None, seed=seed)
            flight, code = fl.run()
            wall = time.perf_counter() - w0
            st = fl.link.state()
            clock = st[0] if st is not None else clock
            r = flight.report
            del flight, fl
            settle()
            row = {
                "flight": k,
                "exit_code": code,
                "completed": r["completed"],
                "landed_disarmed": r["vehicle_landed_disarmed"],
                "vehicle_clock_s": clock,
                "flight_sim_s": r["sim_time_s"],
                "wall_s": wall,
                "rmse_mm": 1e3 * r["rmse_m"]["norm"],
                "solve_median_ms": r["solve_time_ms"]["median"],
                "solve_p99_ms": r["solve_time_ms"]["p99"],
                "tick_wall_median_ms": r["link"]["loop_period_median_ms"],
                "deadline_misses": r["link"]["deadline_misses"],
                "fallback_steps": r["fallback_steps"],
                "stale": r["link"]["stale_samples"],
                "lost": r["link"]["messages_lost"],
                "delay_compensated_ms": r["link"]["delay_compensated_ms"],
                "rss_client_mb": rss_mb(),
                "rss_sim_mb": rss_mb(sim.proc.pid),
            }
            rows.append(row)
            if log is not None:
                log(row)
            if not sim.alive():
                raise SystemExit(f"simbridge died: {sim.stop()[1]}")
    finally:
        tr.close()
        rc, summary = sim.stop()
        summary = summary.strip()
    flights = rows[1:]
    out = {
        "flights": rows,
        "simbridge_exit": rc,
        "simbridge_summary": summary,
        "sim_s": clock,
        "wall_s": sum(f["wall_s"] for f in flights),
    }
    if flights:
        out["rss_client_mb"] = {
            "start": rows[0]["rss_client_mb"],
            "after_first": flights[0]["rss_client_mb"],
            "end": flights[-1]["rss_client_mb"],
        }
        out["rss_sim_mb"] = {
            "start": rows[0]["rss_sim_mb"],
            "after_first": flights[0]["rss_sim_mb"],
            "end": flights[-1]["rss_sim_mb"],
        }
        out["solve_median_ms"] = {
            "first": flights[0]["solve_median_ms"],
            "last": flights[-1]["solve_median_ms"],
            "max": max(f["solve_median_ms"] for f in flights),
        }
        out["tick_wall_median_ms"] = {
            "first": flights[0]["tick_wall_median_ms"],
            "last": flights[-1]["tick_wall_median_ms"],
        }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sim-minutes", type=float, default=60.0)
    ap.add_argument("--mission", default="helix")
    ap.add_argument("--controller", default="tracking")
    ap.add_argument("--control", default="rates", choices=("motors", "rates"))
    ap.add_argument(
        "--speed-factor", type=float, default=None, help="real time x K (default: lockstep)"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="write the figures as JSON to PATH (- = stdout)")
    args = ap.parse_args()
    from rich.console import Console
    from rich.table import Table

    con = Console(stderr=args.json == "-", width=150)
    con.print(
        f"soak: {args.sim_minutes:g} min of vehicle time, "
        f"{args.mission} / {args.controller} / {args.control}, "
        + ("lockstep" if args.speed_factor is None else f"speed factor {args.speed_factor:g}")
    )

    def log(r):
        con.print(
            f"  flight {r['flight']:3d}: clock {r['vehicle_clock_s']:7.1f} s, "
            f"wall {r['wall_s']:5.1f} s, "
            f"RSS {r['rss_client_mb']:.1f} / {r['rss_sim_mb']:.1f} MB, "
            f"solve {r['solve_median_ms']:.2f} ms"
        )

    res = soak(
        60.0 * args.sim_minutes,
        args.mission,
        args.controller,
        args.control,
        args.speed_factor,
        args.seed,
        log,
    )
    t = Table(title="soak: per flight")
    cols = [
        ("flight", "#", "d"),
        ("exit_code", "exit", "d"),
        ("vehicle_clock_s", "clock s", ".1f"),
        ("wall_s", "wall s", ".1f"),
        ("rmse_mm", "RMSE mm", ".2f"),
        ("solve_median_ms", "solve med ms", ".3f"),
        ("solve_p99_ms", "solve p99 ms", ".3f"),
        ("tick_wall_median_ms", "tick ms", ".2f"),
        ("deadline_misses", "misses", "d"),
        ("fallback_steps", "fallbacks", "d"),
        ("rss_client_mb", "RSS client MB", ".1f"),
        ("rss_sim_mb", "RSS sim MB", ".1f"),
    ]
    for _, head, _ in cols:
        t.add_column(head, justify="right")
    for r in res["flights"]:
        t.add_row(*[format(r[k], f) if k in r else "-" for k, _, f in cols])
    con.print(t)
    if "rss_client_mb" in res:
        c, s, sv = res["rss_client_mb"], res["rss_sim_mb"], res["solve_median_ms"]
        n_ok = sum(bool(r.get("completed")) for r in res["flights"][1:])
        con.print(
            f"{len(res['flights']) - 1} flights ({n_ok} completed), "
            f"{res['sim_s'] / 60:.1f} min of vehicle time in "
            f"{res['wall_s'] / 60:.1f} min of wall time"
        )
        con.print(
            f"RSS client {c['start']:.1f} -> {c['after_first']:.1f} (after flight 1) -> "
            f"{c['end']:.1f} MB (+{c['end'] - c['after_first']:.1f} since flight 1); "
            f"simbridge {s['start']:.1f} -> "
            f"{s['after_first']:.1f} -> {s['end']:.1f} MB (+{s['end'] - s['after_first']:.1f})"
        )
        con.print(
            f"solve median {sv['first']:.3f} ms (flight 1) -> {sv['last']:.3f} ms (last), "
            f"max {sv['max']:.3f}"
        )
        con.print(f"simbridge exit {res['simbridge_exit']}: {res['simbridge_summary']}")
    if args.json:
        text = json.dumps(res, indent=1)
        if args.json == "-":
            print(text)
        else:
            Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
