"""Golden lockstep reports (tests/golden/, written by ``python -m tools.golden --write``):
each mission x paper/tracking x rates/motors at seed 0, flown over MAVLink against an
embedded lockstep simbridge. A refactor keeps them bit-identical (wall-clock fields aside);
a change of behaviour regenerates them in a commit of its own.

One test per flight (the same comparison as ``python -m tools.golden --check``), so that
``pytest -n 2`` (make test) spreads the 24 flights over its workers as it does the other tests,
and pytest-timeout bounds each flight instead of the whole set.

How a flight is flown (docs/benchmarks.md "Test suite", 2026-12-25): one flight per controller
and control mode (``OVER_UDP``) as ``tools.golden`` flies it, ``offboard-mpc --sim embedded``,
a client and a simbridge process over loopback UDP; the other 20 in memory
(``tests/memjoin.py``: the same flight sequence and vehicle core, the same MAVLink bytes, no
socket, no process start), which gave the UDP flight's report byte for byte for all 24 flights
(``json.dumps`` as ``--write`` writes it). The in-memory flight costs a third to two thirds of
the CPU of the pair of processes. Whether the UDP adapter, the embedded child and the command
line still fly the same bits is what the four ``OVER_UDP`` flights (and
``test_link_flights.py``'s hand-started helix, ``test_mavlink_flight.py``'s 20 UDP runs) keep
checking; ``python -m tools.golden --check`` still flies all 24 over UDP."""

from __future__ import annotations

import pytest
from memjoin import report

from tools.golden import FLIGHTS, comparable, diff, fly, load, name

# one real-UDP, real-process flight per controller and mode: the short missions (loop 7-8 s,
# circle_fast 17 s of vehicle time), a different one for the two modes of each controller
OVER_UDP = frozenset(
    {
        ("loop", "paper", "rates"),
        ("circle_fast", "paper", "motors"),
        ("loop", "tracking", "rates"),
        ("circle_fast", "tracking", "motors"),
    }
)


def test_over_udp_covers_every_controller_and_mode():
    assert {(c, u) for _, c, u in OVER_UDP} == {(c, u) for _, c, u in FLIGHTS}
    assert OVER_UDP <= set(FLIGHTS)


@pytest.mark.parametrize("flight", FLIGHTS, ids=name)
def test_golden_report_is_bit_identical(flight):
    got = fly(flight) if flight in OVER_UDP else comparable(report(*flight))
    bad = diff(load(flight), got)
    assert not bad, {name(flight): bad}


def test_the_golden_set_means_something():
    # issue 11: no flight of the set ever streamed zero thrust in the air
    assert all(load(f)["link"]["unsafe_setpoints"] == 0 for f in FLIGHTS)
    # the tracking MPC flies the helix sub-millimetre, the paper's controller does not fly
    # circle_fast
    assert load(("helix", "tracking", "motors"))["rmse_m"]["norm"] < 1e-3
    assert load(("circle_fast", "paper", "rates"))["rmse_m"]["norm"] > 0.5


def test_the_kernels_are_pinned():
    """The goldens are bits of one set of floating-point kernels (tools/kernels.py): on
    x86-64 the suite must run with them, whatever this CPU would pick, or a golden
    difference says the machine changed, not the code."""
    from threadpoolctl import threadpool_info

    from tools.kernels import PINNED, pinned

    blas = [i for i in threadpool_info() if i["internal_api"] == "openblas"]
    assert blas, "numpy's OpenBLAS not found"
    if pinned():
        assert {i["architecture"] for i in blas} == {PINNED["OPENBLAS_CORETYPE"]}
        from numpy._core._multiarray_umath import __cpu_features__

        assert not [f for f in ("AVX512_SKX", "AVX512_ICL", "AVX512_SPR") if __cpu_features__[f]]
