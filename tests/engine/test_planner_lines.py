"""``Planner.line`` with a budget: a line never works through a whole chain at once."""

from __future__ import annotations

import pytest

from halfstep.engine.events import Event, SetEnd, SetOver
from halfstep.engine.plan import Halt, Outcome, Planner, RunStarted
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.replies import OK, Counters

MS = 1_000_000


def test_a_line_behind_a_chain_of_instant_sets_waits_for_the_catch_up() -> None:
    planner = Planner(DEFAULT_ARM, 0)
    assert planner.line("C!W!0,R,H,2,1", 0) == (OK, Outcome.DONE)
    for _ in range(200):  # each takes no time: all due when the move ends, at 2 ms
        assert planner.line("A!W!0,R,H,0,1", 0) == (OK, Outcome.DONE)
    assert len(planner.engine.queued_sets()) == 200
    assert planner.line("C!W!1,R,H,5,1", 3 * MS, max_sets=64) == (OK, Outcome.BEHIND)
    assert len(planner.engine.queued_sets()) < 200  # it got on, a budget's worth
    assert planner.engine.plan()[1] is None  # the line itself was not applied
    rounds = 0
    while not planner.advance(3 * MS, max_sets=64):
        rounds += 1
    assert rounds >= 1
    assert planner.engine.queued_sets() == ()
    assert planner.line("I!!", 3 * MS, max_sets=64) == (Counters((2, 0, 0, 0, 0, 0)), Outcome.DONE)
    assert planner.line("C!W!1,R,H,5,1", 3 * MS, max_sets=64) == (OK, Outcome.DONE)
    assert planner.engine.plan()[1] is not None


def test_without_a_budget_a_line_is_applied_at_once() -> None:
    planner = Planner(DEFAULT_ARM, 0)
    planner.line("C!W!0,R,H,2,1", 0)
    for _ in range(200):
        planner.line("A!W!0,R,H,0,1", 0)
    assert planner.line("I!!", 3 * MS) == (Counters((2, 0, 0, 0, 0, 0)), Outcome.DONE)
    assert planner.engine.queued_sets() == ()


def test_a_halt_behind_a_chain_of_instant_sets_drops_it_rather_than_working_through_it() -> None:
    """A halt (a signal, a fault, a shutdown) must not first end every set due:
    250,000 of them are seconds of work, with the event loop frozen and the
    ``Halt`` not yet sent."""
    planner = Planner(DEFAULT_ARM, 0)
    planner.line("C!W!0,R,H,2,1", 0)
    for _ in range(200):  # all due when the move ends, at 2 ms
        planner.line("A!W!0,R,H,0,1", 0)
    engine = planner.engine
    ended: list[SetEnd] = []
    listener = engine._listener
    assert listener is not None

    def spy(event: Event) -> None:
        if isinstance(event, SetOver):
            ended.append(event.why)
        listener(event)

    engine._listener = spy
    planner.take_changes()
    planner.halt(3 * MS, max_sets=64)
    assert planner.take_changes()[0] == Halt()
    assert ended.count(SetEnd.ALL_ENDED) <= 64 + 1  # a budget's worth, not the 200
    assert engine.idle and engine.queued_sets() == () and engine.now_ns == 3 * MS
    assert planner.line("I!!", 3 * MS) == (Counters((2, 0, 0, 0, 0, 0)), Outcome.DONE)
    # And a fault, which halts too.
    planner.line("C!W!0,R,H,2,1", 3 * MS)
    for _ in range(200):
        planner.line("A!W!0,R,H,0,1", 3 * MS)
    ended.clear()
    planner.robot_fault("bus timeout", 6 * MS, max_sets=64)
    assert ended.count(SetEnd.ALL_ENDED) <= 64 + 1
    assert engine.idle and engine.queued_sets() == ()
    assert planner.line("I!!", 6 * MS) == (Counters((4, 0, 0, 0, 0, 0)), Outcome.DONE)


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
        ("C!W!9,N,H,0,1", False),  # malformed: its own error, in its turn
    ],
)
def test_which_lines_empty_the_chain(line: str, empties: bool) -> None:
    assert Planner(DEFAULT_ARM, 0).empties_chain(line) is empties


def test_drop_behind_ends_the_chain_where_the_engine_stands_and_halts() -> None:
    planner = Planner(DEFAULT_ARM, 0)
    planner.line("C!W!0,R,H,2,1", 0)
    for _ in range(200):
        planner.line("A!W!1,R,H,0,1", 0)
    planner.line("A!W!2,R,H,7,1", 0)
    planner.take_changes()
    assert planner.line("I!!", 3 * MS, max_sets=64) == (OK, Outcome.BEHIND)
    reached = planner.engine.now_ns
    assert reached <= 3 * MS
    planner.drop_behind()
    assert planner.engine.queued_sets() == () and planner.engine.current_set() is None
    assert any(isinstance(c, Halt) for c in planner.take_changes())
    assert planner.line("C!W!A,N,H,0,1", 3 * MS, max_sets=64) == (OK, Outcome.DONE)
    assert planner.line("I!!", 4 * MS, max_sets=64) == (Counters((2, 0, 0, 0, 0, 0)), Outcome.DONE)


def test_no_run_starts_after_the_halt_that_a_catch_up_brought_up() -> None:
    """A halt works through a turn's worth of a due chain first: the runs that
    starts go to the driver before the ``Halt``, never after it."""
    planner = Planner(DEFAULT_ARM, 0)
    planner.line("C!W!0,R,H,2,1", 0)
    for motor in range(1, 6):
        planner.line(f"A!W!{motor},R,H,0,1", 0)
        planner.line(f"A!W!{motor},R,H,100,1", 0)  # a run that starts at 2 ms
    for _ in range(200):
        planner.line("A!W!A,N,S,0,1", 0)
    planner.take_changes()
    planner.halt(3 * MS, max_sets=64)
    changes = planner.take_changes()
    halts = [i for i, c in enumerate(changes) if isinstance(c, Halt)]
    assert halts, changes
    assert not any(isinstance(c, RunStarted) for c in changes[halts[-1] :])
    assert any(isinstance(c, RunStarted) for c in changes[: halts[-1]])  # it did start some
    assert planner.engine.plan() == (None,) * 6
