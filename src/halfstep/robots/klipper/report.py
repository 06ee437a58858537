"""What a microcontroller driver owes the step process: runs over, and a fault.

The klipper driver and the avr one both keep one. Every part of the driver
(the link, each axis) files here; the driver hands
the runs over on its next call and raises the fault as a ``RobotError``
(the robot contract, robots/base.py: ``execute`` or ``poll`` raises it, then
``halt`` reports every run with the steps really made). Pure: no clock, no
port.
"""

from __future__ import annotations

from collections.abc import Iterable

from halfstep.engine.plan import RunDone
from halfstep.robots.base import RobotError


class Reports:
    """The runs over and not yet handed over, and the fault if there is one."""

    def __init__(self) -> None:
        self.fault: str | None = None
        self._done: list[RunDone] = []

    @property
    def pending(self) -> bool:
        """Whether there are runs to hand over."""
        return bool(self._done)

    def add(self, done: RunDone) -> None:
        self._done.append(done)

    def extend(self, done: Iterable[RunDone]) -> None:
        self._done.extend(done)

    def take(self) -> list[RunDone]:
        """The runs over since the last call, in the order they ended."""
        done, self._done = self._done, []
        return done

    def check(self) -> None:
        """Raise the fault, if there is one (it stays until ``clear``)."""
        if self.fault is not None:
            raise RobotError(self.fault)

    def clear(self) -> None:
        self.fault = None


__all__ = ["Reports"]
