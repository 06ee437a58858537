"""What the engine shows a driver: plan(), next_deadline(), the set views, and cost."""

from __future__ import annotations

import math

import pytest

from halfstep.engine import (
    Engine,
    InstructionStarted,
    InstructionStopped,
    InstructionView,
    QueuedView,
    Run,
    SetOver,
    SetStarted,
    SetView,
    ramp,
)
from halfstep.protocol import parse
from halfstep.protocol.model import Motor, WaitMode
from halfstep.protocol.replies import Counters

from . import MS, Rig, S, counters


def _shape(run: Run | None) -> tuple[int, int, int | None, int] | None:
    if run is None:
        return None
    return (run.first_ns, run.interval_ns, run.count, run.direction)


# -- plan() ----------------------------------------------------------------------


def test_plan_holds_each_motors_run() -> None:
    rig = Rig()
    rig.send("0,L,H,2,1", 0)
    rig.engine.advance(7 * MS)  # base at -2
    rig.send("0,I,U,0,3|1,R,H,5,2|2,L,U,0,3|3,R,S,0.0105,1|4,N,S,1,1|5,L,H,0,1", 7 * MS)
    assert [_shape(r) for r in rig.engine.plan()] == [
        (10 * MS, 3 * MS, 2, 1),  # back to 0 from -2: up
        (9 * MS, 2 * MS, 5, 1),
        (10 * MS, 3 * MS, None, -1),
        (8 * MS, MS, 10, 1),  # 10 steps within 10.5 ms
        None,  # N: no step
        None,  # no half-step to make
    ]
    assert [r.motor for r in rig.engine.plan() if r is not None] == [
        Motor.BASE,
        Motor.SHOULDER,
        Motor.ELBOW,
        Motor.WRIST,
    ]


def test_a_run_leaves_the_plan_when_it_ends_or_stops() -> None:
    rig = Rig()
    rig.send("0,R,H,2,1|1,R,U,0,1", 0)
    rig.engine.advance(2 * MS)
    assert rig.engine.plan()[0] is None
    assert rig.engine.plan()[1] is not None
    rig.send("C!W!2,R,H,1,1", 3 * MS)
    assert [r is not None for r in rig.engine.plan()] == [False, False, True, False, False, False]


def test_a_replaced_run_gets_a_new_id_and_the_stopped_one_is_cut() -> None:
    rig = Rig()
    rig.send("0,R,U,0,1", 0)
    [old] = [r for r in rig.engine.plan() if r is not None]
    rig.send("M!D!0,R,U,0,2", 3 * MS + 1)
    new = rig.engine.plan()[0]
    assert new is not None
    assert new.run_id > old.run_id
    assert _shape(new) == (5 * MS + 1, 2 * MS, None, 1)
    [stopped] = rig.of(InstructionStopped)
    assert stopped.run == Run(old.run_id, Motor.BASE, 1, MS, MS, 3)


def test_run_arithmetic() -> None:
    run = Run(7, Motor.WRIST, -1, 5 * MS, 2 * MS, 4)
    assert run.start_ns == 3 * MS
    assert [run.step_ns(k) for k in range(1, 5)] == [5 * MS, 7 * MS, 9 * MS, 11 * MS]
    assert run.last_ns == 11 * MS
    assert [run.steps_until(t) for t in (0, 5 * MS - 1, 5 * MS, 10 * MS, 11 * MS, S)] == [
        0,
        0,
        1,
        3,
        4,
        4,
    ]
    assert run.truncated(8 * MS) == Run(7, Motor.WRIST, -1, 5 * MS, 2 * MS, 2)
    endless = Run(8, Motor.BASE, 1, MS, MS, None)
    assert endless.last_ns is None
    assert endless.steps_until(10**18) == 10**12
    assert endless.truncated(3 * MS).count == 3


# -- next_deadline() -------------------------------------------------------------


def test_next_deadline_walks_through_instruction_and_set_ends() -> None:
    rig = Rig()
    assert rig.engine.next_deadline() is None
    rig.send("0,R,H,3,1|1,R,H,5,1", 0)
    rig.send("A!W!2,R,H,2,1", 0)
    deadlines = []
    while (deadline := rig.engine.next_deadline()) is not None:
        deadlines.append(deadline)
        rig.engine.advance(deadline)
    assert deadlines == [3 * MS, 5 * MS, 7 * MS]
    assert rig.engine.idle


def test_next_deadline_of_an_endless_set_is_its_instruction_ends() -> None:
    rig = Rig()
    rig.send("0,R,U,0,1|1,R,H,4,1", 0)
    assert rig.engine.next_deadline() == 4 * MS
    rig.engine.advance(4 * MS)
    assert rig.engine.next_deadline() is None
    assert not rig.engine.idle


def test_next_deadline_of_a_nowait_set_is_its_first_end() -> None:
    rig = Rig()
    rig.send("C!N!0,R,U,0,1|1,N,S,0.25,1|2,R,H,400,1", 0)
    assert rig.engine.next_deadline() == 250 * MS
    rig.engine.advance(250 * MS)
    assert rig.engine.idle
    assert rig.engine.next_deadline() is None


def test_an_engine_can_start_at_any_instant_and_time_only_goes_forward() -> None:
    engine = Engine(now_ns=5 * S)
    assert engine.now_ns == 5 * S
    engine.apply(parse("0,R,H,1,1"), 5 * S)
    assert engine.next_deadline() == 5 * S + MS
    with pytest.raises(ValueError, match="forward"):
        engine.advance(5 * S - 1)
    assert engine.now_ns == 5 * S


# -- the set views ---------------------------------------------------------------


def test_current_set_shows_each_instruction() -> None:
    rig = Rig()
    assert rig.engine.current_set() is None
    line = "C!N!0,R,H,2,1|1,L,U,0,2"
    rig.send(line, MS)
    instructions = parse(line).instruction_set.instructions  # type: ignore[union-attr]
    base, shoulder = rig.engine.plan()[:2]
    assert rig.engine.current_set() == SetView(
        1,
        WaitMode.NOWAIT,
        (
            InstructionView(Motor.BASE, instructions[0], MS, 3 * MS, False, base),
            InstructionView(Motor.SHOULDER, instructions[1], MS, None, False, shoulder),
        ),
    )


def test_current_set_shows_an_ended_instruction_as_it_finally_stands() -> None:
    rig = Rig()
    rig.send("0,R,H,2,1|1,R,U,0,1", 0)
    rig.engine.advance(10 * MS)
    view = rig.engine.current_set()
    assert view is not None
    ended = view.instructions[0]
    assert (ended.ended, ended.end_ns) == (True, 2 * MS)
    assert ended.run is not None
    assert ended.run.count == 2
    assert view.instructions[1].ended is False


def test_queued_sets_in_order_with_a_limit() -> None:
    rig = Rig()
    rig.send("0,R,U,0,1", 0)
    lines = ["A!D!1,R,H,1,1", "A!N!2,R,H,1,1|3,L,H,1,1", "A!W!A,N,S,1,1"]
    for line in lines:
        rig.send(line, 0)
    expected = tuple(
        QueuedView(index, mode, parse(line).instruction_set)  # type: ignore[union-attr]
        for index, mode, line in zip(
            (2, 3, 4), (WaitMode.WAIT, WaitMode.NOWAIT, WaitMode.WAIT), lines, strict=True
        )
    )
    assert rig.engine.queued_sets() == expected
    assert rig.engine.queued_sets(2) == expected[:2]
    assert rig.engine.queued_sets(0) == ()
    assert rig.engine.queued_sets(10) == expected
    assert rig.engine.queue_length == 3


# -- cost --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "line",
    ["0,R,H,1000000000,1", "0,R,S,1000000,1", "0,R,D,87890625,1"],  # 87890625 deg = 10**9 steps
)
def test_a_billion_step_move_costs_what_a_short_one_does(line: str) -> None:
    rig = Rig()
    rig.send(line, 0)
    [run] = [r for r in rig.engine.plan() if r is not None]
    assert run.count == 10**9
    assert rig.send("I!!", 500_000 * S) == Counters(counters((0, 5 * 10**8)))
    for k in range(1, 1001):  # many small advances: each one looks at six motors, no steps
        rig.engine.advance(500_000 * S + k * S)
    assert rig.engine.counters()[0] == 5 * 10**8 + 10**6
    rig.engine.advance(10**6 * S)
    assert rig.engine.counters() == counters((0, 10**9))
    assert [type(e) for e in rig.events] == [
        SetStarted,
        InstructionStarted,
        InstructionStopped,
        SetOver,
    ]
    assert rig.of(SetOver)[0].t_ns == 10**6 * S


def test_a_ramped_run_is_timed_by_its_motion() -> None:
    accel = ramp.accel_per_ns2(2000)
    (motion,) = ramp.move(ramp.at_rest(0), 1, 2000, 1_000_000, accel)
    first = motion.time_of_step(1)
    run = Run(7, Motor.BASE, 1, first, 1_000_000, 2000, motion)
    # From rest at 0 the k-th step is isqrt(floor(2k * 10**18 / A)) until the rate (section 8).
    assert run.step_ns(1) == math.isqrt(2 * 10**18 // 2000) == first
    assert run.step_ns(100) == math.isqrt(2 * 100 * 10**18 // 2000)
    assert run.start_ns == 0
    assert run.steps_until(first - 1) == 0
    for k in (1, 2, 250, 1000, 1999, 2000):
        assert run.steps_until(run.step_ns(k)) == k
        assert run.steps_until(run.step_ns(k) - 1) == k - 1
    assert run.last_ns == run.step_ns(2000) == motion.last_step_ns
    cut = run.truncated(run.step_ns(300))
    assert (cut.count, cut.motion, cut.last_ns) == (300, motion, run.step_ns(300))
    assert cut.steps_until(run.step_ns(1999)) == 300
