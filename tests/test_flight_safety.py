"""Issue 11, the client's side, in memory (tests/memjoin.py's vehicle core, no socket, no
wall clock): never zero thrust in the air (``link.unsafe_setpoints``), the NAV_LAND exit
through an MPC-held hover, the PX4 >= 1.14 order (stream, OFFBOARD while disarmed, arm)
with its fallback, the client's own 1 Hz HEARTBEAT, and answers awaited by ticking in
vehicle time (a vehicle that answers late flies the same flight every time)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Callable

import pytest
from memjoin import vehicle_endpoint
from pymavlink.dialects.v20 import common as M

from offboard.controllers import make_controller
from offboard.flight.phases import Phase
from offboard.flight.sequence import FlightSequence
from offboard.missions import load_mission
from offboard.report import to_json
from simbridge.core import API
from simbridge.model.vehicle import load_vehicle
from simbridge.protocol.px4 import Mode

LAND, DO_SET_MODE, ARM = (
    M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_DO_SET_MODE,
    M.MAV_CMD_COMPONENT_ARM_DISARM,
)


@pytest.fixture
def hover1(tmp_path):
    p = tmp_path / "hover1.yaml"
    p.write_text(
        "name: hover1\nduration_s: 1.0\n"
        "trajectory:\n  type: steps\n  start_ned_m: [0.0, 0.0, -0.5]\n  steps: []\n"
    )
    return load_mission(str(p))


def _decode(data: bytes) -> list:
    mav = M.MAVLink(None)
    mav.robust_parsing = True
    return [m for m in (mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


@dataclass
class Tap:
    """What the vehicle got (commands in order, setpoint thrust while it flew OFFBOARD after
    take-off) and how the link misbehaves: ``intercept(msg, core)`` returns None to pass a
    client message on, or a list of messages the "vehicle" answers instead (the command is
    then lost to the vehicle); ``hold_answers`` delays every COMMAND_ACK and HEARTBEAT by
    that many of the client's datagrams (a commander that answers in a later cycle)."""

    intercept: Callable | None = None
    hold_answers: int = 0
    commands: list = field(default_factory=list)
    air_thrust: list = field(default_factory=list)
    client_heartbeats: list = field(default_factory=list)
    # in flight (FLY), at the client's datagram n: Ctrl-C, or the vehicle's answer lost
    interrupt_at: int | None = None
    drop_answer_at: int | None = None
    fly_n: int = 0  # the client's datagrams so far in FLY


def _fly(mission, control="rates", exit_via="land", tap: Tap | None = None, seed=0):
    tap = tap or Tap()
    v = load_vehicle("paper_quad")
    seq = FlightSequence(
        mission, make_controller("paper", v, control), v, lockstep=True, exit_via=exit_via
    )
    ep = vehicle_endpoint(v, seed=seed, disturbance="none")
    core = ep.core
    inbox = [ep.encode(link, m) for link, m in core.advance(0) + core.keepalive() if link == API]
    held: list[tuple[int, bytes]] = []  # (release at datagram n, frame)
    n, clock = 0, 0.0
    seq.start(clock)
    while not seq.done:
        for d in seq.outgoing():
            n += 1
            forward = True
            for m in _decode(d):
                t = m.get_type()
                if t == "COMMAND_LONG":
                    tap.commands.append((m.command, m.param1, m.param2))
                    fake = tap.intercept(m, core) if tap.intercept else None
                    if fake is not None:
                        forward = False
                        inbox += [ep.encode(API, f) for f in fake]
                elif t == "HEARTBEAT":
                    tap.client_heartbeats.append((m.type, m.autopilot, core.time_us))
                elif t == "SET_ATTITUDE_TARGET" and seq.took_off and core.mode is Mode.OFFBOARD:
                    tap.air_thrust.append((seq.phase, m.thrust))
            if not forward:
                continue
            tap.fly_n += seq.phase is Phase.FLY
            drop = tap.drop_answer_at is not None and tap.fly_n == tap.drop_answer_at
            if drop:
                tap.drop_answer_at = None  # once
            for link, m in ep.on_datagram(API, d).out:
                if drop:
                    continue
                if link != API:
                    continue
                frame = ep.encode(link, m)
                if tap.hold_answers and m.get_type() in ("COMMAND_ACK", "HEARTBEAT"):
                    held.append((n + tap.hold_answers, frame))
                else:
                    inbox.append(frame)
        if tap.interrupt_at is not None and tap.fly_n == tap.interrupt_at:
            tap.interrupt_at = None
            seq.interrupt(clock)
            continue
        due = [f for k, f in held if k <= n]
        held = [(k, f) for k, f in held if k > n]
        inbox = due + inbox if due else inbox
        if inbox:
            batch, inbox = inbox, []
            seq.receive(batch, clock)
        else:
            clock = max(clock, seq.deadline_s)
            seq.poll(clock)
    flight, code = seq.result()
    return flight, code, tap, seq


def _ack(cmd: int, result: int):
    return M.MAVLink_command_ack_message(cmd, result, 0, 0, 245, 190)


def _check_safe(flight, tap, seq):
    r = flight.report
    assert r["link"]["unsafe_setpoints"] == 0
    assert r["vehicle_landed_disarmed"] and seq.phase is Phase.DONE
    hover = seq.hover_thrust()
    low = [(p.value, th) for p, th in tap.air_thrust if th < 0.5 * hover and p is not Phase.FLY]
    assert low == [], low[:5]


def test_the_order_is_stream_offboard_arm_and_the_exit_is_nav_land(hover1):
    flight, code, tap, seq = _fly(hover1)
    assert code == 0 and flight.report["completed"]
    _check_safe(flight, tap, seq)
    cmds = [c for c, *_ in tap.commands if c in (DO_SET_MODE, ARM, LAND)]
    assert cmds == [DO_SET_MODE, ARM, LAND]  # OFFBOARD (disarmed), arm, NAV_LAND: no Hold
    link = flight.report["link"]
    assert (link["arm_order"], link["exit"]) == ("offboard, arm", "land")


def test_a_vehicle_that_refuses_offboard_while_disarmed_is_armed_first(hover1):
    def refuse_disarmed_offboard(m, core):
        if m.command == DO_SET_MODE and int(m.param2) == 6 and not core.arming.armed:
            return [_ack(DO_SET_MODE, M.MAV_RESULT_TEMPORARILY_REJECTED)]
        return None

    flight, code, tap, seq = _fly(hover1, tap=Tap(intercept=refuse_disarmed_offboard))
    assert code == 0 and flight.report["completed"]
    _check_safe(flight, tap, seq)
    cmds = [c for c, *_ in tap.commands if c in (DO_SET_MODE, ARM, LAND)]
    assert cmds == [DO_SET_MODE] * 3 + [ARM, DO_SET_MODE, LAND]
    assert flight.report["link"]["arm_order"] == "arm, offboard"


@pytest.mark.parametrize("control", ["rates", "motors"])
def test_lost_and_refused_landing_commands_never_cost_thrust(hover1, control):
    """The end of the flight on a bad link: the first three NAV_LANDs lost, the next two
    TEMPORARILY_REJECTED. The MPC holds the vehicle all along (no zero-thrust setpoint while
    it flies OFFBOARD), then it lands and disarms."""
    n = {"land": 0}

    def lossy_land(m, core):
        if m.command != LAND:
            return None
        n["land"] += 1
        if n["land"] <= 3:
            return []  # lost
        if n["land"] <= 5:
            return [_ack(LAND, M.MAV_RESULT_TEMPORARILY_REJECTED)]
        return None

    flight, code, tap, seq = _fly(hover1, control=control, tap=Tap(intercept=lossy_land))
    assert code == 0 and flight.report["completed"]
    _check_safe(flight, tap, seq)
    assert n["land"] == 6
    if control == "rates":  # what the vehicle flew meanwhile: the MPC's hover
        held = [th for p, th in tap.air_thrust if p is Phase.LAND]
        assert len(held) > 150 and min(held) > 0.5 * seq.hover_thrust()


def test_exit_hold_goes_through_hold_then_land(hover1):
    flight, code, tap, seq = _fly(hover1, exit_via="hold")
    assert code == 0
    _check_safe(flight, tap, seq)
    modes = [(c, int(p2)) for c, p1, p2 in tap.commands if c in (DO_SET_MODE, LAND)]
    assert modes == [(DO_SET_MODE, 6), (DO_SET_MODE, 4), (LAND, 0)]
    assert flight.report["link"]["exit"] == "hold"


def test_a_vehicle_that_answers_late_flies_the_same_flight_every_time(hover1):
    """ACKs and HEARTBEATs held back 20 of the client's datagrams (a commander that answers
    cycles later, a mode shown at a later HEARTBEAT): the client never waits on the wall
    clock, so the flight completes and is the same to the bit, run after run."""

    def run():
        flight, code, tap, seq = _fly(hover1, tap=Tap(hold_answers=20))
        assert code == 0 and flight.report["completed"]
        _check_safe(flight, tap, seq)
        r = json.loads(to_json(flight.report))
        r.pop("wall_time_s"), r.pop("realtime_factor"), r.pop("solve_time_ms")
        for k in ("loop_jitter_p99_ms", "loop_period_median_ms"):
            r["link"].pop(k)
        return json.dumps(r, sort_keys=True)

    first = run()
    assert all(run() == first for _ in range(2))


def test_the_client_sends_its_own_heartbeat_at_1_hz_of_vehicle_time(hover1):
    flight, code, tap, seq = _fly(hover1)
    hbs = tap.client_heartbeats
    assert {(t, a) for t, a, _ in hbs} == {(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID)}
    ts = [t for *_, t in hbs]
    assert ts[0] == 0  # the first before anything else, at the frozen time
    gaps = [b - a for a, b in zip(ts[1:], ts[2:])]
    assert gaps and all(abs(g - 1_000_000) <= 10_000 for g in gaps), gaps
    assert len(hbs) >= int(ts[-1] / 1e6)


def test_the_counter_sees_zero_thrust_in_the_air(hover1, monkeypatch):
    """The old behaviour (zero thrust while waiting for the landing's ACK) is what
    ``link.unsafe_setpoints`` counts: with it back, a lost NAV_LAND costs 0.5 s of it."""
    from offboard.flight import phases
    from offboard.flight.exchange import Exchange

    monkeypatch.setitem(phases.STREAMED, Phase.LAND, phases.Setpoint.HOVER_THRUST)
    monkeypatch.setattr(Exchange, "_hover_setpoint", lambda self, t: (self._setpoint(None, t), 0.0))
    n = {"land": 0}

    def lose_first_land(m, core):
        if m.command == LAND:
            n["land"] += 1
            return [] if n["land"] == 1 else None
        return None

    flight, code, tap, seq = _fly(hover1, tap=Tap(intercept=lose_first_land))
    assert flight.report["link"]["unsafe_setpoints"] >= 50


def test_ctrl_c_in_flight_hovers_lands_and_exits_130(hover1):
    flight, code, tap, seq = _fly(hover1, tap=Tap(interrupt_at=200))
    assert (
        code == 130
        and "interrupted (Ctrl-C): MPC hover, then Land" in (flight.report["abort_reason"])
    )
    _check_safe(flight, tap, seq)
    assert [c for c, *_ in tap.commands][-1] == LAND


def test_a_flight_error_after_take_off_lands_the_vehicle(hover1):
    """The state answering one setpoint lost in flight: the tick times out (a flight error);
    the client does not give up the vehicle but lands it from an MPC-held hover, exit 1."""
    flight, code, tap, seq = _fly(hover1, tap=Tap(drop_answer_at=137))
    assert code == 1 and flight.report["abort_reason"].startswith("flight error: timed out")
    _check_safe(flight, tap, seq)
    assert [c for c, *_ in tap.commands][-1] == LAND
