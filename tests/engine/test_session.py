"""The ``Session`` in virtual time, exactly: the catch-up, held lines, the
timer it asks for, ``R!!``'s window, late sets (decisions.md 3, "No burst,
ever"). Time is a number the test passes; nothing here sleeps or reads a
private attribute."""

from __future__ import annotations

from decimal import Decimal
from fractions import Fraction

import pytest

from halfstep.engine.events import Event, SetEnd, SetOver
from halfstep.engine.outcomes import Accepted, Held, Rejected, Waiting, empties_chain
from halfstep.engine.plan import Halt, PlanChange, RunCut, RunStarted
from halfstep.engine.rates import rate_over
from halfstep.engine.session import HELD_PER_TURN, REINITIALISING, Session
from halfstep.protocol import parse
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.replies import OK, Counters, Error

MS = 1_000_000
BUDGET = 64


def accepted(session: Session, line: str, now_ns: int) -> object:
    outcome = session.line(line, now_ns)
    assert isinstance(outcome, Accepted), (line, outcome)
    return outcome.reply


def instant_chain(session: Session, count: int = 200, now_ns: int = 0) -> None:
    """A 2 ms move, then ``count`` sets that take no time: all due when it ends."""
    assert accepted(session, "C!W!0,R,H,2,1", now_ns) == OK
    for _ in range(count):
        assert accepted(session, "A!W!0,R,H,0,1", now_ns) == OK


def turns_until_caught_up(session: Session, now_ns: int) -> int:
    """``handle_timer`` calls, at one instant, until the engine is not behind."""
    turns = 0
    while session.behind:
        assert session.next_timer_ns() == now_ns, "behind: it asks to be woken at once"
        session.handle_timer(now_ns)
        turns += 1
    return turns


# -- outcomes --------------------------------------------------------------------------


def test_each_line_gets_its_outcome_and_its_parsed_command() -> None:
    session = Session()
    outcome = session.line(b"C!W!0,R,H,3,1", 0)
    assert outcome == Accepted(OK, parse("C!W!0,R,H,3,1", DEFAULT_ARM))
    assert session.line("I!!", MS) == Accepted(Counters((1, 0, 0, 0, 0, 0)), parse("I!!"))
    bad = session.line("C!W!9,R,H,1,1", MS)
    assert isinstance(bad, Rejected) and bad.command is None and "column" in bad.reply.message
    assert session.line("R!!", 2 * MS) == Waiting(parse("R!!"))
    assert session.reinit_done(None) == OK


def test_the_step_rate_limit_refuses_a_set_and_changes_nothing() -> None:
    session = Session(max_step_rate=1500)  # the base makes 1000 half-steps a second
    assert accepted(session, "C!W!0,R,U,0,1", 0) == OK
    session.take_changes()
    refused = session.line("M!W!1,R,U,0,1", MS)  # base and shoulder together: too fast
    assert isinstance(refused, Rejected) and refused.reply.message.startswith("too fast: ")
    assert refused.command == parse("M!W!1,R,U,0,1")
    assert session.take_changes() == []
    assert accepted(session, "M!W!0,N,U,0,1|1,R,U,0,1", MS) == OK  # replacing the base fits


def test_the_timer_is_one_lead_before_the_engines_next_deadline() -> None:
    session = Session(DEFAULT_ARM, 0, lead_ns=3 * MS)
    assert session.next_timer_ns() is None
    assert accepted(session, "C!W!0,R,H,5,1", 0) == OK  # from 3 ms to 8 ms (engine)
    assert session.next_timer_ns() == 0, "plan changes wait: at once"
    (change,) = session.take_changes()
    assert isinstance(change, RunStarted) and change.run.first_ns == 4 * MS
    assert session.next_timer_ns() == 5 * MS
    assert accepted(session, "A!W!1,R,H,1,1", MS) == OK
    assert session.next_timer_ns() == 5 * MS  # queued: nothing to send yet
    session.handle_timer(5 * MS)
    (started,) = session.take_changes()
    assert isinstance(started, RunStarted) and started.run.start_ns == 8 * MS
    assert session.shift_ns == 0 and session.take_shifts() == []


# -- the catch-up and held lines ------------------------------------------------------------


def test_lines_behind_a_chain_of_instant_sets_are_held_and_answered_in_order() -> None:
    session = Session(sets_per_turn=BUDGET)
    instant_chain(session)
    assert session.next_timer_ns() == 0  # changes to take
    session.take_changes()
    assert session.next_timer_ns() == 2 * MS
    session.handle_timer(2 * MS)
    assert session.behind  # 201 sets over at 2 ms: a budget's worth done
    first = session.line("A!W!1,R,H,5,1", 2 * MS)
    second = session.line("I!!", 2 * MS)
    assert first == Held(1, parse("A!W!1,R,H,5,1")) and second == Held(2, parse("I!!"))
    bad = session.line("A!W!9,R,H,5,1", 2 * MS)  # a malformed line waits for nothing
    assert isinstance(bad, Rejected)
    assert session.held == 2 and session.take_answers() == []
    assert turns_until_caught_up(session, 2 * MS) == 3  # 201 set ends, 64 a turn: 4 turns
    assert session.take_answers() == [
        (1, Accepted(OK, parse("A!W!1,R,H,5,1"))),
        (2, Accepted(Counters((2, 0, 0, 0, 0, 0)), parse("I!!"))),
    ]
    assert session.engine.queued_sets() == ()  # the move came after the whole chain
    assert session.engine.plan()[1] is not None


def test_held_lines_are_applied_a_turn_at_a_time() -> None:
    session = Session(sets_per_turn=BUDGET)
    instant_chain(session)
    session.handle_timer(2 * MS)
    tickets = [session.line("I!!", 2 * MS) for _ in range(HELD_PER_TURN + 5)]
    assert all(isinstance(t, Held) for t in tickets)
    turns_until_caught_up(session, 2 * MS)
    assert len(session.take_answers()) == HELD_PER_TURN
    assert session.next_timer_ns() == 2 * MS  # the rest: at once
    session.handle_timer(2 * MS)
    assert [ticket for ticket, _ in session.take_answers()] == list(
        range(HELD_PER_TURN + 1, HELD_PER_TURN + 6)
    )


def test_without_a_budget_a_line_is_applied_at_once() -> None:
    session = Session()
    instant_chain(session)
    assert session.line("I!!", 3 * MS) == Accepted(Counters((2, 0, 0, 0, 0, 0)), parse("I!!"))
    assert session.engine.queued_sets() == ()


@pytest.mark.parametrize("line", ["C!W!A,N,H,0,1", "C!N!2,L,H,4,1", "R!!"])
def test_a_cancel_or_r_while_behind_drops_the_chain_after_the_held_lines(line: str) -> None:
    session = Session(sets_per_turn=BUDGET)
    instant_chain(session)
    assert accepted(session, "A!W!1,R,H,50,1", 0) == OK  # behind the chain
    session.handle_timer(2 * MS)
    session.take_changes()
    held = [session.line(text, 2 * MS) for text in ("I!!", "A!W!3,R,H,500,1")]
    assert all(isinstance(h, Held) for h in held)
    outcome = session.line(line, 2 * MS)
    assert isinstance(outcome, Waiting if line == "R!!" else Accepted)
    assert not session.behind and session.held == 0
    assert [a.reply for _, a in session.take_answers()] == [  # type: ignore[union-attr]
        Counters((2, 0, 0, 0, 0, 0)),
        OK,
    ]
    changes = session.take_changes()
    assert changes[0] == Halt()  # the sets still due were dropped, every motor halted
    assert session.engine.queued_sets() == ()
    assert not any(isinstance(c, RunStarted) and c.run.motor == 1 for c in changes)
    current = session.engine.current_set()
    if line == "C!N!2,L,H,4,1":
        assert current is not None and [v.motor.value for v in current.instructions] == [2]
    else:
        assert current is None


def test_a_halt_while_behind_drops_the_chain_rather_than_working_through_it() -> None:
    """A halt (a signal, a fault, a shutdown) must not first end every set due:
    250,000 of them are seconds of work, with the ``Halt`` not yet sent."""
    ended: list[SetEnd] = []

    def spy(event: Event) -> None:
        if isinstance(event, SetOver):
            ended.append(event.why)

    session = Session(sets_per_turn=BUDGET, listener=spy)
    instant_chain(session)
    session.take_changes()
    session.halt(2 * MS)  # when the chain is due
    assert session.take_changes()[0] == Halt()
    # A budget's worth, not the 201 (and the STOP ALL's own set, over at once).
    assert ended.count(SetEnd.ALL_ENDED) == BUDGET + 1
    engine = session.engine
    assert engine.idle and engine.queued_sets() == () and engine.now_ns == 2 * MS
    assert not session.behind
    assert session.line("I!!", 3 * MS) == Accepted(Counters((2, 0, 0, 0, 0, 0)), parse("I!!"))
    # And a fault, which halts too.
    instant_chain(session, now_ns=3 * MS)
    ended.clear()
    session.robot_fault("bus timeout", 5 * MS)
    assert ended.count(SetEnd.ALL_ENDED) == BUDGET + 1
    assert engine.idle and engine.queued_sets() == ()
    assert session.fault == "bus timeout"


def test_no_run_starts_after_the_halt_that_a_catch_up_brought_up() -> None:
    session = Session(sets_per_turn=BUDGET)
    assert accepted(session, "C!W!0,R,H,2,1", 0) == OK
    for motor in range(1, 6):
        accepted(session, f"A!W!{motor},R,H,0,1", 0)
        accepted(session, f"A!W!{motor},R,H,100,1", 0)  # a run that starts at 2 ms
    for _ in range(200):
        accepted(session, "A!W!A,N,S,0,1", 0)
    session.take_changes()
    session.halt(2 * MS)
    changes = session.take_changes()
    halts = [i for i, c in enumerate(changes) if isinstance(c, Halt)]
    assert halts, changes
    assert not any(isinstance(c, RunStarted) for c in changes[halts[-1] :])
    assert any(isinstance(c, RunStarted) for c in changes[: halts[-1]])  # it did start some
    assert session.engine.plan() == (None,) * 6


def test_release_answers_every_held_line() -> None:
    session = Session(sets_per_turn=BUDGET)
    instant_chain(session)
    session.handle_timer(2 * MS)
    held = session.line("I!!", 2 * MS)
    assert isinstance(held, Held)
    gone = Error("gone")
    session.release(gone)
    assert session.take_answers() == [(held.ticket, Rejected(gone, parse("I!!")))]


@pytest.mark.parametrize(
    ("line", "empties"),
    [
        ("C!W!A,N,H,0,1", True),
        ("C!N!0,R,H,5,1", True),
        ("R!!", True),
        ("A!W!0,R,H,5,1", False),
        ("M!W!0,R,H,5,1", False),
        ("I!!", False),
        ("C!!", False),
    ],
)
def test_which_lines_empty_the_chain(line: str, empties: bool) -> None:
    assert empties_chain(parse(line)) is empties


# -- R!!'s window --------------------------------------------------------------------------


def test_motion_waits_for_the_reinit_reply_and_nothing_changes() -> None:
    session = Session()
    assert accepted(session, "C!W!0,R,H,3,1", 0) == OK
    session.handle_timer(10 * MS)
    assert isinstance(session.line("R!!", 10 * MS), Waiting)
    assert session.reiniting
    session.take_changes()
    for line in ("C!W!1,R,H,5,1", "A!W!1,R,H,5,1", "M!N!2,L,U,0,1"):
        assert session.line(line, 11 * MS) == Rejected(REINITIALISING, parse(line))
    assert session.take_changes() == []  # nothing reached the driver
    assert session.engine.plan() == (None,) * 6
    assert accepted(session, "I!!", 12 * MS) == Counters((3, 0, 0, 0, 0, 0))
    assert accepted(session, "C!!", 12 * MS) == OK
    bad = session.line("C!W!9,R,H,1,1", 12 * MS)  # a malformed line: its own error
    assert isinstance(bad, Rejected) and bad.reply != REINITIALISING
    assert session.reinit_done(None) == OK
    assert not session.reiniting
    assert accepted(session, "C!W!1,R,H,5,1", 13 * MS) == OK
    assert [type(c) for c in session.take_changes()] == [RunStarted]


def test_each_r_is_waited_for_and_a_failure_ends_the_window_too() -> None:
    session = Session()
    session.line("R!!", 0)
    session.line("R!!", MS)
    assert session.reinit_done(None) == OK
    assert session.line("C!W!0,R,H,1,1", 2 * MS) == Rejected(REINITIALISING, parse("C!W!0,R,H,1,1"))
    assert session.reinit_done("bus timeout") == Error("re-init failed: bus timeout")
    assert not session.reiniting
    outcome = session.line("C!W!0,R,H,1,1", 3 * MS)
    assert isinstance(outcome, Rejected)
    assert outcome.reply == Error(
        "robot fault: re-init failed: bus timeout; send R!! to re-initialise it"
    )


# -- late sets: no burst, ever (decisions.md 3) ----------------------------------------------


def _started(changes: list[PlanChange]) -> dict[int, int]:
    """Each started run's motor -> its first step's instant (driver time)."""
    return {c.run.motor.value: c.run.first_ns for c in changes if isinstance(c, RunStarted)}


def test_a_set_reached_late_starts_when_reached_and_everything_after_shifts() -> None:
    lead = 3 * MS
    session = Session(DEFAULT_ARM, 0, lead_ns=lead)
    assert accepted(session, "C!W!0,R,H,5,1", 0) == OK  # engine 3 ms to 8 ms
    assert accepted(session, "A!W!1,R,H,4,1", 0) == OK
    assert accepted(session, "A!W!2,R,H,4,1", 0) == OK
    session.take_changes()
    assert session.next_timer_ns() == 5 * MS
    session.handle_timer(20 * MS)  # woken 15 ms late: the set was due at 8 ms
    assert session.shift_ns == 15 * MS
    assert session.take_shifts() == [15 * MS]
    interval = DEFAULT_ARM[1].interval_ns(Decimal(1))
    # It starts one lead after now (23 ms), not at 8 ms: no step is due in the past.
    assert _started(session.take_changes()) == {1: 23 * MS + interval}
    assert accepted(session, "I!!", 20 * MS) == Counters((5, 0, 0, 0, 0, 0))
    # The set after it is shifted just as much: due one lead before 23 ms + 4 steps.
    assert session.next_timer_ns() == 23 * MS + 4 * interval - lead
    session.handle_timer(23 * MS + 4 * interval - lead)
    assert session.take_shifts() == []
    assert _started(session.take_changes()) == {2: 23 * MS + 4 * interval + interval}


def test_lateness_within_the_lead_shifts_nothing() -> None:
    session = Session(DEFAULT_ARM, 0, lead_ns=3 * MS)
    accepted(session, "C!W!0,R,H,5,1", 0)
    accepted(session, "A!W!1,R,H,4,1", 0)
    session.take_changes()
    session.handle_timer(8 * MS)  # 3 ms late: the set's start is now, still not past
    assert session.shift_ns == 0 and session.take_shifts() == []
    interval = DEFAULT_ARM[1].interval_ns(Decimal(1))
    assert _started(session.take_changes()) == {1: 8 * MS + interval}


def test_a_cut_reached_late_is_counted_by_the_ledger_not_shifted() -> None:
    """The set's own runs end where it ends: only what starts after it shifts."""
    session = Session(DEFAULT_ARM, 0, lead_ns=3 * MS)
    accepted(session, "C!N!0,R,H,5,1|1,R,U,0,1", 0)  # over when the base ends, at 8 ms
    session.take_changes()
    session.handle_timer(20 * MS)
    cuts = [c for c in session.take_changes() if isinstance(c, RunCut)]
    assert [c.motor.value for c in cuts] == [1]


def test_without_a_robot_nothing_is_ever_late() -> None:
    """``simulate``: the ideal timeline, whenever the next line comes."""
    session = Session(robot=False)
    accepted(session, "C!W!0,R,H,5,1", 0)
    accepted(session, "A!W!1,R,H,4,1", 0)
    assert accepted(session, "I!!", 20 * MS) == Counters((5, 4, 0, 0, 0, 0))  # 2 ms each
    assert session.shift_ns == 0
    assert session.take_changes() == [] and session.take_shifts() == []


def test_the_rate_limit_is_exact_at_its_edge() -> None:
    """A set that asks exactly the limit fits; one half-step a second more does not."""
    assert rate_over([3, 3, 3], 1_000_000_000) is None  # 3 * 1e9/3, exactly
    assert rate_over([3, 3, 3], 999_999_999) == 1_000_000_000
    assert rate_over([1_000_000, 1_000_000], 2_000) is None
    assert rate_over([1_000_000, 999_999], 2_000) == Fraction(1_000, 1) + Fraction(10**9, 999_999)
    assert rate_over([], 1) is None
    session = Session(max_step_rate=2_000)  # the default arm: 1,000 a second a motor
    assert accepted(session, "C!W!0,R,U,0,1|1,R,U,0,1", 0) == OK
    refused = session.line("M!W!2,R,U,0,3", MS)  # 2,000 + 333.3...
    assert isinstance(refused, Rejected)
    assert refused.reply.message.startswith("too fast: this would make 2,333 half-steps")
