#!/usr/bin/env python3
"""The tracking MPC's condensed QP through every backend, over whole flights (issue 14 item 3).

Flies each mission in-process with the tracking controller (OSQP, the flight's own settings)
and records every QP it solved (Hessian, gradient, input bounds: the 80-variable box QP of
``tracking/qp.py``). Then every backend of ``tracking/solvers.py`` (and OSQP under other
settings) solves that whole sequence in flight order, warm-started as it would be in flight,
the backends interleaved QP by QP so that the machine's other work falls on all of them alike.
A solve is a **failure** when the backend reports it unusable, an **accuracy miss** when its
first input (the one flown) is more than ``--tol`` (1e-4, normalized W^2) from OSQP polished
at 1e-9. Times are of the backend's call only (update + solve + result); building H and f is
the same for all and timed once (``step`` rows of ``tools/bench_mpc.py``).

    python -m tools.bench_solvers [--missions helix,circle_fast] [--control motors]
                                  [--max-qps 4000] [--disturbance none]

Needs the ``solvers`` extra for the non-OSQP rows (a backend not installed is listed as such).
Prints figures, asserts nothing. Times in ms; median, p99 and max are the process's CPU time
(``time.process_time``, all threads: QPALM works in threads besides the caller's; on a shared
machine the wall time of a 0.2 ms solve is mostly whether another process preempted it: p99
4-5 ms for every backend at load 4.6 on 2 cores), the wall median / p99 beside it. The
speed-up column is OSQP as flown's CPU p99 over the row's.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np  # after offboard (tools/__init__.py): one BLAS thread
import osqp
import scipy.sparse as sp
from rich.console import Console
from rich.table import Table

from offboard.controllers import make_controller
from offboard.controllers.config import QP_SOLVERS
from offboard.controllers.tracking.solvers import (
    OSQP_DEFAULTS,
    OSQP_USABLE,
    Solution,
    SolverUnavailable,
    make_backend,
)
from offboard.flight.inprocess import fly_inprocess
from offboard.missions import load_mission
from simbridge.disturbances import make_disturbance
from simbridge.model.config import available
from simbridge.model.vehicle import load_vehicle

NU = 4
REFERENCE = dict(eps_abs=1e-9, eps_rel=1e-9, polishing=True, max_iter=100000, warm_starting=True)

# label -> (backend, settings): OSQP as flown first (the ratios' base), then OSQP's settings,
# then the other solvers at tolerances that meet the accuracy target
CANDIDATES: dict[str, tuple[str, dict]] = {
    "osqp as flown (eps 1e-3)": ("osqp", {}),
    "osqp + polish": ("osqp", dict(polishing=True)),
    "osqp eps 1e-4": ("osqp", dict(eps_abs=1e-4, eps_rel=1e-4, max_iter=1000)),
    "osqp eps 1e-6 + polish": (
        "osqp",
        dict(eps_abs=1e-6, eps_rel=1e-6, max_iter=10000, polishing=True),
    ),
    "osqp fixed rho": ("osqp", dict(adaptive_rho=False)),
    "osqp cold (x = y = 0)": ("osqp", dict(warm_starting=False)),
    "daqp": ("daqp", {}),
    "proxqp": ("proxqp", {}),
    "piqp": ("piqp", {}),
    "qpalm": ("qpalm", {}),
    "clarabel": ("clarabel", {}),
}


class WrappedOSQP:
    """The solve as it was before ``solvers.OSQPBackend``: through the ``osqp.OSQP`` Python
    wrapper (same settings, same iterates): the row that shows what dropping it saved."""

    def __init__(self, n: int):
        iu = np.triu_indices(n)
        order = np.lexsort((iu[0], iu[1]))
        self._r, self._c = iu[0][order], iu[1][order]
        P = sp.csc_matrix((np.ones(len(order)), (self._r, self._c)), shape=(n, n))
        P.sort_indices()
        self._s = osqp.OSQP()
        ones = np.ones(n)
        A = sp.identity(n, format="csc")
        self._s.setup(P=P, q=0 * ones, A=A, l=-ones, u=ones, verbose=False, **OSQP_DEFAULTS)

    def solve(self, H, f, lb, ub) -> Solution:
        self._s.update(Px=H[self._r, self._c], q=f, l=lb, u=ub)
        res = self._s.solve(raise_error=False)
        return Solution(res.x, res.info.status, res.info.status_val in OSQP_USABLE)


class Recorder:
    """Stands in for the controller's backend: solves with it, keeps a copy of each QP."""

    def __init__(self, inner):
        self.inner = inner
        self.qps: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    def solve(self, H, f, lb, ub):
        self.qps.append((H.copy(), f.copy(), lb.copy(), ub.copy()))
        return self.inner.solve(H, f, lb, ub)


@dataclass
class Tally:
    cpu: list[float] = field(default_factory=list)  # process CPU time of each solve (s)
    wall: list[float] = field(default_factory=list)
    failures: int = 0
    misses: int = 0
    worst: float = 0.0

    def add(self, cpu: float, wall: float, ok: bool, err: float, tol: float) -> None:
        self.cpu.append(cpu)
        self.wall.append(wall)
        self.failures += not ok
        self.misses += ok and err > tol
        if ok:
            self.worst = max(self.worst, err)

    def merge(self, other: Tally) -> None:
        self.cpu += other.cpu
        self.wall += other.wall
        self.failures += other.failures
        self.misses += other.misses
        self.worst = max(self.worst, other.worst)


def record_flight(mission: str, control: str, disturbance: str, max_qps: int) -> list:
    v = load_vehicle("paper_quad")
    c = make_controller("tracking", v, control)
    rec = Recorder(c.qp.backend)
    c.qp.backend = rec
    m = load_mission(mission)
    fly_inprocess(m, c, v, make_disturbance(disturbance, v, 0), disturbance_name=disturbance)
    return rec.qps[:max_qps]


@contextlib.contextmanager
def c_stdout_silenced() -> Iterator[None]:
    """OSQP's C code prints "Polishing not needed ..." on every polished solve without an
    active set, whatever ``verbose`` says: file descriptor 1 goes to /dev/null meanwhile."""
    sys.stdout.flush()
    saved = os.dup(1)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(null)
        os.close(saved)


def replay(qps: list, makers: dict[str, Callable[[], object]], tol: float) -> dict[str, Tally]:
    """Every QP through every backend, in flight order (each backend keeps its own warm
    start); the order of the backends rotates from QP to QP so that none always runs first."""
    n = len(qps[0][1])
    ref = make_backend("osqp", n, **REFERENCE)
    solvers = list((label, mk()) for label, mk in makers.items())
    tallies = {label: Tally() for label in makers}
    wall, cpu = time.perf_counter, time.process_time
    for k, (H, f, lb, ub) in enumerate(qps):
        u_ref = ref.solve(H, f, lb, ub).x[:NU]
        r = k % len(solvers)
        for label, s in solvers[r:] + solvers[:r]:
            c0, w0 = cpu(), wall()
            sol = s.solve(H, f, lb, ub)
            w1, c1 = wall(), cpu()
            err = float(np.max(np.abs(sol.x[:NU] - u_ref))) if sol.ok else np.inf
            tallies[label].add(c1 - c0, w1 - w0, sol.ok, err, tol)
    return tallies


def _ms(t: list[float]) -> np.ndarray:
    return np.array(t) * 1e3


def _row(label: str, t: Tally, base_p99: float) -> tuple[str, ...]:
    a = _ms(t.cpu)
    p99 = np.percentile(a, 99)
    return (
        label,
        f"{np.median(a):.3f}",
        f"{p99:.3f}",
        f"{a.max():.3f}",
        f"{np.median(_ms(t.wall)):.3f} / {np.percentile(_ms(t.wall), 99):.3f}",
        str(t.failures),
        str(t.misses),
        f"{t.worst:.1e}",
        f"{base_p99 / p99:.2f}x",
    )


def _table(title: str, tallies: dict[str, Tally], missing: list[str]) -> Table:
    t = Table(title=title)
    cols = ("backend", "median", "p99", "max", "wall median / p99", "failures", "acc. misses")
    for col in (*cols, "max |du0|", "p99 speed-up"):
        t.add_column(col, justify="left" if col == "backend" else "right")
    base = next(iter(tallies.values()))
    base_p99 = float(np.percentile(_ms(base.cpu), 99))
    for label, tally in tallies.items():
        t.add_row(*_row(label, tally, base_p99))
    for label in missing:
        t.add_row(label, "not installed", *[""] * 7)
    return t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--missions", default=",".join(available("missions")))
    ap.add_argument("--control", default="motors", choices=("motors", "rates"))
    ap.add_argument("--disturbance", default="none")
    ap.add_argument("--max-qps", type=int, default=100000, help="QPs per flight at most")
    ap.add_argument("--tol", type=float, default=1e-4, help="first-input accuracy (normalized)")
    args = ap.parse_args()
    con = Console(width=130)
    missions = [s for s in args.missions.split(",") if s]
    for name in missions:
        if name not in available("missions"):
            con.print(f"--missions: unknown mission {name!r}", style="red")
            return 2
    n = 4 * make_controller("tracking", load_vehicle("paper_quad")).N
    makers, missing = {}, []
    for label, (backend, settings) in CANDIDATES.items():
        try:
            make_backend(backend, n, **settings)
        except SolverUnavailable:
            missing.append(f"{label} ({QP_SOLVERS[backend]})")
            continue
        makers[label] = lambda b=backend, s=settings: make_backend(b, n, **s)
    makers["osqp via osqp.OSQP wrapper (before)"] = lambda: WrappedOSQP(n)
    total = {label: Tally() for label in makers}
    for name in missions:
        con.print(f"flying {name} ({args.control}, {args.disturbance}) ...", style="dim")
        qps = record_flight(name, args.control, args.disturbance, args.max_qps)
        with c_stdout_silenced():
            tallies = replay(qps, makers, args.tol)
        con.print(_table(f"{name}: {len(qps)} QPs", tallies, missing))
        for label, t in tallies.items():
            total[label].merge(t)
    con.print(_table(f"all missions ({', '.join(missions)})", total, missing))
    return 0


if __name__ == "__main__":
    sys.exit(main())
