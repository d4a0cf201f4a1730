"""``offboard-mpc``: fly a mission with an MPC and report how well it tracked."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rich.console import Console

from simbridge.config import ConfigError, available


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="offboard-mpc",
        description="Quaternion MPC for quadrotors: fly a mission and report the tracking.",
    )
    ap.add_argument("--mission", default="helix", help=f"mission name or YAML path ({', '.join(available('missions'))})")
    ap.add_argument("--controller", default="paper", help=f"controller name or YAML path ({', '.join(available('controllers'))})")
    ap.add_argument("--control", choices=("motors", "rates"), default="motors",
                    help="motors: per-motor commands; rates: collective thrust + body rates to the autopilot's rate loop")
    ap.add_argument("--vehicle", default="paper_quad", help=f"vehicle the controller is built for ({', '.join(available('vehicles'))})")
    ap.add_argument("--plant-vehicle", default=None, help="vehicle config of the simulated plant (default: --vehicle); for model-mismatch runs")
    ap.add_argument("--disturbance", default="none", help=f"disturbance name or YAML path ({', '.join(available('disturbances'))})")
    ap.add_argument("--plant-mass-scale", type=float, default=1.0, help="model mismatch: plant mass x this")
    ap.add_argument("--plant-inertia-scale", type=float, default=1.0, help="model mismatch: plant inertia x this")
    ap.add_argument("--plant-motor-lag-ms", type=float, default=None, help="model mismatch: plant motor time constant (ms)")
    ap.add_argument("--latency-ms", type=float, default=0.0, help="telemetry latency: the controller sees the state this late")
    ap.add_argument("--seed", type=int, default=0, help="seed for every random draw (disturbances)")
    ap.add_argument("--sim", choices=("inprocess",), default="inprocess", help="simulation path: inprocess = no sockets, the physics in this process")
    ap.add_argument("--dt-ms", type=float, default=1.0, help="physics step in ms (RK4, default 1 = 1 kHz)")
    ap.add_argument("--log", metavar="DIR", default=None, help="write a CSV flight log (one row per control step) into DIR")
    ap.add_argument("--report-json", metavar="PATH", default=None, help="write the report as JSON ('-' for stdout)")
    ap.add_argument("--quiet", action="store_true", help="no table, no progress bar")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    err = Console(stderr=True)
    out = Console()
    try:
        return _run(args, out, err)
    except ConfigError as e:
        print(f"offboard-mpc: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        err.print("offboard-mpc: interrupted", markup=False)
        return 130


def _run(args, out: Console, err: Console) -> int:
    from offboard.controllers import make_controller
    from offboard.missions import load_mission
    from offboard.report import render, to_json
    from offboard.runner import fly_inprocess
    from simbridge.disturbances import make_disturbance
    from simbridge.vehicle import load_vehicle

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

    show_progress = not args.quiet and err.is_terminal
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
                latency_s=args.latency_ms / 1e3, keep_records=bool(args.log),
            )
    else:
        flight = fly_inprocess(
            mission, controller, plant, disturbance, seed=args.seed, dt_s=args.dt_ms / 1e3,
            disturbance_name=dist_name, latency_s=args.latency_ms / 1e3, keep_records=bool(args.log),
        )
    report = flight.report
    if args.log:
        from offboard.logs import write_flight_csv

        csv_path = Path(args.log) / f"{mission.name}-{controller.name}-{args.control}-{dist_name}-s{args.seed}.csv"
        write_flight_csv(csv_path, flight)
        report["log_csv"] = str(csv_path)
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
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
