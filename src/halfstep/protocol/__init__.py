"""The command language, pure: grammar, typed commands, replies, line framing.

Nothing here does I/O or reads a clock. See docs/protocol.md.
"""

from halfstep.errors import ProtocolError
from halfstep.protocol import model
from halfstep.protocol.arm import DEFAULT_ARM, MAX_NS, ArmSpec, MotorSpec
from halfstep.protocol.formatter import format_command, format_instruction
from halfstep.protocol.lines import LineReader, Overlong

# The typed commands, as model.__all__ lists them.
from halfstep.protocol.model import *  # noqa: F403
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


def check(command: model.Command, arm: ArmSpec = DEFAULT_ARM) -> model.Command:
    """Validate a command built by code as the parser would; return it."""
    return parse(format_command(command), arm)


__all__ = [
    "DEFAULT_ARM",
    "MAX_LINE_BYTES",
    "MAX_NS",
    "OK",
    "OVERLONG_MESSAGE",
    "ArmSpec",
    "Counters",
    "Error",
    "LineReader",
    "MotorSpec",
    "Ok",
    "Overlong",
    "Parser",
    "ProtocolError",
    "Reply",
    "check",
    "format_command",
    "format_instruction",
    "format_reply",
    "parse",
    "parse_reply",
]
__all__ += model.__all__
