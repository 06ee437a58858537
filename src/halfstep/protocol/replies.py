"""Reply lines (docs/protocol.md, section 1): ``OK``, ``OK 0:<n> ...``, ``ERR <message>``."""

from __future__ import annotations

import re
from dataclasses import dataclass

from halfstep.errors import ProtocolError
from halfstep.protocol.model import MOTORS


@dataclass(frozen=True, slots=True)
class Ok:
    """An accepted instructionChainModifier, ``C!!`` or ``R!!``."""


@dataclass(frozen=True, slots=True)
class Counters:
    """The reply to ``I!!``: one signed half-step counter per motor, 0 to 5."""

    values: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class Error:
    """A rejected line; ``message`` says what is wrong and where."""

    message: str


@dataclass(frozen=True, slots=True)
class Status:
    """The reply to ``STATUS``: ``OK`` and ``key=value`` fields (docs/protocol.md 1.4)."""

    fields: tuple[tuple[str, str], ...]

    def get(self, key: str) -> str | None:
        return dict(self.fields).get(key)


Reply = Ok | Counters | Error | Status

OK = Ok()

# ASCII digits only (``\d`` would take any Unicode digit), and at most 19 of
# them: counters fit a signed 64-bit integer, and int() refuses a few thousand
# digits with a ValueError, which must not escape parse_reply.
_N = r"(-?[0-9]{1,19})"
_STATUS = re.compile(r"OK( [a-z0-9_.]{1,40}=[!-~]{1,80}){1,200}")
_COUNTERS = re.compile(rf"OK 0:{_N} 1:{_N} 2:{_N} 3:{_N} 4:{_N} 5:{_N}")


# ``I!!``'s reply, one ``%s`` a motor: an answer to every pipelined ``I!!``,
# so it is formatted in one step, not a pair at a time (docs/performance.md).
_COUNTERS_FORMAT = "OK " + " ".join(f"{m.value}:%s" for m in MOTORS)


def format_reply(reply: Reply) -> str:
    """The reply line, without its newline."""
    if isinstance(reply, Counters):
        values = reply.values
        if len(values) != len(MOTORS):
            raise ValueError(f"{len(MOTORS)} counters needed, got {len(values)}")
        return _COUNTERS_FORMAT % tuple(values)
    if isinstance(reply, Ok):
        return "OK"
    if isinstance(reply, Status):
        return "OK " + " ".join(f"{key}={value}" for key, value in reply.fields)
    return f"ERR {reply.message}"


def parse_reply(line: str) -> Reply:
    """Read a reply line, as a client does. Raises ``ProtocolError`` if it is none."""
    if line == "OK":
        return OK
    if line.startswith("ERR "):
        return Error(line[4:])
    match = _COUNTERS.fullmatch(line)
    if match is None and _STATUS.fullmatch(line):
        return Status(tuple(tuple(f.split("=", 1)) for f in line[3:].split(" ")))  # type: ignore[misc]
    if match is None:
        raise ProtocolError(f"not a reply line: {line[:80]!r}")
    return Counters(tuple(int(n) for n in match.groups()))
