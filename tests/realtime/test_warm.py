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
from halfstep.realtime.child import LONG_SPIN_NS, Child, Job, Outbox
from halfstep.realtime.host import Done, Fault, RobotHost
from halfstep.realtime.process import DEFAULT_TIMING
from halfstep.realtime.scheduling import TimingMode
from halfstep.robots import RobotError, SimRobot, StepTimer
from halfstep.robots.base import Robot, Warming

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
    assert not RobotHost(robot).times_steps
    assert RobotHost(robot).warm(7) == []
    assert robot.polls == [7]


def test_a_step_timer_is_warmed_and_makes_what_is_due() -> None:
    timer = NotedTimer(SimRobot(record=True))
    timer.open()
    host = RobotHost(timer)
    assert host.times_steps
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


def run_child_on_a_virtual_clock(
    monkeypatch: pytest.MonkeyPatch,
    runs: Sequence[Run],
    end_ns: int,
    fail_warm: bool = False,
    waits: list[tuple[int, int]] | None = None,
) -> NotedTimer:
    """The child's loop on a virtual clock (``VirtualSelect``), on a
    ``NotedTimer`` given ``runs``, until ``end_ns``; ``waits`` is given
    each real wait of its ``select`` (when, how long)."""

    def timer_on(clock: list[int]) -> NotedTimer:
        timer = NotedTimer(
            SimRobot(lambda: clock[0], record=True), fail_warm, clock_ns=lambda: clock[0]
        )
        timer.open()
        return timer

    timer = run_robot_on_a_virtual_clock(monkeypatch, timer_on, runs, end_ns, waits)
    assert isinstance(timer, NotedTimer)
    return timer


def run_robot_on_a_virtual_clock(
    monkeypatch: pytest.MonkeyPatch,
    robot_on: Callable[[list[int]], Robot],
    runs: Sequence[Run],
    end_ns: int,
    waits: list[tuple[int, int]] | None = None,
) -> Robot:
    """The child's loop on a virtual clock, on the robot ``robot_on`` makes
    on it, given ``runs``, until ``end_ns``."""
    clock = [0]
    ours, theirs = socket.socketpair()
    fake = VirtualSelect(clock, end_ns, theirs.fileno(), ours)
    if waits is not None:
        fake.waits = waits
    monkeypatch.setattr(child_module, "select", fake)
    robot = robot_on(clock)
    host = RobotHost(robot)
    host.execute([RunStarted(run) for run in runs], 0)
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
    return robot


def test_the_step_process_warms_the_robot_after_each_sleep_before_its_step(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Steps 0.8 ms apart, the child's loop on a virtual clock: before
    each, it sleeps until the spin, then warms the robot as the spin
    begins, 60 us before the step; the step is made by the poll after the
    spin."""
    timer = run_child_on_a_virtual_clock(
        monkeypatch, [Run(1, Motor.BASE, 1, MS, 800_000, 3)], 5 * MS
    )
    dues = [MS + k * 800_000 for k in range(3)]
    # Made by the poll after the spin, past the one look at the sockets
    # that follows it (1 us here).
    assert [(s.due_ns, s.at_ns) for s in timer.sim.steps] == [(due, due + 1_000) for due in dues]
    warms = [(at, made) for kind, made, at in timer.calls if kind == "warm"]
    assert warms == [(due - 60_000, k) for k, due in enumerate(dues)]


def test_after_a_long_wait_the_step_process_spins_longer_and_warms_twice(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Steps 20 ms and 5 ms apart: the loop sleeps until a tenth of the
    wait before each step (at most LONG_SPIN_NS: 1 ms before the first, at
    20 ms; 0.5 ms before the next two, 5 ms after each), warms the robot
    there and again 60 us before the step, which the poll after the spin
    makes; nothing is early."""
    timer = run_child_on_a_virtual_clock(
        monkeypatch, [Run(1, Motor.BASE, 1, 20 * MS, 5 * MS, 3)], 40 * MS
    )
    dues = [20 * MS, 25 * MS, 30 * MS]
    # The virtual spin moves on by 1 us a look at the sockets, from an
    # instant that is not on a microsecond after the first step: it may
    # pass the wake-up by up to 1 us, then looks once more.
    made = [(s.due_ns, s.at_ns - s.due_ns) for s in timer.sim.steps]
    assert [due for due, _ in made] == dues
    assert all(1_000 <= late < 2_000 for _, late in made), made
    warms = [(at, made) for kind, made, at in timer.calls if kind == "warm"]
    # The wait to each later step counts from the poll after the one before
    # it; the spin is a tenth of that, rounded down.
    before = [0, *(at for _, at in [(d, d + late) for d, late in made][:2])]
    spins = [min(LONG_SPIN_NS, (due - t) // 10) for due, t in zip(dues, before, strict=True)]
    assert spins[0] == LONG_SPIN_NS and all(490_000 < spin < 500_000 for spin in spins[1:])
    assert [made for _, made in warms] == [0, 0, 1, 1, 2, 2]
    for k, (due, spin) in enumerate(zip(dues, spins, strict=True)):
        (at_start, _), (at_last, _) = warms[2 * k], warms[2 * k + 1]
        assert at_start == due - spin
        assert due - 60_000 <= at_last < due - 59_000


def test_the_server_gone_during_a_long_spin_is_seen_at_once(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The server's side closes 0.5 ms into the 1 ms spin before a step at
    20 ms: the spin looks at the socket all along, so the child sees it
    there, warms no more, makes no step and stops."""
    timer = run_child_on_a_virtual_clock(
        monkeypatch, [Run(1, Motor.BASE, 1, 20 * MS, 5 * MS, 3)], 19 * MS + MS // 2
    )
    assert [(kind, at) for kind, _, at in timer.calls if kind == "warm"] == [("warm", 19 * MS)]
    assert list(timer.sim.steps) == []


def test_a_warm_that_faults_is_said_before_any_spin(monkeypatch: pytest.MonkeyPatch) -> None:
    """The warm-up at the start of a long spin fails (the robot faults): the
    loop does not spin on to the step but goes round at once, says the fault
    and sleeps until the heartbeat; no step is made."""
    waits: list[tuple[int, int]] = []
    timer = run_child_on_a_virtual_clock(
        monkeypatch, [Run(1, Motor.BASE, 1, 20 * MS, 5 * MS, 3)], 50 * MS, True, waits
    )
    assert [(kind, at) for kind, _, at in timer.calls if kind == "warm"] == [("warm", 19 * MS)]
    assert list(timer.sim.steps) == []
    # The sleep to the spin, then at once (not 1 ms later) the heartbeat's.
    assert waits[0] == (0, 19 * MS)
    assert waits[1][0] == 19 * MS and waits[1][1] == int(child_module.BEAT_S * 1e9)


class Queued(Polled):
    """A robot whose wake-ups are not steps (as an MCU's driver, which its
    board times): no ``warm``; it wakes at each of ``wakes`` and notes each
    poll on ``clock``."""

    def __init__(self, clock: list[int], wakes: list[int]) -> None:
        super().__init__()
        self.clock = clock
        self.wakes = wakes

    def poll(self, now_ns: int) -> list[RunDone]:
        super().poll(now_ns)
        while self.wakes and self.wakes[0] <= now_ns:
            del self.wakes[0]
        return []

    def next_wake_ns(self) -> int | None:
        return self.wakes[0] if self.wakes else None


def test_a_robot_that_does_not_time_steps_gets_no_long_spin(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A wake-up 20 ms away on a robot with no ``warm`` (klipper's, the AVR
    board's): the loop sleeps until 60 us before it, as before any wake-up,
    not until a tenth of the wait; its one poll at the spin's start is a
    plain poll."""
    waits: list[tuple[int, int]] = []
    robot = run_robot_on_a_virtual_clock(
        monkeypatch, lambda clock: Queued(clock, [20 * MS]), [], 30 * MS, waits
    )
    assert isinstance(robot, Queued) and not isinstance(robot, Warming)
    assert waits[0] == (0, 20 * MS - 60_000)
    assert 20 * MS - 60_000 in robot.polls  # the warm-up: a poll
    assert any(20 * MS <= at < 20 * MS + 2_000 for at in robot.polls)  # the wake-up's
