#!/usr/bin/env python3
"""The tracking step of two source trees side by side in one process: a refactor's speed-up
measured where the machine's own swings (up to 2x within a minute on a shared 2-core machine)
fall on both alike.

Each tree's ``offboard`` and ``simbridge`` are imported in turn (the modules of the first are
dropped from ``sys.modules`` before the second is imported; the controllers built from each keep
their own), one ``tracking`` controller per tree, mission and pass is built and prepared, and
the states recorded from an in-process flight of each mission (with wind, this checkout's
code) are stepped through them one step at a time, the order alternating from step to step.
Per step: the thread's CPU time, and whether the commands of the two trees are the same bits
(a refactor's contract; the count of steps that differ is printed).

    python -m tools.bench_trees BASE [OTHER] [--control rates] [--missions helix,circle_fast]
        [--passes 2] [--steps 1000]

``BASE``, ``OTHER``: source trees (a checkout or ``git archive`` of one; ``OTHER`` defaults to
this checkout). Prints figures, asserts nothing. A module a tree imports lazily, while it
steps, comes from the tree imported last (the tracking step imports nothing lazily).
"""

from __future__ import annotations

import argparse
import inspect
import sys
import time
from pathlib import Path

import numpy as np  # after offboard (tools/__init__.py): one BLAS thread
from rich.console import Console
from rich.table import Table

from offboard.controllers import make_controller
from offboard.flight.inprocess import fly_inprocess
from offboard.missions import load_mission
from simbridge.disturbances import make_disturbance
from simbridge.model.vehicle import load_vehicle

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("offboard", "simbridge")


def record(mission: str, steps: int) -> list[np.ndarray]:
    """The first ``steps`` states (13) of an in-process flight of ``mission`` with wind."""
    v = load_vehicle("paper_quad")
    fl = fly_inprocess(
        load_mission(mission),
        make_controller("tracking", v),
        v,
        make_disturbance("wind", v, 0),
        keep_records=True,
    )
    return [r.x[:13].copy() for r in fl.records if r.t_s >= 0][:steps]


def build(tree: Path, control: str, runs: list[tuple[str, int]]) -> dict:
    """One prepared controller per (mission, pass), from ``tree``'s modules."""
    for name in [n for n in sys.modules if n.split(".")[0] in PACKAGES]:
        del sys.modules[name]
    sys.path.insert(0, str(tree))
    try:
        from offboard.controllers import make_controller as make
        from offboard.missions import load_mission as mission
        from simbridge.model.vehicle import load_vehicle as vehicle

        out = {}
        for run in runs:
            m = mission(run[0])
            ref = m.shifted(0.0)
            c = make("tracking", vehicle("paper_quad"), control)
            c.prepare(ref, 0.0, m.duration_s + 1.0)
            out[run] = (c, ref)
        src = Path(inspect.getfile(type(out[runs[0]][0]))).resolve()
        if not src.is_relative_to(tree.resolve()):
            raise SystemExit(f"{tree}: its controller came from {src}")
        return out
    finally:
        sys.path.remove(str(tree))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("base", type=Path)
    ap.add_argument("other", type=Path, nargs="?", default=ROOT)
    ap.add_argument("--control", default="rates", choices=("motors", "rates"))
    ap.add_argument("--missions", default="helix,circle_fast")
    ap.add_argument("--passes", type=int, default=2)
    ap.add_argument("--steps", type=int, default=1000)
    args = ap.parse_args(argv)
    missions = [m for m in args.missions.split(",") if m]
    states = {m: record(m, args.steps) for m in missions}  # before any tree is swapped in
    runs = [(m, p) for m in missions for p in range(args.passes)]
    trees = {
        "base": build(args.base, args.control, runs),
        "other": build(args.other, args.control, runs),
    }
    cpu: dict[str, list[float]] = {k: [] for k in trees}
    differ = 0
    for run in runs:
        pair = [(k, *trees[k][run]) for k in trees]
        for k, x in enumerate(states[run[0]]):
            u = {}
            for name, c, ref in pair if k % 2 == 0 else pair[::-1]:
                c0 = time.thread_time()
                u[name] = c.update(k * c.period_s, x, ref).u
                cpu[name].append(time.thread_time() - c0)
            differ += not np.array_equal(u["base"], u["other"])
    t = Table(title=f"tracking step, {args.control}, CPU ms per step ({', '.join(missions)})")
    for col in ("tree", "median", "p90", "p99", "max", "steps"):
        t.add_column(col, justify="left" if col == "tree" else "right")
    for name, path in (("base", args.base), ("other", args.other)):
        a = np.array(cpu[name]) * 1e3
        q = np.percentile(a, [50, 90, 99])
        t.add_row(f"{name}: {path}", *(f"{v:.3f}" for v in (*q, a.max())), str(len(a)))
    con = Console()
    con.print(t)
    b, o = np.array(cpu["base"]), np.array(cpu["other"])
    con.print(
        f"other / base: median {np.median(o) / np.median(b):.3f}, "
        f"p99 {np.percentile(o, 99) / np.percentile(b, 99):.3f}, mean {o.mean() / b.mean():.3f}; "
        f"steps whose commands differ: {differ} of {len(b)}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
