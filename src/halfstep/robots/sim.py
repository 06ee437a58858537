"""The simulated robot: the default, and the recording fake of the tests.

It keeps each motor's position, counts steps and records how late each was
handed over (the step clock passes the due time; the robot reads the clock
when the step arrives). A motor may have a simulated switch (``switches``,
from ``[motor.N] endstop``), pressed at its position and past it, so homing
can be tried without an arm. ``record=True`` keeps every step for tests; otherwise
only the last ``RECENT_STEPS`` are kept, so a long-running server stays small.
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from halfstep.config.sim import SimSwitch
from halfstep.protocol.model import MOTORS, Motor
from halfstep.robots.base import RobotError

# Recent steps kept when not recording everything: enough for a look in logs.
RECENT_STEPS = 1024


@dataclass(frozen=True, slots=True)
class StepRecord:
    motor: Motor
    direction: int
    due_ns: int
    at_ns: int  # when the robot got it

    @property
    def late_ns(self) -> int:
        return self.at_ns - self.due_ns


class SimRobot:
    """A robot in memory; nothing moves but numbers."""

    def __init__(
        self,
        clock_ns: Callable[[], int] | None = None,
        *,
        record: bool = False,
        fail_reinit: str | None = None,
        switches: Sequence[SimSwitch | None] = (),
    ) -> None:
        self._clock_ns = clock_ns
        self.switches = list(switches) + [None] * (len(MOTORS) - len(switches))
        self._record = record
        self.fail_reinit = fail_reinit
        self.positions = [0] * len(MOTORS)
        self.steps_made = 0
        self.late_ns_max = 0
        self.late_ns_total = 0
        self.steps: collections.deque[StepRecord] = collections.deque(
            maxlen=None if record else RECENT_STEPS
        )
        self.idles: list[Motor] = []
        self.idle_all_calls = 0
        self.reinits = 0
        self.opened = False
        self.closed = False

    @property
    def name(self) -> str:
        return "sim"

    def open(self) -> None:
        self.opened = True

    def step(self, motor: Motor, direction: int, due_ns: int) -> None:
        at_ns = self._clock_ns() if self._clock_ns is not None else due_ns
        self.positions[motor] += direction
        self.steps_made += 1
        late = at_ns - due_ns
        self.late_ns_total += late
        self.late_ns_max = max(self.late_ns_max, late)
        self.steps.append(StepRecord(motor, direction, due_ns, at_ns))

    def switch_pressed(self, motor: Motor) -> bool:
        """The simulated switch at ``[motor.N] endstop`` (config/sim.py)."""
        switch = self.switches[motor]
        return switch is not None and switch.pressed(self.positions[motor])

    def idle(self, motor: Motor) -> None:
        if self._record:
            self.idles.append(motor)

    def idle_all(self) -> None:
        self.idle_all_calls += 1

    def reinit(self) -> None:
        if self.fail_reinit is not None:
            raise RobotError(self.fail_reinit)
        self.reinits += 1

    def close(self) -> None:
        self.closed = True
