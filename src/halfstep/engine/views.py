"""The engine's public read API: what the shell may look at, and nothing it may change.

The web panel and the MQTT bridge run small functions against the engine
(through the step clock's ``call``): a status sample, the dead man's
switch's check. They are
typed against ``SessionView`` and ``EngineView``, read-only Protocols that the
``Session`` and the ``Engine`` satisfy, so nothing outside the engine needs
the mutable ``Session`` to look at its state. The views of the current set
and the queue are frozen values.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction
from typing import Protocol

from halfstep.engine.plan import Run
from halfstep.protocol.model import Instruction, InstructionSet, Motor, WaitMode


@dataclass(frozen=True, slots=True)
class InstructionView:
    motor: Motor
    instruction: Instruction
    t0_ns: int
    end_ns: int | None
    ended: bool
    run: Run | None
    # The motor's carry once the instruction completes (H, D moves), if any.
    carry_after: Fraction | None = field(default=None, compare=False)


@dataclass(frozen=True, slots=True)
class SetView:
    index: int
    wait_mode: WaitMode
    instructions: tuple[InstructionView, ...]


@dataclass(frozen=True, slots=True)
class QueuedView:
    """A set waiting in the queue (the queue holds these, so a view is the set itself)."""

    index: int
    wait_mode: WaitMode
    instruction_set: InstructionSet


class EngineView(Protocol):
    """The engine, read only (``Engine`` is one)."""

    def counters(self) -> tuple[int, ...]:
        """Each motor's signed half-step counter at the engine's now."""
        ...

    def plan(self) -> tuple[Run | None, ...]:
        """Each motor's current run, or ``None``."""
        ...

    def positions(self) -> tuple[int, ...]:
        """Each motor's position in half-steps (decisions.md 9)."""
        ...

    def homed(self) -> tuple[bool, ...]:
        """Whether each motor was homed (``HOME HERE``)."""
        ...

    @property
    def idle(self) -> bool:
        """True when the chain is empty."""
        ...

    def current_set(self) -> SetView | None: ...

    @property
    def queue_length(self) -> int: ...

    def queued_sets(self, limit: int | None = None) -> tuple[QueuedView, ...]:
        """The queued sets in order (the first ``limit`` of them)."""
        ...


class SessionView(Protocol):
    """The session, read only (``Session`` is one)."""

    @property
    def engine(self) -> EngineView: ...

    @property
    def fault(self) -> str | None:
        """The robot's fault, while motion is refused until ``R!!``."""
        ...

    @property
    def homing(self) -> bool:
        """Whether a ``HOME`` is under way (engine/homing.py)."""
        ...


__all__ = ["EngineView", "InstructionView", "QueuedView", "SessionView", "SetView"]
