#!/usr/bin/env python3
"""Tracking-MPC step timing, and the same QP written with CVXPY, side by side in one run.

Replays the states of an in-process helix flight (with wind) through the tracking MPC and
times each step (state in -> motor command out). For a subset of those steps the identical
QP (same LTV matrices, bounds, weights, initial error) is solved through CVXPY with its
parameters updated in place (DPP, compiled once, OSQP as solver, warm start) and timed; the
inputs of both are compared. Needs the ``bench`` extra (cvxpy). Prints figures, asserts nothing.

    python -m tools.bench_mpc [--steps 1000] [--cvxpy-steps 100] [--solvers osqp,daqp]

``--solvers`` (default: every backend installed, ``tracking/solvers.py``): the same recorded
states through one tracking controller per QP backend, stepped side by side (the order
rotating from step to step), so the whole step's figures per solver come from one run.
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

from offboard.controllers import build_controller, make_controller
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


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--cvxpy-steps", type=int, default=100)
    ap.add_argument(
        "--solvers",
        default=",".join(n for n, mod in QP_SOLVERS.items() if find_spec(mod) is not None),
        help="QP backends to step side by side ('' = none)",
    )
    args = ap.parse_args()
    solvers = [s for s in args.solvers.split(",") if s]
    for name in solvers:
        if name not in QP_SOLVERS or find_spec(QP_SOLVERS[name]) is None:
            print(f"--solvers: {name!r} is not an installed QP backend", file=sys.stderr)
            return 2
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
        if k % max(1, len(recs) // args.cvxpy_steps) == 0 and len(qps) < args.cvxpy_steps:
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
            "cvxpy not installed (pip install -e '.[bench]'): CVXPY column skipped", style="yellow"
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
