"""The command language, pure: grammar, typed commands, replies, line framing.

Nothing here does I/O or reads a clock. See docs/protocol.md.
"""

from halfstep.errors import ProtocolError
from halfstep.protocol.arm import DEFAULT_ARM, MAX_NS, ArmSpec, MotorSpec
from halfstep.protocol.formatter import format_command, format_instruction
from halfstep.protocol.lines import LineReader, Overlong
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
from halfstep.protocol.parser import MAX_LINE_BYTES, OVERLONG_MESSAGE, Parser, parse
from halfstep.protocol.replies import (
    OK,
    Counters,
    Error,
    Ok,
    Reply,
    format_reply,
    parse_reply,
)


def check(command: Command, arm: ArmSpec = DEFAULT_ARM) -> Command:
    """Validate a command built by code as the parser would; return it."""
    return parse(format_command(command), arm)


__all__ = [
    "ALL_MOTORS",
    "DEFAULT_ARM",
    "MAX_LINE_BYTES",
    "MAX_NS",
    "MOTORS",
    "OK",
    "OVERLONG_MESSAGE",
    "Action",
    "AllMotors",
    "ArmSpec",
    "ChainModifier",
    "Command",
    "Counters",
    "Error",
    "Instruction",
    "InstructionSet",
    "LineReader",
    "Motor",
    "MotorSelector",
    "MotorSpec",
    "Ok",
    "Overlong",
    "Parser",
    "ProtocolError",
    "Reply",
    "Rotation",
    "SpecialAction",
    "SpecialKind",
    "Unit",
    "WaitMode",
    "check",
    "format_command",
    "format_instruction",
    "format_reply",
    "parse",
    "parse_reply",
]
