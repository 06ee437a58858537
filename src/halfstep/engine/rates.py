"""The step-rate limit: the step rate a command asks for, beside the one a robot declares.

The ``Session`` refuses a set that would ask more half-steps a second than
the robot keeps up with (``ERR too fast``). Its ``StepRateLimit`` owns that
check (which motors count, at what interval, its wording), and the
functions below are its exact sums. It is apart from the session because
it is one question with its own arithmetic, asked of the engine as it
stands before a chain modifier is taken. Engine-internal and pure.

A set does not always run alone: with ramps (decisions.md 8) a motor is
never stopped dead by the chain, so a set that starts at once (a cancel's,
or one queued or merged onto an empty chain) runs with the ramped motors
still slowing to rest from a stop, at first at the rate they slow from
(``with_slowing``; docs/protocol.md 10.5).
"""

from __future__ import annotations

from collections.abc import Sequence
from fractions import Fraction
from typing import TYPE_CHECKING

from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.model import MOTORS, Action, Rotation, Unit
from halfstep.protocol.replies import Error

if TYPE_CHECKING:  # names for the annotations only
    from halfstep.engine.engine import Engine
    from halfstep.engine.plan import Run
    from halfstep.protocol.model import ChainModifier, Instruction, InstructionSet, Motor


class StepRateLimit:
    """The limit a robot declares (``None``: none), checked on each chain
    modifier before the engine takes it."""

    def __init__(self, arm: ArmSpec, limit: int | None) -> None:
        self.limit = limit
        # When every motor at its fastest fits the limit (the usual case: 6,000
        # of 100,000 half-steps a second), no line can break it: no check.
        self._checked = limit is not None and arm_rate(arm) > limit

    def refusal(self, engine: Engine, command: ChainModifier) -> Error | None:
        """The ``ERR too fast`` of ``command`` taken now, ``None`` if it fits."""
        limit = self.limit
        if limit is None or not self._checked:
            return None
        intervals = set_intervals(command.instruction_set, engine.arm)
        if not intervals:
            return None  # a set that moves nothing (a stop) only slows motors down
        under_way = [run for run in engine.plan() if run is not None]
        if command.action is Action.MERGE and not engine.idle:
            # Motors the set leaves alone go on beside it; a ramped motor it
            # takes over goes on from the speed it has (decisions.md 8: it
            # slows to rest from it, or changes speed at A).
            taken = {m for i in command.instruction_set.instructions for m in i.motors}
            intervals += [run.interval_ns for run in under_way if run.motor not in taken]
            slowing = [r for r in under_way if r.motor in taken and engine.motion(r.motor)]
        elif command.action is Action.CANCEL or engine.idle:
            # It starts now, beside the ramped motors still slowing to rest.
            slowing = [r for r in under_way if engine.motion(r.motor)]
        else:
            slowing = []  # queued: it starts when what is under way has ended
        intervals = with_slowing(intervals, command.instruction_set, engine.arm, slowing)
        rate = rate_over(intervals, limit)
        return None if rate is None else _too_fast_error(rate, limit)


def _moves(instruction_rotation: Rotation, unit: Unit, value: object) -> bool:
    """Whether an instruction can make steps (a conservative reading)."""
    if instruction_rotation is Rotation.STOP:
        return False
    return not (unit in (Unit.HALF_STEPS, Unit.DEGREES) and value == 0)


def set_intervals(instruction_set: InstructionSet, arm: ArmSpec) -> list[int]:
    """The step interval of each motor this set can make step, in nanoseconds."""
    return [
        arm[motor].interval_ns(instruction.period)
        for instruction in instruction_set.instructions
        if _moves(instruction.rotation, instruction.unit, instruction.value)
        for motor in instruction.motors
    ]


def instruction_interval(instruction: Instruction, motor: Motor, arm: ArmSpec) -> int | None:
    """The step interval ``instruction`` counts at for ``motor`` in ``set_intervals``
    (``None``: it counts none, it makes no step of its own)."""
    if not _moves(instruction.rotation, instruction.unit, instruction.value):
        return None
    return arm[motor].interval_ns(instruction.period)


def with_slowing(
    intervals: list[int], instruction_set: InstructionSet, arm: ArmSpec, slowing: Sequence[Run]
) -> list[int]:
    """``intervals`` (the set's, ``set_intervals``) with each ramped motor
    still moving when the set starts (``slowing``: its run under way, whose
    interval is the rate it slows from): one the set gives nothing that
    moves slows to rest from that rate; one it gives a move goes on from the
    speed it has (slowing first the other way, changing speed at A its way),
    counted at the faster of that rate and its new one."""
    for run in slowing:
        fastest = run.interval_ns
        for instruction in instruction_set.instructions:
            if run.motor in instruction.motors:
                new = instruction_interval(instruction, run.motor, arm)
                if new is not None:
                    intervals.remove(new)  # one of equal intervals is as good as another
                    fastest = min(fastest, new)
        intervals.append(fastest)
    return intervals


def arm_rate(arm: ArmSpec) -> Fraction:
    """Half-steps a second of every motor at once at its fastest (period 1): no
    set, merged or not, can ask for more (a period is 1 or more)."""
    return sum(
        (Fraction(1_000_000_000, arm[motor].interval_ns(Fraction(1))) for motor in MOTORS),
        Fraction(0),
    )


def rate_over(intervals: Sequence[int], limit: int) -> Fraction | None:
    """Half-steps a second that motors stepping at ``intervals`` make together,
    if more than ``limit``; ``None`` if they fit.

    Exact: a float sum decides only when it is clearly on one side (its error
    is below one part in 10^12), the exact sum otherwise and for the reply.
    """
    approx = sum(1e9 / interval for interval in intervals)
    if approx < limit * (1 - 1e-9):
        return None
    rate = sum((Fraction(1_000_000_000, interval) for interval in intervals), Fraction(0))
    return rate if rate > limit else None


def _too_fast_error(rate: Fraction, limit: int) -> Error:
    return Error(
        f"too fast: this would make {float(rate):,.0f} half-steps a second in all; "
        f"this robot's step clock keeps up with {limit:,} (slow it with a larger "
        "period, or move fewer motors at once)"
    )


__all__ = [
    "StepRateLimit",
    "arm_rate",
    "instruction_interval",
    "rate_over",
    "set_intervals",
    "with_slowing",
]
