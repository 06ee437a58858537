"""The avr driver on the firmware in simavr (board.py): counts, refusals, faults, R!!."""

from __future__ import annotations

import random
from collections.abc import Iterator
from pathlib import Path

import pytest

from halfstep.engine.plan import Halt, Run, RunCut, RunDone, RunStarted
from halfstep.engine.ramp import accel_per_ns2, at_rest, keep_rate, move, slow_to_rest
from halfstep.protocol.model import MOTORS, Motor
from halfstep.robots import RobotError
from robots.contract import MS, VirtualClock

from .board import SteppedRobot, drive, stepped_robot
from .sim import Built


@pytest.fixture
def robot(fast: tuple[Built, int], tmp_path: Path) -> Iterator[tuple[SteppedRobot, VirtualClock]]:
    clock = VirtualClock()
    built, origin = fast
    with stepped_robot(built, tmp_path, clock, origin) as stepped:
        yield stepped, clock


def test_counts_equal_the_coil_steps_after_random_scripts(
    robot: tuple[SteppedRobot, VirtualClock],
) -> None:
    stepped, clock = robot
    rng = random.Random(24)
    run_id = 0
    expected: dict[int, int] = {}
    done: list[RunDone] = []
    for _ in range(3):
        start = clock.now + 20 * MS
        changes = []
        for motor in MOTORS:
            first = start + rng.randrange(0, 5 * MS)
            for _ in range(rng.randrange(1, 4)):
                run_id += 1
                interval = rng.randrange(300_000, 2 * MS)
                count = rng.randrange(1, 15)
                changes.append(
                    RunStarted(Run(run_id, motor, rng.choice((1, -1)), first, interval, count))
                )
                expected[run_id] = count
                first += interval * count + rng.randrange(200_000, MS)
        done += stepped.execute(changes, clock.now)
        done += drive(stepped, clock, clock.now + 200 * MS)
    assert {d.run_id: d.steps for d in done} == expected
    made = stepped.board.steps()
    for motor in MOTORS:
        mine = [d for m, d, _ in made if m is motor]
        reported = [d for d in done if d.motor is motor]
        assert len(mine) == sum(d.steps for d in reported)
        assert sum(mine) == sum(d.steps * d.direction for d in reported)


def test_a_run_faster_than_the_board_is_refused(robot: tuple[SteppedRobot, VirtualClock]) -> None:
    stepped, _ = robot
    with pytest.raises(RobotError, match="faster than the board's fastest"):
        stepped.execute([RunStarted(Run(1, Motor.BASE, 1, 5 * MS, 100_000, 10))], 0)


def test_a_cut_on_the_board_stops_the_motor_there(
    robot: tuple[SteppedRobot, VirtualClock],
) -> None:
    stepped, clock = robot
    run = Run(1, Motor.HAND, 1, 10 * MS, MS, None)
    done = stepped.execute([RunStarted(run)], 0)
    done += drive(stepped, clock, 15 * MS)
    done += stepped.execute([RunCut(1, Motor.HAND, 9, run.step_ns(9))], clock.now)
    done += drive(stepped, clock, 60 * MS)
    assert done == [RunDone(1, Motor.HAND, 1, 9)]
    assert len([s for s in stepped.board.steps() if s[0] is Motor.HAND]) == 9


def test_stop_all_counts_what_the_coils_made(robot: tuple[SteppedRobot, VirtualClock]) -> None:
    stepped, clock = robot
    runs = [
        Run(n + 1, motor, 1, 10 * MS, (500 + 100 * n) * 1000, None)
        for n, motor in enumerate(MOTORS)
    ]
    done = stepped.execute([RunStarted(r) for r in runs], 0)
    done += drive(stepped, clock, 30 * MS)
    done += stepped.execute([Halt()], clock.now)
    done += drive(stepped, clock, 80 * MS)
    made = stepped.board.steps()
    assert sorted(d.run_id for d in done) == [1, 2, 3, 4, 5, 6]
    for d in done:
        assert d.steps == len([s for s in made if s[0] is d.motor]) > 0


def test_a_halt_just_after_a_run_ends_counts_the_steps_made_after_it(
    robot: tuple[SteppedRobot, VirtualClock],
) -> None:
    # Run 1 ends at 6.8 ms and the board says so (motor_status); the halt
    # comes 0.15 ms later, before that answer is read, and reaches the board
    # after run 2's first step (7.0 ms). The motor_status is not the stop's
    # answer: its count is a step short; the stop's own (its tag) is exact.
    stepped, clock = robot
    first = Run(1, Motor.WRIST, 1, 5 * MS, 200_000, 10)
    second = Run(2, Motor.WRIST, -1, 7 * MS, 200_000, None)
    done = stepped.execute([RunStarted(first), RunStarted(second)], 0)
    done += drive(stepped, clock, 6 * MS)
    clock.now = 6 * MS + 950_000
    done += stepped.execute([Halt()], clock.now)
    done += drive(stepped, clock, 20 * MS)
    made = [d for m, d, _ in stepped.board.steps() if m is Motor.WRIST]
    assert made.count(1) == 10
    assert made.count(-1) >= 1  # run 2 did step before the stop came
    assert sorted((d.run_id, d.steps) for d in done) == [(1, 10), (2, made.count(-1))]


def test_a_silent_host_stops_the_motors_and_reinit_recovers(
    robot: tuple[SteppedRobot, VirtualClock],
) -> None:
    stepped, clock = robot
    stepped.execute([RunStarted(Run(1, Motor.ELBOW, -1, 10 * MS, MS, None))], 0)
    stepped.board.at(700 * MS)  # the host says nothing for 0.7 s
    clock.now = 700 * MS
    made = len(stepped.board.steps())
    # The board had the steps of queue_ms (250 ms) and no more: it stopped
    # when they ran out, before its dead man (500 ms) was due.
    assert made == 241  # steps 10 ms .. 250 ms
    with pytest.raises(RobotError, match="fell behind"):
        stepped.poll(clock.now)  # the steps it now sends are late: a fault
    done = stepped.halt()
    assert [(d.run_id, d.steps) for d in done] == [(1, made)]
    stepped.reinit()
    clock.now = stepped.board.board_ns()  # the board ran on while R!! waited
    run = Run(2, Motor.ELBOW, 1, clock.now + 20 * MS, MS, 3)
    done = stepped.execute([RunStarted(run)], clock.now)
    done += drive(stepped, clock, clock.now + 50 * MS)
    assert done == [RunDone(2, Motor.ELBOW, 1, 3)]
    # The board's counters started over at R!!: a run a halt ends is counted
    # from them (not from the host's count before the re-init).
    run = Run(3, Motor.ELBOW, -1, clock.now + 10 * MS, MS, None)
    done = stepped.execute([RunStarted(run)], clock.now)
    done += drive(stepped, clock, clock.now + 40 * MS)
    done += stepped.execute([Halt()], clock.now)
    done += drive(stepped, clock, clock.now + 20 * MS)
    after = len(stepped.board.steps()) - made - 3
    assert after > 20
    assert done == [RunDone(3, Motor.ELBOW, -1, after)]


# -- ramps -------------------------------------------------------------------------

EARLY_NS = 50_000  # the clock sync's midpoint error (test_contract.py)
LATE_NS = 200_000  # and the step interrupt's latency with six motors


def ramp(  # noqa: PLR0917
    run_id: int, motor: Motor, t0: int, count: int, interval_ns: int, accel: int
) -> Run:
    """A ramped run from rest at ``t0``, as the engine makes it (plan.Run with its motion)."""
    (motion,) = move(at_rest(t0), 1, count, interval_ns, accel_per_ns2(accel))
    return Run(run_id, motor, 1, motion.time_of_step(1), interval_ns, count, motion)


def check_ramp_steps(stepped: SteppedRobot, run: Run, count: int) -> None:
    """The motor's coil steps are the run's first ``count``, each at its exact time or
    up to max_error_us before it (seen through the clock sync: its error allowed)."""
    made = [t for m, d, t in stepped.board.steps() if m is run.motor]
    assert len(made) == count
    max_error = stepped.robot.settings.ramp_error_ns
    for k, t in enumerate(made, start=1):
        exact = run.step_ns(k)
        assert exact - max_error - EARLY_NS <= t <= exact + LATE_NS, f"step {k}: {t - exact} ns"


def test_a_ramped_run_is_made_step_by_step_from_a_few_commands(
    robot: tuple[SteppedRobot, VirtualClock],
) -> None:
    stepped, clock = robot
    run = ramp(1, Motor.BASE, stepped.lead_ns, 400, 500_000, 20_000)
    sent = stepped.robot.bytes_written
    done = stepped.execute([RunStarted(run)], 0)
    done += drive(stepped, clock, (run.last_ns or 0) + 20 * MS)
    assert done == [RunDone(1, Motor.BASE, 1, 400)]
    check_ramp_steps(stepped, run, 400)
    # A few dozen queue_runs (and the clock's get_clock), not one a step.
    assert stepped.robot.bytes_written - sent < 400 * 16 // 5


def test_six_ramps_at_once_are_each_on_time(robot: tuple[SteppedRobot, VirtualClock]) -> None:
    stepped, clock = robot
    runs = [
        ramp(n + 1, motor, stepped.lead_ns + n * MS, 300, 400_000 + 50_000 * n, 20_000 + 4_000 * n)
        for n, motor in enumerate(MOTORS)
    ]
    done = stepped.execute([RunStarted(r) for r in runs], 0)
    done += drive(stepped, clock, max(r.last_ns or 0 for r in runs) + 20 * MS)
    assert sorted((d.run_id, d.steps) for d in done) == [(r.run_id, 300) for r in runs]
    for run in runs:
        check_ramp_steps(stepped, run, 300)


def test_a_cut_mid_ramp_stops_the_motor_there(robot: tuple[SteppedRobot, VirtualClock]) -> None:
    stepped, clock = robot
    run = ramp(1, Motor.HAND, stepped.lead_ns, 400, 500_000, 20_000)
    done = stepped.execute([RunStarted(run)], 0)
    done += drive(stepped, clock, run.step_ns(20))  # speeding up
    keep = run.steps_until(clock.now + stepped.lead_ns)
    assert 20 < keep < 200
    done += stepped.execute([RunCut(1, Motor.HAND, keep, clock.now + stepped.lead_ns)], clock.now)
    done += drive(stepped, clock, clock.now + 100 * MS)
    assert done == [RunDone(1, Motor.HAND, 1, keep)]
    check_ramp_steps(stepped, run, keep)


def test_a_halt_mid_ramp_counts_what_the_coils_made(
    robot: tuple[SteppedRobot, VirtualClock],
) -> None:
    stepped, clock = robot
    run = ramp(1, Motor.WRIST, stepped.lead_ns, 400, 500_000, 20_000)
    done = stepped.execute([RunStarted(run)], 0)
    done += drive(stepped, clock, run.step_ns(50) + 123_456)
    done += stepped.execute([Halt()], clock.now)
    done += drive(stepped, clock, clock.now + 50 * MS)
    made = [s for s in stepped.board.steps() if s[0] is Motor.WRIST]
    assert done == [RunDone(1, Motor.WRIST, 1, len(made))]
    assert 50 <= len(made) < 400


def test_six_ramps_at_once_at_the_default_baud(
    default_baud: tuple[Built, int], tmp_path: Path
) -> None:
    # At 250000 baud six ramps starting together take the wire: ~45 runs a
    # ramp (queue_runs of 12 to 14 bytes), and the transport's window is
    # kept to what the wire carries in 1.5 ms, so no block is retransmitted
    # while it is still arriving (a 192-byte window was, and a run came late).
    clock = VirtualClock()
    built, origin = default_baud
    with stepped_robot(built, tmp_path, clock, origin, baud=250_000) as stepped:
        runs = [
            ramp(n + 1, motor, stepped.lead_ns + n * MS, 300, 500_000 + 50_000 * n, 3000 + 500 * n)
            for n, motor in enumerate(MOTORS)
        ]
        done = stepped.execute([RunStarted(r) for r in runs], 0)
        done += drive(stepped, clock, max(r.last_ns or 0 for r in runs) + 20 * MS)
        assert sorted((d.run_id, d.steps) for d in done) == [(r.run_id, 300) for r in runs]
        for run in runs:
            check_ramp_steps(stepped, run, 300)


def test_a_ramp_without_end_then_a_cancel_that_slows_it_to_rest(
    robot: tuple[SteppedRobot, VirtualClock],
) -> None:
    # U at A, then a cancel as the engine plans it: the run is cut a lead
    # ahead and a slow-down from the exact state then follows it.
    stepped, clock = robot
    accel = accel_per_ns2(20_000)
    (motion,) = keep_rate(at_rest(stepped.lead_ns), 1, 400_000, accel)
    first = Run(1, Motor.ELBOW, 1, motion.time_of_step(1), 400_000, None, motion)
    done = stepped.execute([RunStarted(first)], 0)
    done += drive(stepped, clock, 150 * MS)  # cruising at 2,500 half-steps/s
    at = clock.now + stepped.lead_ns
    keep, state = motion.cut(at)
    stop = slow_to_rest(state, accel)
    second = Run(2, Motor.ELBOW, 1, stop.time_of_step(1), 400_000, stop.count, stop)
    changes = [RunCut(1, Motor.ELBOW, keep, at), RunStarted(second)]
    done += stepped.execute(changes, clock.now)
    done += drive(stepped, clock, (second.last_ns or 0) + 30 * MS)
    assert sorted((d.run_id, d.steps) for d in done) == [(1, keep), (2, stop.count)]
    made = [t for m, _, t in stepped.board.steps() if m is Motor.ELBOW]
    exact = [first.step_ns(k) for k in range(1, keep + 1)]
    exact += [second.step_ns(k) for k in range(1, (stop.count or 0) + 1)]
    assert len(made) == len(exact)
    max_error = stepped.robot.settings.ramp_error_ns
    for k, (t, e) in enumerate(zip(made, exact, strict=True), start=1):
        assert e - max_error - EARLY_NS <= t <= e + LATE_NS, f"step {k}: {t - e} ns"
