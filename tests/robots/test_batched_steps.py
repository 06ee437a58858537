"""StepTimer with a driver that makes several motors' steps in one call (BatchDriver).

A recording ``SimRobot`` that also takes batches notes every call it gets:
``step`` for one motor, ``step_batch`` for the steps due at one wake-up,
and whether that batch is the very list it was told of ahead
(``prepare_batch``). In virtual time, so every call is exact; a batching
driver must make the same steps at the same instants as a plain one.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import pairwise
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.engine import ramp
from halfstep.engine.plan import Run, RunCut, RunDone, RunStarted
from halfstep.protocol.model import MOTORS, Motor
from halfstep.robots import RobotError, SimRobot
from halfstep.robots.base import BatchDriver
from halfstep.robots.steps import AHEAD_SLACK_NS, AHEAD_STEPS, StepTimer
from halfstep.robots.wakeups import MERGE_NS

from .contract import MS, US, VirtualClock, make_run
from .test_steps import Rig

Step = tuple[Motor, int, int]  # motor, direction, due_ns


class BatchSim(SimRobot):
    """A recording sim that takes batches too; ``calls`` notes each call:
    ``("step", steps, False)`` or ``("batch", steps, told ahead)``."""

    def __init__(self, clock: VirtualClock, fail_batch: int | None = None) -> None:
        super().__init__(clock, record=True)
        self.calls: list[tuple[str, tuple[Step, ...], bool]] = []
        self.told: Sequence[Step] | None = None
        self.fail_batch = fail_batch  # the n-th batch (1-based) raises
        self.refreshed: list[tuple[Motor, ...]] = []  # each refresh's motors

    def prepare_batch(self, steps: Sequence[tuple[Motor, int, int]]) -> None:
        self.told = steps

    def step(self, motor: Motor, direction: int, due_ns: int) -> None:
        self.told = None  # any other call forgets the hint (BatchDriver)
        self.calls.append(("step", ((motor, direction, due_ns),), False))
        super().step(motor, direction, due_ns)

    def step_batch(self, steps: Sequence[tuple[Motor, int, int]]) -> None:
        told, self.told = steps is self.told, None
        self.calls.append(("batch", tuple(steps), told))
        if self.fail_batch == sum(1 for kind, _, _ in self.calls if kind == "batch"):
            raise RobotError("coils open")
        for motor, direction, due_ns in steps:
            SimRobot.step(self, motor, direction, due_ns)

    def refresh(self, motors: Sequence[Motor]) -> None:
        self.refreshed.append(tuple(motors))  # forgets nothing told ahead

    def idle(self, motor: Motor) -> None:
        self.told = None
        super().idle(motor)


def batch_rig(fail_batch: int | None = None) -> tuple[Rig, BatchSim]:
    clock = VirtualClock()
    robot = BatchSim(clock, fail_batch)
    rig = Rig(robot)
    rig.clock = clock
    return rig, robot


def test_a_batch_sim_is_a_batch_driver() -> None:
    assert isinstance(BatchSim(VirtualClock()), BatchDriver)
    assert not isinstance(SimRobot(), BatchDriver)


def test_steps_due_at_one_instant_are_one_call_told_ahead() -> None:
    rig, robot = batch_rig()
    rig.start(
        make_run(1, Motor.BASE, count=4),
        make_run(2, Motor.SHOULDER, -1, first_ns=2 * MS, interval_ns=2 * MS, count=2),
        make_run(3, Motor.ELBOW, count=2),
    )
    rig.run_to(10 * MS)
    assert robot.calls == [
        ("batch", ((Motor.BASE, 1, MS), (Motor.ELBOW, 1, MS)), True),
        (
            "batch",
            ((Motor.BASE, 1, 2 * MS), (Motor.SHOULDER, -1, 2 * MS), (Motor.ELBOW, 1, 2 * MS)),
            True,
        ),
        ("step", ((Motor.BASE, 1, 3 * MS),), False),
        ("batch", ((Motor.BASE, 1, 4 * MS), (Motor.SHOULDER, -1, 4 * MS)), True),
    ]
    assert all(s.at_ns == s.due_ns for s in robot.steps)  # each at its exact instant
    assert rig.ends() == {1: 4, 2: 2, 3: 2}


def test_six_motors_ramping_from_rest_step_together_in_one_call() -> None:
    """Issue 21's case: six motors started together on the same ramp step at
    the very same instants until the slowest reaches its rate; each of those
    wake-ups is one call with all six, told ahead, at its exact instant."""
    rig, robot = batch_rig()
    a = ramp.accel_per_ns2(4_000)
    intervals = (1_000_000, 1_030_000, 1_070_000, 1_110_000, 1_130_000, 1_170_000)
    runs = []
    for motor, interval in zip(MOTORS, intervals, strict=True):
        (motion,) = ramp.move(ramp.at_rest(0), 1, 200, interval, a)
        runs.append(Run(motor + 1, motor, 1, motion.time_of_step(1), interval, 200, motion))
    rig.start(*runs)
    rig.run_to(10**10)
    shared = [k for k in range(1, 201) if len({r.step_ns(k) for r in runs}) == 1]
    assert len(shared) > 80  # the speed-up the six have in common
    batches_of_six = [(steps, told) for kind, steps, told in robot.calls if len(steps) == 6]
    assert batches_of_six == [
        (tuple((r.motor, 1, r.step_ns(k)) for r in runs), True) for k in shared
    ]
    for run in runs:
        made = [(s.due_ns, s.at_ns) for s in robot.steps if s.motor is run.motor]
        assert made == [(run.step_ns(k), run.step_ns(k)) for k in range(1, 201)]
    assert rig.ends() == {r.run_id: 200 for r in runs}


def test_a_late_wake_up_is_one_batch_and_each_run_keeps_the_no_burst_rule() -> None:
    rig, robot = batch_rig()
    rig.start(make_run(1, Motor.BASE, count=4), make_run(2, Motor.WRIST, -1, count=4))
    rig.poll(MS)
    rig.poll(2 * MS + 700 * US)  # step 2 of both, 0.7 ms late: more than half their spacing
    rig.run_to(10 * MS)
    assert [(kind, [s[2] for s in steps]) for kind, steps, _ in robot.calls] == [
        ("batch", [MS, MS]),
        ("batch", [2 * MS, 2 * MS]),
        # The rest of both runs follows 0.7 ms behind: no burst to catch up.
        ("batch", [3 * MS + 700 * US] * 2),
        ("batch", [4 * MS + 700 * US] * 2),
    ]
    assert [s.at_ns for s in robot.steps if s.motor is Motor.BASE] == [
        MS,
        2 * MS + 700 * US,
        3 * MS + 700 * US,
        4 * MS + 700 * US,
    ]
    assert rig.ends() == {1: 4, 2: 4}


def test_steps_of_several_instants_due_by_a_late_poll_are_one_call() -> None:
    rig, robot = batch_rig()
    rig.start(
        make_run(1, Motor.BASE, count=2),
        make_run(2, Motor.ELBOW, -1, first_ns=MS + 200 * US, count=2),
    )
    rig.poll(MS + 300 * US)  # both due, at two instants: one call, in time order
    rig.run_to(10 * MS)
    assert robot.calls == [
        ("batch", ((Motor.BASE, 1, MS), (Motor.ELBOW, -1, MS + 200 * US)), False),
        ("step", ((Motor.BASE, 1, 2 * MS),), False),
        ("step", ((Motor.ELBOW, -1, 2 * MS + 200 * US),), False),
    ]
    assert rig.ends() == {1: 2, 2: 2}


def test_a_homing_run_is_not_told_ahead_and_its_switch_is_read_when_due() -> None:
    from halfstep.config.sim import SimSwitch

    rig, robot = batch_rig()
    robot.switches[Motor.SHOULDER] = SimSwitch(-2, -1)  # pressed from -2 down
    rig.execute(
        [
            RunStarted(make_run(1, Motor.BASE, count=4)),
            RunStarted(make_run(2, Motor.SHOULDER, -1, count=10), to_switch=True),
        ],
        0,
    )
    rig.run_to(10 * MS)
    assert robot.calls == [
        ("batch", ((Motor.BASE, 1, MS), (Motor.SHOULDER, -1, MS)), False),
        ("batch", ((Motor.BASE, 1, 2 * MS), (Motor.SHOULDER, -1, 2 * MS)), False),
        ("step", ((Motor.BASE, 1, 3 * MS),), False),
        ("step", ((Motor.BASE, 1, 4 * MS),), False),
    ]
    assert rig.ends() == {1: 4, 2: 2}
    assert [d.at_switch for d in sorted(rig.done, key=lambda d: d.run_id)] == [False, True]


def test_a_plan_change_forgets_the_batch_told_ahead() -> None:
    rig, robot = batch_rig()
    base, elbow = make_run(1, Motor.BASE, count=3), make_run(2, Motor.ELBOW, count=3)
    rig.start(base, elbow)
    rig.run_to(MS)
    # Both are due at 2 ms; the elbow's run is cut after its first step, and
    # a third motor joins at 3 ms.
    rig.execute([RunCut(2, Motor.ELBOW, 1, MS + 500 * US)], MS + 100 * US)
    rig.run_to(2 * MS)
    rig.execute([RunStarted(make_run(3, Motor.HAND, first_ns=3 * MS, count=1))], 2 * MS)
    rig.run_to(10 * MS)
    assert robot.calls == [
        ("batch", ((Motor.BASE, 1, MS), (Motor.ELBOW, 1, MS)), True),
        ("step", ((Motor.BASE, 1, 2 * MS),), False),
        ("batch", ((Motor.BASE, 1, 3 * MS), (Motor.HAND, 1, 3 * MS)), True),
    ]
    assert rig.ends() == {1: 3, 2: 1, 3: 1}


class SlowBatchSim(BatchSim):
    """A batch sim whose every call takes 20 us on the virtual clock."""

    def step_batch(self, steps: Sequence[tuple[Motor, int, int]]) -> None:
        super().step_batch(steps)
        assert isinstance(self._clock_ns, VirtualClock)
        self._clock_ns.now += 20 * US


def test_a_step_due_while_a_batch_told_ahead_is_written_follows_in_the_same_poll() -> None:
    clock = VirtualClock()
    robot = SlowBatchSim(clock)
    rig = Rig(robot)
    rig.clock = clock
    rig.timer = type(rig.timer)(robot, work_clock_ns=clock, clock_ns=clock)
    rig.timer.open()
    rig.start(
        make_run(1, Motor.BASE, count=1),
        make_run(2, Motor.SHOULDER, -1, count=1),
        make_run(3, Motor.PLIER, first_ns=MS + 10 * US, count=1),
    )
    rig.poll(MS)
    assert robot.calls == [
        ("batch", ((Motor.BASE, 1, MS), (Motor.SHOULDER, -1, MS)), True),
        ("step", ((Motor.PLIER, 1, MS + 10 * US),), False),
    ]
    assert [s.at_ns for s in robot.steps] == [MS, MS, MS + 20 * US]
    assert rig.ends() == {1: 1, 2: 1, 3: 1}


def test_a_failing_batch_leaves_each_of_its_runs_one_step_unsure() -> None:
    rig, _ = batch_rig(fail_batch=2)
    rig.start(make_run(1, Motor.BASE, count=None), make_run(2, Motor.SHOULDER, -1, count=None))
    with pytest.raises(RobotError, match="coils open"):
        rig.run_to(5 * MS)
    assert rig.made() == [(Motor.BASE, 1, MS), (Motor.SHOULDER, -1, MS)]
    # The batch's write raised: which of its steps were made, nobody knows.
    assert sorted(rig.timer.halt(), key=lambda d: d.run_id) == [
        RunDone(1, Motor.BASE, 1, 1, error_bound=1),
        RunDone(2, Motor.SHOULDER, -1, 1, error_bound=1),
    ]


def test_a_batch_too_far_behind_faults_before_its_write() -> None:
    rig, robot = batch_rig()
    rig.timer = type(rig.timer)(robot, work_clock_ns=rig.clock, behind_limit_ns=10 * MS)
    rig.timer.open()
    rig.start(make_run(1, Motor.BASE, count=None), make_run(2, Motor.ELBOW, count=None))
    with pytest.raises(RobotError, match="fell 10 ms behind"):
        rig.poll(11 * MS + 1)
    assert robot.calls == []
    assert sorted(rig.timer.halt(), key=lambda d: d.run_id) == [
        RunDone(1, Motor.BASE, 1, 0),
        RunDone(2, Motor.ELBOW, 1, 0),
    ]


# Runs for the property: up to six motors, each one run (constant, or ramped
# from rest), rates that meet often, and polls that come late by chance.
_RUN = st.tuples(
    st.integers(1, 3),  # interval in ms
    st.integers(0, 3),  # first step, ms after the interval
    st.integers(1, 12),  # count
    st.sampled_from((1, -1)),
    st.sampled_from((None, 20_000, 80_000)),  # accel: None is a constant rate
)


def _runs(
    specs: list[tuple[int, int, int, int, int | None]], shifts_ns: Sequence[int] = ()
) -> list[Run]:
    """The runs of ``specs``, each motor's moved later by its shift if given."""
    runs = []
    for i, (interval, first, count, direction, accel) in enumerate(specs):
        motor = MOTORS[i]
        shift = shifts_ns[i] if i < len(shifts_ns) else 0
        if accel is None:
            first_ns = (interval + first) * MS + shift
            runs.append(Run(i + 1, motor, direction, first_ns, interval * MS, count))
        else:
            state = ramp.at_rest(first * MS + shift)
            (motion,) = ramp.move(state, direction, count, interval * MS, ramp.accel_per_ns2(accel))
            runs.append(
                Run(i + 1, motor, direction, motion.time_of_step(1), interval * MS, count, motion)
            )
    return runs


def _drive(rig: Rig, runs: list[Run], delays: list[int]) -> list[tuple[Motor, int, int, int]]:
    rig.start(*runs)
    n = 0
    while (wake := rig.timer.next_wake_ns()) is not None:
        rig.poll(wake + delays[n % len(delays)])
        n += 1
    return [(s.motor, s.direction, s.due_ns, s.at_ns) for s in rig.robot.steps]


@settings(max_examples=60, deadline=None)
@given(
    st.lists(_RUN, min_size=1, max_size=6),
    st.lists(st.sampled_from((0, 0, 0, 1, 300 * US, 2 * MS)), min_size=1, max_size=8),
)
def test_a_batching_driver_makes_the_steps_a_plain_one_makes(
    specs: list[tuple[int, int, int, int, int | None]], delays: list[int]
) -> None:
    plain = Rig()
    batching, robot = batch_rig()
    expected = _drive(plain, _runs(specs), delays)
    # The same steps, due and made at the same instants, in the same order.
    assert _drive(batching, _runs(specs), delays) == expected
    assert batching.ends() == plain.ends()
    # Each call had each motor once at most, every step of it due by then.
    for _, steps, _ in robot.calls:
        assert len({m for m, _, _ in steps}) == len(steps)
    assert len(robot.steps) == sum(count for _, _, count, _, _ in specs)


class _Timed:
    """A ramped motion that notes when each step's instant is asked for."""

    def __init__(self, motion: ramp.RampRun, clock: VirtualClock, log: list[tuple[str, int, int]]):
        self._motion = motion
        self._clock = clock
        self._log = log

    def time_of_step(self, k: int) -> int:
        self._log.append(("instant", k, self._clock.now))
        return self._motion.time_of_step(k)

    def __getattr__(self, name: str) -> object:
        return getattr(self._motion, name)


class _LoggingSim(SimRobot):
    def __init__(self, clock: VirtualClock, log: list[tuple[str, int, int]]) -> None:
        super().__init__(clock, record=True)
        self._log = log

    def step(self, motor: Motor, direction: int, due_ns: int) -> None:
        self._log.append(("step", motor.value, due_ns))
        super().step(motor, direction, due_ns)


def test_a_ramped_runs_instants_are_computed_ahead_each_once_never_before_a_due_write() -> None:
    """A ramped step's instant costs a square root: the timer computes the
    next ones after its writes while no step is due soon, so at a wake-up the
    step is written before any instant is computed, and each once."""
    clock = VirtualClock()
    log: list[tuple[str, int, int]] = []
    rig = Rig(_LoggingSim(clock, log))
    rig.clock = clock
    (motion,) = ramp.move(ramp.at_rest(0), 1, 60, MS, ramp.accel_per_ns2(20_000))
    timed: Any = _Timed(motion, clock, log)
    rig.start(Run(1, Motor.BASE, 1, motion.time_of_step(1), MS, 60, timed))
    rig.run_to(10**10)
    assert [s.at_ns for s in rig.robot.steps] == [motion.time_of_step(k) for k in range(1, 61)]
    assert sorted(k for kind, k, _ in log if kind == "instant") == list(range(1, 61))
    # At each wake-up (a step's instant), its write comes first.
    for t in [s.due_ns for s in rig.robot.steps]:
        at_t = [kind for kind, _, when in log if when == t]
        assert at_t[0] == "step", at_t
    # And ahead: once step k is made, the instants of the next AHEAD_STEPS are known.
    asked = {k: when for kind, k, when in log if kind == "instant"}
    for k, made in enumerate(rig.robot.steps, start=1):
        for j in range(k + 1, min(k + AHEAD_STEPS, 60) + 1):
            assert asked[j] <= made.at_ns, (k, j)


def test_no_instant_is_computed_when_another_step_is_due_soon() -> None:
    """Beside a constant-rate motor stepping every 0.2 ms, the ramped run's
    instants are computed only where the next step due is AHEAD_SLACK_NS
    away or more: a square root never delays the other motor's step."""
    clock = VirtualClock()
    log: list[tuple[str, int, int]] = []
    rig = Rig(_LoggingSim(clock, log))
    rig.clock = clock
    (motion,) = ramp.move(ramp.at_rest(0), 1, 80, MS, ramp.accel_per_ns2(20_000))
    timed: Any = _Timed(motion, clock, log)
    ramped = Run(1, Motor.BASE, 1, motion.time_of_step(1), MS, 80, timed)
    rig.start(ramped, make_run(2, Motor.PLIER, first_ns=200 * US, interval_ns=200 * US, count=600))
    rig.run_to(10**10)
    made = sorted(s.at_ns for s in rig.robot.steps)
    assert [s.at_ns for s in rig.robot.steps if s.motor is Motor.BASE] == [
        motion.time_of_step(k) for k in range(1, 81)
    ]
    for _, k, when in (entry for entry in log if entry[0] == "instant"):
        following = next(t for t in made if t > when)
        assert following - when >= AHEAD_SLACK_NS, (k, when, following)


def waiting_batch_rig() -> tuple[Rig, BatchSim, list[int]]:
    """A batching rig whose timer is told its clock and may wait on it (as
    the step process's): each wait's instant noted, the clock moved on to it."""
    clock = VirtualClock()
    robot = BatchSim(clock)
    spins: list[int] = []

    def spin_until(t_ns: int) -> None:
        spins.append(t_ns)
        clock.now = max(clock.now, t_ns)

    rig = Rig(robot)
    rig.clock = clock
    rig.timer = StepTimer(robot, work_clock_ns=clock, clock_ns=clock, spin_until=spin_until)
    rig.timer.open()
    return rig, robot, spins


def test_steps_due_within_merge_ns_of_a_wake_up_are_in_its_write_at_the_last_instant() -> None:
    """The shoulder's step is due 2 us after the base's, the elbow's 3 us
    after: one write at the elbow's instant, the base's 3 us late, none
    early; the timer wakes at that instant, not before."""
    rig, robot, spins = waiting_batch_rig()
    rig.start(
        make_run(1, Motor.BASE, count=1),
        make_run(2, Motor.SHOULDER, -1, first_ns=MS + 2 * US, count=1),
        make_run(3, Motor.ELBOW, first_ns=MS + MERGE_NS, count=1),
    )
    assert rig.timer.next_wake_ns() == MS + MERGE_NS
    rig.poll(MS + MERGE_NS)
    written = (
        (Motor.BASE, 1, MS),
        (Motor.SHOULDER, -1, MS + 2 * US),
        (Motor.ELBOW, 1, MS + 3 * US),
    )
    assert robot.calls == [("batch", written, True)]
    assert [(s.due_ns, s.at_ns) for s in robot.steps] == [
        (MS, MS + 3 * US),
        (MS + 2 * US, MS + 3 * US),
        (MS + 3 * US, MS + 3 * US),
    ]
    assert spins == []
    assert rig.timer.next_wake_ns() is None
    assert rig.ends() == {1: 1, 2: 1, 3: 1}


def test_a_step_past_merge_ns_is_waited_for_and_written_on_its_own() -> None:
    """Due ``MERGE_NS`` + 1 after the base's: the base's step is written on
    the dot, the shoulder's waited for and written at its instant."""
    rig, robot, spins = waiting_batch_rig()
    rig.start(
        make_run(1, Motor.BASE, count=1),
        make_run(2, Motor.SHOULDER, first_ns=MS + MERGE_NS + 1, count=1),
    )
    assert rig.timer.next_wake_ns() == MS
    rig.poll(MS)
    assert [(s.motor, s.due_ns, s.at_ns) for s in robot.steps] == [
        (Motor.BASE, MS, MS),
        (Motor.SHOULDER, MS + MERGE_NS + 1, MS + MERGE_NS + 1),
    ]
    assert [kind for kind, _, _ in robot.calls] == ["step", "step"]
    assert spins == [MS + MERGE_NS + 1]


def test_merge_ns_counts_from_the_first_step_not_from_the_one_before() -> None:
    """Steps 2, 4 and 6 us apart in a chain: the first two go in one write,
    at 2 us; the 4 us one is past ``MERGE_NS`` from the first, waited for."""
    rig, robot, spins = waiting_batch_rig()
    rig.start(
        make_run(1, Motor.BASE, count=1),
        make_run(2, Motor.SHOULDER, first_ns=MS + 2 * US, count=1),
        make_run(3, Motor.ELBOW, first_ns=MS + 4 * US, count=1),
    )
    rig.poll(rig.timer.next_wake_ns() or 0)
    assert [(kind, [s[2] for s in steps]) for kind, steps, _ in robot.calls] == [
        ("batch", [MS, MS + 2 * US]),
        ("step", [MS + 4 * US]),
    ]
    assert [s.at_ns for s in robot.steps] == [MS + 2 * US, MS + 2 * US, MS + 4 * US]
    assert spins == [MS + 4 * US]


@pytest.mark.parametrize("waits", [False, True])
def test_no_merge_past_a_motors_own_next_step_nor_without_a_clock_to_wait_on(
    waits: bool,
) -> None:
    """The base steps every microsecond, the shoulder once, 1.5 us after the
    base's first: not in the base's first write (the base's second is due
    before it: each motor once a write), but in its second, at 1.5 us.
    Without waits nothing is merged: every step on the dot."""
    if waits:
        rig, robot, _ = waiting_batch_rig()
    else:
        rig, robot = batch_rig()
    rig.start(
        make_run(1, Motor.BASE, interval_ns=US, count=3),
        make_run(2, Motor.SHOULDER, first_ns=MS + 1_500, count=1),
    )
    rig.run_to(2 * MS)
    merged = MS + 1_500 if waits else MS + US
    assert [(s.motor, s.due_ns, s.at_ns) for s in robot.steps] == [
        (Motor.BASE, MS, MS),
        (Motor.BASE, MS + US, merged),
        (Motor.SHOULDER, MS + 1_500, MS + 1_500),
        (Motor.BASE, MS + 2 * US, MS + 2 * US),
    ]
    assert rig.ends() == {1: 3, 2: 1}


@settings(max_examples=80, deadline=None)
@given(
    st.lists(_RUN, min_size=2, max_size=6),
    st.lists(st.sampled_from((0, 1, 2, 3, 4, 7, 40)), min_size=6, max_size=6),
)
def test_merged_writes_make_every_step_none_early_and_at_most_merge_ns_late(
    specs: list[tuple[int, int, int, int, int | None]], shifts_us: list[int]
) -> None:
    """Motors whose steps fall a few microseconds apart, polled at each
    wake-up: with waits the batching driver makes each motor's steps due at
    the instants a plain driver makes them, none early, none more than
    ``MERGE_NS`` late, each motor once a write."""
    shifts = [us * US for us in shifts_us]
    plain = Rig()
    expected = _drive(plain, _runs(specs, shifts), [0])
    rig, robot, _ = waiting_batch_rig()
    made = _drive(rig, _runs(specs, shifts), [0])
    for motor in MOTORS:
        dues = [due for m, _, due, _ in expected if m is motor]
        assert [due for m, _, due, _ in made if m is motor] == dues
    assert all(due <= at <= due + MERGE_NS for _, _, due, at in made)
    assert rig.ends() == plain.ends()
    for _, steps, _ in robot.calls:
        assert len({m for m, _, _ in steps}) == len(steps)
        assert steps[-1][2] - steps[0][2] <= MERGE_NS


def test_warm_refreshes_the_next_wake_ups_motors_and_writes_no_step() -> None:
    """``warm`` before the wake-up: a poll with nothing due, then the
    batcher's ``refresh`` of the motors of the wake-up chosen ahead (no step
    made); the batch told ahead is still the one written at the wake-up."""
    rig, robot = batch_rig()
    rig.start(
        make_run(1, Motor.BASE, count=1),
        make_run(2, Motor.ELBOW, first_ns=MS, count=1),
        make_run(3, Motor.HAND, first_ns=2 * MS, count=1),
    )
    rig.clock.now = MS - 60 * US
    assert rig.timer.warm(rig.clock.now) == []
    assert robot.refreshed == [(Motor.BASE, Motor.ELBOW)]
    assert list(robot.steps) == []
    rig.poll(MS)
    assert robot.calls == [("batch", ((Motor.BASE, 1, MS), (Motor.ELBOW, 1, MS)), True)]
    rig.clock.now = 2 * MS - 60 * US
    rig.timer.warm(rig.clock.now)
    assert robot.refreshed[1:] == [(Motor.HAND,)]
    rig.run_to(3 * MS)
    rig.clock.now = 3 * MS
    rig.timer.warm(rig.clock.now)  # nothing left to wake for: nothing refreshed
    assert robot.refreshed[2:] == []
    assert rig.ends() == {1: 1, 2: 1, 3: 1}


def test_warm_is_a_poll_for_a_driver_that_does_not_batch() -> None:
    """A plain driver has nothing to refresh: ``warm`` makes what is due, as
    ``poll`` does."""
    rig = Rig()
    rig.start(make_run(1, Motor.BASE, count=2))
    rig.clock.now = MS
    assert rig.timer.warm(MS) == []
    assert rig.made() == [(Motor.BASE, 1, MS)]


class FailingRefresh(BatchSim):
    """A batching sim whose ``refresh`` fails (a line that broke)."""

    def refresh(self, motors: Sequence[Motor]) -> None:
        raise RobotError("coils open")


def test_a_refresh_that_fails_after_a_run_ended_in_its_poll_loses_no_run_done() -> None:
    """``warm`` late enough that its poll makes the base's last step (its run
    is over), then the refresh of the elbow's wake-up fails: the ``halt``
    that follows reports the base's run too, each run exactly once."""
    clock = VirtualClock()
    rig = Rig(FailingRefresh(clock))
    rig.clock = clock
    rig.start(make_run(1, Motor.BASE, count=1), make_run(2, Motor.ELBOW, first_ns=2 * MS))
    clock.now = MS
    with pytest.raises(RobotError, match="coils open"):
        rig.timer.warm(MS)
    rig.done += rig.timer.halt()
    assert rig.ends() == {1: 1, 2: 0}


@settings(max_examples=100, deadline=None)
@given(
    st.lists(_RUN, min_size=2, max_size=6),
    st.lists(st.sampled_from((0, 1, 2, 3, 4, 7)), min_size=6, max_size=6),
    st.lists(st.sampled_from((0, -1_000, -2_000, -3_000, 1, 2_000, 300 * US)), min_size=1),
    st.lists(st.tuples(st.integers(0, 20 * MS), st.integers(0, 5), st.integers(0, 12)), max_size=3),
)
def test_merged_wake_ups_polled_early_or_late_and_cut_keep_every_rule(
    specs: list[tuple[int, int, int, int, int | None]],
    shifts_us: list[int],
    offsets: list[int],
    cuts: list[tuple[int, int, int]],
) -> None:
    """Polls that come before a merged wake-up's instant (between its first
    step's due and its write), on it or late, and cuts at any time: no step
    early, each motor once a write, no two steps of a run closer than half
    their spacing, each run ended once with the steps it made."""
    rig, robot, _ = waiting_batch_rig()
    runs = _runs(specs, [us * US for us in shifts_us])
    rig.start(*runs)
    pending_cuts = sorted(cuts)
    n = 0
    while (wake := rig.timer.next_wake_ns()) is not None:
        offset = offsets[n % len(offsets)]
        if offset < 0 and n % 2:
            offset = 0  # a poll before the wake-up, then one on it: it moves on
        t = max(rig.clock.now, wake + offset)
        while pending_cuts and pending_cuts[0][0] <= t:
            at, which, count = pending_cuts.pop(0)
            run = runs[which % len(runs)]
            count = min(count, run.count or 0)
            cut_at = run.step_ns(count) if count else run.start_ns
            rig.execute([RunCut(run.run_id, run.motor, count, cut_at)], max(rig.clock.now, at))
        rig.poll(t)
        n += 1
    assert all(s.due_ns <= s.at_ns for s in robot.steps)
    for _, steps, _ in robot.calls:
        assert len({m for m, _, _ in steps}) == len(steps)
    ends = rig.ends()
    assert set(ends) == {run.run_id for run in runs}
    for run in runs:
        made = [s for s in robot.steps if s.motor is run.motor]
        assert len(made) == ends[run.run_id]
        assert [s.due_ns for s in made] == sorted(s.due_ns for s in made)
        for k, (a, b) in enumerate(pairwise(made), start=1):
            assert 2 * (b.at_ns - a.at_ns) >= run.step_ns(k + 1) - run.step_ns(k)
