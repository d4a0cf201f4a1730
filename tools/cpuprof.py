#!/usr/bin/env python3
"""``python -m cProfile`` with a CPU clock: run a module under cProfile timed by
``time.process_time`` and write the stats to OUT (read them with ``python -m pstats OUT``).

    python -m tools.cpuprof OUT -m MODULE [ARGS...]

``python -m cProfile`` times with the wall clock, so on a shared machine a function that
blocks or is preempted (``sendto`` waking the other side of a lockstep link, which then runs
in its place) shows the other processes' time as its own. With the CPU clock each function is
charged only for the CPU this process spent in it (tools/bench_link.py --profile uses this).
"""

from __future__ import annotations

import cProfile
import runpy
import sys
import time


def main(argv: list[str]) -> int:
    if len(argv) < 3 or argv[1] != "-m":
        print("usage: python -m tools.cpuprof OUT -m MODULE [ARGS...]", file=sys.stderr)
        return 2
    out, module, args = argv[0], argv[2], argv[3:]
    sys.argv = [module, *args]
    prof = cProfile.Profile(time.process_time)
    code = 0
    prof.enable()
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    except SystemExit as e:  # the module's own exit code, after the stats are written
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        prof.disable()
        prof.dump_stats(out)
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
