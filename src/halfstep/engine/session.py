"""The one place where a line from a client becomes a reply.

Bad input is data: a ``ProtocolError`` becomes an ``ERR`` reply here and the
engine is untouched. Any other exception is a bug and propagates, so the shell
can stop the motors (docs/architecture.md, "Errors").
"""

from __future__ import annotations

from halfstep.engine.engine import Engine
from halfstep.errors import ProtocolError
from halfstep.protocol.lines import Overlong
from halfstep.protocol.parser import parse
from halfstep.protocol.replies import Error, Reply


def respond(engine: Engine, line: bytes | str | Overlong, now_ns: int) -> Reply:
    """Parse ``line`` (one command, no newline) and apply it at ``now_ns``.

    Bytes are read as Latin-1, one character per byte, so every byte outside
    printable ASCII is reported at its own column. ``engine`` still advances to
    ``now_ns`` when the line is rejected.
    """
    if isinstance(line, Overlong):
        engine.advance(now_ns)
        return Error(line.message)
    text = line.decode("latin-1") if isinstance(line, bytes) else line
    try:
        command = parse(text, engine.arm)
    except ProtocolError as error:
        engine.advance(now_ns)
        return Error(str(error))
    return engine.apply(command, now_ns)
