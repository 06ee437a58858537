"""A KlipperRobot against the fake MCU, in virtual time (or real time)."""

from __future__ import annotations

import select
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from halfstep.config.klipper import KlipperMotor, KlipperSettings
from halfstep.engine.plan import PlanChange, Run, RunDone, RunStarted
from halfstep.protocol.model import Motor
from halfstep.robots.klipper.driver import KlipperRobot

from .fake_mcu import FakeMcu, Step

MS = 1_000_000
US = 1_000


# A wait the fake MCU has not answered within this much real time is taken
# as silence (an unplugged or mute MCU): generous, so that a loaded machine
# does not pass for one.
QUIET_S = 0.05


class Now(Protocol):
    now: int


def wait_virtually(
    clock: Now, fd: int | None, timeout_ns: int, settle: Callable[[], None] | None = None
) -> bool:
    """``HostClock.wait`` in virtual time, with the fake MCU in a thread of its own.

    Time stands still while the fake answers (the port is readable); a wait
    it does not answer moves the clock on by the whole timeout, as if that
    time had passed: the driver's deadlines on this clock then pass too.
    Before a wait is taken as silence, ``settle`` (the fake's) handles in this
    thread whatever the host wrote: on a loaded machine the fake's own thread
    may not have run for ``QUIET_S``, and its answer must not pass for silence.
    """
    if timeout_ns <= 0:
        return fd is not None and bool(select.select([fd], [], [], 0)[0])
    real_s = max(QUIET_S, timeout_ns / 1e9)
    if fd is None:
        time.sleep(timeout_ns / 1e9)
    elif select.select([fd], [], [], real_s)[0]:
        return True
    elif settle is not None:
        settle()
        if select.select([fd], [], [], 0)[0]:
            return True
    clock.now += timeout_ns
    return False


class VirtualClock:
    """The host's time for the driver and the fake MCU: ``clock()`` is ``clock.now``."""

    def __init__(self, start: int = 5_000 * MS) -> None:
        self.now = start
        self.settle: Callable[[], None] | None = None  # the fake MCU's, once it exists

    def __call__(self) -> int:
        return self.now

    def wait(self, fd: int | None, timeout_ns: int) -> bool:
        return wait_virtually(self, fd, timeout_ns, self.settle)


class Waiting:
    """Another test's virtual clock (``.now``), with ``VirtualClock``'s waits."""

    def __init__(self, clock: Now, settle: Callable[[], None] | None = None) -> None:
        self.clock = clock
        self.settle = settle

    def __call__(self) -> int:
        return self.clock.now

    def wait(self, fd: int | None, timeout_ns: int) -> bool:
        return wait_virtually(self.clock, fd, timeout_ns, self.settle)


def motors(count: int = 6) -> tuple[tuple[Motor, KlipperMotor], ...]:
    """Motor n on pins P?(3n), (3n+1), enable (3n+2) of the fake."""
    names = [f"P{chr(65 + i // 16)}{i % 16}" for i in range(32)]
    return tuple(
        (Motor(n), KlipperMotor(names[3 * n], names[3 * n + 1], names[3 * n + 2]))
        for n in range(count)
    )


def step_pin(motor: int) -> str:
    index = 3 * motor
    return f"P{chr(65 + index // 16)}{index % 16}"


@dataclass
class Rig:
    mcu: FakeMcu
    robot: KlipperRobot
    clock: VirtualClock
    done: list[RunDone] = field(default_factory=list)
    next_id: int = 1

    @classmethod
    def make(
        cls,
        directory: Path,
        *,
        freq: int = 16_000_000,
        move_count: int = 256,
        tick0: int = 0,
        linux: bool = False,
        count: int = 6,
        wiring: tuple[tuple[Motor, KlipperMotor], ...] | None = None,
        before_open: Callable[[FakeMcu], None] | None = None,
        **settings: int,
    ) -> Rig:
        clock = VirtualClock()
        mcu = FakeMcu(directory, clock, freq=freq, move_count=move_count, tick0=tick0, linux=linux)
        clock.settle = mcu.settle
        if before_open is not None:
            before_open(mcu)
        robot = KlipperRobot(
            KlipperSettings(  # type: ignore[arg-type]
                str(mcu.path), motors=motors(count) if wiring is None else wiring, **settings
            ),
            clock,
        )
        rig = cls(mcu, robot, clock)
        with mcu.serving():
            robot.open()
        return rig

    def run(
        self,
        motor: int,
        count: int | None,
        *,
        after_ns: int = 10 * MS,
        interval_ns: int = MS,
        direction: int = 1,
        first_ns: int | None = None,
    ) -> Run:
        first = self.clock.now + after_ns if first_ns is None else first_ns
        run = Run(self.next_id, Motor(motor), direction, first, interval_ns, count)
        self.next_id += 1
        return run

    def execute(self, changes: Sequence[PlanChange]) -> list[RunDone]:
        done = self.robot.execute(changes, self.clock.now)
        self.done += done
        self.mcu.settle()
        return done

    def start(self, *runs: Run) -> None:
        self.execute([RunStarted(run) for run in runs])

    def advance(self, duration_ns: int, step_ns: int = MS) -> None:
        end = self.clock.now + duration_ns
        while self.clock.now < end:
            self.clock.now = min(end, self.clock.now + step_ns)
            self.mcu.settle()
            self.done += self.robot.poll(self.clock.now)
            self.mcu.settle()

    def steps(self, motor: int) -> list[Step]:
        return self.mcu.stepper_on(step_pin(motor)).steps

    def ideal_ticks(self, run: Run, count: int) -> list[float]:
        mcu = self.mcu
        return [
            mcu.tick0 + (run.step_ns(k) - mcu.boot_ns) * mcu.freq / 1e9 for k in range(1, count + 1)
        ]

    def done_for(self, runs: Iterable[Run]) -> dict[int, int]:
        ids = {run.run_id for run in runs}
        return {d.run_id: d.steps for d in self.done if d.run_id in ids}

    def runs_again(self, motor: int, count: int, within_ns: int, *, direction: int = 1) -> Run:
        """A new run of ``count`` steps on ``motor``, over within ``within_ns``: it still works."""
        run = self.run(motor, count, direction=direction)
        self.start(run)
        self.advance(within_ns)
        assert self.done_for([run]) == {run.run_id: count}
        return run

    def assert_healthy(self) -> None:
        """The MCU never shut down and saw nothing against its protocol."""
        assert self.mcu.shutdown_reason is None
        assert self.mcu.violations == [], self.mcu.violations
