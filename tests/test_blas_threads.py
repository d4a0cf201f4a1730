"""One BLAS thread in a controller's process whatever was imported first (issue 15).

A program that imports numpy before ``offboard`` has its OpenBLAS loaded with a thread per
core before ``offboard/__init__.py`` can set ``OPENBLAS_NUM_THREADS``; on a busy 2-core machine
the tracking step went from 0.5 ms to 8.7 ms median. ``build_controller`` now limits the loaded
BLAS libraries (``offboard.blas``, threadpoolctl). Checked from a fresh interpreter that
imports numpy first: every BLAS at one thread, and the step median beside a busy loop on the
other core within generous bounds of the median without it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import numpy as np  # FIRST: its OpenBLAS loads with the machine's default thread count
import json, subprocess, sys, time
from threadpoolctl import threadpool_info

before = {i["filepath"]: i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

from offboard.controllers import make_controller
from offboard.missions import load_mission
from simbridge.model.vehicle import load_vehicle

v = load_vehicle("paper_quad")
m = load_mission("circle_fast")

def steps(n=300):
    c = make_controller("tracking", v)
    ref = m.shifted(0.0)
    c.prepare(ref, 0.0, n * c.period_s + 1.0)
    out = []
    for k in range(n):
        t = k * c.period_s
        p = ref.sample(t)
        x = np.concatenate([p.pos + 0.01, p.vel, [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
        t0 = time.perf_counter()
        c.update(t, x, ref)
        out.append(time.perf_counter() - t0)
    return float(np.median(out[20:]))

idle1 = steps()
after = {i["filepath"]: i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}
busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
try:
    time.sleep(0.2)
    loaded = steps()
finally:
    busy.kill()
    busy.wait()
idle2 = steps()
print(json.dumps(dict(before=before, after=after, idle=[idle1, idle2], loaded=loaded)))
"""


def _run() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    env["PYTHONPATH"] = str(ROOT)
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_numpy_imported_first_still_gets_one_blas_thread_and_a_steady_step() -> None:
    r = _run()
    # numpy's BLAS was loaded before offboard could set the environment ...
    assert r["before"], "no BLAS library found loaded by numpy"
    # ... and every BLAS loaded is limited to one thread once a controller is built
    assert r["after"] and set(r["after"].values()) == {1}, r["after"]
    idle = max(r["idle"])
    # the figure without the limit: 17x (8.7 ms against 0.5 ms); 1.5x is its target on
    # an otherwise idle machine, 2.5x leaves room for the machine's other work
    assert r["loaded"] <= 2.5 * idle, r
