"""``--trace``: engine events as readable lines (docs/simulate.md, "Trace").

Each line is ``<seconds> # <what happened>``, so it reads like a comment in a
script and ``grep -v ' # '`` leaves only the replies.

A ramped run (a motor with ``accel``, decisions.md section 8) is described
by its motion's phases instead of one interval: speeding up, cruising,
slowing down, each with its speeds and its number of steps, and where and
when it comes to rest (docs/ramps.md, "In the dry run").
"""

from __future__ import annotations

from collections.abc import Callable
from fractions import Fraction

from halfstep.engine import events
from halfstep.engine.plan import Run
from halfstep.engine.ramp import RampRun
from halfstep.protocol.arm import NS_PER_S, ArmSpec, format_seconds
from halfstep.protocol.formatter import format_instruction, format_set
from halfstep.protocol.model import Motor, WaitMode

_MODES = {WaitMode.WAIT: "wait", WaitMode.NOWAIT: "nowait"}


def _steps(motor: Motor, count: int) -> str:
    unit = "step" if motor is Motor.PLIER else "half-step"
    return f"{count} {unit}{'' if count == 1 else 's'}"


def speed_text(speed_per_ns: Fraction) -> str:
    """A speed in half-steps per ns as half-steps per second, to 3 decimals (truncated)."""
    per_s = speed_per_ns * NS_PER_S
    thousandths = per_s.numerator * 1000 // per_s.denominator
    whole, frac = divmod(thousandths, 1000)
    return f"{whole}.{frac:03d}".rstrip("0").rstrip(".")


def describe_motion(motor: Motor, motion: RampRun) -> str:
    """A ramped run's phases, in words: what the motor does, step by step.

    ``speeding up from 0 to 1000 half-steps/s over 250 half-steps, cruising
    at 1000 half-steps/s for 1500 half-steps, slowing down from 1000
    half-steps/s to rest over 250 half-steps, resting on half-step 2000 of
    the run at 2.500000``. The steps of a phase are those whose instants
    fall in it (a step on a boundary belongs to the phase that ends there);
    speeds are truncated to 3 decimals.
    """
    unit = "steps/s" if motor is Motor.PLIER else "half-steps/s"
    parts: list[str] = []
    before = 0  # steps reached before the phase
    for phase in motion.phases:
        end = phase.u_end
        reached = motion.count if end is None else max(0, end.numerator // end.denominator)
        if motion.count is not None and reached is not None:
            reached = min(reached, motion.count)
        steps = None if reached is None else reached - before
        over = "until stopped" if steps is None else f"over {_steps(motor, steps)}"
        if steps == 0:
            over = "before its next step" if motor is Motor.PLIER else "before its next half-step"
        start = speed_text(phase.v_start)
        v_end = phase.v_end
        if phase.acc == 0:
            what = f"cruising at {start} {unit}"
            over = "until stopped" if steps is None else f"for {_steps(motor, steps)}"
        elif phase.acc > 0:
            assert v_end is not None
            what = f"speeding up from {start} to {speed_text(v_end)} {unit}"
        else:
            assert v_end is not None
            to = "rest" if v_end == 0 else f"{speed_text(v_end)} {unit}"
            what = f"slowing down from {start} {unit} to {to}"
        parts.append(f"{what} {over}")
        before = reached if reached is not None else before
    if motion.count is not None and motion.end_ns is not None:
        word = "step" if motor is Motor.PLIER else "half-step"
        rest = format_seconds(motion.end_ns)
        parts.append(f"resting on {word} {motion.count} of the run at {rest}")
    return ", ".join(parts) if parts else "at rest"


def _run_text(motor: Motor, run: Run) -> str:
    total = "no end" if run.count is None else _steps(motor, run.count)
    direction = "+1" if run.direction > 0 else "-1"
    if run.motion is not None:
        return f"{total} (counter {direction} each), ramped: {describe_motion(motor, run.motion)}"
    every = format_seconds(run.interval_ns)
    return f"{total} (counter {direction} each), one every {every} s"


def _who(motor: Motor, arm: ArmSpec) -> str:
    return f"motor {motor.value} ({arm[motor].name})"


def describe(event: events.Event, arm: ArmSpec) -> str:
    """One event as one line of text, without the time."""
    if isinstance(event, events.SetStarted):
        mode = _MODES.get(event.wait_mode, event.wait_mode.value)
        return f"set {event.set_index} started ({mode}): {format_set(event.instruction_set)}"
    if isinstance(event, events.SetOver):
        return f"set {event.set_index} over: {event.why.value}"
    if isinstance(event, events.InstructionStarted):
        who = _who(event.motor, arm)
        what = format_instruction(event.instruction)
        motion = "no steps" if event.run is None else _run_text(event.motor, event.run)
        until = "until stopped" if event.end_ns is None else f"until {format_seconds(event.end_ns)}"
        return f"  {who} started {what}: {motion}, {until}"
    if isinstance(event, events.InstructionStopped):
        who = _who(event.motor, arm)
        return (
            f"  {who} {event.why.value}: {_steps(event.motor, event.steps)} made, "
            f"counter {event.counter}"
        )
    if isinstance(event, events.QueueDropped):
        plural = "" if event.count == 1 else "s"
        return f"dropped {event.count} queued set{plural}"
    if isinstance(event, events.RampRunStarted):
        who = _who(event.run.motor, arm)
        whose = "slowing to rest" if event.set_index is None else f"set {event.set_index}"
        return f"  {who} run {event.run.run_id} ({whose}): {_run_text(event.run.motor, event.run)}"
    if isinstance(event, events.RampRunOver):
        who = _who(event.run.motor, arm)
        how = "cut" if event.cut else "over"
        return f"  {who} run {event.run.run_id} {how}: {_steps(event.run.motor, event.steps)} made"
    if isinstance(event, events.RunShortened):
        who = _who(event.run.motor, arm)
        steps = _steps(event.run.motor, event.run.count or 0)
        return f"  {who} run {event.run.run_id} cut to {steps} at a soft limit (a correction)"
    assert isinstance(event, events.CountersReset)
    return "counters reset to 0"


def tracer(arm: ArmSpec, write: Callable[[str], object]) -> Callable[[events.Event], None]:
    """A listener for ``Engine`` that writes one trace line per event."""

    def listen(event: events.Event) -> None:
        write(f"{format_seconds(event.t_ns)} # {describe(event, arm)}\n")

    return listen
