"""The homing machine through the ``Session``, in virtual time, with the
driver's reports written by hand (engine/homing.py; docs/protocol.md 1.4.4):
what the plan asks of the driver, and what the session makes of reports
that come late, early, or not at all. The whole path with a simulated
switch is tests/realtime/test_homing.py."""

from __future__ import annotations

import pytest

from halfstep.config import parse_config
from halfstep.engine.homing import is_stop
from halfstep.engine.outcomes import Accepted, Answered, Held, Rejected
from halfstep.engine.plan import RunCut, RunDone, RunStarted
from halfstep.engine.session import Session
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.model import ChainModifier, Motor
from halfstep.protocol.parser import parse
from halfstep.protocol.replies import OK, Error, Status

MS = 1_000_000
LEAD = 5 * MS


def arm(**motor1: object) -> ArmSpec:
    keys = {"endstop": -100, "home": "L", "home_backoff": 10, **motor1}
    return parse_config({"motor": {"1": keys}}).arm


def started(session: Session) -> list[RunStarted]:
    return [c for c in session.take_changes() if isinstance(c, RunStarted)]


def status(session: Session, now_ns: int) -> Status:
    reply = session.answer("STATUS", now_ns)
    assert isinstance(reply, Status)
    return reply


def test_the_plan_marks_the_seek_and_the_touch_and_nothing_else() -> None:
    session = Session(arm(home_travel=500), lead_ns=LEAD)
    outcome = session.line("HOME", 0)
    assert isinstance(outcome, Held)
    (seek,) = started(session)
    assert seek.to_switch
    assert (seek.run.motor, seek.run.direction, seek.run.count) == (Motor(1), -1, 500)
    assert seek.run.interval_ns == 2 * MS  # home_period 2
    assert seek.run.first_ns == LEAD + 2 * MS  # one lead ahead, as any line
    # The driver cuts it at the switch, after 40 steps, at 80 ms.
    session.driver_done([RunDone(seek.run.run_id, Motor(1), -1, 40, at_switch=True)])
    assert session.next_timer_ns() == 0  # at once: the machine acts
    session.handle_timer(81 * MS)
    changes = session.take_changes()
    cut = [c for c in changes if isinstance(c, RunCut)]
    (backoff,) = [c for c in changes if isinstance(c, RunStarted)]
    assert [c.run_id for c in cut] == [seek.run.run_id]  # the engine stops it too
    assert not backoff.to_switch
    assert (backoff.run.direction, backoff.run.count) == (1, 10)
    assert backoff.run.first_ns == 81 * MS + LEAD + 2 * MS  # from now, never in the past
    # The counter is the driver's count at the edge; the correction is expected.
    assert session.engine.counters()[1] == -40 + backoff.run.steps_until(81 * MS + LEAD)
    assert all(c.expected for c in session.take_corrections())
    session.driver_done([RunDone(backoff.run.run_id, Motor(1), 1, 10)])
    session.handle_timer(110 * MS)
    (touch,) = started(session)
    assert touch.to_switch
    assert (touch.run.direction, touch.run.interval_ns, touch.run.count) == (-1, 4 * MS, 20)
    session.driver_done([RunDone(touch.run.run_id, Motor(1), -1, 10, at_switch=True)])
    session.handle_timer(160 * MS)
    answers = dict(session.take_answers())
    assert answers[outcome.ticket] == Answered(OK)
    now = status(session, 160 * MS)
    assert (now.get("1.homed"), now.get("1.position"), now.get("1.counter")) == (
        "true",
        "0",
        "-40",
    )


def test_a_report_after_the_engine_ended_the_seek_by_itself() -> None:
    # The engine runs a lead ahead: its seek of 50 is over before the
    # driver's report that it found the switch at step 49.
    session = Session(arm(home_travel=50), lead_ns=LEAD)
    outcome = session.line("HOME 1", 0)
    assert isinstance(outcome, Held)
    (seek,) = started(session)
    session.handle_timer(100 * MS)  # the engine: 50 steps by 105 ms, the run over
    assert session.engine.counters()[1] == -50
    session.driver_done([RunDone(seek.run.run_id, Motor(1), -1, 49, at_switch=True)])
    assert session.engine.counters()[1] == -49  # corrected to the driver's count
    session.handle_timer(101 * MS)
    (backoff,) = started(session)
    assert backoff.run.direction == 1  # found: it backs off, no ERR


def test_the_seek_ends_without_the_switch() -> None:
    session = Session(arm(home_travel=50), lead_ns=LEAD)
    outcome = session.line("HOME 1", 0)
    assert isinstance(outcome, Held)
    (seek,) = started(session)
    session.handle_timer(200 * MS)
    assert session.take_answers() == []  # the engine's end decides nothing
    session.driver_done([RunDone(seek.run.run_id, Motor(1), -1, 50)])
    session.handle_timer(201 * MS)
    assert dict(session.take_answers())[outcome.ticket] == Rejected(
        Error("motor 1: switch not found within home_travel (50 half-steps)"), None
    )
    assert not session.homing
    assert session.line("C!W!1,R,H,1,1", 202 * MS).reply == OK  # type: ignore[union-attr]


def test_a_home_held_behind_a_catch_up_is_answered_by_its_ticket() -> None:
    session = Session(arm(), lead_ns=LEAD, sets_per_turn=2)
    for _ in range(10):
        session.line("A!W!0,R,H,0,1", 0)  # sets that take no time
    session.line("C!W!0,R,H,0,1", 0)
    for _ in range(10):
        session.line("A!W!0,R,H,0,1", 0)
    session.handle_timer(0)
    home = session.line("HOME", 0)
    assert isinstance(home, Held)
    while session.behind or session.held:
        session.handle_timer(0)
    assert session.homing
    assert [a for a in session.take_answers() if a[0] == home.ticket] == []


def test_a_second_home_and_home_here_are_refused_while_homing() -> None:
    session = Session(arm(), lead_ns=LEAD)
    assert isinstance(session.line("HOME", 0), Held)
    for line in ("HOME", "HOME 1", "HOME HERE 1"):
        outcome = session.line(line, MS)
        assert outcome == Rejected(
            Error("homing in progress; a stop (C!W!A,N,H,0,1) cancels it"), None
        )


def test_a_session_without_a_robot_cannot_home() -> None:
    session = Session(arm(), robot=False)
    assert session.answer("HOME", 0) == Error(
        "homing on switches needs a robot with switches (serve); here there is none: "
        "HOME HERE marks motors homed where they stand"
    )


@pytest.mark.parametrize(
    ("line", "stop"),
    [
        ("C!W!A,N,H,0,1", True),
        ("C!W!A,N,S,0,1", True),
        ("C!W!1,N,U,0,1", True),
        ("C!N!0,L,H,0,1|1,N,H,0,1", True),
        ("C!W!0,L,H,1,1", False),
        ("C!W!0,L,U,0,1", False),
        ("C!W!0,I,U,0,1", False),
        ("M!W!A,N,H,0,1", False),
        ("A!W!A,N,H,0,1", False),
    ],
)
def test_what_a_stop_is(line: str, stop: bool) -> None:
    command = parse(line)
    assert isinstance(command, ChainModifier)
    assert is_stop(command) is stop


def test_a_ramped_motor_seeks_with_its_ramp_and_stops_dead_at_the_switch() -> None:
    # decisions.md 8 and 9: the seek and the back-off use the ramp; the driver
    # stops the motor at the switch at once, and the engine then plans the
    # back-off from rest there, with no slow-down past the switch.
    session = Session(arm(home_travel=500, accel=2000), lead_ns=LEAD)
    assert isinstance(session.line("HOME", 0), Held)
    (seek,) = started(session)
    assert seek.to_switch and seek.run.motion is not None
    assert (seek.run.direction, seek.run.count) == (-1, 500)
    # From rest, the k-th step at isqrt(2k * 10**18 / A) after the start (section 8).
    assert seek.run.step_ns(1) - seek.run.start_ns == 31_622_776
    session.driver_done([RunDone(seek.run.run_id, Motor(1), -1, 40, at_switch=True)])
    session.handle_timer(400 * MS)
    changes = session.take_changes()
    (backoff,) = [c for c in changes if isinstance(c, RunStarted)]
    assert [c.run_id for c in changes if isinstance(c, RunCut)] == [seek.run.run_id]
    assert not backoff.to_switch and backoff.run.motion is not None
    assert (backoff.run.direction, backoff.run.count) == (1, 10)
    assert backoff.run.motion.v0 == 0  # from rest: nothing more toward the switch
    assert session.engine.counters()[1] == -40 + backoff.run.steps_until(400 * MS + LEAD)
    session.driver_done([RunDone(backoff.run.run_id, Motor(1), 1, 10)])
    session.handle_timer(900 * MS)
    (touch,) = started(session)
    assert touch.to_switch and touch.run.direction == -1 and touch.run.motion is not None
    session.driver_done([RunDone(touch.run.run_id, Motor(1), -1, 10, at_switch=True)])
    session.handle_timer(1500 * MS)
    assert session.take_answers()[0][1] == Answered(OK)
    assert status(session, 1500 * MS).get("1.homed") == "true"
    assert session.engine.positions()[1] == 0  # home_position at the switch


@pytest.mark.parametrize("accel", [None, 2000])
def test_limits_always_do_not_hold_while_a_motor_homes_ramps_or_not(accel: int | None) -> None:
    # docs/protocol.md 1.4.4: while a motor homes its limits do not hold, so
    # a seek toward a switch past min (limits = "always") is not cut at min;
    # a ramped motor's seek was planned to rest on the limit instead.
    keys: dict[str, object] = {"home_travel": 500, "min": -50, "limits": "always"}
    if accel is not None:
        keys["accel"] = accel
    session = Session(arm(**keys), lead_ns=LEAD)
    assert isinstance(session.line("HOME", 0), Held)
    (seek,) = started(session)
    assert seek.to_switch
    assert (seek.run.direction, seek.run.count) == (-1, 500)
    assert session.take_limit_stops() == []


def test_a_home_that_homes_a_motor_clears_its_uncertain_mark() -> None:
    # decisions.md 9: an uncertain position stays so "until it is homed
    # again"; the mark was looked for among the motors of the group still
    # being homed, which is none once the last touch is over.
    session = Session(arm(home_travel=500), lead_ns=LEAD)
    session.line("C!W!1,R,H,10,1", 0)
    (move,) = started(session)
    session.handle_timer(20 * MS)
    session.driver_done([RunDone(move.run.run_id, Motor(1), 1, 9, error_bound=1)])
    assert session.uncertainty() == {Motor(1): 1}
    outcome = session.line("HOME 1", 20 * MS)
    assert isinstance(outcome, Held)
    (seek,) = started(session)
    session.driver_done([RunDone(seek.run.run_id, Motor(1), -1, 40, at_switch=True)])
    session.handle_timer(110 * MS)
    (backoff,) = started(session)
    session.driver_done([RunDone(backoff.run.run_id, Motor(1), 1, 10)])
    session.handle_timer(140 * MS)
    (touch,) = started(session)
    assert session.uncertainty() == {Motor(1): 1}  # not yet: its touch is to come
    session.driver_done([RunDone(touch.run.run_id, Motor(1), -1, 10, at_switch=True)])
    session.handle_timer(190 * MS)
    assert dict(session.take_answers())[outcome.ticket] == Answered(OK)
    assert session.uncertainty() == {}
    fields = status(session, 190 * MS)
    assert (fields.get("1.homed"), fields.get("1.uncertain"), fields.get("1.bound")) == (
        "true",
        "false",
        "0",
    )


@pytest.mark.parametrize("accel", [None, 2000])
def test_a_switch_found_before_a_stop_reached_the_driver_is_no_news(accel: int | None) -> None:
    # A stop cancels the HOME while the driver, a lead behind, has just found
    # the switch and ended the seek there on its own: the count it reports is
    # below the plan's cut, and the correction is expected (no WARNING that a
    # plan change came late), as when the switch is found during the homing.
    keys: dict[str, object] = {"home_travel": 500}
    if accel is not None:
        keys["accel"] = accel
    session = Session(arm(**keys), lead_ns=LEAD)
    outcome = session.line("HOME", 0)
    assert isinstance(outcome, Held)
    (seek,) = started(session)
    assert session.line("C!W!A,N,H,0,1", 300 * MS).reply == OK  # type: ignore[union-attr]
    cut = [c for c in session.take_changes() if isinstance(c, RunCut)]
    assert [c.run_id for c in cut] == [seek.run.run_id]
    made = cut[0].count - 2
    session.driver_done([RunDone(seek.run.run_id, Motor(1), -1, made, at_switch=True)])
    (correction,) = session.take_corrections()
    assert (correction.planned, correction.made, correction.expected) == (made + 2, made, True)
    assert session.engine.counters()[1] == -made


def test_a_stop_in_a_ramped_seek_marks_its_slow_down_to_the_switch() -> None:
    # decisions.md 8: the stop slows the seek down at A, toward the switch;
    # that run is a switch run too (the driver cuts it there), and once the
    # driver says so the engine stops the motor there as well, the
    # correction no news. A move after it, from rest, is not marked.
    session = Session(arm(accel=2000), lead_ns=LEAD)
    assert isinstance(session.line("HOME", 0), Held)
    (seek,) = started(session)
    assert session.line("C!W!A,N,H,0,1", 500 * MS) == Accepted(OK, parse("C!W!A,N,H,0,1"))
    (slow,) = started(session)
    assert slow.to_switch and slow.run.direction == -1 and slow.run.motion is not None
    assert slow.run.motion.v0 > 0  # from the seek's speed
    session.driver_done([RunDone(seek.run.run_id, Motor(1), -1, 200)])
    session.driver_done([RunDone(slow.run.run_id, Motor(1), -1, 3, at_switch=True)])
    assert session.next_timer_ns() == 500 * MS  # at once: the last time given
    session.handle_timer(510 * MS)
    assert [c.run_id for c in session.take_changes() if isinstance(c, RunCut)] == [slow.run.run_id]
    assert session.engine.counters()[1] == -203
    assert not session.engine.moving(Motor(1))
    assert all(c.expected for c in session.take_corrections())
    session.line("C!W!1,L,H,5,1", 600 * MS)
    (move,) = started(session)
    assert not move.to_switch


@pytest.mark.parametrize("line", ["R!!", "C!W!A,N,H,0,1"])
def test_only_a_stop_toward_the_switch_is_watched(line: str) -> None:
    # R!! halts the motor (no slow-down at all); a stop in the back-off slows
    # it down away from the switch: neither run is marked.
    session = Session(arm(accel=2000), lead_ns=LEAD)
    assert isinstance(session.line("HOME", 0), Held)
    (seek,) = started(session)
    session.driver_done([RunDone(seek.run.run_id, Motor(1), -1, 40, at_switch=True)])
    session.handle_timer(400 * MS)
    (backoff,) = started(session)
    assert backoff.run.direction == 1  # away from the switch
    session.line(line, 420 * MS)
    if line == "R!!":
        session.reinit_done(None)
    assert not any(c.to_switch for c in started(session))
    assert not session.homing
