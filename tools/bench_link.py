#!/usr/bin/env python3
"""The cost of a lockstep tick on each side of the link (issue 14 items 1 and 2): a
``simbridge --lockstep`` started by hand and ``offboard-mpc --connect`` flying a mission
against it, as two processes, so that each side's CPU is its own. Prints per tick (one 10 ms
quantum): wall time, the vehicle's CPU (all of it, and "of it flying": without its start-up,
imports and set-up until it listens, ~0.1 ms a tick of a 56 s flight) and the client's CPU
(medians). Asserts nothing.

CPU time is what to compare on a shared machine: in lockstep the two processes take turns,
so wall time is their CPU plus every wait for a core; CPU time grows under load too (caches),
but far less. With ``--profile DIR`` both processes run under cProfile timed by their CPU
clock (``tools.cpuprof``; ``DIR/<run>-vehicle.prof``, ``-client.prof``, open them with
``python -m pstats``) and the table splits each side's profiled CPU into layers (physics,
autopilot, codec, sockets and event loop, controller, flight logic); cProfile slows small
functions the most, so read those as shares, not times.

    python -m tools.bench_link [--repeats 3] [--runs paper/motors,tracking/rates]
                               [--mission helix] [--profile DIR]
    python -m tools.bench_link --micro [--ticks 2000]
    python -m tools.bench_link --vehicle [--ticks 2000]

``--vehicle``: the vehicle alone, in one process, no socket: a ``VehicleCore``'s lockstep
quantum on a position setpoint (the whole cascade) and on a motors setpoint, CPU per quantum,
the best of 5 blocks; run it from two trees to compare them.

``--micro``: the link alone, in one process, on a loopback socket pair: the vehicle's answers
to 2000 lockstep ticks (a real ``VehicleCore``'s, recorded once) encoded, sent, received and
decoded, the way before issue 14 (a datagram per message, pymavlink's byte parser) against
now (a datagram per tick, each frame straight to ``MAVLink.decode``); CPU per tick, the best
of 7 interleaved blocks (the best is what a shared machine disturbs least).
"""

from __future__ import annotations

import argparse
import json
import os
import pstats
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from simbridge.spawn import free_udp_port, spawn

ROOT = Path(__file__).resolve().parent.parent
CLK_TCK = os.sysconf("SC_CLK_TCK")
QUANTUM_S = 0.01  # simbridge's default lockstep quantum
STOPPED = re.compile(r"stopped at t=([0-9.]+) s")
# profile layers: the first whose pattern is in a function's file (or name) wins
LAYERS = (
    ("wait", ("select.epoll", "select.select", "method 'poll'")),  # the other side's turn
    ("physics", ("simbridge/physics", "simbridge/model/", "simbridge/disturbances")),
    ("autopilot", ("simbridge/autopilot/", "simbridge/core.py", "simbridge/sensors")),
    ("codec", ("pymavlink", "simbridge/protocol/", "fastcrc")),
    ("sockets, event loop", ("asyncio", "selectors", "socket", "simbridge/udp", "endpoint.py")),
    ("controller", ("offboard/controllers/", "osqp", "scipy")),
    ("link (client)", ("offboard/link.py", "offboard/mavclient.py", "flight/exchange.py")),
    ("flight logic", ("offboard/",)),
)


def cpu_s_of(pid: int) -> float:
    """user + system CPU of a running process so far (Linux ``/proc``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def python_m(module: str, prof: Path | None) -> list[str]:
    if prof is None:
        return [sys.executable, "-m", module]
    return [sys.executable, "-m", "tools.cpuprof", str(prof), "-m", module]  # a CPU clock


def fly(mission: str, ctrl: str, control: str, prof_dir: Path | None, tag: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    vprof = None if prof_dir is None else prof_dir / f"{tag}-vehicle.prof"
    cprof = None if prof_dir is None else prof_dir / f"{tag}-client.prof"
    port = free_udp_port()
    cmd = python_m("simbridge", vprof)
    sim = spawn(lockstep=True, api_port=port, command=cmd, env=env, cwd=ROOT)
    boot_cpu_s = cpu_s_of(sim.proc.pid)  # its imports and set-up: not a tick's
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "r.json"
        argv = [*python_m("offboard", cprof), "--connect", sim.connect_url, "--quiet"]
        argv += ["--mission", mission, "--controller", ctrl, "--control", control]
        t0 = time.perf_counter()
        client = subprocess.Popen(
            [*argv, "--report-json", str(out)],
            cwd=ROOT,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        _, status, usage = os.wait4(client.pid, 0)
        client.returncode = os.waitstatus_to_exitcode(status)
        wall_s = time.perf_counter() - t0
        vehicle_cpu_s = cpu_s_of(sim.proc.pid)
        rc, rest = sim.stop()
        if not out.exists():
            raise SystemExit(f"flight failed: {client.stderr.read().decode().strip()}")
        report = json.loads(out.read_text())
    m = STOPPED.search(rest)
    if rc != 0 or m is None:
        raise SystemExit(f"simbridge exited {rc}: {rest.strip()}")
    ticks = round(float(m.group(1)) / QUANTUM_S)
    return {
        "ticks": ticks,
        "wall_ms": wall_s / ticks * 1e3,
        "vehicle_us": vehicle_cpu_s / ticks * 1e6,
        "vehicle_flight_us": (vehicle_cpu_s - boot_cpu_s) / ticks * 1e6,
        "client_us": (usage.ru_utime + usage.ru_stime) / ticks * 1e6,
        "rtf": report["realtime_factor"],
        "rmse_mm": report["rmse_m"]["norm"] * 1e3,
    }


def layers(prof: Path, ticks: int) -> dict[str, float]:
    """Profiled time per layer, µs per tick (each function's own time, ``tottime``)."""
    out = dict.fromkeys([name for name, _ in LAYERS] + ["other"], 0.0)
    for (file, _line, func), (_cc, _nc, tt, _ct, _callers) in pstats.Stats(str(prof)).stats.items():
        where = f"{file} {func}"
        name = next((n for n, pats in LAYERS if any(p in where for p in pats)), "other")
        out[name] += tt / ticks * 1e6
    return out


def recorded_ticks(n: int) -> list[list]:
    """The API link's messages of ``n`` lockstep quanta of a vehicle on the ground, its streams
    set as offboard-mpc sets them in lockstep (``FlightExchange``'s stream setup: ODOMETRY,
    the estimator's health, the unused high-rate streams off)."""
    from pymavlink.dialects.v20 import common as M

    from offboard.flight.exchange import HEALTH_INTERVALS_US, TWO_STREAMS, UNUSED_STREAMS
    from simbridge.core import API, CoreConfig, VehicleCore
    from simbridge.model.vehicle import load_vehicle

    core = VehicleCore(CoreConfig(vehicle=load_vehicle("paper_quad")))
    core.advance(0)
    want = {M.MAVLINK_MSG_ID_ODOMETRY: -1} | dict.fromkeys((*TWO_STREAMS, *UNUSED_STREAMS), -1)
    for mid, interval in (want | HEALTH_INTERVALS_US).items():
        core.streams.cmd_set_message_interval(API, [mid, interval, 0, 0, 0, 0, 0], [])
    return [[m for link, m in core.lockstep_quantum() if link == API] for _ in range(n)]


def micro(ticks: list[list], batched: bool) -> float:
    """CPU seconds per tick of encode + send + receive + decode over loopback UDP."""
    import socket

    from simbridge.protocol.codec import LinkCodec
    from simbridge.udp import pack_datagrams

    tx, rx = (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM),
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM),
    )
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    dest = rx.getsockname()
    enc, dec = LinkCodec(1, 1), LinkCodec(255, 190)
    if not batched:  # as before: every datagram through pymavlink's parser
        dec._decode_frames = lambda data: None
    got = 0
    t0 = time.process_time()
    for msgs in ticks:
        frames = [enc.encode(m) for m in msgs]
        for d in pack_datagrams(frames) if batched else frames:
            tx.sendto(d, dest)
        while True:
            try:
                data = rx.recv(65535)
            except BlockingIOError:
                break
            got += len(dec.decode(data).messages)
    dt = time.process_time() - t0
    tx.close()
    rx.close()
    if got != sum(len(m) for m in ticks):
        raise RuntimeError(f"micro: {got} messages decoded of {sum(len(m) for m in ticks)}")
    return dt / len(ticks)


def main_micro(n: int) -> int:
    ticks = recorded_ticks(n)
    per = sum(len(m) for m in ticks) / n
    best = {False: float("inf"), True: float("inf")}
    for _ in range(7):
        for batched in (False, True):
            best[batched] = min(best[batched], micro(ticks, batched))
    t = Table(title=f"the link alone: {per:.2f} messages per tick, CPU per tick (best of 7)")
    for c in ("path", "datagrams per tick", "µs per tick"):
        t.add_column(c, justify="left" if c == "path" else "right")
    before = f"{best[False] * 1e6:.1f}"
    t.add_row("before: a datagram per message, byte parser", f"{per:.2f}", before)
    t.add_row("now: a datagram per tick, frame decode", "1.00", f"{best[True] * 1e6:.1f}")
    t.add_row("ratio now / before", "", f"{best[True] / best[False]:.2f}")
    Console(width=150).print(t)
    return 0


def vehicle_block(n: int, control: str, seed_ticks: int = 600) -> tuple[float, float]:
    """CPU seconds per lockstep quantum of a ``VehicleCore`` alone, and with its answers
    encoded (no socket): armed in OFFBOARD on a position setpoint, then ``n`` quanta of one
    setpoint a quantum as a lockstep client sends: ``position`` a 2 m circle (the whole
    cascade runs), ``motors`` a hover by SET_ACTUATOR_CONTROL_TARGET (a vertical PD on the
    collective: what the vehicle does for the MPC in motors mode). The vehicle's own tick,
    what ``--vehicle`` compares between trees."""
    import math

    from pymavlink.dialects.v20 import common as M

    from offboard.flight.exchange import HEALTH_INTERVALS_US, TWO_STREAMS, UNUSED_STREAMS
    from simbridge.core import API, CoreConfig, VehicleCore
    from simbridge.model.vehicle import load_vehicle
    from simbridge.protocol.codec import LinkCodec

    core = VehicleCore(CoreConfig(vehicle=load_vehicle("paper_quad")))
    core.announce_lockstep(True)
    want = {M.MAVLINK_MSG_ID_ODOMETRY: -1} | dict.fromkeys((*TWO_STREAMS, *UNUSED_STREAMS), -1)
    for mid, interval in (want | HEALTH_INTERVALS_US).items():
        core.streams.cmd_set_message_interval(API, [mid, interval, 0, 0, 0, 0, 0], [])
    mav, wire, enc = M.MAVLink(None, 255, 190), LinkCodec(0, 0), LinkCodec(1, 1)

    def send(msg):
        core.receive(API, wire.decode(msg.pack(mav)).messages[0])

    def setpoint(k: int):
        if k and control == "motors":
            x = core.x
            u = min(1.0, max(0.0, hover_u + 0.05 * (float(x[2]) + 2.0) + 0.05 * float(x[5])))
            send(M.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [u] * 4 + [0.0] * 4))
            return
        a = 2 * math.pi * k / 800  # one lap in 8 s
        x, y, vx, vy = 2 * math.cos(a) - 2, 2 * math.sin(a), -1.57 * math.sin(a), 1.57 * math.cos(a)
        send(
            M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x9C0 if k else 0x9F8,
                x if k else 0.0, y, -2.0, vx, vy, 0, 0, 0, 0, 0, 0
            )
        )  # fmt: skip

    setpoint(0)
    send(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    send(M.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
    for _ in range(seed_ticks):  # take off and settle on the circle's start
        setpoint(0)
        core.lockstep_quantum()
    hover_u = sum(core.motor_u) / 4
    t0 = time.process_time()
    for k in range(n):
        setpoint(k + 1)
        core.lockstep_quantum()
    bare = (time.process_time() - t0) / n
    t0 = time.process_time()
    for k in range(n, 2 * n):
        setpoint(k + 1)
        for _link, m in core.lockstep_quantum():
            enc.encode(m)
    coded = (time.process_time() - t0) / n
    if core.mode.label != "Offboard" or not -2.5 < float(core.x[2]) < -1.5:
        raise RuntimeError(f"--vehicle: not flying the circle ({core.mode.label}, {core.x[:3]})")
    return bare, coded


def main_vehicle(n: int) -> int:
    for control in ("position", "motors"):
        best = [float("inf"), float("inf")]
        for _ in range(5):
            best = [min(a, b) for a, b in zip(best, vehicle_block(n, control))]
        print(
            f"vehicle alone, {control}, CPU per 10 ms quantum (best of 5 blocks of {n}): "
            f"core {best[0] * 1e6:.1f} µs, core + encode {best[1] * 1e6:.1f} µs"
        )
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--runs", default="paper/motors,tracking/motors,tracking/rates")
    ap.add_argument("--mission", default="helix")
    ap.add_argument("--profile", type=Path, default=None, metavar="DIR")
    ap.add_argument("--micro", action="store_true", help="the link alone, in one process")
    ap.add_argument("--vehicle", action="store_true", help="the vehicle's tick alone, in-process")
    ap.add_argument("--ticks", type=int, default=2000, help="--micro/--vehicle: ticks per block")
    args = ap.parse_args()
    if args.micro:
        return main_micro(args.ticks)
    if args.vehicle:
        return main_vehicle(args.ticks)
    runs = [tuple(r.split("/")) for r in args.runs.split(",")]
    if any(len(r) != 2 for r in runs):
        print(f"bench_link: --runs {args.runs!r}: expected CONTROLLER/CONTROL,...", file=sys.stderr)
        return 2
    if args.profile is not None:
        args.profile.mkdir(parents=True, exist_ok=True)
    con = Console(width=150)
    t = Table(title=f"lockstep {args.mission}, per 10 ms tick (medians of {args.repeats})")
    cols = ("run", "ticks", "wall ms", "vehicle CPU µs", "of it flying", "client CPU µs", "RTF")
    for c in (*cols, "RMSE mm"):
        t.add_column(c, justify="left" if c == "run" else "right")
    profiles = []
    for ctrl, control in runs:
        rs = []
        for k in range(args.repeats):
            con.print(f"  {ctrl}/{control} {k + 1}/{args.repeats}", style="dim")
            tag = f"{ctrl}-{control}-{k}"
            rs.append(fly(args.mission, ctrl, control, args.profile, tag))
            if args.profile is not None:
                profiles.append((f"{ctrl}/{control} {k + 1}", tag, rs[-1]["ticks"]))

        def med(key, rs=rs):  # rs bound now: this run's repeats
            return statistics.median(r[key] for r in rs)

        t.add_row(
            f"{ctrl}/{control}",
            str(rs[0]["ticks"]),
            f"{med('wall_ms'):.3f}",
            f"{med('vehicle_us'):.0f}",
            f"{med('vehicle_flight_us'):.0f}",
            f"{med('client_us'):.0f}",
            f"{med('rtf'):.1f}",
            f"{med('rmse_mm'):.2f}",
        )
    con.print(t)
    if profiles:
        names = [name for name, _ in LAYERS] + ["other"]
        p = Table(title="profiled CPU per tick by layer, µs (cProfile: shares, not times)")
        p.add_column("run")
        p.add_column("side")
        for n in names:
            p.add_column(n, justify="right")
        for label, tag, ticks in profiles:
            for side in ("vehicle", "client"):
                lay = layers(args.profile / f"{tag}-{side}.prof", ticks)
                p.add_row(label, side, *(f"{lay[n]:.0f}" for n in names))
        con.print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
