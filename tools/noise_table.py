"""Truth versus estimate, measured: each mission x control flown noiseless and with a noisy
``--sim-config``, with ``--groundtruth``; prints the markdown table of docs/noise.md
(``rmse_m`` against the estimate, ``rmse_truth_m`` against the truth, command jitter).

    python -m tools.noise_table                        # embedded simbridge, lockstep
    python -m tools.noise_table --sim inprocess        # the same sensor model in-process
    python -m tools.noise_table --missions helix --controls motors --sim-configs noisy_white
    python -m tools.noise_table --filters off,on       # each row also with --state-filter
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def fly(
    mission: str, control: str, sim: str, sim_config: str, seed: int, state_filter: bool = False
) -> dict:
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "r.json"
        argv = [
            sys.executable,
            "-m",
            "offboard",
            "--sim",
            sim,
            "--quiet",
            "--seed",
            str(seed),
            "--mission",
            mission,
            "--controller",
            "tracking",
            "--control",
            control,
            "--groundtruth",
            "--report-json",
            str(out),
        ]
        if sim_config != "noiseless":
            argv += ["--sim-config", sim_config]
        if state_filter:
            argv.append("--state-filter")
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        p = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, env=env, timeout=900)
        if not out.exists():
            raise RuntimeError(f"{mission} {control}: no report: {p.stderr.strip()[-400:]}")
        return json.loads(out.read_text())


def jitter(r: dict) -> str:
    j = r.get("command_jitter", {})
    if "rotor_speed_rad_s" in j:
        return f"{j['rotor_speed_rad_s']:.3g} rad/s"
    nan = float("nan")
    return f"T {j.get('thrust_norm', nan):.3g}, w {j.get('rates_rad_s', nan):.3g} rad/s"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--missions", default="helix,circle_fast")
    ap.add_argument("--controls", default="motors,rates")
    ap.add_argument("--sim", default="embedded", choices=("embedded", "inprocess"))
    ap.add_argument(
        "--sim-configs",
        default="noiseless,noisy_no_latency,noisy",
        help="telemetry configs to compare (noiseless: none)",
    )
    ap.add_argument(
        "--filters", default="off", help="the client state filter: off, on or off,on (each row)"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-j", type=int, default=2)
    a = ap.parse_args(argv)
    filters = a.filters.split(",")
    if not filters or any(f not in ("off", "on") for f in filters):
        ap.error(f"--filters: {a.filters!r}: a list of off and on")
    runs = [
        (m, c, cfg, f)
        for m in a.missions.split(",")
        for c in a.controls.split(",")
        for cfg in a.sim_configs.split(",")
        for f in filters
    ]

    def one(run: tuple[str, str, str, str]) -> dict | str:
        err = ""
        for _ in range(2):  # a lockstep flight on a saturated machine may time out
            try:
                return fly(run[0], run[1], a.sim, run[2], a.seed, run[3] == "on")
            except RuntimeError as e:
                err = str(e)
        return err

    print(
        "| mission | control | telemetry | filter | completed | rmse_m norm (mm)"
        " | rmse_truth_m norm (mm) | truth x / y / z (mm) | command jitter |"
    )
    print("| --- | --- | --- | --- | --- | ---: | ---: | ---: | --- |")
    with ThreadPoolExecutor(a.j) as ex:
        for (m, c, cfg, f), r in zip(runs, ex.map(one, runs)):
            _row(m, c, f"{cfg} | {f}", r)
    return 0


def _row(m: str, c: str, cfg: str, r: dict | str) -> None:
    if isinstance(r, str):
        print(f"| {m} | {c} | {cfg} | error: {r[-120:]} | | | | |", flush=True)  # cfg: 2 cells
        return
    rt = r.get("rmse_truth_m", {})
    axes = " / ".join(f"{1e3 * rt[k]:.2f}" for k in "xyz") if rt else "-"
    truth = f"{1e3 * rt['norm']:.2f}" if rt else "-"
    print(
        f"| {m} | {c} | {cfg} | {r['completed']} | "
        f"{1e3 * r['rmse_m']['norm']:.3f} | {truth} | {axes} | {jitter(r)} |",
        flush=True,
    )


if __name__ == "__main__":
    sys.exit(main())
