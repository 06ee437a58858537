"""The instruction chain and motion plan, pure: integer nanoseconds, time passed in.

Nothing here does I/O, starts a thread or reads a clock. See docs/architecture.md.

Its names are loaded when first used: a driver that imports the plan
(``halfstep.engine.plan``) loads neither the engine nor the ``Session``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from halfstep.engine.engine import MAX_QUEUED_SETS, Engine, Listener
    from halfstep.engine.events import (
        CountersReset,
        Event,
        InstructionStarted,
        InstructionStopped,
        QueueDropped,
        RampRunOver,
        RampRunStarted,
        RunShortened,
        SetEnd,
        SetOver,
        SetStarted,
        StopReason,
    )
    from halfstep.engine.outcomes import Accepted, Held, Outcome, Rejected, Waiting
    from halfstep.engine.plan import Run
    from halfstep.engine.session import Session
    from halfstep.engine.views import EngineView, InstructionView, QueuedView, SessionView, SetView

# Where each name lives: a module is imported when one of its names is first
# asked for, so importing one module of this package loads only that one.
_HOMES: dict[str, tuple[str, ...]] = {
    "halfstep.engine.engine": ("MAX_QUEUED_SETS", "Engine", "Listener"),
    "halfstep.engine.events": (
        "CountersReset",
        "Event",
        "InstructionStarted",
        "InstructionStopped",
        "QueueDropped",
        "RampRunOver",
        "RampRunStarted",
        "RunShortened",
        "SetEnd",
        "SetOver",
        "SetStarted",
        "StopReason",
    ),
    "halfstep.engine.plan": ("Run",),
    "halfstep.engine.outcomes": ("Accepted", "Held", "Outcome", "Rejected", "Waiting"),
    "halfstep.engine.session": ("Session",),
    "halfstep.engine.views": (
        "EngineView",
        "InstructionView",
        "QueuedView",
        "SessionView",
        "SetView",
    ),
}
_WHERE = {name: module for module, names in _HOMES.items() for name in names}

__all__ = [
    "MAX_QUEUED_SETS",
    "Accepted",
    "CountersReset",
    "Engine",
    "EngineView",
    "Event",
    "Held",
    "InstructionStarted",
    "InstructionStopped",
    "InstructionView",
    "Listener",
    "Outcome",
    "QueueDropped",
    "QueuedView",
    "RampRunOver",
    "RampRunStarted",
    "Rejected",
    "Run",
    "RunShortened",
    "Session",
    "SessionView",
    "SetEnd",
    "SetOver",
    "SetStarted",
    "SetView",
    "StopReason",
    "Waiting",
]


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
