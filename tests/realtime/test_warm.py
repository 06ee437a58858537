"""The step process's warm-up after a sleep (``RobotHost.warm``, the
child's loop): the robot's ``warm`` where it has one (``StepTimer``), else
a poll; a robot that raises in it is a fault like any other."""

from __future__ import annotations

import gc
import os
import socket
import threading
import time
from collections.abc import Sequence

from halfstep.engine.plan import PlanChange, Run, RunDone, RunStarted
from halfstep.protocol.model import Motor
from halfstep.realtime.child import Child, Job, Outbox
from halfstep.realtime.host import Done, Fault, RobotHost
from halfstep.realtime.process import DEFAULT_TIMING
from halfstep.realtime.scheduling import TimingMode
from halfstep.realtime.wire import frame
from halfstep.robots import RobotError, SimRobot, StepTimer
from halfstep.robots.base import Warming

MS = 1_000_000


class Polled:
    """A robot with no ``warm``: it notes each poll."""

    name = "polled"
    lead_ns = 5 * MS
    max_step_rate = 1_000
    reinit_timeout_ns = 0

    def __init__(self) -> None:
        self.polls: list[int] = []

    def fds(self) -> Sequence[int]:
        return ()

    def open(self) -> None:
        pass

    def execute(self, changes: Sequence[PlanChange], now_ns: int) -> list[RunDone]:
        return []

    def poll(self, now_ns: int) -> list[RunDone]:
        self.polls.append(now_ns)
        return []

    def next_wake_ns(self) -> int | None:
        return None

    def halt(self) -> list[RunDone]:
        return []

    def reinit(self) -> None:
        pass

    def close(self) -> None:
        pass


class NotedTimer(StepTimer):
    """A ``StepTimer`` that notes each ``warm`` and ``poll``, with how many
    steps its robot had made before the call; ``fail_warm``: ``warm`` raises."""

    def __init__(self, robot: SimRobot, fail_warm: bool = False) -> None:
        super().__init__(robot, clock_ns=time.monotonic_ns)
        self.sim = robot
        self.calls: list[tuple[str, int]] = []
        self.fail_warm = fail_warm

    def warm(self, now_ns: int) -> list[RunDone]:
        self.calls.append(("warm", len(self.sim.steps)))
        if self.fail_warm:
            raise RobotError("coils open")
        return super().warm(now_ns)

    def poll(self, now_ns: int) -> list[RunDone]:
        self.calls.append(("poll", len(self.sim.steps)))
        return super().poll(now_ns)


def test_a_robot_without_warm_is_polled() -> None:
    robot = Polled()
    assert not isinstance(robot, Warming)
    assert RobotHost(robot).warm(7) == []
    assert robot.polls == [7]


def test_a_step_timer_is_warmed_and_makes_what_is_due() -> None:
    timer = NotedTimer(SimRobot(record=True))
    timer.open()
    host = RobotHost(timer)
    host.execute([RunStarted(Run(1, Motor.BASE, 1, MS, MS, 1))], 0)
    assert host.warm(MS) == [Done((RunDone(1, Motor.BASE, 1, 1),))]
    assert timer.calls[0] == ("warm", 0)


def test_a_warm_that_raises_is_a_fault_and_the_next_is_nothing() -> None:
    timer = NotedTimer(SimRobot(record=True), fail_warm=True)
    timer.open()
    host = RobotHost(timer)
    (fault,) = host.warm(0)
    assert isinstance(fault, Fault) and "coils open" in fault.message
    assert host.warm(1) == []
    assert host.fault is not None


def test_the_step_process_warms_the_robot_after_each_sleep_before_its_step() -> None:
    """Six steps 20 ms apart, in the child's loop on the real clock: the
    loop sleeps before each, then warms the robot as its spin begins. A
    sleep that overshoots into the step (a loaded machine) goes straight to
    the step, so the test asks for a warm-up before one step at least, and
    for none to make a step early."""
    ours, theirs = socket.socketpair()
    timer = NotedTimer(SimRobot(record=True))
    timer.open()
    child = Child(
        theirs,
        Outbox(theirs),
        RobotHost(timer),
        Job(SimRobot, DEFAULT_TIMING, 0, os.getppid()),
        time.monotonic_ns,
    )
    thread = threading.Thread(target=child.run, args=(TimingMode.NORMAL,), daemon=True)
    thread.start()
    try:
        first = time.monotonic_ns() + 50 * MS
        run = Run(1, Motor.BASE, 1, first, 20 * MS, 6)
        ours.sendall(frame(("plan", [RunStarted(run)])))
        deadline = time.monotonic() + 10
        while len(timer.sim.steps) < 6 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert len(timer.sim.steps) == 6
    finally:
        ours.close()  # the child sees the server gone, and returns
        thread.join(10)
        theirs.close()
        gc.unfreeze()
    assert not thread.is_alive()
    warmed = {made for kind, made in timer.calls if kind == "warm"}
    assert warmed & set(range(6)), "no warm-up before any step"
    assert all(step.at_ns >= step.due_ns for step in timer.sim.steps)
