"""Typed commands from plain Python arguments, so a frontend never formats a line.

Two kinds of builder (docs/client.md, "Builders"):

- instruction builders, ``move``, ``jog``, ``stop``, ``home`` and the general
  ``instruction``, return one ``Instruction`` (``motor,rotation,unit,value,period``);
- command builders, ``cancel``, ``append`` and ``merge``, gather instructions
  into a ``ChainModifier``; ``info``, ``reset_counters`` and ``reinit`` return
  the special actions.

A client sends a bare ``Instruction`` as the protocol reads a bare instruction
set: ``C!W!`` (``cancel``). Every builder validates what it builds with
``halfstep.protocol.check`` against an ``ArmSpec`` (the default arm unless one
is passed), so an ``Instruction`` or command from here is one the parser would
accept; the server, with its own configuration, stays the final judge.

Numbers may be ``int``, ``str`` (a plain decimal such as ``"5.25"``),
``Decimal`` or ``Fraction`` (one with an exact decimal form). A ``float`` is
taken at its ``repr``, through ``Decimal(repr(x))``: ``0.1`` means exactly
``0.1``, what was typed, never the binary value ``0.1000000000000000055...``.
``nan`` and the infinities are refused. Trailing zeros after the point are
dropped, so the line is the shortest exact one (``40.0`` is sent as ``40``).
Bad arguments raise ``TypeError`` (wrong kind of value, wrong combination of
arguments) or ``ValueError`` (right kind, bad value), saying which argument.

What a builder returns shows the line it stands for: ``str(move(0, degrees=-40))``
is ``0,L,D,40,1`` and ``repr(cancel(...))`` is ``Chain('C!W!0,L,D,40,1')``,
not a dump of fields. These are subclasses of the protocol's classes that
change only that: equal to (and hashed as) the parser's object for the same
line.
"""

from __future__ import annotations

import dataclasses
import math
import re
import warnings
from abc import abstractmethod
from collections.abc import Iterable
from decimal import Decimal
from fractions import Fraction
from typing import Any, ClassVar, Generic, TypeVar

from halfstep.errors import ProtocolError
from halfstep.protocol import check
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec
from halfstep.protocol.formatter import format_command, format_instruction
from halfstep.protocol.model import (
    ALL_MOTORS,
    MOTORS,
    Action,
    AllMotors,
    ChainModifier,
    Command,
    Instruction,
    InstructionSet,
    Motor,
    MotorSelector,
    Rotation,
    SpecialAction,
    SpecialKind,
    Unit,
    WaitMode,
)
from halfstep.protocol.words import HomeHere, HomeSwitch, StatusQuery, format_word

__all__ = [
    "ALL",
    "CommandMethods",
    "MotorLike",
    "Number",
    "append",
    "as_command",
    "as_decimal",
    "as_motor",
    "cancel",
    "home",
    "home_here",
    "home_switches",
    "info",
    "instruction",
    "jog",
    "merge",
    "move",
    "reinit",
    "reset_counters",
    "status",
    "stop",
]

ALL = ALL_MOTORS

Number = int | str | Decimal | Fraction | float
MotorLike = Motor | AllMotors | int | str
WaitLike = WaitMode | str
E = TypeVar("E", Rotation, Unit)
DirectionLike = Rotation | str | int

_PLAIN = re.compile(r"[0-9]+(?:\.[0-9]*)?|\.[0-9]+")
_SIGNED = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)")
_MOTOR_CHARS: dict[str, MotorSelector] = {m.char: m for m in Motor} | {"A": ALL_MOTORS}
_WAIT_CHARS = {w.value: w for w in WaitMode}
_DIRECTIONS: dict[str | int, Rotation] = {
    "L": Rotation.LEFT,
    "R": Rotation.RIGHT,
    -1: Rotation.LEFT,
    1: Rotation.RIGHT,
}


# -- what builders return: the protocol's classes, shown as their line --------


class _Shown:
    """``str`` is the protocol line, ``repr`` names it; equality and hash are the base's.

    The base dataclass compares only objects of its exact class, so a built
    object and the parser's one for the same line would differ: ``__eq__``
    and ``__hash__`` compare the fields instead, as the base does.
    """

    __slots__ = ()
    _kind: ClassVar[str]
    _base: ClassVar[type]

    def _fields(self) -> tuple[Any, ...]:
        return tuple(getattr(self, field.name) for field in dataclasses.fields(self._base))

    def __str__(self) -> str:
        if isinstance(self, Instruction):
            return format_instruction(self)
        assert isinstance(self, ChainModifier | SpecialAction)
        return format_command(self)

    def __repr__(self) -> str:
        return f"{self._kind}({str(self)!r})"

    def __eq__(self, other: object) -> bool:
        if isinstance(other, self._base):
            return self._fields() == tuple(
                getattr(other, field.name) for field in dataclasses.fields(self._base)
            )
        return NotImplemented

    def __hash__(self) -> int:
        return hash(self._fields())


class _BuiltInstruction(_Shown, Instruction):
    __slots__ = ()
    _kind = "Instruction"
    _base = Instruction


class _BuiltChain(_Shown, ChainModifier):
    __slots__ = ()
    _kind = "Chain"
    _base = ChainModifier


class _BuiltSpecial(_Shown, SpecialAction):
    __slots__ = ()
    _kind = "Special"
    _base = SpecialAction


def _shown(command: Command) -> Command:
    """``command`` as a builder returns it (see ``_Shown``)."""
    if isinstance(command, _Shown):
        return command
    if isinstance(command, ChainModifier):
        return _BuiltChain(command.action, command.wait_mode, command.instruction_set)
    return _BuiltSpecial(command.kind)


def _shown_instruction(built: Instruction) -> Instruction:
    return _BuiltInstruction(built.motor, built.rotation, built.unit, built.value, built.period)


def _type_name(value: object) -> str:
    """The public class name of ``value`` for a message: a built command's is the protocol's."""
    return value._base.__name__ if isinstance(value, _Shown) else type(value).__name__


# -- values ---------------------------------------------------------------


def as_motor(value: MotorLike) -> MotorSelector:
    """A motor selector from ``Motor``, ``ALL``, an int 0-5, or ``'0'``-``'5'``/``'A'``."""
    if isinstance(value, Motor | AllMotors):
        return value
    if isinstance(value, bool):
        raise TypeError(f"motor must be a Motor, an int 0-5 or one of '0'-'5', 'A'; got {value!r}")
    if isinstance(value, int):
        if 0 <= value <= 5:
            return Motor(value)
        raise ValueError(f"motor must be 0 to 5 (or 'A' for all motors), got {value}")
    if isinstance(value, str):
        selector = _MOTOR_CHARS.get(value)
        if selector is None:
            raise ValueError(f"motor must be one of '0'-'5' or 'A', got {value!r}")
        return selector
    raise TypeError(
        f"motor must be a Motor, an int 0-5 or one of '0'-'5', 'A'; got {type(value).__name__}"
    )


def as_decimal(value: Number, what: str = "value", *, signed: bool = False) -> Decimal:
    """``value`` as an exact, finite ``Decimal`` (see the module's note on floats).

    Unless ``signed``, the number must not be negative. The result has no
    trailing zeros after the point and no negative zero.
    """
    if isinstance(value, bool):
        raise TypeError(f"{what} must be a number, got {value!r}")
    if isinstance(value, int):
        result = Decimal(value)
    elif isinstance(value, Decimal):
        if not value.is_finite():
            raise ValueError(f"{what} must be a finite number, got {value!r}")
        result = value
    elif isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{what} must be a finite number, got {value!r}")
        result = Decimal(repr(value))
    elif isinstance(value, Fraction):
        result = _fraction(value, what)
    elif isinstance(value, str):
        if not (_SIGNED if signed else _PLAIN).fullmatch(value):
            kind = "a decimal number like '-5.25'" if signed else "a plain decimal like '5.25'"
            raise ValueError(f"{what} must be {kind}, got {value!r}")
        result = Decimal(value)
    else:
        raise TypeError(
            f"{what} must be an int, str, Decimal, Fraction or float, got {type(value).__name__}"
        )
    if result < 0 and not signed:
        raise ValueError(f"{what} must not be negative, got {value!r}")
    return _shortest(result)


def _fraction(value: Fraction, what: str) -> Decimal:
    """An exact decimal for ``value``, if it has one (denominator 2^a * 5^b)."""
    denominator = value.denominator
    twos = fives = 0
    while denominator % 2 == 0:
        denominator //= 2
        twos += 1
    while denominator % 5 == 0:
        denominator //= 5
        fives += 1
    if denominator != 1:
        raise ValueError(
            f"{what} {value} has no exact decimal form; round it first, e.g. round(x, 6)"
        )
    places = max(twos, fives)
    scaled = value.numerator * 10**places // value.denominator
    return Decimal(f"{scaled}E-{places}")


def _shortest(value: Decimal) -> Decimal:
    """Drop trailing zeros after the point and the sign of zero, exactly."""
    text = format(value.copy_abs() if value == 0 else value, "f")
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return Decimal(text)


def _wait(value: WaitLike) -> WaitMode:
    if isinstance(value, WaitMode):
        return value
    if isinstance(value, str) and value in _WAIT_CHARS:
        return _WAIT_CHARS[value]
    raise ValueError(f"wait must be a WaitMode or one of 'W', 'N', 'D'; got {value!r}")


def _validated(command: ChainModifier | SpecialAction, arm: ArmSpec) -> Command:
    """``command`` as the parser reads it, or a ``ValueError`` quoting the line."""
    try:
        return _shown(check(command, arm))
    except ProtocolError as error:
        line = format_command(command)
        shown = line if len(line) <= 80 else line[:77] + "..."
        raise ValueError(f"invalid command {shown!r}: {error.message}") from None


# -- instructions ---------------------------------------------------------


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
    rotation_ = _enum(Rotation, rotation, "rotation")
    unit_ = _enum(Unit, unit, "unit")
    built = Instruction(
        as_motor(motor), rotation_, unit_, as_decimal(value, "value"), as_decimal(period, "period")
    )
    _check_instruction(built, arm)
    return _shown_instruction(built)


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
    _check_instruction(built, arm)
    return _shown_instruction(built)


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
    _check_instruction(built, arm)
    return _shown_instruction(built)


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
    _check_instruction(built, arm)
    return _shown_instruction(built)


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
    _check_instruction(built, arm)
    return _shown_instruction(built)


HOME_DEPRECATED = (
    "home() is called to_zero() now: it goes back to counter 0 (rotation I), "
    "which is not homing on switches; home() will be removed in the next release"
)


def home(motor: MotorLike = ALL, period: Number = 1, *, arm: ArmSpec = DEFAULT_ARM) -> Instruction:
    """Deprecated: the old name of ``to_zero`` (it warns, then does the same)."""
    warnings.warn(HOME_DEPRECATED, DeprecationWarning, stacklevel=2)
    return to_zero(motor, period, arm=arm)


# -- the server's words (docs/protocol.md 1.4) ---------------------------------

MotorsLike = MotorLike | Iterable[MotorLike] | None


def _motors(motors: MotorsLike, what: str) -> tuple[Motor, ...] | None:
    """Motors named once each, in order (``None`` or ``ALL``: every one)."""
    if motors is None or isinstance(motors, AllMotors) or motors == "A":
        return None
    if isinstance(motors, Motor | int | str):
        items: list[MotorLike] = [motors]
    elif isinstance(motors, Iterable):
        items = list(motors)
    else:
        items = [motors]  # as_motor says what it expected
    named: list[Motor] = []
    for item in items:
        motor = as_motor(item)
        if not isinstance(motor, Motor):
            raise ValueError(f"{what}: name motors 0 to 5, or none for all of them")
        if motor in named:
            raise ValueError(f"{what}: motor {motor.value} is named twice")
        named.append(motor)
    if not named:
        raise ValueError(f"{what}: name at least one motor, or none (None) for all of them")
    return tuple(named)


def home_switches(motors: MotorsLike = None) -> str:
    """The line ``HOME`` (every motor with a switch) or ``HOME 1,2``: homing
    on switches; its reply comes once every motor is homed, or an ``ERR``."""
    return format_word(HomeSwitch(_motors(motors, "home_switches")))


def home_here(motors: MotorsLike = None) -> str:
    """The line ``HOME HERE`` or ``HOME HERE 1,2``: the motors are homed where
    they stand (their position set to ``home_position``)."""
    named = _motors(motors, "home_here")
    return format_word(HomeHere(MOTORS if named is None else named))


def status() -> str:
    """The line ``STATUS``; its reply is a ``Status`` (fields by name: ``get``)."""
    return format_word(StatusQuery())


def _enum(kind: type[E], value: object, what: str) -> E:
    if isinstance(value, kind):
        return value
    choices = ", ".join(repr(member.value) for member in kind)
    if isinstance(value, str):
        for member in kind:
            if member.value == value:
                return member
    raise ValueError(f"{what} must be a {kind.__name__} or one of {choices}; got {value!r}")


def _check_instruction(built: Instruction, arm: ArmSpec) -> None:
    _validated(ChainModifier(Action.CANCEL, WaitMode.WAIT, InstructionSet((built,))), arm)


# -- commands -------------------------------------------------------------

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
    return _shown(SpecialAction(SpecialKind.INFO))


def reset_counters() -> Command:
    """``C!!``: set every counter to 0; motion goes on."""
    return _shown(SpecialAction(SpecialKind.COUNTER_RESET))


def reinit() -> Command:
    """``R!!``: stop everything, empty the chain, re-initialise the robot."""
    return _shown(SpecialAction(SpecialKind.REINIT))


def as_command(item: Command | Part) -> Command:
    """A command as sent: a bare instruction (or set) means ``C!W!``, as on the wire."""
    if isinstance(item, ChainModifier | SpecialAction):
        return item
    if isinstance(item, Instruction | InstructionSet):
        return cancel(item)
    raise TypeError(f"expected a command or an instruction, got {_type_name(item)}")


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
                f"got {_type_name(part)}"
            )
    command = ChainModifier(action, _wait(wait), InstructionSet(tuple(instructions)))
    return _validated(command, arm)


# -- the builders as client methods -----------------------------------------

R = TypeVar("R")


class CommandMethods(Generic[R]):
    """The builders as methods that send what they build (both clients have them).

    ``R`` is what sending returns: a ``Reply`` for the blocking client, an
    awaitable of one for the asyncio client. Instruction builders are sent as
    ``cancel`` (``C!W!``), the protocol's default.
    """

    arm: ArmSpec = DEFAULT_ARM

    @abstractmethod
    def _submit(self, command: Command) -> R: ...

    def move(
        self,
        motor: MotorLike,
        *,
        steps: Number | None = None,
        degrees: Number | None = None,
        seconds: Number | None = None,
        period: Number = 1,
    ) -> R:
        """Send ``cancel(move(...))``: see ``builders.move``."""
        built = move(
            motor, steps=steps, degrees=degrees, seconds=seconds, period=period, arm=self.arm
        )
        return self._submit(cancel(built, arm=self.arm))

    def jog(self, motor: MotorLike, direction: DirectionLike, period: Number = 1) -> R:
        """Send ``cancel(jog(...))``: turn without limit until stopped."""
        return self._submit(cancel(jog(motor, direction, period, arm=self.arm), arm=self.arm))

    def stop(self, motor: MotorLike = ALL, *, seconds: Number | None = None) -> R:
        """Cancel everything and stop: ``C!W!A,N,H,0,1`` by default, the chain then empty.

        With ``seconds``, ``cancel(stop(motor, seconds=s))``: hold still that
        long. Never ``A,N,U,0,1``, whose set would never end (docs/protocol.md 5.1).
        """
        if seconds is None:
            halt = instruction(motor, Rotation.STOP, Unit.HALF_STEPS, arm=self.arm)
            return self._submit(cancel(halt, arm=self.arm))
        return self._submit(cancel(stop(motor, seconds=seconds, arm=self.arm), arm=self.arm))

    def to_zero(self, motor: MotorLike = ALL, period: Number = 1) -> R:
        """Send ``cancel(to_zero(...))``: back to counter 0."""
        return self._submit(cancel(to_zero(motor, period, arm=self.arm), arm=self.arm))

    def home(self, motor: MotorLike = ALL, period: Number = 1) -> R:
        """Deprecated: the old name of ``to_zero`` (it warns, then does the same)."""
        warnings.warn(HOME_DEPRECATED, DeprecationWarning, stacklevel=2)
        return self.to_zero(motor, period)

    def cancel(self, *parts: Part, wait: WaitLike = WaitMode.WAIT) -> R:
        return self._submit(cancel(*parts, wait=wait, arm=self.arm))

    def append(self, *parts: Part, wait: WaitLike = WaitMode.WAIT) -> R:
        return self._submit(append(*parts, wait=wait, arm=self.arm))

    def merge(self, *parts: Part, wait: WaitLike = WaitMode.DEFAULT) -> R:
        return self._submit(merge(*parts, wait=wait, arm=self.arm))

    def info(self) -> R:
        """Send ``I!!``; the reply is a ``Counters`` (see also ``counters()``)."""
        return self._submit(info())

    def reset_counters(self) -> R:
        return self._submit(reset_counters())

    def reinit(self) -> R:
        return self._submit(reinit())

    @abstractmethod
    def _submit_line(self, line: str) -> R: ...

    def home_switches(self, motors: MotorsLike = None) -> R:
        """Send ``HOME`` (or ``HOME 1,2``): homing on switches. The reply comes
        once the homing is over, so the client's ``timeout`` must cover it."""
        return self._submit_line(home_switches(motors))

    def home_here(self, motors: MotorsLike = None) -> R:
        """Send ``HOME HERE`` (or ``HOME HERE 1,2``)."""
        return self._submit_line(home_here(motors))

    def status(self) -> R:
        """Send ``STATUS``; the reply is a ``Status``."""
        return self._submit_line(status())
