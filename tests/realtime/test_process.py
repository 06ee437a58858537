"""StepProcess: the step clock in a child process (noisy 2-core VM: loose bounds only).

The robot lives in the child, so it is built there by a module-level factory
of this file (picklable), and what it recorded is fetched with ``call`` of a
module-level function. What is asserted is exact where the clock does not
matter (which steps, their due times, the counters) and generous where it
does. Lateness is measured in bench/, not here.
"""

from __future__ import annotations

import functools
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from halfstep.config import TimingSettings
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.model import MOTORS, Motor
from halfstep.protocol.replies import OK, Counters, Error, Reply
from halfstep.realtime import StepDispatcher, StepProcess, TimingMode
from halfstep.realtime.process import CLOCK_STOPPED, RobotSpec, StepClockStopped
from halfstep.realtime.thread import TimingError
from halfstep.robots import RobotError, SimRobot, StepRecord

MS = 1_000_000
DEADLINE_S = 15.0  # for things that take well under a second on an idle machine
SHUTTING_DOWN = Error("the backend is shutting down; nothing was done")

# -- what runs in the child (module level: it crosses the pipe by name) -----


def recording_robot(clock_ns: Callable[[], int]) -> SimRobot:
    return SimRobot(clock_ns, record=True)


class _JournalRobot(SimRobot):
    """Writes ``stop`` and ``close`` to a file: evidence that outlives the child."""

    def __init__(self, clock_ns: Callable[[], int], journal: str) -> None:
        super().__init__(clock_ns, record=True)
        self.journal = journal

    def _note(self, what: str) -> None:
        with open(self.journal, "a", encoding="ascii") as file:
            file.write(what + "\n")

    def stop(self) -> None:
        super().stop()
        self._note("stop")

    def close(self) -> None:
        super().close()
        self._note("close")


def journal_robot(journal: str, clock_ns: Callable[[], int]) -> SimRobot:
    return _JournalRobot(clock_ns, journal)


class _RefusingRobot(SimRobot):
    def open(self) -> None:
        raise RobotError("cannot open /dev/gpiochip9: no such device")


def refusing_robot(clock_ns: Callable[[], int]) -> SimRobot:
    return _RefusingRobot(clock_ns)


class _BuggyRobot(SimRobot):
    """Raises a plain exception (a bug, not a RobotError) on its fifth step."""

    def step(self, motor: Motor, direction: int, due_ns: int) -> None:
        if self.steps_made == 4 and not self.stops:
            raise ValueError("a bug in the driver")
        super().step(motor, direction, due_ns)


def buggy_robot(clock_ns: Callable[[], int]) -> SimRobot:
    return _BuggyRobot(clock_ns, record=True)


Snapshot = tuple[tuple[int, ...], list[int], list[StepRecord], bool, int]


def snapshot(d: StepDispatcher, now: int) -> Snapshot:
    """Counters, robot positions, its steps, whether idle and its stops, at once."""
    robot = d.robot
    assert isinstance(robot, SimRobot)
    return (
        d.engine.counters(),
        list(robot.positions),
        list(robot.steps),
        d.engine.idle,
        robot.stops,
    )


def is_idle(d: StepDispatcher, now: int) -> bool:
    return d.engine.idle


def cancel_all(d: StepDispatcher, now: int) -> tuple[Reply, int]:
    return d.command("C!W!A,N,S,0,1", now), now


def fail(d: StepDispatcher, now: int) -> None:
    raise LookupError("a bug in the inspecting function")


# -- the parent's side --------------------------------------------------------


def wait_for(predicate: Callable[[], bool], what: str, timeout_s: float = DEADLINE_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"waited {timeout_s} s for {what}")
        time.sleep(0.005)


def counters(steps: StepProcess) -> tuple[int, ...]:
    reply = steps.submit("I!!")
    assert isinstance(reply, Counters), reply
    return reply.values


def wait_counters(steps: StepProcess, wanted: tuple[int, ...]) -> None:
    wait_for(lambda: counters(steps) == wanted, f"counters {wanted}")


def wait_idle(steps: StepProcess) -> None:
    wait_for(lambda: steps.call(is_idle), "an idle arm")


def dues(records: list[StepRecord], motor: Motor) -> list[int]:
    return [r.due_ns for r in records if r.motor is motor]


StartFn = Callable[..., StepProcess]


@pytest.fixture
def start() -> Iterator[StartFn]:
    """Start a step process; every one started is stopped and joined at the end."""
    started: list[StepProcess] = []

    def start(
        robot: Callable[..., SimRobot] = recording_robot, realtime: str = "auto"
    ) -> StepProcess:
        steps = StepProcess(DEFAULT_ARM, robot, TimingSettings(realtime=realtime))
        started.append(steps)
        steps.start()
        return steps

    yield start
    for steps in started:
        steps.stop("test over")
        assert steps.pid is None or not _alive(steps.pid)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie still answers; reaped by join, so it is gone unless running.
    with open(f"/proc/{pid}/stat", encoding="ascii") as file:
        return file.read().split()[2] != "Z"


def test_six_motors_every_step_exactly_once_at_its_due_time(start: StartFn) -> None:
    steps = start()
    line = "C!W!" + "|".join(f"{m},{'R' if m % 2 == 0 else 'L'},H,200,1" for m in range(6))
    t_before = time.monotonic_ns()  # CLOCK_MONOTONIC: the same clock as the child's
    assert steps.submit(line) == OK
    t_after = time.monotonic_ns()
    wanted = tuple(200 if m % 2 == 0 else -200 for m in range(6))
    wait_counters(steps, wanted)
    wait_idle(steps)
    counted, positions, records, idle, _ = steps.call(snapshot)
    assert idle
    assert counted == wanted
    assert positions == list(wanted)
    assert len(records) == 6 * 200, "no step lost, none extra"
    for motor in MOTORS:
        motor_dues = dues(records, motor)
        first = motor_dues[0]
        assert t_before + MS <= first <= t_after + MS
        assert motor_dues == [first + k * MS for k in range(200)]
    assert all(r.at_ns >= r.due_ns for r in records), "a step went out before it was due"


def test_cancel_mid_run_no_step_due_after_the_cancel_instant(start: StartFn) -> None:
    steps = start()
    assert steps.submit("C!W!0,R,U,0,1|1,L,H,100000,1") == OK
    wait_for(lambda: counters(steps)[0] >= 30, "30 steps")
    reply, t_cancel = steps.call(cancel_all)
    assert reply == OK
    time.sleep(0.05)  # a few intervals: anything still planned would show
    counted, positions, records, idle, _ = steps.call(snapshot)
    assert idle
    assert positions == list(counted)
    for motor in (Motor.BASE, Motor.SHOULDER):
        motor_dues = dues(records, motor)
        assert motor_dues[-1] <= t_cancel, "a step due after the cancel"
        assert motor_dues[-1] > t_cancel - MS, "a step due before the cancel was lost"
        assert motor_dues == [motor_dues[0] + k * MS for k in range(len(motor_dues))]


def test_a_cancel_line_stops_at_once(start: StartFn) -> None:
    steps = start()
    assert steps.submit("C!W!2,R,U,0,1") == OK
    wait_for(lambda: counters(steps)[2] >= 20, "20 steps")
    t_before = time.monotonic_ns()
    assert steps.submit("C!W!A,N,S,0,1") == OK
    t_after = time.monotonic_ns()
    time.sleep(0.02)
    counted, positions, records, idle, _ = steps.call(snapshot)
    assert idle
    assert positions == list(counted)
    last = dues(records, Motor.ELBOW)[-1]
    assert t_before - MS < last <= t_after


def test_submit_many_applies_in_order_in_one_go(start: StartFn) -> None:
    steps = start()
    replies = steps.submit_many(["C!W!3,L,H,3,1", "bad", "I!!"])
    assert replies[0] == OK
    assert isinstance(replies[1], Error)
    assert isinstance(replies[2], Counters)
    wait_counters(steps, (0, 0, 0, -3, 0, 0))
    assert steps.submit_many([]) == []


def test_call_raises_what_the_function_raised_and_the_child_serves_on(start: StartFn) -> None:
    steps = start()
    with pytest.raises(LookupError, match="a bug in the inspecting function"):
        steps.call(fail)
    assert counters(steps) == (0,) * 6


def test_a_bug_in_step_stops_the_motors_and_the_child_keeps_serving(
    start: StartFn, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING):
        steps = start(buggy_robot)
        assert steps.submit("C!W!0,R,U,0,1|1,R,U,0,1") == OK
        wait_for(lambda: steps.call(snapshot)[4] >= 1, "robot.stop after the bug")
        wait_idle(steps)
        _, positions, _, _, _ = steps.call(snapshot)
        assert sum(positions) == 4
        wait_for(
            lambda: any(
                r.levelno == logging.CRITICAL and "internal error" in r.getMessage()
                for r in caplog.records
            ),
            "the CRITICAL log line from the child",
        )
    assert any("ValueError: a bug in the driver" in (r.exc_text or "") for r in caplog.records)
    before = counters(steps)
    assert steps.submit("C!W!3,L,H,3,1") == OK
    wait_counters(steps, (*before[:3], -3, *before[4:]))


def test_stop_halts_and_joins(
    start: StartFn, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    journal = tmp_path / "journal"
    steps = start(functools.partial(journal_robot, str(journal)))
    assert steps.submit("C!W!A,R,U,0,1") == OK
    wait_for(lambda: counters(steps)[0] >= 10, "10 steps")
    pid = steps.pid
    assert pid is not None
    with caplog.at_level(logging.WARNING):
        steps.stop("test stop")
    assert not _alive(pid)
    assert "all motors stopped: test stop" in caplog.text
    notes = journal.read_text().split()
    assert notes[0] == "stop", "the motors stop first"
    assert notes[-1] == "close"
    steps.stop("again")  # safe twice
    assert steps.submit("C!W!0,R,H,10,1") == SHUTTING_DOWN
    assert steps.submit_many(["I!!"]) == [SHUTTING_DOWN]
    with pytest.raises(StepClockStopped):
        steps.call(is_idle)


def test_a_robot_that_will_not_open_fails_start(start: StartFn) -> None:
    with pytest.raises(RobotError, match="cannot open /dev/gpiochip9"):
        start(refusing_robot)


def test_an_unknown_driver_fails_start(start: StartFn) -> None:
    with pytest.raises(RobotError, match="the gpio robot needs its"):
        start(RobotSpec("gpio"))


def test_a_killed_child_is_noticed(start: StartFn, caplog: pytest.LogCaptureFixture) -> None:
    steps = start()
    assert steps.submit("C!W!0,R,U,0,1") == OK
    assert steps.pid is not None
    os.kill(steps.pid, signal.SIGKILL)
    with caplog.at_level(logging.CRITICAL):
        wait_for(lambda: steps.submit("I!!") == CLOCK_STOPPED, "the clock-stopped ERR")
    assert CLOCK_STOPPED.message == (
        "the step clock stopped; every motor is stopped; restart the server"
    )
    assert [r.getMessage() for r in caplog.records if r.levelno == logging.CRITICAL] == [
        "the step process died (exit code -9): every motor is stopped; "
        "commands are refused until the server is restarted"
    ]
    assert steps.submit_many(["I!!", "I!!"]) == [CLOCK_STOPPED] * 2
    with pytest.raises(StepClockStopped):
        steps.call(is_idle)
    steps.stop("after the death")  # still safe


def test_the_child_halts_when_the_parent_goes_away(start: StartFn, tmp_path: Path) -> None:
    journal = tmp_path / "journal"
    steps = start(functools.partial(journal_robot, str(journal)))
    assert steps.submit("C!W!A,R,U,0,1") == OK
    wait_for(lambda: counters(steps)[0] >= 10, "10 steps")
    pid = steps.pid
    assert pid is not None
    steps._conn.close()  # type: ignore[union-attr]  # what the parent's death does
    wait_for(lambda: not _alive(pid), "the child to exit")
    assert journal.read_text().split() == ["stop", "stop", "close"]


def test_submit_from_many_threads(start: StartFn) -> None:
    steps = start()
    replies: list[Reply] = []
    lock = threading.Lock()

    def client(motor: int) -> None:
        for _ in range(20):
            reply = steps.submit(f"M!D!{motor},R,H,1,1")
            with lock:
                replies.append(reply)

    threads = [threading.Thread(target=client, args=(m,)) for m in range(6)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert replies == [OK] * 120
    wait_idle(steps)
    counted, positions, _, _, _ = steps.call(snapshot)
    assert positions == list(counted)


def test_describe_and_modes(start: StartFn) -> None:
    steps = start(realtime="off")
    assert steps.mode is TimingMode.NORMAL
    assert steps.describe() == "step process with normal scheduling, spin 60 us"
    try:
        steps = start(realtime="fifo")
    except TimingError as error:  # not root, no CAP_SYS_NICE
        assert "SCHED_FIFO was required but is not permitted" in str(error)
        return
    assert steps.mode is TimingMode.FIFO
    assert steps.describe() == "step process with SCHED_FIFO priority 50, spin 60 us"
    assert steps.submit("C!W!5,L,H,3,1") == OK
    wait_counters(steps, (0, 0, 0, 0, 0, -3))
