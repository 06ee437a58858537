"""The one reading of a client line: a command, a server word, or its ``ERR``.

How this works. ``Session.line`` (engine/session.py) reads each line once,
here, before it decides anything about it. Bytes are read as Latin-1, one
character per byte, so every byte outside printable ASCII is reported at
its own column; a line that begins as a server word does (``STATUS``,
``HOME``: protocol/words.py) is read as one, any other by the seed's grammar
(protocol/parser.py) for the session's arm; an over-long line is the
``ERR`` the line reader gave it. It is apart from the session so that what
a line *is* has one place, and the session deals only with what it reads.

Pure: no I/O, no clock.
"""

from __future__ import annotations

from halfstep.errors import ProtocolError
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.lines import Overlong
from halfstep.protocol.model import Command
from halfstep.protocol.parser import parse
from halfstep.protocol.replies import Error
from halfstep.protocol.words import WORD_INITIALS, Word, word_of


def read_line(line: bytes | str | Overlong, arm: ArmSpec) -> Command | Word | Error:
    """What ``line`` is for ``arm``: its command or server word, or the ``ERR`` it gets."""
    if isinstance(line, Overlong):
        return Error(line.message)
    text = line.decode("latin-1") if isinstance(line, bytes) else line
    if text[:1] in WORD_INITIALS:
        word = word_of(text)
        if word is not None:
            return word
    try:
        return parse(text, arm)
    except ProtocolError as error:
        return Error(str(error))


__all__ = ["read_line"]
