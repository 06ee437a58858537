"""StepTimer in virtual time: exact steps, cuts, queues, idles and faults.

A ``StepTimer`` drives a recording ``SimRobot`` on a clock the test owns; plan
changes are written by hand (the runs the engine would make), so every case
says exactly which steps must have reached the driver, and when.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable, Sequence

import pytest
from hypothesis import event, example, given, settings
from hypothesis import strategies as st

from halfstep.engine import ramp
from halfstep.engine.plan import Halt, PlanChange, Run, RunCut, RunDone, RunStarted
from halfstep.protocol.model import MOTORS, Motor
from halfstep.robots import RobotError, SimRobot, StepTimer
from halfstep.robots.sim import StepRecord
from halfstep.robots.wakeups import NEAR_NS, spin_on

from .contract import MS, US, VirtualClock, make_run

Step = tuple[Motor, int, int]  # motor, direction, due_ns


class Rig:
    """A StepTimer around a recording SimRobot, on a virtual clock."""

    def __init__(self, robot: SimRobot | None = None, **timer: int) -> None:
        self.clock = VirtualClock()
        self.robot = robot if robot is not None else SimRobot(self.clock, record=True)
        # The work clock is the virtual one too: a poll's time budget never runs out.
        self.timer = StepTimer(self.robot, work_clock_ns=self.clock, **timer)
        self.timer.open()
        self.done: list[RunDone] = []

    def execute(self, changes: Sequence[PlanChange], t_ns: int) -> list[RunDone]:
        self.clock.now = t_ns
        done = self.timer.execute(changes, t_ns)
        self.done += done
        return done

    def start(self, *runs: Run, t_ns: int = 0) -> list[RunDone]:
        return self.execute([RunStarted(r) for r in runs], t_ns)

    def poll(self, t_ns: int) -> list[RunDone]:
        self.clock.now = t_ns
        done = self.timer.poll(t_ns)
        self.done += done
        return done

    def run_to(self, end_ns: int) -> int:
        """Poll at each wake-up up to ``end_ns``, then at ``end_ns``; the number of polls."""
        polls = 0
        while (wake := self.timer.next_wake_ns()) is not None and wake <= end_ns:
            assert wake >= self.clock.now, "a wake-up in the past"
            self.poll(wake)
            polls += 1
        self.poll(end_ns)
        return polls

    def made(self) -> list[Step]:
        return [(s.motor, s.direction, s.due_ns) for s in self.robot.steps]

    def dues(self, motor: Motor) -> list[int]:
        return [s.due_ns for s in self.robot.steps if s.motor is motor]

    def ends(self) -> dict[int, int]:
        counts = Counter(d.run_id for d in self.done)
        assert all(n == 1 for n in counts.values()), f"a run ended twice: {counts}"
        return {d.run_id: d.steps for d in self.done}


def steps_of(run: Run, count: int | None = None) -> list[Step]:
    n = run.count if count is None else count
    assert n is not None
    return [(run.motor, run.direction, run.step_ns(k)) for k in range(1, n + 1)]


def by_time(steps: list[Step]) -> list[Step]:
    return sorted(steps, key=lambda s: (s[2], s[0]))


# -- steps due by t, and none after ------------------------------------------------


def test_steps_due_by_each_poll_in_time_order_and_none_after() -> None:
    rig = Rig()
    base = make_run(1, Motor.BASE, 1, count=4)
    shoulder = make_run(2, Motor.SHOULDER, -1, first_ns=1500 * US, interval_ns=1500 * US, count=3)
    plier = make_run(3, Motor.PLIER, 1, first_ns=3 * MS, interval_ns=3 * MS, count=2)
    rig.start(base, shoulder, plier)
    everything = by_time(steps_of(base) + steps_of(shoulder) + steps_of(plier))
    # Polls late by less than half an interval: nothing shifts.
    polls = (0, MS - 1, MS, 1500 * US, 2 * MS + 400 * US, 3 * MS, 4 * MS + 499 * US, 4500 * US)
    for t in (*polls, 5 * MS + 100 * US, 6 * MS):
        rig.poll(t)
        assert rig.made() == [s for s in everything if s[2] <= t], f"at {t}"
        assert all(s.due_ns <= s.at_ns <= t for s in rig.robot.steps)
    assert rig.timer.steps_made == len(everything) == 9
    assert rig.ends() == {1: 4, 2: 3, 3: 2}
    assert rig.timer.next_wake_ns() is None


def test_a_step_late_within_half_its_spacing_shifts_nothing() -> None:
    rig = Rig()
    rig.start(make_run(1, Motor.SHOULDER, -1, first_ns=2 * MS, interval_ns=2 * MS, count=3))
    rig.poll(3 * MS)  # 1 ms late: half the spacing, not more
    assert rig.timer.next_wake_ns() == 4 * MS
    rig.run_to(10 * MS)
    assert [(s.due_ns, s.at_ns) for s in rig.robot.steps] == [
        (2 * MS, 3 * MS),
        (4 * MS, 4 * MS),
        (6 * MS, 6 * MS),
    ]


def test_a_stall_shifts_the_rest_of_the_run_no_burst(caplog: pytest.LogCaptureFixture) -> None:
    rig = Rig()
    rig.start(make_run(1, Motor.SHOULDER, -1, first_ns=2 * MS, interval_ns=2 * MS, count=3))
    with caplog.at_level(logging.WARNING, logger="halfstep.robots.steps"):
        assert rig.poll(5 * MS) == []  # step 1 was due at 2 ms, step 2 at 4 ms
    # One step now, late as it is (its due time and arrival say by how much);
    # the next keeps the plan's spacing from it: 3 ms behind the plan.
    assert [(s.due_ns, s.at_ns) for s in rig.robot.steps] == [(2 * MS, 5 * MS)]
    assert rig.timer.next_wake_ns() == 7 * MS
    assert rig.poll(7 * MS - 1) == []
    assert rig.run_to(9 * MS) == 2
    assert [(s.due_ns, s.at_ns) for s in rig.robot.steps][1:] == [
        (7 * MS, 7 * MS),
        (9 * MS, 9 * MS),
    ]
    assert rig.ends() == {1: 3}
    assert [r.getMessage() for r in caplog.records] == [
        "motor 1's half-step 1 of run 1 came 3.000 ms late: the rest of the run follows "
        "3.000 ms behind its plan (no burst of steps to catch up)"
    ]


def test_shifts_add_up_and_each_is_measured_from_the_shifted_plan() -> None:
    rig = Rig()
    run = make_run(1, Motor.BASE, 1, count=None)
    rig.start(run)
    rig.poll(3 * MS)  # step 1, 2 ms late
    rig.poll(5 * MS + 600 * US)  # step 2, due at 4 ms now: 1.6 ms late
    rig.poll(6 * MS + 900 * US)  # step 3, due at 6.6 ms: 0.3 ms late, no shift
    rig.run_to(8 * MS + 600 * US)
    assert [(s.due_ns, s.at_ns) for s in rig.robot.steps] == [
        (MS, 3 * MS),
        (4 * MS, 5 * MS + 600 * US),
        (6 * MS + 600 * US, 6 * MS + 900 * US),
        (7 * MS + 600 * US, 7 * MS + 600 * US),
        (8 * MS + 600 * US, 8 * MS + 600 * US),
    ]


# -- a poll told its clock: the steps that come due while it writes ---------------------


class SlowSim(SimRobot):
    """A recording sim whose every step takes ``write_ns`` on the virtual clock."""

    def __init__(self, clock: VirtualClock, write_ns: int) -> None:
        super().__init__(clock, record=True)
        self.clock = clock
        self.write_ns = write_ns

    def step(self, motor: Motor, direction: int, due_ns: int) -> None:
        super().step(motor, direction, due_ns)
        self.clock.now += self.write_ns


def slow_rig(
    write_ns: int,
    *,
    told_clock: bool,
    behind_limit_ns: int = 10**9,
    robot: Callable[[VirtualClock], SimRobot] | None = None,
    spins: list[int] | None = None,
) -> Rig:
    """A rig whose steps take ``write_ns`` each; with ``spins``, the timer
    may wait on its clock (each wait's instant noted there, the virtual clock
    moved on to it), as the step process's spins."""
    rig = Rig()
    rig.robot = robot(rig.clock) if robot is not None else SlowSim(rig.clock, write_ns)

    def spin_until(t_ns: int) -> None:
        assert spins is not None
        spins.append(t_ns)
        rig.clock.now = max(rig.clock.now, t_ns)

    rig.timer = StepTimer(
        rig.robot,
        work_clock_ns=rig.clock,
        clock_ns=rig.clock if told_clock else None,
        spin_until=spin_until if spins is not None else None,
        behind_limit_ns=behind_limit_ns,
    )
    rig.timer.open()
    return rig


def test_a_poll_told_its_clock_makes_the_steps_due_while_it_wrote() -> None:
    """The shoulder's step is due 20 us after the base's, whose write takes
    30 us: it is made in the same poll, right after, on its run's time line."""
    rig = slow_rig(30 * US, told_clock=True)
    base = make_run(1, Motor.BASE, count=2)
    shoulder = make_run(2, Motor.SHOULDER, -1, first_ns=MS + 20 * US, count=2)
    rig.start(base, shoulder)
    rig.poll(MS)
    assert [(s.motor, s.due_ns, s.at_ns) for s in rig.robot.steps] == [
        (Motor.BASE, MS, MS),
        (Motor.SHOULDER, MS + 20 * US, MS + 30 * US),
    ]
    assert rig.timer.steps_made == 2
    assert rig.timer.progress() == {1: 1, 2: 1}
    assert rig.timer.next_wake_ns() == 2 * MS  # 10 us late shifts nothing: 2.02 ms after
    rig.run_to(3 * MS)
    assert [s.due_ns for s in rig.robot.steps][2:] == [2 * MS, 2 * MS + 20 * US]
    assert rig.ends() == {1: 2, 2: 2}


def test_steps_written_back_to_back_are_each_as_late_as_their_own_write() -> None:
    """The base's and the shoulder's steps are due together, on a driver that
    writes one at a time (0.7 ms each): the shoulder's is made 0.7 ms late,
    more than half its 1 ms spacing, so the rest of its run follows 0.7 ms
    behind, measured from its own write, not from the base's."""
    rig = slow_rig(700 * US, told_clock=True)
    rig.start(
        make_run(1, Motor.BASE, count=2),
        make_run(2, Motor.SHOULDER, -1, count=2),
    )
    rig.poll(MS)
    assert [(s.motor, s.due_ns, s.at_ns) for s in rig.robot.steps] == [
        (Motor.BASE, MS, MS),
        (Motor.SHOULDER, MS, MS + 700 * US),
        (Motor.BASE, 2 * MS, 2 * MS + 400 * US),  # due during those writes: 0.4 ms late
    ]
    assert rig.timer.next_wake_ns() == 2 * MS + 700 * US
    while (wake := rig.timer.next_wake_ns()) is not None:
        rig.poll(max(wake, rig.clock.now))
    assert [(s.due_ns, s.at_ns) for s in rig.robot.steps if s.motor is Motor.SHOULDER] == [
        (MS, MS + 700 * US),
        (2 * MS + 700 * US, 3 * MS + 100 * US),
    ]
    assert rig.ends() == {1: 2, 2: 2}


def test_a_step_due_just_after_a_wake_ups_is_waited_for_and_made_in_its_poll() -> None:
    """The shoulder's step is due 5 us after the base's (within ``NEAR_NS``):
    the poll at the base's writes it, waits the 5 us on its clock, writes the
    shoulder's on the dot, then does the bookkeeping of both."""
    spins: list[int] = []
    rig = slow_rig(0, told_clock=True, spins=spins)
    rig.start(
        make_run(1, Motor.BASE, count=2),
        make_run(2, Motor.SHOULDER, -1, first_ns=MS + 5 * US, count=2),
    )
    rig.poll(MS)
    assert [(s.motor, s.due_ns, s.at_ns) for s in rig.robot.steps] == [
        (Motor.BASE, MS, MS),
        (Motor.SHOULDER, MS + 5 * US, MS + 5 * US),
    ]
    assert spins == [MS + 5 * US]
    assert rig.timer.progress() == {1: 1, 2: 1}
    assert rig.timer.next_wake_ns() == 2 * MS
    rig.run_to(3 * MS)
    assert [(s.due_ns, s.at_ns) for s in rig.robot.steps][2:] == [
        (2 * MS, 2 * MS),
        (2 * MS + 5 * US, 2 * MS + 5 * US),
    ]
    assert spins == [MS + 5 * US, 2 * MS + 5 * US]
    assert rig.ends() == {1: 2, 2: 2}


@pytest.mark.parametrize(
    ("after_ns", "told_clock", "spin"),
    [
        (NEAR_NS + 1, True, True),  # too far: its own wake-up
        (5 * US, False, True),  # no clock to wait on
        (5 * US, True, False),  # no way to wait
    ],
)
def test_a_step_not_waited_for_is_made_at_its_own_wake_up(
    after_ns: int, told_clock: bool, spin: bool
) -> None:
    spins: list[int] = []
    rig = slow_rig(0, told_clock=told_clock, spins=spins if spin else None)
    rig.start(
        make_run(1, Motor.BASE, count=1),
        make_run(2, Motor.SHOULDER, first_ns=MS + after_ns, count=1),
    )
    rig.poll(MS)
    assert [s.motor for s in rig.robot.steps] == [Motor.BASE]
    assert rig.timer.next_wake_ns() == MS + after_ns
    rig.run_to(2 * MS)
    assert [(s.due_ns, s.at_ns) for s in rig.robot.steps] == [
        (MS, MS),
        (MS + after_ns, MS + after_ns),
    ]
    assert spins == []


def test_a_step_waited_for_that_fails_leaves_its_run_one_unsure_and_counts_the_first() -> None:
    spins: list[int] = []
    rig = slow_rig(
        0, told_clock=True, robot=lambda clock: FailingSim(clock, fail_at=2), spins=spins
    )
    rig.start(
        make_run(1, Motor.BASE, count=3),
        make_run(2, Motor.SHOULDER, first_ns=MS + 5 * US, count=3),
    )
    with pytest.raises(RobotError, match="coil open"):
        rig.poll(MS)
    assert spins == [MS + 5 * US]
    assert rig.made() == [(Motor.BASE, 1, MS)]
    assert sorted(rig.timer.halt(), key=lambda d: d.run_id) == [
        RunDone(1, Motor.BASE, 1, 1),
        RunDone(2, Motor.SHOULDER, 1, 0, error_bound=1),
    ]


# Runs that often come due a few microseconds apart: (first step's offset,
# interval, count, ramped) for up to four motors.
_NEAR_RUNS = st.lists(
    st.tuples(
        st.sampled_from([0, 1, 5 * US, NEAR_NS - 1, NEAR_NS, NEAR_NS + 1, 300 * US]),
        st.sampled_from([30 * US, MS, 1030 * US]),
        st.integers(1, 10),
        st.booleans(),
    ),
    min_size=1,
    max_size=4,
)


@settings(max_examples=150, deadline=None)
@given(_NEAR_RUNS, st.sampled_from([0, 3 * US, 30 * US]), st.sampled_from([0, 2 * US, 25 * US]))
def test_waiting_for_a_step_due_just_after_makes_no_step_later_and_none_early(
    specs: list[tuple[int, int, int, bool]], write_ns: int, late_ns: int
) -> None:
    """The same runs, polled ``late_ns`` after each wake-up, each step taking
    ``write_ns``: with waits, each run makes the same steps as without, none
    before it is due, in no more polls. A step waited for is not left to a
    wake-up of its own (and that wake-up's lateness); one that a poll
    without waits would have made late, at the same time as another motor's,
    may be left to its own instead: none is later than without by more than
    the lateness of a poll."""

    def drive(
        spins: list[int] | None,
    ) -> tuple[dict[Motor, list[tuple[int, int]]], dict[int, int], int]:
        rig = slow_rig(write_ns, told_clock=True, spins=spins)
        runs = []
        for i, (offset, interval, count, ramped) in enumerate(specs):
            first = MS + offset
            if ramped:
                run = ramped_run(
                    i + 1,
                    MOTORS[i],
                    1,
                    t0=first - interval,
                    interval=interval,
                    count=count,
                    accel=10**7,
                )
            else:
                run = make_run(i + 1, MOTORS[i], first_ns=first, interval_ns=interval, count=count)
            runs.append(run)
        rig.start(*runs)
        polls = 0
        while (wake := rig.timer.next_wake_ns()) is not None:
            rig.poll(max(wake + late_ns, rig.clock.now))
            polls += 1
        made = {m: [(s.due_ns, s.at_ns) for s in rig.robot.steps if s.motor is m] for m in MOTORS}
        return made, rig.ends(), polls

    spins: list[int] = []
    made, ends, polls = drive(spins)
    plain, plain_ends, plain_polls = drive(None)
    assert ends == plain_ends
    for motor in MOTORS:
        assert len(made[motor]) == len(plain[motor])
        for (due, at), (_, plain_at) in zip(made[motor], plain[motor], strict=True):
            assert due <= at <= plain_at + late_ns
    if spins:
        event("a step waited for")
        assert polls <= plain_polls
    else:
        assert made == plain


def test_a_poll_not_told_its_clock_makes_only_the_steps_due_by_its_time() -> None:
    rig = slow_rig(30 * US, told_clock=False)
    rig.start(
        make_run(1, Motor.BASE, count=2),
        make_run(2, Motor.SHOULDER, -1, first_ns=MS + 20 * US, count=2),
    )
    rig.poll(MS)
    assert [(s.motor, s.due_ns) for s in rig.robot.steps] == [(Motor.BASE, MS)]
    assert rig.timer.next_wake_ns() == MS + 20 * US  # already past: come back at once


def test_a_step_made_later_in_the_poll_is_as_late_as_the_clock_says() -> None:
    """The base's write takes 0.7 ms: the shoulder's step, due 0.1 ms after
    the base's, is made 0.6 ms late, more than half its 1 ms spacing, and the
    rest of its run follows 0.6 ms behind (no burst); the counts stay exact."""
    rig = slow_rig(700 * US, told_clock=True)
    rig.start(
        make_run(1, Motor.BASE, count=1),
        make_run(2, Motor.SHOULDER, -1, first_ns=MS + 100 * US, count=3),
    )
    rig.poll(MS)
    assert [(s.motor, s.due_ns, s.at_ns) for s in rig.robot.steps] == [
        (Motor.BASE, MS, MS),
        (Motor.SHOULDER, MS + 100 * US, MS + 700 * US),
    ]
    assert rig.timer.next_wake_ns() == 2 * MS + 700 * US  # 2.1 ms, 0.6 ms behind
    rig.run_to(6 * MS)
    assert [s.due_ns for s in rig.robot.steps if s.motor is Motor.SHOULDER] == [
        MS + 100 * US,
        2 * MS + 700 * US,
        3 * MS + 700 * US,
    ]
    assert rig.ends() == {1: 1, 2: 3}
    assert rig.robot.positions[Motor.SHOULDER] == -3


def test_wake_to_wake_hands_every_step_over_exactly_on_time() -> None:
    rig = Rig()
    runs = [
        make_run(1, Motor.BASE, 1, count=7),
        make_run(2, Motor.SHOULDER, -1, first_ns=1300 * US, interval_ns=1300 * US, count=5),
        make_run(3, Motor.ELBOW, 1, first_ns=1700 * US, interval_ns=1700 * US, count=4),
        make_run(4, Motor.WRIST, -1, first_ns=10**12 + 3, interval_ns=7, count=3),
    ]
    rig.start(*runs)
    polls = rig.run_to(10**13)
    assert all(s.at_ns == s.due_ns for s in rig.robot.steps)
    assert rig.made() == by_time([s for r in runs for s in steps_of(r)])
    assert polls <= 19  # one wake-up per step at most (fewer where steps coincide)


def test_next_wake_is_the_earliest_step_due() -> None:
    rig = Rig()
    assert rig.timer.next_wake_ns() is None
    rig.start(make_run(1, Motor.BASE, first_ns=5 * MS, count=2))
    assert rig.timer.next_wake_ns() == 5 * MS
    rig.start(make_run(2, Motor.HAND, first_ns=3 * MS, count=1), t_ns=MS)
    assert rig.timer.next_wake_ns() == 3 * MS
    rig.poll(3 * MS)
    assert rig.timer.next_wake_ns() == 5 * MS
    rig.poll(5 * MS)
    assert rig.timer.next_wake_ns() == 6 * MS


def test_a_huge_run_costs_only_the_steps_due() -> None:
    rig = Rig()
    rig.start(make_run(1, Motor.BASE, count=10**12), make_run(2, Motor.ELBOW, count=None))
    rig.run_to(7 * MS)
    assert rig.timer.steps_made == 14
    assert rig.timer.next_wake_ns() == 8 * MS


# -- cuts ----------------------------------------------------------------------------


def test_a_cut_ahead_of_time_keeps_the_steps_up_to_it() -> None:
    rig = Rig()
    run = make_run(1, Motor.ELBOW, -1, count=None)
    rig.start(run)
    rig.run_to(2 * MS)
    assert rig.execute([RunCut(1, Motor.ELBOW, 5, 5 * MS)], 2 * MS + 1) == []
    assert rig.timer.next_wake_ns() == 3 * MS
    rig.run_to(4 * MS)
    assert rig.done == []
    assert rig.poll(5 * MS) == [RunDone(1, Motor.ELBOW, -1, 5)]  # with its last step
    rig.run_to(10**9)
    assert rig.made() == steps_of(run, 5)
    assert rig.timer.next_wake_ns() is None


def test_a_cut_at_a_due_instant_keeps_that_step() -> None:
    rig = Rig()
    run = make_run(1, Motor.BASE, -1, count=None)
    rig.start(run)
    rig.run_to(3 * MS)
    rig.execute([RunCut(1, Motor.BASE, 4, 4 * MS)], 3 * MS + 1)
    rig.run_to(10**9)
    assert rig.dues(Motor.BASE) == [MS, 2 * MS, 3 * MS, 4 * MS]
    assert rig.ends() == {1: 4}


def test_the_next_wake_after_a_cut_is_the_new_plan_not_the_old_step() -> None:
    rig = Rig()
    rig.start(make_run(1, Motor.BASE, count=None))
    rig.run_to(5 * MS)
    assert rig.timer.next_wake_ns() == 6 * MS
    rig.execute([RunCut(1, Motor.BASE, 5, 5 * MS)], 5 * MS + 1)
    assert rig.done == [RunDone(1, Motor.BASE, 1, 5)]
    assert rig.timer.next_wake_ns() is None  # the stale 6 ms entry wakes nobody


def test_a_late_cut_ends_the_run_at_once_with_the_steps_made() -> None:
    rig = Rig()
    run = make_run(1, Motor.WRIST, 1, count=None)
    rig.start(run, make_run(2, Motor.HAND, count=None))
    rig.run_to(9 * MS)  # the cut to 4 steps arrives after step 9 (a stall of the server)
    done = rig.execute([RunCut(1, Motor.WRIST, 4, 4 * MS)], 9 * MS + 1)
    assert done == [RunDone(1, Motor.WRIST, 1, 9)]
    rig.run_to(20 * MS)
    assert rig.dues(Motor.WRIST) == [k * MS for k in range(1, 10)]
    assert len(rig.dues(Motor.HAND)) == 20  # the other motor is not disturbed
    assert rig.ends() == {1: 9}


def test_a_shifted_run_ends_at_its_cut_instant_without_the_steps_it_could_not_make() -> None:
    rig = Rig()
    run = make_run(1, Motor.WRIST, -1, count=None)
    rig.start(run)
    rig.run_to(2 * MS)
    rig.poll(5 * MS)  # a stall: step 3 was due at 3 ms; the rest of the run is 2 ms behind
    # The cut to 6 steps, at 6 ms, arrives in time; on the shifted time line
    # steps 4 (at 6 ms) is the last one due by then: 4 are made, not 6.
    assert rig.execute([RunCut(1, Motor.WRIST, 6, 6 * MS)], 5 * MS + 1) == []
    assert rig.run_to(6 * MS) == 1
    assert rig.done == [RunDone(1, Motor.WRIST, -1, 4)]
    rig.run_to(100 * MS)
    assert [(s.due_ns, s.at_ns) for s in rig.robot.steps] == [
        (MS, MS),
        (2 * MS, 2 * MS),
        (3 * MS, 5 * MS),
        (6 * MS, 6 * MS),
    ]
    assert rig.timer.next_wake_ns() is None


def test_a_shifted_run_cut_by_count_keeps_its_count() -> None:
    """The same stall and cut, by count (a run cut to stop on a soft limit:
    its steps are a position): the shifted run makes its 6 steps, at the
    plan's spacing after the stall, past the cut's instant."""
    rig = Rig()
    rig.start(make_run(1, Motor.WRIST, -1, count=None))
    rig.run_to(2 * MS)
    rig.poll(5 * MS)
    assert rig.execute([RunCut(1, Motor.WRIST, 6, 6 * MS, by_count=True)], 5 * MS + 1) == []
    rig.run_to(100 * MS)
    assert rig.done == [RunDone(1, Motor.WRIST, -1, 6)]
    assert [s.at_ns for s in rig.robot.steps] == [MS, 2 * MS, 5 * MS, 6 * MS, 7 * MS, 8 * MS]
    assert rig.timer.next_wake_ns() is None


def test_a_cut_of_a_finished_run_is_ignored() -> None:
    rig = Rig()
    rig.start(make_run(1, count=2))
    rig.run_to(5 * MS)
    assert rig.execute([RunCut(1, Motor.BASE, 1, MS)], 6 * MS) == []
    assert rig.ends() == {1: 2}


def test_a_cut_of_an_unknown_run_is_ignored() -> None:
    rig = Rig()
    rig.start(make_run(1, count=3))
    assert rig.execute([RunCut(99, Motor.BASE, 0, 0)], 0) == []
    rig.run_to(10 * MS)
    assert rig.ends() == {1: 3}


def test_cut_and_replace_in_one_batch() -> None:
    rig = Rig()
    old = make_run(1, Motor.BASE, 1, count=None)
    new = make_run(2, Motor.BASE, -1, first_ns=6 * MS, count=2)
    rig.start(old)
    rig.run_to(4 * MS)
    done = rig.execute([RunCut(1, Motor.BASE, 5, 5 * MS), RunStarted(new)], 4 * MS + 1)
    assert done == []
    rig.run_to(10 * MS)
    assert rig.made() == steps_of(old, 5) + steps_of(new)
    assert rig.done == [RunDone(1, Motor.BASE, 1, 5), RunDone(2, Motor.BASE, -1, 2)]


# -- a run queued behind another on the same motor --------------------------------------


def test_a_run_queued_behind_another_starts_when_it_ends() -> None:
    rig = Rig()
    first = make_run(1, Motor.HAND, 1, count=3)
    second = make_run(2, Motor.HAND, -1, first_ns=4 * MS, interval_ns=2 * MS, count=2)
    rig.start(first, second)
    assert rig.timer.next_wake_ns() == MS
    assert rig.run_to(3 * MS) == 3
    assert rig.done == [RunDone(1, Motor.HAND, 1, 3)]
    assert rig.timer.next_wake_ns() == 4 * MS
    rig.run_to(10 * MS)
    assert rig.made() == steps_of(first) + steps_of(second)
    assert all(s.at_ns == s.due_ns for s in rig.robot.steps)
    assert rig.ends() == {1: 3, 2: 2}


def test_a_queued_run_waits_for_the_cut_of_an_endless_one() -> None:
    rig = Rig()
    endless = make_run(1, Motor.ELBOW, 1, count=None)
    rig.start(endless)
    rig.run_to(2 * MS)
    after = make_run(2, Motor.ELBOW, -1, first_ns=6 * MS, count=2)
    rig.start(after, t_ns=2 * MS + 1)  # behind the endless run: nothing of it yet
    rig.run_to(5 * MS)
    rig.execute([RunCut(1, Motor.ELBOW, 5, 5 * MS)], 5 * MS + 1)
    assert rig.done == [RunDone(1, Motor.ELBOW, 1, 5)]
    rig.run_to(10 * MS)
    assert rig.made() == steps_of(endless, 5) + steps_of(after)


def test_a_late_cut_shifts_the_queued_run_instead_of_a_burst() -> None:
    rig = Rig()
    endless = make_run(1, Motor.ELBOW, 1, count=None)
    after = make_run(2, Motor.ELBOW, -1, first_ns=4 * MS, count=3)
    rig.start(endless, after)
    rig.run_to(5 * MS)  # steps 1..5 of the endless run; the cut at 3 comes late
    rig.execute([RunCut(1, Motor.ELBOW, 3, 3 * MS)], 5 * MS + 1)
    assert rig.done == [RunDone(1, Motor.ELBOW, 1, 5)]
    rig.poll(6 * MS)
    rig.run_to(20 * MS)
    # The queued run starts from the last step the endless one really made
    # (5 ms), not from its plan (3 ms): its steps follow at their spacing, 2 ms
    # behind the plan, the first one interval after that last step.
    assert [(s.direction, s.due_ns, s.at_ns) for s in rig.robot.steps][5:] == [
        (-1, 6 * MS, 6 * MS),
        (-1, 7 * MS, 7 * MS),
        (-1, 8 * MS, 8 * MS),
    ]
    assert rig.ends() == {1: 5, 2: 3}


def test_a_late_cut_seen_at_once_makes_no_two_steps_at_one_instant() -> None:
    # The late cut comes just after the endless run's step at 5 ms and the
    # timer is polled at once: the queued run's first step, overdue, is not
    # made then, beside that step (a burst), but one interval after it.
    rig = Rig()
    endless = make_run(1, Motor.ELBOW, 1, count=None)
    after = make_run(2, Motor.ELBOW, -1, first_ns=4 * MS, count=3)
    rig.start(endless, after)
    rig.run_to(5 * MS)
    rig.execute([RunCut(1, Motor.ELBOW, 3, 3 * MS)], 5 * MS)
    rig.poll(5 * MS)
    rig.run_to(20 * MS)
    assert [s.at_ns for s in rig.robot.steps][4:] == [5 * MS, 6 * MS, 7 * MS, 8 * MS]
    assert rig.ends() == {1: 5, 2: 3}


def test_a_run_queued_behind_a_shifted_one_starts_when_that_one_really_ends() -> None:
    rig = Rig()
    first = make_run(1, Motor.HAND, 1, count=3)
    second = make_run(2, Motor.HAND, -1, first_ns=5 * MS, interval_ns=2 * MS, count=2)
    assert second.start_ns == first.last_ns  # planned to start as the first ends
    rig.start(first, second)
    rig.poll(MS)
    rig.poll(4 * MS + 500 * US)  # step 2, due at 2 ms: the rest of run 1 is 2.5 ms behind
    rig.run_to(20 * MS)
    # Run 1 ends at 5.5 ms instead of 3; run 2 was planned to start as it
    # ended (its first step one interval after it): at 7.5 ms, not 5.
    assert [(s.direction, s.due_ns, s.at_ns) for s in rig.robot.steps] == [
        (1, MS, MS),
        (1, 2 * MS, 4 * MS + 500 * US),
        (1, 5 * MS + 500 * US, 5 * MS + 500 * US),
        (-1, 7 * MS + 500 * US, 7 * MS + 500 * US),
        (-1, 9 * MS + 500 * US, 9 * MS + 500 * US),
    ]
    assert rig.ends() == {1: 3, 2: 2}


def test_a_queued_run_cut_to_nothing_ends_without_a_step() -> None:
    rig = Rig()
    first = make_run(1, Motor.HAND, 1, count=2)
    rig.start(first, make_run(2, Motor.HAND, -1, first_ns=3 * MS, count=None))
    rig.execute([RunCut(2, Motor.HAND, 0, 2 * MS)], MS // 2)
    rig.run_to(100 * MS)
    assert rig.made() == steps_of(first)
    assert rig.ends() == {1: 2, 2: 0}
    assert rig.timer.next_wake_ns() is None


def test_a_run_with_no_steps_ends_at_once() -> None:
    rig = Rig()
    assert rig.start(make_run(1, Motor.WRIST, count=0)) == [RunDone(1, Motor.WRIST, 1, 0)]
    assert rig.timer.next_wake_ns() is None


# -- idle -------------------------------------------------------------------------------


def test_idle_once_a_motor_has_nothing_left() -> None:
    rig = Rig()
    rig.start(make_run(1, Motor.BASE, count=3), make_run(2, Motor.SHOULDER, count=5))
    rig.run_to(3 * MS)
    assert rig.robot.idles == [Motor.BASE]
    rig.run_to(4 * MS)
    assert rig.robot.idles == [Motor.BASE]
    rig.run_to(10 * MS)
    assert rig.robot.idles == [Motor.BASE, Motor.SHOULDER]
    rig.poll(10**9)
    assert rig.robot.idles == [Motor.BASE, Motor.SHOULDER]  # once, not again


def test_no_idle_between_a_cut_and_the_next_run_in_the_same_execute() -> None:
    rig = Rig()
    rig.start(make_run(1, Motor.BASE, count=None))
    rig.run_to(5 * MS)
    # Cut at the present (the run ends now) and a new run in one batch.
    new = make_run(2, Motor.BASE, -1, first_ns=6 * MS, count=2)
    rig.execute([RunCut(1, Motor.BASE, 5, 5 * MS), RunStarted(new)], 5 * MS)
    assert rig.done == [RunDone(1, Motor.BASE, 1, 5)]
    assert rig.robot.idles == []
    rig.run_to(6 * MS)
    assert rig.robot.idles == []
    rig.run_to(10 * MS)
    assert rig.robot.idles == [Motor.BASE]


def test_idle_between_a_cut_and_a_run_in_a_later_execute() -> None:
    rig = Rig()
    rig.start(make_run(1, Motor.BASE, count=None))
    rig.run_to(2 * MS)
    rig.execute([RunCut(1, Motor.BASE, 2, 2 * MS)], 2 * MS)
    assert rig.robot.idles == [Motor.BASE]


def test_no_idle_between_runs_queued_on_one_motor() -> None:
    rig = Rig()
    rig.start(make_run(1, Motor.BASE, count=2), make_run(2, Motor.BASE, -1, first_ns=3 * MS))
    rig.run_to(2 * MS)  # the first run's last step: the second is queued
    assert rig.robot.idles == []
    rig.run_to(100 * MS)
    assert rig.robot.idles == [Motor.BASE]


def test_a_cut_ahead_of_time_idles_with_the_last_step_not_before() -> None:
    rig = Rig()
    rig.start(make_run(1, Motor.PLIER, count=None))
    rig.execute([RunCut(1, Motor.PLIER, 3, 3 * MS)], MS // 2)
    rig.run_to(3 * MS - 1)
    assert rig.robot.idles == []
    rig.run_to(3 * MS)
    assert rig.robot.idles == [Motor.PLIER]


def test_motors_with_no_run_are_never_idled() -> None:
    rig = Rig()
    rig.start(make_run(1, Motor.ELBOW, count=1))
    rig.run_to(10**9)
    assert rig.robot.idles == [Motor.ELBOW]


def test_halt_idles_the_driver_and_idles_no_motor() -> None:
    rig = Rig()
    rig.start(make_run(1, Motor.BASE, count=None), make_run(2, Motor.HAND, count=None))
    rig.run_to(2 * MS)
    done = rig.execute([Halt()], 2 * MS + 1)
    assert sorted(done, key=lambda d: d.run_id) == [
        RunDone(1, Motor.BASE, 1, 2),
        RunDone(2, Motor.HAND, 1, 2),
    ]
    assert rig.robot.idle_all_calls == 1
    assert rig.robot.idles == []
    assert rig.timer.halt() == []
    assert rig.robot.idle_all_calls == 2


# -- falling behind and faults ----------------------------------------------------------


def test_a_stall_longer_than_the_limit_is_a_robot_error() -> None:
    rig = Rig(behind_limit_ns=10 * MS)
    run = make_run(1, Motor.BASE, count=None)
    rig.start(run)
    rig.run_to(3 * MS)
    with pytest.raises(RobotError) as caught:
        rig.poll(14 * MS + 1)  # step 4 was due at 4 ms
    assert str(caught.value) == (
        "the step clock fell 10 ms behind: this machine does not keep up with the steps "
        "asked for (the limit is 100,000 half-steps a second in all)"
    )
    assert rig.made() == steps_of(run, 3)  # the late step is not made
    assert rig.timer.halt() == [RunDone(1, Motor.BASE, 1, 3)]


def test_a_long_stall_is_a_fault_even_with_little_due() -> None:
    # Not a backlog (one step is due), but the motor stood still for a second.
    rig = Rig(behind_limit_ns=10 * MS)
    rig.start(make_run(1, Motor.BASE, count=3))
    with pytest.raises(RobotError, match="fell 999 ms behind"):
        rig.poll(10**9)
    assert rig.timer.halt() == [RunDone(1, Motor.BASE, 1, 0)]


def test_a_stall_at_the_limit_is_no_fault() -> None:
    rig = Rig(behind_limit_ns=10 * MS)
    rig.start(make_run(1, Motor.BASE, count=3))
    rig.poll(11 * MS)  # 10 ms late: at the limit, not past it
    rig.run_to(20 * MS)
    assert [s.at_ns for s in rig.robot.steps] == [11 * MS, 12 * MS, 13 * MS]
    assert rig.ends() == {1: 3}


def test_short_stalls_that_add_up_are_no_fault_the_run_just_follows_later() -> None:
    # A machine too slow for the steps asked: each poll comes 3 ms after the
    # last, 2 ms late, so the run falls 2 ms further behind its plan each
    # step, far past the limit in all; but no stall is longer than it.
    rig = Rig(behind_limit_ns=10 * MS)
    rig.start(make_run(1, Motor.BASE, count=20))
    for k in range(1, 21):
        rig.poll(3 * k * MS)
    assert [s.at_ns for s in rig.robot.steps] == [3 * k * MS for k in range(1, 21)]
    assert rig.robot.steps[-1].due_ns == 58 * MS  # 38 ms behind the plan
    assert rig.ends() == {1: 20}


def test_a_stall_within_the_limit_delays_every_step_but_makes_them_all() -> None:
    rig = Rig(behind_limit_ns=10 * MS)
    rig.start(make_run(1, Motor.BASE, first_ns=US, interval_ns=US, count=2_000))
    rig.poll(9 * MS)
    polls = rig.run_to(20 * MS)
    assert polls == 1_999  # one step a wake-up, at its spacing: no burst
    assert [s.at_ns for s in rig.robot.steps] == [9 * MS + k * US for k in range(2_000)]
    assert rig.ends() == {1: 2_000}


class FailingSim(SimRobot):
    """A recording sim whose ``fail_at``-th step (1-based) raises ``RobotError``."""

    def __init__(self, clock: VirtualClock, fail_at: int) -> None:
        super().__init__(clock, record=True)
        self.fail_at = fail_at
        self.calls = 0

    def step(self, motor: Motor, direction: int, due_ns: int) -> None:
        self.calls += 1
        if self.calls == self.fail_at:
            raise RobotError("coil open")
        super().step(motor, direction, due_ns)


def test_a_failing_step_is_not_counted_and_stop_reports_every_run() -> None:
    clock = VirtualClock()
    rig = Rig(FailingSim(clock, fail_at=3))
    rig.clock = clock
    rig.start(make_run(1, Motor.BASE, count=None), make_run(2, Motor.SHOULDER, count=None))
    with pytest.raises(RobotError, match="coil open"):
        rig.run_to(5 * MS)
    assert rig.made() == [(Motor.BASE, 1, MS), (Motor.SHOULDER, 1, MS)]
    # The step that raised is not counted, but it may have moved the motor:
    # its run says it is at most one off.
    assert sorted(rig.timer.halt(), key=lambda d: d.run_id) == [
        RunDone(1, Motor.BASE, 1, 1, error_bound=1),
        RunDone(2, Motor.SHOULDER, 1, 1),
    ]


def test_a_run_that_ended_in_a_failing_poll_still_ends() -> None:
    # Run 1 makes its last step, then the driver fails on run 2's: the poll
    # raises, and run 1's end must not be lost with it.
    clock = VirtualClock()
    rig = Rig(FailingSim(clock, fail_at=2))
    rig.clock = clock
    rig.start(make_run(1, Motor.BASE, count=1), make_run(2, Motor.SHOULDER, first_ns=2 * MS))
    with pytest.raises(RobotError, match="coil open"):
        rig.poll(5 * MS)
    done = rig.timer.halt()
    assert sorted(done, key=lambda d: d.run_id) == [
        RunDone(1, Motor.BASE, 1, 1),
        RunDone(2, Motor.SHOULDER, 1, 0, error_bound=1),  # its one step raised
    ]
    assert rig.timer.halt() == []


def test_a_stall_past_the_limit_is_measured_on_the_shifted_time_line() -> None:
    rig = Rig(behind_limit_ns=10 * MS)
    rig.start(make_run(1, Motor.ELBOW, count=None))
    rig.poll(10 * MS)  # step 1, 9 ms late: the run is now 9 ms behind
    rig.poll(19 * MS)  # step 2, due at 11 ms: 8 ms late (17 behind the plan)
    with pytest.raises(RobotError, match="fell 10 ms behind"):
        rig.poll(30 * MS + 1)  # step 3, due at 20 ms
    assert rig.timer.halt() == [RunDone(1, Motor.ELBOW, 1, 2)]


def test_progress_is_the_steps_made_of_each_run_not_over() -> None:
    rig = Rig()
    rig.start(
        make_run(1, Motor.BASE, count=3),
        make_run(2, Motor.BASE, -1, first_ns=4 * MS, count=2),
        make_run(3, Motor.ELBOW, count=None),
    )
    assert rig.timer.progress() == {1: 0, 2: 0, 3: 0}
    rig.run_to(2 * MS)
    assert rig.timer.progress() == {1: 2, 2: 0, 3: 2}
    rig.run_to(4 * MS)
    assert rig.timer.progress() == {2: 1, 3: 4}  # run 1 is over (its RunDone said so)
    rig.timer.halt()
    assert rig.timer.progress() == {}


def test_open_reinit_close_reach_the_driver() -> None:
    rig = Rig(SimRobot(fail_reinit="bus down"))
    assert rig.robot.opened
    with pytest.raises(RobotError, match="bus down"):
        rig.timer.reinit()
    rig.robot.fail_reinit = None
    rig.timer.reinit()
    assert rig.robot.reinits == 1
    rig.timer.close()
    assert rig.robot.closed


def test_lead_rate_and_limit_are_the_given_ones() -> None:
    timer = StepTimer(SimRobot(), lead_ns=2 * MS, max_step_rate=5_000)
    assert (timer.lead_ns, timer.max_step_rate, timer.name, timer.fds()) == (
        2 * MS,
        5_000,
        "sim",
        (),
    )


# -- random plan changes at random instants ------------------------------------------------

# When a cut takes effect, from now: before it (a late cut, if steps were made
# since) or ahead of it.
offsets = st.builds(
    lambda ms, part: ms * MS + part, st.integers(-8, 2), st.sampled_from([0, 1, MS // 2])
)
delays = st.integers(0, 6 * MS)
starts = st.tuples(
    st.just("start"),
    st.sampled_from([Motor.BASE, Motor.SHOULDER, Motor.PLIER]),  # often the same one
    st.sampled_from([1, -1]),
    st.integers(1, 3 * MS) | st.sampled_from([1, 5 * US, 20 * US]),  # delay before the first step
    st.sampled_from([US, 300 * US, MS, 1700 * US]),  # interval
    st.none() | st.integers(0, 12),  # count
    st.none() | st.sampled_from([10**6, 3 * 10**7]),  # accel: a ramped run
)
polls = st.tuples(st.just("poll"), st.sampled_from([0, 1, MS // 2, MS, 3 * MS, 6 * MS]) | delays)
ops = st.lists(
    st.one_of(
        starts,
        starts,  # twice as likely: most cases then have runs to stall, cut and queue
        st.tuples(st.just("cut"), st.integers(0, 50), offsets),
        # A ramped run cut, its motion planned again from there in the same
        # direction: by count (as Motions.hold plans one to rest on a limit)
        # or at its instant (a replace, a cancel's slow-down).
        st.tuples(
            st.just("go_on"),
            st.integers(0, 50),
            st.integers(-2 * MS, 2 * MS),  # < 0: maybe a late cut
            st.none() | st.integers(0, 8),
            st.booleans(),  # by count
        ),
        polls,
        polls,
        st.tuples(st.just("wake"), st.integers(0, 3)),
        st.tuples(st.just("halt_change")),
        st.tuples(st.just("halt")),
    ),
    min_size=3,
    max_size=40,
)


def ramped_run(
    run_id: int,
    motor: Motor,
    direction: int,
    *,
    t0: int,
    interval: int,
    count: int | None,
    accel: int,
) -> Run:
    """A run from rest at ``t0``, as the engine plans one for a motor with ``accel``."""
    a = ramp.accel_per_ns2(accel)
    start = ramp.at_rest(t0)
    if count is None:
        (motion,) = ramp.keep_rate(start, direction, interval, a)
    else:
        (motion,) = ramp.move(start, direction, count, interval, a)
    first = motion.time_of_step(1) if count != 0 else t0
    return Run(run_id, motor, direction, first, interval, count, motion)


@pytest.mark.parametrize(
    ("write_ns", "spin"), [(0, False), (40 * US, False), (0, True), (7 * US, True)]
)
@settings(max_examples=200, deadline=None)
@given(ops)
@example(  # a late cut with a run queued behind
    [
        ("start", Motor.BASE, -1, 1, MS, 3, None),
        ("start", Motor.BASE, 1, 1, MS, None, None),
        ("poll", 8 * MS),
        ("cut", 0, -3 * MS),
        ("poll", MS),
        ("halt_change",),
        ("start", Motor.BASE, 1, 1, 300 * US, 4, None),
        ("wake", 2),
        ("halt",),
    ]
)
@example(  # a cut that comes after steps past it were made
    [
        ("start", Motor.BASE, 1, 1, MS, None, None),
        ("wake", 3),
        ("cut", 0, -2 * MS),
        ("wake", 3),
    ]
)
@example(  # a stall in a ramp, then a cut of the shifted run
    [
        ("start", Motor.SHOULDER, 1, 1, 300 * US, None, 3 * 10**7),
        ("wake", 3),
        ("poll", 6 * MS),
        ("cut", 0, 2 * MS),
        ("wake", 3),
    ]
)
@example(  # a shifted run's motion planned again as one step to rest
    [
        ("start", Motor.SHOULDER, 1, 1, 1700 * US, None, 3 * 10**7),
        ("wake", 3),
        ("poll", 6 * MS),
        ("go_on", 0, MS // 2, 1, True),
        ("wake", 3),
    ]
)
@example(  # a late cut (a step made past it), its motion planned again to rest from there
    [
        ("start", Motor.SHOULDER, 1, 1, 300 * US, None, 3 * 10**7),
        ("wake", 1),
        ("go_on", 0, -100 * US, 1, False),
        ("wake", 3),
    ]
)
@example(  # a halt, then a cut of a run it stopped: no motion goes on from there
    [
        ("cut", 0, 0),
        ("start", Motor.BASE, 1, 1, MS, None, 10**6),
        ("wake", 2),
        ("halt_change",),
        ("go_on", 0, -112_686, None, False),
    ]
)
def test_random_plan_changes_keep_every_motor_and_run_accounted(
    write_ns: int, spin: bool, ops: list[tuple]
) -> None:
    """``write_ns``: each step takes that long on the clock the timer is told
    of, so the steps that come due during a poll's writes are made in it;
    ``spin``: the timer may wait on that clock for a step due just after a
    wake-up's."""
    spins: list[int] = []
    if write_ns or spin:
        rig = slow_rig(
            write_ns, told_clock=True, behind_limit_ns=10**15, spins=spins if spin else None
        )
    else:
        rig = Rig(behind_limit_ns=10**15)  # a long stall is no fault here
    runs: dict[int, Run] = {}
    order: dict[Motor, list[int]] = {m: [] for m in MOTORS}  # run ids by motor, as started
    tail: dict[Motor, int] = dict.fromkeys(MOTORS, 0)  # the last step due on each motor so far
    ended: set[int] = set()
    cuts: dict[int, RunCut] = {}  # run_id -> its cut
    made_at_cut: dict[int, int] = {}  # run_id -> its steps already made when the cut came
    steps_at_cut: dict[int, int] = {}  # run_id -> the driver's step records when it came
    accels: dict[int, int] = {}  # run_id -> a ramped run's accel
    goes_on: dict[int, int] = {}  # run_id -> the run whose motion it goes on with
    halted: set[int] = set()  # runs a halt stopped: the motor at rest, no motion to go on with
    batch: list[PlanChange] = []

    def live(run_id: int) -> bool:
        return run_id in runs and run_id not in ended and run_id not in cuts

    def made_of(run_id: int) -> int:
        motor = runs[run_id].motor
        before = order[motor][: order[motor].index(run_id)]
        if not all(r in ended for r in before):
            return 0  # still queued
        done = {d.run_id: d.steps for d in rig.done}
        return len(rig.dues(motor)) - sum(done[r] for r in before)

    def note(done: list[RunDone]) -> None:
        for item in done:
            assert item.run_id not in ended, "a run ended twice"
            assert item.exact, "a software step timer knows every step it made"
            ended.add(item.run_id)

    def cut(run: Run, at_ns: int, *, by_count: bool = False) -> RunCut:
        change = RunCut(run.run_id, run.motor, run.steps_until(at_ns), at_ns, by_count=by_count)
        cuts[run.run_id] = change
        made_at_cut[run.run_id] = made_of(run.run_id)
        steps_at_cut[run.run_id] = len(rig.robot.steps)
        return change

    for op in ops:
        now = rig.clock.now
        if op[0] == "start":
            _, motor, direction, delay, interval, count, accel = op
            if any(runs[r].count is None and live(r) for r in order[motor]):
                continue  # the engine cuts an endless run before it queues another
            run_id = len(runs) + 1
            if any(live(r) for r in order[motor]):
                event("a run queued behind another")
            first = max(now, tail[motor]) + delay
            if accel is None:
                run = Run(run_id, motor, direction, first, interval, count)
            else:
                event("a ramped run")
                run = ramped_run(
                    run_id,
                    motor,
                    direction,
                    t0=first - interval,
                    interval=interval,
                    count=count,
                    accel=accel,
                )
                accels[run_id] = accel
            runs[run_id] = run
            order[motor].append(run_id)
            tail[motor] = (
                run.first_ns if not run.count else max(run.first_ns, run.step_ns(run.count))
            )
            batch.append(RunStarted(run))
        elif op[0] == "go_on":
            _, pick, ahead, count, by_count = op
            candidates = [
                r
                for r in runs
                if live(r)
                and r not in halted
                and runs[r].motion is not None
                and order[runs[r].motor][-1] == r
            ]
            if not candidates:
                continue
            old = runs[candidates[pick % len(candidates)]]
            assert old.motion is not None
            at = max(now + ahead, old.start_ns)
            kept, state = old.motion.cut(at)
            a = ramp.accel_per_ns2(accels[old.run_id])
            if count is None:
                motions = ramp.keep_rate(state, old.direction, old.interval_ns, a)
            else:
                motions = ramp.move(state, old.direction, count, old.interval_ns, a)
            if len(motions) != 1:
                continue  # too fast to rest on ``count``: it would reverse
            (motion,) = motions
            change = cut(old, at, by_count=by_count)
            assert change.count == kept
            batch.append(change)
            event(f"a motion planned again from a cut{' by count' if by_count else ''}")
            run_id = len(runs) + 1
            first = motion.time_of_step(1) if motion.count != 0 else at
            run = Run(
                run_id, old.motor, old.direction, first, old.interval_ns, motion.count, motion
            )
            runs[run_id] = run
            accels[run_id] = accels[old.run_id]
            goes_on[run_id] = old.run_id
            order[old.motor].append(run_id)
            tail[old.motor] = max(at, run.first_ns if not run.count else run.step_ns(run.count))
            batch.append(RunStarted(run))
        elif op[0] == "cut":
            _, pick, offset = op
            candidates = [r for r in runs if live(r)]
            if not candidates:
                continue
            run = runs[candidates[pick % len(candidates)]]
            batch.append(cut(run, now + offset))  # offset < 0: maybe a late cut
            # A run queued behind it on the motor starts after the cut, at the earliest.
            tail[run.motor] = max(tail[run.motor], now + max(offset, 0))
        elif op[0] == "halt_change":
            batch.append(Halt())
            halted.update(runs)
            for motor in MOTORS:
                tail[motor] = max(tail[motor], now)
        elif op[0] == "halt":
            halted.update(runs)
            note(rig.execute(batch, now))
            batch = []
            done = rig.timer.halt()
            rig.done += done
            note(done)
            assert rig.timer.next_wake_ns() is None
            for motor in MOTORS:
                tail[motor] = max(tail[motor], now)
        else:
            note(rig.execute(batch, now))
            batch = []
            if op[0] == "poll":
                note(rig.poll(now + op[1]))
            else:
                for _ in range(op[1] + 1):
                    wake = rig.timer.next_wake_ns()
                    if wake is None:
                        break
                    note(rig.poll(max(wake, rig.clock.now)))
    note(rig.execute(batch, rig.clock.now))
    # The endless runs are cut now; what is left then runs to its end, each
    # step at its wake-up.
    now = rig.clock.now
    endless = [r for r in runs if runs[r].count is None and live(r)]
    note(rig.execute([cut(runs[r], now) for r in endless], now))
    for _ in range(100_000):
        wake = rig.timer.next_wake_ns()
        if wake is None:
            break
        note(rig.poll(max(wake, rig.clock.now)))
    assert rig.timer.next_wake_ns() is None
    if spins:
        event("a step waited for")

    # Every run ended exactly once.
    assert ended == set(runs)
    steps = {d.run_id: d.steps for d in rig.done}
    assert len(steps) == len(rig.done)
    record_index = {id(s): i for i, s in enumerate(rig.robot.steps)}
    for motor in MOTORS:
        # Each motor made exactly the steps its runs report, run after run.
        made = [s for s in rig.robot.steps if s.motor is motor]
        assert len(made) == sum(steps[r] for r in order[motor])
        signed = sum(runs[r].direction * steps[r] for r in order[motor])
        assert rig.robot.positions[motor] == signed
        previous: StepRecord | None = None  # the motor's last step made so far
        for run_id in order[motor]:
            run = runs[run_id]
            mine, made = made[: steps[run_id]], made[steps[run_id] :]
            assert all(s.direction == run.direction for s in mine)
            moving = run.motion is not None and run.motion.v0 > 0
            if run_id in goes_on and mine and previous is not None and moving:
                # Going on with the motion (moving as it starts: from rest, the
                # plan has no spacing across the cut): its first step keeps at
                # least half the plan's spacing (from the plan's last step
                # before the cut, made or not, to it) from the last one made,
                # whether the cut run made fewer (shifted, cut at its instant)
                # or more (a late cut) than its cut kept, or none.
                before_id = goes_on[run_id]
                while cuts[before_id].count == 0 and before_id in goes_on:
                    before_id = goes_on[before_id]  # that cut kept none: the one before
                kept = cuts[before_id].count
                if kept:
                    gap = run.step_ns(1) - runs[before_id].step_ns(kept)
                    assert 2 * (mine[0].at_ns - previous.at_ns) >= gap, f"run {run_id}: a burst"
            if mine:
                previous = mine[-1]
            shift = 0  # how far behind its plan the run is, at each step
            for k, step in enumerate(mine, start=1):
                planned = run.step_ns(k)
                assert step.at_ns >= step.due_ns >= planned, "a step made early"
                assert step.due_ns - planned >= shift, "a shift undone"
                shift = step.due_ns - planned
                if k == len(mine):
                    break
                # No burst: never closer than half the plan's spacing to the next.
                spacing = run.step_ns(k + 1) - planned
                made_spacing = mine[k].at_ns - step.at_ns
                assert 2 * made_spacing >= spacing, f"run {run_id}: steps {k}, {k + 1} too close"
                if 2 * (step.at_ns - step.due_ns) > spacing:
                    event("a run shifted")
                    assert mine[k].due_ns == step.at_ns + spacing
                else:  # a little late, or on time: the plan holds
                    assert mine[k].due_ns == step.due_ns + spacing
            if run.count is not None:
                assert steps[run_id] <= run.count
            if run_id in cuts:
                change, before = cuts[run_id], made_at_cut[run_id]
                if before > change.count:  # a late cut ends the run at once, with what was made
                    event("a late cut")
                    assert steps[run_id] == before
                    continue
                assert steps[run_id] <= change.count  # a stop may end it sooner
                if change.by_count:
                    continue  # its steps, however late (the check above)
                # Once the cut arrived, nothing due after its instant was made.
                later = [s for s in mine if record_index[id(s)] >= steps_at_cut[run_id]]
                assert all(s.due_ns <= change.at_ns for s in later)
                if steps[run_id] < change.count and all(s.due_ns == s.at_ns for s in later):
                    event("a shifted run ended at its cut")
    assert rig.timer.next_wake_ns() is None


# -- homing runs: cut at the switch (RunStarted.to_switch) ---------------------


def switched_rig(position: int, side: int = -1, *, stuck: bool = False) -> Rig:
    from halfstep.config.sim import SimSwitch

    rig = Rig()
    rig.robot.switches[Motor.SHOULDER] = SimSwitch(position, side, stuck)
    return rig


def test_a_homing_run_ends_at_its_switch_with_the_count_at_the_edge() -> None:
    rig = switched_rig(-3)
    run = make_run(1, Motor.SHOULDER, -1, count=None)  # no end of its own
    rig.execute([RunStarted(run, to_switch=True)], 0)
    rig.run_to(20 * MS)
    assert rig.dues(Motor.SHOULDER) == [MS, 2 * MS, 3 * MS]
    assert rig.done == [RunDone(1, Motor.SHOULDER, -1, 3, at_switch=True)]
    assert rig.timer.next_wake_ns() is None


def test_an_ordinary_run_goes_past_the_switch() -> None:
    rig = switched_rig(-3)
    rig.start(make_run(1, Motor.SHOULDER, -1, count=5))
    rig.run_to(20 * MS)
    assert rig.done == [RunDone(1, Motor.SHOULDER, -1, 5)]


def test_a_homing_run_with_its_switch_pressed_makes_no_step() -> None:
    rig = switched_rig(0)  # pressed where the motor stands
    rig.execute([RunStarted(make_run(1, Motor.SHOULDER, -1, count=50), to_switch=True)], 0)
    rig.run_to(100 * MS)
    assert rig.made() == []
    assert rig.done == [RunDone(1, Motor.SHOULDER, -1, 0, at_switch=True)]


def test_a_homing_run_that_misses_its_switch_ends_with_its_count() -> None:
    rig = switched_rig(-30)
    rig.execute([RunStarted(make_run(1, Motor.SHOULDER, -1, count=5), to_switch=True)], 0)
    rig.run_to(100 * MS)
    assert rig.done == [RunDone(1, Motor.SHOULDER, -1, 5)]


def test_a_queued_homing_run_checks_its_switch_as_it_comes_up() -> None:
    # The back-off leaves the switch; the touch queued after it finds it again.
    rig = switched_rig(0)
    backoff = make_run(1, Motor.SHOULDER, 1, count=2)
    touch = make_run(2, Motor.SHOULDER, -1, first_ns=10 * MS, count=10)
    rig.execute([RunStarted(backoff), RunStarted(touch, to_switch=True)], 0)
    rig.run_to(100 * MS)
    assert rig.done == [
        RunDone(1, Motor.SHOULDER, 1, 2),
        RunDone(2, Motor.SHOULDER, -1, 2, at_switch=True),
    ]


def test_a_queued_homing_run_pressed_as_it_comes_up_makes_no_step() -> None:
    rig = switched_rig(0, stuck=True)
    backoff = make_run(1, Motor.SHOULDER, 1, count=2)
    touch = make_run(2, Motor.SHOULDER, -1, first_ns=10 * MS, count=10)
    rig.execute([RunStarted(backoff), RunStarted(touch, to_switch=True)], 0)
    rig.run_to(100 * MS)
    assert [d for _, d, _ in rig.made()] == [1, 1]
    assert rig.done[-1] == RunDone(2, Motor.SHOULDER, -1, 0, at_switch=True)


def test_a_wait_that_comes_back_early_writes_nothing_early() -> None:
    """An injected wait that returns before the instant: the step waited for
    is left to the usual path, made at its own due time."""
    rig = slow_rig(0, told_clock=True, spins=None)
    asked: list[int] = []
    rig.timer = StepTimer(
        rig.robot,
        work_clock_ns=rig.clock,
        clock_ns=rig.clock,
        spin_until=asked.append,  # returns at once: the clock has not moved
    )
    rig.timer.open()
    rig.start(
        make_run(1, Motor.BASE, count=1),
        make_run(2, Motor.SHOULDER, first_ns=MS + 5 * US, count=1),
    )
    rig.poll(MS)
    assert asked == [MS + 5 * US]
    assert [(s.motor, s.due_ns, s.at_ns) for s in rig.robot.steps] == [(Motor.BASE, MS, MS)]
    assert rig.timer.next_wake_ns() == MS + 5 * US
    rig.run_to(2 * MS)
    assert [(s.due_ns, s.at_ns) for s in rig.robot.steps] == [(MS, MS), (MS + 5 * US, MS + 5 * US)]
    assert rig.ends() == {1: 1, 2: 1}


def test_a_wait_spins_on_the_real_clock_only() -> None:
    """``spin_on`` (what the registry gives a timer built on the step
    process's clock) waits until the instant on ``time.monotonic_ns``; a
    virtual clock does not move while it is read, so it gets no wait."""
    spin = spin_on(time.monotonic_ns)
    assert spin is not None
    target = time.monotonic_ns() + 20 * US
    spin(target)
    assert time.monotonic_ns() >= target
    assert spin_on(VirtualClock()) is None
    assert spin_on(None) is None


def test_no_step_is_waited_for_past_the_first_step_of_a_run_queued_behind() -> None:
    """The base's slow run (1 ms) ends with its step at 1 ms; a fast run
    (10 us) queued behind it makes its first step 10 us later. The shoulder's
    step, due 20 us after the base's, is not waited for past that one: the
    queued run's first step is made on the dot, not 10 us late (which would
    shift the rest of that run)."""
    spins: list[int] = []
    rig = slow_rig(0, told_clock=True, spins=spins)
    slow = make_run(1, Motor.BASE, count=1)
    fast = make_run(2, Motor.BASE, first_ns=MS + 10 * US, interval_ns=10 * US, count=2)
    rig.start(slow, fast, make_run(3, Motor.SHOULDER, first_ns=MS + 20 * US, count=1))
    rig.run_to(2 * MS)
    assert [(s.motor, s.due_ns, s.at_ns) for s in rig.robot.steps] == [
        (Motor.BASE, MS, MS),
        (Motor.BASE, MS + 10 * US, MS + 10 * US),
        (Motor.BASE, MS + 20 * US, MS + 20 * US),
        (Motor.SHOULDER, MS + 20 * US, MS + 20 * US),
    ]
    assert rig.ends() == {1: 1, 2: 2, 3: 1}


class BrokenSwitchSim(SimRobot):
    """A recording sim whose base's switch cannot be read."""

    def switch_pressed(self, motor: Motor) -> bool:
        if motor is Motor.BASE:
            raise RobotError("switch line open")
        return super().switch_pressed(motor)


@pytest.mark.parametrize("after_ns", [0, 5 * US])
def test_every_step_written_is_counted_when_a_switch_read_raises_in_the_bookkeeping(
    after_ns: int,
) -> None:
    """The base's run ends with its step at 1 ms, and the homing run queued
    behind it reads its switch as it comes up, which raises; the shoulder's
    step, due at the same instant or just after (waited for), was written
    too: it is counted, and the halt that follows says so."""
    spins: list[int] = []
    rig = slow_rig(
        0, told_clock=True, robot=lambda clock: BrokenSwitchSim(clock, record=True), spins=spins
    )
    rig.execute(
        [
            RunStarted(make_run(1, Motor.BASE, count=1)),
            RunStarted(make_run(2, Motor.BASE, first_ns=2 * MS, count=3), to_switch=True),
            RunStarted(make_run(3, Motor.SHOULDER, first_ns=MS + after_ns, count=2)),
        ],
        0,
    )
    with pytest.raises(RobotError, match="switch line open"):
        rig.poll(MS)
    assert rig.made() == [(Motor.BASE, 1, MS), (Motor.SHOULDER, 1, MS + after_ns)]
    assert rig.timer.steps_made == 2
    assert sorted(rig.timer.halt(), key=lambda d: d.run_id) == [
        RunDone(1, Motor.BASE, 1, 1),
        RunDone(2, Motor.BASE, 1, 0),
        RunDone(3, Motor.SHOULDER, 1, 1),
    ]
