"""Motion as descriptions, never as per-step loops (docs/architecture.md).

``plan_instruction`` is what one instruction means for one motor
(docs/protocol.md, section 3): which way it turns, how many half-steps, when
it ends by itself and the carry it leaves. It is pure: the motor's counter and
carry are passed in, and the engine keeps the result. The ``Run`` the engine
makes of it is in ``engine/plan.py``, with the messages drivers receive.
``Intervals`` remembers the step interval an instruction's period gives a
motor, for the engine and the soft limits' walk alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from decimal import Decimal
from fractions import Fraction

from halfstep.protocol.arm import ArmSpec, MotorSpec, round_ratio, seconds_to_ns
from halfstep.protocol.model import Instruction, Motor, Rotation, Unit

NO_CARRY = Fraction(0)

# Intervals remembered at most: frontends use a handful of periods; a client
# that sends every one costs a new computation, never memory.
_MAX_INTERVALS = 1024


class Intervals:
    """Each motor's step interval at a period, remembered (a bounded dict)."""

    __slots__ = ("_arm", "_known")

    def __init__(self, arm: ArmSpec) -> None:
        self._arm = arm
        self._known: dict[tuple[Motor, Decimal], int] = {}

    def of(self, motor: Motor, period: Decimal) -> int:
        """``motor``'s step interval in nanoseconds at ``period``."""
        key = (motor, period)
        interval_ns = self._known.get(key)
        if interval_ns is None:
            if len(self._known) >= _MAX_INTERVALS:
                self._known.clear()
            interval_ns = self._known[key] = self._arm[motor].interval_ns(period)
        return interval_ns


@dataclass(slots=True)  # not frozen: made for every instruction, and frozen costs 1 us more
class Planned:
    """One instruction on one motor, from its start ``t0_ns`` (a value: never changed).

    ``count`` half-steps one ``interval_ns`` apart, the first one interval
    after the start (``None``: no end of its own, unit U; 0: no step).
    ``end_ns`` is when the instruction ends by itself (``None``: never).
    ``carry_after`` is the motor's carry once the instruction completes, for
    moves in H or D; ``None`` leaves the carry as it is.
    """

    direction: int
    count: int | None
    end_ns: int | None
    carry_after: Fraction | None


def plan_instruction(
    instruction: Instruction,
    spec: MotorSpec,
    *,
    t0_ns: int,
    interval_ns: int,
    counter: int,
    carry: Fraction,
) -> Planned:
    """What ``instruction`` does to a motor (``spec``) started at ``t0_ns``.

    ``interval_ns`` is the motor's step interval at the instruction's period,
    ``counter`` and ``carry`` the motor's counter and carry at ``t0_ns``.
    """
    rotation = instruction.rotation
    unit = instruction.unit
    if rotation is Rotation.INITIAL:  # back to 0, the way the counter says
        count = abs(counter)
        return Planned(-1 if counter > 0 else 1, count, t0_ns + count * interval_ns, None)
    direction = 1 if rotation is Rotation.RIGHT else -1
    stop = rotation is Rotation.STOP
    if unit is Unit.UNLIMITED:
        return Planned(direction, 0 if stop else None, None, None)
    if unit is Unit.SECONDS:
        duration_ns = seconds_to_ns(instruction.value)
        count = 0 if stop else duration_ns // interval_ns
        return Planned(direction, count, t0_ns + duration_ns, None)
    # Half-steps as an exact ratio of integers (Fraction arithmetic is the same
    # numbers at several times the cost).
    numerator, denominator = instruction.value.as_integer_ratio()
    if unit is Unit.DEGREES:
        scale = spec.halfsteps_per_degree
        numerator *= scale.numerator
        denominator *= scale.denominator
    if stop:
        return Planned(
            direction, 0, t0_ns + round_ratio(numerator, denominator) * interval_ns, None
        )
    # target = carry + direction * steps; the carry is what rounding leaves.
    target_d = carry.denominator * denominator
    target_n = carry.numerator * denominator + direction * numerator * carry.denominator
    signed = round_ratio(target_n, target_d)
    left = target_n - signed * target_d
    count = abs(signed)
    carry_after = Fraction(left, target_d) if left else NO_CARRY
    return Planned(direction, count, t0_ns + count * interval_ns, carry_after)
