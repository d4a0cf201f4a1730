"""``offboard-mpc``: fly a mission with an MPC and report how well it tracked."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rich.console import Console

from simbridge.model.config import ConfigError, available

DEFAULT_CONNECT = "udpin:127.0.0.1:14540"
PROBE_S = 3.0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="offboard-mpc",
        description="Quaternion MPC for quadrotors: fly a mission and report the tracking.",
    )
    ap.add_argument("--mission", default="helix", help=f"mission name or YAML path ({', '.join(available('missions'))})")
    ap.add_argument("--controller", default="tracking", help=f"controller name or YAML path ({', '.join(available('controllers'))})")
    ap.add_argument("--control", choices=("rates", "motors"), default="rates",
                    help="rates (default, what a real PX4 accepts): collective thrust + body rates "
                         "(SET_ATTITUDE_TARGET) to the autopilot's rate loop; motors: per-motor commands "
                         "(SET_ACTUATOR_CONTROL_TARGET, simbridge's extension)")
    ap.add_argument("--vehicle", default="paper_quad", help=f"vehicle the controller is built for ({', '.join(available('vehicles'))})")
    ap.add_argument("--plant-vehicle", default=None, help="vehicle config of the simulated plant (default: --vehicle); for model-mismatch runs")
    ap.add_argument("--disturbance", default="none", help=f"disturbance name or YAML path ({', '.join(available('disturbances'))})")
    ap.add_argument("--plant-mass-scale", type=float, default=1.0, help="model mismatch: plant mass x this")
    ap.add_argument("--plant-inertia-scale", type=float, default=1.0, help="model mismatch: plant inertia x this")
    ap.add_argument("--plant-motor-lag-ms", type=float, default=None, help="model mismatch: plant motor time constant (ms)")
    ap.add_argument("--latency-ms", type=float, default=0.0, help="telemetry latency: the controller sees the state this late")
    ap.add_argument("--seed", type=int, default=0, help="seed for every random draw (disturbances)")
    ap.add_argument("--connect", metavar="URL", default=None,
                    help="vehicle to fly, pymavlink-style udpin:HOST:PORT (listen) or udpout:HOST:PORT; "
                         f"default: listen on {DEFAULT_CONNECT} and, if no heartbeat comes within "
                         f"{PROBE_S:g} s, start an embedded simbridge")
    ap.add_argument("--sim", choices=("auto", "embedded", "inprocess"), default="auto",
                    help="auto: --connect, else the default port, else embedded; embedded: always start a "
                         "simbridge child process; inprocess: no sockets, the physics in this process")
    ap.add_argument("--realtime", action="store_true", help="embedded simbridge in real time instead of lockstep")
    ap.add_argument("--speed-factor", type=float, default=1.0, help="embedded simbridge speed factor with --realtime")
    ap.add_argument("--signing-key-file", metavar="PATH", default=None,
                    help="MAVLink 2 signing key (32 raw bytes or 64 hex digits) from this file; default "
                         "$QUATMPC_SIGNING_KEY if set. The embedded simbridge gets the same key")
    ap.add_argument("--signing-key-env", metavar="NAME", default=None,
                    help="read the signing key (hex) from this environment variable instead")
    ap.add_argument("--signing-key", metavar="KEY", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--dt-ms", type=float, default=1.0, help="physics step in ms (RK4, default 1 = 1 kHz)")
    ap.add_argument("--log", metavar="DIR", default=None,
                    help="write a CSV flight log (one row per control step) into DIR, and over MAVLink a .tlog")
    ap.add_argument("--plot", metavar="DIR", default=None,
                    help="write PNG plots like the paper's figures into DIR (needs the plot extra)")
    ap.add_argument("--dashboard", action="store_true",
                    help="live terminal dashboard (drawn by its own process, <= 10 Hz; plain lines if not a TTY)")
    ap.add_argument("--report-json", metavar="PATH", default=None, help="write the report as JSON ('-' for stdout)")
    ap.add_argument("--quiet", action="store_true", help="no table, no progress bar")
    return ap


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["monitor"]:
        return _monitor(argv[1:])
    args = build_parser().parse_args(argv)
    err = Console(stderr=True)
    out = Console()
    try:
        return _run(args, out, err)
    except ConfigError as e:
        print(f"offboard-mpc: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("offboard-mpc: interrupted", file=sys.stderr)
        return 130
    except _flight_error() as e:
        print(f"offboard-mpc: error: {e}", file=sys.stderr)
        return 1


def _monitor(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="offboard-mpc monitor",
                                 description="Read-only live dashboard of any MAVLink vehicle (simbridge or PX4).")
    ap.add_argument("--connect", default="udpin:127.0.0.1:14550",
                    help="where to listen, default the GCS link udpin:127.0.0.1:14550")
    ap.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    args = ap.parse_args(argv)
    from offboard.live import monitor

    try:
        return monitor(args.connect, args.duration)
    except _flight_error() as e:
        print(f"offboard-mpc monitor: error: {e}", file=sys.stderr)
        return 2


def _flight_error():
    from offboard.mavclient import FlightError

    return FlightError


def _run(args, out: Console, err: Console) -> int:
    from offboard.controllers import make_controller
    from offboard.missions import load_mission
    from offboard.runner import fly_inprocess
    from simbridge.disturbances import make_disturbance
    from simbridge.model.vehicle import load_vehicle

    if not (0.05 <= args.dt_ms <= 10.0):
        raise ConfigError("--dt-ms", "", "must be between 0.05 and 10 ms")
    mission = load_mission(args.mission)
    vehicle = load_vehicle(args.vehicle)
    plant = load_vehicle(args.plant_vehicle) if args.plant_vehicle else vehicle
    for flag, v in (("--plant-mass-scale", args.plant_mass_scale), ("--plant-inertia-scale", args.plant_inertia_scale)):
        if not (0.2 <= v <= 5.0):
            raise ConfigError(flag, "", "must be between 0.2 and 5")
    if not (0.0 <= args.latency_ms <= 500.0):
        raise ConfigError("--latency-ms", "", "must be between 0 and 500")
    changes = {}
    if args.plant_mass_scale != 1.0:
        changes["mass_kg"] = plant.mass_kg * args.plant_mass_scale
    if args.plant_inertia_scale != 1.0:
        changes["inertia_kg_m2"] = tuple(i * args.plant_inertia_scale for i in plant.inertia_kg_m2)
    if args.plant_motor_lag_ms is not None:
        if not (0.0 <= args.plant_motor_lag_ms <= 500.0):
            raise ConfigError("--plant-motor-lag-ms", "", "must be between 0 and 500")
        changes["motor_time_constant_s"] = args.plant_motor_lag_ms / 1e3
    if changes:
        plant = plant.with_changes(**changes)
    controller = make_controller(args.controller, vehicle, args.control)
    disturbance = make_disturbance(args.disturbance, plant, args.seed)
    dist_name = Path(args.disturbance).stem

    if args.signing_key is not None:
        raise ConfigError("--signing-key", "", "a key on the command line is visible to every user (ps, shell "
                          "history); use --signing-key-file PATH or --signing-key-env NAME")
    if args.signing_key_file is not None and args.signing_key_env is not None:
        raise ConfigError("--signing-key-file and --signing-key-env", "", "give one of them")
    if args.sim == "inprocess" and (args.signing_key_file or args.signing_key_env):
        raise ConfigError("--signing-key-file/--signing-key-env", "", "no MAVLink link with --sim inprocess")
    if args.sim == "inprocess" and args.connect:
        raise ConfigError("--connect", "", "cannot be used with --sim inprocess")
    base = f"{mission.name}-{controller.name}-{args.control}-{dist_name}-s{args.seed}"
    log_dir = Path(args.log) if args.log else None
    if args.sim != "inprocess":
        if changes or args.plant_vehicle or args.latency_ms:
            raise ConfigError("--plant-*/--latency-ms", "", "model-mismatch options are for --sim inprocess")
        return _run_mavlink(args, out, err, mission, vehicle, controller, dist_name, base, log_dir)
    dash, hook = _dashboard_hook(args, mission, controller, vehicle)
    show_progress = not args.quiet and err.is_terminal and dash is None
    if show_progress:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        with Progress(
            TextColumn(f"{mission.name} · {controller.name}"),
            BarColumn(),
            TextColumn("{task.percentage:>5.1f} %"),
            TimeElapsedColumn(),
            console=err,
            transient=True,
        ) as bar:
            task = bar.add_task("fly", total=1.0)
            flight = fly_inprocess(
                mission, controller, plant, disturbance, seed=args.seed, dt_s=args.dt_ms / 1e3,
                disturbance_name=dist_name, progress=lambda f: bar.update(task, completed=f),
                latency_s=args.latency_ms / 1e3, keep_records=bool(args.log or args.plot), on_step=hook,
            )
    else:
        flight = fly_inprocess(
            mission, controller, plant, disturbance, seed=args.seed, dt_s=args.dt_ms / 1e3,
            disturbance_name=dist_name, latency_s=args.latency_ms / 1e3, keep_records=bool(args.log or args.plot), on_step=hook,
        )
    if dash is not None:
        dash.close()
    report = flight.report
    if log_dir is not None:
        from offboard.logs import write_flight_csv

        csv_path = log_dir / f"{base}.csv"
        write_flight_csv(csv_path, flight)
        report["log_csv"] = str(csv_path)
    _plots(args, report, flight, controller, vehicle, base)
    return _output(args, out, report, 0)


def _dashboard_hook(args, mission, controller, vehicle, link_based: bool = False):
    if not args.dashboard:
        return None, None
    from collections import deque

    from offboard import dashboard as db
    from offboard.live import LiveDashboard, RateMeter, link_snapshot

    from simbridge.model.thrust_curve import ThrustCurve

    dash = LiveDashboard()
    hist: deque = deque(maxlen=500)
    curve = ThrustCurve.for_vehicle(vehicle)
    meter = RateMeter()

    def hook(t_s, x, ref_point, cmd, link=None):
        hist.append(cmd.solve_time_s * 1e3)
        if not dash.due():
            return
        snap = db.from_control(t_s, x, ref_point.pos, cmd, vehicle=vehicle, mission=mission.name,
                               progress=max(0.0, t_s) / mission.duration_s, controller=controller,
                               solve_history_ms=list(hist), mode="OFFBOARD (in-process)")
        if link is not None:  # vehicle and link health from the MAVLink side
            import dataclasses
            import time as _t

            from offboard.flight.state import thr_mdl_fac

            now = _t.monotonic()
            ls = link_snapshot(link, rates_hz=meter.update(link.stats.rx_by_type, now), now=now,
                               pos_ned_m=snap.pos_ned_m)
            snap = dataclasses.replace(snap, mode=ls.mode, armed=ls.armed, system_status=ls.system_status,
                                       failsafe=ls.failsafe, stream_rates_hz=ls.stream_rates_hz,
                                       packets_lost=ls.packets_lost, heartbeat_age_s=ls.heartbeat_age_s)
            if snap.motor_speeds is None:  # over MAVLink: the vehicle's own outputs
                fac = thr_mdl_fac(link.params)
                speeds = link.motor_speeds(curve if fac == 0.0 else ThrustCurve.for_vehicle(vehicle, fac))
                if speeds is not None:
                    snap = dataclasses.replace(snap, motor_speeds=speeds)
        dash.push(snap)

    return dash, hook


def _plots(args, report, flight, controller, vehicle, base) -> None:
    if not args.plot:
        return
    try:
        from offboard.controllers.paper import PaperMPC
        from offboard.plots import columns_from_records, plot_flight
    except ImportError:
        raise ConfigError("--plot", "", "needs matplotlib: pip install 'quatmpc[plot]'") from None
    paths = plot_flight(columns_from_records(flight.records), Path(args.plot), vehicle, base,
                        convention="paper" if isinstance(controller, PaperMPC) else None,
                        rate_limit_rad_s=getattr(controller, "rate_lim", None),
                        thrust_min=getattr(controller, "thr_min", 0.0))
    report["plots"] = [str(p) for p in paths]


def _output(args, out: Console, report: dict, code: int) -> int:
    from offboard.report import render, to_json

    if not args.quiet:
        out.print(render(report))
    if args.report_json:
        text = to_json(report)
        if args.report_json == "-":
            print(text)
        else:
            Path(args.report_json).write_text(text + "\n", encoding="utf-8")
    if not report["completed"]:
        print(f"offboard-mpc: mission not completed: {report['abort_reason']}", file=sys.stderr)
        return code or 1
    return code


def _run_mavlink(args, out, err, mission, vehicle, controller, dist_name, base, log_dir) -> int:
    from offboard.mavclient import EmbeddedSim, MavlinkFlight, Tlog, UdpTransport, probe_heartbeat

    from simbridge.protocol.signing import SigningKeyError, load_key

    try:
        key = load_key(args.signing_key_file, args.signing_key_env)
    except SigningKeyError as e:
        flag = "--signing-key-file " if args.signing_key_file is not None else ""
        raise ConfigError(flag + e.where, "", e.message) from None
    sim = None
    url = args.connect
    if url is None and args.sim == "auto" and probe_heartbeat(DEFAULT_CONNECT, PROBE_S):
        url = DEFAULT_CONNECT
    lockstep = False
    if url is None:  # embedded: our socket first, then the child sends its API link to it
        transport = UdpTransport("udpin:127.0.0.1:0")
        lockstep = not args.realtime
        try:
            sim = EmbeddedSim(transport.port, vehicle=args.vehicle, disturbance=args.disturbance, seed=args.seed,
                              lockstep=lockstep, speed_factor=args.speed_factor, signing_key=key)
        except BaseException:
            transport.close()
            raise
    else:
        transport = UdpTransport(url)
    tlog = Tlog(log_dir / f"{base}.tlog") if log_dir else None
    dash, hook = _dashboard_hook(args, mission, controller, vehicle)
    try:
        flight = _with_progress(args, err, mission, controller, lambda progress: MavlinkFlight(
            transport, mission, controller, vehicle, lockstep=lockstep, disturbance_name=dist_name,
            seed=args.seed, progress=progress, tlog=tlog, keep_records=bool(args.plot), on_step=hook,
            csv_path=(log_dir / f"{base}.csv") if log_dir else None, signing_key=key).run(),
            quiet=dash is not None)
    finally:
        if dash is not None:
            dash.close()
        if tlog:
            tlog.close()
        transport.close()
        if sim is not None:
            sim.stop()
    (flight, code) = flight
    report = flight.report
    report["embedded_sim"] = sim is not None
    if tlog:
        report["log_tlog"] = str(log_dir / f"{base}.tlog")
    _plots(args, report, flight, controller, vehicle, base)
    return _output(args, out, report, code)


def _with_progress(args, err, mission, controller, fn, quiet: bool = False):
    if args.quiet or quiet or not err.is_terminal:
        return fn(None)
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn(f"{mission.name} · {controller.name}"), BarColumn(),
                  TextColumn("{task.percentage:>5.1f} %"), TimeElapsedColumn(), console=err,
                  transient=True) as bar:
        task = bar.add_task("fly", total=1.0)
        return fn(lambda f: bar.update(task, completed=f))


if __name__ == "__main__":
    sys.exit(main())
