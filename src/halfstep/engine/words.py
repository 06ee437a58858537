"""``STATUS`` and ``HOME``: words of the server, outside the seed's grammar
(decisions.md 9, docs/protocol.md 1.4).

How this works. Like ``AUTH``, these are whole words no command of the seed's
language starts with (its commands start with ``C``, ``A``, ``M``, ``I`` or
``R``), so ``word_of`` tells them apart by their first word, in any case. The
``Session`` answers them, so ``serve`` (TCP and WebSocket), ``simulate`` and
``play`` answer them alike:

- ``STATUS``: one line, ``OK`` and ``key=value`` fields (``status``);
- ``HOME HERE`` or ``HOME HERE 1,2``: the motors (all, or those) are marked
  homed where they stand, their position set to ``home_position``;
- ``HOME`` or ``HOME 1,2`` homes on switches; no driver has switches yet, so
  it is an ``ERR`` naming the motor and the reason (decisions.md 9).

Pure: this module reads no clock.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

from halfstep.engine.engine import Engine
from halfstep.protocol.model import MOTORS, Command, Motor
from halfstep.protocol.replies import OK, Error, Reply, Status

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
    """A held line's command (``None`` for a word: not of the seed's language)."""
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


def home_switch(word: HomeSwitch) -> Error:
    """No driver has switches yet (issue 22): every ``HOME`` is this ``ERR``."""
    if word.motors is None:
        return Error(
            "no motor has a switch (endstop) configured; "
            "HOME HERE marks motors homed where they stand"
        )
    return Error(
        f"motor {word.motors[0].value} has no switch (endstop) configured; "
        "HOME HERE marks motors homed where they stand"
    )


def home_here(engine: Engine, word: HomeHere) -> Error | None:
    """Mark the motors homed where they stand; an ``ERR`` (nothing changes) if
    one of them is moving: its position would change under its move."""
    for motor in word.motors:
        if engine.moving(motor):
            return Error(f"motor {motor.value} is moving; stop it before HOME HERE")
    for motor in word.motors:
        engine.home_here(motor)
    return None


def answer(
    engine: Engine,
    word: Word,
    *,
    fault: str | None,
    reiniting: bool,
    uncertain: Mapping[Motor, int | None] | None = None,
) -> Reply:
    """A word's reply, at the instant the engine has reached."""
    if isinstance(word, StatusQuery):
        return status(engine, fault=fault, reiniting=reiniting, uncertain=uncertain)
    if isinstance(word, HomeSwitch):
        return home_switch(word)
    return home_here(engine, word) or OK


def _flag(value: bool) -> str:
    return "true" if value else "false"


def _bound(motor: Motor, marks: Mapping[Motor, int | None]) -> str:
    """How far off the position may be: 0 when it is certain, ``unknown``."""
    if motor not in marks:
        return "0"
    bound = marks[motor]
    return "unknown" if bound is None else str(bound)


def status(
    engine: Engine,
    *,
    fault: str | None,
    reiniting: bool,
    uncertain: Mapping[Motor, int | None] | None = None,
) -> Status:
    """The ``STATUS`` reply (its fields: docs/protocol.md 1.4). ``uncertain``:
    the motors whose position is uncertain, with the bound (``None``: unknown)."""
    marks = uncertain or {}
    current = engine.current_set()
    sets = 0 if current is None else 1 + engine.queue_length
    fields: list[tuple[str, str]] = [
        ("chain", str(sets)),
        ("fault", _flag(fault is not None)),
        ("reinit", _flag(reiniting)),
    ]
    counters = engine.counters()
    positions = engine.positions()
    homed = engine.homed()
    for motor in MOTORS:
        key = str(motor.value)
        fields += [
            (f"{key}.position", str(positions[motor])),
            (f"{key}.counter", str(counters[motor])),
            (f"{key}.homed", _flag(homed[motor])),
            (f"{key}.uncertain", _flag(motor in marks)),
            (f"{key}.moving", _flag(engine.moving(motor))),
            (f"{key}.bound", _bound(motor, marks)),
        ]
    return Status(tuple(fields))


__all__ = [
    "WORDS",
    "HomeHere",
    "HomeSwitch",
    "StatusQuery",
    "Word",
    "answer",
    "command_of",
    "home_here",
    "home_switch",
    "status",
    "word_of",
]
