"""What a line comes to: the ``Outcome`` a ``Session`` returns for each line.

How this works. ``Session.line`` (engine/session.py) answers every line with
one of these frozen values, and the shell (``realtime/clock.py``,
``simulate``) reads nothing else of it: ``Accepted`` and ``Rejected`` carry
their reply at once, ``Held`` a ticket answered later through
``take_answers``, ``Waiting`` an ``R!!`` whose reply is the robot's
re-init, ``Answered`` a server word. They are apart from the session so that
a caller can name them, and a test build them, without the session's
machinery; ``empties_chain`` is here because it decides, from the command
alone, which lines need not wait behind a catch-up.

Pure data: nothing here reads a clock or changes anything.
"""

from __future__ import annotations

from dataclasses import dataclass

from halfstep.protocol.model import Action, ChainModifier, Command, SpecialKind
from halfstep.protocol.replies import Error, Reply


@dataclass(frozen=True, slots=True)
class Accepted:
    """The engine took the line: ``reply`` is ``OK`` or the counters."""

    reply: Reply
    command: Command


@dataclass(frozen=True, slots=True)
class Rejected:
    """An ``ERR``: nothing changed. ``command`` is ``None`` if it did not parse."""

    reply: Error
    command: Command | None


@dataclass(frozen=True, slots=True)
class Held:
    """The engine is catching up: the line's outcome comes with ``ticket``
    from ``take_answers``."""

    ticket: int
    command: Command | None  # None: a server word (protocol/words.py)


@dataclass(frozen=True, slots=True)
class Waiting:
    """``R!!`` was applied; its reply waits for the robot (``reinit_done``)."""

    command: Command


@dataclass(frozen=True, slots=True)
class Answered:
    """A server word answered (``STATUS``, ``HOME HERE``: engine/words.py)."""

    reply: Reply
    command: None = None


Outcome = Accepted | Rejected | Held | Waiting | Answered


def empties_chain(command: Command) -> bool:
    """A cancel (STOP ALL among them) or ``R!!``: a line that drops every set,
    so it need not wait for them to be worked through."""
    if isinstance(command, ChainModifier):
        return command.action is Action.CANCEL
    return command.kind is SpecialKind.REINIT


__all__ = ["Accepted", "Answered", "Held", "Outcome", "Rejected", "Waiting", "empties_chain"]
