"""Positions, ``STATUS``, ``HOME HERE`` and soft limits, in virtual time,
exactly (decisions.md 9; docs/protocol.md 1.4). Each line goes through the
``Session`` that ``serve`` and ``simulate`` run; nothing reads a private
attribute."""

from __future__ import annotations

import pytest

from halfstep.engine.limits import WALK_BUDGET
from halfstep.engine.outcomes import Answered, Rejected
from halfstep.engine.plan import RunCut, RunDone, RunStarted
from halfstep.engine.session import Session
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec, MotorSpec
from halfstep.protocol.model import Motor
from halfstep.protocol.replies import OK, Counters, Error, Status, format_reply, parse_reply

MS = 1_000_000
S = 1000 * MS


def arm_with(motor: int = 1, **limits: object) -> ArmSpec:
    specs = list(DEFAULT_ARM.motors)
    base = specs[motor]
    specs[motor] = MotorSpec(base.name, base.interval, base.halfsteps_per_degree, **limits)  # type: ignore[arg-type]
    return ArmSpec(tuple(specs))


def sim(arm: ArmSpec = DEFAULT_ARM) -> Session:
    return Session(arm, robot=False)


def status(session: Session, now_ns: int) -> Status:
    reply = session.answer("STATUS", now_ns)
    assert isinstance(reply, Status), reply
    return reply


def position(session: Session, motor: int, now_ns: int) -> int:
    value = status(session, now_ns).get(f"{motor}.position")
    assert value is not None
    return int(value)


def counters(session: Session, now_ns: int) -> tuple[int, ...]:
    reply = session.answer("I!!", now_ns)
    assert isinstance(reply, Counters), reply
    return reply.values


# -- positions ---------------------------------------------------------------------


def test_positions_follow_every_half_step_and_survive_a_counter_reset() -> None:
    session = sim()
    assert session.answer("C!W!0,R,H,10,1|1,L,H,4,1", 0) == OK
    assert position(session, 0, 3 * MS) == 3
    assert position(session, 1, 3 * MS) == -3
    assert session.answer("C!!", 3 * MS) == OK
    assert counters(session, 3 * MS)[:2] == (0, 0)
    assert position(session, 0, 3 * MS) == 3  # C!! resets counters, never positions
    assert counters(session, 20 * MS)[:2] == (7, -1)
    assert position(session, 0, 20 * MS) == 10
    assert position(session, 1, 20 * MS) == -4


def test_back_to_initial_goes_to_counter_zero_not_position_zero() -> None:
    session = sim()
    session.answer("C!W!0,R,H,10,1", 0)
    session.answer("C!!", 20 * MS)
    session.answer("C!W!0,R,H,5,1", 20 * MS)
    session.answer("A!W!0,R,U,0,1", 20 * MS)
    session.answer("C!W!0,I,U,0,1", 30 * MS)  # counter 5: back 5
    assert counters(session, 40 * MS)[0] == 0
    assert position(session, 0, 40 * MS) == 10


def test_a_driver_correction_moves_the_position_with_the_counter() -> None:
    session = Session()  # a robot: plan changes out, reports in
    session.line("C!W!1,R,H,10,1", 0)
    (started,) = session.take_changes()
    assert isinstance(started, RunStarted)
    session.line("C!W!A,N,S,0,1", 5 * MS)  # the engine counts 5
    assert next(c for c in session.take_changes() if isinstance(c, RunCut)).count == 5
    run = started.run
    session.driver_done([RunDone(run.run_id, Motor.SHOULDER, 1, 4)])  # it made 4
    assert counters(session, 6 * MS)[1] == 4
    assert position(session, 1, 6 * MS) == 4


def test_a_correction_of_steps_before_a_reset_moves_the_position_only() -> None:
    session = Session()
    session.line("C!W!1,R,H,10,1", 0)
    (started,) = session.take_changes()
    assert isinstance(started, RunStarted)
    session.line("C!!", 3 * MS)  # 3 steps counted, then the counter is 0
    session.line("C!W!A,N,S,0,1", 5 * MS)  # steps 4 and 5 counted after it
    run = started.run
    session.driver_done([RunDone(run.run_id, Motor.SHOULDER, 1, 2)])  # only 2 made
    # Steps 3, 4, 5 were not made: the counter loses the two it counted after
    # C!!, the position all three.
    assert counters(session, 6 * MS)[1] == 0
    assert position(session, 1, 6 * MS) == 2


# -- STATUS and HOME HERE ----------------------------------------------------------


def test_status_fields_in_order() -> None:
    session = sim()
    session.answer("C!W!2,L,H,10,1", 0)
    session.answer("A!W!2,R,H,1,1", 0)
    reply = status(session, 4 * MS)
    keys = [key for key, _ in reply.fields]
    assert keys[:3] == ["chain", "fault", "reinit"]
    assert keys[3:9] == [
        "0.position",
        "0.counter",
        "0.homed",
        "0.uncertain",
        "0.moving",
        "0.bound",
    ]
    assert len(keys) == 3 + 6 * 6
    assert reply.get("chain") == "2"
    assert reply.get("2.position") == "-4"
    assert reply.get("2.moving") == "true"
    assert reply.get("0.moving") == "false"
    assert reply.get("2.uncertain") == "false"
    line = format_reply(reply)
    assert line.startswith("OK chain=2 fault=false reinit=false 0.position=0 0.counter=0 ")
    assert parse_reply(line) == reply


def test_home_here_sets_home_position_and_marks_homed() -> None:
    session = sim(arm_with(1, home_position=-7))
    session.answer("C!W!1,R,H,20,1|2,R,H,3,1", 0)
    assert session.answer("HOME HERE 1", 30 * MS) == OK
    reply = status(session, 30 * MS)
    assert (reply.get("1.position"), reply.get("1.counter"), reply.get("1.homed")) == (
        "-7",
        "20",
        "true",
    )
    assert (reply.get("2.position"), reply.get("2.homed")) == ("3", "false")
    assert session.answer("home here", 30 * MS) == OK  # any case; every motor
    assert status(session, 30 * MS).get("2.position") == "0"


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("HOME", "no motor has a switch (endstop) configured; HOME HERE marks motors"),
        ("HOME 3", "motor 3 has no switch (endstop) configured; HOME HERE marks motors"),
        ("HOME HERE 7", "no such motor: 7; motors are 0 to 5"),
        ("HOME HERE 1,1", "motor 1 is named twice"),
        ("HOME HERE 1 2", "malformed HOME HERE line"),
        ("HOME THERE", "malformed HOME line"),
        ("STATUS 1", "STATUS takes nothing after it"),
    ],
)
def test_words_refused_change_nothing(line: str, message: str) -> None:
    session = sim()
    session.answer("C!W!0,R,H,5,1", 0)
    before = status(session, MS)
    reply = session.answer(line, MS)
    assert isinstance(reply, Error)
    assert reply.message.startswith(message)
    assert status(session, MS) == before


def test_home_here_on_a_moving_motor_is_refused() -> None:
    session = sim()
    session.answer("C!W!0,R,H,5,1", 0)
    assert session.answer("HOME HERE 1,0", MS) == Error(
        "motor 0 is moving; stop it before HOME HERE"
    )
    assert status(session, MS).get("1.homed") == "false"  # nothing marked
    assert session.answer("HOME HERE 1,0", 5 * MS) == OK  # the move is over


def test_a_word_is_answered_with_no_command() -> None:
    session = sim()
    outcome = session.line(b"STATUS", 0)
    assert isinstance(outcome, Answered) and outcome.command is None
    refused = session.line(b"HOME", 0)
    assert isinstance(refused, Rejected) and refused.command is None


# -- soft limits: the issue's example ------------------------------------------------


def test_the_issues_example_on_sim_with_max_500() -> None:
    session = sim(arm_with(1, max=500))
    assert session.answer("HOME HERE 1", 0) == OK
    assert session.answer("C!W!1,R,H,600,1", 0) == Error(
        "soft limit: motor 1 would reach 600, its max is 500"
    )
    assert counters(session, 10 * MS) == (0,) * 6  # nothing moves
    assert session.answer("C!W!1,R,U,0,1", 10 * MS) == OK
    assert position(session, 1, 509 * MS) == 499
    reply = status(session, 510 * MS)
    assert (reply.get("1.position"), reply.get("1.moving"), reply.get("chain")) == (
        "500",
        "false",
        "0",  # a U stopped at its limit ends there: the W set is over
    )
    assert counters(session, 2 * S)[1] == 500
    stops = session.take_limit_stops()
    assert [(s.t_ns, s.motor, s.position, s.bound) for s in stops] == [
        (10 * MS, Motor.SHOULDER, 500, "max")
    ]


def test_limits_hold_only_once_homed_unless_always() -> None:
    homed = sim(arm_with(1, max=5))
    assert homed.answer("C!W!1,R,H,600,1", 0) == OK  # not homed: no limit yet
    always = sim(arm_with(1, max=5, limits_always=True))
    assert always.answer("C!W!1,R,H,6,1", 0) == Error(
        "soft limit: motor 1 would reach 6, its max is 5"
    )
    assert always.answer("C!W!1,R,H,5,1", 0) == OK


# -- soft limits on every chain shape -------------------------------------------------


def limited(**limits: object) -> Session:
    return sim(arm_with(1, limits_always=True, **limits))


def test_cancel_checks_from_where_the_motor_stands_now() -> None:
    session = limited(min=-10, max=10)
    session.answer("C!W!1,R,H,8,1", 0)
    assert session.answer("C!W!1,R,H,6,1", 4 * MS) == OK  # 4 + 6
    assert session.answer("C!W!1,R,H,5,1", 6 * MS) == Error(  # 6 + 5
        "soft limit: motor 1 would reach 11, its max is 10"
    )
    assert counters(session, S)[1] == 10


def test_cancel_refused_changes_nothing() -> None:
    session = limited(min=-10, max=10)
    session.answer("C!W!1,R,H,8,1", 0)
    assert session.answer("C!W!1,L,H,15,1", 4 * MS) == Error(
        "soft limit: motor 1 would reach -11, its min is -10"
    )
    assert counters(session, 20 * MS)[1] == 8  # the first move went on, whole


def test_append_checks_after_everything_queued() -> None:
    session = limited(max=10)
    assert session.answer("C!W!1,R,H,4,1", 0) == OK
    assert session.answer("A!W!1,R,H,4,1", 0) == OK
    assert session.answer("A!W!1,R,H,3,1", 0) == Error(
        "soft limit: motor 1 would reach 11, its max is 10"
    )
    assert session.answer("A!W!1,R,H,2,1", 0) == OK
    assert counters(session, S)[1] == 10


def test_merge_rechecks_the_queue_from_its_new_start() -> None:
    session = limited(max=10)
    session.answer("C!W!1,R,H,2,1", 0)
    session.answer("A!W!1,R,H,8,1", 0)  # ends at 10
    # Merged at 1 ms: 1 made, then 3 more: the queued 8 would end at 12.
    assert session.answer("M!W!1,R,H,3,1", MS) == Error(
        "soft limit: motor 1 would reach 12, its max is 10"
    )
    assert session.answer("M!W!1,R,H,1,1", MS) == OK  # 1 + 1 + 8
    assert counters(session, S)[1] == 10


def test_merge_of_another_motor_keeps_the_first_ones_move() -> None:
    session = limited(max=10)
    session.answer("C!W!1,R,H,6,1", 0)
    session.answer("A!W!1,R,H,4,1", 0)
    assert session.answer("M!W!0,R,H,20,1", 2 * MS) == OK
    assert session.answer("A!W!1,R,H,1,1", 2 * MS) == Error(
        "soft limit: motor 1 would reach 11, its max is 10"
    )


def test_a_first_ended_set_stops_the_others_where_the_engine_does() -> None:
    session = limited(max=10)
    # N: over when motor 0's 3 half-steps are done; motor 1 has made 3 of 50.
    assert session.answer("C!N!0,R,H,3,1|1,R,S,0.05,1", 0) == OK
    assert session.answer("A!W!1,R,H,7,1", 0) == OK  # 3 + 7
    assert session.answer("A!W!1,R,H,1,1", 0) == Error(
        "soft limit: motor 1 would reach 11, its max is 10"
    )
    assert counters(session, S)[1] == 10


def test_a_wait_set_takes_each_move_to_its_end() -> None:
    session = limited(max=10)
    assert session.answer("C!W!0,R,H,3,1|1,R,H,11,1", 0) == Error(
        "soft limit: motor 1 would reach 11, its max is 10"
    )


def test_back_to_initial_is_checked_against_counter_zero() -> None:
    session = limited(min=-5, max=10)
    session.answer("C!W!1,L,H,5,1", 0)
    session.answer("C!!", 10 * MS)  # counter 0 at position -5
    session.answer("C!W!1,R,H,10,1", 10 * MS)  # position 5, counter 10
    assert session.answer("A!W!1,I,U,0,1", 10 * MS) == OK  # back to -5: the min
    assert session.answer("A!W!1,L,H,1,1", 10 * MS) == Error(
        "soft limit: motor 1 would reach -6, its min is -5"
    )
    assert position(session, 1, S) == -5


def test_seconds_and_unlimited_moves_stop_at_the_limit() -> None:
    session = limited(min=-4)
    assert session.answer("C!W!1,L,S,1,1", 0) == OK  # 1000 half-steps asked
    assert counters(session, S)[1] == -4
    assert session.answer("C!W!1,L,U,0,1", S) == OK  # at the limit: no step
    assert counters(session, 2 * S)[1] == -4
    assert session.answer("C!W!1,R,U,0,2", 2 * S) == OK  # away from it: no limit
    assert counters(session, 3 * S)[1] == 496


def test_degrees_are_checked_in_half_steps() -> None:
    session = limited(max=100)  # 4096/360 half-steps a degree: 9 degrees = 102
    assert session.answer("C!W!1,R,D,9,1", 0) == Error(
        "soft limit: motor 1 would reach 102, its max is 100"
    )
    assert session.answer("C!W!1,R,D,8.7,1", 0) == OK  # 98.98...: 99
    assert counters(session, S)[1] == 99


def test_a_stop_move_takes_no_step_and_is_never_refused() -> None:
    session = limited(max=0)
    assert session.answer("C!W!1,N,H,5000,1", 0) == OK
    assert session.answer("A!W!1,R,H,0,1", 0) == OK


def test_home_here_moves_the_limits_under_a_motor() -> None:
    session = sim(arm_with(1, min=0, max=100, home_position=100))
    session.answer("C!W!1,L,H,50,1", 0)
    session.answer("HOME HERE 1", S)  # position 100
    assert session.answer("C!W!1,R,H,1,1", S) == Error(
        "soft limit: motor 1 would reach 101, its max is 100"
    )
    assert session.answer("C!W!1,L,H,100,1", S) == OK


def test_without_limits_homing_changes_no_reply() -> None:
    session = sim()
    assert session.answer("HOME HERE", 0) == OK
    assert session.answer("C!W!1,R,H,100000,1", 0) == OK
    assert session.answer("A!W!1,L,U,0,1", 0) == OK
    assert counters(session, 200 * S)[1] == 0  # 100 s each way
    assert session.take_limit_stops() == []


def test_past_the_walk_budget_the_engine_still_stops_at_the_limit() -> None:
    session = limited(max=10)
    session.answer("C!W!1,R,H,1,1", 0)
    for _ in range(WALK_BUDGET + 5):
        assert session.answer("A!W!1,N,H,0,1", 0) == OK  # no step, no time
    assert session.answer("A!W!1,R,H,5,1", 0) == OK  # 1 + 5: checked, fine
    assert session.answer("A!W!1,R,H,5,1", 0) == Error(
        "soft limit: motor 1 would reach 11, its max is 10"
    )
    # A merge walks the queue again, up to the budget: what lies past it is
    # taken unchecked, and the engine stops it at the limit as it starts.
    assert session.answer("M!W!1,R,H,4,1", 0) == OK  # 4 + 5 = 9: it would pass
    assert session.answer("A!W!1,R,H,5,1", 0) == OK  # 14: past the budget
    assert counters(session, S)[1] == 10
    assert [(s.position, s.bound) for s in session.take_limit_stops()] == [(10, "max")]


def test_home_here_under_a_queued_move_is_stopped_at_the_limit() -> None:
    session = sim(arm_with(1, max=5, home_position=5))
    session.answer("C!W!1,N,S,0.05,1", 0)  # 50 ms standing still
    assert session.answer("A!W!1,R,H,5,1", 0) == OK  # not homed: no limit yet
    assert session.answer("HOME HERE 1", 10 * MS) == OK  # still: at 5, the max
    assert counters(session, S)[1] == 0  # the queued move stopped at once
    assert position(session, 1, S) == 5
    assert [(s.t_ns, s.position) for s in session.take_limit_stops()] == [(50 * MS, 5)]


def test_an_append_is_checked_from_where_the_engine_will_stop_a_queued_move() -> None:
    session = sim(arm_with(1, max=5, home_position=5))
    session.answer("C!W!1,N,S,0.05,1", 0)
    session.answer("A!W!1,R,H,5,1", 0)  # not homed: taken; it will stop at once
    session.answer("A!W!1,L,H,3,1", 0)
    session.answer("HOME HERE 1", 10 * MS)  # at 5, the max
    assert session.answer("A!W!1,R,H,4,1", 10 * MS) == Error(
        "soft limit: motor 1 would reach 6, its max is 5"
    )
    assert session.answer("A!W!1,R,H,2,1", 10 * MS) == OK  # 5, then 2, then 4
    assert position(session, 1, S) == 4
