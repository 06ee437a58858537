"""The chain's commands: instructions (``move``, ``jog``, ``stop``, ``to_zero``,
``instruction``), the modifiers that gather them (``cancel``, ``append``,
``merge``) and the special actions (``info``, ``reset_counters``, ``reinit``)."""

from __future__ import annotations

import warnings
from decimal import Decimal

from halfstep.client.builders.shown import (
    as_shown,
    check_instruction,
    shown_instruction,
    type_name,
    validated,
)
from halfstep.client.builders.values import (
    ALL,
    DirectionLike,
    MotorLike,
    Number,
    WaitLike,
    as_decimal,
    as_enum,
    as_motor,
    as_wait,
)
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec
from halfstep.protocol.model import (
    Action,
    ChainModifier,
    Command,
    Instruction,
    InstructionSet,
    Rotation,
    SpecialAction,
    SpecialKind,
    Unit,
    WaitMode,
)

_DIRECTIONS: dict[str | int, Rotation] = {
    "L": Rotation.LEFT,
    "R": Rotation.RIGHT,
    -1: Rotation.LEFT,
    1: Rotation.RIGHT,
}


def instruction(
    motor: MotorLike,
    rotation: Rotation | str,
    unit: Unit | str,
    value: Number = 0,
    period: Number = 1,
    *,
    arm: ArmSpec = DEFAULT_ARM,
) -> Instruction:
    """Any instruction, field by field: ``instruction(0, 'L', 'D', 40)`` is ``0,L,D,40,1``."""
    rotation_ = as_enum(Rotation, rotation, "rotation")
    unit_ = as_enum(Unit, unit, "unit")
    built = Instruction(
        as_motor(motor), rotation_, unit_, as_decimal(value, "value"), as_decimal(period, "period")
    )
    check_instruction(built, arm)
    return shown_instruction(built)


def move(
    motor: MotorLike,
    *,
    steps: Number | None = None,
    degrees: Number | None = None,
    seconds: Number | None = None,
    period: Number = 1,
    arm: ArmSpec = DEFAULT_ARM,
) -> Instruction:
    """Turn one motor (or ``ALL``) by half-steps, degrees or for a time.

    Give exactly one of ``steps``, ``degrees``, ``seconds``. Its sign chooses
    the rotation: positive (or zero) is ``R``, which adds to the motor's
    counter, negative is ``L``. ``move(0, degrees=-40)`` is ``0,L,D,40,1``.
    """
    given = [
        (unit, amount)
        for unit, amount in (
            (Unit.HALF_STEPS, steps),
            (Unit.DEGREES, degrees),
            (Unit.SECONDS, seconds),
        )
        if amount is not None
    ]
    if len(given) != 1:
        raise TypeError(f"move() needs exactly one of steps=, degrees=, seconds=; got {len(given)}")
    unit, amount = given[0]
    what = {Unit.HALF_STEPS: "steps", Unit.DEGREES: "degrees", Unit.SECONDS: "seconds"}[unit]
    signed = as_decimal(amount, what, signed=True)
    rotation = Rotation.LEFT if signed < 0 else Rotation.RIGHT
    built = Instruction(
        as_motor(motor), rotation, unit, signed.copy_abs(), as_decimal(period, "period")
    )
    check_instruction(built, arm)
    return shown_instruction(built)


def jog(
    motor: MotorLike, direction: DirectionLike, period: Number = 1, *, arm: ArmSpec = DEFAULT_ARM
) -> Instruction:
    """Turn without limit until stopped or replaced (unit ``U``): handle with care.

    ``direction`` is ``Rotation.LEFT``/``RIGHT``, ``'L'``/``'R'``, or ``-1``/``+1``
    (the sign convention of ``move``).
    """
    rotation: Rotation | None = None
    if isinstance(direction, Rotation):
        rotation = direction
    elif isinstance(direction, str | int) and not isinstance(direction, bool):
        rotation = _DIRECTIONS.get(direction)
    if rotation is None or rotation not in (Rotation.LEFT, Rotation.RIGHT):
        raise ValueError(
            f"direction must be Rotation.LEFT/RIGHT, 'L'/'R' or -1/+1; got {direction!r}"
        )
    built = Instruction(
        as_motor(motor), rotation, Unit.UNLIMITED, Decimal(0), as_decimal(period, "period")
    )
    check_instruction(built, arm)
    return shown_instruction(built)


def stop(
    motor: MotorLike = ALL, *, seconds: Number | None = None, arm: ArmSpec = DEFAULT_ARM
) -> Instruction:
    """Stop a motor (default: all): ``A,N,U,0,1``; until replaced, or for ``seconds``.

    A timed stop (``N,S``) is a pause: appended between moves, it holds the
    chain for that long.
    """
    if seconds is None:
        built = Instruction(as_motor(motor), Rotation.STOP, Unit.UNLIMITED, Decimal(0), Decimal(1))
    else:
        amount = as_decimal(seconds, "seconds")
        built = Instruction(as_motor(motor), Rotation.STOP, Unit.SECONDS, amount, Decimal(1))
    check_instruction(built, arm)
    return shown_instruction(built)


def to_zero(
    motor: MotorLike = ALL, period: Number = 1, *, arm: ArmSpec = DEFAULT_ARM
) -> Instruction:
    """Back to counter 0, the initial position (``I,U``): ``to_zero()`` is ``A,I,U,0,1``.

    Counter 0 is where the program started (or the last ``C!!``), not a switch:
    homing on switches is the server's ``HOME`` (docs/protocol.md).
    """
    built = Instruction(
        as_motor(motor), Rotation.INITIAL, Unit.UNLIMITED, Decimal(0), as_decimal(period, "period")
    )
    check_instruction(built, arm)
    return shown_instruction(built)


HOME_DEPRECATED = (
    "home() is called to_zero() now: it goes back to counter 0 (rotation I), "
    "which is not homing on switches; home() will be removed in the next release"
)


def home(motor: MotorLike = ALL, period: Number = 1, *, arm: ArmSpec = DEFAULT_ARM) -> Instruction:
    """Deprecated: the old name of ``to_zero`` (it warns, then does the same)."""
    warnings.warn(HOME_DEPRECATED, DeprecationWarning, stacklevel=2)
    return to_zero(motor, period, arm=arm)


Part = Instruction | InstructionSet


def cancel(*parts: Part, wait: WaitLike = WaitMode.WAIT, arm: ArmSpec = DEFAULT_ARM) -> Command:
    """``C!``: drop the current and queued sets; run these instructions now."""
    return _modifier(Action.CANCEL, parts, wait, arm)


def append(*parts: Part, wait: WaitLike = WaitMode.WAIT, arm: ArmSpec = DEFAULT_ARM) -> Command:
    """``A!``: queue these instructions as one set after the others."""
    return _modifier(Action.APPEND, parts, wait, arm)


def merge(*parts: Part, wait: WaitLike = WaitMode.DEFAULT, arm: ArmSpec = DEFAULT_ARM) -> Command:
    """``M!``: add these instructions to the running set (``D`` keeps its wait mode)."""
    return _modifier(Action.MERGE, parts, wait, arm)


def info() -> Command:
    """``I!!``: the six half-step counters; the reply is a ``Counters``."""
    return as_shown(SpecialAction(SpecialKind.INFO))


def reset_counters() -> Command:
    """``C!!``: set every counter to 0; motion goes on."""
    return as_shown(SpecialAction(SpecialKind.COUNTER_RESET))


def reinit() -> Command:
    """``R!!``: stop everything, empty the chain, re-initialise the robot."""
    return as_shown(SpecialAction(SpecialKind.REINIT))


def as_command(item: Command | Part) -> Command:
    """A command as sent: a bare instruction (or set) means ``C!W!``, as on the wire."""
    if isinstance(item, ChainModifier | SpecialAction):
        return item
    if isinstance(item, Instruction | InstructionSet):
        return cancel(item)
    raise TypeError(f"expected a command or an instruction, got {type_name(item)}")


def _modifier(action: Action, parts: tuple[Part, ...], wait: WaitLike, arm: ArmSpec) -> Command:
    name = action.name.lower()
    if not parts:
        raise TypeError(f"{name}() needs at least one instruction")
    instructions: list[Instruction] = []
    for part in parts:
        if isinstance(part, Instruction):
            instructions.append(part)
        elif isinstance(part, InstructionSet):
            instructions.extend(part.instructions)
        else:
            raise TypeError(
                f"{name}() takes instructions (from move, jog, stop, to_zero, instruction), "
                f"got {type_name(part)}"
            )
    command = ChainModifier(action, as_wait(wait), InstructionSet(tuple(instructions)))
    return validated(command, arm)
