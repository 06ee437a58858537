"""Each motor's lines and the writes that make its half-steps (``GpioRobot``):
ULN2003 coils along the half-step (or full-step) phases, a STEP/DIR driver's
DIR and ENABLE set before a STEP pulse, or no lines at all."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from halfstep.config.gpio import CoilMode

# IN1..IN4 for a 28BYJ-48 on a ULN2003 board.
HALF_STEP_PHASES = (
    (1, 0, 0, 0),
    (1, 1, 0, 0),
    (0, 1, 0, 0),
    (0, 1, 1, 0),
    (0, 0, 1, 0),
    (0, 0, 1, 1),
    (0, 0, 0, 1),
    (1, 0, 0, 1),
)
FULL_STEP_PHASES = ((1, 1, 0, 0), (0, 1, 1, 0), (0, 0, 1, 1), (1, 0, 0, 1))


class MotorLines:
    """One motor's lines; ``write`` is the request's ``set_values``.

    ``stage`` puts one step's values in a batch's writes (``driver.py``'s docstring):
    ``first``, ``second`` (edges whose DIR/ENABLE is in ``first``) and
    ``low`` (after the pulse); it returns the pulse to wait (ns, 0: none).
    ``commit`` follows once the writes are made.
    """

    def step(self, write: Callable[[dict[int, Any]], None], direction: int) -> None:
        raise NotImplementedError

    def stage(
        self, first: dict[int, Any], second: dict[int, Any], low: dict[int, Any], direction: int
    ) -> int:
        return 0

    def commit(self, direction: int) -> None:
        pass

    def present(self, into: dict[int, Any], energised: bool) -> None:
        """Put the values its lines have now in ``into`` (``refresh``)."""

    def release(self, write: Callable[[dict[int, Any]], None]) -> None:
        pass

    def reset(self) -> None:
        pass


class UnwiredLines(MotorLines):
    def step(self, write: Callable[[dict[int, Any]], None], direction: int) -> None:
        pass


class CoilLines(MotorLines):
    def __init__(
        self, offsets: tuple[int, ...], mode: CoilMode, active: Any, inactive: Any
    ) -> None:
        phases = HALF_STEP_PHASES if mode == CoilMode.HALF else FULL_STEP_PHASES
        self._writes = [
            {o: active if bit else inactive for o, bit in zip(offsets, phase, strict=True)}
            for phase in phases
        ]
        self._off = dict.fromkeys(offsets, inactive)
        self._index = 0

    def step(self, write: Callable[[dict[int, Any]], None], direction: int) -> None:
        index = (self._index + direction) % len(self._writes)
        write(self._writes[index])
        self._index = index

    def stage(
        self, first: dict[int, Any], second: dict[int, Any], low: dict[int, Any], direction: int
    ) -> int:
        first.update(self._writes[(self._index + direction) % len(self._writes)])
        return 0

    def commit(self, direction: int) -> None:
        self._index = (self._index + direction) % len(self._writes)

    def present(self, into: dict[int, Any], energised: bool) -> None:
        into.update(self._writes[self._index] if energised else self._off)

    def release(self, write: Callable[[dict[int, Any]], None]) -> None:
        write(self._off)

    def reset(self) -> None:
        self._index = 0


class StepDirLines(MotorLines):
    def __init__(
        self,
        step: int,
        dir_: int,
        enable: int | None,
        *,
        pulse_ns: int,
        values: tuple[Any, Any],
        wait_ns: Callable[[int], None],
    ) -> None:
        active, inactive = values
        self._step_line = step
        self._high = {step: active}
        self._low = {step: inactive}
        self._dir_line = dir_
        self._enable = enable
        self._pulse_ns = pulse_ns
        self._active = active
        self._inactive = inactive
        self._wait_ns = wait_ns
        self._direction = 0  # unknown until the first step
        self._enabled = False

    def _setup(self, direction: int) -> dict[int, Any]:
        """The DIR and ENABLE values to write before the edge (none: empty)."""
        setup: dict[int, Any] = {}
        if direction != self._direction:
            setup[self._dir_line] = self._active if direction > 0 else self._inactive
        if self._enable is not None and not self._enabled:
            setup[self._enable] = self._active
        return setup

    def step(self, write: Callable[[dict[int, Any]], None], direction: int) -> None:
        setup = self._setup(direction)
        if setup:
            write(setup)
            self.commit(direction)
        write(self._high)
        self._wait_ns(self._pulse_ns)
        write(self._low)

    def stage(
        self, first: dict[int, Any], second: dict[int, Any], low: dict[int, Any], direction: int
    ) -> int:
        edges = first
        if direction != self._direction or (self._enable is not None and not self._enabled):
            first.update(self._setup(direction))
            edges = second  # after its DIR/ENABLE, never in the same write
        edges[self._step_line] = self._active
        low[self._step_line] = self._inactive
        return self._pulse_ns

    def commit(self, direction: int) -> None:
        self._direction = direction
        self._enabled = True

    def present(self, into: dict[int, Any], energised: bool) -> None:
        into.update(self._low)  # STEP is low between pulses; DIR and ENABLE stay

    def release(self, write: Callable[[dict[int, Any]], None]) -> None:
        if self._enable is not None and self._enabled:
            write({self._enable: self._inactive})
            self._enabled = False

    def reset(self) -> None:
        self._direction = 0
        self._enabled = False


def spin_ns(duration_ns: int) -> None:
    """Busy-wait: a STEP pulse is a few microseconds, far below any sleep."""
    end = time.perf_counter_ns() + duration_ns
    while time.perf_counter_ns() < end:
        pass
