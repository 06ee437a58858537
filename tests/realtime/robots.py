"""Robots for the step-process tests, built in the child by module-level factories.

A factory crosses to the child by name (it is pickled), so each lives here,
at module level. A journal file is the evidence that outlives the child:
what it was asked to stop, and the positions its motors really reached.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable

from halfstep.protocol.model import Motor
from halfstep.robots import Robot, RobotError, SimRobot, StepTimer


class JournalRobot(SimRobot):
    """Notes ``halt``, ``close`` and the final positions in a file."""

    def __init__(
        self,
        clock_ns: Callable[[], int],
        journal: str,
        *,
        step_cost_s: float = 0.0,
        fail_at_step: int | None = None,
        fail_reinit: str | None = None,
        log_steps: bool = False,
    ) -> None:
        super().__init__(clock_ns, fail_reinit=fail_reinit)
        self.journal = journal
        self.step_cost_s = step_cost_s
        self.fail_at_step = fail_at_step
        # Each step written out at once (``step MOTOR DIRECTION``), so the
        # steps made survive a SIGKILL of the child.
        self._steps_file = open(journal, "a", encoding="ascii") if log_steps else None  # noqa: SIM115

    def note(self, what: str) -> None:
        with open(self.journal, "a", encoding="ascii") as file:
            file.write(what + "\n")

    def step(self, motor: Motor, direction: int, due_ns: int) -> None:
        if self.fail_at_step is not None and self.steps_made == self.fail_at_step:
            self.fail_at_step = None
            raise RobotError("the driver board stopped answering")
        if self.step_cost_s:
            until = time.perf_counter() + self.step_cost_s
            while time.perf_counter() < until:
                pass
        super().step(motor, direction, due_ns)
        if self._steps_file is not None:
            self._steps_file.write(f"step {motor.value} {direction}\n")
            self._steps_file.flush()

    def idle_all(self) -> None:
        super().idle_all()
        self.note("halt " + " ".join(map(str, self.positions)))

    def close(self) -> None:
        super().close()
        self.note("close " + " ".join(map(str, self.positions)))


def _journal(journal: str, options: dict[str, object], clock_ns: Callable[[], int]) -> Robot:
    return StepTimer(JournalRobot(clock_ns, journal, **options))  # type: ignore[arg-type]


def journal_robot(journal: str, **options: object) -> Callable[[Callable[[], int]], Robot]:
    """A picklable factory of a ``JournalRobot`` in a ``StepTimer``."""
    return functools.partial(_journal, journal, options)


class _Refusing(SimRobot):
    def open(self) -> None:
        raise RobotError("cannot open /dev/gpiochip9: no such device")


def refusing_robot(clock_ns: Callable[[], int]) -> Robot:
    return StepTimer(_Refusing(clock_ns))


def steps_in_journal(path: str) -> list[int]:
    """Each motor's signed steps, from the ``step`` lines of a journal."""
    made = [0] * 6
    for line in read_journal(path):
        if line.startswith("step "):
            _, motor, direction = line.split()
            made[int(motor)] += int(direction)
    return made


def read_journal(path: str) -> list[str]:
    try:
        with open(path, encoding="ascii") as file:
            return file.read().splitlines()
    except FileNotFoundError:
        return []


def last_positions(path: str) -> list[int]:
    """The positions the last ``halt``/``close`` line of the journal gives."""
    lines = [line for line in read_journal(path) if line.startswith(("halt", "close"))]
    assert lines, "the robot never stopped or closed"
    return [int(v) for v in lines[-1].split()[1:]]


class _Slow(SimRobot):
    """Opens in ``open_s`` and re-initialises in ``reinit_s``, as a board that
    takes its time to enumerate, or reconnects, does."""

    def __init__(self, clock_ns: Callable[[], int], open_s: float, reinit_s: float) -> None:
        super().__init__(clock_ns)
        self.open_s = open_s
        self.reinit_s = reinit_s

    def open(self) -> None:
        time.sleep(self.open_s)
        super().open()

    def reinit(self) -> None:
        time.sleep(self.reinit_s)
        super().reinit()


def _slow(open_s: float, reinit_s: float, timeout_s: float, clock_ns: Callable[[], int]) -> Robot:
    robot = _Slow(clock_ns, open_s, reinit_s)
    return StepTimer(robot, reinit_timeout_ns=int(timeout_s * 1e9))


def slow_reinit_robot(seconds: float, timeout_s: float) -> Callable[[Callable[[], int]], Robot]:
    """A picklable factory of a robot whose re-init takes ``seconds``, declaring
    that it may take up to ``timeout_s``."""
    return functools.partial(_slow, 0.0, seconds, timeout_s)


def slow_open_robot(seconds: float, timeout_s: float) -> Callable[[Callable[[], int]], Robot]:
    """A picklable factory of a robot that takes ``seconds`` to open, declaring
    that connecting may take up to ``timeout_s``."""
    return functools.partial(_slow, seconds, 0.0, timeout_s)
