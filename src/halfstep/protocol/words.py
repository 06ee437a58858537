"""``STATUS`` and ``HOME``: the grammar of the server's words, outside the
seed's language (decisions.md 9, docs/protocol.md 1.4).

How this works. Like ``AUTH``, these are whole words no command of the seed's
language starts with (its commands start with ``C``, ``A``, ``M``, ``I`` or
``R``), so ``word_of`` tells them apart by their first word, in any case:

- ``STATUS``: ``StatusQuery``;
- ``HOME HERE`` or ``HOME HERE 1,2``: ``HomeHere`` (every motor, or those);
- ``HOME`` or ``HOME 1,2``: ``HomeSwitch`` (every motor with a switch, or those).

``format_word`` is the inverse: ``word_of(format_word(w)) == w``. What the
server does with a word is the engine's (``engine/words.py``,
``engine/homing.py``).

Pure: no I/O, no clock.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from halfstep.protocol.model import MOTORS, Command, Motor
from halfstep.protocol.replies import Error

STATUS_WORD = "STATUS"
HOME_WORD = "HOME"
HERE_WORD = "HERE"
WORD_INITIALS = frozenset("SsHh")
_MOTORS = re.compile(r"[0-9]+(,[0-9]+)*")
_WHAT = "expected STATUS, HOME, HOME 1,2, HOME HERE or HOME HERE 1,2 (docs/protocol.md 1.4)"


@dataclass(frozen=True, slots=True)
class StatusQuery:
    """``STATUS``."""


@dataclass(frozen=True, slots=True)
class HomeHere:
    """``HOME HERE [MOTORS]``: ``motors`` in the order named (all: ``MOTORS``)."""

    motors: tuple[Motor, ...]


@dataclass(frozen=True, slots=True)
class HomeSwitch:
    """``HOME [MOTORS]``: homing on switches."""

    motors: tuple[Motor, ...] | None  # None: every motor with a switch


Word = StatusQuery | HomeHere | HomeSwitch
WORDS = (StatusQuery, HomeHere, HomeSwitch)


def command_of(item: Command | Word) -> Command | None:
    """A line's command (``None`` for a word: not of the seed's language)."""
    return None if isinstance(item, WORDS) else item


def word_of(text: str) -> Word | Error | None:
    """The server word ``text`` is (or its ``ERR``), ``None`` if it is none."""
    if text[:1] not in WORD_INITIALS:
        return None
    words = text.split(" ")
    first = words[0].upper()
    if first == STATUS_WORD:
        return (
            StatusQuery() if len(words) == 1 else Error(f"STATUS takes nothing after it; {_WHAT}")
        )
    if first != HOME_WORD:
        return None
    rest = words[1:]
    here = bool(rest) and rest[0].upper() == HERE_WORD
    if here:
        rest = rest[1:]
    if not rest:
        return HomeHere(MOTORS) if here else HomeSwitch(None)
    if len(rest) > 1 or not _MOTORS.fullmatch(rest[0]):
        return Error(f"malformed {'HOME HERE' if here else 'HOME'} line; {_WHAT}")
    motors: list[Motor] = []
    for number in rest[0].split(","):
        if len(number) > 1 or int(number) > 5:
            return Error(f"no such motor: {number}; motors are 0 to 5")
        motor = Motor(int(number))
        if motor in motors:
            return Error(f"motor {number} is named twice")
        motors.append(motor)
    return HomeHere(tuple(motors)) if here else HomeSwitch(tuple(motors))


def format_word(word: Word) -> str:
    """The canonical form of a word: ``STATUS``, ``HOME HERE 1,2``, ``HOME``."""
    if isinstance(word, StatusQuery):
        return STATUS_WORD
    head = f"{HOME_WORD} {HERE_WORD}" if isinstance(word, HomeHere) else HOME_WORD
    motors = word.motors
    if motors is None or (isinstance(word, HomeHere) and motors == MOTORS):
        return head
    return f"{head} {','.join(str(m.value) for m in motors)}"


__all__ = [
    "HERE_WORD",
    "HOME_WORD",
    "STATUS_WORD",
    "WORDS",
    "WORD_INITIALS",
    "HomeHere",
    "HomeSwitch",
    "StatusQuery",
    "Word",
    "command_of",
    "format_word",
    "word_of",
]
