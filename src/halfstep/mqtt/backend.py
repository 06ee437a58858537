"""The step clock, as the bridge uses it: the one adapter between the two.

The bridge takes the backend through three calls the web panel uses too
(``web/stream.py``): ``enter(line)`` for the command a line parsed to and its
reply (or a future of it), as the per-client ``Conversation`` asks
(``commands.py``), ``flush()`` at the end of a turn, and ``call(function)``
for a copy of the engine's state. ``sample`` is the only code here that reads the engine,
so a change of the engine's insides changes this file and no other.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Protocol, TypeVar

from halfstep.engine.views import SessionView
from halfstep.mqtt.topics import ArmState
from halfstep.protocol.lines import Overlong
from halfstep.protocol.model import MOTORS, Command
from halfstep.protocol.replies import Reply

T = TypeVar("T")


class Backend(Protocol):
    def enter(
        self, line: bytes | str | Overlong
    ) -> tuple[Command | None, Reply | asyncio.Future[Reply]]: ...

    def flush(self) -> None: ...

    def call(self, function: Callable[[SessionView, int], T]) -> T: ...


def sample(session: SessionView, now_ns: int) -> ArmState:
    """For ``Backend.call``: what the state topics say at ``now_ns``."""
    engine = session.engine
    uncertain = session.uncertainty()
    return ArmState(
        engine.counters(),
        tuple(run is not None for run in engine.plan()),
        engine.queue_length + (0 if engine.idle else 1),
        session.fault,
        engine.homed(),
        tuple(motor in uncertain for motor in MOTORS),
    )
