"""One BLAS thread in the process that runs a controller, whatever was imported first.

``offboard/__init__.py`` sets ``OPENBLAS_NUM_THREADS=1`` (and OMP, MKL) for the BLAS that
loads after it, and for child processes. A program that imports numpy before ``offboard``
(any user embedding a controller) has its BLAS loaded by then with a thread per core: on a
busy 2-core machine the tracking MPC step went from 0.5 ms to 8.7 / 24 / 33 ms (median / p99 /
max; issue 15). ``limit_blas_threads`` sets the limit on the BLAS libraries already loaded
(numpy's and scipy's OpenBLAS are separate libraries), through threadpoolctl; every controller
is built through ``offboard.controllers.build_controller``, which calls it.
"""

from __future__ import annotations

import os

from threadpoolctl import threadpool_limits


def blas_threads_wanted() -> int:
    """``OPENBLAS_NUM_THREADS`` as the user set it, 1 when unset (``offboard/__init__.py``)."""
    try:
        return max(1, int(os.environ.get("OPENBLAS_NUM_THREADS", "1")))
    except ValueError:
        return 1


def limit_blas_threads() -> None:
    """Limit every BLAS loaded in this process to ``blas_threads_wanted()`` threads. Lasts
    for the process (not a context: the controller's steps are what it is for); costs about
    a millisecond (threadpoolctl walks the loaded libraries), so it is done at construction,
    not per step."""
    threadpool_limits(limits=blas_threads_wanted(), user_api="blas")
