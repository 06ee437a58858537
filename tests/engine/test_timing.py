"""When steps are due and when instructions end (decisions.md, section 3)."""

from __future__ import annotations

from fractions import Fraction

import pytest

from halfstep.engine import (
    InstructionStarted,
    InstructionStopped,
    Run,
    SetEnd,
    SetOver,
    SetStarted,
    StopReason,
)
from halfstep.protocol.model import Motor
from halfstep.protocol.replies import OK, Counters

from . import MS, Rig, S, arm_spec, counters

# -- the step interval -------------------------------------------------------


@pytest.mark.parametrize(
    ("interval", "period", "interval_ns"),
    [
        ("0.001", "1", 1_000_000),
        ("0.001", "2", 2_000_000),
        ("0.001", "4", 4_000_000),
        ("0.0003", "1.5", 450_000),  # a float product would be 450000.00000000006
        ("0.0003", "1", 300_000),
        ("0.000001", "1.0004", 1000),  # 1000.4 ns
        ("0.000001", "1.0006", 1001),  # 1000.6 ns
        ("0.000001", "1.0005", 1000),  # 1000.5 ns: round() is half to even
        ("0.000001", "1.0015", 1002),  # 1001.5 ns
        ("0.000007", "1.00000007", 7000),  # 7000.00049 ns
    ],
)
def test_interval_ns_is_the_rounded_product(interval: str, period: str, interval_ns: int) -> None:
    rig = Rig(arm_spec(interval))
    rig.send(f"0,R,U,0,{period}", 0)
    run = rig.engine.plan()[0]
    assert run is not None
    assert run.interval_ns == interval_ns
    assert run.first_ns == interval_ns
    assert rig.engine.arm[Motor.BASE].interval_ns(Fraction(period)) == interval_ns
    # The steps obey it: the third is due at exactly 3 intervals.
    assert rig.at(3 * interval_ns - 1)[0] == 2
    assert rig.at(3 * interval_ns)[0] == 3


def test_each_motor_uses_its_own_interval() -> None:
    rig = Rig(arm_spec("0.001", m2=("0.0025", Fraction(1))))
    rig.send("0,R,H,4,1|2,R,H,4,1", 0)
    assert rig.at(5 * MS) == counters((0, 4), (2, 2))
    assert rig.at(10 * MS) == counters((0, 4), (2, 4))
    over = rig.of(SetOver)
    assert [(o.t_ns, o.why) for o in over] == [(10 * MS, SetEnd.ALL_ENDED)]


# -- the k-th step -----------------------------------------------------------


def test_kth_step_is_due_at_t0_plus_k_intervals() -> None:
    rig = Rig()
    t0 = 7 * MS + 123
    rig.send("0,R,H,5,2", t0)  # 2 ms per half-step
    for k in range(1, 6):
        assert rig.at(t0 + k * 2 * MS - 1)[0] == k - 1
        assert rig.at(t0 + k * 2 * MS)[0] == k
    assert rig.at(t0 + 60 * MS)[0] == 5


def test_right_adds_and_left_subtracts() -> None:
    rig = Rig()
    rig.send("0,R,H,3,1|1,L,H,3,1|2,L,S,0.002,1|3,R,S,0.002,1", 0)
    assert rig.at(1 * MS) == (1, -1, -1, 1, 0, 0)
    assert rig.at(10 * MS) == (3, -3, -2, 2, 0, 0)
    started = {e.motor: e.run for e in rig.of(InstructionStarted)}
    assert {m: r.direction for m, r in started.items() if r is not None} == {
        Motor.BASE: 1,
        Motor.SHOULDER: -1,
        Motor.ELBOW: -1,
        Motor.WRIST: 1,
    }


# -- H and D -----------------------------------------------------------------


def test_half_steps_end_after_n_intervals() -> None:
    rig = Rig()
    t0 = 3 * MS
    rig.send("0,L,H,4,3", t0)  # 3 ms per half-step
    assert rig.engine.next_deadline() == t0 + 12 * MS
    rig.engine.advance(t0 + 12 * MS - 1)
    assert not rig.engine.idle
    assert rig.engine.counters()[0] == -3
    rig.engine.advance(t0 + 12 * MS)
    assert rig.engine.idle
    [stopped] = rig.of(InstructionStopped)
    assert (stopped.t_ns, stopped.steps, stopped.counter, stopped.why) == (
        t0 + 12 * MS,
        4,
        -4,
        StopReason.ENDED,
    )
    [over] = rig.of(SetOver)
    assert (over.t_ns, over.set_index, over.why) == (t0 + 12 * MS, 1, SetEnd.ALL_ENDED)


@pytest.mark.parametrize(
    ("degrees", "steps"),
    [("1", 11), ("40", 455), ("90", 1024), ("0.05", 1), ("0.04", 0), ("360", 4096)],
)
def test_degrees_become_rounded_half_steps(degrees: str, steps: int) -> None:
    # 4096/360 half-steps per degree: 1 degree is 11.378, 0.05 is 0.569, 0.04 is 0.455.
    rig = Rig()
    t0 = 2 * MS
    rig.send(f"1,L,D,{degrees},1", t0)
    [started] = rig.of(InstructionStarted)
    assert started.end_ns == t0 + steps * MS
    assert rig.at(t0 + steps * MS)[1] == -steps
    assert rig.engine.idle
    [over] = rig.of(SetOver)
    assert over.t_ns == t0 + steps * MS


def test_degree_scale_comes_from_the_arm() -> None:
    rig = Rig(arm_spec("0.001", m0=("0.002", Fraction(5, 2))))
    rig.send("0,R,D,3,1", 0)  # 7.5 half-steps: 8 (half to even), 2 ms each
    [started] = rig.of(InstructionStarted)
    assert started.run is not None
    assert started.run == Run(started.run.run_id, Motor.BASE, 1, 2 * MS, 2 * MS, 8)
    assert started.end_ns == 16 * MS


@pytest.mark.parametrize("line", ["0,R,H,0,1", "0,L,H,0.4,1", "0,R,D,0,1", "0,L,D,0.04,3"])
def test_a_move_of_no_half_step_ends_at_once(line: str) -> None:
    rig = Rig()
    rig.send(line, 5 * MS)
    assert rig.engine.idle
    assert rig.engine.plan() == (None,) * 6
    [started] = rig.of(InstructionStarted)
    assert (started.run, started.end_ns) == (None, 5 * MS)
    [stopped] = rig.of(InstructionStopped)
    assert (stopped.t_ns, stopped.steps, stopped.why) == (5 * MS, 0, StopReason.ENDED)
    [over] = rig.of(SetOver)
    assert over.t_ns == 5 * MS


# -- S -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("interval", "line", "steps", "v_ns"),
    [
        ("0.001", "0,R,S,0.003,1", 3, 3 * MS),  # the step due at the very end counts
        ("0.0003", "0,R,S,0.001,1", 3, MS),  # 0.9 ms made, 1.2 ms is too late
        ("0.001", "0,L,S,0.0005,1", 0, 500_000),
        ("0.001", "0,R,S,0,1", 0, 0),
        ("0.001", "0,L,S,5.2,3", 1733, 5_200_000_000),  # 1733 * 3 ms <= 5.2 s
        ("0.001", "0,R,S,0.0000000015,1", 0, 2),  # 1.5 ns: rounds to 2
    ],
)
def test_seconds_make_every_step_due_within_the_duration(
    interval: str, line: str, steps: int, v_ns: int
) -> None:
    rig = Rig(arm_spec(interval))
    t0 = 1 * MS + 7
    rig.send(line, t0)
    [started] = rig.of(InstructionStarted)
    assert started.end_ns == t0 + v_ns
    assert (started.run.count if started.run else 0) == steps
    if v_ns:
        rig.engine.advance(t0 + v_ns - 1)
        assert not rig.engine.idle
    rig.engine.advance(t0 + v_ns)
    assert rig.engine.idle
    assert abs(rig.engine.counters()[0]) == steps
    [stopped] = rig.of(InstructionStopped)
    assert (stopped.t_ns, stopped.steps, stopped.why) == (t0 + v_ns, steps, StopReason.ENDED)


# -- U -----------------------------------------------------------------------


def test_unlimited_never_ends() -> None:
    rig = Rig()
    rig.send("0,R,U,0,1|1,L,U,0,2", 0)
    assert rig.engine.next_deadline() is None
    assert rig.at(10**12) == counters((0, 10**6), (1, -(5 * 10**5)))
    assert not rig.engine.idle
    view = rig.engine.current_set()
    assert view is not None
    assert [(i.ended, i.end_ns) for i in view.instructions] == [(False, None), (False, None)]
    assert [type(e) for e in rig.events] == [SetStarted, InstructionStarted, InstructionStarted]


# -- N -----------------------------------------------------------------------


def test_stop_for_seconds_makes_no_step_and_lasts_v() -> None:
    rig = Rig()
    rig.send("0,R,H,2,1", 0)
    rig.send("A!W!0,N,S,0.5,1", 0)
    t0 = 2 * MS
    assert rig.at(t0 + 500 * MS - 1) == counters((0, 2))
    assert rig.engine.plan() == (None,) * 6
    assert not rig.engine.idle
    rig.engine.advance(t0 + 500 * MS)
    assert rig.engine.idle
    started = rig.of(InstructionStarted)[1]
    assert (started.t_ns, started.run, started.end_ns) == (t0, None, t0 + 500 * MS)


@pytest.mark.parametrize(
    ("line", "duration_ns"),
    [
        ("0,N,H,2,1", 2 * MS),
        ("0,N,H,2.4,1", 2 * MS),
        ("0,N,H,2.6,1", 3 * MS),
        ("0,N,H,3,2", 6 * MS),
        ("0,N,H,0.4,1", 0),
        ("0,N,D,1,1", 11 * MS),  # round(11.378) intervals
        ("0,N,D,1,2", 22 * MS),
        ("0,N,D,40,1", 455 * MS),
    ],
)
def test_stop_for_half_steps_lasts_rounded_half_steps(line: str, duration_ns: int) -> None:
    rig = Rig()
    t0 = 4 * MS
    rig.send(line, t0)
    [started] = rig.of(InstructionStarted)
    assert (started.run, started.end_ns) == (None, t0 + duration_ns)
    if duration_ns:
        rig.engine.advance(t0 + duration_ns - 1)
        assert not rig.engine.idle
    rig.engine.advance(t0 + duration_ns)
    assert rig.engine.idle
    assert rig.engine.counters() == (0,) * 6


def test_stop_for_half_steps_ignores_and_keeps_the_carry() -> None:
    rig = Rig()
    rig.send("0,R,H,0.5,1", 0)  # no step; half a step carried
    assert rig.engine.carry(Motor.BASE) == Fraction(1, 2)
    rig.send("0,N,H,1,1", 0)  # with the carry it would last 2 intervals
    [_, started] = rig.of(InstructionStarted)
    assert started.end_ns == 1 * MS
    rig.engine.advance(1 * MS)
    assert rig.engine.idle
    assert rig.engine.carry(Motor.BASE) == Fraction(1, 2)
    rig.send("0,R,H,0.5,1", 1 * MS)  # the carried half makes this one a step
    assert rig.at(2 * MS) == counters((0, 1))


def test_stop_unlimited_never_ends() -> None:
    rig = Rig()
    rig.send("0,N,U,0,1", 0)
    rig.send("A!W!1,R,H,1,1", 0)
    assert rig.engine.next_deadline() is None
    assert rig.at(1000 * S) == (0,) * 6
    assert not rig.engine.idle
    assert rig.engine.queue_length == 1


# -- I -----------------------------------------------------------------------


def test_back_to_initial_steps_toward_zero_and_ends_there() -> None:
    rig = Rig()
    rig.send("0,L,H,3,1|1,R,H,2,1", 0)
    rig.send("C!W!0,I,U,0,2|1,I,U,0,1", 10 * MS)
    base, shoulder = rig.engine.plan()[:2]
    assert base is not None
    assert shoulder is not None
    assert (base.direction, base.first_ns, base.interval_ns, base.count) == (1, 12 * MS, 2 * MS, 3)
    assert (shoulder.direction, shoulder.first_ns, shoulder.interval_ns, shoulder.count) == (
        -1,
        11 * MS,
        MS,
        2,
    )
    assert rig.at(11 * MS)[:2] == (-3, 1)
    assert rig.at(12 * MS)[:2] == (-2, 0)
    assert rig.at(14 * MS)[:2] == (-1, 0)
    assert rig.engine.next_deadline() == 16 * MS
    assert rig.at(16 * MS)[:2] == (0, 0)
    assert rig.engine.idle
    assert rig.at(S)[:2] == (0, 0)
    ends = [(e.motor, e.t_ns, e.why) for e in rig.of(InstructionStopped)][-2:]
    assert ends == [
        (Motor.SHOULDER, 12 * MS, StopReason.ENDED),
        (Motor.BASE, 16 * MS, StopReason.ENDED),
    ]


def test_back_to_initial_at_zero_ends_at_once() -> None:
    rig = Rig()
    rig.send("0,I,U,0,1", 3 * MS)
    rig.send("A!W!1,R,H,1,1", 3 * MS)
    assert rig.engine.current_set() is not None
    assert rig.engine.current_set().index == 2  # type: ignore[union-attr]
    [started, _] = rig.of(InstructionStarted)
    assert (started.run, started.end_ns) == (None, 3 * MS)
    [over] = rig.of(SetOver)
    assert over.t_ns == 3 * MS


def test_back_to_initial_for_all_motors_waits_for_the_farthest() -> None:
    rig = Rig()
    rig.send("0,R,H,3,1|1,L,H,1,1|3,L,H,5,1", 0)
    rig.send("A!W!A,I,U,0,1", 0)
    assert rig.at(5 * MS) == counters((0, 3), (1, -1), (3, -5))
    assert rig.at(8 * MS) == counters((0, 0), (1, 0), (3, -2))
    assert not rig.engine.idle
    assert rig.at(10 * MS) == (0,) * 6
    assert rig.engine.idle
    assert rig.of(SetOver)[-1].t_ns == 10 * MS


def test_a_counter_reset_ends_back_to_initial() -> None:
    rig = Rig()
    rig.send("0,L,H,10,1", 0)
    rig.send("C!W!0,I,U,0,1", 20 * MS)
    assert rig.send("C!!", 23 * MS + MS // 2) is OK
    [*_, stopped] = rig.of(InstructionStopped)
    assert (stopped.t_ns, stopped.steps, stopped.counter, stopped.why) == (
        23 * MS + MS // 2,
        3,
        0,
        StopReason.COUNTER_RESET,
    )
    assert rig.engine.idle
    assert rig.of(SetOver)[-1].t_ns == 23 * MS + MS // 2
    assert rig.at(S) == (0,) * 6


# -- stopping early ------------------------------------------------------------


@pytest.mark.parametrize(
    ("t_ns", "steps"), [(3 * MS + MS // 2, 3), (4 * MS, 4), (4 * MS - 1, 3), (0, 0)]
)
@pytest.mark.parametrize(
    ("line", "why"),
    [
        ("C!W!1,N,U,0,1", StopReason.CANCELLED),
        ("M!D!0,N,U,0,1", StopReason.REPLACED),
        ("R!!", StopReason.CANCELLED),
    ],
)
def test_an_early_stop_makes_the_steps_due_by_then_and_none_after(
    t_ns: int, steps: int, line: str, why: StopReason
) -> None:
    rig = Rig()
    rig.send("0,R,H,10,1", 0)
    assert rig.send(line, t_ns) is OK
    stopped = next(e for e in rig.of(InstructionStopped) if e.instruction.value == 10)
    assert (stopped.t_ns, stopped.steps, stopped.counter, stopped.why) == (t_ns, steps, steps, why)
    if steps:
        assert stopped.run is not None
        assert stopped.run.count == steps
        assert stopped.run.last_ns is not None
        assert stopped.run.last_ns <= t_ns
    else:
        assert stopped.run is None or stopped.run.count == 0
    assert rig.engine.plan()[0] is None
    assert rig.at(S)[0] == steps


def test_the_end_of_a_nowait_set_stops_the_others_with_their_due_steps() -> None:
    rig = Rig()
    rig.send("C!N!0,R,S,0.0035,1|1,L,U,0,1|2,R,H,100,2", 0)
    assert rig.at(S) == counters((0, 3), (1, -3), (2, 1))
    reasons = {e.motor: (e.t_ns, e.steps, e.why) for e in rig.of(InstructionStopped)}
    assert reasons == {
        Motor.BASE: (3_500_000, 3, StopReason.ENDED),
        Motor.SHOULDER: (3_500_000, 3, StopReason.SET_OVER),
        Motor.ELBOW: (3_500_000, 1, StopReason.SET_OVER),
    }
    assert [(o.t_ns, o.why) for o in rig.of(SetOver)] == [(3_500_000, SetEnd.FIRST_ENDED)]


# -- events due at the instant of a command come first ---------------------------


def test_a_step_due_at_the_instant_of_info_is_counted() -> None:
    rig = Rig()
    rig.send("0,R,H,3,1", 0)
    assert rig.send("I!!", 2 * MS) == Counters(counters((0, 2)))
    assert rig.send("I!!", 3 * MS) == Counters(counters((0, 3)))


def test_a_set_over_at_the_instant_of_a_merge_is_over_before_it() -> None:
    rig = Rig()
    rig.send("0,R,H,3,1", 0)
    rig.send("M!D!1,R,H,5,1", 3 * MS)  # set 1 is over at 3 ms: this starts set 2
    assert [(e.t_ns, e.set_index) for e in rig.of(SetStarted)] == [(0, 1), (3 * MS, 2)]
    kinds = [type(e).__name__ for e in rig.events]
    assert kinds == [
        "SetStarted",
        "InstructionStarted",
        "InstructionStopped",
        "SetOver",
        "SetStarted",
        "InstructionStarted",
    ]
    view = rig.engine.current_set()
    assert view is not None
    assert [i.motor for i in view.instructions] == [Motor.SHOULDER]


def test_a_set_over_at_the_instant_of_an_append_leaves_the_arm_idle_first() -> None:
    rig = Rig()
    rig.send("0,R,H,3,1", 0)
    rig.send("A!W!1,R,H,2,1", 3 * MS)
    assert rig.engine.queue_length == 0
    view = rig.engine.current_set()
    assert view is not None
    assert (view.index, view.instructions[0].t0_ns) == (2, 3 * MS)


def test_a_cancel_at_the_instant_a_set_ends_starts_after_the_next_set_began() -> None:
    rig = Rig()
    rig.send("0,R,H,3,1", 0)
    rig.send("A!W!1,R,H,2,1", 0)
    rig.send("C!W!2,R,H,1,1", 3 * MS)
    starts = [(e.t_ns, e.set_index) for e in rig.of(SetStarted)]
    assert starts == [(0, 1), (3 * MS, 2), (3 * MS, 3)]
    overs = [(e.t_ns, e.set_index, e.why) for e in rig.of(SetOver)]
    assert overs == [(3 * MS, 1, SetEnd.ALL_ENDED), (3 * MS, 2, SetEnd.CANCELLED)]
    assert rig.at(S) == counters((0, 3), (2, 1))


# -- the example of decisions.md ---------------------------------------------------


def test_the_timing_example_of_the_decisions() -> None:
    rig = Rig()
    assert rig.send("C!W!0,L,H,200,1", 0) is OK
    assert rig.send("I!!", 100 * MS) == Counters(counters((0, -100)))
    assert rig.send("I!!", 200_500_000) == Counters(counters((0, -200)))
