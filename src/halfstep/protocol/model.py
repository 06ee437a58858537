"""The typed command model: what a parsed line means.

Every value here is immutable and built only by the parser or by code; strings
never travel through the program as actions. Names follow the glossary of the
original protocol text (docs/protocol.md).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from decimal import Decimal


class Motor(enum.IntEnum):
    """One motor of the arm; the value is its number on the wire."""

    BASE = 0
    SHOULDER = 1
    ELBOW = 2
    WRIST = 3
    HAND = 4
    PLIER = 5

    @property
    def char(self) -> str:
        return str(self.value)


class AllMotors(enum.Enum):
    """The ``A`` motor selector: every motor at once."""

    ALL = "A"

    @property
    def char(self) -> str:
        return self.value


ALL_MOTORS = AllMotors.ALL

MotorSelector = Motor | AllMotors


class Rotation(enum.Enum):
    LEFT = "L"  # subtracts 1 from the counter per half-step
    RIGHT = "R"  # adds 1 to the counter per half-step
    STOP = "N"
    INITIAL = "I"  # back to counter 0


class Unit(enum.Enum):
    HALF_STEPS = "H"
    DEGREES = "D"
    SECONDS = "S"
    UNLIMITED = "U"


class Action(enum.Enum):
    CANCEL = "C"
    APPEND = "A"
    MERGE = "M"


class WaitMode(enum.Enum):
    WAIT = "W"  # the set is over when all its instructions have ended
    NOWAIT = "N"  # the set is over when any of its instructions has ended
    DEFAULT = "D"  # W for C and A; for M, keep the current set's mode


class SpecialKind(enum.Enum):
    INFO = "I"
    COUNTER_RESET = "C"
    REINIT = "R"


@dataclass(frozen=True, slots=True)
class Instruction:
    """``motor,rotation,unit,value,period``: one order for one motor (or all)."""

    motor: MotorSelector
    rotation: Rotation
    unit: Unit
    value: Decimal
    period: Decimal

    @property
    def motors(self) -> tuple[Motor, ...]:
        """The motors this instruction drives (``A`` is every motor)."""
        if isinstance(self.motor, Motor):
            return (self.motor,)
        return MOTORS


@dataclass(frozen=True, slots=True)
class InstructionSet:
    """Instructions executed simultaneously, at most one per motor."""

    instructions: tuple[Instruction, ...]


@dataclass(frozen=True, slots=True)
class ChainModifier:
    """``action!waitMode!instructionSet``: a change to the instruction chain."""

    action: Action
    wait_mode: WaitMode
    instruction_set: InstructionSet


@dataclass(frozen=True, slots=True)
class SpecialAction:
    """``I!!``, ``C!!`` or ``R!!``: a request not about rotation."""

    kind: SpecialKind


Command = ChainModifier | SpecialAction

MOTORS: tuple[Motor, ...] = tuple(Motor)

__all__ = [
    "ALL_MOTORS",
    "MOTORS",
    "Action",
    "AllMotors",
    "ChainModifier",
    "Command",
    "Instruction",
    "InstructionSet",
    "Motor",
    "MotorSelector",
    "Rotation",
    "SpecialAction",
    "SpecialKind",
    "Unit",
    "WaitMode",
]
