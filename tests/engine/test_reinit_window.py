"""While an ``R!!`` is under way the planner refuses motion; I!! and C!! still answer."""

from __future__ import annotations

from halfstep.engine.plan import REINITIALISING, Outcome, Planner, RunStarted
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.replies import OK, Counters, Error

MS = 1_000_000


def test_motion_waits_for_the_reinit_reply_and_nothing_changes() -> None:
    planner = Planner(DEFAULT_ARM, 0)
    assert planner.line("C!W!0,R,H,3,1", 0) == (OK, Outcome.DONE)
    planner.advance(10 * MS)
    assert planner.line("R!!", 10 * MS) == (OK, Outcome.REINIT)
    assert planner.reiniting
    planner.take_changes()
    for line in ("C!W!1,R,H,5,1", "A!W!1,R,H,5,1", "M!N!2,L,U,0,1"):
        assert planner.line(line, 11 * MS) == (REINITIALISING, Outcome.DONE)
    assert planner.take_changes() == []  # nothing reached the driver
    assert planner.engine.plan() == (None,) * 6
    assert planner.line("I!!", 12 * MS) == (Counters((3, 0, 0, 0, 0, 0)), Outcome.DONE)
    assert planner.line("C!!", 12 * MS) == (OK, Outcome.DONE)
    bad, _ = planner.line("C!W!9,R,H,1,1", 12 * MS)  # a malformed line: its own error
    assert isinstance(bad, Error) and bad != REINITIALISING and "column" in bad.message
    assert planner.reinit_done(None) == OK
    assert not planner.reiniting
    assert planner.line("C!W!1,R,H,5,1", 13 * MS) == (OK, Outcome.DONE)
    assert [type(c) for c in planner.take_changes()] == [RunStarted]


def test_each_r_bang_bang_is_waited_for_and_a_failure_ends_the_window_too() -> None:
    planner = Planner(DEFAULT_ARM, 0)
    planner.line("R!!", 0)
    planner.line("R!!", MS)
    assert planner.reinit_done(None) == OK
    assert planner.line("C!W!0,R,H,1,1", 2 * MS) == (REINITIALISING, Outcome.DONE)
    assert planner.reinit_done("bus timeout") == Error("re-init failed: bus timeout")
    assert not planner.reiniting
    reply, _ = planner.line("C!W!0,R,H,1,1", 3 * MS)
    assert reply == Error("robot fault: re-init failed: bus timeout; send R!! to re-initialise it")
