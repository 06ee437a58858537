"""A driver's correction under way and the soft limits (decisions.md 9), in
virtual time, exactly.

A cut that reaches the driver late lets the motor make more steps than the
engine planned before it; the correction says so once the driver reports the
run. The move the motor went on with was planned (and clipped) from where the
engine thought it was: it is stopped again at the limit from where the motor
really was, as a move is as it starts (engine/limits.py, ``Held.within``; a ramped
motor's motion, ``Motions.hold``). Each line goes through the ``Session`` that
``serve`` runs, with a robot: plan changes out, reports in.
"""

from __future__ import annotations

from halfstep.engine.events import Event, RunShortened
from halfstep.engine.plan import PlanChange, Run, RunCut, RunDone, RunStarted
from halfstep.engine.session import Session
from halfstep.protocol.model import Motor
from halfstep.protocol.replies import Counters, Error, Status, format_reply
from rigs.arms import limited_arm

MS = 1_000_000
S = 1000 * MS
SHOULDER = Motor.SHOULDER


def session_for(accel: int | None, high: int) -> tuple[Session, list[Event]]:
    """Motor 1 with ``max = high`` (always), ramped at ``accel`` or not."""
    arm = limited_arm([None, accel], [(None, None), (None, high)])
    seen: list[Event] = []
    return Session(arm, listener=seen.append), seen


def started(changes: list[PlanChange]) -> list[Run]:
    return [c.run for c in changes if isinstance(c, RunStarted)]


def cuts(changes: list[PlanChange]) -> list[RunCut]:
    return [c for c in changes if isinstance(c, RunCut)]


def position(session: Session, now_ns: int) -> int:
    reply = session.answer("STATUS", now_ns)
    assert isinstance(reply, Status), reply
    value = reply.get("1.position")
    assert value is not None
    return int(value)


def counter(session: Session, now_ns: int) -> int:
    reply = session.answer("I!!", now_ns)
    assert isinstance(reply, Counters), reply
    return reply.values[1]


def test_a_late_cut_corrected_stops_the_move_after_it_on_the_limit() -> None:
    """Max 10. A ``U`` toward it (planned to stop on 10), replaced at 3 ms by
    another: the engine cut the first at 3 steps and planned the second from
    3, to stop on 10 after 7. The driver made 5 of the first (the cut came
    late): the second, from 5, is cut to 5 steps, its last due at 8 ms."""
    session, seen = session_for(None, 10)
    session.line("C!W!1,R,U,0,1", 0)
    (first,) = started(session.take_changes())
    assert first.count == 10
    session.line("C!W!1,R,U,0,1", 3 * MS)
    changes = session.take_changes()
    assert [(c.run_id, c.count) for c in cuts(changes)] == [(first.run_id, 3)]
    (second,) = started(changes)
    assert second.count == 7
    assert [s.position for s in session.take_limit_stops()] == [10, 10]  # each U, as it started
    session.driver_done([RunDone(first.run_id, SHOULDER, 1, 5)])
    assert cuts(session.take_changes()) == [
        RunCut(second.run_id, SHOULDER, 5, 8 * MS, by_count=True)
    ]
    (shortened,) = [e for e in seen if isinstance(e, RunShortened)]
    assert (shortened.t_ns, shortened.run.count, shortened.end_ns) == (3 * MS, 5, 8 * MS)
    (stop,) = session.take_limit_stops()
    assert (stop.t_ns, stop.position, stop.bound) == (3 * MS, 10, "max")
    assert position(session, 20 * MS) == 10
    assert counter(session, 20 * MS) == 10
    # The driver made the 5: nothing more to correct, and the limit holds.
    session.driver_done([RunDone(second.run_id, SHOULDER, 1, 5)])
    assert counter(session, 21 * MS) == 10
    assert format_reply(session.answer("C!W!1,R,H,1,1", 21 * MS)) == (
        "ERR soft limit: motor 1 would reach 11, its max is 10"
    )


def test_a_correction_that_finds_the_motor_already_past_stops_the_move_at_once() -> None:
    """The driver made 9 of the first run, reported at 6 ms: the second, from
    9, may make one step; the engine, which had it at 3 steps by then, ends it
    on that one. The driver, a step past it, made 3 of it: the counter counts
    all 12, the motor's real position (counters never diverge silently), and
    nothing further right is taken."""
    session, _ = session_for(None, 10)
    session.line("C!W!1,R,U,0,1", 0)
    (first,) = started(session.take_changes())
    session.line("C!W!1,R,U,0,1", 3 * MS)
    (second,) = started(session.take_changes())
    session.advance(6 * MS)
    session.driver_done([RunDone(first.run_id, SHOULDER, 1, 9)])
    assert cuts(session.take_changes()) == [
        RunCut(second.run_id, SHOULDER, 1, 4 * MS, by_count=True)
    ]
    assert counter(session, 6 * MS) == 10
    session.driver_done([RunDone(second.run_id, SHOULDER, 1, 3)])
    assert counter(session, 7 * MS) == 12
    assert position(session, 7 * MS) == 12
    assert isinstance(session.answer("C!W!1,R,H,1,1", 7 * MS), Error)
    assert format_reply(session.answer("C!W!1,L,H,2,1", 7 * MS)) == "OK"


def test_the_set_a_correction_ends_gives_way_at_the_next_advance_not_in_the_report() -> None:
    """As above, with a queue behind: the report only stops the move (its
    end is past); the sets after it start at the next advance, which has a
    budget, so a driver's report never works through a long queue itself."""
    session, _ = session_for(None, 10)
    session.line("C!W!1,R,U,0,1", 0)
    (first,) = started(session.take_changes())
    session.line("C!W!1,R,U,0,1", 3 * MS)
    session.line("A!W!1,L,H,0,1", 3 * MS)  # no step: over as soon as it starts
    session.line("A!W!0,R,H,5,1", 3 * MS)
    (second,) = started(session.take_changes())
    session.advance(6 * MS)
    session.driver_done([RunDone(first.run_id, SHOULDER, 1, 9)])
    changes = session.take_changes()
    assert cuts(changes) == [RunCut(second.run_id, SHOULDER, 1, 4 * MS, by_count=True)]
    assert started(changes) == []
    session.advance(6 * MS)
    (base,) = started(session.take_changes())
    assert (base.motor, base.count, base.first_ns) == (Motor.BASE, 5, 7 * MS)


def test_a_correction_away_from_the_limit_leaves_the_move_as_it_is() -> None:
    """The driver made fewer steps than planned (a fault's estimate, say):
    the move after it has more room than it was given; it is not lengthened,
    nor cut."""
    session, seen = session_for(None, 10)
    session.line("C!W!1,R,U,0,1", 0)
    (first,) = started(session.take_changes())
    session.line("C!W!1,R,H,4,1", 3 * MS)
    session.take_changes()
    session.driver_done([RunDone(first.run_id, SHOULDER, 1, 1)])
    assert cuts(session.take_changes()) == []
    assert not [e for e in seen if isinstance(e, RunShortened)]
    assert counter(session, 20 * MS) == 5


def _ramped_replaced(extra: int) -> tuple[Session, int]:
    """Motor 1 ramped at 2000 half-steps/s**2, max 1000: a ``U`` toward it,
    replaced at 0.6 s by another, which goes on from the motion's state (at
    350, at full speed) to rest on 1000; the driver then says the first
    motion made ``extra`` steps more than the engine's cut kept."""
    session, _ = session_for(2000, 1000)
    session.line("C!W!1,R,U,0,1", 0)
    (first,) = started(session.take_changes())
    session.line("C!W!1,R,U,0,1", 600 * MS)
    changes = session.take_changes()
    session.take_limit_stops()  # each U's, as it started
    (cut,) = [c for c in cuts(changes) if c.run_id == first.run_id]
    assert cut.count == 350
    session.driver_done([RunDone(first.run_id, SHOULDER, 1, 350 + extra)])
    return session, cut.count + extra


def test_a_ramped_motion_corrected_past_the_limit_is_planned_again_to_rest_on_it() -> None:
    session, made = _ramped_replaced(20)
    changes = session.take_changes()
    runs = started(changes)
    assert runs, "the motion is planned again from its state at the correction"
    # The motion it was is cut by count: a driver late after a stall goes on
    # to where the new plan starts.
    assert cuts(changes) and all(c.by_count for c in cuts(changes))
    # Every new run's motion: from 370 at full speed it rests on 1000.
    assert made + sum(r.direction * (r.count or 0) for r in runs) == 1000
    assert all(r.motion is not None for r in runs)
    assert position(session, 5 * S) == 1000
    status = session.answer("STATUS", 5 * S)
    assert isinstance(status, Status) and status.get("1.moving") == "false"
    (stop,) = session.take_limit_stops()
    assert (stop.t_ns, stop.position, stop.bound) == (600 * MS, 1000, "max")


def test_a_ramped_motion_too_fast_to_rest_on_the_limit_slows_to_rest_as_near_as_it_can() -> None:
    """Corrected to 850 at 1,000 half-steps a second, it needs 250 to stop:
    it rests on 1100, the nearest it can at its A (as a move starting that
    fast does), and says so."""
    session, made = _ramped_replaced(500)
    assert made == 850
    runs = started(session.take_changes())
    assert made + sum(r.direction * (r.count or 0) for r in runs) == 1100
    assert position(session, 5 * S) == 1100
    (stop,) = session.take_limit_stops()
    assert (stop.t_ns, stop.position, stop.bound) == (600 * MS, 1100, "max")


def test_a_ramped_move_away_from_the_limit_after_a_reversal_is_kept() -> None:
    """Replaced at 0.6 s (at 350, at full speed) by ``L,H,400``: the motor
    slows to rest 250 further right, then goes back 400. The driver made 500
    more of the first: from 850 it slows to 1100, past the max (it cannot
    help it, as when the move started), then goes back to 700. The move is
    the way away from the limit: a correction keeps it, it is not cut to a
    rest at 1100."""
    session, _ = session_for(2000, 1000)
    session.line("C!W!1,R,U,0,1", 0)
    (first,) = started(session.take_changes())
    session.line("C!W!1,L,H,400,1", 600 * MS)
    session.take_changes()
    session.take_limit_stops()
    session.driver_done([RunDone(first.run_id, SHOULDER, 1, 850)])
    assert cuts(session.take_changes()) == []
    assert session.take_limit_stops() == []
    assert position(session, 5 * S) == 700


def test_a_slow_down_that_cannot_stop_nearer_goes_on_as_planned() -> None:
    """A cancel at 0.6 s (at 350, at full speed) leaves motor 1 slowing to
    rest 250 further right. The driver made 500 more of the first run: from
    850 the slow-down ends on 1100, past the max, and no plan stops it
    nearer. It goes on as it is: no run is cut and started again, and no
    limit stop is logged for a plan that did not change."""
    arm = limited_arm([None, 2000], [(None, None), (None, 1000)])
    session = Session(arm)
    session.line("C!W!1,R,U,0,1", 0)
    (first,) = started(session.take_changes())
    session.line("C!W!0,R,H,2,1", 600 * MS)
    session.take_changes()
    session.take_limit_stops()
    session.driver_done([RunDone(first.run_id, SHOULDER, 1, 850)])
    assert session.take_changes() == []
    assert session.take_limit_stops() == []
    for t_ms in range(610, 1300, 10):  # in turns: one jump would be a stall
        session.advance(t_ms * MS)
    assert position(session, 1300 * MS) == 1100


def test_a_run_the_driver_reported_before_the_engine_cut_it_is_counted_once() -> None:
    """The driver made all 1000 steps of a run and said so before the engine
    cut it (a stall that grew the shift: runs sent before it are ahead of the
    engine); the engine then cuts it at 0.3 s, where it had counted 90. The
    correction (910 more) comes while the engine is cutting the motion, from
    its own event: the run is cut once, its steps counted once, and the
    motor, at 1000 at 600 half-steps a second, slows to rest on 1090."""
    session, _ = session_for(2000, 1000)
    session.line("C!W!1,R,U,0,1", 0)
    (first,) = started(session.take_changes())
    assert first.count == 1000
    session.take_limit_stops()
    session.driver_done([RunDone(first.run_id, SHOULDER, 1, 1000)])
    session.line("C!W!1,R,U,0,1", 300 * MS)
    assert [c.run_id for c in cuts(session.take_changes())] == [first.run_id]
    assert counter(session, 300 * MS) == 1000
    for t_ms in range(310, 1000, 10):
        session.advance(t_ms * MS)
    assert position(session, S) == 1090
    assert [s.position for s in session.take_limit_stops()] == [1090]
