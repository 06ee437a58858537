"""The step process's warm-up after a sleep (``RobotHost.warm``, the
child's loop): the robot's ``warm`` where it has one (``StepTimer``), else
a poll; a robot that raises in it is a fault like any other."""

from __future__ import annotations

import gc
import os
import socket
import time
from collections.abc import Callable, Sequence

import pytest

from halfstep.engine.plan import PlanChange, Run, RunDone, RunStarted
from halfstep.protocol.model import Motor
from halfstep.realtime import child as child_module
from halfstep.realtime.child import Child, Job, Outbox
from halfstep.realtime.host import Done, Fault, RobotHost
from halfstep.realtime.process import DEFAULT_TIMING
from halfstep.realtime.scheduling import TimingMode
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
    """A ``StepTimer`` that notes each ``warm`` and ``poll``: how many steps
    its robot had made before it, and its time; ``fail_warm``: ``warm`` raises."""

    def __init__(
        self,
        robot: SimRobot,
        fail_warm: bool = False,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        super().__init__(robot, clock_ns=clock_ns, work_clock_ns=clock_ns)
        self.sim = robot
        self.calls: list[tuple[str, int, int]] = []
        self.fail_warm = fail_warm

    def warm(self, now_ns: int) -> list[RunDone]:
        self.calls.append(("warm", len(self.sim.steps), now_ns))
        if self.fail_warm:
            raise RobotError("coils open")
        return super().warm(now_ns)

    def poll(self, now_ns: int) -> list[RunDone]:
        self.calls.append(("poll", len(self.sim.steps), now_ns))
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
    assert timer.calls[0] == ("warm", 0, MS)


def test_a_warm_that_raises_is_a_fault_and_the_next_is_nothing() -> None:
    timer = NotedTimer(SimRobot(record=True), fail_warm=True)
    timer.open()
    host = RobotHost(timer)
    (fault,) = host.warm(0)
    assert isinstance(fault, Fault) and "coils open" in fault.message
    assert host.warm(1) == []
    assert host.fault is not None


class VirtualSelect:
    """``select.select`` for the child's loop on a virtual clock: a wait
    moves the clock on by its timeout (a poll of the sockets by 1 us), and
    nothing is ever ready, until ``end_ns``: then the server's side closes
    and the child's socket reads as ready (the child sees the server gone)."""

    def __init__(self, clock: list[int], end_ns: int, child_fd: int, ours: socket.socket):
        self.clock = clock
        self.end_ns = end_ns
        self.child_fd = child_fd
        self.ours = ours
        self.waits: list[tuple[int, int]] = []  # (when, how long) of each real wait

    def select(
        self, readers: list[int], writers: list[int], errors: list[int], timeout: float
    ) -> tuple[list[int], list[int], list[int]]:
        if self.clock[0] >= self.end_ns:
            self.ours.close()
            return [self.child_fd], [], []
        wait_ns = round(timeout * 1e9)
        if wait_ns:
            self.waits.append((self.clock[0], wait_ns))
        self.clock[0] += wait_ns or 1_000
        return [], [], []


def test_the_step_process_warms_the_robot_after_each_sleep_before_its_step(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Three steps 20 ms apart, the child's loop on a virtual clock: before
    each, it sleeps to 0.3 ms before the step, looks again (a poll), sleeps
    to the spin, then warms the robot as the spin begins, 60 us before the
    step; the step is made by the poll after the spin."""
    clock = [0]
    ours, theirs = socket.socketpair()
    fake = VirtualSelect(clock, 100 * MS, theirs.fileno(), ours)
    monkeypatch.setattr(child_module, "select", fake)
    timer = NotedTimer(SimRobot(lambda: clock[0], record=True), clock_ns=lambda: clock[0])
    timer.open()
    host = RobotHost(timer)
    host.execute([RunStarted(Run(1, Motor.BASE, 1, 20 * MS, 20 * MS, 3))], 0)
    child = Child(
        theirs,
        Outbox(theirs),
        host,
        Job(SimRobot, DEFAULT_TIMING, 0, os.getppid()),
        lambda: clock[0],
    )
    try:
        child.run(TimingMode.NORMAL)
    finally:
        gc.unfreeze()
        theirs.close()
    # Made by the poll after the spin, past the one look at the sockets
    # that follows it (1 us here).
    assert [(s.due_ns, s.at_ns) for s in timer.sim.steps] == [
        (k * 20 * MS, k * 20 * MS + 1_000) for k in (1, 2, 3)
    ]
    warms = [(at, made) for kind, made, at in timer.calls if kind == "warm"]
    assert warms == [(k * 20 * MS - 60_000, k - 1) for k in (1, 2, 3)]
