"""A run of the plan on one axis, and what every axis shares (pure).

``RunState`` is one run as the axis keeps it: the plan's ``Run``, how far a
cut has lowered it, and its steps on the MCU's clock (``fitting.RunTicks``)
once its first segment is sent. ``AxisContext`` is what the axes share: the
MCU's clock (``ClockSync``), the link (``send``), the reports and the
settings that time a stop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from halfstep.engine.plan import Run, RunDone
from halfstep.robots.klipper.clocksync import ClockSync
from halfstep.robots.klipper.fitting import RampTicks, RunTicks
from halfstep.robots.klipper.report import Reports

MS = 1_000_000
U32 = 1 << 32
# Anything the MCU is told to do at a tick is sent at least this far ahead
# of it, plus twice the round trip measured: a timer the MCU is given in the
# past shuts it down ("Timer too close"), and Klipper's Linux MCU on a loaded
# machine took commands up to ~1 ms late here.
SEND_MARGIN_NS = 400_000


class Send(Protocol):
    """Queue one command to the MCU, by its name in the data dictionary."""

    def __call__(self, name: str, /, **values: int) -> None: ...


class Stall(Exception):
    """The host fell too far behind a motor: the fault is filed."""


@dataclass(slots=True)
class AxisContext:
    """What the axes share: the MCU's clock and link, the settings, the reports."""

    sync: ClockSync
    send: Send
    reports: Reports
    deadman_ns: int
    queue_ns: int
    rtt_ns: Callable[[], int]  # the link's round trip, as measured now
    max_err_ticks: int = 1
    ramp_error_ns: int = 25_000  # a ramped run's steps: never late, at most this early

    def margin_ns(self) -> int:
        return SEND_MARGIN_NS + 2 * self.rtt_ns()


@dataclass(slots=True)
class RunState:
    """A run of the plan on one axis, and what of it is on the MCU."""

    run: Run
    sign: int  # +1 if a step moves the MCU's position up (DIR pin 1)
    dir_value: int  # the DIR pin for this run
    limit: int | None  # as last told: a cut lowers it
    ticks: RunTicks | RampTicks | None = None  # on the MCU's clock, from its first segment on
    shifted_ns: int = 0
    halted: bool = False
    cut: bool = False  # a RunCut named it: a stop of its motor ends it
    # A homing run (RunStarted.to_switch): the MCU's endstop stops it at the switch.
    to_switch: bool = False
    sensed: bool = False  # the endstop was armed for it: its end is asked of the trsync
    sense_ticks: int = 0  # how long after a step the endstop has surely sampled it
    at_switch: bool = False  # the endstop stopped it

    @property
    def queued(self) -> int:
        """Steps sent to the MCU."""
        return self.ticks.queued if self.ticks is not None else 0

    @property
    def over_when_stopped(self) -> bool:
        """Whether a stop of the motor ends this run (rather than pausing it)."""
        return (
            self.halted
            or self.cut
            or self.at_switch
            or (self.limit is not None and self.queued >= self.limit)
        )

    def tick_of(self, k: int) -> int:
        """The tick of step ``k`` as queued (``k`` <= ``queued``)."""
        assert self.ticks is not None
        return self.ticks.tick_of(k)

    def made_by(self, tick: int) -> int:
        """Steps of this run queued at or before ``tick``."""
        return self.ticks.made_by(tick) if self.ticks is not None else 0

    def truncate(self, made: int) -> None:
        """Forget what was queued past ``made`` steps (the MCU dropped it)."""
        if self.ticks is not None:
            self.ticks.truncate(made)

    def due_by(self, now_ns: int) -> int:
        """Steps due by ``now_ns`` within the limit (an unwired motor's count)."""
        made = self.run.steps_until(now_ns)
        return made if self.limit is None else min(made, self.limit)

    def done(self, steps: int, error_bound: int | None = 0) -> RunDone:
        """The run is over with ``steps`` made (``error_bound``: how far off that may be)."""
        run = self.run
        return RunDone(run.run_id, run.motor, run.direction, steps, error_bound, self.at_switch)


__all__ = ["MS", "SEND_MARGIN_NS", "U32", "AxisContext", "RunState", "Send", "Stall"]
