"""Solver-failure injection (fault tests; off by default) as a wrapper around a QP solver.

Switched on by ``inject_failure`` in a tracking controller's config,
``{fraction: 0.05, seed: 0, burst_start_step: 300, burst_steps: 10}``, or by the environment
variable ``QUATMPC_INJECT_SOLVER_FAILURE="fraction=0.05,seed=0,burst=300+10"`` (it wins over
the config, so a client process can be faulted from outside; ``make_controller`` reads it).

A solve chosen by it (counted from the controller's ``reset()``: every solve with probability
``fraction`` from its own seeded generator, and solves ``burst_start_step ..
+burst_steps-1``) runs as usual, but its result is reported failed with status
``"injected failure"``: the controller's explicit fallback runs and its command says
``"osqp: injected failure"``. The wrapper only changes the verdict, never the numbers, so the
controller's own failure path is what the fault tests exercise.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from typing import Mapping, Protocol

import numpy as np

INJECT_ENV = "QUATMPC_INJECT_SOLVER_FAILURE"


@dataclass(frozen=True)
class Injection:
    """Which solves to report failed (the config keys of ``inject_failure``)."""

    fraction: float = 0.0
    seed: int = 0
    burst_start_step: int = -1
    burst_steps: int = 0

    @property
    def active(self) -> bool:
        return self.fraction > 0 or (self.burst_start_step >= 0 and self.burst_steps > 0)


def parse_injection(text: str) -> dict:
    """``fraction=F,seed=S,burst=START+COUNT`` (any subset) -> the config's keys."""
    out: dict = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        key, _, val = item.partition("=")
        try:
            if key == "fraction":
                out["fraction"] = float(val)
            elif key == "seed":
                out["seed"] = int(val)
            elif key == "burst":
                a, _, b = val.partition("+")
                out["burst_start_step"], out["burst_steps"] = int(a), int(b)
            else:
                raise ValueError(key)
        except ValueError:
            raise ValueError(
                f"{INJECT_ENV}={text!r}: expected fraction=F,seed=S,burst=START+COUNT"
            ) from None
    if not 0.0 <= out.get("fraction", 0.0) <= 1.0:
        raise ValueError(f"{INJECT_ENV}={text!r}: fraction must be in [0, 1]")
    return out


def with_environment(base: Injection, environ: Mapping[str, str] = os.environ) -> Injection:
    """``base`` (from the config) overridden by ``$QUATMPC_INJECT_SOLVER_FAILURE`` if set."""
    text = environ.get(INJECT_ENV)
    return replace(base, **parse_injection(text)) if text else base


class FailureSchedule:
    """Decides, solve by solve, whether the result is to be reported failed."""

    def __init__(self, injection: Injection):
        self.injection = injection
        self.reset()

    def reset(self) -> None:
        self.steps = 0
        self.injected = 0
        self._rng = np.random.default_rng(self.injection.seed)

    def hit(self) -> bool:
        """This solve's verdict (advances the schedule by one solve)."""
        k = self.steps
        inj = self.injection
        self.steps += 1
        hit = inj.fraction > 0 and self._rng.random() < inj.fraction
        b0 = inj.burst_start_step
        hit = hit or (b0 >= 0 and b0 <= k < b0 + inj.burst_steps)
        self.injected += int(hit)
        return hit


class QPResultLike(Protocol):
    def failed(self, status: str): ...


class Solver(Protocol):
    def reset(self) -> None: ...

    def solve(self, *args, **kwargs) -> QPResultLike: ...


class FailingSolver:
    """A QP solver whose results on the scheduled solves are reported failed."""

    def __init__(self, inner: Solver, injection: Injection):
        self.inner = inner
        self.schedule = FailureSchedule(injection)

    @property
    def injected(self) -> int:
        """Solves reported failed since ``reset()``."""
        return self.schedule.injected

    def reset(self) -> None:
        self.inner.reset()
        self.schedule.reset()

    def solve(self, *args, **kwargs):
        res = self.inner.solve(*args, **kwargs)
        return res.failed("injected failure") if self.schedule.hit() else res
