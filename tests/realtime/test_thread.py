"""StepThread in real time, on the OS clock (noisy 2-core VM: loose bounds only).

What is asserted is exact where the clock does not matter (which steps, their
due times, their order, the counters) and generous where it does (deadlines of
seconds). Lateness is measured in bench/, not here.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import pytest

from halfstep.config import TimingSettings
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.model import MOTORS, Motor
from halfstep.protocol.replies import OK, Counters, Error, Reply
from halfstep.realtime import StepDispatcher, StepThread, TimingMode
from halfstep.realtime.thread import TimingError
from halfstep.robots import SimRobot, StepRecord

MS = 1_000_000
DEADLINE_S = 15.0  # for things that take well under a second on an idle machine


@dataclass
class Running:
    steps: StepThread
    robot: SimRobot
    thread: threading.Thread

    def submit(self, line: str) -> Reply:
        return self.steps.submit(line)

    def counters(self) -> tuple[int, ...]:
        reply = self.steps.submit("I!!")
        assert isinstance(reply, Counters)
        return reply.values

    def snapshot(self) -> tuple[tuple[int, ...], list[int], list[StepRecord], bool]:
        """Counters, robot positions, its steps and whether the engine is idle, at once."""

        def look(
            d: StepDispatcher, now: int
        ) -> tuple[tuple[int, ...], list[int], list[StepRecord], bool]:
            return (
                d.engine.counters(),
                list(self.robot.positions),
                list(self.robot.steps),
                d.engine.idle,
            )

        return self.steps.call(look)

    def wait_counters(self, wanted: tuple[int, ...]) -> None:
        wait_for(lambda: self.counters() == wanted, f"counters {wanted}")

    def wait_idle(self) -> None:
        wait_for(lambda: self.steps.call(lambda d, now: d.engine.idle), "an idle arm")


def wait_for(predicate: Callable[[], bool], what: str, timeout_s: float = DEADLINE_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"waited {timeout_s} s for {what}")
        time.sleep(0.005)


StartFn = Callable[..., Running]


@pytest.fixture
def start() -> Iterator[StartFn]:
    """Start a step thread; every one started is stopped at the end."""
    switch_interval = sys.getswitchinterval()  # start() changes it process-wide
    started: list[Running] = []

    def start(robot: SimRobot | None = None, realtime: str = "auto") -> Running:
        robot = robot if robot is not None else SimRobot(time.monotonic_ns, record=True)
        robot.open()
        steps = StepThread(DEFAULT_ARM, robot, TimingSettings(realtime=realtime))
        before = set(threading.enumerate())
        steps.start()
        (thread,) = [t for t in threading.enumerate() if t not in before]
        running = Running(steps, robot, thread)
        started.append(running)
        return running

    yield start
    for running in started:
        running.steps.stop("test over")
        running.robot.close()
        assert not running.thread.is_alive()
    sys.setswitchinterval(switch_interval)


def dues(records: list[StepRecord], motor: Motor) -> list[int]:
    return [r.due_ns for r in records if r.motor is motor]


def test_six_motors_every_step_exactly_once_at_its_due_time(start: StartFn) -> None:
    arm = start()
    line = "C!W!" + "|".join(f"{m},{'R' if m % 2 == 0 else 'L'},H,200,1" for m in range(6))
    t_before = time.monotonic_ns()
    assert arm.submit(line) == OK
    t_after = time.monotonic_ns()
    wanted = tuple(200 if m % 2 == 0 else -200 for m in range(6))
    arm.wait_counters(wanted)
    arm.wait_idle()
    counters, positions, records, idle = arm.snapshot()
    assert idle
    assert counters == wanted
    assert positions == list(wanted)
    assert len(records) == 6 * 200, "no step lost, none extra"
    for motor in MOTORS:
        motor_dues = dues(records, motor)
        first = motor_dues[0]
        # The run started when the command was applied: between the two reads.
        assert t_before + MS <= first <= t_after + MS
        assert motor_dues == [first + k * MS for k in range(200)]
        assert {r.direction for r in records if r.motor is motor} == {1 if motor % 2 == 0 else -1}
    assert all(r.at_ns >= r.due_ns for r in records), "a step went out before it was due"
    assert arm.robot.idles.count(Motor.BASE) == 1


def test_periods_differ_per_motor(start: StartFn) -> None:
    arm = start()
    line = "C!W!" + "|".join(f"{m},R,H,40,{1 + m / 4}" for m in range(6))
    assert arm.submit(line) == OK
    arm.wait_counters((40,) * 6)
    arm.wait_idle()
    _, positions, records, _ = arm.snapshot()
    assert positions == [40] * 6
    for motor in MOTORS:
        motor_dues = dues(records, motor)
        interval = MS + motor * MS // 4
        assert motor_dues == [motor_dues[0] + k * interval for k in range(40)]


def test_cancel_mid_run_no_step_due_after_the_cancel_instant(start: StartFn) -> None:
    arm = start()
    assert arm.submit("C!W!0,R,U,0,1|1,L,H,100000,1") == OK
    wait_for(lambda: arm.counters()[0] >= 30, "30 steps")

    def cancel(d: StepDispatcher, now: int) -> tuple[Reply, int]:
        return d.command("C!W!A,N,S,0,1", now), now

    reply, t_cancel = arm.steps.call(cancel)
    assert reply == OK
    time.sleep(0.05)  # a few intervals: anything still planned would show
    counters, positions, records, idle = arm.snapshot()
    assert idle
    assert positions == list(counters)
    for motor in (Motor.BASE, Motor.SHOULDER):
        motor_dues = dues(records, motor)
        assert motor_dues[-1] <= t_cancel, "a step due after the cancel"
        assert motor_dues[-1] > t_cancel - MS, "a step due before the cancel was lost"
        assert motor_dues == [motor_dues[0] + k * MS for k in range(len(motor_dues))]


def test_merge_replace_from_another_thread(start: StartFn) -> None:
    arm = start()
    assert arm.submit("C!W!2,R,U,0,1") == OK
    wait_for(lambda: arm.counters()[2] >= 20, "20 steps")
    assert arm.submit("M!D!2,L,H,5,1") == OK
    t_after = time.monotonic_ns()
    arm.wait_idle()
    counters, positions, records, _ = arm.snapshot()
    assert positions == list(counters)
    right = [r.due_ns for r in records if r.direction == 1]
    left = [r.due_ns for r in records if r.direction == -1]
    assert right[-1] <= t_after
    assert len(left) == 5
    assert left[0] > right[-1]
    assert counters[2] == len(right) - 5


class BuggyRobot(SimRobot):
    """Raises a plain exception (a bug, not a RobotError) on one step."""

    def __init__(self, fail_at: int) -> None:
        super().__init__(time.monotonic_ns, record=True)
        self.fail_at = fail_at
        self.calls = 0

    def step(self, motor: Motor, direction: int, due_ns: int) -> None:
        self.calls += 1
        if self.calls == self.fail_at:
            raise ValueError("a bug in the driver")
        super().step(motor, direction, due_ns)


def test_a_bug_in_step_stops_the_motors_and_the_thread_keeps_serving(
    start: StartFn, caplog: pytest.LogCaptureFixture
) -> None:
    robot = BuggyRobot(fail_at=5)
    with caplog.at_level(logging.WARNING):
        arm = start(robot)
        assert arm.submit("C!W!0,R,U,0,1|1,R,U,0,1") == OK
        wait_for(lambda: robot.stops >= 1, "robot.stop after the bug")
        arm.wait_idle()
    assert robot.steps_made == 4
    assert any(
        r.levelno == logging.CRITICAL and "internal error" in r.getMessage() for r in caplog.records
    )
    assert any(r.exc_info and isinstance(r.exc_info[1], ValueError) for r in caplog.records)
    time.sleep(0.02)
    assert robot.steps_made == 4, "nothing moves after the bug"
    assert arm.thread.is_alive()
    # Still serving: no fault is left behind, a new move runs.
    before = arm.counters()
    assert arm.submit("C!W!3,L,H,3,1") == OK
    arm.wait_counters((*before[:3], -3, *before[4:]))
    assert robot.positions[3] == -3


class BuggyReinitRobot(SimRobot):
    def reinit(self) -> None:
        raise KeyError("not a RobotError")


def test_a_bug_in_a_command_replies_err_and_stops_the_motors(start: StartFn) -> None:
    robot = BuggyReinitRobot(time.monotonic_ns, record=True)
    arm = start(robot)
    assert arm.submit("C!W!0,R,U,0,1") == OK
    reply = arm.submit("R!!")
    assert isinstance(reply, Error)
    assert "internal error (KeyError)" in reply.message
    assert robot.stops >= 1
    arm.wait_idle()
    assert isinstance(arm.submit("I!!"), Counters)
    assert arm.thread.is_alive()


def test_stop_halts_and_joins(start: StartFn, caplog: pytest.LogCaptureFixture) -> None:
    arm = start()
    assert arm.submit("C!W!A,R,U,0,1") == OK
    wait_for(lambda: arm.counters()[0] >= 10, "10 steps")
    with caplog.at_level(logging.WARNING):
        arm.steps.stop("test stop")
    assert not arm.thread.is_alive()
    assert arm.robot.stops == 1
    assert "all motors stopped: test stop" in caplog.text
    made = arm.robot.steps_made
    time.sleep(0.02)
    assert arm.robot.steps_made == made
    # The engine agrees with the robot: no step counted that was never made.
    assert list(arm.steps.dispatcher.engine.counters()) == arm.robot.positions
    assert arm.steps.dispatcher.engine.idle
    arm.steps.stop("again")  # safe twice
    assert arm.robot.stops == 1
    # A line arriving while the server closes is refused, not acknowledged.
    assert arm.steps.submit("C!W!0,R,H,10,1") == Error(
        "the backend is shutting down; nothing was done"
    )
    assert arm.robot.steps_made == made


def test_idle_thread_answers_and_stops_promptly(start: StartFn) -> None:
    arm = start()
    assert arm.counters() == (0,) * 6
    t0 = time.monotonic()
    arm.steps.stop()
    assert time.monotonic() - t0 < 5
    assert not arm.thread.is_alive()


def test_submit_from_many_threads(start: StartFn) -> None:
    arm = start()
    replies: list[Reply] = []
    lock = threading.Lock()

    def client(motor: int) -> None:
        for _ in range(20):
            reply = arm.submit(f"M!D!{motor},R,H,1,1")
            with lock:
                replies.append(reply)

    threads = [threading.Thread(target=client, args=(m,)) for m in range(6)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert replies == [OK] * 120
    arm.wait_idle()
    counters, positions, _, _ = arm.snapshot()
    assert positions == list(counters)


def test_describe_mentions_the_mode(start: StartFn) -> None:
    arm = start()
    description = arm.steps.describe()
    assert arm.steps.mode.value in description
    if arm.steps.mode is TimingMode.FIFO:
        assert "priority 50" in description


def test_realtime_off_is_normal_scheduling(start: StartFn) -> None:
    arm = start(realtime="off")
    assert arm.steps.mode is TimingMode.NORMAL
    assert "normal scheduling" in arm.steps.describe()
    assert arm.submit("C!W!0,R,H,3,1") == OK
    arm.wait_counters((3, 0, 0, 0, 0, 0))


def test_realtime_fifo_runs_fifo_or_fails_clearly(start: StartFn) -> None:
    try:
        arm = start(realtime="fifo")
    except TimingError as error:  # not root, no CAP_SYS_NICE
        assert "SCHED_FIFO was required but is not permitted" in str(error)
        return
    assert arm.steps.mode is TimingMode.FIFO
    assert "SCHED_FIFO priority 50" in arm.steps.describe()
    assert arm.submit("C!W!5,L,H,3,1") == OK
    arm.wait_counters((0, 0, 0, 0, 0, -3))


def refuse_fifo(pid: int, policy: int, param: object) -> None:
    raise PermissionError(1, "Operation not permitted")


def test_without_permission_auto_falls_back_to_normal_scheduling(
    start: StartFn, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(os, "sched_setscheduler", refuse_fifo)
    caplog.set_level(logging.INFO)
    arm = start(realtime="auto")
    assert arm.steps.mode is TimingMode.NORMAL
    assert "SCHED_FIFO not permitted" in caplog.text
    assert "normal scheduling" in arm.steps.describe()
    assert arm.submit("C!W!0,R,H,3,1") == OK
    arm.wait_counters((3, 0, 0, 0, 0, 0))


def test_without_permission_fifo_is_a_clear_error(
    start: StartFn, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(os, "sched_setscheduler", refuse_fifo)
    with pytest.raises(TimingError, match="SCHED_FIFO was required but is not permitted"):
        start(realtime="fifo")
