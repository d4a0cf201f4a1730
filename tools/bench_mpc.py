#!/usr/bin/env python3
"""Tracking-MPC step timing, and the same QP written with CVXPY, side by side in one run;
the ``nmpc`` controller beside ``tracking`` on the same states and in the same flights.

Replays the states of an in-process helix flight (with wind) through the tracking MPC and
times each step (state in -> motor command out). For a subset of those steps the identical
QP (same LTV matrices, bounds, weights, initial error) is solved through CVXPY with its
parameters updated in place (DPP, compiled once, OSQP as solver, warm start) and timed; the
inputs of both are compared. Needs the ``bench`` extra (cvxpy). Prints figures, asserts nothing.

``--solvers`` (default: every backend installed, ``tracking/solvers.py``): the same recorded
states through one tracking controller per QP backend, stepped side by side (the order
rotating from step to step), so the whole step's figures per solver come from one run.

The same recorded states are also replayed through every controller of ``--controllers``
(default ``tracking,nmpc``, and ``nmpc_acados``, the acados peer, where
``comma-deps-acados`` is installed: docs/controllers.md) interleaved, step by step, so that
the load of a shared machine falls on all alike (the ratio is the figure to read). Then every
controller flies every mission of ``--missions`` in-process (no disturbance, ``--seed``)
with its steps timed by one wrapper (``Timed``): one table of RMSE and median / p99 / max.

    python -m tools.bench_mpc [--steps 1000] [--cvxpy-steps 100] [--solvers osqp,daqp]
        [--controllers tracking,nmpc] [--missions circle_fast,helix,loop] [--control motors]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from importlib.util import find_spec

import numpy as np  # after offboard (tools/__init__.py): one BLAS thread
from rich.console import Console
from rich.table import Table

from offboard.controllers import Command, build_controller, make_controller
from offboard.controllers.config import QP_SOLVERS, load_controller_config
from offboard.flight.inprocess import fly_inprocess
from offboard.missions import load_mission
from simbridge.disturbances import make_disturbance
from simbridge.model.vehicle import load_vehicle


def build_cvxpy(N: int, nx: int, nu: int, qd: np.ndarray, rd: np.ndarray, terminal: float):
    import cvxpy as cp

    X = cp.Variable((N + 1, nx))
    U = cp.Variable((N, nu))
    A = [cp.Parameter((nx, nx)) for _ in range(N)]
    B = [cp.Parameter((nx, nu)) for _ in range(N)]
    c = cp.Parameter((N, nx))
    x0 = cp.Parameter(nx)
    lb = cp.Parameter((N, nu))
    ub = cp.Parameter((N, nu))
    cons = [X[0] == x0]
    cost = 0
    for k in range(N):
        cons += [X[k + 1] == A[k] @ X[k] + B[k] @ U[k] + c[k], U[k] >= lb[k], U[k] <= ub[k]]
        w = qd * (terminal if k == N - 1 else 1.0)
        cost += cp.sum(cp.multiply(w, cp.square(X[k + 1]))) + cp.sum(
            cp.multiply(rd, cp.square(U[k]))
        )
    prob = cp.Problem(cp.Minimize(cost), cons)
    return prob, dict(A=A, B=B, c=c, x0=x0, lb=lb, ub=ub), U


def solver_rows(recs: list, ref, v, names: list[str]) -> list[tuple[str, ...]]:
    """The whole tracking step (state in -> command out) per QP backend over the same recorded
    states: one controller per backend, all stepped at each state in a rotating order."""
    cfg = load_controller_config("tracking")
    ctrls = []
    for name in names:
        c = build_controller(replace(cfg, solver=name), v)
        c.prepare(ref, 0.0, recs[-1].t_s + 1.0)
        ctrls.append((name, c, []))
    for k, r in enumerate(recs):
        j = k % len(ctrls)
        for _name, c, times in ctrls[j:] + ctrls[:j]:
            t0 = time.perf_counter()
            c.update(k * c.period_s, r.x[:13], ref)
            times.append(time.perf_counter() - t0)
    rows = []
    for name, c, times in ctrls:
        a = np.array(times) * 1e3
        rows.append(
            (
                f"tracking step, solver: {name}"
                + (f" ({c.fallbacks} fallbacks)" * (c.fallbacks > 0)),
                f"{np.median(a):.3f}",
                f"{np.percentile(a, 99):.3f}",
                f"{a.max():.3f}",
                str(len(a)),
            )
        )
    return rows


class Timed:
    """One wrapper timing every controller alike: wall time of ``update`` (state in ->
    command out), whatever the controller reports of itself, and the thread's CPU time of it
    (on a loaded machine a longer step is preempted more often: the CPU-time ratio is the
    one that does not depend on the load)."""

    def __init__(self, inner):
        self.inner = inner
        self.name, self.control, self.period_s = inner.name, inner.control, inner.period_s
        self.times_s: list[float] = []
        self.cpu_s: list[float] = []

    def reset(self) -> None:
        self.inner.reset()

    def prepare(self, ref, t0_s: float, t1_s: float) -> None:
        self.inner.prepare(ref, t0_s, t1_s)

    def update(self, t_s: float, x: np.ndarray, ref) -> Command:
        c0, t0 = time.thread_time(), time.perf_counter()
        cmd = self.inner.update(t_s, x, ref)
        self.times_s.append(time.perf_counter() - t0)
        self.cpu_s.append(time.thread_time() - c0)
        return cmd

    def set_state_delay(self, delay_s: float) -> None:
        self.inner.set_state_delay(delay_s)

    def set_max_thrust(self, T_max_N: float) -> None:
        self.inner.set_max_thrust(T_max_N)

    def set_rate_params(self, params) -> None:
        self.inner.set_rate_params(params)

    def describe(self) -> dict:
        return self.inner.describe()

    def estimates(self) -> dict:
        return self.inner.estimates()


def _stats(times_s) -> tuple[str, str, str]:
    a = np.asarray(times_s) * 1e3
    return f"{np.median(a):.3f}", f"{np.percentile(a, 99):.3f}", f"{a.max():.3f}"


def replay_rows(v, m, recs, names: list[str], control: str) -> list[tuple[str, ...]]:
    """The recorded states through each controller, interleaved step by step."""
    ref = m.shifted(0.0)
    ctrls = [Timed(make_controller(n, v, control)) for n in names]
    for c in ctrls:
        c.prepare(ref, 0.0, m.duration_s + 1.0)
    for k, r in enumerate(recs):
        for c in ctrls:
            c.update(k * c.period_s, r.x[:13], ref)
    base, cbase = np.median(ctrls[0].times_s), np.median(ctrls[0].cpu_s)
    return [
        (
            c.name,
            *_stats(c.times_s),
            f"{np.median(c.times_s) / base:.2f}",
            *_stats(c.cpu_s)[:2],
            f"{np.median(c.cpu_s) / cbase:.2f}",
            str(len(c.times_s)),
        )
        for c in ctrls
    ]


def flight_rows(v, missions: list[str], names: list[str], control: str, seed: int):
    """Each controller flies each mission in-process, timed by ``Timed``."""
    rows = []
    for mission in missions:
        m = load_mission(mission)
        for n in names:
            c = Timed(make_controller(n, v, control))
            rep = fly_inprocess(m, c, v, make_disturbance("none", v, seed), seed=seed).report
            rmse = f"{rep['rmse_m']['norm'] * 1e3:.4g}" if rep["completed"] else "aborted"
            cpu = f"{np.median(c.cpu_s) * 1e3:.3f}"
            rows.append((mission, n, rmse, *_stats(c.times_s), cpu, str(len(c.times_s))))
    return rows


def _table(title: str, cols: tuple[str, ...], rows, left: int = 1) -> Table:
    t = Table(title=title)
    for i, col in enumerate(cols):
        t.add_column(col, justify="left" if i < left else "right")
    for r in rows:
        t.add_row(*r)
    return t


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--cvxpy-steps", type=int, default=100)
    ap.add_argument(
        "--solvers",
        default=",".join(n for n, mod in QP_SOLVERS.items() if find_spec(mod) is not None),
        help="QP backends to step side by side ('' = none)",
    )
    # the acados peer joins by default where its optional package is installed
    peer = ",nmpc_acados" if find_spec("acados") is not None else ""
    ap.add_argument("--controllers", default="tracking,nmpc" + peer)
    ap.add_argument("--missions", default="circle_fast,helix,loop")
    ap.add_argument("--control", default="motors", choices=("motors", "rates"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    solvers = [s for s in args.solvers.split(",") if s]
    for name in solvers:
        if name not in QP_SOLVERS or find_spec(QP_SOLVERS[name]) is None:
            print(f"--solvers: {name!r} is not an installed QP backend", file=sys.stderr)
            return 2
    names = [n for n in args.controllers.split(",") if n]
    missions = [n for n in args.missions.split(",") if n]
    con = Console()
    v = load_vehicle("paper_quad")
    m = load_mission("helix")
    con.print("flying the helix (wind) in-process to record states ...", style="dim")
    fl = fly_inprocess(
        m, make_controller("tracking", v), v, make_disturbance("wind", v, 0), keep_records=True
    )
    recs = [r for r in fl.records if r.t_s >= 0][: args.steps]
    # replay: a fresh controller sees the recorded states at the recorded times
    c = make_controller("tracking", v)
    ref = m.shifted(0.0)
    c.prepare(ref, 0.0, m.duration_s + 1.0)
    times, qps, sols = [], [], []
    c.keep_qp = True
    for k, r in enumerate(recs):
        t0 = time.perf_counter()
        c.update(k * c.period_s, r.x[:13], ref)
        times.append(time.perf_counter() - t0)
        if k % max(1, len(recs) // max(1, args.cvxpy_steps)) == 0 and len(qps) < args.cvxpy_steps:
            qps.append(c.last_qp)
            sols.append(c.last_inputs[:4].copy())
    a = np.array(times) * 1e3
    rows = [
        (
            f"ours: OSQP, {c.qp_form} form, values updated",
            f"{np.median(a):.3f}",
            f"{np.percentile(a, 99):.3f}",
            f"{a.max():.3f}",
            str(len(a)),
        )
    ]
    try:
        import cvxpy as cp
    except ImportError:
        con.print(
            "cvxpy not installed (pip install -e '.\\[bench]'): CVXPY column skipped",
            style="yellow",
        )
        cp = None
    ratio_note = ""
    if cp is not None:
        prob, P, U = build_cvxpy(c.N, 12, 4, c.q_diag, c.r_diag, c.terminal)
        ct, diffs = [], []
        for qp, ours in zip(qps, sols):
            t0 = time.perf_counter()
            for k in range(c.N):
                P["A"][k].value = qp["Ad"][k]
                P["B"][k].value = qp["Bd"][k]
            P["c"].value, P["x0"].value = qp["c"], qp["dx0"]
            P["lb"].value, P["ub"].value = qp["lb"], qp["ub"]
            prob.solve(solver=cp.OSQP, warm_start=True, eps_abs=1e-3, eps_rel=1e-3)
            ct.append(time.perf_counter() - t0)
            diffs.append(float(np.max(np.abs(U.value[0] - ours))))
        b = np.array(ct[1:]) * 1e3  # the first solve compiles the problem
        rows.append(
            (
                "CVXPY (DPP parameters, OSQP), same QP",
                f"{np.median(b):.3f}",
                f"{np.percentile(b, 99):.3f}",
                f"{b.max():.3f}",
                str(len(b)),
            )
        )
        ratio_note = (
            f"ours is {np.median(b) / np.median(a):.1f}x faster (median); first input of both "
            f"agrees to {np.median(diffs):.1e} (median |du|, normalized W^2), "
            f"max {np.max(diffs):.1e}"
        )
    if solvers:
        rows += solver_rows(recs, ref, v, solvers)
    t = Table(title="tracking MPC step, N = 20, 100 Hz (ms)")
    for col in ("formulation", "median", "p99", "max", "steps"):
        t.add_column(col, justify="right" if col != "formulation" else "left")
    for r in rows:
        t.add_row(*r)
    con.print(t)
    if ratio_note:
        con.print(ratio_note)
    if names:
        cols = (
            "controller",
            "median",
            "p99",
            "max",
            "median / first",
            "CPU median",
            "CPU p99",
            "CPU / first",
            "steps",
        )
        con.print(
            _table(
                f"the same states, interleaved ({args.control}, ms)",
                cols,
                replay_rows(v, m, recs, names, args.control),
            )
        )
    if names and missions:
        cols = ("mission", "controller", "RMSE mm", "median", "p99", "max", "CPU median", "steps")
        con.print(
            _table(
                f"in-process flights ({args.control}, no disturbance, seed {args.seed}; step ms)",
                cols,
                flight_rows(v, missions, names, args.control, args.seed),
                left=2,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
