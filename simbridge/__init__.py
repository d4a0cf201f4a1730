"""Real-time control code: small dense matrices, a loop that must not stall.

Multi-threaded BLAS only hurts here (80 x 80 matrices; its worker threads spin and, on a
busy 2-core machine, turned a 0.3 ms MPC step into 5-20 ms at p99). One thread per process
unless the user asked otherwise; set before numpy loads its BLAS, inherited by children.
"""

import os as _os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
