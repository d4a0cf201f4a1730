"""The client's flight sequence (``offboard.flight.sequence``), sans-IO: its phase table,
and the machine joined to the vehicle core in memory (tests/memjoin.py; no socket, no wall
clock), which must give the UDP lockstep flight's report to the bit and to the tick."""

from __future__ import annotations

import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import pytest
from memjoin import report

from offboard.flight.phases import (
    STREAMED,
    TRANSITIONS,
    Event,
    IllegalTransition,
    Phase,
    Setpoint,
    next_phase,
)
from offboard.missions import load_mission
from tools.golden import comparable, diff, load

WALL = ("wall_time_s", "realtime_factor", "solve_time_ms")
WALL_LINK = ("loop_jitter_p99_ms", "loop_period_median_ms")  # zero spacing here: no clock runs


@pytest.fixture
def hover1(tmp_path):
    """1 s of hover at 0.5 m: a whole flight (stream, arm, take-off, mission, land) in ~0.3 s."""
    p = tmp_path / "hover1.yaml"
    p.write_text(
        "name: hover1\nduration_s: 1.0\n"
        "trajectory:\n  type: steps\n  start_ned_m: [0.0, 0.0, -0.5]\n  steps: []\n"
    )
    return load_mission(str(p))


@pytest.fixture
def hover1_path(hover1, tmp_path):
    return str(tmp_path / "hover1.yaml")


def _same(r: dict, counts: bool = True) -> str:
    """The report without wall-clock figures (and, with ``counts=False``, the counts of
    messages and of stale samples: the repeated states at the frozen time)."""
    r = json.loads(json.dumps(r))
    for k in WALL:
        r.pop(k)
    counters = () if counts else ("messages_received", "messages_sent", "stale_samples")
    for k in WALL_LINK + counters:
        r["link"].pop(k)
    return json.dumps(r, sort_keys=True)


def test_the_phase_table_is_strict_and_every_phase_names_its_setpoint():
    assert set(STREAMED) == set(Phase)
    assert STREAMED[Phase.FLY] is Setpoint.CONTROLLER
    # zero thrust only before take-off; after it the MPC's hold, then hover thrust (issue 11)
    zero = {p for p in Phase if STREAMED[p] is Setpoint.ZERO_THRUST}
    assert zero == {Phase.STREAM, Phase.UNLAND, Phase.PREFLIGHT, Phase.OFFBOARD, Phase.ARM}
    assert STREAMED[Phase.HOLD] is STREAMED[Phase.LAND] is Setpoint.HOLD_POSITION
    assert STREAMED[Phase.DISARM] is Setpoint.HOVER_THRUST
    # the pre-flight checks come before anything is armed, on every way into the air
    assert next_phase(Phase.STREAM, Event.STREAMING) is Phase.PREFLIGHT
    assert next_phase(Phase.STREAM, Event.STREAMING_ARMED) is Phase.PREFLIGHT
    assert next_phase(Phase.UNLAND, Event.IN_HOLD) is Phase.PREFLIGHT
    assert next_phase(Phase.PREFLIGHT, Event.PREFLIGHT_OK) is Phase.OFFBOARD
    assert next_phase(Phase.OFFBOARD, Event.IN_OFFBOARD_DISARMED) is Phase.ARM
    assert next_phase(Phase.OFFBOARD, Event.OFFBOARD_REFUSED) is Phase.ARM
    assert next_phase(Phase.FLY, Event.FLIGHT_OVER) is Phase.LAND
    with pytest.raises(IllegalTransition, match=r"event 'armed' is not allowed in phase 'connect'"):
        next_phase(Phase.CONNECT, Event.ARMED)
    # every phase but the two ends is left somewhere, and every phase can fail
    assert {p for p, _ in TRANSITIONS} == set(Phase) - {Phase.DONE, Phase.FAILED}
    assert all(
        (p, Event.ERROR) in TRANSITIONS for p in Phase if p not in (Phase.DONE, Phase.FAILED)
    )


def test_a_whole_flight_walks_the_table(hover1):
    from memjoin import join, vehicle_endpoint

    from offboard.controllers import make_controller
    from offboard.flight.sequence import FlightSequence
    from simbridge.model.vehicle import load_vehicle

    v = load_vehicle("paper_quad")
    seq = FlightSequence(hover1, make_controller("paper", v, "motors"), v, lockstep=True)
    seen = []
    go = seq._go
    seq._go = lambda e: (go(e), seen.append(seq.phase))
    flight, code = join(seq, vehicle_endpoint(v, seed=0, disturbance="none"))
    assert code == 0 and flight.report["completed"] and flight.report["vehicle_landed_disarmed"]
    link = flight.report["link"]
    assert link["unsafe_setpoints"] == 0
    assert (link["arm_order"], link["exit"]) == ("offboard, arm", "land")
    assert seen == [
        Phase.PARAMS,
        Phase.STREAMS,
        Phase.SYNC,
        Phase.STREAM,
        Phase.PREFLIGHT,
        Phase.OFFBOARD,
        Phase.ARM,
        Phase.FLY,
        Phase.LAND,
        Phase.DISARM,
        Phase.DONE,
    ]


def _batch(mission_path: str, n: int) -> list[str]:
    """``n`` in-memory flights of one seed (in a worker process of its own)."""
    mission = load_mission(mission_path)
    return [_same(report(mission, "paper", "motors")) for _ in range(n)]


def test_20_in_memory_runs_in_5_interpreters_are_identical_to_the_tick(hover1, hover1_path):
    """In memory there is no socket and no wall clock, so nothing can race: what could make two
    runs differ is state one flight leaves behind for the next (a second run in the same
    process shows it) or something that varies between interpreters (hash seeds: set and dict
    orders). So the runs go to fresh interpreters, one per batch of <= 5 (was 99 runs in 2
    worker processes: more runs in the same interpreter add nothing the 5th does not; more
    interpreters sample more hash seeds)."""
    first = report(hover1, "paper", "motors")
    assert first["completed"] and first["exit_code"] == 0 and first["link"]["ticks"] > 300
    ref = _same(first)
    # 19 more in 4 batches, each in an interpreter of its own (max_tasks_per_child=1), two at
    # a time (the machine has two cores)
    with ProcessPoolExecutor(
        2, mp_context=multiprocessing.get_context("spawn"), max_tasks_per_child=1
    ) as ex:
        runs = [r for batch in ex.map(_batch, [hover1_path] * 4, [5, 5, 5, 4]) for r in batch]
    assert len(runs) == 19
    assert sum(r == ref for r in runs) + 1 == 20


def test_keepalives_at_the_frozen_time_never_move_the_flight(hover1):
    """The race that once cost a tick: a state the vehicle sends at its frozen time (start-up,
    or a wall-clock keepalive) must never be taken for the answer to a setpoint. Missing the
    start-up messages (the client asks for the state) or a keepalive before every datagram
    the vehicle takes in: the same report, the same ticks (only more messages, and the
    repeated states counted stale)."""
    ref = _same(report(hover1, "paper", "rates"), counts=False)
    for kw in (
        {"startup_keepalive": False},
        {"keepalive_before_each": True},
        {"startup_keepalive": False, "keepalive_before_each": True},
    ):
        r = report(hover1, "paper", "rates", **kw)
        got = _same(r, counts=False)
        assert got == ref, (kw, diff(json.loads(ref), json.loads(got)))


def test_in_memory_equals_the_udp_lockstep_golden_report():
    """tests/golden/ was flown over UDP against a simbridge process (tools/golden.py). The
    flight is one that tests/test_golden.py flies over UDP (``OVER_UDP``; the other 20 it flies
    in memory), so that one run of the suite compares both ways of flying it with one report
    (was ``step``, 6000 ticks, which test_golden.py now flies in memory: the loop's 1500 ticks
    are the same comparison)."""
    from test_golden import OVER_UDP

    flight = ("loop", "paper", "rates")
    assert flight in OVER_UDP
    assert diff(load(flight), comparable(report(*flight))) == []


def test_a_flight_error_leaves_the_machine_failed(paper_quad, hover1):
    from offboard.controllers import make_controller
    from offboard.flight.sequence import FlightError, FlightSequence

    seq = FlightSequence(
        hover1,
        make_controller("paper", paper_quad, "rates"),
        paper_quad,
        lockstep=True,
        heartbeat_timeout_s=2.0,
    )
    seq.start(0.0)
    # nothing goes out but the client's own HEARTBEAT (msg id 0), from the first moment on
    out = seq.outgoing()
    assert not seq.done and seq.deadline_s == 2.0 and len(out) == 1 and out[0][7:10] == b"\0\0\0"
    seq.poll(1.0)
    with pytest.raises(FlightError, match=r"^timed out after 2 s waiting for a HEARTBEAT$"):
        seq.poll(2.0)
    assert seq.done and seq.phase is Phase.FAILED
