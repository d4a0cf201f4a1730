#!/usr/bin/env python3
"""Tracking through an impaired link: offboard-mpc's MAVLink flight against a real simbridge
process at a speed factor, clean and with ``--link-loss/--link-latency``, and the ratio of
the RMSEs (issue 7's target: impaired <= 2x clean). Prints figures, asserts nothing.

    python -m tools.bench_impair [--speed 2] [--mission helix] [--loss 0.1] [--latency-ms 20]
                                 [--disturbance none,wind] [--no-uncompensated] [--repeats 1]

Each configuration is flown ``--repeats`` times (medians). "uncompensated" is the impaired
flight with the client's TIMESYNC delay compensation off, to show what it buys.
"""

from __future__ import annotations

import argparse
import statistics
import sys

from rich.console import Console
from rich.table import Table

from simbridge.spawn import SpawnError, spawn


def fly(
    mission_name: str,
    speed: float,
    disturbance: str,
    seed: int,
    link_args: list[str],
    compensate: bool,
) -> tuple[dict, str]:
    """One flight: a simbridge child process, the client in this process.

    Returns (report, simbridge summary).
    """
    from offboard.controllers import make_controller
    from offboard.mavclient import MavlinkFlight, UdpTransport
    from offboard.missions import load_mission
    from simbridge.model.vehicle import load_vehicle

    vehicle = load_vehicle("paper_quad")
    transport = UdpTransport("udpin:127.0.0.1:0")
    try:
        sim = spawn(
            *link_args,
            api_port=transport.port,
            speed_factor=speed,
            disturbance=disturbance,
            seed=seed,
        )
    except SpawnError as e:
        transport.close()
        raise SystemExit(str(e)) from None
    try:
        ctrl = make_controller("tracking", vehicle, "rates")
        flight, _ = MavlinkFlight(
            transport,
            load_mission(mission_name),
            ctrl,
            vehicle,
            lockstep=False,
            disturbance_name=disturbance,
            seed=seed,
            compensate_delay=compensate,
        ).run()
    finally:
        transport.close()
        _, err = sim.stop(timeout_s=20)
    summary = [ln for ln in err.splitlines() if "stopped" in ln or "impairments" in ln]
    return flight.report, " | ".join(summary)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--speed", type=float, default=2.0, help="simbridge --speed-factor (default 2)")
    ap.add_argument("--mission", default="helix")
    ap.add_argument("--loss", default="0.1", help="simbridge --link-loss (default 0.1)")
    ap.add_argument("--latency-ms", default="20", help="simbridge --link-latency (default 20)")
    ap.add_argument("--jitter-ms", default="0", help="simbridge --link-jitter (default 0)")
    ap.add_argument(
        "--disturbance", default="none,wind", help="comma-separated (default none,wind)"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument(
        "--no-uncompensated", action="store_true", help="skip the run without delay compensation"
    )
    args = ap.parse_args()
    con = Console(width=150)
    impaired = [
        "--link-loss",
        args.loss,
        "--link-latency",
        args.latency_ms,
        "--link-jitter",
        args.jitter_ms,
    ]
    label = f"loss {args.loss}, latency {args.latency_ms} ms" + (
        f", jitter {args.jitter_ms} ms" if args.jitter_ms != "0" else ""
    )
    t = Table(
        title=f"{args.mission}, tracking/rates, simbridge real time x{args.speed:g} "
        f"(medians of {args.repeats})"
    )
    for c in (
        "disturbance",
        "link",
        "completed",
        "RMSE norm mm",
        "runs mm",
        "ratio to clean",
        "max err mm",
        "loop delay ms",
        "compensated ms",
        "lost %",
        "deadline misses %",
    ):
        t.add_column(c, justify="left" if c in ("disturbance", "link") else "right")
    for dist in args.disturbance.split(","):
        runs = [("clean", [], True), (label, impaired, True)]
        if not args.no_uncompensated:
            runs.append((label + ", no compensation", impaired, False))
        clean_rmse = None
        for name, link_args, comp in runs:
            reps = []
            for k in range(args.repeats):
                con.print(f"  {dist} / {name} {k + 1}/{args.repeats}", style="dim")
                r, summary = fly(args.mission, args.speed, dist, args.seed, link_args, comp)
                con.print(f"    {summary}", style="dim")
                reps.append(r)
            done = all(r["completed"] for r in reps)

            def med(f, reps=reps):
                vals = [f(r) for r in reps]
                vals = [v for v in vals if v is not None]
                return statistics.median(vals) if vals else None

            rmse = med(lambda r: r["rmse_m"]["norm"])
            if name == "clean":
                clean_rmse = rmse
            ratio = (rmse / clean_rmse) if (rmse is not None and clean_rmse) else None
            delay = med(lambda r: (r["link"]["loop_delay_ms"] or {}).get("median"))
            lost = med(
                lambda r: (
                    100
                    * r["link"]["messages_lost"]
                    / max(1, r["link"]["messages_lost"] + r["link"]["messages_received"])
                )
            )
            fmt = lambda v, f: "-" if v is None else f.format(v)  # noqa: E731
            runs_mm = " ".join(
                "-" if r["rmse_m"]["norm"] is None else f"{r['rmse_m']['norm'] * 1e3:.2f}"
                for r in reps
            )
            t.add_row(
                dist,
                name,
                "yes" if done else "NO",
                fmt(rmse and rmse * 1e3, "{:.3f}"),
                runs_mm,
                fmt(ratio, "{:.1f}"),
                fmt(med(lambda r: r.get("max_error_m") and r["max_error_m"] * 1e3), "{:.2f}"),
                fmt(delay, "{:.1f}"),
                fmt(med(lambda r: r["link"]["delay_compensated_ms"]), "{:.0f}"),
                fmt(lost, "{:.1f}"),
                fmt(med(lambda r: r["link"]["deadline_miss_pct"]), "{:.1f}"),
            )
    con.print(t)
    return 0


if __name__ == "__main__":
    sys.exit(main())
