"""Golden lockstep reports: the fixed set of flights whose reports a refactor must keep
bit-identical (wall-clock fields aside).

    python -m tools.golden --write          # fly the set, write tests/golden/*.json
    python -m tools.golden --check          # fly the set, compare with tests/golden/
    python -m tools.golden --check -k helix # only the flights whose name contains "helix"

Each flight is ``offboard-mpc --sim embedded`` (simbridge child process in lockstep) with
seed 0; tests/test_golden.py runs the same comparison.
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

import tools.kernels  # noqa: F401  (before any flight: the kernels the goldens were written with)

ROOT = Path(__file__).resolve().parent.parent
GOLDEN_DIR = ROOT / "tests" / "golden"
MISSIONS = ("step", "helix", "lissajous", "circle_fast", "figure8", "loop")
CONTROLLERS = ("paper", "tracking")
CONTROLS = ("rates", "motors")
FLIGHTS = [(m, c, u) for m in MISSIONS for c in CONTROLLERS for u in CONTROLS]

# wall-clock figures: never part of the comparison
WALL_FIELDS = ("wall_time_s", "realtime_factor", "solve_time_ms", "log_csv", "log_tlog", "plots")
# the link's counters of messages include wall-clock keepalives (lockstep idle, HEARTBEAT)
WALL_LINK_FIELDS = (
    "messages_received",
    "messages_sent",
    "loop_jitter_p99_ms",
    "loop_period_median_ms",
)


def name(flight: tuple[str, str, str]) -> str:
    return "-".join(flight)


def comparable(report: dict) -> dict:
    """The report without its wall-clock fields (a deep copy)."""
    r = json.loads(json.dumps(report))
    for k in WALL_FIELDS:
        r.pop(k, None)
    for k in WALL_LINK_FIELDS:
        r.get("link", {}).pop(k, None)
    return r


def fly(flight: tuple[str, str, str], timeout_s: float = 300.0) -> dict:
    mission, controller, control = flight
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "r.json"
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "offboard",
                "--sim",
                "embedded",
                "--quiet",
                "--seed",
                "0",
                "--mission",
                mission,
                "--controller",
                controller,
                "--control",
                control,
                "--report-json",
                str(out),
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            env=env,
        )
        if not out.exists():
            raise RuntimeError(
                f"{name(flight)}: no report (exit {p.returncode}): {p.stderr.strip()[-500:]}"
            )
        r = json.loads(out.read_text())
        r["exit_code"] = p.returncode
        return comparable(r)


def golden_path(flight: tuple[str, str, str]) -> Path:
    return GOLDEN_DIR / f"{name(flight)}.json"


def load(flight: tuple[str, str, str]) -> dict:
    return json.loads(golden_path(flight).read_text())


def diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Keys whose values differ (nested), as 'path: a != b'."""
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k, "<absent>"), b.get(k, "<absent>")
        if isinstance(va, dict) and isinstance(vb, dict):
            out += diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}: {va!r} != {vb!r}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--write", action="store_true", help="write tests/golden/*.json")
    g.add_argument("--check", action="store_true", help="compare with tests/golden/*.json")
    ap.add_argument("-k", default="", help="only flights whose name contains this")
    ap.add_argument("-j", type=int, default=2, help="flights at once (default 2)")
    args = ap.parse_args(argv)
    flights = [f for f in FLIGHTS if args.k in name(f)]
    GOLDEN_DIR.mkdir(parents=True, exist_ok=True)
    bad = 0
    with ThreadPoolExecutor(args.j) as ex:
        for f, r in zip(flights, ex.map(fly, flights)):
            if args.write:
                golden_path(f).write_text(json.dumps(r, indent=1, sort_keys=True) + "\n")
                print(
                    f"wrote {golden_path(f).relative_to(ROOT)}  rmse {r['rmse_m']['norm']:.6g} m  "
                    f"ticks {r['link']['ticks']}",
                    flush=True,
                )
            else:
                d = diff(load(f), r)
                bad += bool(d)
                print(
                    f"{'SAME' if not d else 'DIFF'} {name(f)}"
                    + "".join(f"\n    {x}" for x in d[:8]),
                    flush=True,
                )
    if args.check:
        print(f"{len(flights) - bad} same, {bad} different")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
