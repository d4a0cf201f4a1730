"""The tracking step's fast paths of issue 12's "step p99 <= 1 ms" work (docs/benchmarks.md,
2026-12-25 (2)) against the formulas they replaced: the same numbers to the last bit."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from offboard.controllers.tracking.qp import NU, NX, CondensedQP
from tests.test_tracking_fast import _ref_condense  # the full products, every stage anew


@pytest.mark.parametrize("seed", range(3))
def test_moving_horizon_reuses_the_input_columns_bit_for_bit(seed):
    """A horizon moved on by one stage at a time along a longer sequence of stages (the MPC's
    steps on one reference chunk), past the ring's end, with a changed stage (the adaptation's
    drag) and a jump in between: every Hessian (upper triangle) and gradient equal the full
    products' to the last bit, and the moves do take the shortcut."""
    rng = np.random.default_rng(seed)
    N, n = 20, 75
    qp = CondensedQP(np.full(NX, 2.0), np.full(NU, 1.0), 10.0, N)
    Ad = np.eye(NX) + 0.05 * rng.normal(size=(n + N, NX, NX))
    Bd = 0.1 * rng.normal(size=(n + N, NX, NU))
    iu = np.triu_indices(N * NU)
    starts = list(range(0, 50)) + [60, 61, 62] + list(range(40, 50))
    moved = 0
    for step, j in enumerate(starts):
        A, B = Ad[j : j + N], Bd[j : j + N]
        if step == 30:  # one stage changed in place: no shortcut for this horizon
            A = A.copy()
            A[N // 2, 3:6, 3:6] += 1e-3
        dx0, cd = rng.normal(size=NX), 0.01 * rng.normal(size=(N, NX))
        off = qp._off
        H, f = qp.condense(A, B, dx0, cd)
        moved += off is not None and qp._off == off + 1
        H0, f0 = _ref_condense(qp, A, B, dx0, cd)
        assert np.array_equal(H[iu], H0[iu]) and np.array_equal(f, f0), (step, j)
        # the input columns as the other backends and the rows see them
        assert np.array_equal(qp._G.reshape(N * NX, -1), _ref_gam(A, B))
    # every step after the first is a move but the changed horizon and the one after it,
    # the two jumps, and the ring's restart after N moves (step 21)
    assert moved == len(starts) - 1 - 2 - 2 - 1


def _ref_gam(Ad, Bd):
    N = len(Ad)
    G = np.zeros((N, NX, N * NU))
    for k in range(N):
        if k:
            np.matmul(Ad[k], G[k - 1], out=G[k])
        G[k, :, NU * k : NU * (k + 1)] = Bd[k]
    return G.reshape(N * NX, -1)


def test_bench_trees_steps_two_trees_side_by_side():
    """``tools.bench_trees`` with this checkout as both trees: each tree's controllers come
    from its own modules (the tool refuses otherwise), every step's commands are the same bits,
    and both rows are timed over the steps asked for (in a child: the tool swaps modules)."""
    root = Path(__file__).resolve().parent.parent
    env = {**os.environ, "PYTHONPATH": str(root), "COLUMNS": "200"}
    out = subprocess.run(
        [sys.executable, "-m", "tools.bench_trees", str(root), str(root)]
        + ["--steps", "25", "--missions", "helix", "--passes", "2", "--control", "rates"],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    text = " ".join(out.stdout.split())
    assert "steps whose commands differ: 0 of 50" in text
    assert "base:" in text and "other:" in text and text.count(" 50 ") == 2
