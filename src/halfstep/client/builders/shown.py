"""What builders return: the protocol's classes, shown as their line, and
checked as the parser reads them."""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

from halfstep.errors import ProtocolError
from halfstep.protocol import check
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.formatter import format_command, format_instruction
from halfstep.protocol.model import (
    Action,
    ChainModifier,
    Command,
    Instruction,
    InstructionSet,
    SpecialAction,
    WaitMode,
)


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


def as_shown(command: Command) -> Command:
    """``command`` as a builder returns it (see ``_Shown``)."""
    if isinstance(command, _Shown):
        return command
    if isinstance(command, ChainModifier):
        return _BuiltChain(command.action, command.wait_mode, command.instruction_set)
    return _BuiltSpecial(command.kind)


def shown_instruction(built: Instruction) -> Instruction:
    return _BuiltInstruction(built.motor, built.rotation, built.unit, built.value, built.period)


def type_name(value: object) -> str:
    """The public class name of ``value`` for a message: a built command's is the protocol's."""
    return value._base.__name__ if isinstance(value, _Shown) else type(value).__name__


def validated(command: ChainModifier | SpecialAction, arm: ArmSpec) -> Command:
    """``command`` as the parser reads it, or a ``ValueError`` quoting the line."""
    try:
        return as_shown(check(command, arm))
    except ProtocolError as error:
        line = format_command(command)
        shown = line if len(line) <= 80 else line[:77] + "..."
        raise ValueError(f"invalid command {shown!r}: {error.message}") from None


def check_instruction(built: Instruction, arm: ArmSpec) -> None:
    validated(ChainModifier(Action.CANCEL, WaitMode.WAIT, InstructionSet((built,))), arm)
