"""Pinned floating-point kernels for the golden reports and the test suite.

numpy's BLAS (OpenBLAS) and numpy's own SIMD loops pick their kernels for the CPU they run
on, and different kernels add in different orders: the same lockstep flight on an Intel
machine (OpenBLAS ``SkylakeX``) and on an AMD EPYC (``Haswell``) differed in the last digits
of 11 of the 24 golden reports. Imported before numpy, this module pins both to the x86-64
AVX2 level (``Haswell`` kernels, numpy's dispatch without its AVX-512 targets), which every
x86-64 machine of the last ten years has, so the goldens are the same bits on each of them.
Children (the client, simbridge) inherit the variables. Elsewhere (aarch64) nothing is
pinned. Users' flights are not pinned: only the test suite (tests/conftest.py), the golden
tool and tests/memjoin.py import this.
"""

from __future__ import annotations

import os
import platform

#: what is set on x86-64; ``OPENBLAS_CORETYPE`` is what threadpoolctl reports back
PINNED = {
    "OPENBLAS_CORETYPE": "Haswell",
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
}


def pinned() -> bool:
    """Whether this machine has kernels to pin (x86-64)."""
    return platform.machine().lower() in ("x86_64", "amd64")


if pinned():
    os.environ.update(PINNED)
