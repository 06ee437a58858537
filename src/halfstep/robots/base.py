"""The robot interface every driver implements (docs/robots.md).

The step clock calls a driver from one thread only, in this order: ``open``
once, then any number of ``step``, ``idle``, ``stop`` and ``reinit``, then
``close`` once. ``step`` is the hot path: it must do the least it can (one
write of a motor's lines) and never block.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from halfstep.errors import HalfstepError
from halfstep.protocol.model import Motor


class RobotError(HalfstepError):
    """The robot could not do what it was asked; the message says why."""


@runtime_checkable
class Robot(Protocol):
    """A six-motor arm that makes half-steps when told to."""

    @property
    def name(self) -> str:
        """A short name for logs: ``sim``, ``gpio``."""
        ...

    def open(self) -> None:
        """Acquire the hardware. Raises ``RobotError`` with the reason."""
        ...

    def step(self, motor: Motor, direction: int, due_ns: int) -> None:
        """Make one half-step of ``motor`` now: +1 (R) or -1 (L).

        ``due_ns`` is when it was due, on the step clock's time line; drivers
        that need no timing ignore it.
        """
        ...

    def idle(self, motor: Motor) -> None:
        """``motor`` has no step planned: a driver may release its coils."""
        ...

    def stop(self) -> None:
        """Every motor stops at once (emergency and shutdown path). Never raises."""
        ...

    def reinit(self) -> None:
        """The protocol's re-init order (``R!!``). Raises ``RobotError``."""
        ...

    def close(self) -> None:
        """Release the hardware. Safe to call twice. Never raises."""
        ...
