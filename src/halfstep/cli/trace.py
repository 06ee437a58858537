"""``--trace``: engine events as readable lines (docs/simulate.md, "Trace").

Each line is ``<seconds> # <what happened>``, so it reads like a comment in a
script and ``grep -v ' # '`` leaves only the replies.
"""

from __future__ import annotations

from collections.abc import Callable

from halfstep.engine.events import (
    CountersReset,
    Event,
    InstructionStarted,
    InstructionStopped,
    QueueDropped,
    SetOver,
    SetStarted,
)
from halfstep.protocol.arm import ArmSpec, format_seconds
from halfstep.protocol.formatter import format_instruction, format_set
from halfstep.protocol.model import Motor, WaitMode

_MODES = {WaitMode.WAIT: "wait", WaitMode.NOWAIT: "nowait"}


def _steps(motor: Motor, count: int) -> str:
    unit = "step" if motor is Motor.PLIER else "half-step"
    return f"{count} {unit}{'' if count == 1 else 's'}"


def describe(event: Event, arm: ArmSpec) -> str:
    """One event as one line of text, without the time."""
    if isinstance(event, SetStarted):
        mode = _MODES.get(event.wait_mode, event.wait_mode.value)
        return f"set {event.set_index} started ({mode}): {format_set(event.instruction_set)}"
    if isinstance(event, SetOver):
        return f"set {event.set_index} over: {event.why.value}"
    if isinstance(event, InstructionStarted):
        who = f"motor {event.motor.value} ({arm[event.motor].name})"
        what = format_instruction(event.instruction)
        if event.run is None:
            motion = "no steps"
        else:
            total = "no end" if event.run.count is None else _steps(event.motor, event.run.count)
            direction = "+1" if event.run.direction > 0 else "-1"
            every = format_seconds(event.run.interval_ns)
            motion = f"{total} (counter {direction} each), one every {every} s"
        until = "until stopped" if event.end_ns is None else f"until {format_seconds(event.end_ns)}"
        return f"  {who} started {what}: {motion}, {until}"
    if isinstance(event, InstructionStopped):
        who = f"motor {event.motor.value} ({arm[event.motor].name})"
        return (
            f"  {who} {event.why.value}: {_steps(event.motor, event.steps)} made, "
            f"counter {event.counter}"
        )
    if isinstance(event, QueueDropped):
        plural = "" if event.count == 1 else "s"
        return f"dropped {event.count} queued set{plural}"
    assert isinstance(event, CountersReset)
    return "counters reset to 0"


def tracer(arm: ArmSpec, write: Callable[[str], object]) -> Callable[[Event], None]:
    """A listener for ``Engine`` that writes one trace line per event."""

    def listen(event: Event) -> None:
        write(f"{format_seconds(event.t_ns)} # {describe(event, arm)}\n")

    return listen
