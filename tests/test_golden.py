"""Golden lockstep reports (tests/golden/, written by ``python -m tools.golden --write``):
each mission x paper/tracking x rates/motors at seed 0, flown over MAVLink against an
embedded lockstep simbridge. A refactor keeps them bit-identical (wall-clock fields aside);
a change of behaviour regenerates them in a commit of its own."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

from tools.golden import FLIGHTS, diff, fly, load, name


def test_golden_reports_are_bit_identical():
    with ThreadPoolExecutor(2) as ex:
        reports = list(ex.map(fly, FLIGHTS))
    bad = {name(f): diff(load(f), r) for f, r in zip(FLIGHTS, reports)}
    bad = {k: v for k, v in bad.items() if v}
    assert not bad, bad
    # issue 11: no flight of the set ever streamed zero thrust in the air
    assert all(load(f)["link"]["unsafe_setpoints"] == 0 for f in FLIGHTS)
    # the set means something: the tracking MPC flies the helix sub-millimetre, the paper's
    # controller does not fly circle_fast
    assert load(("helix", "tracking", "motors"))["rmse_m"]["norm"] < 1e-3
    assert load(("circle_fast", "paper", "rates"))["rmse_m"]["norm"] > 0.5
