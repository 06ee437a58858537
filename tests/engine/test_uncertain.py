"""Honest counters in the ``Session`` (decisions.md 9), in virtual time, exactly.

A driver's ``RunDone`` that is not exact, or a driver that is gone
(``robot_lost``), marks its motors' positions uncertain with the bound;
``STATUS`` shows it, ``HOME HERE`` clears it, the log is told
(``take_uncertain``).
"""

from __future__ import annotations

from halfstep.engine.outcomes import Accepted, Answered
from halfstep.engine.plan import RunCut, RunDone, RunStarted
from halfstep.engine.session import Session, Uncertain
from halfstep.protocol.model import Motor
from halfstep.protocol.replies import OK, Counters, Status

MS = 1_000_000


def status(session: Session, now_ns: int) -> dict[str, str]:
    outcome = session.line("STATUS", now_ns)
    assert isinstance(outcome, Answered) and isinstance(outcome.reply, Status)
    return dict(outcome.reply.fields)


def marks(fields: dict[str, str], motor: int) -> tuple[str, str]:
    return fields[f"{motor}.uncertain"], fields[f"{motor}.bound"]


def started(session: Session) -> list[RunStarted]:
    return [c for c in session.take_changes() if isinstance(c, RunStarted)]


def counters(session: Session, now_ns: int) -> tuple[int, ...]:
    outcome = session.line("I!!", now_ns)
    assert isinstance(outcome, Accepted) and isinstance(outcome.reply, Counters)
    return outcome.reply.values


def test_an_exact_end_marks_nothing() -> None:
    session = Session()
    session.line("C!W!0,R,H,3,1", 0)
    (start,) = started(session)
    session.driver_done([RunDone(start.run.run_id, Motor.BASE, 1, 3)])
    session.handle_timer(5 * MS)
    assert session.uncertainty() == {}
    assert session.take_uncertain() == []
    fields = status(session, 5 * MS)
    assert [marks(fields, m) for m in range(6)] == [("false", "0")] * 6


def test_a_run_end_with_an_error_bound_marks_its_motor_until_home_here() -> None:
    session = Session()
    session.line("C!W!0,R,H,10,1|2,L,H,10,1", 0)
    base, elbow = started(session)
    session.handle_timer(20 * MS)
    # The driver could count 7 of the base's 10 steps, give or take 3; the elbow's exactly.
    session.driver_done(
        [
            RunDone(base.run.run_id, Motor.BASE, 1, 7, error_bound=3),
            RunDone(elbow.run.run_id, Motor.ELBOW, -1, 10),
        ]
    )
    assert session.uncertainty() == {Motor.BASE: 3}
    assert session.take_uncertain() == [Uncertain(Motor.BASE, base.run.run_id, 7, 3)]
    assert counters(session, 20 * MS)[:3] == (7, 0, -10)  # the best estimate, as ever
    fields = status(session, 20 * MS)
    assert marks(fields, 0) == ("true", "3")
    assert marks(fields, 2) == ("false", "0")
    assert fields["0.position"] == "7"
    # HOME HERE of another motor leaves it; of this one clears it.
    assert session.line("HOME HERE 2", 20 * MS) == Answered(OK)
    assert session.uncertainty() == {Motor.BASE: 3}
    assert session.line("HOME HERE 0", 20 * MS) == Answered(OK)
    assert session.uncertainty() == {}
    assert marks(status(session, 20 * MS), 0) == ("false", "0")


def test_bounds_add_up_and_an_unbounded_one_is_unknown() -> None:
    session = Session()
    session.line("C!W!1,R,H,4,1", 0)
    (first,) = started(session)
    session.handle_timer(5 * MS)
    session.driver_done([RunDone(first.run.run_id, Motor.SHOULDER, 1, 4, error_bound=2)])
    session.line("C!W!1,R,H,4,1", 5 * MS)
    (second,) = started(session)
    session.handle_timer(10 * MS)
    session.driver_done([RunDone(second.run.run_id, Motor.SHOULDER, 1, 4, error_bound=5)])
    assert session.uncertainty() == {Motor.SHOULDER: 7}
    session.line("C!W!1,R,H,4,1", 10 * MS)
    (third,) = started(session)
    session.handle_timer(15 * MS)
    session.driver_done([RunDone(third.run.run_id, Motor.SHOULDER, 1, 4, error_bound=None)])
    assert session.uncertainty() == {Motor.SHOULDER: None}
    assert marks(status(session, 15 * MS), 1) == ("true", "unknown")
    assert session.line("HOME HERE", 15 * MS) == Answered(OK)
    assert session.uncertainty() == {}


def test_a_lost_driver_counts_what_it_last_reported_plus_a_bound() -> None:
    """The step process reported 40 steps of an endless jog and 2 of a 5-step
    move, then died: at 100 ms the plan had 100 and 5 due. The counters go back
    to what it reported; each motor may be off by what was due since."""
    session = Session()
    session.line("C!W!0,R,U,0,1|1,L,H,5,1|2,R,H,2,1", 0)
    jog, move, short = started(session)
    session.handle_timer(3 * MS)
    session.driver_done([RunDone(short.run.run_id, Motor.ELBOW, 1, 2)])  # over, exactly
    assert counters(session, 100 * MS)[:3] == (100, -5, 2)  # the plan's, as today
    session.robot_lost(
        "the step clock stopped (it closed its end)",
        {jog.run.run_id: 40, move.run.run_id: 2},
        100 * MS,
    )
    assert session.fault == "the step clock stopped (it closed its end)"
    assert session.engine.counters()[:3] == (40, -2, 2)
    assert session.uncertainty() == {Motor.BASE: 60, Motor.SHOULDER: 3}
    notes = session.take_uncertain()
    assert notes == [
        Uncertain(Motor.BASE, jog.run.run_id, 40, 60),
        Uncertain(Motor.SHOULDER, move.run.run_id, 2, 3),
    ]
    # Every true count the driver could have made is within the bound.
    for note, most in zip(notes, (100, 5), strict=True):
        assert note.bound is not None
        assert note.steps <= most <= note.steps + note.bound
    fields = status(session, 100 * MS)
    assert marks(fields, 0) == ("true", "60") and marks(fields, 2) == ("false", "0")


def test_a_lost_driver_that_never_reported_counts_the_steps_due_bounded_by_as_many() -> None:
    session = Session()
    session.line("C!W!3,R,U,0,1", 0)
    started(session)
    session.robot_lost("the step clock stopped (it closed its end)", None, 10 * MS)
    assert session.engine.counters()[3] == 10
    # It made between none and the ten due: the estimate is ten, off by ten at most.
    assert session.uncertainty() == {Motor.WRIST: 10}


def test_a_run_not_yet_due_when_the_driver_dies_unreported_made_none_exactly() -> None:
    """Runs go to the driver one lead ahead: one whose first step was not
    due when the driver died made none, and its motor is not uncertain."""
    session = Session(lead_ns=5 * MS)
    session.line("C!W!3,R,U,0,1|4,L,H,20,1", 0)
    assert len(started(session)) == 2
    session.robot_lost("the step clock stopped (it closed its end)", None, 3 * MS)
    assert session.engine.counters()[3:5] == (0, 0)
    assert session.uncertainty() == {}
    assert session.take_uncertain() == []


def test_a_run_it_never_named_made_nothing_by_then_and_a_cut_bounds_the_rest() -> None:
    """A run queued behind a cut one, sent after the last report: none of its
    steps counted, bounded by those due; the cut run by its cut."""
    session = Session()
    session.line("C!W!4,R,U,0,1", 0)
    (jog,) = started(session)
    session.line("C!W!4,L,U,0,1", 30 * MS)  # the jog is cut at 30 ms, the new one starts
    changes = session.take_changes()
    assert [c for c in changes if isinstance(c, RunCut)] == [
        RunCut(jog.run.run_id, Motor.HAND, 30, 30 * MS)
    ]
    (back,) = [c for c in changes if isinstance(c, RunStarted)]
    session.robot_lost("the step clock stopped (killed)", {jog.run.run_id: 25}, 50 * MS)
    assert session.uncertainty() == {Motor.HAND: 5 + 20}
    assert session.engine.counters()[4] == 25
    assert [(n.run_id, n.steps, n.bound) for n in session.take_uncertain()] == [
        (jog.run.run_id, 25, 5),
        (back.run.run_id, 0, 20),
    ]


def test_a_silent_driver_is_counted_as_it_last_said_until_it_reports() -> None:
    """Silent too long: the plan stops, the counters go back to what it last
    said, the motors are uncertain (by how much is not known yet). Then it
    answers after all: its own counts replace the estimate, and the mark lifts."""
    session = Session()
    session.line("C!W!0,R,U,0,1|1,R,U,0,1", 0)
    base, shoulder = started(session)
    session.robot_silent("the step process said nothing for 0.3 s", {base.run.run_id: 30}, 80 * MS)
    assert session.fault == "the step process said nothing for 0.3 s"
    assert session.engine.counters()[:2] == (30, 0)
    assert session.uncertainty() == {Motor.BASE: None, Motor.SHOULDER: None}
    assert counters(session, 200 * MS)[:2] == (30, 0)  # no longer running on
    session.driver_done(
        [
            RunDone(base.run.run_id, Motor.BASE, 1, 84),
            RunDone(shoulder.run.run_id, Motor.SHOULDER, 1, 83, error_bound=1),
        ]
    )
    assert session.engine.counters()[:2] == (84, 83)
    assert session.uncertainty() == {Motor.SHOULDER: 1}


def test_a_silent_driver_then_found_gone_gets_its_bound() -> None:
    session = Session()
    session.line("C!W!5,R,U,0,1", 0)
    (jog,) = started(session)
    session.robot_silent("silent", {jog.run.run_id: 30}, 80 * MS)
    assert session.uncertainty() == {Motor.PLIER: None}
    # Killed at 400 ms: it may have made every step due by then, 400.
    session.robot_lost("the step clock stopped (killed)", {jog.run.run_id: 30}, 400 * MS)
    assert session.engine.counters()[5] == 30
    assert session.uncertainty() == {Motor.PLIER: 370}
    assert session.line("HOME HERE 5", 400 * MS) == Answered(OK)
    assert session.uncertainty() == {}
