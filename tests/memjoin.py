"""The client's flight sequence joined to the vehicle core in memory: no socket, no wall
clock. What makes lockstep exact is testable here: same seed, same report, to the tick.

The vehicle side is built as ``python -m simbridge --lockstep`` builds it
(``simbridge.cli.make_bridge``) and started as ``simbridge.udp._run_lockstep`` starts it
(``advance(0)``, then one keepalive at the frozen time). The API link's datagrams go to the
client, the GCS link's nowhere (nobody listens there in an embedded flight). The wall-clock
idle keepalives of the UDP adapter are left out: in lockstep they only repeat what was sent
at the frozen time. A "wall clock" exists only for the client's timeouts: it stands still
while anything is in flight and jumps to the client's deadline when nothing is.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

if __name__ == "__main__":  # run as a script: the repository root, for tools
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import tools.kernels  # noqa: E402,F401  (before numpy: the goldens' kernels)
from offboard.controllers import make_controller
from offboard.flight.plan import Flight
from offboard.flight.sequence import FlightSequence
from offboard.missions import Mission, load_mission
from offboard.report import to_json
from simbridge.core import API, CoreConfig, VehicleCore
from simbridge.disturbances import make_disturbance
from simbridge.endpoint import VehicleEndpoint
from simbridge.model.vehicle import load_vehicle
from simbridge.simconfig import SimConfig


def vehicle_endpoint(
    vehicle, *, seed: int, disturbance: str, lockstep_step_ms: int = 10
) -> VehicleEndpoint:
    sim = SimConfig()
    cfg = CoreConfig(
        vehicle=vehicle,
        sysid=1,
        home_lat_deg=sim.home_lat_deg,
        home_lon_deg=sim.home_lon_deg,
        home_alt_m=sim.home_alt_m,
        lockstep_step_us=lockstep_step_ms * 1000,
        seed=seed,
        telemetry=sim.telemetry,
        disturbance=make_disturbance(disturbance, vehicle, seed),
    )
    return VehicleEndpoint(VehicleCore(cfg), lockstep=True)


def join(
    seq: FlightSequence,
    ep: VehicleEndpoint,
    *,
    startup_keepalive: bool = True,
    keepalive_before_each: bool = False,
) -> tuple[Flight, int]:
    """Fly ``seq`` against ``ep`` until the flight is over. ``startup_keepalive=False``: the
    client missed the vehicle's start-up messages (it started late); ``keepalive_before_each``:
    the worst timing of the UDP adapter's wall-clock keepalives, one at the frozen time before
    the vehicle takes in each of the client's datagrams."""
    core = ep.core
    start = core.advance(0) + core.keepalive()
    if not startup_keepalive:  # what came next: the UDP adapter's wall-clock HEARTBEAT
        start = core.heartbeat()
    inbox = [ep.encode(link, m) for link, m in start if link == API]
    clock = 0.0
    seq.start(clock)
    idle_keepalive = False  # the UDP adapter's once the client went quiet
    while not seq.done:
        for d in seq.outgoing():
            out = core.keepalive() if keepalive_before_each else []
            reply = ep.on_datagram(API, d)
            idle_keepalive = idle_keepalive and not reply.setpoint_accepted
            out += reply.out
            inbox += [ep.encode(link, m) for link, m in out if link == API]
        if inbox:
            batch, inbox = inbox, []
            seq.receive(batch, clock)
        elif not idle_keepalive and seq.deadline_s - clock > 1.0:
            # the client waits without streaming (e.g. for an ACK or a mode): the UDP adapter
            # sends its wall-clock keepalive at the frozen time within a wall second
            # (simbridge/udp.py, LOCKSTEP_IDLE_S), which shows the current mode
            idle_keepalive = True
            inbox = [ep.encode(link, m) for link, m in core.keepalive() if link == API]
        else:  # nothing in flight: the client's wait times out
            clock = max(clock, seq.deadline_s)
            seq.poll(clock)
    return seq.result()


def fly(
    mission: str | Mission,
    controller: str,
    control: str,
    *,
    seed: int = 0,
    disturbance: str = "none",
    vehicle: str = "paper_quad",
    **join_kw,
) -> tuple[Flight, int]:
    """As ``offboard-mpc --sim embedded`` (lockstep) flies it, in memory."""
    v = load_vehicle(vehicle)
    m = load_mission(mission) if isinstance(mission, str) else mission
    seq = FlightSequence(
        m,
        make_controller(controller, v, control),
        v,
        lockstep=True,
        disturbance_name=disturbance,
        seed=seed,
    )
    return join(seq, vehicle_endpoint(v, seed=seed, disturbance=disturbance), **join_kw)


def report(mission, controller: str, control: str, **kw) -> dict:
    """The report as the CLI writes it (JSON) for an embedded flight, with its exit code."""
    flight, code = fly(mission, controller, control, **kw)
    return dict(json.loads(to_json(dict(flight.report, embedded_sim=True))), exit_code=code)


def main(argv: list[str] | None = None) -> int:
    """``python tests/memjoin.py [-k NAME]``: each golden flight over UDP (``tools.golden.fly``,
    ``offboard-mpc --sim embedded``) and in memory (``report``), both written as
    ``tools.golden --write`` writes them and compared byte for byte, with each one's CPU
    seconds (docs/benchmarks.md "Test suite", 2026-12-25)."""
    import argparse
    import resource
    import time

    from tools.golden import FLIGHTS, comparable, fly, name

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("-k", default="", help="only flights whose name contains this")
    args = ap.parse_args(argv)

    def children_cpu() -> float:
        c = resource.getrusage(resource.RUSAGE_CHILDREN)
        return c.ru_utime + c.ru_stime

    differ = 0
    for f in (f for f in FLIGHTS if args.k in name(f)):
        c0 = children_cpu()
        udp = json.dumps(fly(f), indent=1, sort_keys=True)
        c_udp = children_cpu() - c0
        c0 = time.process_time()
        mem = json.dumps(comparable(report(*f)), indent=1, sort_keys=True)
        c_mem = time.process_time() - c0
        differ += udp != mem
        print(
            f"{'SAME' if udp == mem else 'DIFF'} {name(f)}  CPU s: UDP {c_udp:.2f}, "
            f"in memory {c_mem:.2f}",
            flush=True,
        )
    print(f"{differ} of the flights differ")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
