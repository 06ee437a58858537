"""What the engine does with the server's words ``STATUS`` and ``HOME``
(decisions.md 9, docs/protocol.md 1.4); their grammar is ``protocol/words.py``.

How this works. The ``Session`` answers them, so ``serve`` (TCP and
WebSocket), ``simulate`` and ``play`` answer them alike:

- ``STATUS``: one line, ``OK`` and ``key=value`` fields (``status``);
- ``HOME HERE`` or ``HOME HERE 1,2``: the motors (all, or those) are marked
  homed where they stand, their position set to ``home_position``;
- ``HOME`` or ``HOME 1,2`` homes on switches: ``home_switch`` refuses a
  motor with none; the ``Session`` runs the homing itself (engine/homing.py).

Pure: this module reads no clock.
"""

from __future__ import annotations

from halfstep.engine.engine import Engine
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.model import MOTORS
from halfstep.protocol.replies import OK, Error, Reply, Status
from halfstep.protocol.words import HomeHere, HomeSwitch, StatusQuery, Word


def home_switch(word: HomeSwitch, arm: ArmSpec) -> Error | None:
    """The ``ERR`` a ``HOME`` gets for a motor with no switch (``None``: every
    motor it names has one; the homing itself is engine/homing.py's)."""
    if word.motors is None:
        if arm.switches:
            return None
        return Error(
            "no motor has a switch (endstop) configured; "
            "HOME HERE marks motors homed where they stand"
        )
    for motor in word.motors:
        if arm[motor].home is None:
            return Error(
                f"motor {motor.value} has no switch (endstop) configured; "
                "HOME HERE marks motors homed where they stand"
            )
    return None


def home_here(engine: Engine, word: HomeHere) -> Error | None:
    """Mark the motors homed where they stand; an ``ERR`` (nothing changes) if
    one of them is moving: its position would change under its move."""
    for motor in word.motors:
        if engine.moving(motor):
            return Error(f"motor {motor.value} is moving; stop it before HOME HERE")
    for motor in word.motors:
        engine.home_here(motor)
    return None


def answer(engine: Engine, word: Word, *, fault: str | None, reiniting: bool) -> Reply:
    """A word's reply, at the instant the engine has reached."""
    if isinstance(word, StatusQuery):
        return status(engine, fault=fault, reiniting=reiniting)
    if isinstance(word, HomeSwitch):  # the Session homes (engine/homing.py)
        return home_switch(word, engine.arm) or Error("homing on switches needs a robot")
    return home_here(engine, word) or OK


def _flag(value: bool) -> str:
    return "true" if value else "false"


def status(engine: Engine, *, fault: str | None, reiniting: bool) -> Status:
    """The ``STATUS`` reply (its fields: docs/protocol.md 1.4)."""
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
            (f"{key}.uncertain", "false"),  # marked after faults: a later change
            (f"{key}.moving", _flag(engine.moving(motor))),
        ]
    return Status(tuple(fields))


__all__ = ["answer", "home_here", "home_switch", "status"]
