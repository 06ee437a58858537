"""StepDispatcher against a fake time line: exact results, no tolerances.

The dispatcher is polled at chosen instants. An independent ``Engine`` fed the
same lines at the same instants is the oracle: its runs (as they finally stand
after cuts) say which steps are due by when, so after every call the robot must
hold exactly those steps, in time order, each handed over no earlier than due.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.engine import Engine, InstructionStarted, InstructionStopped, Run
from halfstep.errors import ProtocolError
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.lines import Overlong
from halfstep.protocol.model import MOTORS, Motor
from halfstep.protocol.parser import parse
from halfstep.protocol.replies import OK, Counters, Error, Reply
from halfstep.realtime import StepDispatcher
from halfstep.robots import RobotError, SimRobot

MS = 1_000_000
US = 1_000
S = 1_000_000_000

Step = tuple[Motor, int, int]  # motor, direction, due_ns


class Rig:
    """A dispatcher, a recording robot on the fake clock, and the oracle engine."""

    def __init__(self, robot: SimRobot | None = None, t0_ns: int = 0) -> None:
        self.now_ns = t0_ns
        self.robot = robot if robot is not None else SimRobot(self.clock, record=True)
        self.dispatcher = StepDispatcher(DEFAULT_ARM, self.robot, t0_ns)
        self.runs: dict[int, Run] = {}  # run_id -> the run as it stands
        self.oracle = Engine(DEFAULT_ARM, t0_ns, listener=self._on_event)
        self.checking = True
        self.zero = [0] * len(MOTORS)  # robot positions at the last counter reset

    def clock(self) -> int:
        return self.now_ns

    def _on_event(self, event: object) -> None:
        if isinstance(event, InstructionStarted | InstructionStopped) and event.run is not None:
            self.runs[event.run.run_id] = event.run

    # -- driving ------------------------------------------------------------

    def poll(self, t_ns: int) -> None:
        self.now_ns = t_ns
        self.dispatcher.poll(t_ns)
        self.oracle.advance(t_ns)
        self.check()

    def command(self, line: str, t_ns: int) -> Reply:
        self.now_ns = t_ns
        reply = self.dispatcher.command(line, t_ns)
        try:
            expected = self.oracle.apply(parse(line), t_ns)
        except ProtocolError:
            self.oracle.advance(t_ns)
            expected = reply
        if self.checking:
            assert reply == expected
        if line == "C!!" and reply == OK:
            self.zero = list(self.robot.positions)
        self.check()
        return reply

    def run_to(self, end_ns: int) -> int:
        """Poll at each ``next_wake_ns()`` up to ``end_ns``; return the number of polls."""
        polls = 0
        while (wake := self.dispatcher.next_wake_ns()) is not None and wake <= end_ns:
            assert wake >= self.now_ns, "a wake-up in the past"
            self.poll(wake)
            polls += 1
            assert self.dispatcher.next_wake_ns() != wake, "no progress"
        self.poll(end_ns)
        return polls

    # -- what must hold -------------------------------------------------------

    def expected_steps(self) -> list[Step]:
        steps = [
            (run.motor, run.direction, run.step_ns(k))
            for run in self.runs.values()
            for k in range(1, run.steps_until(self.now_ns) + 1)
        ]
        return sorted(steps, key=lambda s: (s[2], s[0]))

    def delivered(self) -> list[Step]:
        return [(s.motor, s.direction, s.due_ns) for s in self.robot.steps]

    def check(self) -> None:
        if not self.checking:
            return
        assert self.delivered() == self.expected_steps()
        assert all(s.due_ns <= s.at_ns for s in self.robot.steps), "a step handed over early"
        counters = self.dispatcher.engine.counters()
        assert [p - z for p, z in zip(self.robot.positions, self.zero, strict=True)] == list(
            counters
        )
        assert counters == self.oracle.counters()
        assert self.dispatcher.steps_delivered == len(self.robot.steps)

    def motor_dues(self, motor: Motor) -> list[int]:
        return [s.due_ns for s in self.robot.steps if s.motor is motor]

    def info(self, t_ns: int) -> tuple[int, ...]:
        reply = self.command("I!!", t_ns)
        assert isinstance(reply, Counters)
        return reply.values


def counters(**by_motor: int) -> tuple[int, ...]:
    values = [0] * 6
    for name, n in by_motor.items():
        values[Motor[name.upper()]] = n
    return tuple(values)


# -- polls at chosen instants ---------------------------------------------------


def test_steps_due_by_each_poll_and_none_after() -> None:
    rig = Rig()
    assert rig.command("C!W!0,R,H,5,1", 0) == OK
    assert rig.dispatcher.next_wake_ns() == 1 * MS
    rig.poll(MS - 1)
    assert rig.robot.steps_made == 0
    rig.poll(2 * MS + 500 * US)
    assert rig.motor_dues(Motor.BASE) == [1 * MS, 2 * MS]
    rig.poll(3 * MS)  # exactly at a due instant: that step goes out
    assert rig.motor_dues(Motor.BASE) == [1 * MS, 2 * MS, 3 * MS]
    rig.poll(60 * MS)
    assert rig.motor_dues(Motor.BASE) == [k * MS for k in range(1, 6)]
    assert rig.robot.positions == [5, 0, 0, 0, 0, 0]
    assert rig.dispatcher.next_wake_ns() is None


def test_late_steps_carry_their_due_time_and_arrival() -> None:
    rig = Rig()
    rig.command("C!W!1,L,H,3,2", 0)  # 2 ms per half-step
    rig.poll(5 * MS)
    assert [(s.due_ns, s.at_ns) for s in rig.robot.steps] == [(2 * MS, 5 * MS), (4 * MS, 5 * MS)]
    assert rig.robot.positions[Motor.SHOULDER] == -2


def test_several_motors_interleave_in_time_order() -> None:
    rig = Rig()
    rig.command("C!W!0,R,H,4,1|1,L,H,3,1.5|5,R,H,2,3", 0)
    rig.poll(20 * MS)
    assert rig.delivered() == [
        (Motor.BASE, 1, 1 * MS),
        (Motor.SHOULDER, -1, 1500 * US),
        (Motor.BASE, 1, 2 * MS),
        (Motor.BASE, 1, 3 * MS),
        (Motor.SHOULDER, -1, 3 * MS),
        (Motor.PLIER, 1, 3 * MS),
        (Motor.BASE, 1, 4 * MS),
        (Motor.SHOULDER, -1, 4500 * US),
        (Motor.PLIER, 1, 6 * MS),
    ]


def test_start_time_is_not_zero() -> None:
    t0 = 10**12 + 3
    rig = Rig(t0_ns=t0)
    rig.command("C!W!2,R,H,3,1", t0 + 7)
    rig.poll(t0 + 100 * MS)
    assert rig.motor_dues(Motor.ELBOW) == [t0 + 7 + k * MS for k in (1, 2, 3)]


# -- jumping from wake-up to wake-up ----------------------------------------------


def test_wake_to_wake_hands_every_step_over_exactly_on_time() -> None:
    rig = Rig()
    rig.command("C!W!0,R,H,7,1|1,L,H,5,1.3|2,R,S,0.0061,1.7", 0)
    rig.command("A!N!3,L,U,0,1|4,R,H,3,2", 0)
    rig.command("A!W!A,R,H,2,1", 0)
    rig.run_to(S)
    assert all(s.at_ns == s.due_ns for s in rig.robot.steps)
    # Set 1 is over at 7 ms; set 2 is a nowait set, over when motor 4 ends
    # (13 ms), cutting motor 3; set 3 then runs from 13 ms.
    wrist = [(s.direction, s.due_ns) for s in rig.robot.steps if s.motor is Motor.WRIST]
    assert wrist == [(-1, k * MS) for k in range(8, 14)] + [(1, 14 * MS), (1, 15 * MS)]
    assert rig.motor_dues(Motor.ELBOW) == [1700 * US, 3400 * US, 5100 * US, 14 * MS, 15 * MS]
    for motor in MOTORS:
        dues = rig.motor_dues(motor)
        assert dues == sorted(set(dues)), "each motor's steps in strictly increasing order"


def test_wake_to_wake_through_a_long_chain() -> None:
    rig = Rig()
    rig.command("C!W!0,R,H,3,1", 0)
    for k in range(50):
        rig.command(f"A!{'W' if k % 2 else 'N'}!{k % 6},{'L' if k % 3 else 'R'},H,{k % 4},1", 0)
    polls = rig.run_to(10 * S)
    assert rig.dispatcher.engine.idle
    assert rig.dispatcher.next_wake_ns() is None
    assert all(s.at_ns == s.due_ns for s in rig.robot.steps)
    assert polls <= rig.robot.steps_made + 60  # a wake-up per step or set end, no busy loop


# -- cuts: cancel, replace, end of a nowait set -------------------------------------


@pytest.mark.parametrize("action", ["C!W!", "M!D!"])
def test_cut_after_a_late_poll_delivers_the_overdue_steps_first(action: str) -> None:
    rig = Rig()
    rig.command("C!W!0,R,U,0,1", 0)
    t = 20 * MS
    rig.poll(t - 5 * MS)
    assert rig.robot.positions[Motor.BASE] == 15
    rig.command(action + "0,L,H,2,1", t)
    dues = [(s.direction, s.due_ns, s.at_ns) for s in rig.robot.steps]
    # Steps 16..20 were due before the command: delivered late, before it applies.
    assert dues[15:] == [(1, k * MS, t) for k in range(16, 21)]
    rig.poll(t + 10 * MS)
    assert rig.delivered()[20:] == [(Motor.BASE, -1, t + MS), (Motor.BASE, -1, t + 2 * MS)]
    assert max(s.due_ns for s in rig.robot.steps if s.direction == 1) == t
    assert rig.robot.positions[Motor.BASE] == 18


@pytest.mark.parametrize("action", ["C!W!", "M!D!", "M!W!"])
def test_no_step_due_after_a_cut_between_two_steps(action: str) -> None:
    rig = Rig()
    rig.command("C!W!0,R,H,100,1|1,R,U,0,1", 0)
    t = 20 * MS + 500 * US
    rig.poll(t - 7 * MS)
    rig.command(action + "0,N,S,1,1", t)
    rig.poll(t + S)
    assert rig.motor_dues(Motor.BASE) == [k * MS for k in range(1, 21)]
    if action == "C!W!":
        assert rig.motor_dues(Motor.SHOULDER) == [k * MS for k in range(1, 21)]
    else:  # a merge leaves the other motors running
        assert len(rig.motor_dues(Motor.SHOULDER)) == 1020


def test_next_wake_after_a_cut_is_the_new_plan_not_the_old_step() -> None:
    rig = Rig()
    rig.command("C!W!0,R,U,0,1", 0)
    rig.poll(5 * MS)
    assert rig.dispatcher.next_wake_ns() == 6 * MS
    rig.command("C!W!0,N,S,0.01,1", 5 * MS + 500 * US)
    assert rig.dispatcher.next_wake_ns() == 15 * MS + 500 * US  # the set's end
    rig.command("C!W!0,N,U,0,1", 6 * MS)
    assert rig.dispatcher.next_wake_ns() is None


def test_cut_at_a_due_instant_keeps_that_step() -> None:
    rig = Rig()
    rig.command("C!W!0,L,U,0,1", 0)
    rig.command("C!W!0,N,U,0,1", 4 * MS)  # events at the command's instant come first
    rig.poll(S)
    assert rig.motor_dues(Motor.BASE) == [1 * MS, 2 * MS, 3 * MS, 4 * MS]
    assert rig.info(S) == counters(base=-4)


def test_nowait_set_end_cuts_other_motors_even_when_polled_late() -> None:
    rig = Rig()
    rig.command("C!N!0,R,H,3,1|1,R,U,0,1.5|2,L,S,1,1", 0)
    rig.command("A!W!3,R,H,2,1", 0)
    t_end = 3 * MS
    rig.poll(t_end + 3 * MS)
    assert rig.motor_dues(Motor.BASE) == [1 * MS, 2 * MS, 3 * MS]
    assert rig.motor_dues(Motor.SHOULDER) == [1500 * US, 3 * MS]  # due at the cut: made
    assert rig.motor_dues(Motor.ELBOW) == [1 * MS, 2 * MS, 3 * MS]
    # The next set started at the end of the last (3 ms), not when noticed (6 ms).
    assert rig.motor_dues(Motor.WRIST) == [4 * MS, 5 * MS]
    rig.poll(S)
    assert rig.info(S) == (3, 2, -3, 2, 0, 0)


def test_merge_switching_to_nowait_ends_the_set_at_once() -> None:
    rig = Rig()
    rig.command("C!W!0,R,H,2,1|1,R,U,0,1", 0)
    rig.poll(5 * MS)  # motor 0 has ended; motor 1 runs on
    rig.command("M!N!2,R,H,1,1", 5 * MS)
    rig.poll(S)
    assert rig.motor_dues(Motor.SHOULDER) == [k * MS for k in range(1, 6)]
    assert rig.motor_dues(Motor.ELBOW) == []


def test_counter_reset_ends_a_move_back_to_zero() -> None:
    rig = Rig()
    rig.command("C!W!0,R,H,10,1", 0)
    rig.command("A!W!0,I,U,0,1", 0)
    rig.poll(13 * MS)  # 10 steps out, 3 steps back
    rig.command("C!!", 13 * MS)
    rig.poll(S)
    assert rig.robot.positions[Motor.BASE] == 7
    assert rig.info(S) == counters()


# -- special actions and faults -----------------------------------------------------


def test_reinit_stops_everything_and_reinitialises_the_robot() -> None:
    rig = Rig()
    rig.command("C!W!0,R,U,0,1|3,L,H,50,1", 0)
    rig.command("A!W!1,R,H,5,1", 0)
    rig.poll(9 * MS)
    assert rig.command("R!!", 10 * MS) == OK
    assert rig.robot.reinits == 1
    assert rig.dispatcher.fault is None
    assert rig.dispatcher.engine.idle
    assert rig.dispatcher.next_wake_ns() is None
    rig.poll(S)
    assert rig.info(S) == counters(base=10, wrist=-10)  # counters are kept
    assert sorted(rig.robot.idles) == [Motor.BASE, Motor.WRIST]


def test_failing_reinit_sets_a_fault_until_a_reinit_succeeds() -> None:
    rig = Rig()
    rig.robot.fail_reinit = "bus timeout"
    rig.command("C!W!0,R,U,0,1", 0)
    rig.checking = False  # the oracle knows nothing of faults
    reply = rig.command("R!!", 3 * MS)
    assert reply == Error("re-init failed: bus timeout")
    assert rig.dispatcher.fault == "re-init failed: bus timeout"
    for line in ("C!W!0,R,H,1,1", "A!W!0,R,H,1,1", "M!D!0,R,H,1,1", "0,R,H,1,1"):
        reply = rig.command(line, 4 * MS)
        assert isinstance(reply, Error)
        assert "re-init failed: bus timeout" in reply.message
        assert "R!!" in reply.message
    assert rig.info(5 * MS) == counters(base=3)  # the others still answer
    assert rig.command("C!!", 5 * MS) == OK
    assert rig.command("R!!", 6 * MS) == Error("re-init failed: bus timeout")
    rig.robot.fail_reinit = None
    assert rig.command("R!!", 7 * MS) == OK
    assert rig.dispatcher.fault is None
    assert rig.command("C!W!0,R,H,2,1", 8 * MS) == OK
    rig.poll(S)
    assert rig.info(S) == counters(base=2)
    assert rig.robot.positions[Motor.BASE] == 5


class FailingStepRobot(SimRobot):
    """A robot whose ``fail_at``-th step (1-based) raises ``error``."""

    def __init__(self, clock: Callable[[], int], fail_at: int, error: Exception) -> None:
        super().__init__(clock, record=True)
        self.fail_at = fail_at
        self.error = error
        self.calls = 0

    def step(self, motor: Motor, direction: int, due_ns: int) -> None:
        self.calls += 1
        if self.calls == self.fail_at:
            raise self.error
        super().step(motor, direction, due_ns)


def test_robot_error_in_step_halts_everything_and_reports_the_fault(
    caplog: pytest.LogCaptureFixture,
) -> None:
    now = [0]
    robot = FailingStepRobot(lambda: now[0], fail_at=4, error=RobotError("coil open"))
    rig = Rig(robot)
    rig.checking = False
    rig.command("C!W!0,R,U,0,1|1,L,U,0,1", 0)
    with caplog.at_level(logging.WARNING):
        rig.poll(10 * MS)
    # Steps 1 (both motors) and 2 of motor 0 went out; the 4th call failed.
    assert rig.delivered() == [
        (Motor.BASE, 1, MS),
        (Motor.SHOULDER, -1, MS),
        (Motor.BASE, 1, 2 * MS),
    ]
    assert robot.stops == 1
    assert rig.dispatcher.fault == "motor 1: coil open"
    assert rig.dispatcher.engine.idle
    assert rig.dispatcher.next_wake_ns() is None
    assert "coil open" in caplog.text
    rig.poll(S)
    assert robot.steps_made == 3, "nothing moves after a fault"
    reply = rig.command("C!W!2,R,H,1,1", S)
    assert isinstance(reply, Error)
    assert "motor 1: coil open" in reply.message
    assert rig.command("R!!", S) == OK
    assert rig.dispatcher.fault is None
    assert rig.command("C!W!2,R,H,1,1", S) == OK


def test_fault_raised_while_a_command_catches_up() -> None:
    now = [0]
    robot = FailingStepRobot(lambda: now[0], fail_at=2, error=RobotError("driver gone"))
    rig = Rig(robot)
    rig.checking = False
    rig.command("C!W!0,R,U,0,1", 0)
    reply = rig.command("A!W!1,R,H,1,1", 5 * MS)  # catching up to 5 ms trips the fault
    assert isinstance(reply, Error)
    assert "driver gone" in reply.message
    assert robot.steps_made == 1


def test_bad_lines_change_nothing() -> None:
    rig = Rig()
    rig.command("C!W!0,R,H,3,1", 0)
    reply = rig.command("C!W!0,R,T,5,1", MS)
    assert reply == Error("column 9: unit must be one of H, D, S, U, got 'T'")
    rig.now_ns = 2 * MS
    reply = rig.dispatcher.command(Overlong(), 2 * MS)
    assert isinstance(reply, Error)
    assert "4096" in reply.message
    rig.poll(S)
    assert rig.robot.positions[Motor.BASE] == 3


def test_bytes_lines_are_accepted() -> None:
    rig = Rig()
    rig.checking = False  # the oracle is fed text
    assert rig.dispatcher.command(b"C!W!4,R,H,2,1", 0) == OK
    rig.poll(S)
    assert rig.robot.positions[Motor.HAND] == 2


# -- idle ---------------------------------------------------------------------------


def test_idle_once_a_motor_has_nothing_left() -> None:
    rig = Rig()
    rig.command("C!W!0,R,H,3,1|1,L,H,5,1", 0)
    rig.poll(3 * MS)
    assert rig.robot.idles == [Motor.BASE]
    rig.poll(4 * MS)
    assert rig.robot.idles == [Motor.BASE]
    rig.poll(S)
    assert rig.robot.idles == [Motor.BASE, Motor.SHOULDER]
    rig.poll(2 * S)
    assert rig.robot.idles == [Motor.BASE, Motor.SHOULDER]  # once, not again


@pytest.mark.parametrize("action", ["C!W!", "M!D!"])
def test_no_idle_between_a_cut_run_and_the_new_run_of_the_same_command(action: str) -> None:
    rig = Rig()
    rig.command("C!W!0,R,U,0,1", 0)
    rig.poll(5 * MS)
    rig.command(action + "0,L,H,2,1", 5 * MS)
    assert rig.robot.idles == []
    rig.poll(6 * MS)
    assert rig.robot.idles == []
    rig.poll(S)
    assert rig.robot.idles == [Motor.BASE]


def test_no_idle_between_sets_of_the_chain() -> None:
    rig = Rig()
    rig.command("C!W!0,R,H,2,1", 0)
    rig.command("A!W!0,L,H,2,1", 0)
    rig.run_to(2 * MS)  # the last step of set 1 and the start of set 2 at one instant
    assert rig.robot.idles == []
    rig.run_to(S)
    assert rig.robot.idles == [Motor.BASE]


def test_motors_with_no_run_are_not_idled() -> None:
    rig = Rig()
    rig.command("C!W!0,N,S,0.002,1|1,R,H,0,1", 0)
    rig.poll(S)
    assert rig.robot.idles == []


def test_a_cancel_idles_the_motors_it_stops() -> None:
    rig = Rig()
    rig.command("C!W!0,R,U,0,1|2,R,U,0,1", 0)
    rig.poll(3 * MS)
    rig.command("C!W!2,L,H,1,1", 3 * MS)
    assert rig.robot.idles == [Motor.BASE]


# -- halt -------------------------------------------------------------------------


def test_halt_stops_the_robot_first_and_every_motor(caplog: pytest.LogCaptureFixture) -> None:
    rig = Rig()
    rig.command("C!W!0,R,U,0,1|1,L,H,100,1", 0)
    rig.command("A!W!2,R,H,5,1", 0)
    rig.poll(5 * MS)
    with caplog.at_level(logging.WARNING):
        rig.dispatcher.halt(5 * MS, "test says so")
    assert rig.robot.stops == 1
    assert "all motors stopped: test says so" in caplog.text
    assert rig.dispatcher.engine.idle
    assert rig.dispatcher.next_wake_ns() is None
    rig.checking = False
    rig.poll(S)
    assert rig.robot.positions == [5, -5, 0, 0, 0, 0]
    assert rig.info(S) == counters(base=5, shoulder=-5)


def test_counters_match_the_robot_after_a_halt_between_polls() -> None:
    # The step thread halts at the clock's now, which may be past its last poll.
    rig = Rig()
    rig.command("C!W!0,R,U,0,1", 0)
    rig.poll(10 * MS)
    rig.dispatcher.halt(12 * MS + 500 * US, "shutting down")
    rig.checking = False
    rig.poll(S)
    assert rig.robot.positions[Motor.BASE] == 10
    assert rig.info(S) == counters(base=10)


def test_halt_twice_and_on_an_idle_arm() -> None:
    rig = Rig()
    rig.dispatcher.halt(0, "idle")
    rig.dispatcher.halt(MS, "again")
    assert rig.robot.stops == 2
    rig.checking = False
    assert rig.command("C!W!0,R,H,1,1", 2 * MS) == OK
    rig.poll(S)
    assert rig.robot.positions[Motor.BASE] == 1


# -- cost ------------------------------------------------------------------------


def test_a_huge_run_costs_only_the_steps_due() -> None:
    rig = Rig()
    rig.command("C!W!0,R,H,1000000000,1|1,L,U,0,1|2,R,S,1000000,1", 0)
    for t in (500 * US, 3 * MS + 500 * US, 7 * MS, 7 * MS):
        rig.poll(t)
    assert rig.robot.steps_made == 3 * 7
    rig.command("M!D!0,N,S,0,1", 8 * MS)
    rig.poll(9 * MS)
    assert rig.robot.steps_made == 8 + 9 + 9
    rig.command("C!W!A,N,U,0,1", 9 * MS)
    rig.poll(10**6 * S)  # far in the future: nothing left to hand over
    assert rig.robot.steps_made == 26
    assert rig.info(10**6 * S) == counters(base=8, shoulder=-9, elbow=9)


def test_a_huge_run_polled_far_apart_hands_over_exactly_what_is_due() -> None:
    rig = Rig()
    rig.command("C!W!0,R,H,1000000000,1000", 0)  # one step a second
    rig.checking = False  # expected_steps would list them one by one: fine, but check cheaply
    rig.poll(3600 * S)
    assert rig.robot.steps_made == 3600
    assert rig.dispatcher.next_wake_ns() == 3601 * S
    assert rig.dispatcher.engine.counters()[Motor.BASE] == 3600


# -- random sequences ---------------------------------------------------------------

LINES = [
    "C!W!0,R,H,5,1",
    "C!N!0,L,H,3,1|1,R,U,0,1.5",
    "A!W!2,R,S,0.0045,1|3,L,H,4,1.5",
    "A!N!A,R,H,2,1",
    "M!D!0,L,H,3,1",
    "M!N!4,R,H,2,2|1,N,S,0.002,1",
    "M!W!5,L,U,0,1",
    "C!W!1,I,U,0,1|0,I,U,0,2",
    "A!W!0,R,D,1,1",
    "C!!",
    "I!!",
    "R!!",
    "C!W!0,R,T,5,1",
]

actions = st.lists(
    st.tuples(
        st.integers(0, 7 * MS) | st.sampled_from([0, MS, 500 * US]),
        st.sampled_from([*LINES, None, "wake"]),
    ),
    max_size=30,
)


@settings(max_examples=150, deadline=None)
@given(actions)
def test_random_commands_and_polls_keep_the_invariants(
    steps: list[tuple[int, str | None]],
) -> None:
    rig = Rig()
    t = 0
    for delta, line in steps:
        t += delta
        if line == "wake":
            wake = rig.dispatcher.next_wake_ns()
            if wake is not None:
                t = max(t, wake)
            rig.poll(t)
        elif line is None:
            rig.poll(t)
        else:
            rig.command(line, t)
    rig.run_to(t + 30 * MS)
    for motor in MOTORS:
        dues = rig.motor_dues(motor)
        assert dues == sorted(set(dues))
