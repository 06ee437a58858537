"""Commands back to their canonical text: ``parse(format_command(c)) == c``.

The canonical form always spells out the action and wait mode, so a bare
instruction set comes back as ``C!W!...``.
"""

from __future__ import annotations

from decimal import Decimal

from halfstep.protocol.model import ChainModifier, Command, Instruction, InstructionSet


def format_decimal(value: Decimal) -> str:
    """A plain decimal, never an exponent (``Decimal('1E+3')`` is ``1000``).

    A negative zero (``Decimal(0) * -1``) is still zero, and the grammar takes
    no sign, so it is written without its sign.
    """
    if value.is_zero():
        value = value.copy_abs()
    return format(value, "f")


def format_instruction(instruction: Instruction) -> str:
    i = instruction
    return (
        f"{i.motor.char},{i.rotation.value},{i.unit.value},"
        f"{format_decimal(i.value)},{format_decimal(i.period)}"
    )


def format_set(instruction_set: InstructionSet) -> str:
    return "|".join(format_instruction(i) for i in instruction_set.instructions)


def format_command(command: Command) -> str:
    """The canonical line for ``command``, without a newline."""
    if isinstance(command, ChainModifier):
        return (
            f"{command.action.value}!{command.wait_mode.value}!"
            f"{format_set(command.instruction_set)}"
        )
    return f"{command.kind.value}!!"
