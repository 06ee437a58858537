"""The values builders take: motors, numbers (exact decimals), wait modes and
the protocol's enums, each checked with a message naming the argument."""

from __future__ import annotations

import math
import re
from decimal import Decimal
from fractions import Fraction
from typing import TypeVar

from halfstep.protocol.model import (
    ALL_MOTORS,
    AllMotors,
    Motor,
    MotorSelector,
    Rotation,
    Unit,
    WaitMode,
)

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


def as_wait(value: WaitLike) -> WaitMode:
    if isinstance(value, WaitMode):
        return value
    if isinstance(value, str) and value in _WAIT_CHARS:
        return _WAIT_CHARS[value]
    raise ValueError(f"wait must be a WaitMode or one of 'W', 'N', 'D'; got {value!r}")


def as_enum(kind: type[E], value: object, what: str) -> E:
    if isinstance(value, kind):
        return value
    choices = ", ".join(repr(member.value) for member in kind)
    if isinstance(value, str):
        for member in kind:
            if member.value == value:
                return member
    raise ValueError(f"{what} must be a {kind.__name__} or one of {choices}; got {value!r}")
