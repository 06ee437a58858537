"""The server's words (docs/protocol.md 1.4): ``HOME``, ``HOME HERE`` and
``STATUS``, built as the line to send."""

from __future__ import annotations

from collections.abc import Iterable

from halfstep.client.builders.values import MotorLike, as_motor
from halfstep.protocol.model import (
    MOTORS,
    AllMotors,
    Motor,
)
from halfstep.protocol.words import HomeHere, HomeSwitch, StatusQuery, format_word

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
