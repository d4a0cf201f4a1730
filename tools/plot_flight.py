#!/usr/bin/env python3
"""Plot a flight log (CSV or .tlog from ``offboard-mpc --log DIR``) or a campaign CSV as PNGs.

    python -m tools.plot_flight LOG.csv [--out DIR] [--vehicle paper_quad] [--controller NAME]
    python -m tools.plot_flight LOG.tlog [--out DIR] [--mission NAME|PATH] [--vehicle paper_quad]
    python -m tools.plot_flight --campaign out/campaign.csv [--out DIR]

A flight writes path3d.png, error.png, effort.png and motors.png into DIR (default: a folder
named after the log, beside it); a campaign writes DIR/campaign.png (default: beside the CSV).
Prints each PNG's path. A file that cannot be plotted: one line on stderr, exit 2.

A ``.tlog`` is read by ``offboard.tlog.read_tlog``: states, the setpoints the client sent and
the vehicle's motor outputs. It carries no reference; the mission (``--mission``, default
from the file name) recomputes it by replaying the client's flight plan. When the mission
cannot be found there is no error.png, and stderr says so (exit 0: the other figures are
written). Effort from a tlog is the wrench the sent motor commands produce (G W^2).

The log does not name its controller; the file name ``offboard-mpc`` gives it does
(``MISSION-CONTROLLER-CONTROL-DISTURBANCE-sSEED.csv``). The controller's config supplies the
rates-interface limits (rate limit, minimum thrust) for the bounds; ``--controller`` overrides.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from simbridge.model.config import ConfigError, open_config

LOG_NAME = re.compile(
    r"^(?P<mission>[^-]+)-(?P<controller>.+)-(?P<control>motors|rates)-"
    r"(?P<disturbance>.+)-s(?P<seed>\d+)$"
)


def controller_from_name(path: Path) -> str | None:
    m = LOG_NAME.match(path.stem)
    return m.group("controller") if m else None


def rates_limits(controller: str | None) -> tuple[float | None, float]:
    """(rate_limit_rad_s, thrust_min) from the controller's config, as TrackingMPC reads them."""
    if controller is None:
        return None, 0.0
    try:
        r = open_config("controllers", controller)
        if r.string("type", "") == "paper":
            return None, 0.0
        rl = r.sub("rates_interface", {})
        return (
            rl.number("rate_limit_rad_s", 6.0, gt=0.0),
            rl.number("thrust_min", 0.02, ge=0.0, le=1.0),
        )
    except ConfigError:
        return None, 0.0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="plot_flight.py", description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "log", nargs="?", type=Path, help="flight log .csv or .tlog (offboard-mpc --log DIR)"
    )
    ap.add_argument(
        "--campaign", type=Path, metavar="CSV", help="campaign CSV (tools/campaign.py --csv)"
    )
    ap.add_argument("--out", type=Path, metavar="DIR", help="output folder")
    ap.add_argument(
        "--mission",
        default=None,
        help="tlog only: the mission flown, to recompute the reference (default: from the "
        "log's file name)",
    )
    ap.add_argument(
        "--vehicle", default="paper_quad", help="vehicle for the bounds (default %(default)s)"
    )
    ap.add_argument(
        "--controller",
        default=None,
        help="controller name (default: from the log's file name); 'paper' selects "
        "the paper's u (tau/l) units",
    )
    ap.add_argument("--dpi", type=int, default=100, help="PNG resolution (default %(default)s)")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.log is None and args.campaign is None:
        ap.error("give a LOG.csv or --campaign CSV")
    try:
        import matplotlib  # noqa: F401  (the `plot` extra; offboard.plots imports it lazily)

        from offboard.plots import PlotError, plot_campaign, plot_flight
    except ImportError as e:
        print(f"plot_flight.py: error: {e} (pip install 'quatmpc[plot]')", file=sys.stderr)
        return 2
    written: list[Path] = []
    try:
        if args.log is not None:
            written += _flight(args, plot_flight)
        if args.campaign is not None:
            out = (args.out or args.campaign.parent) / "campaign.png"
            written.append(plot_campaign(args.campaign, out, dpi=args.dpi))
    except (PlotError, ConfigError) as e:
        print(f"plot_flight.py: error: {e}", file=sys.stderr)
        return 2
    for p in written:
        print(p)
    return 0


def _is_campaign(path: Path) -> bool:
    try:
        with open(path, encoding="utf-8") as f:
            return "rmse_m.norm" in f.readline()
    except (OSError, UnicodeDecodeError):
        return False


def mission_from_name(path: Path) -> str | None:
    m = LOG_NAME.match(path.stem)
    return m.group("mission") if m else None


def _tlog(args, plot_flight) -> list[Path]:
    from offboard.missions import load_mission
    from offboard.plots import PlotError, unavailable
    from offboard.tlog import TlogError, read_tlog
    from simbridge.model.vehicle import load_vehicle

    path: Path = args.log
    vehicle = load_vehicle(args.vehicle)
    name = args.mission or mission_from_name(path)
    mission = None
    if name is not None:
        try:
            mission = load_mission(name)
        except ConfigError as e:
            if args.mission:
                raise
            print(
                f"plot_flight.py: {path.name}: mission {name!r} from the file name "
                f"not found ({e}); "
                "give --mission NAME|PATH for the reference",
                file=sys.stderr,
            )
    try:
        flight = read_tlog(path, vehicle, mission)
    except TlogError as e:
        raise PlotError(str(e)) from None
    for note in flight.notes:
        print(f"plot_flight.py: {path.name}: {note}", file=sys.stderr)
    print(f"plot_flight.py: {path.name}: reference {flight.reference or 'none'}", file=sys.stderr)
    for fig, why in unavailable(flight.columns).items():
        print(f"plot_flight.py: {path.name}: {fig}.png not written: {why}", file=sys.stderr)
    controller = args.controller or controller_from_name(path)
    rate_limit, thrust_min = rates_limits(controller) if flight.control == "rates" else (None, 0.0)
    out = args.out or path.with_suffix("")
    try:
        return plot_flight(
            flight.columns,
            out,
            vehicle,
            f"{path.stem} (.tlog)",
            convention="rates" if flight.control == "rates" else "wrench",
            rate_limit_rad_s=rate_limit,
            thrust_min=thrust_min,
            dpi=args.dpi,
        )
    except PlotError as e:
        raise PlotError(f"{path.name}: {e}") from None


def _flight(args, plot_flight) -> list[Path]:
    from offboard.logs import read_csv
    from offboard.plots import PlotError
    from simbridge.model.vehicle import load_vehicle

    path: Path = args.log
    if path.suffix == ".tlog":
        return _tlog(args, plot_flight)
    try:
        columns = read_csv(path)
    except OSError as e:
        raise PlotError(f"{path.name}: cannot read: {e.strerror}") from None
    except StopIteration:
        raise PlotError(f"{path.name}: empty file") from None
    except UnicodeDecodeError:
        raise PlotError(f"{path.name}: not a text CSV file") from None
    except (ValueError, IndexError) as e:
        hint = " (a campaign CSV? use --campaign)" if _is_campaign(path) else ""
        raise PlotError(f"{path.name}: not a flight log CSV: {e}{hint}") from None
    vehicle = load_vehicle(args.vehicle)
    controller = args.controller or controller_from_name(path)
    convention = None
    if controller is not None:
        try:
            if open_config("controllers", controller).string("type", "") == "paper":
                convention = "paper"
        except ConfigError:
            if args.controller:
                raise
    rate_limit, thrust_min = rates_limits(controller)
    out = args.out or path.with_suffix("")
    title = path.stem
    try:
        return plot_flight(
            columns,
            out,
            vehicle,
            title,
            convention=convention,
            rate_limit_rad_s=rate_limit,
            thrust_min=thrust_min,
            dpi=args.dpi,
        )
    except PlotError as e:
        raise PlotError(f"{path.name}: {e}") from None


if __name__ == "__main__":
    sys.exit(main())
