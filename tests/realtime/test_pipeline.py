"""From a line to a step, in virtual time: the lead, cuts ahead of time, corrections.

Exact results only: the rig owns the clock (see ``rig.py``). The default
motor makes a half-step every millisecond at period 1; the rig's lead is 3 ms.
"""

from __future__ import annotations

import itertools
from decimal import Decimal

from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.model import Motor
from halfstep.protocol.replies import OK, Counters, Error
from halfstep.robots import RobotError, SimRobot

from .rig import LEAD, MS, Rig

ZERO = Counters((0, 0, 0, 0, 0, 0))


def due_times(rig: Rig, motor: int) -> list[int]:
    return [s.due_ns for s in rig.robot.steps if s.motor == motor]


def test_a_line_takes_effect_one_lead_after_it_arrives() -> None:
    rig = Rig()
    assert rig.line("C!W!0,R,H,4,1", 10 * MS) == OK
    rig.run_to(100 * MS)
    assert due_times(rig, 0) == [(10 + 3 + k) * MS for k in (1, 2, 3, 4)]
    assert all(s.at_ns == s.due_ns for s in rig.robot.steps), "no step before or after due"


def test_counters_are_told_at_the_instant_the_line_takes_effect() -> None:
    rig = Rig()
    rig.line("C!W!0,R,U,0,1", 0)
    # I!! at 5 ms takes effect at 8 ms: steps due at 4, 5, 6, 7 and 8 ms.
    assert rig.line("I!!", 5 * MS) == Counters((5, 0, 0, 0, 0, 0))
    assert rig.made()[0] == 2  # the motor itself is at 5 ms: steps at 4 and 5 ms


def test_a_cancel_makes_no_step_past_arrival_plus_lead() -> None:
    rig = Rig()
    rig.line("C!W!0,R,U,0,1|1,L,U,0,2", 0)
    rig.line("C!W!A,N,H,0,1", 20 * MS)
    rig.run_to(200 * MS)
    last = max(s.due_ns for s in rig.robot.steps)
    assert last <= 20 * MS + LEAD
    assert list(rig.counters) == rig.made() == [20, -10, 0, 0, 0, 0]
    assert rig.session.take_corrections() == []


def test_a_set_end_reaches_the_robot_before_the_steps_past_it() -> None:
    rig = Rig()
    # Nowait: the set is over when motor 0's three steps are made, so motor 1
    # stops then too, and the queued set starts at that very instant.
    rig.line("C!N!0,R,H,3,1|1,R,U,0,1", 0)
    rig.line("A!W!2,L,H,2,1", 0)
    rig.run_to(100 * MS)
    assert rig.made() == [3, 3, -2, 0, 0, 0]
    assert due_times(rig, 2) == [LEAD + 4 * MS, LEAD + 5 * MS]
    assert list(rig.counters) == rig.made()
    assert rig.session.take_corrections() == []


def test_a_rejected_line_sends_nothing() -> None:
    rig = Rig()
    rig.line("C!W!0,R,U,0,1", 0)
    sent = len(rig.sent)
    reply = rig.line("C!W!0,R,T,5,1", 2 * MS)
    assert isinstance(reply, Error)
    assert len(rig.sent) == sent


def test_a_cut_delivered_late_is_corrected_to_the_steps_made() -> None:
    rig = Rig()
    rig.line("C!W!0,R,U,0,1", 0)
    rig.run_to(10 * MS)
    rig.delay_ns = 12 * MS  # a stall: the cut reaches the robot 9 ms after it was due
    rig.line("C!W!0,N,H,0,1", 10 * MS)
    rig.run_to(100 * MS)
    # The plan cut the run at 13 ms (10 steps); the robot went on until the
    # cut came at 22 ms: steps at 4 to 21 ms.
    assert rig.made()[0] == 18
    (correction,) = rig.session.take_corrections()
    assert (correction.motor, correction.planned, correction.made) == (Motor.BASE, 10, 18)
    assert rig.counters[0] == 18
    assert rig.line("I!!", 200 * MS) == Counters((18, 0, 0, 0, 0, 0))


def test_a_run_that_starts_late_still_makes_every_step() -> None:
    rig = Rig()
    rig.delay_ns = 10 * MS
    rig.line("C!W!0,L,H,5,1", 0)
    rig.run_to(100 * MS)
    assert rig.made()[0] == -5
    assert rig.counters[0] == -5
    assert rig.session.take_corrections() == []


class StepFails(SimRobot):
    """Fails on the step after ``good`` steps."""

    def __init__(self, rig_clock: Rig | None = None, good: int = 3) -> None:
        super().__init__(record=True)
        self.good = good

    def step(self, motor: Motor, direction: int, due_ns: int) -> None:
        if self.steps_made >= self.good:
            raise RobotError("the driver board stopped answering")
        super().step(motor, direction, due_ns)


def test_a_fault_stops_every_motor_and_the_counters_count_what_was_made() -> None:
    rig = Rig(robot=StepFails(good=7))
    rig.line("C!W!0,R,U,0,1|1,L,U,0,1", 0)
    rig.run_to(50 * MS)
    assert rig.faults == ["the driver board stopped answering"]
    assert sum(abs(p) for p in rig.made()) == 7
    assert list(rig.counters) == rig.made()
    reply = rig.line("C!W!2,R,H,1,1", 60 * MS)
    assert reply == Error(
        "robot fault: the driver board stopped answering; send R!! to re-initialise it"
    )
    assert rig.session.engine.idle
    rig.robot.good = 1_000
    assert rig.line("R!!", 70 * MS) == OK
    assert rig.line("C!W!2,R,H,1,1", 80 * MS) == OK
    rig.run_to(200 * MS)
    assert rig.made()[2] == 1


def test_a_failed_reinit_is_the_reply_and_the_fault_stays() -> None:
    robot = SimRobot(record=True, fail_reinit="bus timeout")
    rig = Rig(robot=robot)
    assert rig.line("R!!", 0) == Error("re-init failed: bus timeout")
    assert rig.session.fault == "re-init failed: bus timeout"
    robot.fail_reinit = None
    assert rig.line("R!!", MS) == OK
    assert rig.session.fault is None


def test_a_command_past_the_step_rate_limit_is_refused_and_changes_nothing() -> None:
    rig = Rig(max_step_rate=2_500)
    reply = rig.line("C!W!A,R,U,0,1", 0)
    assert isinstance(reply, Error)
    assert reply.message.startswith("too fast: this would make 6,000 half-steps a second")
    assert rig.session.engine.idle
    assert rig.line("C!W!0,R,U,0,1|1,R,U,0,1", MS) == OK  # 2,000 a second
    # A merge adds to what runs: 2,000 + 1,000 is too much; replacing one is not.
    assert isinstance(rig.line("M!W!2,R,U,0,1", 2 * MS), Error)
    assert rig.line("M!W!1,R,U,0,2", 3 * MS) == OK  # 1,000 + 500
    assert rig.line("A!W!A,R,U,0,6", 4 * MS) == OK  # queued alone: 1,000


_LINES = st.sampled_from(
    [
        "C!W!0,R,H,5,1",
        "C!N!1,L,U,0,1|2,R,H,3,2",
        "A!W!0,L,H,2,1|3,R,S,0.004,1",
        "M!W!4,R,U,0,1",
        "M!D!1,N,U,0,1",
        "A!N!A,L,H,1.5,3",
        "C!W!0,I,U,0,1|5,R,D,0,1",
        "C!W!A,N,H,0,1",
        "I!!",
        "R!!",
        "X!!",
    ]
)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 8 * MS), _LINES, st.sampled_from([0, 0, 0, 2 * MS, 9 * MS])),
        max_size=25,
    )
)
def test_counters_always_equal_the_steps_made(script: list[tuple[int, str, int]]) -> None:
    """Whatever the lines and however late the plan reaches the robot."""
    rig = Rig()
    now = rig.play(script)
    rig.run_to(now + 500 * MS)
    assert list(rig.counters) == rig.made()
    assert rig.session.unpaired == 0, "every run ended on both sides"
    assert rig.line("I!!", now + 600 * MS) == Counters(tuple(rig.made()))


def test_the_idle_rig_says_zero() -> None:
    assert Rig().line("I!!", 0) == ZERO


class ReinitJournal(SimRobot):
    """Notes when the re-init order reached the robot."""

    def __init__(self) -> None:
        super().__init__(record=True)
        self.reinit_at: list[int] = []
        self.steps_at_reinit: list[int] = []
        self.now = lambda: 0

    def reinit(self) -> None:
        super().reinit()
        self.reinit_at.append(self.now())
        self.steps_at_reinit.append(self.steps_made)


def test_r_bang_bang_sends_the_re_init_order_only_after_every_motor_stopped() -> None:
    """decisions.md 4: ``R!!`` stops every motor, empties the chain, *then* re-inits.

    Before, the engine cut the runs at arrival + lead, the driver is told to
    re-init at arrival, and the StepTimer went on stepping for up to a lead
    after the re-init order (with gpio: after the phases were reset and the
    lines re-requested).
    """
    robot = ReinitJournal()
    rig = Rig(robot=robot)
    robot.now = rig.clock
    assert rig.line("C!W!0,R,U,0,1", 0) == OK
    rig.run_to(10 * MS)
    assert rig.line("R!!", 10 * MS) == OK
    rig.run_to(100 * MS)
    (made_before,) = robot.steps_at_reinit
    after = robot.steps_made - made_before
    assert after == 0, f"{after} half-steps made after the re-init order"


def test_a_late_correction_does_not_undo_a_counter_reset() -> None:
    """C!! sets every counter to 0; a correction for steps made before it must not leak past it.

    A stall delays a cut (as in test_a_cut_delivered_late_is_corrected...);
    a C!! arrives while the cut is still in flight and takes effect after the
    motor has already stopped. The motor does not move after the reset, so
    I!! must say 0 (a late correction once added +8 on top of the reset).
    """
    rig = Rig()
    rig.line("C!W!0,R,U,0,1", 0)
    rig.run_to(10 * MS)
    rig.delay_ns = 12 * MS  # the cut reaches the robot at 22 ms
    rig.line("C!W!0,N,H,0,1", 10 * MS)  # cut at 13 ms: 10 steps planned
    rig.delay_ns = 0
    rig.line("C!!", 20 * MS)  # takes effect at 23 ms: the motor stops at 22 ms
    rig.run_to(100 * MS)
    assert rig.made()[0] == 18  # every one of them made before the reset
    assert rig.line("I!!", 200 * MS) == Counters((0, 0, 0, 0, 0, 0))


def test_a_failed_re_init_leaves_no_steps_counted_that_were_not_made() -> None:
    """A failed R!! puts the host in fault *without stopping the robot*.

    The runs R!! cut still have a lead's worth of steps queued in the
    StepTimer; the host no longer polls it, so they are neither made nor
    reported: I!! (which keeps working in a fault, docs/server.md 2) counts
    them, and the runs stay open in the ledger. When a later R!! succeeds,
    the host polls again and the StepTimer makes those old steps at once,
    after the re-init.
    """
    robot = ReinitJournal()
    robot.fail_reinit = "bus timeout"
    rig = Rig(robot=robot)
    robot.now = rig.clock
    assert rig.line("C!W!0,R,U,0,1", 0) == OK
    rig.run_to(10 * MS)
    assert rig.line("R!!", 10 * MS) != OK
    rig.run_to(100 * MS)
    assert list(rig.counters) == rig.made(), "counted while in fault, never made"
    assert rig.session.unpaired == 0, "every run ended on both sides"
    robot.fail_reinit = None
    assert rig.line("R!!", 200 * MS) == OK
    rig.run_to(300 * MS)
    assert robot.steps_made == robot.steps_at_reinit[-1], "steps made after the re-init"


def test_a_move_after_a_chain_of_instant_sets_starts_late_but_never_in_a_burst() -> None:
    """decisions.md 3, "No burst, ever". 2,000 sets that take no time, all due
    when a move ends, then a move: the catch-up works through them 64 a turn,
    each turn costing 5 ms (more than the lead), so the engine reaches the
    move ~150 ms after it was due. It starts then, one lead ahead as always:
    its steps are one interval apart and none is late (before, its first
    steps were long due when it reached the driver, which made them at
    once). The shift is reported once, with its size."""
    rig = Rig(sets_per_turn=64, turn_ns=5 * MS)
    assert rig.line("C!W!0,R,H,2,1", 0) == OK
    for _ in range(2_000):
        assert rig.line("A!W!A,N,S,0,1", 0) == OK
    assert rig.line("A!W!1,R,H,50,1", 0) == OK
    rig.run_to(2_000 * MS)
    steps = [s for s in rig.robot.steps if s.motor == Motor.SHOULDER]
    assert len(steps) == 50
    assert [s.late_ns for s in steps] == [0] * 50
    interval = DEFAULT_ARM[Motor.SHOULDER].interval_ns(Decimal(1))
    assert [b.due_ns - a.due_ns for a, b in itertools.pairwise(steps)] == [interval] * 49
    (shift,) = rig.shifts
    # Due (ideally) at the end of the base's move, one lead after arrival,
    # plus its first interval: everything after the chain moved by the shift.
    assert steps[0].due_ns == LEAD + 2 * MS + shift + interval
    assert 100 * MS < shift < 200 * MS
    assert rig.line("I!!", 3_000 * MS) == Counters((2, 50, 0, 0, 0, 0))
