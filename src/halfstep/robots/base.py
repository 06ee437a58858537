"""The interfaces robot drivers implement (docs/architecture.md, "Robots").

``Robot`` is what the step clock drives: the engine's plan. A driver is given
plan changes (``RunStarted``, ``RunCut``, ``Halt`` from
``halfstep.engine.plan``) *before* the steps they describe are due, by the
lead it declares (``lead_ns``), and reports every run it ends with the steps
really made (``RunDone``). A driver whose hardware times steps (a
microcontroller) translates runs into its own commands; a driver that must
toggle lines per step is a ``StepDriver`` inside a ``StepTimer``
(``halfstep.robots.steps``), which does the per-step timing for it.

The step process calls a ``Robot`` from its one thread only, in this order:
``open`` once; then any number of ``execute``, ``poll`` (at ``next_wake_ns``,
or when one of ``fds()`` is readable), ``halt`` and ``reinit``; then
``close`` once. Every call but ``halt`` and ``close`` may raise
``RobotError``: the step process then stops every motor and reports a fault
that clients see until ``R!!`` recovers it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

from halfstep.engine.plan import PlanChange, RunDone
from halfstep.errors import HalfstepError
from halfstep.protocol.model import Motor


class RobotError(HalfstepError):
    """The robot could not do what it was asked; the message says why."""


@runtime_checkable
class Robot(Protocol):
    """A six-motor arm that executes the engine's plan."""

    @property
    def name(self) -> str:
        """A short name for logs: ``sim``, ``gpio``."""
        ...

    @property
    def lead_ns(self) -> int:
        """The least time ahead of a step that its plan change must arrive."""
        ...

    @property
    def max_step_rate(self) -> int:
        """Half-steps a second, all motors together, the driver keeps up with."""
        ...

    @property
    def reinit_timeout_ns(self) -> int:
        """The longest ``reinit`` (or ``open``) may take: reconnecting to a
        board, restarting its firmware. The step process is not taken for hung
        meanwhile, and start-up waits this long on top of its own allowance.
        0 for a driver whose re-init is instant."""
        ...

    def fds(self) -> Sequence[int]:
        """File descriptors whose input ``poll`` must handle (a serial port)."""
        ...

    def open(self) -> None:
        """Acquire the hardware. Raises ``RobotError`` with the reason."""
        ...

    def execute(self, changes: Sequence[PlanChange], now_ns: int) -> list[RunDone]:
        """Take plan changes, in order; return the runs they ended."""
        ...

    def poll(self, now_ns: int) -> list[RunDone]:
        """Do what is due by ``now_ns``; return the runs that ended.

        A driver may do a bounded part of what is due and ask to be called
        again at once (``next_wake_ns() <= now``): the step process checks its
        pipe between calls, so no amount of work keeps it deaf.
        """
        ...

    def next_wake_ns(self) -> int | None:
        """When ``poll`` next has something to do, or ``None``."""
        ...

    def halt(self) -> list[RunDone]:
        """Every motor stops at once (emergency and shutdown path). Never raises."""
        ...

    def reinit(self) -> None:
        """The protocol's re-init order (``R!!``). Raises ``RobotError``."""
        ...

    def close(self) -> None:
        """Release the hardware. Safe to call twice. Never raises."""
        ...


@runtime_checkable
class SwitchedDriver(Protocol):
    """A ``StepDriver`` with homing switches (the simulation, GPIO inputs).

    The ``StepTimer`` asks after each step of a homing run, and as one comes
    up; it must be as quick as ``step`` (a level already read, or one read of
    a line) and never block.
    """

    def switch_pressed(self, motor: Motor) -> bool:
        """Whether ``motor``'s switch is pressed now (``False``: it has none)."""
        ...


@runtime_checkable
class BatchDriver(Protocol):
    """A ``StepDriver`` that makes several motors' half-steps in one write
    (GPIO lines: one request's ``set_values`` for all their lines).

    The ``StepTimer`` calls ``step_batch`` instead of ``step``: with every
    step due at a wake-up (a ramp's speed-up from rest makes the motors
    started together step at the very same instants), so the last of them is
    not later than the first by the other writes. Between wake-ups it tells
    the driver what the next one will be (``prepare_batch``), so the work of
    choosing the lines is done before the steps are due, not after.
    """

    def prepare_batch(self, steps: Sequence[tuple[Motor, int, int]]) -> None:
        """The next ``step_batch`` is likely to be given this very list:
        choose its lines now. A hint only: any other call of the driver
        (``step``, ``idle``, ``reinit``...) but ``refresh`` forgets it.
        Never writes."""
        ...

    def step_batch(self, steps: Sequence[tuple[Motor, int, int]]) -> None:
        """Make each ``(motor, direction, due_ns)`` half-step now, together.

        Each motor appears once at most. Every step is made as ``step`` would
        make it (a STEP/DIR driver's DIR set before its STEP edge, its pulse
        width kept). If it raises ``RobotError``, which of the steps were
        made is not known.
        """
        ...

    def refresh(self, motors: Sequence[Motor]) -> None:
        """Write the lines of ``motors`` again as they are: no line changes,
        no step. The step process calls it (``StepTimer.warm``) after a sleep,
        as it begins to spin to the next wake-up, so that the calls that
        wake-up's write makes are warm. Forgets nothing ``prepare_batch``
        chose."""
        ...


@runtime_checkable
class Warming(Protocol):
    """A robot that can warm the path of its next write ahead (``StepTimer``):
    the step process calls ``warm`` instead of ``poll`` after a sleep, as its
    spin to the next wake-up begins."""

    def warm(self, now_ns: int) -> list[RunDone]:
        """``poll(now_ns)``, and whatever makes the next write's calls warm
        without changing a line."""
        ...


@runtime_checkable
class Progress(Protocol):
    """A robot that can say, at any time, how many steps each of its runs not
    over yet has made (``StepTimer``): its step process reports it with each
    heartbeat, so a server that loses the process knows where it stood."""

    def progress(self) -> dict[int, int]:
        """Run id -> steps made so far, for every run not over yet."""
        ...


@runtime_checkable
class StepDriver(Protocol):
    """Motors that make one half-step when told (GPIO lines, the simulation).

    A ``StepTimer`` calls it at each step's due time, from one thread, in
    this order: ``open`` once, then any number of ``step``, ``idle``,
    ``idle_all`` and ``reinit``, then ``close`` once. ``step`` is the hot path:
    it must do the least it can (one write of a motor's lines) and never
    block.
    """

    @property
    def name(self) -> str: ...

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

    def idle_all(self) -> None:
        """No more steps are coming for now (every motor halted). Never raises."""
        ...

    def reinit(self) -> None:
        """The protocol's re-init order (``R!!``). Raises ``RobotError``."""
        ...

    def close(self) -> None:
        """Release the hardware. Safe to call twice. Never raises."""
        ...
